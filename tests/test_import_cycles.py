"""Imports run one way: no module of ``prioctl`` or of the CLI imports, through any chain,
a module that imports it back.

The walk reads the source with :mod:`ast` and runs nothing. Every ``import`` and
``from … import`` counts wherever it stands: at the top of a module, inside a function (a lazy
import is still a dependency, only a later one), and under ``if TYPE_CHECKING:``. An import
names the module it names: ``from a.b import c`` is an edge to ``a.b.c`` when that is a module
of the walked packages, else to ``a.b``; the parent packages that Python runs first
(``a/__init__.py``) are not edges of their own, so a module may import its package's
``__init__`` only if that ``__init__`` does not import it back. Imports made from strings
(``importlib.import_module(name)``, the source a spawned child runs) are not seen.
"""

from __future__ import annotations

import ast
import itertools
from collections.abc import Iterable, Mapping
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = {"prioctl": ROOT / "prioctl", "prioctl_cli": ROOT / "cli"}  # pyproject's package-dir


def modules_of(packages: Mapping[str, Path]) -> dict[str, tuple[Path, bool]]:
    """Every module of the packages: dotted name -> (file, whether it is a package)."""
    out: dict[str, tuple[Path, bool]] = {}
    for name, folder in packages.items():
        for path in sorted(folder.rglob("*.py")):
            parts = [name, *path.relative_to(folder).with_suffix("").parts]
            is_package = parts[-1] == "__init__"
            if is_package:
                parts.pop()
            out[".".join(parts)] = (path, is_package)
    return out


def _imported(node: ast.AST, module: str, is_package: bool) -> Iterable[tuple[str, str | None]]:
    """(module, name or None) for each import of ``node``, relative ones made absolute."""
    if isinstance(node, ast.Import):
        for alias in node.names:
            yield alias.name, None
    elif isinstance(node, ast.ImportFrom):
        base = node.module or ""
        if node.level:
            package = module.split(".") if is_package else module.split(".")[:-1]
            anchor = package[: len(package) - (node.level - 1)]
            base = ".".join([*anchor, base] if base else anchor)
        for alias in node.names:
            yield base, alias.name


def import_graph(packages: Mapping[str, Path]) -> dict[str, dict[str, int]]:
    """module -> {imported module of the walked packages: line of the first such import}."""
    modules = modules_of(packages)
    graph: dict[str, dict[str, int]] = {}
    for module, (path, is_package) in modules.items():
        edges: dict[str, int] = {}
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            for base, name in _imported(node, module, is_package):
                target = f"{base}.{name}" if name and f"{base}.{name}" in modules else base
                while target and target not in modules:  # `import a.b.c` of a name in a.b
                    target = target.rpartition(".")[0]
                if target and target != module:
                    line = getattr(node, "lineno", 0)
                    edges[target] = min(edges.get(target, line), line)
        graph[module] = edges
    return graph


def cycles(graph: Mapping[str, Mapping[str, int]]) -> list[list[str]]:
    """One cycle for each strongly connected group of two or more modules, as a path that
    starts and ends at the group's first module (sorted), e.g. ``[a, b, a]``."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[list[str]] = []

    def connect(v: str) -> None:  # Tarjan; the package is small enough for recursion
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, {})):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            connect(v)

    out = []
    for group in sorted(groups):
        members = set(group)
        start = group[0]
        # shortest way back to the start inside the group (breadth first)
        came_from: dict[str, str] = {}
        frontier = [start]
        while start not in came_from:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v]):
                    if w in members and w not in came_from:
                        came_from[w] = v
                        nxt.append(w)
            frontier = nxt
        path = [start]
        v = came_from[start]
        while v != start:
            path.append(v)
            v = came_from[v]
        path.append(start)
        out.append(path[::-1])
    return out


def describe(cycle: list[str], graph: Mapping[str, Mapping[str, int]]) -> str:
    """``a (line 3) -> b (line 9) -> a``: where each module imports the next."""
    steps = [f"{a} (line {graph[a][b]})" for a, b in itertools.pairwise(cycle)]
    return " -> ".join([*steps, cycle[-1]])


def check_no_cycle(packages: Mapping[str, Path]) -> dict[str, dict[str, int]]:
    """Fail naming every cycle (one for each group of modules that import each other: when
    it is broken, the next run names any other of the group); else the import graph."""
    graph = import_graph(packages)
    found = [describe(c, graph) for c in cycles(graph)]
    assert not found, "import cycles (a lower module imports a higher one):\n" + "\n".join(found)
    return graph


def test_the_package_has_no_import_cycle() -> None:
    graph = check_no_cycle(PACKAGES)
    # the walk saw the package: its modules and their imports, lazy ones included
    assert "prioctl.io.isolation" in graph["prioctl.io.layout"]
    assert "prioctl.io.logs.ros" in graph["prioctl.io.logs.formats"]
    assert "prioctl.plots" in graph["prioctl.study"]  # a lazy import, in reproduce
    assert "prioctl.io.layout" in graph["prioctl_cli.files"]


def _package(root: Path, files: Mapping[str, str]) -> dict[str, Path]:
    for name, text in files.items():
        path = root / "pkg" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    return {"pkg": root / "pkg"}


CYCLIC = {
    "__init__.py": "",
    # a lazy relative import up into a subpackage, which imports this module back
    "low.py": "def f():\n    from .sub import high\n    return high\n",
    "sub/__init__.py": "",
    "sub/high.py": "from pkg import low\n",
    # a cycle of three through an import for the type checker only
    "a.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.c import C\n",
    "b.py": "import pkg.a\n",
    "c.py": "from . import b\n",
    "other.py": "import pkg.low\n",  # imports into a cycle, not part of it
}


def test_a_deliberately_added_cycle_fails_the_check_which_names_it(tmp_path: Path) -> None:
    packages = _package(tmp_path, CYCLIC)
    with pytest.raises(AssertionError) as failed:
        check_no_cycle(packages)
    named = [line.strip() for line in str(failed.value).splitlines()[1:3]]
    assert named == [
        "pkg.a (line 3) -> pkg.c (line 1) -> pkg.b (line 1) -> pkg.a",
        "pkg.low (line 2) -> pkg.sub.high (line 1) -> pkg.low",
    ]


ONE_WAY = {
    "__init__.py": "from pkg.high import g\n",
    "low.py": "X = 1\n",
    "mid.py": "from . import low\nfrom .low import X\n",
    "high.py": "import pkg.mid\n\n\ndef g():\n    from pkg.low import X\n    return X\n",
}


def test_a_package_whose_imports_run_one_way_passes_the_check(tmp_path: Path) -> None:
    graph = check_no_cycle(_package(tmp_path, ONE_WAY))
    assert graph == {
        "pkg": {"pkg.high": 1},
        "pkg.high": {"pkg.mid": 1, "pkg.low": 5},
        "pkg.low": {},
        "pkg.mid": {"pkg.low": 1},
    }
