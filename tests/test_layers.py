"""The import graph of ``src/e2e_scale`` (every import statement, lazy and type-checking ones included, read
with :mod:`ast`): it has no cycle, and every import between top-level units runs down the layers. The test
suite's own modules import fixture modules (``tests/_*.py``), never another test module."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
TESTS = Path(__file__).resolve().parent

#: top-level units, lowest first; a unit imports only units of lower layers (never one of its own layer)
LAYERS: list[set[str]] = [
    {
        "e2e_scale",
        "errors",
        "fields",
        "markdown",
        "owned",
        "passes",
    },  # no package import
    {"plugins", "store"},
    {"geo"},  # geodesy, the ODD vocabulary (geo/odd_classes.py) and the splitting algorithms
    {"logs"},  # the log format: tables, maps, frames, checks
    {"world", "labeling", "model", "laws"},
    {"training", "importers"},
    {"sim", "protocol_choices"},  # protocol_choices: the Protocol rows that count the model
    {"config", "protocol"},  # the structured schema, with the plug-in groups' nodes
    {"stages"},
    {"study", "study_figures"},
    {"report"},  # the report stage and its sections read the study
    {"cli", "configs_gen"},  # configs_gen: the files written from the schema and the registry
]


def module_files() -> dict[str, Path]:
    out = {}
    for path in sorted((SRC / "e2e_scale").rglob("*.py")):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def imported(name: str, path: Path, known: set[str]) -> set[str]:
    """The package's modules ``name`` imports anywhere in its file, lazy imports included, type-only ones
    (under ``if TYPE_CHECKING:``, never run) left out (``from a import b``: ``a.b`` when that is a module,
    else ``a``)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    tree = ast.parse(path.read_text())
    type_only = {
        id(inner)
        for node in ast.walk(tree)
        if isinstance(node, ast.If)
        and getattr(node.test, "id", getattr(node.test, "attr", "")) == "TYPE_CHECKING"
        for inner in ast.walk(node)
    }
    for node in ast.walk(tree):
        if id(node) in type_only:
            continue
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join([*base, *([node.module] if node.module else [])])
            else:
                module = node.module or ""
            for alias in node.names:
                sub = f"{module}.{alias.name}"
                found.add(sub if sub in known else module)
    return {m for m in found if m in known and m != name}


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    files = module_files()
    return {name: imported(name, path, set(files)) for name, path in files.items()}


def cycles(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm, iteratively)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(component)
    return found


def unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def test_the_cycle_finder_finds_a_cycle():
    toy = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert cycles(toy) == [{"a", "b", "c"}]


def test_the_import_graph_has_no_cycle(graph):
    assert not cycles(graph), cycles(graph)


def test_every_unit_has_a_layer(graph):
    layered = set().union(*LAYERS)
    assert {unit(m) for m in graph} <= layered, {unit(m) for m in graph} - layered


def test_imports_run_down_the_layers(graph):
    rank = {name: depth for depth, layer in enumerate(LAYERS) for name in layer}
    upward = sorted(
        f"{m} imports {d}"
        for m, deps in graph.items()
        for d in deps
        if unit(m) != unit(d) and rank[unit(d)] >= rank[unit(m)]
    )
    assert not upward, upward


def test_no_test_module_imports_another():
    """What tests share lives in conftest.py or a fixture module (tests/_*.py), so each test module stands
    alone (pytest may import it under another name, or not at all)."""
    test_modules = {p.stem for p in TESTS.glob("test_*.py")}
    offenders = []
    for path in sorted(TESTS.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module or ""]
            offenders += [f"{path.name} imports {n}" for n in names if n.split(".")[0] in test_modules]
    assert not offenders, offenders
