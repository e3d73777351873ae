"""The layout draws the architecture: layers import downwards only, no cycles, small modules.

Every import is read from the source (also the ones inside functions), so a
lazy import cannot hide a cycle or an upward dependency.
"""

import ast
from pathlib import Path
import re

import pytest

REPO = Path(__file__).resolve().parent.parent

#: Each product package and the packages it may import from (itself included).
LAYERS = {
    'parallel_platform': {'parallel_platform'},
    'hinf_accel': {'hinf_accel', 'parallel_platform'},
    'platform_apps': {'platform_apps', 'hinf_accel', 'parallel_platform'},
    'platform_loop': {'platform_loop', 'hinf_accel', 'parallel_platform'},
    'platform_nodes': {'platform_nodes', 'platform_loop', 'hinf_accel', 'parallel_platform'},
    'platform_graph': {'platform_graph', 'platform_nodes', 'platform_loop', 'hinf_accel',
                       'parallel_platform'},
}
#: Only these packages may import ROS 2 (the core is ROS-free).
ROS_PACKAGES = {'platform_nodes', 'platform_graph'}
ROS_MODULES = re.compile(r'^(rclpy|rosidl_runtime_py|ament_index_python\.\w+|'
                         r'\w+_msgs|\w+_srvs|builtin_interfaces|rosgraph_msgs)(\.|$)')
#: ament_index_python may be used by the core to find the installed config folder.
ROS_MODULES_IN_CORE = {'ament_index_python.packages'}
MAX_LINES = 600


def _module_name(path):
    parts = list(path.relative_to(REPO).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def product_modules():
    """Dotted name -> path of every module of the product packages."""
    modules = {}
    for package in LAYERS:
        for path in sorted((REPO / package).rglob('*.py')):
            modules[_module_name(path)] = path
    return modules


MODULES = product_modules()


def _imports(name, path):
    """Every module ``name`` imports (top level and inside functions), as dotted names."""
    is_package = path.name == '__init__.py'
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split('.')
                base = base[:len(base) - node.level + (1 if is_package else 0)]
                module = '.'.join(base + ([node.module] if node.module else []))
            else:
                module = node.module
            # ``from package import submodule`` depends on the submodule.
            submodules = [f'{module}.{alias.name}' for alias in node.names
                          if f'{module}.{alias.name}' in MODULES]
            found += submodules or [module]
    return found


def _project_edges():
    edges = {}
    for name, path in MODULES.items():
        edges[name] = sorted({module for module in _imports(name, path) if module in MODULES
                              and module != name})
    return edges


def _cycles(edges):
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, components = {}, {}, [], set(), []

    def visit(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in edges[node]:
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for node in sorted(edges):
        if node not in index:
            visit(node)
    return components


def test_cycle_finder_finds_a_planted_cycle():
    edges = {'a': ['b'], 'b': ['c'], 'c': ['a'], 'd': ['a'], 'e': ['e2'], 'e2': []}
    assert _cycles(edges) == [['a', 'b', 'c']]


def test_no_import_cycle():
    assert _cycles(_project_edges()) == []


def test_packages_import_only_downwards():
    upward = []
    for name, path in MODULES.items():
        allowed = LAYERS[name.split('.')[0]]
        for module in _imports(name, path):
            top = module.split('.')[0]
            if top in LAYERS and top not in allowed:
                upward.append(f'{name} imports {module}')
    assert upward == []


def test_core_and_applications_are_ros_free():
    ros = []
    for name, path in MODULES.items():
        if name.split('.')[0] in ROS_PACKAGES:
            continue
        ros += [f'{name} imports {module}' for module in _imports(name, path)
                if ROS_MODULES.match(module) and module not in ROS_MODULES_IN_CORE]
    assert ros == []


@pytest.mark.parametrize('name', sorted(MODULES))
def test_module_size(name):
    lines = len(MODULES[name].read_text().splitlines())
    assert lines <= MAX_LINES, f'{MODULES[name].relative_to(REPO)}: {lines} lines'


def _layout_rows():
    text = (REPO / 'README.md').read_text()
    section = text.split('\n## Layout\n', 1)[1].split('\n## ', 1)[0]
    paths = []
    for line in section.splitlines():
        match = re.match(r'\| `([^`]+)` \|', line)
        if match:
            paths.append(match.group(1))
    return paths


def test_readme_layout_table_matches_the_tree():
    listed = _layout_rows()
    assert len(listed) == len(set(listed)), 'a path is listed twice'
    missing_on_disk = [path for path in listed if not (REPO / path).exists()]
    modules = {str(path.relative_to(REPO)) for path in MODULES.values()
               if path.name != '__init__.py'}
    packages = {str(path.parent.relative_to(REPO)) + '/' for path in MODULES.values()
                if path.name == '__init__.py'}
    assert missing_on_disk == []
    assert sorted(modules - set(listed)) == []
    assert sorted(packages - set(listed)) == []
