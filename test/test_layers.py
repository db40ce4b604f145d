# Copyright 2026 The imgp_mapping Authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
The package's imports, read statically: no cycles, and layers that only point down.

Every ``import`` and ``from ... import`` of every module counts, at any depth (inside
functions too: a late import is still a dependency). Imports under ``if TYPE_CHECKING:`` never
run, so they are left out of the cycle check only; they must still respect the layers.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
import pathlib

import imgp_mapping

PACKAGE = pathlib.Path(imgp_mapping.__file__).parent
ROOT = 'imgp_mapping'

#: what each layer may import besides itself; ``root`` is the package's own ``__init__``
CORE = frozenset({'options', 'geometry', 'gp', 'models', 'online', 'files', 'eval', 'sim'})
ALLOWED: dict[str, frozenset[str]] = {
    # the option declarations, under every layer that declares options
    'options': frozenset(),
    'geometry': frozenset({'options'}),
    'gp': frozenset({'options', 'geometry'}),
    'models': frozenset({'options', 'geometry', 'gp'}),
    'online': frozenset({'options', 'geometry', 'gp', 'models'}),
    'files': frozenset({'options', 'geometry'}),
    'eval': frozenset({'options', 'geometry', 'files'}),
    'sim': frozenset({'options', 'geometry'}),
    'experiments': CORE,
    'ros': CORE | {'experiments'},
    # the dispatcher finds its commands by name through importlib, never by an import
    'cli': frozenset(),
    '__main__': frozenset({'cli'}),
    'root': frozenset(),
}
ROS_PREFIXES = ('rclpy', 'rcl_interfaces', 'builtin_interfaces', 'std_srvs', 'rosidl')


@dataclass(frozen=True)
class Import:
    """One import statement's target, as the module that holds it sees it."""

    source: str
    target: str
    line: int
    type_checking: bool


def module_name(path: pathlib.Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix('')
    return '.'.join(rel.parts).removesuffix('.__init__')


def modules() -> dict[str, pathlib.Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob('*.py'))}


def layer(module: str) -> str:
    parts = module.split('.')
    return 'root' if len(parts) == 1 else parts[1]


def _is_type_checking(test: ast.expr) -> bool:
    return ((isinstance(test, ast.Name) and test.id == 'TYPE_CHECKING')
            or (isinstance(test, ast.Attribute) and test.attr == 'TYPE_CHECKING'))


def _targets(node: ast.Import | ast.ImportFrom, source: str, is_package: bool,
             known: set[str]) -> list[str]:
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = node.module or ''
    if node.level:
        anchor = source.split('.')
        anchor = anchor if is_package else anchor[:-1]
        anchor = anchor[:len(anchor) - (node.level - 1)]
        base = '.'.join(anchor + ([base] if base else []))
    # ``from package import module`` imports the module; ``from module import name`` the module
    subs = [f'{base}.{alias.name}' for alias in node.names]
    found = [s for s in subs if s in known]
    return found if len(found) == len(subs) else [base] + found


def imports() -> list[Import]:
    """Every import of every module of the package."""
    known = set(modules())
    out: list[Import] = []
    for name, path in modules().items():
        tree = ast.parse(path.read_text(), filename=str(path))
        is_package = path.name == '__init__.py'

        def visit(node: ast.AST, guarded: bool, name: str = name,
                  is_package: bool = is_package) -> None:
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                out.extend(Import(name, t, node.lineno, guarded)
                           for t in _targets(node, name, is_package, known))
            if isinstance(node, ast.If) and _is_type_checking(node.test):
                for child in node.body:
                    visit(child, True)
                for child in node.orelse:
                    visit(child, guarded)
                return
            for child in ast.iter_child_nodes(node):
                visit(child, guarded)

        visit(tree, False)
    return out


def internal(target: str) -> bool:
    return target == ROOT or target.startswith(ROOT + '.')


def is_ros(target: str) -> bool:
    top = target.split('.')[0]
    return top.startswith(ROS_PREFIXES) or top.endswith('_msgs')


def find_cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module, or a module importing itself."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1 or v in edges.get(v, ()):
                cycles.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            connect(v)
    return cycles


def test_finds_late_and_guarded_imports() -> None:
    found = {(i.source, i.target): i for i in imports()}
    # a late import inside a function counts
    late = found[('imgp_mapping.models.adapters', 'imgp_mapping.models.imgp.mixture')]
    assert not late.type_checking
    guarded = found[('imgp_mapping.experiments.plotting', 'imgp_mapping.sim.world')]
    assert guarded.type_checking
    assert 'imgp_mapping.geometry.grid' in modules() and all(layer(m) in ALLOWED
                                                             for m in modules())


def test_find_cycles_on_a_known_graph() -> None:
    edges = {'a': {'b'}, 'b': {'c'}, 'c': {'a'}, 'd': {'d'}, 'e': {'a'}}
    assert find_cycles(edges) == [['a', 'b', 'c'], ['d']]
    assert find_cycles({'a': {'b'}, 'b': set()}) == []


def test_no_import_cycles() -> None:
    edges: dict[str, set[str]] = {}
    for i in imports():
        if internal(i.target) and not i.type_checking:
            edges.setdefault(i.source, set()).add(i.target)
    assert find_cycles(edges) == []


def test_core_never_imports_ros_or_experiments() -> None:
    bad = [f'{i.source}:{i.line} imports {i.target}' for i in imports()
           if layer(i.source) in CORE
           and (is_ros(i.target) or layer(i.target) in ('ros', 'experiments')
                and internal(i.target))]
    assert bad == []


def test_layers_only_point_down() -> None:
    bad = []
    for i in imports():
        if not internal(i.target):
            continue
        src, dst = layer(i.source), layer(i.target)
        if dst != src and dst != 'root' and dst not in ALLOWED[src]:
            bad.append(f'{i.source}:{i.line} ({src}) imports {i.target} ({dst})')
    assert bad == []


def test_cli_names_existing_command_modules() -> None:
    from imgp_mapping.cli import COMMANDS

    for module, *_ in COMMANDS.values():
        assert module in modules(), module
        assert layer(module) in ('experiments', 'ros'), module
