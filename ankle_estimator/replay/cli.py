"""ankle_replay: run the node's estimator over a recorded bag and write its outputs as a bag.

``ankle_replay IN OUT [--estimator NAME] [--input-case C] [--model PATH] [--calibration CAL]
[--namespace NS] [--body-mass KG] [--params-file YAML] [--match stamp|log] [--no-progress]``

The replay itself is :func:`ankle_estimator.replay.pipeline.replay_bagdata` (see its module);
this is the command line and the output bag (:mod:`ankle_estimator.io.estimate_bag`).
"""
import argparse
import contextlib
import gc
import math
import signal
import sys
import textwrap
from pathlib import Path
from typing import Optional

from ankle_estimator import contract as c
from ankle_estimator.core.auto_case import AUTO
from ankle_estimator.core.factory import ESTIMATORS, INPUT_CASES
from ankle_estimator.interface import one_line
from ankle_estimator.io.bags import BagError
from ankle_estimator.io.estimate_bag import write_estimate_bag
from ankle_estimator.io.messages import TYPESTORE
from ankle_estimator.io.remap import add_remap_argument, parse_remaps
from ankle_estimator.nodes.params import ConfigError, unknown_parameters
from ankle_estimator.replay.pipeline import (MATCH_MODES, PROG, ReplayError, ReplayResult,
                                             bag_sensors, build_estimator, calibration_from_bag,
                                             is_bag_path, load_params_file, node_config,
                                             read_replay_input, replay_bagdata,
                                             truth_score)


class Terminated(BaseException):
    """SIGTERM, raised like KeyboardInterrupt so that partial output is cleaned up."""


def replay(in_path, out_path, estimator: Optional[str] = None, input_case: Optional[str] = None,
           model: Optional[str] = None, calibration: Optional[str] = None, namespace: str = '',
           body_mass_kg: Optional[float] = None, progress: bool = True,
           params_file: Optional[str] = None, match: str = 'stamp',
           remap: Optional[dict] = None) -> ReplayResult:
    """Replay bag ``in_path`` through the node's ``estimator`` and write bag ``out_path``.

    Settings: hybrid_node's defaults, then the node parameter file ``params_file``, then the
    arguments not None. ``match``: how sensor messages are matched to IMU samples ('stamp' or
    'log', :mod:`ankle_estimator.replay.pipeline`); ``remap``: {contract topic: its name in the
    bags} (:mod:`ankle_estimator.io.remap`). ``calibration``: a calibration walk of the user (a bag with ground
    truth; the estimator is calibrated on it first) or a calibration file (passed to the
    estimator as the node's ``calibration`` parameter)."""
    out_path = Path(out_path)
    if out_path.exists():
        raise ReplayError(f'{out_path}: exists already, not overwriting')
    walk = calibration is not None and is_bag_path(calibration)
    parameters = load_params_file(params_file) if params_file else {}
    unknown = unknown_parameters(parameters)
    if unknown:
        print(f'{PROG}: warning: {params_file}: ignoring unknown parameter(s): {", ".join(unknown)}',
              file=sys.stderr)
    if walk:
        parameters['calibration'] = ''
    try:
        config = node_config(estimator, input_case, model, None if walk else calibration,
                             body_mass_kg, parameters)
    except ConfigError as err:
        raise ReplayError(f'{params_file}: {one_line(err)}' if params_file
                          else one_line(err)) from None
    bag, truth_bag = read_replay_input(in_path, namespace, remap)
    if bag.imu is None:
        raise ReplayError(f'{in_path}: no {(remap or {}).get(c.IMU, c.IMU)} messages, nothing '
                          f'to step the estimator on')
    cal = calibration_from_bag(calibration, config, namespace, remap) if walk else None
    if cal is not None:     # what was fitted (ankle_calibrate writes it as a file)
        print(f'{PROG}: calibration from {calibration}: {cal.summary()}', file=sys.stderr)
    case_log = []
    est = build_estimator(config, cal, bag_sensors(bag), case_log.append)
    result = replay_bagdata(bag, est, config, progress=progress, match=match)
    result.case_log, result.truth_bag = case_log, truth_bag
    result.counters['undecodable_messages'] = sum(bag.undecodable.values())
    for line in result.rejections():
        print(f'{PROG}: warning: {in_path}: {line}', file=sys.stderr)
    if not len(result.series):
        raise ReplayError(f'{in_path}: {result.no_estimate_reason()}')
    try:
        write_estimate_bag(out_path, result.series, result.diagnostics, TYPESTORE, PROG, namespace)
    except BagError as err:
        raise ReplayError(one_line(err)) from None
    except OSError as err:
        raise ReplayError(f'{out_path}: cannot write ({one_line(err)})') from None
    return result


DESCRIPTION = (
    'Run the estimator of hybrid_node over a recorded bag (its ground truth never reaches it) and '
    'write the estimates as a rosbag2 MCAP bag.',
    "Each IMU sample is fused, as hybrid_node fuses it, with the other sensors' values by their "
    'header stamps (--match stamp, the default): a message the recorder logged late is still '
    'fused with its sample, as the live node did when it arrived within the wait. Only what the '
    'node also decides by arrival stays log-time dependent: a sensor it does not expect yet '
    '(its first message, its first after a timeout) and EMG, which has no header. --match log '
    "replays the node's max_wait_s on the recorder's log times instead.")


