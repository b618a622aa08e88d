"""
The package's layers: the core imports no ROS, and imports go one way.

Layers, bottom to top: ``core`` (model, control, simulation, metrics, interface names), then
``bag`` (MCAP files), then ``ros`` (the nodes) and ``analysis`` (metrics from recordings,
figures, experiments), then the top level: its modules (``runner``, ``launch_plan``, ...) and
packages (``verify``, ``cli``). Nothing below the top level imports it; and no module imports
itself through others: the graph of every import between the package's modules (module level
and inside functions) has no circle.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / 'reconfig_insmc'
ROS_PREFIXES = ('rclpy', 'rcl_interfaces', 'rosgraph_msgs', 'builtin_interfaces', 'ament_',
                'launch', 'rosidl', 'rpyutils')
#: the package layers each layer may import (besides itself)
ALLOWED = {'core': {'core'}, 'bag': {'core', 'bag'}, 'analysis': {'core', 'bag', 'analysis'},
           'ros': {'core', 'bag', 'ros'}}
#: the top level, bottom to top: a module (or package) imports only top-level ones below it. The
#: plan (what a run starts) is plain data under the runner that starts it; the command line is
#: the top. A top-level module not named here is held to the circle check only.
TOP = {'schedule': 0, 'supervisor': 0, 'run_description': 1, 'run_results': 1,
       'launch_plan': 2, 'runner': 2, 'verify': 3, 'cli': 4}


def _layer(path: Path) -> str:
    rel = path.relative_to(PKG)
    return rel.parts[0] if len(rel.parts) > 1 else 'top'


def _imports(path: Path):
    """Every module name imported anywhere in ``path`` (module level or inside functions)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            mod = _from_module(node, path)
            yield node.lineno, mod
            if mod == 'reconfig_insmc':
                for alias in node.names:
                    yield node.lineno, f'reconfig_insmc.{alias.name}'


def _is_ros(module: str) -> bool:
    return module.startswith(ROS_PREFIXES) or module.split('.')[0].endswith('_msgs')


def _violations():
    found = []
    for path in sorted(PKG.rglob('*.py')):
        layer = _layer(path)
        for lineno, mod in _imports(path):
            where = f'{path.relative_to(PKG.parent)}:{lineno}'
            if layer == 'core' and _is_ros(mod):
                found.append(f'{where}: the core imports {mod}')
            if mod.startswith('reconfig_insmc.') and layer in ALLOWED:
                target = mod.split('.')[1]
                target = target if (PKG / target).is_dir() else 'top'
                if target not in ALLOWED[layer]:
                    found.append(f'{where}: {layer}/ imports {mod} ({target} is above it)')
            if mod.startswith('reconfig_insmc.') and layer not in ALLOWED:
                me = path.stem if layer == 'top' else layer
                other = mod.split('.')[1]
                if other != me and TOP.get(other, -1) >= TOP.get(me, 99):
                    found.append(f'{where}: {me} imports {mod} ({other} is not below it)')
    return found


def _module_name(path: Path) -> str:
    parts = ('reconfig_insmc',) + path.relative_to(PKG).with_suffix('').parts
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


def _import_graph() -> dict:
    """Return module -> the modules it imports (``from P import N``: P.N if N is a module)."""
    files = {_module_name(p): p for p in sorted(PKG.rglob('*.py'))}
    graph = {}
    for name, path in files.items():
        edges = set()
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                base = _from_module(node, path)
                for alias in node.names:
                    sub = f'{base}.{alias.name}'
                    edges.add(sub if sub in files else base)
            elif isinstance(node, ast.Import):
                edges.update(a.name for a in node.names)
        graph[name] = sorted(e for e in edges if e in files and e != name)
    return graph


def _from_module(node: ast.ImportFrom, path: Path) -> str:
    """Return the module an ``ImportFrom`` in ``path`` names, a relative import resolved."""
    if node.level:
        parts = ('reconfig_insmc',) + path.relative_to(PKG).parts[:-1]
        base = '.'.join(parts[:len(parts) - node.level + 1])
        return f'{base}.{node.module}' if node.module else base
    return node.module


def _circle(graph: dict) -> list:
    """Return one circle of ``graph`` ([a, b, ..., a]), or [] if it has none."""
    state, stack = {}, []

    def visit(n):
        state[n] = 'open'
        stack.append(n)
        for m in graph.get(n, ()):
            if state.get(m) == 'open':
                return stack[stack.index(m):] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        state[n] = 'done'
        stack.pop()
        return []

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return []


def test_no_import_circle_among_the_modules():
    graph = _import_graph()
    assert 'reconfig_insmc.runner' in graph and 'reconfig_insmc.verify.engine' in graph
    assert _circle(graph) == []


def test_the_circle_check_sees_a_circle():
    """The checker itself: a <-> b, and a circle through three, are found; a tree is not."""
    assert _circle({'a': ['b'], 'b': ['a']}) == ['a', 'b', 'a']
    assert _circle({'a': ['b'], 'b': ['c'], 'c': ['a', 'd'], 'd': []}) == ['a', 'b', 'c', 'a']
    assert _circle({'a': ['b', 'c'], 'b': ['c'], 'c': []}) == []


