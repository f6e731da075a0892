"""Layering rules of the code base, checked on the source text (nothing is imported).

1. The import graph of lzbench (with methods/ and datasets/, which install as lzbench.methods and
   lzbench.datasets, see pyproject's package-dir) has no cycle. Imports inside functions count: a lazy
   import hides a cycle from the interpreter, not from the design. Plugin loading by name
   (`importlib.import_module("lzbench.methods")` in the registry) is not an import statement and is
   deliberately not seen.
2. No module is longer than MAX_LINES: past that a module holds more than one idea.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# folder -> the package name it installs as
PACKAGES = {"lzbench": "lzbench", "methods": "lzbench.methods", "datasets": "lzbench.datasets"}
MAX_LINES = 700


def module_files() -> dict[str, Path]:
    """Dotted module name -> source file, for every module of the installed package."""
    out: dict[str, Path] = {}
    for folder, package in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([package, *parts])] = path
    return out


def _target(name: str, known: set[str]) -> str | None:
    """The deepest known module `name` refers to: `a.b.c` is module a.b.c, or attribute c of a.b."""
    while name:
        if name in known:
            return name
        name = name.rpartition(".")[0]
    return None


def imports_of(module: str, path: Path, known: set[str]) -> set[str]:
    """Modules of the package that `module` imports anywhere in its body (functions included)."""
    is_package = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against this module's package
                anchor = module.split(".") if is_package else module.split(".")[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            # `from pkg import sub` imports module pkg.sub when there is one, else an attribute of pkg
            names = [f"{base}.{alias.name}" for alias in node.names] if base else []
        else:
            continue
        for name in names:
            target = _target(name, known)
            if target is not None and target != module:
                out.add(target)
    return out


def import_graph() -> dict[str, set[str]]:
    files = module_files()
    known = set(files)
    return {m: imports_of(m, p, known) for m, p in files.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), each sorted, largest first."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:  # recursion depth is bounded by the module count (a few hundred)
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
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
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found, key=lambda c: (-len(c), c))


def example_cycle(graph: dict[str, set[str]], component: list[str]) -> list[str]:
    """One concrete loop through the component's first module, for a readable failure message."""
    members, start = set(component), component[0]
    paths = {start: [start]}
    frontier = [start]
    while frontier:  # breadth first: the shortest loop back to `start`
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & members):
                if w == start:
                    return paths[v] + [start]
                if w not in paths:
                    paths[w] = paths[v] + [w]
                    nxt.append(w)
        frontier = nxt
    return component


def test_graph_sees_the_packages_and_their_imports():
    # guards the test itself: a parser that found nothing would pass the cycle check vacuously
    graph = import_graph()
    assert {"lzbench", "lzbench.registry", "lzbench.backends", "lzbench.methods.cenet"} <= set(graph)
    assert "lzbench.registry" in graph["lzbench.methods.cenet"]
    assert "lzbench.backends.base" in graph["lzbench.backends.ort_backend"]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_import_graph_has_no_cycle():
    graph = import_graph()
    found = cycles(graph)
    assert not found, "import cycles:\n" + "\n".join(
        f"  {' -> '.join(example_cycle(graph, c))}  (component: {', '.join(c)})" for c in found
    )


def test_no_module_is_oversized():
    sizes = {m: len(p.read_text().splitlines()) for m, p in module_files().items()}
    big = sorted((n, m) for m, n in sizes.items() if n > MAX_LINES)
    assert not big, f"modules over {MAX_LINES} lines: " + ", ".join(f"{m} ({n})" for n, m in big[::-1])


def test_no_private_name_crosses_a_module():
    # a name with a leading underscore is its module's own business: another module that needs it
    # needs a public function instead (e.g. registry.get_dataset_class, not registry._DATASETS)
    files = module_files()
    crossing = []
    for module, path in files.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "lzbench":
                crossing += [f"{module}: {node.module}.{a.name}" for a in node.names if a.name.startswith("_")]
    assert not crossing, "private names imported across modules: " + ", ".join(crossing)
