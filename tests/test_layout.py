"""The layout is the data path: no import circles, a package root that holds only packages, small modules.

Read from the source (ast), not by importing: what is checked is what the files say.
"""

from __future__ import annotations

import ast

from tests.support import ROOT

PACKAGES = ("g1runtime", "firmware_msgs")
MAX_LINES = 450
LONG_REASON = "Why this module is long:"
"""A module over MAX_LINES says why in its docstring, after these words."""

KNOWN_CYCLES: set[frozenset[str]] = set()
"""Circles being removed on another branch right now; each goes from here when that branch lands."""

KNOWN_LONG: set[str] = set()
"""Modules allowed over MAX_LINES without a stated reason (none)."""


def _modules() -> dict[str, ast.Module]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = (path, ast.parse(path.read_text(), filename=str(path)))
    return out


def import_graph() -> dict[str, set[str]]:
    """Module → the project modules it imports anywhere in its body (lazy imports count too)."""
    modules = _modules()

    def owner(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for name, (path, tree) in modules.items():
        edges = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                edges |= {owner(a.name) for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
                    for _ in range(node.level - 1):
                        pkg = pkg.rpartition(".")[0]
                    base = f"{pkg}.{base}" if base else pkg
                for a in node.names:  # `from pkg import submodule` depends on the submodule
                    full = f"{base}.{a.name}"
                    edges.add(full if full in modules else owner(base))
        graph[name] = {e for e in edges if e and e != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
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
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    component = set()
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        component.add(w)
                        if w == v:
                            break
                    if len(component) > 1:
                        found.append(frozenset(component))
    return found


def test_the_cycle_finder_finds_a_circle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert cycles(graph) == [frozenset({"a", "b", "c"})]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_circles():
    graph = import_graph()
    assert "g1runtime.runtime.loop" in graph and "g1runtime.transport.base" in graph["g1runtime.runtime.loop"]
    circles = [sorted(c) for c in cycles(graph) if c not in KNOWN_CYCLES]
    assert circles == [], f"import circles: {circles}"


def test_imports_point_down_the_data_path():
    """The wire layer imports nothing of the runtime; the runtime knows no simulator, backend or CLI."""
    graph = import_graph()
    above = {
        "firmware_msgs": ("g1runtime",),
        "g1runtime.geometry": ("g1runtime.",),
        "g1runtime.transport": ("g1runtime.runtime", "g1runtime.sim", "g1runtime.backends", "g1runtime.cli"),
        "g1runtime.runtime": ("g1runtime.sim", "g1runtime.backends", "g1runtime.cli", "g1runtime.telemetry"),
    }
    wrong = []
    for module, deps in graph.items():
        for layer, forbidden in above.items():
            if module == layer or module.startswith(layer + "."):
                wrong += [
                    f"{module} → {d}"
                    for d in deps
                    if d.startswith(forbidden) and not (d == layer or d.startswith(layer + "."))
                ]
    assert wrong == []


LAYERS: tuple[tuple[str, ...], ...] = (
    ("geometry", "system"),
    ("transport",),
    ("policy", "sim", "commandline"),
    ("runtime", "mirror"),
    ("backends",),
    ("record", "telemetry", "power"),
    ("eval", "train"),
    ("bench",),
    ("cli",),
)
"""g1runtime's packages from the bottom up: each imports only packages of the layers below its own
(firmware_msgs lies under all of them). `policy` holds the observation terms and the contract that
the runtime and the trainer share; `sim` the physics scene and its randomisation, which training
and evaluation share; `mirror` the node that puts the scene on the robot's topics; `commandline`
the parsing every command (the trainer and the benchmarks too) uses; the observers never import
the loop module, only its types; `cli` is on top, thin."""
DRIVES_THE_LOOP = {"g1runtime.record.replay"}
"""Observers that run a ControlLoop themselves (replay re-runs a recording through it)."""


def _package(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "g1runtime" and len(parts) > 2 else None


def test_every_package_imports_only_the_layers_below_it():
    layer = {pkg: k for k, pkgs in enumerate(LAYERS) for pkg in pkgs}
    packages = {d.name for d in (ROOT / "g1runtime").iterdir() if (d / "__init__.py").is_file()}
    assert packages == set(layer), f"packages not in LAYERS (place them): {sorted(packages ^ set(layer))}"
    wrong = sorted(
        f"{module} → {dep}"
        for module, deps in import_graph().items()
        for dep in deps
        if (a := _package(module)) and (b := _package(dep)) and a != b and layer[b] >= layer[a]
    )
    assert wrong == [], f"imports that do not point down the layers: {wrong}"


def test_observers_import_the_loops_types_not_the_loop():
    observers = ("g1runtime.record.", "g1runtime.telemetry.", "g1runtime.power.")
    wrong = sorted(
        f"{module} → g1runtime.runtime.loop"
        for module, deps in import_graph().items()
        if module.startswith(observers) and module not in DRIVES_THE_LOOP and "g1runtime.runtime.loop" in deps
    )
    assert wrong == [], f"use g1runtime.runtime.loop_types: {wrong}"


def test_the_package_root_holds_only_packages():
    root = ROOT / "g1runtime"
    loose = sorted(p.name for p in root.iterdir() if p.suffix == ".py" and p.name != "__init__.py")
    assert loose == [], f"modules at the root of g1runtime/ (put them in a package): {loose}"
    for d in root.iterdir():
        if d.is_dir() and any(d.glob("*.py")):
            assert (d / "__init__.py").is_file(), f"{d.name}/ has modules but no __init__.py"


def test_modules_stay_small_or_say_why():
    long_ones = []
    for path, tree in _modules().values():
        rel = path.relative_to(ROOT).as_posix()
        n = len(path.read_text().splitlines())
        if n > MAX_LINES and rel not in KNOWN_LONG and LONG_REASON not in (ast.get_docstring(tree) or ""):
            long_ones.append(f"{rel} ({n} lines)")
    assert long_ones == [], (
        f"modules over {MAX_LINES} lines without '{LONG_REASON}' in their docstring: {long_ones}; split them by job"
    )


def test_tests_import_shared_helpers_from_tests_support():
    """`tests` is a package: a helper imported by bare name (`from fake_robot import …`) fails to
    collect; shared helpers live in tests/support/, never in another test module."""
    local = {p.stem for p in (ROOT / "tests").glob("*.py")} | {"fake_robot", "onnx_factory", "transport_peer"}
    wrong = []
    for path in sorted((ROOT / "tests").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                first = node.module.split(".")[0]
                if first in local or node.module.startswith("tests.test_"):
                    wrong.append(f"{path.relative_to(ROOT)}: from {node.module}")
    assert wrong == [], f"import these from tests.support.…: {wrong}"