def _paragraphs(texts) -> str:
    return '\n\n'.join(textwrap.fill(t, 79) for t in texts)


def parse_args(argv):
    p = argparse.ArgumentParser(prog=PROG, formatter_class=argparse.RawDescriptionHelpFormatter,
                                description=_paragraphs(DESCRIPTION))
    p.add_argument('input', metavar='IN', help='rosbag2 folder (MCAP or sqlite3) or .mcap file')
    p.add_argument('output', metavar='OUT', help='new bag folder to write (must not exist)')
    p.add_argument('--estimator', choices=ESTIMATORS, help='default: hybrid (as the node)')
    p.add_argument('--input-case', choices=INPUT_CASES + (AUTO,),
                   help='sensors besides the IMU: I EMG+GRF, II EMG+knee, III GRF+knee, IV all, '
                        'imu_grf the force sensor, imu_only none; auto (default): the richest '
                        "case of the bag's topics, a smaller one while a sensor is out")
    p.add_argument('--model', help='LSTM model file (default: the shipped model of the case)')
    p.add_argument('--calibration', metavar='CAL',
                   help='calibration walk of the user (a bag with ground truth: the estimator is '
                        'calibrated on it first) or a calibration file')
    p.add_argument('--namespace', default='', help='contract topics under this namespace')
    p.add_argument('--body-mass', type=float, metavar='KG',
                   help='user body mass [kg] (default: estimated online)')
    p.add_argument('--params-file', metavar='YAML',
                   help="hybrid_node's parameter file (e.g. config/hybrid_node.yaml): replay with "
                        "the node's settings (values typed as ROS types them); the options "
                        "above override it")
    p.add_argument('--match', choices=MATCH_MODES, default='stamp',
                   help='stamp: fuse what the live node fuses, by header stamps (default); '
                        "log: apply the node's max_wait_s to the bag's log times")
    add_remap_argument(p)
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    args = p.parse_args(argv)
    try:
        args.remap = parse_remaps(args.remap)
    except ValueError as err:
        p.error(str(err))
    return args


def summary_details(counters: dict) -> str:
    """The summary's extras: the IMU stamps' clock offset from the log time."""
    offset = counters.get('clock_offset_s')
    return '' if offset is None else f', IMU stamps {float(offset):+.3f} s from the log time'


def _terminate(signum, frame):
    raise Terminated()


@contextlib.contextmanager
def collector_paused():
    """Python's cyclic garbage collector off for the block (restored after it). A replay makes
    almost no reference cycles (about 5000 unreachable objects at the end of a 5-minute bag),
    while the collector's passes over the objects it keeps alive took about 10 % of the
    process's CPU (bench/bench_replay.py); reference counting frees everything else as usual."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def main(argv=None) -> int:
    with collector_paused():
        return _main(argv)


def _main(argv) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        result = replay(args.input, args.output, args.estimator, args.input_case, args.model,
                        args.calibration, args.namespace, args.body_mass,
                        progress=not args.no_progress, params_file=args.params_file,
                        match=args.match, remap=args.remap)
    except ReplayError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return 1
    except (KeyboardInterrupt, Terminated) as exc:
        # only a complete bag is ever renamed to OUT, and OUT did not exist before the replay
        done = Path(args.output).exists()
        print(f'{PROG}: interrupted, ' + (f'after {args.output} was complete' if done
                                          else 'no output written'), file=sys.stderr)
        return 130 if isinstance(exc, KeyboardInterrupt) else 143
    finally:
        signal.signal(signal.SIGTERM, previous)
    n = result.counters
    undecodable = (f', {n["undecodable_messages"]} undecodable messages skipped'
                   if n['undecodable_messages'] else '')
    rejected = sum(r.get('rejected', 0) for s, r in result.report.items() if s != 'imu')
    others = f', {rejected} other sensor messages rejected' if rejected else ''
    print(f'{PROG}: wrote {args.output}: {n["estimates_published"]} estimates, '
          f'{n["samples_skipped"]} IMU samples skipped{others}{undecodable}, '
          f'{n["filter_resets"]} resets' + summary_details(n))
    for line in result.case_log:
        print(f'{PROG}: {line}')
    _print_score(args, result)
    return 0


def _print_score(args, result: ReplayResult) -> None:
    """One line scoring the estimates against the input's ground truth, when it has one."""
    try:
        score = truth_score(args.input, result, args.namespace, args.remap, result.truth_bag)
    except BagError as err:
        print(f'{PROG}: warning: not scored: {one_line(err)}', file=sys.stderr)
        return
    if score is None:
        return
    dropout = ('' if math.isnan(score['grf_nrmse_dropout'])
               else f' ({score["grf_nrmse_dropout"]:.2f} % inside force dropouts)')
    print(f'{PROG}: against the ground truth in {args.input} (every estimate, no warm-up left '
          f'out, unlike ankle_eval): ankle angle '
          f'{score["ankle_nrmse"]:.2f} % ({score["ankle_nrmse_offset_free"]:.2f} % offset-free), '
          f'F_z {score["grf_nrmse"]:.2f} %{dropout} normalized RMSE')


if __name__ == '__main__':
    sys.exit(main())
