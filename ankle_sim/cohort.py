"""A virtual cohort like the paper's: 13 adults aged 20-27, height 1.51-1.83 m, mass 52-83.7 kg.

Every subject carries its own gait variation (timing, amplitudes, alignment, muscle gains and
side asymmetry), so that two subjects differ in shape and not only in scale. ``seed=0`` is "the
paper cohort" (its first 13 subjects span exactly the reported ranges); any other seed draws new,
unseen subjects from the same population, for held-out testing. A subject depends only on
``(seed, index)``, never on how many subjects were asked for.

``variation='broad'`` (:data:`VARIATIONS`) gives the same people (anthropometry and all paper
draws) with the between-subject variation that real adults show (docs/simulator.md, "Broad
cohort"): independent scales and timing of the angle keypoints, a wider and longer stance, a
subject-specific vGRF valley, EMG gains that span MVC- and peak-normalised envelopes, and sensor
gain errors. It is meant for training data; the paper cohort stays the default.
"""
from dataclasses import dataclass, replace

import numpy as np

PAPER_N = 13
VARIATIONS = ('paper', 'broad')
AGE_RANGE = (20, 27)             # [years]
HEIGHT_RANGE_M = (1.51, 1.83)    # [m]
MASS_RANGE_KG = (52.0, 83.7)     # [kg]


@dataclass(frozen=True)
class Subject:
    """One virtual participant. Scale factors are dimensionless (1 = population mean)."""
    id: int
    age: int                      # [years]
    height_m: float               # [m]
    mass_kg: float                # [kg], incl. prosthesis
    cadence_factor: float         # individual cadence factor (height effect applied separately)
    stride_cv: float              # stride-time coefficient of variation (0.015-0.03)
    stance_offset: float          # added to the stance fraction of the cycle
    grf_peak1_scale: float        # weight-acceptance peak of the vertical GRF
    grf_peak2_scale: float        # push-off peak of the vertical GRF
    shear_scale: float            # anterior-posterior GRF amplitude
    impact_scale: float           # running impact transient (0 = forefoot striker)
    ankle_rom_scale: float        # ankle range of motion
    ankle_offset_rad: float       # prosthesis alignment offset of the ankle angle [rad]
    pushoff_shift: float          # shift of push-off timing [fraction of cycle]
    knee_scale: float             # knee flexion amplitudes
    emg_gains: tuple              # (TA, GAS, BF, VL) envelope gains
    prosthetic_load: float        # instrumented/intact limb loading ratio (< 1: unloads the prosthesis)
    step_asymmetry: float         # other-leg heel strike offset from half a cycle [fraction of cycle]
    seated_load: float            # fraction of body weight on both feet while seated
    heel_offset_m: float          # heel behind the ankle axis [m] (COP at heel strike = -heel_offset_m)
    inertia_factor: float         # foot+prosthesis inertia about the ankle, relative to anthropometry
    damping_nms: float            # ankle viscous damping b [N m s/rad]
    stiffness_nm: float           # ankle passive stiffness k [N m/rad]
    cohort_seed: int = 0          # the seed of make_cohort it belongs to (with id: who it is)
    # broad-cohort shape factors (1 / 0 = the paper cohort's shapes)
    ankle_key_scales: tuple = (1.0, 1.0, 1.0, 1.0)   # loading PF, DF max, push-off PF, swing DF
    ankle_df_shift: float = 0.0   # shift of the dorsiflexion maximum [fraction of stance]
    knee_key_scales: tuple = (1.0, 1.0, 1.0, 1.0)    # loading, mid stance, toe-off, swing peak
    knee_swing_shift: float = 0.0  # shift of the knee's swing peak [fraction of swing]
    grf_valley_scale: float = 1.0  # mid-stance valley of the walking vGRF
    gyro_gain: float = 1.0        # joint-rate sensor gain (placement, misalignment, calibration)
    force_gain: float = 1.0       # load-cell gain (calibration)
    variation: str = 'paper'      # which cohort variation (VARIATIONS) drew it

    @property
    def foot_length_m(self) -> float:
        """Foot length [m], about 15 % of height (Winter, anthropometric tables)."""
        return 0.152 * self.height_m

    @property
    def toe_offset_m(self) -> float:
        """Forefoot (toe-off) COP ahead of the ankle axis [m]."""
        return 0.58 * self.foot_length_m

    @property
    def ankle_inertia(self) -> float:
        """Moment of inertia I of foot (and prosthesis) about the ankle axis [kg m^2].

        Foot mass 1.45 % of body mass, radius of gyration about the ankle ~0.69 of foot length
        (Winter's anthropometric segment data, proximal radius of gyration)."""
        return self.inertia_factor * 0.0145 * self.mass_kg * (0.69 * self.foot_length_m) ** 2

    @property
    def ankle_damping(self) -> float:
        """Viscous damping b [N m s/rad]."""
        return self.damping_nms

    @property
    def ankle_stiffness(self) -> float:
        """Passive stiffness k [N m/rad]."""
        return self.stiffness_nm


