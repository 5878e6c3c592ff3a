"""The package layout is the import graph: each subpackage sits on one level, imports run only
downward (or within a folder), and the estimation code never imports rclpy (docs/architecture.md)."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: folder (or root module) -> level; a module may import only from its own folder or a lower level
LEVELS = {
    'ankle_estimator.contract': 0, 'ankle_estimator.interface': 0,
    'ankle_estimator.io': 1, 'ankle_estimator.ros': 1,
    'ankle_estimator.core': 2, 'ankle_sim': 2,
    'ankle_estimator.nodes': 3, 'ankle_estimator.training': 3, 'ankle_estimator.labdata': 3,
    'ankle_estimator.replay': 4,
    'ankle_estimator.evaluation': 5,
    'ankle_estimator.entry': 6,
}
#: modules that may import rclpy: the ROS edge
ROS_EDGE = ('ankle_estimator.ros', 'ankle_estimator.nodes', 'ankle_sim.sim_node')


def _modules():
    for package in ('ankle_estimator', 'ankle_sim'):
        for path in sorted((ROOT / package).rglob('*.py')):
            parts = path.relative_to(ROOT).with_suffix('').parts
            yield '.'.join(parts[:-1] if parts[-1] == '__init__' else parts), path


def _imports(name: str, path: Path):
    package = name if path.name == '__init__.py' else name.rpartition('.')[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')[:len(package.split('.')) - node.level + 1]
                yield '.'.join(base + ([node.module] if node.module else []))
            else:
                yield node.module


def _folder(module: str):
    """The LEVELS key a module belongs to (longest prefix), or None (the package roots)."""
    keys = [k for k in LEVELS if module == k or module.startswith(k + '.')]
    return max(keys, key=len) if keys else None


MODULES = dict(_modules())


def test_every_module_has_a_level():
    unplaced = [m for m in MODULES if _folder(m) is None and m not in ('ankle_estimator', 'ankle_sim')]
    assert not unplaced, f'modules outside the layout: {unplaced}'


@pytest.mark.parametrize('module', sorted(MODULES))
def test_imports_run_downward(module):
    here = _folder(module)
    upward = []
    for imported in _imports(module, MODULES[module]):
        there = _folder(imported or '')
        if here and there and there != here and LEVELS[there] >= LEVELS[here]:
            upward.append(imported)
    assert not upward, f'{module} (level {LEVELS.get(here)}) imports upward: {upward}'


@pytest.mark.parametrize('module', sorted(m for m in MODULES if not m.startswith(ROS_EDGE)))
def test_algorithms_are_free_of_rclpy(module):
    ros = [i for i in _imports(module, MODULES[module]) if i and i.split('.')[0] == 'rclpy']
    assert not ros, f'{module} imports {ros}'


def test_the_rule_catches_an_upward_import(tmp_path):
    """The check itself can fail: a core module importing the evaluation is reported."""
    fake = tmp_path / 'bad.py'
    fake.write_text('from ankle_estimator.evaluation import evaluate\n')
    imported = list(_imports('ankle_estimator.core.bad', fake))
    assert LEVELS[_folder(imported[0])] > LEVELS[_folder('ankle_estimator.core.bad')]
