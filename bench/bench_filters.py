"""Model-based filters: time per step and accuracy on simulated walks.

Speed, side by side in one run: microseconds per step of the KF, EKF, UKF with the filterpy
backend and UKF with the numpy FastUKF backend, (a) for the filter core alone (predict + the
step's two updates: gyro, force, accelerometer, angle prior, then the GRF moment) and (b) for
the whole estimator step (validation, gating, bounds, health). Best of ``--repeat`` runs, since
the 2-core machine is shared: CPU time of this process, and the load average is printed.

Accuracy: walks at 1, 3 and 5 km/h of subjects the filters were not tuned on (cohort seed 1),
with force-sensor dropout windows. Normalized RMSE = RMSE / range of the truth in the trial
(ankle_estimator.core.metrics); the ankle angle also offset-free (mean error removed). The first
``--settle`` seconds (filter start-up, body-mass estimate converging) are not scored.

    .venv/bin/python bench/bench_filters.py [--subjects 4] [--duration 30] [--repeat 3]
"""
import argparse
import os
import time

import numpy as np

from ankle_estimator.core import metrics
from ankle_estimator.core.filters import (FastUKF, FilterConfig, FilterpyUKF, make_estimator, measurements_from_trial,
                                     run_estimator)
from ankle_sim.cohort import get_subject
from ankle_sim.sensors import Faults
from ankle_sim.simulate import simulate_trial

VARIANTS = (('kf', {}), ('ekf', {}), ('ukf-filterpy', {'ukf_backend': 'filterpy'}), ('ukf-fast', {}))
SPEEDS = (1.0, 3.0, 5.0)
DROPOUTS = [(8.0, 11.0), (18.0, 21.0)]


def best_of(repeat, fn):
    """Best of ``repeat`` runs of CPU time (time.process_time: less disturbed by the other
    processes sharing the cores than wall time) per step, in microseconds."""
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        n = fn()
        times.append((time.process_time() - t0) / n)
    return 1e6 * min(times)


def core_inputs(measurements, cfg, mass):
    """The (dt, linear batch, nonlinear batch) of every step, as the estimator builds them."""
    out, last = [], None
    for m in measurements:
        dt = 0.0 if last is None else m.stamp - last
        last = m.stamp
        s = cfg.load_share
        names = ['gyro', 'theta', 'acc_load']
        z = [m.gyro_y, cfg.theta_eq_rad, s * mass * m.acc_z]
        r = [cfg.gyro_std ** 2, cfg.theta_prior_density / max(dt, 1e-3),
             (cfg.load_share_std * mass * m.acc_z) ** 2 + (s * mass * cfg.acc_std) ** 2]
        nonlin = None
        if m.grf_z is not None:
            names.append('grf')
            z.append(m.grf_z)
            r.append(cfg.grf_std ** 2)
            nonlin = (['grf_torque'], np.array([m.grf_torque_y]), np.array([cfg.grf_torque_std ** 2]))
        out.append((dt, (names, np.array(z), np.array(r)), nonlin))
    return out


def time_core(name, kw, inputs):
    est = make_estimator(name.split('-')[0], **kw)
    core = est.core

    def run():
        for dt, lin, nonlin in inputs:
            if dt > 0:
                core.predict(dt)
            core.update(*lin)
            if nonlin is not None:
                if name == 'kf':       # the KF fuses the converted lever arm instead
                    core.update(['r_cop'], nonlin[1] / max(lin[1][-1], 50.0), nonlin[2])
                else:
                    core.update(*nonlin)
            core.ensure_spd()
        return len(inputs)
    return run


def time_estimator(name, kw, measurements):
    est = make_estimator(name.split('-')[0], **kw)

    def run():
        est.reset()
        for m in measurements:
            est.step(m)
        return len(measurements)
    return run


