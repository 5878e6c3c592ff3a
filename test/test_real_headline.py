"""The real-data figures beside results.md's simulated headline (ankle_estimator.evaluation.
real_headline): rendered from bench/real_data.py's CSV, kept by ankle_eval, refreshed in place."""
import csv
from pathlib import Path

from ankle_estimator.evaluation import real_headline as rh
from ankle_estimator.evaluation.evaluate import tables_markdown
from ankle_estimator.evaluation.tables import HEADLINE

ROOT = Path(__file__).resolve().parents[1]


def _row(dataset, task, estimator, fz_drop, theta):
    return {'dataset': dataset, 'task': task, 'trials': 12, 'estimator': estimator,
            'grf_nrmse_sensor': 0.37, 'grf_nrmse_dropout': fz_drop,
            'ankle_nrmse_offset_free': theta, 'ankle_nrmse': None}


def _csv(tmp_path):
    rows = [_row('schreiber2019', 'walk', 'ukf', 37.53, 2.97),
            _row('schreiber2019', 'walk', 'hybrid', 8.61, 1.97),
            _row('hamner2013', 'run', 'hybrid', 6.84, 2.75)]
    return rh.write_csv(rows, tmp_path / 'results' / rh.CSV_NAME)


def test_the_block_shows_every_dataset_and_metric_measured(tmp_path):
    text = rh.block(_csv(tmp_path))
    assert text.startswith(rh.BEGIN) and text.rstrip().endswith(rh.END)
    lines = text.splitlines()
    assert '| schreiber2019 (walk, 12 trials): F_z, inside dropouts | 8.61 | 37.53 | – |' in lines
    assert '| hamner2013 (run, 12 trials): ankle angle, offset-free | 2.75 | – | – |' in lines
    # a metric no estimator has (the raw angle here) has no row
    assert not [line for line in lines if line.endswith(': ankle angle | – | – | – |')]
    assert rh.block(tmp_path / 'missing.csv') == ''


def test_refresh_replaces_only_the_block(tmp_path):
    _csv(tmp_path)
    md = tmp_path / 'results.md'
    md.write_text(f'# Results\n\nheadline\n\n{rh.BEGIN}\nold figures\n{rh.END}\n\n## Next\n')
    assert rh.refresh(md)
    text = md.read_text()
    assert 'old figures' not in text and '8.61' in text
    assert text.startswith('# Results\n\nheadline\n\n') and text.endswith(f'{rh.END}\n\n## Next\n')
    plain = tmp_path / 'plain.md'
    plain.write_text('# no block\n')
    assert not rh.refresh(plain) and plain.read_text() == '# no block\n'


def test_the_block_ends_the_headline_section():
    class Table:
        def __init__(self, text):
            self.text = text

        def markdown(self):
            return self.text
    text = tables_markdown([(HEADLINE, Table('HEAD')), ('Paper tables', Table('PAPER'))],
                           {HEADLINE: 'REAL'})
    assert text.index('HEAD') < text.index('REAL') < text.index('## Paper tables')


def test_the_published_results_carry_the_published_real_figures():
    """docs/results.md's real-data block is the one of docs/results/real_data.csv (written by
    `bench/real_data.py --write-doc docs/real_data.md`), in its headline section."""
    md = (ROOT / 'docs' / 'results.md').read_text()
    block = rh.block(ROOT / 'docs' / 'results' / rh.CSV_NAME)
    assert block and block in md
    assert md.index(f'## {HEADLINE}') < md.index(rh.BEGIN) < md.index('## Paper tables')


def test_the_readme_real_figures_are_the_published_ones():
    """The README's "On real people" table: every figure is docs/results/real_data.csv's, to the
    digits written (rows: Schreiber walking, Hamner running; columns hybrid, UKF, LSTM)."""
    with open(ROOT / 'docs' / 'results' / rh.CSV_NAME) as f:
        value = {(r['dataset'], r['estimator'], m): r[m] for r in csv.DictReader(f) for m, _ in rh.METRICS}
    text = (ROOT / 'README.md').read_text()
    table = text[text.index('**On real people**'):].split('\n\n')[1].splitlines()[2:]
    metric = {'ankle angle, offset-free': 'ankle_nrmse_offset_free',
              'F_z inside the dropout': 'grf_nrmse_dropout'}
    assert len(table) == 4
    for line in table:
        label, *cells = [c.strip() for c in line.strip('|').split('|')]
        dataset = {'walking': 'schreiber2019', 'running': 'hamner2013'}[label.split(' ')[0].rstrip(':')]
        m = next(v for k, v in metric.items() if label.endswith(k))
        for est, cell in zip(('hybrid', 'ukf', 'lstm'), cells):
            digits = len(cell.split('.')[1]) if '.' in cell else 0
            assert cell == f'{float(value[dataset, est, m]):.{digits}f}', (line, est)


def test_the_real_data_banners_of_the_docs_are_the_published_figures():
    """Every docs page that makes accuracy claims on simulated subjects opens with the same
    "Real recordings" banner; its figures are docs/results/real_data.csv's, to the digits written
    (walking: angle offset-free hybrid / UKF / LSTM, F_z in a dropout; running the same)."""
    import re
    with open(ROOT / 'docs' / 'results' / rh.CSV_NAME) as f:
        value = {(r['dataset'], r['estimator'], m): r[m] for r in csv.DictReader(f) for m, _ in rh.METRICS}
    expected = [(d, e, m) for d in ('schreiber2019', 'hamner2013')
                for m in ('ankle_nrmse_offset_free', 'grf_nrmse_dropout') for e in ('hybrid', 'ukf', 'lstm')]
    pages = ('hybrid.md', 'end_to_end.md', 'estimators_filters.md', 'hybrid_node.md', 'lstm.md', 'faults.md')
    for page in pages:
        banner = (ROOT / 'docs' / page).read_text().splitlines()[2]
        assert banner.startswith('> **Real recordings.**'), page
        figures = re.findall(r'(\d+\.\d+)(?= %| /|,|;|\.$| and)', banner.split('real_data.md')[-1])
        assert len(figures) == len(expected), (page, figures)
        for cell, key in zip(figures, expected):
            assert cell == f'{float(value[key]):.{len(cell.split(".")[1])}f}', (page, key, cell)
