"""The import graph of the packages, read from their source (AST, nothing imported).

Every import counts, also one inside a function (a "lazy" import that dodges a circle at
run time is still a circle in the design), except those under `if TYPE_CHECKING:`.
`from pkg import name` is an edge to the submodule pkg.name when there is one, else to pkg
(its __init__). Asserted: no cycle within simulator/ or vision/, and neither imports rig/
(ARCHITECTURE.md: data flows one way), and no cycle within rig/ either.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rig", "simulator", "vision")


def module_names(root: Path, packages=PACKAGES) -> dict[str, Path]:
    """{dotted module name: file} of the packages under root."""
    out = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.AST):
    """Import nodes of a module, skipping `if TYPE_CHECKING:` bodies."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def import_graph(root: Path = ROOT, packages=PACKAGES) -> dict[str, set[str]]:
    """{module: modules of the packages it imports}."""
    mods = module_names(root, packages)
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        is_pkg = path.name == "__init__.py"
        for node in _imports(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    here = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    here = here[: len(here) - (node.level - 1)]
                    base = ".".join([*here, base] if base else here)
                targets = [
                    f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names
                ]
            for t in targets:
                while t and t not in mods:  # `import a.b.c`: the longest module it names
                    t = t.rpartition(".")[0]
                if t and t != mod:
                    graph[mod].add(t)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on, stack, out = set(), [], []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def within(graph: dict[str, set[str]], pkg: str) -> dict[str, set[str]]:
    inside = {m for m in graph if m == pkg or m.startswith(pkg + ".")}
    return {m: graph[m] & inside for m in inside}


def _show(comps) -> str:
    return "; ".join(" <-> ".join(c) for c in comps)


GRAPH = import_graph()


def test_the_scan_finds_a_lazy_circle_and_resolves_relative_and_submodule_imports(tmp_path):
    pkg = tmp_path / "simulator"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from simulator.a import f\n")
    (pkg / "a.py").write_text("from . import b\n\ndef f():\n    from simulator.b import g\n")
    (pkg / "b.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from simulator import c\n"
        "def g():\n    from .a import f  # lazy: still a circle\n"
    )
    (pkg / "c.py").write_text("import simulator.a\nfrom simulator import f\n")
    g = import_graph(tmp_path, ("simulator",))
    assert g == {
        "simulator": {"simulator.a"},
        "simulator.a": {"simulator.b"},
        "simulator.b": {"simulator.a"},  # not c: a TYPE_CHECKING import
        "simulator.c": {"simulator.a", "simulator"},
    }
    assert cycles(g) == [["simulator.a", "simulator.b"]]


def test_the_scan_sees_the_packages():
    assert {"simulator.path", "simulator.blocking", "vision", "rig.cli"} <= set(GRAPH)
    assert "simulator.solver" in GRAPH["simulator.path"]


@pytest.mark.parametrize("pkg", ["simulator", "vision"])
def test_no_import_cycle_within(pkg):
    found = cycles(within(GRAPH, pkg))
    assert not found, f"import cycles in {pkg}/: {_show(found)}"


@pytest.mark.parametrize("pkg", ["simulator", "vision"])
def test_imports_nothing_from_rig(pkg):
    bad = sorted(
        f"{m} -> {t}"
        for m, ts in within(GRAPH, pkg).items()
        for t in GRAPH[m]
        if t == "rig" or t.startswith("rig.")
    )
    assert not bad, f"{pkg}/ must know nothing of rig/ (ARCHITECTURE.md): {', '.join(bad)}"


def test_no_import_cycle_within_rig():
    found = cycles(within(GRAPH, "rig"))
    assert not found, f"import cycle(s) in rig/: {_show(found)}"