def reference_workload(repeat):
    """common.md's figure (filterpy predict + update, 3 states, ~165 us): a 3-state
    [theta, theta_dot, F_z] model with gyro and force sensor, one joint update per step."""
    F = np.array([[1.0, 0.005, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    Q = np.diag([1e-8, 0.25, 1.5e4])
    rows = {'gyro': np.array([0.0, 1.0, 0.0]), 'grf': np.array([0.0, 0.0, 1.0])}
    rng = np.random.default_rng(0)
    zs = [np.array([rng.normal(0, 1), rng.uniform(0, 800)]) for _ in range(2000)]
    r = np.array([0.025 ** 2, 3.5 ** 2])

    def fx(X, dt):
        return X @ F.T

    def make(cls, **kw):
        core = cls(3, fx, lambda dt: Q, np.zeros(3), np.diag([0.02, 1.0, 4e5]), **kw)
        for name, row in rows.items():
            core.register(name, lambda X, row=row: X @ row, row if cls is FastUKF and kw else None)
        return core

    out = {}
    affine = {'transition': lambda dt: (F, np.zeros(3))}
    for label, cls, kw in (('filterpy', FilterpyUKF, {}), ('FastUKF, sigma points', FastUKF, {}),
                           ('FastUKF, closed form (affine model)', FastUKF, affine)):
        core = make(cls, **kw)

        def run():
            for z in zs:
                core.predict(0.005)
                core.update(('gyro', 'grf'), z, r)
            return len(zs)
        out[label] = best_of(repeat, run)
    return out


def speed(repeat):
    tr = simulate_trial(get_subject(0, seed=1), 'walk', 3.0, duration_s=10.0, rate_hz=200, seed=5)
    ms = measurements_from_trial(tr)
    inputs = core_inputs(ms, FilterConfig(), tr.body_mass_kg)
    A = np.eye(5)
    matmul = best_of(repeat, lambda: [A @ A for _ in range(20000)] and 20000)
    print(f'load average at start: {os.getloadavg()[0]:.2f} (2 cores); one 5x5 numpy matmul takes '
          f'{matmul:.2f} us here (about 0.7 us on an idle core)')
    print('\nThis model (5 states, two updates per step), CPU us per step:')
    print('| filter | core | estimator step |\n|---|---|---|')
    for name, kw in VARIANTS:
        core = best_of(repeat, time_core(name, kw, inputs))
        full = best_of(repeat, time_estimator(name, kw, ms))
        print(f'| {name} | {core:.1f} | {full:.1f} |', flush=True)
    print('\nReference workload (3 states, gyro + force, one update per step), CPU us per step:')
    print('| UKF | predict + update |\n|---|---|')
    for label, us in reference_workload(repeat).items():
        print(f'| {label} | {us:.1f} |')


def score(trial, result, settle_s):
    keep = trial.t >= settle_s
    on, drop = keep & trial.grf_published, keep & ~trial.grf_published
    bias = np.mean(result['theta'][keep] - trial.theta[keep])
    return {
        'theta_offfree': metrics.offset_free_nrmse_pct(trial.theta, result['theta'], keep),
        'theta': metrics.nrmse_pct(trial.theta, result['theta'], keep),
        'theta_dot': metrics.nrmse_pct(trial.theta_dot, result['theta_dot'], keep),
        'grf_on': metrics.nrmse_pct(trial.grf_z_true, result['grf_z'], on),
        'grf_drop': metrics.nrmse_pct(trial.grf_z_true, result['grf_z'], drop),
        'torque_on': metrics.nrmse_pct(trial.ankle_moment, result['torque'], on),
        'torque_drop': metrics.nrmse_pct(trial.ankle_moment, result['torque'], drop),
        'r2_theta': metrics.r2(trial.theta, result['theta'] - bias, keep),
        'r2_grf_on': metrics.r2(trial.grf_z_true, result['grf_z'], on),
        'cov95_theta': metrics.coverage_95(trial.theta, result['theta'], result['std_theta'], keep),
        'cov95_theta_offfree': metrics.coverage_95(trial.theta, result['theta'] - bias, result['std_theta'], keep),
        'cov95_grf_on': metrics.coverage_95(trial.grf_z_true, result['grf_z'], result['std_grf_z'], on),
    }


def accuracy(n_subjects, duration_s, settle_s):
    keys = None
    rows = {}
    for speed_kmh in SPEEDS:
        trials = [simulate_trial(get_subject(i, seed=1), 'walk', speed_kmh, duration_s=duration_s, rate_hz=200,
                                 seed=10 + i, faults=Faults(dropout_windows=DROPOUTS)) for i in range(n_subjects)]
        data = [(tr, measurements_from_trial(tr)) for tr in trials]
        for name in ('kf', 'ekf', 'ukf'):
            scores = []
            for tr, ms in data:
                est = make_estimator(name)
                scores.append(score(tr, run_estimator(est, ms), settle_s))
                scores[-1]['mass_err_kg'] = est.health['body_mass_kg'] - tr.body_mass_kg
            keys = list(scores[0])
            rows[(speed_kmh, name)] = {k: float(np.mean([s[k] for s in scores])) for k in keys}
    print(f'\nAccuracy, mean over {n_subjects} unseen subjects (cohort seed 1), {duration_s:.0f} s walks, '
          f'dropouts {DROPOUTS} s, scored after {settle_s:.0f} s. NRMSE in %:')
    print('| speed | filter | ' + ' | '.join(keys) + ' |\n|' + '---|' * (len(keys) + 2))
    for (speed_kmh, name), row in rows.items():
        print(f'| {speed_kmh:.0f} km/h | {name} | ' + ' | '.join(f'{row[k]:.3g}' for k in keys) + ' |')


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--subjects', type=int, default=4, help='unseen subjects per speed')
    ap.add_argument('--duration', type=float, default=30.0, help='trial length [s]')
    ap.add_argument('--settle', type=float, default=3.0, help='seconds not scored at the start')
    ap.add_argument('--repeat', type=int, default=3, help='timing repetitions (best is reported)')
    ap.add_argument('--skip-accuracy', action='store_true')
    args = ap.parse_args(argv)
    if args.subjects < 1 or args.duration <= max(DROPOUTS[-1][1], args.settle) or args.repeat < 1:
        ap.error(f'need --subjects >= 1, --repeat >= 1 and --duration > {DROPOUTS[-1][1]} s')
    speed(args.repeat)
    if not args.skip_accuracy:
        accuracy(args.subjects, args.duration, args.settle)


if __name__ == '__main__':
    main()
