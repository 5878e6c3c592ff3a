"""The launch files, the RViz config and the Foxglove layout (issue 16, item 9): there is no
`launch` package on PyPI here, so what is checked is what can be: the launch files are valid
Python (imported and built where `launch` and `launch_ros` exist, skipped otherwise), every
executable and file they name is a console script / a file that setup.py installs, and the viewer
files are valid YAML / JSON naming topics and frames that the nodes and launch files publish."""
import ast
import json
import os
from pathlib import Path

import pytest
import yaml

from ankle_estimator import contract as c
from ankle_estimator.nodes.params import DEFAULTS

ROOT = Path(__file__).resolve().parents[1]
LAUNCH_FILES = sorted((ROOT / 'launch').glob('*.launch.py'))
#: The topics the nodes publish besides the contract's (hybrid_node: markers, diagnostics).
NODE_TOPICS = {'/ankle/markers', '/diagnostics'}
KNOWN_TOPICS = set(c.SENSOR_TOPICS) | set(c.TRUTH_TOPICS) | {c.ANKLE_ESTIMATE, c.GRF_ESTIMATE} \
    | NODE_TOPICS


@pytest.fixture(scope='module')
def setup_kwargs():
    """The arguments setup.py gives setuptools.setup (run in the repository, setup() captured)."""
    import setuptools
    captured, original, cwd = {}, setuptools.setup, os.getcwd()
    setuptools.setup = lambda **kw: captured.update(kw)
    try:
        os.chdir(ROOT)
        exec(compile((ROOT / 'setup.py').read_text(), 'setup.py', 'exec'), {'__name__': '__main__'})
    finally:
        setuptools.setup = original
        os.chdir(cwd)
    return captured


def _installed(setup_kwargs) -> dict:
    """installed path under share/ankle_estimator -> repository file."""
    out = {}
    for dest, files in setup_kwargs['data_files']:
        for f in files:
            out[str(Path(dest).relative_to('share/ankle_estimator') / Path(f).name)
                if dest.startswith('share/ankle_estimator') else f] = f
    return out


def _calls(tree, name):
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and getattr(n.func, 'id', getattr(n.func, 'attr', None)) == name]


def _share_paths(tree) -> list:
    """The package files a launch file names: os.path.join(share, 'dir', 'file')."""
    return ['/'.join(a.value for a in call.args[1:]) for call in _calls(tree, 'join')
            if call.args and getattr(call.args[0], 'id', None) == 'share'
            and all(isinstance(a, ast.Constant) for a in call.args[1:])]


def _module_constants(tree) -> dict:
    return {t.id: n.value.value for n in tree.body if isinstance(n, ast.Assign)
            for t in n.targets if isinstance(t, ast.Name) and isinstance(n.value, ast.Constant)}


def test_there_are_launch_files_for_sim_and_estimator_and_setup_installs_them(setup_kwargs):
    assert {p.name for p in LAUNCH_FILES} == {'estimator.launch.py', 'sim_estimator.launch.py'}
    installed = _installed(setup_kwargs)
    for path in LAUNCH_FILES + [ROOT / 'viz' / 'ankle.rviz', ROOT / 'viz' / 'ankle_foxglove.json']:
        rel = str(path.relative_to(ROOT))
        assert installed.get(rel) == rel, f'setup.py does not install {rel}'


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_names_only_installed_executables_and_files(path, setup_kwargs):
    tree = ast.parse(path.read_text(), str(path))
    compile(tree, str(path), 'exec')
    constants = _module_constants(tree)
    assert constants['PACKAGE'] == 'ankle_estimator'
    scripts = {s.split('=')[0].strip() for s in setup_kwargs['entry_points']['console_scripts']}
    ours = []
    for node in _calls(tree, 'Node'):
        kw = {k.arg: k.value for k in node.keywords}
        package = kw['package'].id if isinstance(kw['package'], ast.Name) else kw['package'].value
        if package in ('PACKAGE', 'ankle_estimator'):
            ours.append(kw['executable'].value)
        else:
            assert (package, kw['executable'].value) in {
                ('tf2_ros', 'static_transform_publisher'), ('rviz2', 'rviz2')}
    assert ours and set(ours) <= scripts, f'{ours} not all in setup.py console_scripts'
    installed = _installed(setup_kwargs)
    for rel in _share_paths(tree):
        assert rel in installed and (ROOT / installed[rel]).is_file(), rel
    assert any(p.startswith('config/') for p in _share_paths(tree))


