"""Simulate a trial: gait of both legs, ankle inverse dynamics, body acceleration and sensors.

Model (docs/simulator.md): the ankle angle ``theta(t)`` follows the gait template; the GRF moment
about the ankle is ``tau_ext = r_COP F_z``; the actuator / muscle moment is obtained by inverse
dynamics of the 1-DOF ankle ``I theta'' + b theta' + k theta = tau_act + tau_ext``; the body's
vertical specific force is ``acc_z = (F_inst + F_other [+ F_seat]) / m``.

:class:`Simulator` produces the trial chunk by chunk (for the ROS node, unbounded duration);
:func:`simulate_trial` is one chunk of the whole duration and gives identical samples.
"""
import numpy as np

from . import gait, sit_to_stand
from .cohort import Subject
from .sensors import Faults, SensorModel, SensorNoise
from .trial import Trial

G = 9.80665
TASKS = ('walk', 'run', 'sit_to_stand')
SPEED_LIMITS_KMH = {'walk': (0.5, 6.0), 'run': (7.2, 18.0)}
MAX_RATE_HZ = 1000.0
_BLOCK = 32          # strides generated at a time
_STRIDE_AR = 0.3     # lag-1 autocorrelation of stride-time fluctuations


def validate(subject, task, speed_kmh, rate_hz) -> None:
    """Raise ValueError with a one-line message for bad simulation arguments."""
    if not isinstance(subject, Subject):
        raise ValueError('subject must be an ankle_sim.cohort.Subject, '
                         f'got {type(subject).__name__}')
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r} (expected one of {', '.join(TASKS)})")
    if task in SPEED_LIMITS_KMH:
        lo, hi = SPEED_LIMITS_KMH[task]
        if not (np.isfinite(speed_kmh) and lo <= speed_kmh <= hi):
            raise ValueError(f'speed_kmh={speed_kmh} out of range for {task}: [{lo}, {hi}] km/h')
    if not (np.isfinite(rate_hz) and 0.0 < rate_hz <= MAX_RATE_HZ):
        raise ValueError(f'rate_hz={rate_hz} must be in (0, {MAX_RATE_HZ:g}]')


class _Cycles:
    """Cycle (stride) sequence of one leg: start times, durations and per-cycle parameters."""

    def __init__(self):
        self.starts = np.empty(0)
        self.params: dict[str, np.ndarray] = {}

    def append(self, starts: np.ndarray, params: dict) -> None:
        self.starts = np.concatenate([self.starts, starts])
        for key, val in params.items():
            self.params[key] = np.concatenate([self.params.get(key, np.empty(0)), val])

    def covered_until(self) -> float:
        """Samples before this time can be evaluated (the next cycle's slope is known)."""
        return self.starts[-2] if len(self.starts) >= 2 else -np.inf

    def phase(self, t: np.ndarray, smooth: bool):
        """Cycle index, phase in [0, 1), phase rate [1/s] and its derivative [1/s^2] at ``t``.

        ``smooth``: cubic Hermite phase between heel strikes with slopes equal to the mean
        cadence of the adjacent strides (C1: no jump in any velocity at heel strike)."""
        k = np.searchsorted(self.starts, t, side='right') - 1
        period = self.starts[k + 1] - self.starts[k]
        x = (t - self.starts[k]) / period
        if not smooth:
            return k, x, 1.0 / period, np.zeros_like(x)
        prev = self.starts[k] - self.starts[np.maximum(k - 1, 0)]
        prev = np.where(k > 0, prev, period)
        nxt = self.starts[k + 2] - self.starts[k + 1]
        d0 = period * 2.0 / (prev + period)      # slopes in cycles per unit x
        d1 = period * 2.0 / (period + nxt)
        x2, x3 = x * x, x * x * x
        p = (-2 * x3 + 3 * x2) + (x3 - 2 * x2 + x) * d0 + (x3 - x2) * d1
        dp = (-6 * x2 + 6 * x) + (3 * x2 - 4 * x + 1) * d0 + (3 * x2 - 2 * x) * d1
        ddp = (-12 * x + 6) + (6 * x - 4) * d0 + (6 * x - 2) * d1
        return k, np.clip(p, 0.0, np.nextafter(1.0, 0.0)), dp / period, ddp / period ** 2

    def at(self, k: np.ndarray) -> dict:
        return {key: val[k] for key, val in self.params.items()}


