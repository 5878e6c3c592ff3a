"""Fixtures and settings shared by several test files.

ROS domain ids (each test that opens ROS has its own, within 0-101: above 101 the DDS ports fall
into Linux's ephemeral range). Fixed ids: test_colcon_build 3; test_sim_node 40-48;
test_hybrid_node 60, 70, 71, 95; test_node_faults 90-92; test_file_errors 100, 101. The
:func:`ros_domain_id` fixture hands out the others from :data:`FIXTURE_DOMAIN_IDS`.

Subjects: :data:`SUITE_COHORT_SEED` is the cohort of the suite's accuracy tests, a cohort no
model was trained, tuned or published on (training: seed 0; the sidecars' test subjects: 1;
variance calibration: 2; the published test set of docs/results.md: 1000; the validation
subjects the hybrid was tuned on: 2000; docs/hybrid.md's beyond-the-cohort gait: 3000;
docs/lstm.md's example: 7; test_recorded_bags: 4242).

Hypothesis: with ``CI=true`` in the environment the ``ci`` profile runs, derandomized (the same
examples on every run, so that a red CI run is a code change, not a new draw).

SIGINT: a suite started as a background job of a non-interactive shell (``make test &``,
``nohup``) inherits SIGINT ignored, and so would every tool the tests start, so the tests of
Ctrl-C would see it ignored: the suite restores Python's handler, which its children then
receive as the default disposition.

lark (which rosidl imports with the first message type) imports the deprecated ``sre_parse``:
pytest.ini ignores that warning, but a ``-W error`` given on the command line comes after the
ini's filters and would turn it into a collection error, so lark is imported here first with
the warning ignored (a module warns once, when it is first imported).
"""
import os
import signal
import warnings

import pytest
from hypothesis import settings

SUITE_COHORT_SEED = 5000

#: ids the ros_domain_id fixture hands out (disjoint from the fixed ones above and from 20-39,
#: 50-59, 72-79, 80-89, which other test files use)
FIXTURE_DOMAIN_IDS = tuple(i for i in range(0, 20) if i != 3) + (93, 94, 96, 97, 98, 99)
_domain_ids = iter(FIXTURE_DOMAIN_IDS)

with warnings.catch_warnings():
    warnings.simplefilter('ignore', DeprecationWarning)
    import lark  # noqa: F401

if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

settings.register_profile('ci', derandomize=True, database=None, print_blob=True)
if os.environ.get('CI', '').lower() in ('1', 'true', 'yes'):
    settings.load_profile('ci')


@pytest.fixture
def ros_domain_id() -> int:
    """A ROS domain id no other test of this run uses (each id is handed out once)."""
    domain = next(_domain_ids, None)
    if domain is None:
        pytest.fail('conftest.FIXTURE_DOMAIN_IDS: every id is taken; add ids (0-101, unused)')
    return domain


@pytest.fixture
def one_torch_thread():
    """Small LSTMs and the filter's tiny batched ops (the Cholesky above all) run fastest on one
    torch thread; several threads stall on a shared, busy CPU."""
    import torch
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
