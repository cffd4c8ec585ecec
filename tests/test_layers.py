"""The packages import in one direction, and nothing imports in a circle.

Every ``.py`` file of ``cbd_wrappers``, ``cleanrl_cbd`` and ``benchmarks`` is read with ``ast``
(not imported), and each of its imports is checked, wherever it stands: at module level, inside a
function, or under ``if TYPE_CHECKING:``. An import runs *upward* when it reaches a package, or a
layer of ``benchmarks``, that sits above the importing module in the tables below; ``benchmarks``'
CLIs (and its other programs) sit at the top, and no module may import one. A cycle is a strongly
connected component of more than one module in the graph of the repository's imports (or a module
that imports itself).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# The packages, lowest first: a module may import its own package or one listed before it.
PACKAGES = ("cbd_wrappers", "cleanrl_cbd", "benchmarks")

# benchmarks' layers, lowest first: (layer, the modules in it). A module may import its own layer
# or a lower one. Layers that share a rank (tuning, reporting) do not import each other. An entry
# ending in "." holds a whole package. Every module of benchmarks must be listed.
BENCHMARK_LAYERS: tuple[tuple[int, str, tuple[str, ...]], ...] = (
    (0, "core", ("benchmarks", "benchmarks.core.")),
    (1, "data", ("benchmarks.suites", "benchmarks.spaces", "benchmarks.run_folders")),
    (2, "execution", ("benchmarks.execute", "benchmarks.sb3_logging")),
    (3, "tuning", ("benchmarks.tuning",)),
    (3, "reporting", ("benchmarks.reporting.",)),
    (4, "backends", ("benchmarks.backends.",)),
    (
        5,
        "cli",
        (
            "benchmarks.run",
            "benchmarks.tune",
            "benchmarks.report",
            "benchmarks.speed",
            "benchmarks.sb3_train",
            "benchmarks.sb3_sac_reference",
            "benchmarks.overhead",
            "benchmarks.pixel_overhead",
            "benchmarks.results.",  # measurement scripts kept beside the results they made
        ),
    ),
)
CLI = "cli"


def module_name(path: Path) -> str:
    """``benchmarks/core/paths.py`` -> ``benchmarks.core.paths``; a package's ``__init__.py`` is
    the package."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def source_files() -> dict[str, Path]:
    files = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            # conftest.py configures pytest: no module imports it.
            if "__pycache__" not in path.parts and path.name != "conftest.py":
                files[module_name(path)] = path
    return files


MODULES = source_files()


def imports(name: str, path: Path) -> Iterator[tuple[int, str]]:
    """(line, module of this repository) of every import in the file, at any depth. ``from a
    import b`` imports ``a.b`` when that is a module, else ``a``; modules of other projects are
    left out."""
    is_package = path.name == "__init__.py"
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    seen = set()
    for line, target in _imports(tree, name, is_package):
        if (line, target) not in seen:
            seen.add((line, target))
            yield line, target


def _imports(tree: ast.AST, name: str, is_package: bool) -> Iterator[tuple[int, str]]:
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                target = known(alias.name)
                if target:
                    yield node.lineno, target
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                package = name.split(".") if is_package else name.split(".")[:-1]
                package = package[: len(package) - (node.level - 1)]
                base = ".".join([*package, base] if base else package)
            for alias in node.names:
                target = known(f"{base}.{alias.name}") or known(base)
                if target:
                    yield node.lineno, target


def known(dotted: str) -> str | None:
    """The longest prefix of ``dotted`` that is a module of this repository."""
    parts = dotted.split(".")
    for end in range(len(parts), 0, -1):
        candidate = ".".join(parts[:end])
        if candidate in MODULES:
            return candidate
    return None


def package_rank(module: str) -> int:
    return PACKAGES.index(module.split(".")[0])


def layer(module: str) -> tuple[int, str]:
    """(rank, layer) of a module of ``benchmarks``."""
    for rank, name, members in BENCHMARK_LAYERS:
        for member in members:
            if module == member or (member.endswith(".") and module.startswith(member)):
                return rank, name
            if member.endswith(".") and module == member[:-1]:
                return rank, name
    raise AssertionError(f"{module} is in no layer of BENCHMARK_LAYERS: add it there")


GRAPH: dict[str, set[str]] = {
    name: {target for _, target in imports(name, path)} for name, path in MODULES.items()
}


def test_the_walk_sees_the_packages() -> None:
    """A guard for the two tests below: the files are found and their imports read."""
    assert {"cbd_wrappers", "cleanrl_cbd", "benchmarks"} <= set(MODULES)
    assert "benchmarks.core.paths" in GRAPH["benchmarks.execute"]
    assert "cbd_wrappers" in GRAPH["benchmarks.reporting.results_data"]  # a function-level one


def test_no_import_runs_upward() -> None:
    wrong = []
    for name, path in MODULES.items():
        for line, target in imports(name, path):
            where = f"{path.relative_to(ROOT)}:{line}: {name} imports {target}"
            if package_rank(target) > package_rank(name):
                wrong.append(f"{where} (a package above it)")
                continue
            if package_rank(name) != PACKAGES.index("benchmarks") or package_rank(target) != (
                PACKAGES.index("benchmarks")
            ):
                continue
            (rank, own), (target_rank, other) = layer(name), layer(target)
            if other == CLI and target != name:
                wrong.append(f"{where} (a CLI: nothing imports one)")
            elif target_rank > rank:
                wrong.append(f"{where} ({other} sits above {own})")
            elif target_rank == rank and other != own:
                wrong.append(f"{where} ({other} and {own} do not import each other)")
    assert not wrong, "\n".join(wrong)


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components, iteratively (no recursion limit)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                components.append(sorted(component))
    return components


def test_strongly_connected_finds_a_cycle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"e"}}
    assert sorted(strongly_connected(graph)) == [["a", "b", "c"], ["d"], ["e"]]


def test_no_import_cycle() -> None:
    cycles = [c for c in strongly_connected(GRAPH) if len(c) > 1 or c[0] in GRAPH[c[0]]]
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_every_module_of_benchmarks_has_a_layer() -> None:
    for name in MODULES:
        if name.split(".")[0] == "benchmarks":
            layer(name)
