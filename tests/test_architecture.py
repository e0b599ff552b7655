"""The house rules of docs/ARCHITECTURE.md that import-linter does not state: no module imports
itself back through others (at module level, everywhere), no module takes a private name (one
starting with ``_``) from another, and no module grows past ~800 lines without a reason
written down here. The import contracts themselves (layers, no circles among a package's
children, private modules) are ``lint-imports`` in ``make test``."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = ("dtccl", "dtccl_cli", "services", "edge_agent")
TREES = (*PROJECT, "tests", "bench", "deploy")
MAX_LINES = 800

# Modules allowed past MAX_LINES, each with why it stays whole.
LONG_MODULES: dict[str, str] = {
    "dtccl/planners/route_frame.py": (
        "one frozen class, RouteFrame: every query (locate, sample, pose, project, nearest) "
        "reads the same lazily built tables (cached properties); split into mixins or "
        "modules, the tables and the queries that must agree on them would part"
    ),
}


def _module_circles(graph) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles = []

    def imported(module: str):
        return iter(sorted(graph.find_modules_directly_imported_by(module)))

    for root in sorted(graph.modules):
        if root in index:
            continue
        work = [(root, imported(root))]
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
                    work.append(
                        (child, iter(sorted(graph.find_modules_directly_imported_by(child))))
                    )
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    circles.append(sorted(component))
    return circles


def test_no_module_imports_itself_back_through_others() -> None:
    import grimp

    # Lazy imports count: a circle broken only by importing inside a function is still one.
    graph = grimp.build_graph(*PROJECT, cache_dir=None)
    assert _module_circles(graph) == []


def test_the_circle_check_sees_a_circle() -> None:
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}

    class Graph:
        modules = frozenset(edges)

        def find_modules_directly_imported_by(self, m: str) -> set[str]:
            return edges[m]

    assert _module_circles(Graph()) == [["a", "b", "c"]]


def _sources() -> list[Path]:
    return sorted(p for tree in TREES for p in (ROOT / tree).rglob("*.py"))


OURS = (*PROJECT, "tests", "bench")  # a third-party module's private names are its own business


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _is_module(dotted: str, root: Path) -> bool:
    path = root.joinpath(*dotted.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _dotted(node: ast.expr) -> str | None:
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    return ".".join([node.id, *reversed(parts)]) if isinstance(node, ast.Name) else None


def _private_imports(path: Path, root: Path = ROOT) -> list[str]:
    """``from m import _x``, and ``m._x`` on a project module ``m`` bound by an import."""
    tree = ast.parse(path.read_text(), str(path))
    where = path.relative_to(root)
    found, modules = [], set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in OURS:
                    modules.add(alias.asname or alias.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            if node.module.split(".")[0] not in OURS:
                continue
            for alias in node.names:
                if _private(alias.name):
                    found.append(f"{where}:{node.lineno}: {node.module}.{alias.name}")
                elif _is_module(f"{node.module}.{alias.name}", root):
                    modules.add(alias.asname or alias.name)
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr):
            owner = _dotted(node.value)
            if owner is not None and owner.split(".")[0] in modules:
                found.append(f"{where}:{node.lineno}: {owner}.{node.attr}")
    return found


def test_no_module_imports_a_private_name_from_another() -> None:
    found = [hit for path in _sources() for hit in _private_imports(path)]
    assert found == []


def test_the_private_name_check_sees_an_offender(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    (tmp_path / "services" / "demo").mkdir(parents=True)
    (tmp_path / "services" / "demo" / "loop.py").write_text("")
    bad.write_text(
        "import os\n"
        "from dtccl.planners.expert import _forward_min\n"
        "from os import _exit\n"
        "from services.demo import loop\n"
        "import dtccl.sim.simulator as sim\n"
        "state = loop._State\n"
        "near = sim._nearest(os._exit)\n"
    )
    assert _private_imports(bad, tmp_path) == [
        "bad.py:2: dtccl.planners.expert._forward_min",
        "bad.py:6: loop._State",
        "bad.py:7: sim._nearest",
    ]


@pytest.mark.parametrize("tree", PROJECT)
def test_no_module_over_the_limit_without_a_stated_reason(tree: str) -> None:
    long = {
        str(p.relative_to(ROOT)): n
        for p in (ROOT / tree).rglob("*.py")
        if (n := len(p.read_text().splitlines())) > MAX_LINES
    }
    unexplained = {m: n for m, n in long.items() if m not in LONG_MODULES}
    assert unexplained == {}, f"split these or say in LONG_MODULES why not: {unexplained}"


def test_every_stated_reason_still_applies() -> None:
    stale = [m for m in LONG_MODULES if len((ROOT / m).read_text().splitlines()) <= MAX_LINES]
    assert stale == []
