"""The walking vGRF's push-off peak earlier in the simulator: does a model trained so do better on
real walks? (issue 13; docs/simulator.md, "The unloading").

Fine-tunes a case IV LSTM (``--init``, default the shipped one; ``ankle_train --init``, to its
early stop) on the default training set simulated with the paper cohort's push-off peak ``SHIFT``
of the stance earlier than the shape before issue 13 (``gait.PUSH_OFF_PEAK_SHIFT['paper']``: 0 is
that shape, 0.04 today's default), then scores it with the start model on the imported real
walks of input case IV, in bench/hybrid_adaptation.py's protocol (second half without the force
sensor, the simulator's sensor noise; the model for both of the hybrid's signals).
``--end-to-end`` also fine-tunes the end-to-end F_z model from it on the same simulator
(``train_e2e``, 8 min cap) and scores the hybrid as the shipped default runs, with two LSTMs.
The shift is set in this process only. docs/simulator.md's table started from the model shipped
before the change (``git show 9a1a861:ankle_estimator/models/lstm_caseIV.safetensors``, and its
``.json``; 0.04 with ``--end-to-end`` from it made today's shipped case IV models).

    .venv/bin/ankle_import ../shared/real-gait --out /tmp/real
    .venv/bin/python bench/peak_shift.py 0.04 --out /tmp/peak_0.04 --real-dir /tmp/real [--end-to-end] [--init MODEL]
"""
import argparse
import glob
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / 'ankle_estimator' / 'models' / 'lstm_caseIV.safetensors'


def shift_push_off_peak(shift: float) -> None:
    """The paper cohort's walking vGRF push-off peak ``shift`` of the stance earlier than before
    issue 13 in this process's simulator (``ankle_sim.gait.PUSH_OFF_PEAK_SHIFT``)."""
    import ankle_sim.gait as gait
    gait.PUSH_OFF_PEAK_SHIFT['paper'] = shift


def score(models: dict, real_dir: str) -> None:
    """Schreiber-like case IV walks: mean LSTM and hybrid F_z in dropout and hybrid angle;
    ``models``: name -> (LSTM model, the hybrid's F_z model: None = the LSTM's own, or the
    shipped default's end-to-end one where the LSTM is None)."""
    sys.path.insert(0, str(ROOT / 'bench'))
    from hybrid_adaptation import load_real, score_real
    from ankle_estimator.core.factory import make_estimator
    rows = {name: [] for name in models}
    for path in sorted(p[:-5] for p in glob.glob(os.path.join(real_dir, '*.json'))):
        trial = load_real(path)
        if trial['case'] != 'IV':
            continue
        for name, (model, grf_model) in models.items():
            _, lstm_fz = score_real(make_estimator('lstm', input_case='IV',
                                                   model_path=model or str(SHIPPED)), trial)
            theta, fz = score_real(make_estimator('hybrid', input_case='IV', model_path=model,
                                                  grf_model_path=grf_model), trial)
            rows[name].append((lstm_fz, fz, theta))
    print('| model | walks | LSTM F_z in dropout | hybrid F_z in dropout | hybrid θ offset-free |')
    print('|---|---|---|---|---|')
    for name, r in rows.items():
        r = np.array(r)
        print(f'| {name} | {len(r)} | ' + ' | '.join(f'{np.nanmean(r[:, k]):.2f}' for k in range(3)) + ' |')


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('shift', type=float, help='push-off peak earlier by [fraction of the stance]')
    p.add_argument('--out', required=True, help='folder for the fine-tuned model')
    p.add_argument('--real-dir', help='imported real bags (ankle_import) to score on')
    p.add_argument('--minutes', type=float, default=40.0, help='cap of the fine-tuning [min]')
    p.add_argument('--init', default=str(SHIPPED), help='case IV LSTM to start from (default: the shipped one)')
    p.add_argument('--end-to-end', action='store_true',
                   help='also fine-tune the end-to-end F_z model and score the two-LSTM hybrid')
    args = p.parse_args()
    shift_push_off_peak(args.shift)
    from ankle_estimator.training.train import main as ankle_train
    code = ankle_train(['--init', args.init, '--out', args.out, '--minutes', str(args.minutes),
                        '--no-progress'])
    lstm = str(Path(args.out) / SHIPPED.name)
    models = {'start model, one LSTM': (args.init, None), f'shift {args.shift:g}, one LSTM': (lstm, None)}
    if not code and args.end_to_end:
        from ankle_estimator.training.train_e2e import main as train_e2e
        e2e = str(Path(args.out) / 'hybrid_e2e_caseIV.safetensors')
        code = train_e2e(['--base', lstm, '--out', e2e, '--minutes', '8', '--threads', '1'])
        models.update({'shipped default (two LSTMs)': (None, None),
                       f'shift {args.shift:g}, two LSTMs': (lstm, e2e)})
    if code or not args.real_dir:
        return code
    score(models, args.real_dir)
    return 0


if __name__ == '__main__':
    sys.exit(main())