def _paper_anthropometry(index: int) -> tuple[int, float, float]:
    """Age, height and mass of paper-cohort subject ``index`` (< 13): the 13 subjects together
    span the reported ranges exactly; mass is rank-correlated with height."""
    rng = np.random.default_rng([0, 13, 2024])
    order = rng.permutation(PAPER_N)
    mass_rank = np.argsort(np.argsort(order + rng.normal(0.0, 2.5, PAPER_N)))
    ages = np.round(np.linspace(*AGE_RANGE, PAPER_N)).astype(int)[rng.permutation(PAPER_N)]
    q = np.linspace(0.0, 1.0, PAPER_N)
    height = HEIGHT_RANGE_M[0] + (HEIGHT_RANGE_M[1] - HEIGHT_RANGE_M[0]) * q[order[index]]
    mass = MASS_RANGE_KG[0] + (MASS_RANGE_KG[1] - MASS_RANGE_KG[0]) * q[mass_rank[index]]
    return int(ages[index]), round(float(height), 3), round(float(mass), 1)


def _drawn_anthropometry(rng: np.random.Generator) -> tuple[int, float, float]:
    """Age, height and mass of a new subject of the same population (BMI ~ N(22.5, 2.2))."""
    age = int(rng.integers(AGE_RANGE[0], AGE_RANGE[1] + 1))
    height = float(np.clip(rng.normal(1.68, 0.08), *HEIGHT_RANGE_M))
    mass = float(np.clip(rng.normal(22.5, 2.2) * height ** 2, *MASS_RANGE_KG))
    return age, round(height, 3), round(mass, 1)


def _broad(subject: Subject, rng: np.random.Generator) -> Subject:
    """The subject with real-adult between-subject variation (own stream: paper draws kept)."""
    def n(mean, std, lo, hi):
        return float(np.clip(rng.normal(mean, std), lo, hi))

    def scales(std, k):
        return tuple(float(x) for x in np.clip(rng.normal(1.0, std, k), 1 - 2.5 * std, 1 + 2.5 * std))

    return replace(
        subject, variation='broad',
        stance_offset=n(0.035, 0.015, -0.005, 0.075),
        ankle_rom_scale=n(1.0, 0.15, 0.65, 1.35),
        pushoff_shift=n(0.0, 0.02, -0.045, 0.045),
        knee_scale=n(1.0, 0.12, 0.7, 1.3),
        ankle_key_scales=scales(0.3, 4), ankle_df_shift=n(0.0, 0.05, -0.1, 0.1),
        knee_key_scales=scales(0.15, 4), knee_swing_shift=n(0.0, 0.04, -0.1, 0.1),
        grf_peak1_scale=n(1.0, 0.07, 0.83, 1.17), grf_peak2_scale=n(1.0, 0.07, 0.83, 1.17),
        grf_valley_scale=n(1.0, 0.07, 0.83, 1.17),
        emg_gains=tuple(float(g) for g in np.clip(rng.lognormal(np.log(1.4), 0.4, 4), 0.4, 3.5)),
        gyro_gain=n(0.98, 0.04, 0.88, 1.08), force_gain=n(1.0, 0.03, 0.92, 1.08))