class Simulator:
    """Streaming simulation; ``chunk(n)`` returns the next ``n`` samples as a :class:`Trial`.

    ``duration_s`` is only needed for random dropout faults (where to place them)."""

    def __init__(self, subject: Subject, task: str = 'walk', speed_kmh: float = 3.0,
                 rate_hz: float = 200.0, seed: int = 0, noise: SensorNoise | None = None,
                 faults: Faults | None = None, duration_s: float | None = None):
        validate(subject, task, speed_kmh, rate_hz)
        self.subject, self.task, self.rate_hz, self.seed = subject, task, float(rate_hz), int(seed)
        self.speed_kmh = 0.0 if task == 'sit_to_stand' else float(speed_kmh)
        self.noise = SensorNoise() if noise is None else noise
        self.faults = Faults() if faults is None else faults
        root = np.random.SeedSequence([self.seed, subject.id, TASKS.index(task)])
        gait_seq, other_seq, sensor_seq = root.spawn(3)
        self._rng = np.random.default_rng(gait_seq)
        self._rng_other = np.random.default_rng(other_seq)
        self.sensors = SensorModel(self.noise, self.faults, sensor_seq, duration_s)
        self._next = 0
        self._inst, self._other = _Cycles(), _Cycles()
        self._ar_state = 0.0
        self._base = self._nominal()

    # --------------------------------------------------------------------------------- cycles
    def _nominal(self) -> dict:
        """Trial-level shape parameters (speed and subject), before stride jitter."""
        sub = self.subject
        if self.task == 'sit_to_stand':
            return {}
        base = gait.speed_table(self.task, self.speed_kmh / 3.6)
        base['cadence'] *= sub.cadence_factor * (1.68 / sub.height_m) ** 0.5
        base['stance'] += sub.stance_offset
        return base

    def _stride_cv(self) -> float:
        """Stride-time CV: the subject's value, rising by up to 60 % towards very slow walking."""
        v = self.speed_kmh / 3.6
        slow = np.clip((1.0 - v) / (1.0 - 0.139), 0.0, 1.0) if self.task == 'walk' else 0.0
        return self.subject.stride_cv * (1.0 + 0.6 * slow)

    def _leg_params(self, rng, n: int, prosthetic: bool) -> dict:
        """Per-stride parameters of one leg (n strides) with stride-to-stride jitter."""
        sub, base = self.subject, self._base
        asym = 1.0 - sub.prosthetic_load
        P = {key: np.full(n, val) for key, val in base.items()}
        P['stance'] = P['stance'] + (-0.25 if prosthetic else 0.25) * asym + rng.normal(0, 0.006, n)
        if self.task == 'walk':
            P['grf_p1'] *= sub.grf_peak1_scale * rng.normal(1, 0.03, n)
            P['grf_p2'] *= sub.grf_peak2_scale * rng.normal(1, 0.03, n)
            P['grf_valley'] *= rng.normal(1, 0.02, n)
            P['peak_shift'] = np.full(n, gait.PUSH_OFF_PEAK_SHIFT[sub.variation])
        P['shear'] *= sub.shear_scale * rng.normal(1, 0.06, n)
        P['impact'] = sub.impact_scale * 0.5 * rng.normal(1, 0.1, n)
        P['heel'] = np.full(n, sub.heel_offset_m)
        P['toe'] = np.full(n, sub.toe_offset_m)
        r = sub.prosthetic_load
        P['share'] = np.full(n, 2 * (r if prosthetic else 1.0) / (1 + r))   # x (BW / 2)
        if self.task == 'walk':
            P['grf_valley'] *= sub.grf_valley_scale
        keys = ('ank_load', 'ank_df', 'ank_push', 'ank_swing') if self.task == 'walk' else \
            ('ank_ic', 'ank_df', 'ank_push', 'ank_swing')
        for key, scale in zip(keys, sub.ankle_key_scales):
            P[key] = P[key] * scale
        keys = ('knee_load', 'knee_mid', 'knee_to', 'knee_swing') if self.task == 'walk' else \
            ('knee_ic', 'knee_load', 'knee_to', 'knee_swing')
        for key, scale in zip(keys, sub.knee_key_scales):
            P[key] = P[key] * scale
        P['df_shift'] = np.full(n, sub.ankle_df_shift)
        P['knee_swing_shift'] = np.full(n, sub.knee_swing_shift)
        P['ankle_rom'] = sub.ankle_rom_scale * rng.normal(1, 0.04, n)
        P['ankle_offset'] = ((sub.ankle_offset_rad if prosthetic else 0.0)
                             + rng.normal(0, np.deg2rad(0.4), n))
        P['pushoff_shift'] = sub.pushoff_shift + rng.normal(0, 0.004, n)
        P['knee_scale'] = sub.knee_scale * rng.normal(1, 0.03, n)
        for i, gain in enumerate(sub.emg_gains):
            P[f'emg{i}'] = gain * rng.lognormal(0, 0.12, n)
        return P

    def _impulse_scale(self, P: dict) -> np.ndarray:
        """Scale of the vertical GRF shape so that each stride's impulse is the leg's share of the
        body weight times the stride time (steady gait: mean of F_inst + F_other = m g)."""
        n, m = len(P['stance']), 200
        u = np.tile((np.arange(m) + 0.5) / m, n)
        Pu = {key: np.repeat(val, m) for key, val in P.items()}
        mean_shape = gait.vertical_grf_shape(self.task, u, Pu).reshape(n, m).mean(axis=1)
        return 0.5 * P['share'] / (P['stance'] * mean_shape)

    def _sts_params(self, rng, n: int) -> dict:
        sub = self.subject
        clip = lambda mean, std, lo, hi: np.clip(rng.normal(mean, std, n), lo, hi)  # noqa: E731
        P = {'t_rise': clip(1.75, 0.1, 1.5, 2.0), 'seat_off': clip(0.5, 0.03, 0.42, 0.58),
             't_stand': clip(2.5, 0.4, 1.5, 3.5), 't_desc': clip(1.9, 0.12, 1.6, 2.2),
             't_sit': clip(2.5, 0.4, 1.5, 3.5),
             'dz': 0.2 * sub.height_m * rng.normal(1, 0.05, n),
             'knee_sit': 90.0 + 40.0 * (sub.knee_scale - 1.0) + rng.normal(0, 1.5, n),
             'knee_stand': clip(3.0, 1.0, 0.5, 6.0),
             'ank_sit': 8.0 * sub.ankle_rom_scale + rng.normal(0, 1.0, n),
             'ank_so': 17.0 * sub.ankle_rom_scale + rng.normal(0, 1.5, n),
             'ank_stand': 2.0 + rng.normal(0, 0.8, n),
             'ankle_offset': np.full(n, sub.ankle_offset_rad),
             'seated_feet': np.full(n, sub.seated_load),
             'cop_stand': np.full(n, 0.9 * sub.heel_offset_m)}
        for i, gain in enumerate(sub.emg_gains):
            P[f'emg{i}'] = gain * rng.lognormal(0, 0.12, n)
        P['cycle'] = P['t_rise'] + P['t_stand'] + P['t_desc'] + P['t_sit']
        return P

    def _extend(self) -> None:
        """Generate the next block of cycles of both legs (always the same blocks, in order, so
        the result does not depend on how the trial is chunked)."""
        rng, first = self._rng, len(self._inst.starts) == 0
        if self.task == 'sit_to_stand':
            P = self._sts_params(rng, _BLOCK)
            periods = P['cycle']
            if first:   # the trial starts somewhere in the seated phase
                start = -rng.uniform(0.55, 0.95) * periods[0]
        else:
            nominal = 120.0 / self._base['cadence']
            e = np.empty(_BLOCK)
            for i in range(_BLOCK):   # AR(1) stride-time fluctuation, unit variance
                self._ar_state = (_STRIDE_AR * self._ar_state
                                  + np.sqrt(1 - _STRIDE_AR ** 2) * rng.standard_normal())
                e[i] = self._ar_state
            periods = nominal * (1.0 + self._stride_cv() * e)
            P = self._leg_params(rng, _BLOCK, prosthetic=True)
            if first:   # random phase at t = 0, two strides of history
                start = -(2.0 + rng.uniform()) * nominal
        if first:
            knots = start + np.concatenate([[0.0], np.cumsum(periods)])
        else:
            knots = self._inst.starts[-1] + np.cumsum(periods)
        self._inst.append(knots, P)
        if self.task == 'sit_to_stand':
            return
        # other leg: heel strike about half a stride later (own variability, step asymmetry)
        inst = self._inst.starts
        k0, k1 = len(self._other.starts), len(inst) - 1
        frac = 0.5 + self.subject.step_asymmetry + self._rng_other.normal(0, 0.008, k1 - k0)
        knots = inst[k0:k1] + frac * np.diff(inst[k0:k1 + 1])
        n_new = k1 - 1 - len(self._other.params.get('stance', ()))
        self._other.append(knots, self._leg_params(self._rng_other, n_new, prosthetic=False))
        self._hand_over()

    def _hand_over(self) -> None:
        """Double-support intervals and impulse scale of the strides generated last.

        Each leg loads from its heel strike until the other leg's toe-off and unloads from the
        other leg's heel strike until its own toe-off; ``load`` / ``unload`` are these intervals
        as fractions of the leg's stance, so that the two legs' vertical forces hand the body
        weight over during the same time."""
        inst, other = self._inst, self._other
        ti, to = inst.starts, other.starts
        si, so = inst.params['stance'], other.params['stance']
        Ti, To = np.diff(ti), np.diff(to)
        toe_i, toe_o = ti[:-1] + si * Ti, to[:-1] + so * To       # toe-off times
        k = np.arange(len(inst.params.get('load', ())), len(si))
        prev = np.maximum(k - 1, 0)
        load = np.where(k > 0, (toe_o[prev] - ti[k]) / (si[k] * Ti[k]), (si[k] - 0.5) / si[k])
        self._set(inst, k, load, (toe_i[k] - to[k]) / (si[k] * Ti[k]))
        j = np.arange(len(other.params.get('load', ())), len(so))
        self._set(other, j, (toe_i[j] - to[j]) / (so[j] * To[j]),
                  (toe_o[j] - ti[j + 1]) / (so[j] * To[j]))

    def _set(self, leg: _Cycles, idx: np.ndarray, load: np.ndarray, unload: np.ndarray) -> None:
        """Append hand-over intervals and the impulse scale for strides ``idx`` of ``leg``."""
        if not len(idx):
            return
        derived = ('load', 'unload', 'grf_scale')
        P = {key: val[idx] for key, val in leg.params.items() if key not in derived}
        P['load'], P['unload'] = np.clip(load, 0.05, 0.45), np.clip(unload, 0.05, 0.45)
        P['grf_scale'] = self._impulse_scale(P)
        for key in derived:
            leg.params[key] = np.concatenate([leg.params.get(key, np.empty(0)), P[key]])

    # --------------------------------------------------------------------------------- samples
    def chunk(self, n: int) -> Trial:
        """The next ``n`` samples (continuous with the previous chunks)."""
        if n < 0:
            raise ValueError(f'chunk size must be >= 0, got {n}')
        t = (self._next + np.arange(n)) / self.rate_hz
        self._next += n
        t_end = t[-1] if n else 0.0
        legs = (self._inst,) if self.task == 'sit_to_stand' else (self._inst, self._other)
        while any(leg.covered_until() <= t_end for leg in legs):
            self._extend()
        truth = self._sts_truth(t) if self.task == 'sit_to_stand' else self._gait_truth(t)
        sub = self.subject
        sensed = dict(truth, theta_dot=sub.gyro_gain * truth['theta_dot'],
                      grf_z=sub.force_gain * truth['grf_z'], grf_x=sub.force_gain * truth['grf_x'],
                      grf_torque=sub.force_gain * truth['grf_torque'])
        meas = self.sensors.measure(t, sensed)
        published = np.ones(n, dtype=bool)
        return Trial(
            task=self.task, speed_kmh=self.speed_kmh, subject_id=sub.id, body_mass_kg=sub.mass_kg,
            height_m=sub.height_m, cohort_seed=sub.cohort_seed, seed=self.seed, rate_hz=self.rate_hz, t=t, stamp=meas['stamp'],
            gyro_y=meas['gyro_y'], acc_z=meas['acc_z'], grf_z=meas['grf_z'], grf_x=meas['grf_x'],
            grf_torque_y=meas['grf_torque_y'], knee=meas['knee'], emg=meas['emg'],
            imu_published=published, grf_published=meas['grf_published'],
            knee_published=published.copy(), emg_published=published.copy(),
            theta=truth['theta'], theta_dot=truth['theta_dot'], ankle_moment=truth['ankle_moment'],
            grf_z_true=truth['grf_z'], grf_z_other=truth['grf_z_other'],
            grf_torque_true=truth['grf_torque'], knee_true=truth['knee'], phase=truth['phase'],
            noise_std=self.noise.stds(), faults=self.sensors.describe(),
            grf_x_true=truth['grf_x'], grf_seat=truth['grf_seat'], emg_true=truth['emg'])

    def _inverse_dynamics(self, out: dict, ddtheta: np.ndarray) -> None:
        """Actuator/muscle moment ``tau_act = I theta'' + b theta' + k theta - tau_ext`` [N m]."""
        sub = self.subject
        out['ankle_moment'] = (sub.ankle_inertia * ddtheta + sub.ankle_damping * out['theta_dot']
                               + sub.ankle_stiffness * out['theta'] - out['grf_torque'])

    def _gait_truth(self, t: np.ndarray) -> dict:
        task, weight = self.task, self.subject.mass_kg * G
        k, p, dp, ddp = self._inst.phase(t, smooth=True)
        P, Pn = self._inst.at(k), self._inst.at(k + 1)
        s = P['stance']
        # periodic signals: stance from this stride, swing blends into the next stride's shape
        w, dw, ddw = gait.smootherstep((p - s) / (1 - s))
        dw, ddw = dw / (1 - s), ddw / (1 - s) ** 2
        a = gait.angle_keypoints(task, P)
        b = gait.angle_keypoints(task, Pn)
        A, dA, ddA = gait.periodic_curve(a[0], a[1], p)
        B, dB, ddB = gait.periodic_curve(b[0], b[1], p)
        theta = A + w * (B - A)
        dtheta = dA + w * (dB - dA) + dw * (B - A)
        ddtheta = ddA + w * (ddB - ddA) + 2 * dw * (dB - dA) + ddw * (B - A)
        knee_a = gait.periodic_curve(a[2], a[3], p)[0]
        knee_b = gait.periodic_curve(b[2], b[3], p)[0]
        emg_a, emg_b = gait.emg_envelopes(task, p, P), gait.emg_envelopes(task, p, Pn)
        out = {'phase': p, 'theta': theta, 'theta_dot': dtheta * dp,
               'knee': knee_a + w * (knee_b - knee_a), 'emg': emg_a + w[:, None] * (emg_b - emg_a)}
        # stance signals of the instrumented leg
        u = p / s
        fz = weight * P['grf_scale'] * gait.vertical_grf_shape(task, u, P)
        out['grf_z'] = fz
        out['grf_x'] = weight * gait.shear_shape(task, u, P)
        out['grf_torque'] = gait.cop_position(task, u, P) * fz
        # other leg: vertical GRF only
        ko, po, _, _ = self._other.phase(t, smooth=True)
        Po = self._other.at(ko)
        out['grf_z_other'] = (weight * Po['grf_scale']
                              * gait.vertical_grf_shape(task, po / Po['stance'], Po))
        out['grf_seat'] = np.zeros_like(t)
        out['acc_z'] = (fz + out['grf_z_other']) / self.subject.mass_kg
        self._inverse_dynamics(out, ddtheta * dp ** 2 + dtheta * ddp)
        return out

    def _sts_truth(self, t: np.ndarray) -> dict:
        mass, sub = self.subject.mass_kg, self.subject
        k, p, dp, _ = self._inst.phase(t, smooth=False)
        P, Pn = self._inst.at(k), self._inst.at(k + 1)
        a = sit_to_stand.signals(p, P, mass)
        b = sit_to_stand.signals(p, Pn, mass)
        seated_from = sit_to_stand.cycle_times(P)[4] / P['cycle']
        w, dw, ddw = gait.smootherstep((p - seated_from) / (1 - seated_from))
        dw, ddw = dw / (1 - seated_from), ddw / (1 - seated_from) ** 2
        blend = {key: a[key] + (w[:, None] if a[key].ndim == 2 else w) * (b[key] - a[key])
                 for key in ('theta', 'knee', 'emg', 'cop', 'shear')}
        dtheta = a['dtheta'] + w * (b['dtheta'] - a['dtheta']) + dw * (b['theta'] - a['theta'])
        ddtheta = (a['ddtheta'] + w * (b['ddtheta'] - a['ddtheta'])
                   + 2 * dw * (b['dtheta'] - a['dtheta']) + ddw * (b['theta'] - a['theta']))
        share = sub.prosthetic_load / (1 + sub.prosthetic_load)
        fz = share * a['feet']
        out = {'phase': p, 'theta': blend['theta'], 'theta_dot': dtheta * dp, 'knee': blend['knee'],
               'emg': blend['emg'], 'grf_z': fz, 'grf_z_other': a['feet'] - fz,
               'grf_x': blend['shear'] * mass * G, 'grf_torque': blend['cop'] * fz,
               'grf_seat': a['seat'], 'acc_z': a['acc_z']}
        self._inverse_dynamics(out, ddtheta * dp ** 2)
        return out


def simulate_trial(subject: Subject, task: str = 'walk', speed_kmh: float = 3.0,
                   duration_s: float = 30.0, rate_hz: float = 200.0, seed: int = 0,
                   noise: SensorNoise | None = None, faults: Faults | None = None) -> Trial:
    """One trial of ``duration_s`` seconds at ``rate_hz`` (``round(duration_s * rate_hz)`` samples).

    ``speed_kmh``: walk 0.5-6, run 7.2-18 (2-5 m/s), ignored for sit_to_stand.
    ``noise=None``: default :class:`SensorNoise`; ``faults=None``: no faults."""
    validate(subject, task, speed_kmh, rate_hz)
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f'duration_s={duration_s} must be a positive number of seconds')
    sim = Simulator(subject, task, speed_kmh, rate_hz, seed, noise, faults, duration_s=duration_s)
    return sim.chunk(int(round(duration_s * rate_hz)))
