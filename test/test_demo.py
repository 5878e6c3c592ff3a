"""ankle_demo without ROS: its scoring of a recorded bag (every estimator replayed on equal
terms, the 95 % coverage), its plot and what it says about its subject (issue 16, item 15)."""
import struct

import numpy as np

from ankle_estimator.core.lstm.io import default_model_path, load_model
from ankle_estimator.evaluation import demo
from ankle_estimator.io.bags import write_trial_bag
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial


def _png_dpi(path) -> float:
    data = path.read_bytes()
    at = data.index(b'pHYs')
    x_per_m, _, unit = struct.unpack('>IIB', data[at + 4:at + 13])
    assert unit == 1
    return x_per_m * 0.0254


def test_the_default_subject_is_one_no_model_was_trained_on():
    trained_on = load_model(default_model_path('IV')).meta['training']['data']['subjects']
    assert demo.DEFAULT_SUBJECT not in trained_on
    assert 'no shipped model was trained on this person' in demo.subject_note(demo.DEFAULT_SUBJECT)
    note = demo.subject_note(3)
    assert 'TRAINING subject' in note and "trail the UKF's" in note
    lo, hi = demo.DOMAIN_IDS
    assert 0 <= lo <= hi <= 101


def test_every_estimator_is_replayed_on_the_same_data_with_its_coverage(tmp_path):
    trial = simulate_trial(get_subject(demo.DEFAULT_SUBJECT), 'walk', 3.0, 8.0, 200.0, seed=4,
                           faults=Faults(dropout_windows=[(4.0, 6.0)]))
    bag = write_trial_bag(tmp_path / 'bag', trial)           # no live estimates in it
    table, n = demo.score(bag, tmp_path)
    rows = {row[0]: row[1:] for row in table}
    assert n == trial.n
    assert list(rows) == [f'{name} (replayed)' for name in demo.REPLAYED] + [demo.LIVE]
    for name in demo.REPLAYED:
        count, *scores, cover_theta, cover_grf = rows[f'{name} (replayed)']
        assert count == trial.n and all(np.isfinite(scores))
        assert 0.5 <= cover_theta <= 1.0 and 0.5 <= cover_grf <= 1.0
    assert rows[demo.LIVE][0] == 0 and np.isnan(rows[demo.LIVE][-1])
    hybrid, ukf = rows['hybrid (replayed)'], rows['ukf (replayed)']
    assert hybrid[4] < ukf[4] / 5              # F_z with the sensor off: the LSTM carries it
    assert _png_dpi(tmp_path / 'demo.png') >= 120
