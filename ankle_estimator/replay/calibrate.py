"""ankle_calibrate: the per-user calibration of a walk, written as the file the node loads.

``ankle_calibrate WALK OUT.json [--input-case C] [--model PATH] [--params-file YAML]
[--namespace NS] [--body-mass KG]``

WALK is a calibration walk of the user recorded with the lab reference (``/ankle/ground_truth``,
``/grf/ground_truth``, see docs/real_data.md); it runs through the node's pipeline exactly as
``ankle_replay --calibration WALK`` does (:func:`ankle_estimator.replay.pipeline.
calibration_from_bag`), and the fitted :class:`~ankle_estimator.core.calibration.Calibration` is
written to OUT (never over an existing file) and printed: angle offset, body mass, variance
scales and the fit's own error on the walk. ``hybrid_node -p calibration:=OUT`` and
``ankle_replay --calibration OUT`` load it. Exit codes: 0 written, 1 an error (one line).
"""
import argparse
import os
import sys
from pathlib import Path

from ankle_estimator.core.factory import INPUT_CASES
from ankle_estimator.interface import one_line
from ankle_estimator.nodes.params import ConfigError
from ankle_estimator.replay.pipeline import (ReplayError, calibration_from_bag, is_bag_path,
                                             load_params_file, node_config)

PROG = 'ankle_calibrate'


def calibrate_walk(walk, out, input_case=None, model=None, params_file=None, namespace='',
                   body_mass_kg=None):
    """Fit the calibration of the hybrid (the node's settings: its defaults, ``params_file``,
    then the arguments not None) on bag ``walk`` and save it to ``out``; returns it.
    ReplayError (one line) for a bad walk, setting or output path."""
    out = Path(out)
    if out.exists():
        raise ReplayError(f'{out}: exists already, not overwriting')
    if not out.parent.is_dir():
        raise ReplayError(f'{out}: folder {out.parent} does not exist')
    if not is_bag_path(walk):
        raise ReplayError(f'{walk}: not a bag (a rosbag2 folder, .mcap or .db3)')
    parameters = load_params_file(params_file) if params_file else {}
    parameters['calibration'] = ''
    try:
        config = node_config('hybrid', input_case, model, None, body_mass_kg, parameters)
    except ConfigError as err:
        raise ReplayError(f'{params_file}: {one_line(err)}' if params_file
                          else one_line(err)) from None
    cal = calibration_from_bag(walk, config, namespace)
    partial = out.with_name(out.name + '.partial')
    try:
        cal.save(partial)
        os.replace(partial, out)
    except OSError as err:
        partial.unlink(missing_ok=True)
        raise ReplayError(f'{out}: cannot write ({one_line(err)})') from None
    return cal, config


def parse_args(argv):
    p = argparse.ArgumentParser(prog=PROG, formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                                description=(
        "Calibrate the hybrid estimator to a user from a walk recorded with the lab reference "
        "(/ankle/ground_truth, /grf/ground_truth) and write the calibration file that "
        "hybrid_node -p calibration:=OUT and ankle_replay --calibration OUT load. Prints the "
        "angle offset, body mass, variance scales and the fit's own error on the walk."))
    p.add_argument('walk', metavar='WALK_BAG', help='calibration walk: rosbag2 folder or .mcap')
    p.add_argument('output', metavar='OUT.json', help='calibration file to write (must not exist)')
    p.add_argument('--input-case', choices=INPUT_CASES, default=None,
                   help="the node's input case (default: the node's, IV); calibrate with the "
                        'case and model the node will run')
    p.add_argument('--model', help="LSTM model file (default: the node's, the shipped model)")
    p.add_argument('--params-file', metavar='YAML',
                   help="hybrid_node's parameter file: calibrate with the node's settings")
    p.add_argument('--namespace', default='', help='contract topics under this namespace')
    p.add_argument('--body-mass', type=float, metavar='KG',
                   help='user body mass [kg] (default: estimated from the force sensor)')
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        cal, config = calibrate_walk(args.walk, args.output, args.input_case, args.model,
                                     args.params_file, args.namespace, args.body_mass)
    except ReplayError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted, no output written', file=sys.stderr)
        return 130
    print(f'{PROG}: {cal.summary()}')
    print(f'{PROG}: wrote {args.output} (hybrid, input case {config.input_case}, model '
          f'{config.model_path or "shipped"}); use it with the same case and model: '
          f'hybrid_node --ros-args -p calibration:={args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
