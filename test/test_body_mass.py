"""The online body-mass estimator shared by the filters and the LSTM."""
import numpy as np
import pytest

from ankle_estimator.core.body_mass import BodyMassEstimator
from ankle_estimator.contract import G
from ankle_sim.cohort import get_subject
from ankle_sim.simulate import simulate_trial


def feed(est, trial, t0=0.0):
    for i in range(trial.n):
        est.add(float(trial.grf_z[i]), float(trial.acc_z[i]), t0 + float(trial.stamp[i]))


@pytest.fixture(scope='module')
def walk():
    return simulate_trial(get_subject(2), 'walk', 3.0, duration_s=20.0, seed=3)


def test_walking_gives_the_mass_within_one_percent(walk):
    est = BodyMassEstimator(None, prior_kg=90.0)
    assert est.source == 'prior' and est.value == 90.0
    feed(est, walk)
    assert est.source == 'estimated'
    assert est.value == pytest.approx(walk.body_mass_kg, rel=0.01)


def test_standing_on_both_feet_keeps_the_estimate(walk):
    """Without swing (both feet loaded, e.g. sit-to-stand) the ratio F_z / acc_z is only the
    leg's share: it must not pull the estimate down."""
    est = BodyMassEstimator(None, prior_kg=90.0)
    feed(est, walk)
    walking = est.value
    for i in range(4000):
        est.add(0.5 * walking * G, G, walk.stamp[-1] + 3.0 + i / 200)
    assert est.value == walking
    sitting = simulate_trial(get_subject(2), 'sit_to_stand', duration_s=20.0, seed=3)
    fresh = BodyMassEstimator(None, prior_kg=90.0)
    feed(fresh, sitting)
    assert fresh.source == 'prior' and fresh.value == 90.0


def test_given_mass_is_kept_and_reset_forgets(walk):
    fixed = BodyMassEstimator(81.0, prior_kg=70.0)
    feed(fixed, walk)
    assert (fixed.value, fixed.source) == (81.0, 'config')
    est = BodyMassEstimator(None, prior_kg=70.0)
    feed(est, walk)
    est.reset()
    assert (est.value, est.source) == (70.0, 'prior')


@pytest.mark.parametrize('cluster_min', [0, 10])
def test_absurd_ratios_are_ignored(cluster_min):
    est = BodyMassEstimator(None, prior_kg=70.0, min_samples=10, every=10, cluster_min=cluster_min)
    for i in range(50):
        est.add(0.0, G, i * 0.005)                       # swing
        est.add(5000.0, 0.6 * G, i * 0.005 + 0.001)     # ratio 850 kg: outside 20-200 kg
    assert est.value == 70.0 and np.isfinite(est.value)


def _first_stance(trial):
    """Samples of the trial up to the end of its first whole stance after a swing."""
    loaded = trial.grf_z > 0.05 * trial.body_mass_kg * G
    swing = np.flatnonzero(~loaded)
    start = swing[0]
    stance = start + np.flatnonzero(loaded[start:])[0]
    end = stance + np.flatnonzero(~loaded[stance:])[0]
    return end


def test_one_stance_is_enough(walk):
    """A lab walkway gives one stance on the force plate before a dropout: its single support
    (the cluster) sets the mass, not the prior."""
    est = BodyMassEstimator(None, prior_kg=90.0)
    end = _first_stance(walk)
    for i in range(end):
        est.add(float(walk.grf_z[i]), float(walk.acc_z[i]), float(walk.stamp[i]))
    assert est.source == 'estimated'
    assert est.value == pytest.approx(walk.body_mass_kg, rel=0.02)


def test_a_cluster_below_single_support_is_not_the_mass():
    """Single support is the top of the ratios: a cluster with many ratios above it (e.g. a
    slow walk's long, even double support) does not converge the estimate."""
    est = BodyMassEstimator(None, prior_kg=70.0)
    est.add(0.0, G, 0.0)                                 # a swing: stepping
    t = iter(0.01 + 0.005 * np.arange(200))
    for share in np.linspace(0.5, 0.8, 20):              # loading: spread ratios, no cluster
        est.add(share * 80.0 * G, G, next(t))
    for _ in range(30):                                  # 40 % of 80 kg on this leg, held
        est.add(0.4 * 80.0 * G, G, next(t))
    assert (est.source, est.value) == ('prior', 70.0)
    for _ in range(40):                                  # single support: the cluster at 80 kg
        est.add(80.0 * G, G, next(t))
    assert est.source == 'estimated' and est.value == pytest.approx(80.0)


def test_without_a_cluster_the_search_backs_off_and_a_later_cluster_still_counts(monkeypatch):
    """Ratios that never form a cluster at the top (half of them 40 kg, half spread above):
    searched every ``search_every`` loaded samples for the first ``window`` of them, then only
    every ``every``; a cluster that forms later still converges the estimate."""
    searches = []
    cluster = BodyMassEstimator._cluster
    monkeypatch.setattr(BodyMassEstimator, '_cluster',
                        staticmethod(lambda ratios: searches.append(1) or cluster(ratios)))
    est = BodyMassEstimator(None, prior_kg=70.0, window=1000, min_samples=20, every=100,
                            search_every=10)
    t = iter(0.005 * np.arange(10000))
    spread = iter(np.tile(np.linspace(60.0, 150.0, 50), 100))
    for i in range(3000):
        est.add(0.0, G, next(t))                          # a swing before each loaded sample
        est.add((40.0 if i % 2 else next(spread)) * G, G, next(t))
        if i + 1 == 1000:
            assert len(searches) == 99                    # every 10th from the 20th to the 1000th
    assert est.source == 'prior' and len(searches) == 99 + 20
    for _ in range(1000):                                 # single support: a cluster at 80 kg
        est.add(80.0 * G, G, next(t))
    assert est.source == 'estimated' and est.value == pytest.approx(80.0)
