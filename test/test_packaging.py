"""Packaging checks: package.xml, setup.py and a real `colcon build` of the package."""

import json
import os
from pathlib import Path
import shutil
import subprocess
import sys

from catkin_pkg.package import parse_package
import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = 'parallel_platform'
COLCON_TIMEOUT = 300  # seconds; a pure-Python package builds in a few

# Trees a build could touch that are not the source tree.
_SNAPSHOT_SKIP = {'.git', '.venv', '__pycache__', '.pytest_cache'}

_SETUP_PROBE = r'''
import json
import setuptools  # noqa: F401  (routes distutils to setuptools' copy)
from distutils.core import run_setup
dist = run_setup('setup.py', stop_after='init')
print('SETUP-JSON ' + json.dumps({
    'name': dist.get_name(),
    'version': dist.get_version(),
    'packages': dist.packages or [],
    'data_files': dist.data_files or [],
    'entry_points': dist.entry_points or {},
}))
'''


@pytest.fixture(scope='module')
def setup_data():
    """Metadata that setup.py declares, read without running any command."""
    proc = subprocess.run(
        [sys.executable, '-c', _SETUP_PROBE], cwd=REPO,
        capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith('SETUP-JSON ')]
    assert lines, proc.stdout + proc.stderr
    return json.loads(lines[-1][len('SETUP-JSON '):])


def _console_scripts(setup_data):
    scripts = setup_data['entry_points'].get('console_scripts', [])
    if isinstance(scripts, str):
        scripts = scripts.splitlines()
    result = {}
    for spec in scripts:
        if spec.strip():
            name, target = (part.strip() for part in spec.split('=', 1))
            result[name] = target
    return result


def test_package_xml():
    pkg = parse_package(str(REPO / 'package.xml'))
    pkg.validate()
    assert pkg.package_format == 3
    assert pkg.name == PKG
    assert pkg.get_build_type() == 'ament_python'
    assert pkg.licenses == ['Apache-2.0']
    exec_deps = {d.name for d in pkg.exec_depends}
    assert {'rclpy', 'std_msgs', 'geometry_msgs', 'sensor_msgs'} <= exec_deps


#: The rosdep key of every third-party module the installed code imports.
ROSDEP_KEYS = {
    'ament_index_python': 'ament_index_python', 'builtin_interfaces': 'builtin_interfaces',
    'can': 'python3-can', 'canopen': 'python3-canopen',
    'control': 'python3-control-pip', 'slycot': 'python3-slycot-pip',
    'daqp': 'python3-daqp-pip',
    'diagnostic_msgs': 'diagnostic_msgs', 'geometry_msgs': 'geometry_msgs',
    'launch': 'launch', 'launch_ros': 'launch_ros', 'matplotlib': 'python3-matplotlib',
    'nav_msgs': 'nav_msgs', 'numpy': 'python3-numpy', 'pinocchio': 'pinocchio',
    'rcl_interfaces': 'rcl_interfaces', 'rclpy': 'rclpy', 'rerun': 'python3-rerun-sdk-pip',
    'rerun_cli': 'python3-rerun-sdk-pip', 'rosbags': 'python3-rosbags-pip',
    'rosgraph_msgs': 'rosgraph_msgs',
    'scipy': 'python3-scipy', 'sensor_msgs': 'sensor_msgs', 'std_msgs': 'std_msgs',
    'std_srvs': 'std_srvs', 'tqdm': 'python3-tqdm', 'yaml': 'python3-yaml',
}


def _third_party_imports():
    import ast
    first_party = {'parallel_platform', 'hinf_accel', 'platform_apps', 'platform_loop',
                   'platform_nodes', 'platform_graph'}
    found = set()
    for folder in sorted(first_party) + ['launch']:
        for path in (REPO / folder).rglob('*.py'):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    found |= {alias.name.split('.')[0] for alias in node.names}
                elif isinstance(node, ast.ImportFrom) and node.level == 0:
                    found.add(node.module.split('.')[0])
    return found - first_party - set(sys.stdlib_module_names)


def test_package_xml_names_every_dependency():
    """Every third-party module the package imports is an exec_depend, by its rosdep key."""
    imports = _third_party_imports()
    assert {'pinocchio', 'control', 'slycot', 'rclpy'} <= imports
    assert sorted(imports - set(ROSDEP_KEYS)) == []
    exec_deps = {d.name for d in parse_package(str(REPO / 'package.xml')).exec_depends}
    assert sorted({ROSDEP_KEYS[module] for module in imports} - exec_deps) == []


def test_setup_py_matches_package_xml(setup_data):
    pkg = parse_package(str(REPO / 'package.xml'))
    assert setup_data['name'] == pkg.name
    assert setup_data['version'] == pkg.version
    assert not [p for p in setup_data['packages'] if p == 'test' or p.startswith('test.')]
    for top in ('parallel_platform', 'hinf_accel', 'platform_apps', 'platform_nodes',
                'platform_graph'):
        if (REPO / top / '__init__.py').is_file():
            assert top in setup_data['packages']
    scripts = _console_scripts(setup_data)
    assert scripts.get('platform_experiments') == 'platform_apps.experiments:main'
    assert scripts.get('hinf_design') == 'platform_apps.hinf_design:main'
    nodes = {'platform_simulator_node', 'motor_driver_node', 'dynamics_control_node',
             'acceleration_feedback_node', 'driving_simulator_node', 'rerun_logger_node',
             'platform_bringup'}
    assert nodes <= set(scripts), sorted(nodes - set(scripts))