def _make_subject(index: int, seed: int, variation: str = 'paper') -> Subject:
    if variation not in VARIATIONS:
        raise ValueError(f"unknown cohort variation {variation!r} (expected one of {', '.join(VARIATIONS)})")
    subject = _paper_subject(index, seed)
    return _broad(subject, np.random.default_rng([seed, index, 8])) if variation == 'broad' else subject


def _paper_subject(index: int, seed: int) -> Subject:
    rng = np.random.default_rng([seed, index, 7])
    if seed == 0 and index < PAPER_N:
        age, height, mass = _paper_anthropometry(index)
    else:
        age, height, mass = _drawn_anthropometry(rng)

    def n(mean, std, lo, hi):
        return float(np.clip(rng.normal(mean, std), lo, hi))

    return Subject(
        id=index, age=age, height_m=height, mass_kg=mass,
        cadence_factor=n(1.0, 0.04, 0.9, 1.1),
        stride_cv=n(0.022, 0.004, 0.015, 0.03),
        stance_offset=n(0.0, 0.01, -0.02, 0.02),
        grf_peak1_scale=n(1.0, 0.05, 0.88, 1.12),
        grf_peak2_scale=n(1.0, 0.05, 0.88, 1.12),
        shear_scale=n(1.0, 0.12, 0.7, 1.3),
        impact_scale=n(0.7, 0.35, 0.0, 1.3),
        ankle_rom_scale=n(1.0, 0.07, 0.85, 1.15),
        ankle_offset_rad=np.deg2rad(n(0.0, 1.5, -3.0, 3.0)),
        pushoff_shift=n(0.0, 0.008, -0.015, 0.015),
        knee_scale=n(1.0, 0.08, 0.85, 1.15),
        emg_gains=tuple(float(g) for g in np.clip(rng.lognormal(0.0, 0.2, 4), 0.6, 1.6)),
        prosthetic_load=n(0.94, 0.025, 0.88, 0.99),
        step_asymmetry=n(0.0, 0.012, -0.025, 0.025),
        seated_load=n(0.25, 0.03, 0.18, 0.32),
        heel_offset_m=n(0.05, 0.006, 0.04, 0.06),
        inertia_factor=n(1.0, 0.1, 0.8, 1.2),
        damping_nms=n(0.5, 0.1, 0.3, 0.7),
        stiffness_nm=n(10.0, 2.0, 6.0, 14.0),
        cohort_seed=int(seed),
    )


def make_cohort(n: int = PAPER_N, seed: int = 0, variation: str = 'paper') -> list[Subject]:
    """``n`` subjects; ``seed=0`` is the paper cohort, other seeds give new subjects;
    ``variation`` one of :data:`VARIATIONS`."""
    if n < 1:
        raise ValueError(f'cohort size must be >= 1, got {n}')
    return [_make_subject(i, seed, variation) for i in range(n)]


def get_subject(index: int, seed: int = 0, mass_kg: float | None = None,
                height_m: float | None = None, variation: str = 'paper') -> Subject:
    """Subject ``index`` of cohort ``seed`` (and ``variation``), optionally with mass [kg] /
    height [m] overridden."""
    if index < 0:
        raise ValueError(f'subject index must be >= 0, got {index}')
    if mass_kg is not None and not 20.0 <= mass_kg <= 200.0:
        raise ValueError(f'mass_kg must be in [20, 200], got {mass_kg}')
    if height_m is not None and not 1.0 <= height_m <= 2.3:
        raise ValueError(f'height_m must be in [1.0, 2.3], got {height_m}')
    subject = _make_subject(index, seed, variation)
    changes = {}
    if mass_kg is not None:
        changes['mass_kg'] = float(mass_kg)
    if height_m is not None:
        changes['height_m'] = float(height_m)
    return replace(subject, **changes) if changes else subject
