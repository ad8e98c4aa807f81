"""The package rules of docs/architecture.md: cores are ROS-free, imports go one way."""

import ast
import importlib.util
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import afm_controllers
import afm_msgs_py
import afm_stage_sim

#: Front ends that are ROS by nature: nodes, the rclpy plumbing, benches and tools that
#: start or measure a ROS graph.  Everything else must import without rclpy.
ROS_FRONT_ENDS = ('.nodes.', '.ros.', '.ros')
ROS_TOOLS = {
    'afm_stage_sim.bench.stage', 'afm_stage_sim.bench.record', 'afm_stage_sim.bench.relay_ring',
    'afm_stage_sim.cli.open_loop_demo', 'afm_controllers.bench.loop',
    'afm_controllers.bench.startup',
}
#: What each package must not import (its layer rule).
FORBIDDEN = {
    'afm_msgs_py': ('afm_stage_sim', 'afm_controllers'),
    'afm_stage_sim': ('afm_controllers',),
    'afm_controllers': (),
}


def _modules(package):
    yield package.__name__
    for info in pkgutil.walk_packages(package.__path__, package.__name__ + '.'):
        yield info.name


ALL_MODULES = sorted(m for p in (afm_msgs_py, afm_stage_sim, afm_controllers)
                     for m in _modules(p))
CORE_MODULES = [m for m in ALL_MODULES
                if not any(tag in m + '.' for tag in ROS_FRONT_ENDS) and m not in ROS_TOOLS]


def test_the_layers_exist_as_subpackages():
    # The folders say the architecture: one subpackage per layer.
    for layer in ('hysteresis', 'plant', 'identification', 'io', 'bench', 'nodes', 'cli'):
        assert f'afm_stage_sim.{layer}' in ALL_MODULES, layer
    for layer in ('ros', 'bag', 'nodes', 'cli'):
        assert f'afm_msgs_py.{layer}' in ALL_MODULES, layer
    for layer in ('design', 'filters', 'loop', 'scan', 'study', 'nodes', 'cli', 'bench'):
        assert f'afm_controllers.{layer}' in ALL_MODULES, layer


@pytest.mark.parametrize('module', CORE_MODULES)
def test_core_modules_import_neither_rclpy_nor_a_higher_layer(module):
    forbidden = ('rclpy',) + FORBIDDEN[module.split('.')[0]]
    code = (f'import sys, {module}; '
            f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {forbidden!r}); "
            "print(','.join(bad))")
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == '', f'{module} imports {proc.stdout.strip()}'


@pytest.mark.parametrize('module', sorted(
    m for m in set(ALL_MODULES) - set(CORE_MODULES) if FORBIDDEN[m.split('.')[0]]))
def test_ros_front_ends_keep_the_layer_rule(module):
    forbidden = FORBIDDEN[module.split('.')[0]]
    code = (f'import sys, {module}; '
            f"print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in {forbidden!r})))")
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == '', proc.stdout + proc.stderr


def _imports(module, path, known):
    # Every project module `module` imports, at the top or inside a function; imports
    # only a type checker runs (`if TYPE_CHECKING:`) are not dependencies.
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and 'TYPE_CHECKING' in ast.unparse(node.test):
            node.body = []
    package = module if path.name == '__init__.py' else module.rpartition('.')[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:
                parts = package.split('.')[:len(package.split('.')) - node.level + 1]
                base = '.'.join(parts + ([base] if base else []))
            names = [f'{base}.{a.name}' if f'{base}.{a.name}' in known else base
                     for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in known:
                name = name.rpartition('.')[0]
            if name and name != module and known[name].name != '__init__.py':
                yield name


def test_no_two_modules_import_each_other_even_inside_a_function():
    # An import inside a function hides a cycle from the import system, not from a reader:
    # each module's dependencies go one way (docs/architecture.md).
    known = {m: Path(importlib.util.find_spec(m).origin) for m in ALL_MODULES}
    graph = {m: set(_imports(m, path, known)) for m, path in known.items()}
    cycles = []
    for start in graph:                     # a path back to start is a cycle
        seen, todo = set(), [(start, (start,))]
        while todo:
            node, trail = todo.pop()
            for nxt in graph[node]:
                if nxt == start:
                    cycles.append(' -> '.join(trail + (start,)))
                elif nxt not in seen:
                    seen.add(nxt)
                    todo.append((nxt, trail + (nxt,)))
    assert not cycles, 'import cycles:\n' + '\n'.join(sorted(set(cycles))[:10])


def test_only_command_line_modules_import_command_line_modules():
    # A tool's module holds its parser and its report; what another module needs from it
    # belongs in a library module (docs/architecture.md).
    known = {m: Path(importlib.util.find_spec(m).origin) for m in ALL_MODULES}
    wrong = sorted(f'{m} imports {n}' for m, path in known.items() if '.cli' not in m
                   for n in _imports(m, path, known) if '.cli.' in n + '.')
    assert not wrong, '\n'.join(wrong)


#: afm_controllers' layers, lowest first: a layer imports only the layers before it (and the
#: package's own top-level modules: errors, schema, the design cache, plots).
CONTROLLER_LAYERS = ('design', 'filters', 'loop', 'scan', 'study')


def test_afm_controllers_layers_import_only_the_layers_below():
    known = {m: Path(importlib.util.find_spec(m).origin) for m in ALL_MODULES}
    wrong = []
    for module, path in known.items():
        parts = module.split('.')
        if parts[0] != 'afm_controllers' or len(parts) < 3 or parts[1] not in CONTROLLER_LAYERS:
            continue
        rank = CONTROLLER_LAYERS.index(parts[1])
        for name in _imports(module, path, known):
            layer = name.split('.')[1] if name.startswith('afm_controllers.') else None
            if layer in CONTROLLER_LAYERS and CONTROLLER_LAYERS.index(layer) > rank:
                wrong.append(f'{module} imports {name}')
    assert not wrong, '\n'.join(sorted(wrong))