def _tree_snapshot(root):
    """Map of every file and folder under root (build-irrelevant caches excluded)."""
    snap = {}
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = [d for d in dirnames if d not in _SNAPSHOT_SKIP]
        for name in dirnames + filenames:
            path = os.path.join(dirpath, name)
            st = os.lstat(path)
            snap[os.path.relpath(path, root)] = (st.st_mode, st.st_size, st.st_mtime_ns)
    return snap


def _git_status(root):
    if not (root / '.git').exists() or shutil.which('git') is None:
        return None
    proc = subprocess.run(
        ['git', 'status', '--porcelain', '--ignored'], cwd=root,
        capture_output=True, text=True, timeout=60)
    return proc.stdout if proc.returncode == 0 else None


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    """Build the package with colcon into a temporary folder; return its install prefix."""
    tmp = tmp_path_factory.mktemp('colcon')
    colcon = Path(sys.executable).parent / 'colcon'
    assert colcon.exists(), f'colcon not found next to {sys.executable}'
    env = dict(os.environ)
    env['COLCON_HOME'] = str(tmp / 'colcon_home')  # ignore the user's colcon defaults
    env.pop('COLCON_DEFAULTS_FILE', None)
    env.pop('COLCON_LOG_PATH', None)

    before_tree, before_git = _tree_snapshot(REPO), _git_status(REPO)
    # No --packages-select (needs colcon-package-selection, not in the lock): the crawl
    # stops at the repository root, which is itself the package, so it is the only one.
    # The console output (setup.py's included) is captured, and shown only on failure.
    proc = subprocess.run(
        [str(colcon), '--log-base', str(tmp / 'log'),
         'build',
         '--base-paths', str(REPO),
         '--build-base', str(tmp / 'build'),
         '--install-base', str(tmp / 'install')],
        cwd=tmp, env=env, stdin=subprocess.DEVNULL,
        capture_output=True, text=True, timeout=COLCON_TIMEOUT)
    after_tree, after_git = _tree_snapshot(REPO), _git_status(REPO)

    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, f'colcon build failed:\n{output}'
    assert sorted(p.name for p in (tmp / 'install').iterdir() if p.is_dir()) == [PKG], output
    changed = sorted(
        set(before_tree) ^ set(after_tree)
        | {k for k in before_tree.keys() & after_tree.keys() if before_tree[k] != after_tree[k]})
    assert not changed, f'colcon build wrote into the repository: {changed}'
    assert before_git == after_git, f'git status changed:\n{before_git}\n---\n{after_git}'
    return {
        'prefix': tmp / 'install' / PKG,
        'build': tmp / 'build' / PKG,
        'output': output,
    }


def test_colcon_ament_index(colcon_install):
    prefix = colcon_install['prefix']
    env = dict(os.environ, AMENT_PREFIX_PATH=str(prefix))
    proc = subprocess.run(
        [sys.executable, '-c',
         'from ament_index_python.packages import get_package_prefix\n'
         f'print(get_package_prefix({PKG!r}))'],
        env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert Path(proc.stdout.strip()) == prefix
    assert (prefix / 'share/ament_index/resource_index/packages' / PKG).is_file()
    assert (prefix / 'share' / PKG / 'package.xml').is_file()
    # Both must come from setup.py's data_files, not from colcon-ros' implicit fallback.
    assert "doesn't explicitly" not in colcon_install['output'], colcon_install['output']
    record = (colcon_install['build'] / 'install.log').read_text()
    assert f'share/ament_index/resource_index/packages/{PKG}' in record
    assert f'share/{PKG}/package.xml' in record


def test_colcon_console_scripts(colcon_install, setup_data):
    prefix = colcon_install['prefix']
    scripts = _console_scripts(setup_data)
    assert scripts
    for name, target in scripts.items():
        exe = prefix / 'lib' / PKG / name
        assert exe.is_file(), f'{name}: {exe} not installed'
        assert os.access(exe, os.X_OK), f'{name}: {exe} not executable'
        # The module the entry point names must have been installed as well.
        module = target.split(':', 1)[0].replace('.', '/')
        hits = [p for pattern in (module + '.py', module + '/__init__.py')
                for p in prefix.glob('lib/python*/site-packages/' + pattern)]
        hits += [p for pattern in (module + '.py', module + '/__init__.py')
                 for p in prefix.glob('local/lib/python*/dist-packages/' + pattern)]
        assert hits, f'{name}: module for {target} not installed under {prefix}'


def test_colcon_data_files(colcon_install):
    share = colcon_install['prefix'] / 'share' / PKG
    for folder in ('config', 'launch'):
        for src in sorted((REPO / folder).glob('*')):
            if folder == 'config' and src.suffix != '.yaml':
                continue
            if src.is_file():
                assert (share / folder / src.name).is_file(), f'{folder}/{src.name} not installed'


def test_launch_file_starts_the_bringup_graph(setup_data):
    """The launch file builds its nodes from platform_graph.bringup.NODES, and each of those
    modules is a console script under its own name (what launch_ros's executable= names)."""
    import ast
    from platform_graph.bringup import NODES
    tree = ast.parse((REPO / 'launch' / 'platform.launch.py').read_text())
    imported = {alias.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
                and node.module == 'platform_graph.bringup' for alias in node.names}
    assert 'NODES' in imported
    scripts = _console_scripts(setup_data)
    for name, module in NODES:
        executable = module.rsplit('.', 1)[1]
        assert scripts.get(executable) == f'{module}:main', (name, executable)
