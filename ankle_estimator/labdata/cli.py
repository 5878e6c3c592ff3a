"""``ankle_import SRC... --out DIR``: lab recordings (C3D, OpenSim, Xsens) -> contract bags.

Every trial found in SRC (files or folders) becomes a rosbag2 MCAP bag ``DIR/<name>`` with a JSON
sidecar ``DIR/<name>.json`` (docs/real_data.md). All trials are derived before anything is
written: a bad file stops the import with one line naming it, and no bag of that run exists.
"""
import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

from ankle_estimator import contract as c
from ankle_estimator.interface import one_line
from ankle_estimator.io.bags import BagError, sidecar_path, write_trial_bag
from ankle_estimator.labdata import build, datasets
from ankle_estimator.labdata.readers import READERS
from ankle_estimator.labdata.recording import LabDataError, log

PROG = 'ankle_import'


def parse_emg_map(text: str) -> dict:
    """``'TA=ch,GAS=ch,BF=ch,VL=ch'`` -> dict; every contract muscle exactly once."""
    pairs = [p.split('=', 1) for p in text.split(',') if p.strip()]
    if any(len(p) != 2 or not p[1].strip() for p in pairs):
        raise argparse.ArgumentTypeError(f'expected MUSCLE=CHANNEL pairs, got {text!r}')
    mapping = {k.strip().upper(): v.strip() for k, v in pairs}
    if sorted(mapping) != sorted(c.EMG_MUSCLES):
        raise argparse.ArgumentTypeError(f'needs exactly {",".join(c.EMG_MUSCLES)}, got {",".join(mapping)}')
    return mapping


def _positive(text: str) -> float:
    value = float(text)
    if not np.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f'must be a positive number, got {text}')
    return value


def parse_args(argv):
    p = argparse.ArgumentParser(prog=PROG, description=(
        'Import lab gait recordings (C3D with force plates and EMG, OpenSim IK/GRF .mot/.sto[.gz], '
        'Xsens MT Manager exports) as bags of the topic contract, one per trial, each with a JSON '
        'sidecar telling where every topic came from.'))
    p.add_argument('sources', nargs='+', metavar='SRC', help='files or folders (searched for trials)')
    p.add_argument('--out', required=True, metavar='DIR', help='folder for the bags and sidecars')
    p.add_argument('--format', default='auto', choices=('auto', *READERS),
                   help='read only files of this format (default: detected per file)')
    p.add_argument('--side', default='right', choices=('right', 'left'), help='instrumented leg')
    p.add_argument('--mass', type=_positive, metavar='KG', help='body mass [kg] of every trial '
                   '(default: anthropometrics.csv, the C3D, or the GRF over whole strides)')
    p.add_argument('--emg-map', type=parse_emg_map, metavar='TA=..,GAS=..,BF=..,VL=..',
                   help='analog channel of each muscle (default: Schreiber 2019 names, '
                        'TA=R_tibialis_anterior,GAS=R_gastrocnemius_medialis,BF=R_semitendinosus,'
                        'VL=R_vastus_medialis for the right side)')
    p.add_argument('--rate', type=_positive, default=c.DEFAULT_RATE_HZ, metavar='HZ',
                   help=f'output sample rate (default {c.DEFAULT_RATE_HZ:g} Hz)')
    return p.parse_args(argv)


def normalise_emg(trials: list) -> dict:
    """Divide every trial's EMG envelope by its subject's peak envelope per muscle over all
    imported trials (in place); returns the peaks [V] per subject."""
    peaks = {}
    for tr in trials:
        if tr.emg_envelope is not None:
            ok = tr.trial.emg_published
            peak = tr.emg_envelope[ok].max(axis=0) if ok.any() else np.zeros(len(c.EMG_MUSCLES))
            peaks[tr.subject_key] = np.maximum(peaks.get(tr.subject_key, 0.0), peak)
    for tr in trials:
        if tr.emg_envelope is not None:
            peak = peaks[tr.subject_key]
            tr.trial.emg = np.where(tr.trial.emg_published[:, None],
                                    tr.emg_envelope / np.where(peak > 0, peak, 1.0), 0.0)
            tr.sidecar['emg_peak_v'] = dict(zip(c.EMG_MUSCLES, np.round(peak, 9).tolist()))
    return peaks


def _write_sidecar(path: Path, sidecar: dict) -> None:
    partial = path.with_name(path.name + '.partial')
    partial.write_text(json.dumps(sidecar, indent=1) + '\n')
    os.replace(partial, path)


def run(args) -> list:
    """Import every trial of ``args.sources`` into ``args.out``; returns the written bag paths."""
    files = datasets.candidate_files(args.sources, args.format)
    trials = datasets.group_trials(files)
    if not trials:
        raise LabDataError(f'{", ".join(args.sources)}: no trial found (C3D, OpenSim or Xsens files)')
    formats = dict(files)
    emg_map = args.emg_map or build.default_emg_map(args.side)
    if args.emg_map is None:
        print(f'{PROG}: EMG map {",".join(f"{k}={v}" for k, v in emg_map.items())}', file=sys.stderr)
    imported, errors = [], []
    for spec in trials:
        try:
            imported.append(build.build_trial(spec, formats, args.side, args.mass, emg_map, args.rate))
        except LabDataError as err:
            errors.append(str(err))
    if errors:
        raise LabDataError('\n'.join(errors))   # one line per bad trial
    normalise_emg(imported)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise LabDataError(f'{out}: cannot create ({one_line(err)})') from None
    clash = [str(out / tr.name) for tr in imported if (out / tr.name).exists()]
    if clash:
        raise LabDataError(f'{clash[0]}: exists already, not overwriting')
    written = []
    for tr in imported:
        try:
            written.append(write_trial_bag(out / tr.name, tr.trial))
        except (BagError, OSError) as err:
            raise LabDataError(f'{out / tr.name}: cannot write ({one_line(err)})') from None
        _write_sidecar(sidecar_path(out / tr.name), tr.sidecar)
        s = tr.sidecar
        print(f'{PROG}: wrote {out / tr.name}: {s["duration_s"]:.2f} s, {s["task"]} '
              f'{s["speed_kmh"]:.1f} km/h, {s["body_mass_kg"]:.1f} kg, topics '
              f'{" ".join(sorted(s["topics"]))}', file=sys.stderr)
    return written


class _OneLine(logging.Handler):
    def emit(self, record):
        print(f'{PROG}: warning: {" ".join(record.getMessage().split())}', file=sys.stderr)


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    handler = _OneLine()
    log.addHandler(handler)
    log.propagate = False
    start = time.perf_counter()
    try:
        written = run(args)
    except LabDataError as err:
        for line in str(err).splitlines():
            print(f'{PROG}: error: {line}', file=sys.stderr)
        return 1
    finally:
        log.removeHandler(handler)
        log.propagate = True
    print(f'{PROG}: {len(written)} bags in {time.perf_counter() - start:.1f} s', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
