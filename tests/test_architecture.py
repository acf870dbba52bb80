"""The import rules of ``docs/architecture.md``, checked on the source: layers, commands, cycles.

Every import counts, the function-local and ``TYPE_CHECKING`` ones too: a module that imports
a later stage only inside a function still depends on it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("thaumatrope", "data_schema", "renderer", "study", "analysis")
#: Lowest first: a module may import its own layer and those below it, never one above.
LAYERS = (
    ("kernel", ("thaumatrope",)),
    ("schemas", ("data_schema",)),
    ("renderer", ("renderer",)),
    ("study.design", ("study.design",)),
    ("study.data", ("study.data",)),
    ("study.session", ("study.session",)),
    ("study.observers", ("study.observers",)),
    ("study.presentation", ("study.presentation",)),
    ("analysis", ("analysis",)),
    ("commands", ("renderer.cli", "study.cli", "analysis.cli")),
    ("dispatcher", ("thaumatrope.cli", "thaumatrope.__main__")),
)
#: The command-line modules: only the dispatcher imports them.
COMMAND_MODULES = ("renderer.cli", "study.cli", "analysis.cli", "thaumatrope.cli", "thaumatrope.__main__")


def module_name(path: Path) -> str:
    """``renderer/raycast.py`` -> ``renderer.raycast``; a package's ``__init__.py`` -> the package."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def project_modules() -> dict[str, Path]:
    """Every module of the project's packages, by name."""
    return {module_name(p): p for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))}


def imports_of(source: str, name: str, is_package: bool, known: set[str]) -> set[str]:
    """The project modules ``source`` (module ``name``) imports, anywhere in it."""
    found = set()
    package = name if is_package else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            targets = [f"{base}.{alias.name}" for alias in node.names] + [base]
        else:
            continue
        for target in targets:
            while target and target not in known:  # ``from a.b import c``: c a module, else a.b
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def import_graph(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the project modules it imports."""
    known = set(modules)
    return {
        name: imports_of(path.read_text(), name, path.name == "__init__.py", known) for name, path in modules.items()
    }


def layer_of(name: str) -> int:
    """Index in :data:`LAYERS` of the most specific layer holding module ``name``."""
    best, length = None, -1
    for index, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if (name == prefix or name.startswith(prefix + ".")) and len(prefix) > length:
                best, length = index, len(prefix)
    if best is None and name == "study":
        return 2  # the study package's own __init__ imports nothing
    assert best is not None, f"{name}: in no layer of LAYERS"
    return best


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    """``a imports b`` for every import of a higher layer."""
    return sorted(
        f"{a} ({LAYERS[layer_of(a)][0]}) imports {b} ({LAYERS[layer_of(b)][0]})"
        for a, targets in graph.items()
        for b in targets
        if layer_of(b) > layer_of(a)
    )


def command_violations(graph: dict[str, set[str]]) -> list[str]:
    """A module other than the dispatcher importing a command-line module."""
    dispatcher = {"thaumatrope.cli", "thaumatrope.__main__"}
    return sorted(
        f"{a} imports the command module {b}"
        for a, targets in graph.items()
        if a not in dispatcher
        for b in targets
        if b in COMMAND_MODULES
    )


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected set of more than one module (Tarjan), each sorted."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in sorted(graph.get(node, ())):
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
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph(project_modules())


def test_every_module_is_in_a_layer(graph):
    for name in graph:
        layer_of(name)


def test_no_module_imports_a_later_layer(graph):
    assert layer_violations(graph) == []


def test_no_library_module_imports_a_command_module(graph):
    assert command_violations(graph) == []


def test_the_project_imports_no_cycle(graph):
    assert cycles(graph) == []


def test_benchmarks_scripts_and_tests_are_never_imported_by_the_packages(graph):
    outside = ("benchmarks", "scripts", "tests")
    for name, path in project_modules().items():
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom | ast.Import):
                names = [node.module or ""] if isinstance(node, ast.ImportFrom) else [a.name for a in node.names]
                assert not any(n.split(".")[0] in outside for n in names), f"{name} imports {names}"


def test_the_checks_find_what_they_are_for():
    """A planted upward import, a library importing a command module, and a cycle are each found."""
    planted = {
        "renderer.render": {"study.design.stimuli"},
        "study.design.stimuli": {"renderer.cli", "renderer.render"},
        "renderer.cli": set(),
    }
    assert layer_violations(planted) == [
        "renderer.render (renderer) imports study.design.stimuli (study.design)",
        "study.design.stimuli (study.design) imports renderer.cli (commands)",
    ]
    assert command_violations(planted) == ["study.design.stimuli imports the command module renderer.cli"]
    assert cycles(planted) == [["renderer.render", "study.design.stimuli"]]
    source = "from . import render\nfrom ..study.design import stimuli\nimport renderer.camera as c\n"
    known = {"renderer.render", "renderer.camera", "study.design.stimuli"}
    assert imports_of(source, "renderer.probes", False, known) == known
