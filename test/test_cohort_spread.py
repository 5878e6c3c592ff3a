"""The broad cohort's between-subject spread (issue 13; docs/simulator.md, "Broad cohort").

Simulated data only, except the last test, which scores the development set's real strides and
skips when ../shared/real-gait is absent. The real figures the bounds come from were measured by
``bench/cohort_spread.py`` (6 Schreiber C4 adults): spread ankle 3.32 deg, knee 4.84 deg, vGRF
0.074 BW, stance fraction 0.648; the targets are spread ratios >= 0.8, stance within 0.02 and
mean curves correlated r >= 0.9.
"""
import sys
from pathlib import Path

import numpy as np
import pytest

from ankle_sim import cohort_stats as cs
from ankle_sim.cohort import get_subject, make_cohort

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / 'shared' / 'real-gait'
REAL_SPREAD = {'ankle': 3.32, 'knee': 4.84, 'grf': 0.074}   # bench/cohort_spread.py, dev set
REAL_STANCE = 0.648
REAL_UNLOADING = 0.244    # push-off peak to toe-off, fraction of the stance
SPEEDS_KMH = (5.2, 4.3, 3.3, 4.1, 3.6, 4.6)                  # the six real C4 speeds


@pytest.fixture(scope='module')
def strides():
    return {v: cs.simulated_strides(SPEEDS_KMH, seed=501, n_per_speed=6, variation=v)
            for v in ('paper', 'broad')}


def test_broad_spread_reaches_the_real_spread(strides):
    # measured on seed 500, 48 subjects: ankle 2.94, knee 4.54 deg, vGRF 0.086 BW (ratios
    # 0.89, 0.94, 1.16); the paper cohort's: 1.60, 2.35, 0.074 (0.48, 0.49, 1.00)
    broad = cs.summary(strides['broad'])
    for signal, real in REAL_SPREAD.items():
        assert broad[f'spread_{signal}'] >= 0.8 * real, signal
        assert broad[f'spread_{signal}'] <= 1.6 * real, signal     # broad, not arbitrary


def test_paper_cohort_is_the_narrow_one(strides):
    paper, broad = cs.summary(strides['paper']), cs.summary(strides['broad'])
    assert paper['spread_ankle'] < 0.7 * REAL_SPREAD['ankle']       # measured 0.48 of it
    for signal in ('ankle', 'knee'):
        assert broad[f'spread_{signal}'] > 1.5 * paper[f'spread_{signal}'], signal


def test_broad_stance_and_mean_shapes(strides):
    broad, paper = strides['broad'], strides['paper']
    # measured 0.636 (paper cohort 0.611)
    assert abs(cs.summary(broad)['stance_mean'] - REAL_STANCE) <= 0.02
    # the unloading after the push-off peak: measured 0.244-0.245 on seeds 500-502; the paper
    # cohort's, its push-off peak earlier by gait.PUSH_OFF_PEAK_SHIFT, 0.254 / 0.240 / 0.243
    # (0.214 / 0.200 on seeds 500 / 501 without it)
    for cohort in (broad, paper):
        assert abs(cs.summary(cohort)['unloading_mean'] - REAL_UNLOADING) <= 0.02
    # the mean curves keep the paper cohort's (literature) shapes; the broad mean is smoother
    # (timing varies more) and its push-off later (longer stance): measured r 0.88-0.92 (ankle),
    # 0.97-0.98 (knee, vGRF) on seeds 500 and 501
    for signal in cs.SIGNALS:
        assert cs.mean_curve_r(broad, paper, signal) >= 0.85, signal
    # each person's ranges of motion stay those of the literature table: measured within 4 %
    for signal in ('ankle', 'knee', 'grf'):
        rom_b, rom_p = (np.mean([np.nanmax(r['curves'][signal]) - np.nanmin(r['curves'][signal])
                                 for r in s]) for s in (broad, paper))
        assert abs(rom_b / rom_p - 1.0) <= 0.1, (signal, rom_b, rom_p)


def test_broad_keeps_the_person_and_paper_is_unchanged():
    paper, broad = make_cohort(13), make_cohort(13, variation='broad')
    for p, b in zip(paper, broad):
        assert (b.height_m, b.mass_kg, b.age, b.variation) == (p.height_m, p.mass_kg, p.age, 'broad')
        assert p.variation == 'paper' and p.ankle_key_scales == (1.0,) * 4 and p.gyro_gain == 1.0
    assert get_subject(5, seed=3, variation='broad') == make_cohort(6, 3, 'broad')[5]
    with pytest.raises(ValueError, match='unknown cohort variation'):
        make_cohort(2, variation='wide')


def test_against_the_real_development_strides(tmp_path):
    if not (REAL / 'schreiber2019').is_dir():
        pytest.skip(f'the development set {REAL} is absent (a clone without ../shared/real-gait)')
    from ankle_estimator.labdata.cli import main as ankle_import
    sys.path.insert(0, str(ROOT / 'bench'))
    from cohort_spread import real_strides
    assert ankle_import([str(REAL / 'schreiber2019'), '--out', str(tmp_path)]) == 0
    real, speeds = real_strides(tmp_path, 'C4')
    assert len(real) == 6
    sim = cs.simulated_strides(speeds, seed=502, n_per_speed=6, variation='broad')
    rs, ss = cs.summary(real), cs.summary(sim)
    for signal in cs.SIGNALS:
        assert ss[f'spread_{signal}'] >= 0.8 * rs[f'spread_{signal}'], signal
        assert cs.mean_curve_r(real, sim, signal) >= 0.9, signal
    assert abs(ss['stance_mean'] - rs['stance_mean']) <= 0.02
    assert np.isclose(rs['spread_ankle'], REAL_SPREAD['ankle'], atol=0.01)
    assert np.isclose(rs['unloading_mean'], REAL_UNLOADING, atol=0.001)
    assert abs(ss['unloading_mean'] - rs['unloading_mean']) <= 0.02


def test_the_paper_cohorts_push_off_peak_moves_the_unloading(strides, monkeypatch):
    """Without gait.PUSH_OFF_PEAK_SHIFT the paper cohort's unloading is short of the real adults'
    (the shape before issue 13: 0.200 on seed 501); with it, near theirs."""
    import ankle_sim.gait as gait
    with_shift = cs.summary(strides['paper'])['unloading_mean']
    monkeypatch.setitem(gait.PUSH_OFF_PEAK_SHIFT, 'paper', 0.0)
    without = cs.summary(cs.simulated_strides(SPEEDS_KMH, seed=501, n_per_speed=6))['unloading_mean']
    assert without < REAL_UNLOADING - 0.03 and abs(with_shift - REAL_UNLOADING) <= 0.02
