"""The package's shape, read from its source with `ast`: no import cycle among `talon/` modules, and no module
that reaches outside the package through its own file's path (`Path(__file__).parents[2]` is the clone, which an
installed package does not have)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "talon"


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def owner(name: str) -> str | None:
    """The `talon` module that `import name` loads last: `name` itself, or its closest enclosing module."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def imports(name: str) -> set[str]:
    """The `talon` modules `name` imports anywhere in its body (a function's lazy import counts: it runs)."""
    path = MODULES[name]
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            found.update(f"{base}.{alias.name}" if f"{base}.{alias.name}" in MODULES else base for alias in node.names)
    return {o for o in map(owner, found) if o is not None and o != name}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each a cycle or several."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while (w := stack.pop()) != v:
                component.append(w)
            if component:
                found.append(sorted([v, *component]))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_the_cycle_finder_finds_a_cycle_and_passes_a_chain():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_no_import_cycle_in_the_package():
    graph = {name: imports(name) for name in MODULES}
    assert "talon.inference.network" in graph["talon.inference.pipeline"]  # the graph sees imports at all
    assert cycles(graph) == []


def test_export_depends_on_inference_never_the_reverse():
    inference = {n for n in MODULES if n.startswith("talon.inference")}
    export = {n for n in MODULES if n.startswith("talon.export")}
    assert any(imports(n) & inference for n in export)
    assert not any(imports(n) & export for n in inference)


def parent_hops(node: ast.AST) -> float | None:
    """How many folders up from its own file an expression built on `__file__` goes (`Path(__file__).parent` is
    1: the module's folder); None for an expression not built on `__file__`, infinity for one that cannot be
    counted (`parents[i]`, `parents` iterated)."""
    if isinstance(node, ast.Name):
        return 0 if node.id == "__file__" else None
    if isinstance(node, ast.Call):
        if isinstance(node.func, ast.Attribute) and node.func.attr in ("resolve", "absolute"):
            return parent_hops(node.func.value)
        return max((h for h in map(parent_hops, node.args) if h is not None), default=None)
    if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Attribute) and node.value.attr == "parents":
        base = parent_hops(node.value.value)
        if base is None:
            return None
        return base + node.slice.value + 1 if isinstance(node.slice, ast.Constant) else float("inf")
    if isinstance(node, ast.Attribute) and node.attr in ("parent", "parents"):
        base = parent_hops(node.value)
        return None if base is None else base + (1 if node.attr == "parent" else float("inf"))
    return None


def farthest(tree: ast.AST) -> dict[str, float]:
    """Each `__file__` expression in `tree` (source text) -> its `parent_hops`; a `parents` indexed by a
    constant is counted with its index, not as `parents` alone."""
    indexed = {id(node.value) for node in ast.walk(tree) if isinstance(node, ast.Subscript)}
    return {ast.unparse(node): hops for node in ast.walk(tree)
            if id(node) not in indexed and (hops := parent_hops(node)) is not None}


def reach(path: Path) -> list[str]:
    """Each `__file__` expression of a module that leaves `talon/`, as source text."""
    depth = len(path.relative_to(PACKAGE).parts)  # folders from the file up to and including talon/
    return [text for text, hops in farthest(ast.parse(path.read_text(), str(path))).items() if hops > depth]


@pytest.mark.parametrize(("source", "depth", "leaves"), [
    ("Path(__file__).parent / 'ui'", 2, False),  # talon/serve/x.py: its own folder
    ("Path(__file__).resolve().parents[1]", 2, False),  # talon/serve/x.py: talon/
    ("Path(__file__).resolve().parents[2] / 'search_spaces'", 2, True),
    ("Path(__file__).resolve().parents[1]", 1, True),  # talon/x.py: the clone
    ("Path(__file__).parent.parent", 1, True),
])
def test_the_reach_check_counts_folders_up(source, depth, leaves):
    assert (max(farthest(ast.parse(source)).values()) > depth) is leaves


def test_no_module_reaches_outside_the_package():
    assert {str(p.relative_to(PACKAGE)): r for p in MODULES.values() if (r := reach(p))} == {}