def test_the_frames_agree_between_node_launch_and_viewers():
    tree = ast.parse((ROOT / 'launch' / 'estimator.launch.py').read_text())
    k = _module_constants(tree)
    assert k['MARKER_FRAME'] == DEFAULTS['marker_frame_id'] == c.GRF_FRAME
    static = next(n for n in _calls(tree, 'Node') if any(
        getattr(kw.value, 'value', None) == 'static_transform_publisher' for kw in n.keywords))
    args = [getattr(a, 'id', getattr(a, 'value', None))
            for a in next(kw.value for kw in static.keywords if kw.arg == 'arguments').elts]
    assert args[args.index('--frame-id') + 1] == 'FIXED_FRAME'
    assert args[args.index('--child-frame-id') + 1] == 'MARKER_FRAME'
    rviz = yaml.safe_load((ROOT / 'viz' / 'ankle.rviz').read_text())
    assert rviz['Visualization Manager']['Global Options']['Fixed Frame'] == k['FIXED_FRAME']
    fox = json.loads((ROOT / 'viz' / 'ankle_foxglove.json').read_text())
    assert fox['configById']['3D!ankle_leg']['followTf'] == k['FIXED_FRAME']


def _topics_in(value):
    if isinstance(value, dict):
        for key, v in value.items():
            if key == 'Topic' and isinstance(v, dict):
                yield v['Value']
            else:
                yield from _topics_in(v)
    elif isinstance(value, list):
        for v in value:
            yield from _topics_in(v)


def test_the_rviz_config_shows_the_markers_and_names_only_published_topics():
    rviz = yaml.safe_load((ROOT / 'viz' / 'ankle.rviz').read_text())
    topics = set(_topics_in(rviz))
    assert '/ankle/markers' in topics and topics <= KNOWN_TOPICS, topics - KNOWN_TOPICS
    classes = {d['Class'] for d in rviz['Visualization Manager']['Displays']}
    assert {'rviz_default_plugins/MarkerArray', 'rviz_default_plugins/TF'} <= classes


def test_the_foxglove_layout_plots_angle_and_force_and_draws_the_markers():
    fox = json.loads((ROOT / 'viz' / 'ankle_foxglove.json').read_text())
    panels = fox['configById']
    plotted = {p['value'] for k, v in panels.items() if k.startswith('Plot!') for p in v['paths']}
    assert {f'{c.ANKLE_ESTIMATE}.position[0]', f'{c.GRF_ESTIMATE}.wrench.force.z'} <= plotted
    assert {p.split('.')[0] for p in plotted} <= KNOWN_TOPICS
    three_d = panels['3D!ankle_leg']
    assert three_d['topics']['/ankle/markers']['visible'] and set(three_d['topics']) <= KNOWN_TOPICS
    laid_out = json.dumps(fox['layout'])
    assert all(f'"{panel}"' in laid_out for panel in panels)
    assert panels['DiagnosticSummary!ankle_diagnostics']['topicToRender'] == '/diagnostics'


def test_the_node_publishes_the_topics_the_viewers_use():
    source = (ROOT / 'ankle_estimator' / 'nodes' / 'hybrid_node.py').read_text()
    assert "'ankle/markers'" in source and "'/diagnostics'" in source


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_builds_where_launch_is_installed(path, tmp_path, monkeypatch):
    launch = pytest.importorskip('launch')
    if not hasattr(launch, 'LaunchDescription'):    # the repository's launch/ folder, not ROS's
        pytest.skip('the ROS 2 launch package is not installed')
    pytest.importorskip('launch_ros')
    import importlib.util
    import ament_index_python.packages as index
    monkeypatch.setattr(index, 'get_package_share_directory', lambda name: str(ROOT))
    spec = importlib.util.spec_from_file_location(path.stem.replace('.', '_'), path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.get_package_share_directory = lambda name: str(ROOT)
    description = module.generate_launch_description()
    assert description.entities