def test_the_graph_sees_function_level_and_from_package_imports(tmp_path, monkeypatch):
    fake = tmp_path / 'reconfig_insmc'
    (fake / 'ros').mkdir(parents=True)
    (fake / 'ros' / '__init__.py').write_text('')
    (fake / 'ros' / 'node.py').write_text('def f():\n    from reconfig_insmc import plan\n')
    (fake / 'plan.py').write_text('from reconfig_insmc.ros import node\n')
    monkeypatch.setattr(sys.modules[__name__], 'PKG', fake)
    graph = _import_graph()
    assert graph['reconfig_insmc.plan'] == ['reconfig_insmc.ros.node']
    assert graph['reconfig_insmc.ros.node'] == ['reconfig_insmc.plan']
    assert _circle(graph) and _violations() == [
        'reconfig_insmc/ros/node.py:2: ros/ imports reconfig_insmc.plan (top is above it)']


def test_imports_go_one_way_and_the_core_names_no_ros_module():
    assert _violations() == []
    for name in TOP:  # the ranks name real modules
        assert (PKG / f'{name}.py').exists() or (PKG / name).is_dir(), name


def test_the_top_level_check_sees_an_import_of_a_module_above(tmp_path, monkeypatch):
    """The checker itself: the plan importing the runner is reported, the runner the plan not."""
    fake = tmp_path / 'reconfig_insmc'
    fake.mkdir()
    (fake / 'run_description.py').write_text('def f():\n    from reconfig_insmc import runner\n')
    (fake / 'runner.py').write_text('from reconfig_insmc.run_description import arm_plan\n')
    monkeypatch.setattr(sys.modules[__name__], 'PKG', fake)
    assert _violations() == ['reconfig_insmc/run_description.py:2: run_description imports '
                             'reconfig_insmc.runner (runner is not below it)']


def test_the_layer_check_sees_a_wrong_way_import(tmp_path, monkeypatch):
    """The checker itself: a core module importing rclpy or ros/ is reported."""
    fake = tmp_path / 'reconfig_insmc'
    (fake / 'core').mkdir(parents=True)
    (fake / 'core' / 'bad.py').write_text(
        'def f():\n    import rclpy\n    from reconfig_insmc.ros import common\n')
    monkeypatch.setattr(sys.modules[__name__], 'PKG', fake)
    (fake / 'ros').mkdir()
    found = _violations()
    assert len(found) == 2 and 'rclpy' in found[0] and 'ros/' not in found[0], found


#: the start of a child's code: a finder that makes every ROS module unimportable
ROS_BLOCKED = '''
import importlib.abc, sys
PREFIXES = {prefixes!r}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.startswith(PREFIXES) or name.split('.')[0].endswith('_msgs'):
            raise ImportError('blocked ROS module: ' + name)
        return None
sys.meta_path.insert(0, Block())
'''

BLOCKER = ROS_BLOCKED + '''
import pkgutil, importlib
import reconfig_insmc.core as core
for m in pkgutil.iter_modules(core.__path__):
    importlib.import_module('reconfig_insmc.core.' + m.name)
from reconfig_insmc.core.config import load_arm_config
from reconfig_insmc.core.simulation import simulate
res = simulate(load_arm_config('a'), 'insmc', duration=0.01)
assert not [k for k in sys.modules if k.startswith(PREFIXES)], sorted(sys.modules)
print('ok', len(list(pkgutil.iter_modules(core.__path__))))
'''


@pytest.mark.parametrize('blocked', [True, False])
def test_the_core_runs_with_ros_unimportable(blocked):
    """Import every core module and simulate 10 ms in a process where rclpy cannot be imported."""
    code = BLOCKER.format(prefixes=ROS_PREFIXES)
    if not blocked:  # the control: the blocker really blocks
        code = code.replace("import reconfig_insmc.core as core", "import rclpy")
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=120)
    if blocked:
        assert proc.returncode == 0 and proc.stdout.startswith('ok'), proc.stderr[-2000:]
    else:
        assert proc.returncode != 0 and 'blocked ROS module: rclpy' in proc.stderr


PLAN_WITHOUT_ROS = ROS_BLOCKED + '''
from reconfig_insmc import launch_plan, run_description, schedule
from reconfig_insmc.ros import arm_host
assert launch_plan.PlanError is run_description.PlanError is arm_host.PlanError
specs = launch_plan.arm_plan('a', 'insmc', record=False, output='{out}')
print('ok', len(specs))
'''


def test_the_plan_imports_no_ros_and_has_one_plan_error(tmp_path):
    """The launch files' plan (launch_plan, run_description) loads where rclpy cannot."""
    code = PLAN_WITHOUT_ROS.format(prefixes=ROS_PREFIXES, out=tmp_path)
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0 and proc.stdout.split() == ['ok', '3'], proc.stderr[-2000:]
