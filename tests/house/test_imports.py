"""The layering claims of docs/architecture.md, checked on the code itself.

- Every module of the vocabulary (`starshade_msgs_py`) imports without rclpy and without any
  ROS message package; so does every module of `starshade_sim.bag` (the bag tools), which also
  needs neither Dask nor rclpy.
- No import cycle anywhere in src/, and the subpackages of `starshade_sim` import only
  downward (mc → run → bag; live → bag).
"""
from __future__ import annotations

import ast
import importlib.metadata
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / 'src'


def _ros_top_level_modules() -> list[str]:
    """Every top-level module installed by a ROS 2 wheel (distributions named ros-*)."""
    dists = importlib.metadata.packages_distributions()
    return sorted(m for m, names in dists.items() if any(n.lower().startswith('ros-') for n in names))


def _submodules(package: str) -> list[str]:
    path = SRC / package.replace('.', '/')
    return [package, *(f'{package}.{m.name}' for m in pkgutil.walk_packages([str(path)]))]


# Runs in a fresh interpreter: blocking by sys.modules[name] = None makes `import name` raise.
_PROBE = '''
import importlib, json, sys
blocked, modules = json.loads(sys.argv[1]), json.loads(sys.argv[2])
for name in blocked:
    sys.modules[name] = None
failed = {}
for m in modules:
    try:
        importlib.import_module(m)
    except ImportError as e:
        failed[m] = str(e)
print(json.dumps(failed))
'''


def _import_blocked(blocked: list[str], modules: list[str]) -> dict[str, str]:
    out = subprocess.run([sys.executable, '-c', _PROBE, json.dumps(blocked), json.dumps(modules)],
                         capture_output=True, text=True, check=True, timeout=300)
    return json.loads(out.stdout)


def test_the_ros_modules_are_found():
    """The block list is not empty: the probe below would prove nothing otherwise."""
    ros = _ros_top_level_modules()
    assert {'rclpy', 'geometry_msgs', 'nav_msgs', 'builtin_interfaces', 'diagnostic_msgs'} <= set(ros)


def test_the_probe_catches_a_ros_import():
    """A module that imports ROS fails the probe (so a pass below means something)."""
    assert set(_import_blocked(_ros_top_level_modules(), ['starshade_ros.messages'])) == {'starshade_ros.messages'}


def test_vocabulary_imports_without_ros():
    modules = _submodules('starshade_msgs_py')
    assert len(modules) >= 10
    assert _import_blocked(_ros_top_level_modules(), modules) == {}


def test_bag_tools_import_without_ros_or_dask():
    modules = _submodules('starshade_sim.bag')
    assert 'starshade_sim.bag.analysis' in modules and 'starshade_sim.bag.offline' in modules
    assert _import_blocked([*_ros_top_level_modules(), 'dask', 'distributed'], modules) == {}


# ----------------------------------------------------------------------------- import graph

def _module_name(path: Path) -> str:
    rel = path.relative_to(SRC).with_suffix('')
    parts = rel.parts[:-1] if rel.name == '__init__' else rel.parts
    return '.'.join(parts)


def import_graph() -> dict[str, set[str]]:
    """Module → the project modules it imports (any import statement, top level or not)."""
    files = {_module_name(p): p for p in SRC.rglob('*.py')}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        is_pkg = path.name == '__init__.py'
        edges: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ''
                if node.level:
                    anchor = name.split('.') if is_pkg else name.split('.')[:-1]
                    anchor = anchor[:len(anchor) - (node.level - 1)]
                    base = '.'.join([*anchor, base] if base else anchor)
                targets = [f'{base}.{a.name}' for a in node.names] + [base]
            for t in targets:
                # the longest prefix that is a project module
                parts = t.split('.')
                for k in range(len(parts), 0, -1):
                    cand = '.'.join(parts[:k])
                    if cand in files and cand != name:
                        edges.add(cand)
                        break
        graph[name] = edges
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            # a package's __init__ importing its own submodules is not a cycle of the layering
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in graph:
        if v not in index:
            visit(v)
    return out


def _without_package_inits(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """Edges into a package (`from pkg import mod`) count as edges into the module imported."""
    return {m: {t for t in e if not (graph.get(t) is not None and (SRC / t.replace('.', '/')).is_dir())}
            for m, e in graph.items()}


def test_no_import_cycle_in_src():
    assert _cycles(_without_package_inits(import_graph())) == []


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({'a': {'b'}, 'b': {'c'}, 'c': {'a'}, 'd': {'a'}}) == [['a', 'b', 'c']]


# Which subpackage of starshade_sim may import which (docs/architecture.md, "Dependency direction").
ALLOWED = {
    'starshade_sim.bag': set(),
    # the recorder serves Foxglove with the ROS-free server module replay_bag.py serves a bag with
    'starshade_sim.run': {'starshade_sim.bag', 'starshade_sim.live.foxglove_bridge'},
    'starshade_sim.mc': {'starshade_sim.run', 'starshade_sim.bag'},
    'starshade_sim.live': {'starshade_sim.bag'},
}
# The cores and the vocabulary never import the simulation layer or the ROS shell kit.
LOWER = ('starshade_msgs_py', 'starshade_env', 'starshade_gnc', 'starshade_sensing')


@pytest.mark.parametrize('layer', sorted(ALLOWED))
def test_simulation_layers_import_only_downward(layer):
    graph = import_graph()
    bad = []
    for module, edges in graph.items():
        if not module.startswith(layer + '.'):
            continue
        for t in edges:
            outside = t.startswith('starshade_sim.') and not t.startswith(layer)
            if outside and not any(t == a or t.startswith(a + '.') for a in ALLOWED[layer]):
                bad.append(f'{module} → {t}')
    assert bad == []


def test_vocabulary_and_cores_do_not_import_upward():
    graph = import_graph()
    bad = [f'{m} → {t}' for m, edges in graph.items() if m.startswith(LOWER) for t in edges
           if t.startswith('starshade_sim') or (t.startswith('starshade_ros') and not m.endswith(('.node', '.nodes')))]
    assert bad == []
    vocabulary_up = [f'{m} → {t}' for m, edges in graph.items() if m.startswith('starshade_msgs_py')
                     for t in edges if not t.startswith('starshade_msgs_py')]
    assert vocabulary_up == []


def test_every_package_directory_is_a_regular_package():
    """setuptools' find_packages (a non-editable install, the docker image) skips a directory
    without __init__.py: every directory of src/ holding Python modules must have one."""
    dirs = {p.parent for p in SRC.rglob('*.py')} - {SRC}
    missing = sorted(str(d.relative_to(SRC)) for d in dirs if not (d / '__init__.py').is_file())
    assert missing == []
