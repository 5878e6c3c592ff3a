"""Native (C) vs Python backend: microseconds per estimator step of 'hybrid' and 'ukf'.

Both backends of each estimator step through the same 30 s 200 Hz simulated walk (one random
force dropout); reported is the best of ``--repeat`` runs of CPU time per sample (process_time:
less disturbed by the other processes on the shared cores than wall time), all-in: the Python
call, reading the Measurement, the step, building the Estimate. The load average is printed.
``no memory``: the hybrid with ``stride_memory=False`` (its memory and third LSTM step left out).

The second table is the same walk with 0.1 ms of stamp jitter: every dt is new, so at every
step the native backend calls Python's ProcessModel for F(dt), u(dt), Q(dt) (without jitter it
does so once per distinct dt).

    .venv/bin/python bench/bench_native.py [--repeat 5] [--duration 30]
"""
import argparse
import os

from bench_filters import best_of

from ankle_estimator.core.factory import make_estimator
from ankle_estimator.core.filters.estimators import measurements_from_trial
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial


def us_per_sample(estimator, measurements, repeat: int) -> float:
    """Best of ``repeat`` runs (after a reset each) of CPU time per step [us]."""
    def run():
        estimator.reset()
        step = estimator.step
        for m in measurements:
            step(m)
        return len(measurements)
    return best_of(repeat, run)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=5, help='runs per backend, the best counts')
    parser.add_argument('--duration', type=float, default=30.0, help='walk duration [s]')
    args = parser.parse_args(argv)
    for jitter_s in (0.0, 1e-4):
        trial = simulate_trial(get_subject(0), 'walk', 3.0, duration_s=args.duration, rate_hz=200.0,
                               seed=5, faults=Faults(random_dropouts=1, jitter_s=jitter_s))
        measurements = measurements_from_trial(trial)
        print(f'\n{len(measurements)} samples ({args.duration:g} s at 200 Hz, stamp jitter '
              f'{jitter_s * 1e3:g} ms), best of {args.repeat}, load average {os.getloadavg()[0]:.2f}')
        print(f'{"estimator":12s} {"python [us]":>10s} {"native [us]":>12s} {"speed-up":>9s}')
        for label, name, over in (('hybrid', 'hybrid', {}), ('  no memory', 'hybrid', {'stride_memory': False}),
                                  ('ukf', 'ukf', {})):
            python, native = (us_per_sample(make_estimator(name, backend=b, **over), measurements, args.repeat)
                              for b in ('python', 'native'))
            print(f'{label:12s} {python:10.1f} {native:12.2f} {python / native:8.1f}x')


if __name__ == '__main__':
    main()
