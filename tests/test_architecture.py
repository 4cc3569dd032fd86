"""The shape of the code: the folders of ``src/shoal`` are the rooms of docs/architecture.md,
each room imports only the rooms below it, and no module uses another module's private names.

From the bottom up::

    shoal.boundary, shoal.config, shoal.inputs, shoal.jit, shoal.registry   (the door, the base)
    shoal.onboard      what flies on each UAV
    shoal.world        the ground truth around it
    shoal.sim          the step loop, the record, the metrics, the scenarios
    shoal.view         figures, animations, exports
    shoal.studies      sweeps, optimisation, the paper report
    shoal.cli          the command line (and shoal.__main__, python -m shoal)

``shoal.ros.node`` and ``shoal.ros.wire`` are onboard glue (the base and ``shoal.onboard``
only); ``shoal.ros.world`` is the simulator as a ROS world (``shoal.sim`` and below).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "shoal"

BASE = ("shoal.boundary", "shoal.config", "shoal.inputs", "shoal.jit", "shoal.registry")
#: Each room and the rooms it may import (itself included).
LAYERS = ["base", "shoal.onboard", "shoal.world", "shoal.sim", "shoal.view", "shoal.studies"]
ALLOWED = {room: set(LAYERS[: k + 1]) for k, room in enumerate(LAYERS)}
ALLOWED["shoal.ros.node"] = {"base", "shoal.onboard", "shoal.ros.node"}
ALLOWED["shoal.ros.world"] = {*ALLOWED["shoal.sim"], "shoal.ros.node", "shoal.ros.world"}
ALLOWED["shoal.cli"] = set(ALLOWED) | {"shoal.cli"}
#: The package's own ``__init__`` re-exports public names from every room.
PACKAGE = "shoal"


def _module(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _room(name: str) -> str | None:
    """The room of a module name, ``None`` for the package itself."""
    if name == PACKAGE:
        return None
    if name in BASE:
        return "base"
    if name in ("shoal.ros", "shoal.ros.node", "shoal.ros.wire"):
        return "shoal.ros.node"
    if name == "shoal.ros.world":
        return "shoal.ros.world"
    if name == "shoal.__main__":  # python -m shoal: the command line
        return "shoal.cli"
    top = ".".join(name.split(".")[:2])
    return top if top in ALLOWED else "unclassed:" + top


def _imports(tree: ast.AST) -> list[tuple[str, list[str]]]:
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.module, [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            out.extend((a.name, []) for a in node.names)
    return out


FILES = sorted(SRC.rglob("*.py"))


def test_every_module_is_in_a_room():
    rooms = {_module(f): _room(_module(f)) for f in FILES}
    unclassed = sorted(m for m, r in rooms.items() if r and r.startswith("unclassed"))
    assert not unclassed, f"modules outside the rooms of docs/architecture.md: {unclassed}"


def test_the_rooms_are_folders():
    tops = {p.name for p in SRC.iterdir() if p.is_dir() and p.name != "__pycache__"}
    assert {"onboard", "world", "sim", "view", "studies", "ros"} <= tops
    loose = {p.stem for p in SRC.glob("*.py")} - {"__init__", "__main__", "cli"}
    assert {f"shoal.{m}" for m in loose} <= set(BASE), loose


@pytest.mark.parametrize("path", FILES, ids=lambda p: _module(p))
def test_imports_go_down_the_layers(path):
    me = _module(path)
    room = _room(me)
    if room is None:
        return
    for module, names in _imports(ast.parse(path.read_text())):
        if not module.startswith("shoal"):
            continue
        targets = [module] if module != PACKAGE else [f"shoal.{n}" for n in names]
        for target in targets:
            other = _room(target)
            if other is None or target == "shoal.__version__":
                continue
            assert other in ALLOWED[room], f"{me} ({room}) imports {target} ({other})"


def test_the_onboard_room_never_sees_the_world():
    """The boundary that makes the controller deployable, stated on its own."""
    for path in FILES:
        me = _module(path)
        if _room(me) not in ("shoal.onboard", "shoal.ros.node"):
            continue
        for module, _ in _imports(ast.parse(path.read_text())):
            assert not module.startswith(("shoal.world", "shoal.sim", "shoal.studies",
                                          "shoal.view")), f"{me} imports {module}"


def test_a_layer_violation_is_caught():
    """The check itself: a world module importing the simulation is refused."""
    assert "shoal.sim" not in ALLOWED["shoal.world"]
    assert "shoal.world" not in ALLOWED["shoal.onboard"]
    assert _room("shoal.world.radio") == "shoal.world"
    assert _room("shoal.nosuch").startswith("unclassed")


@pytest.mark.parametrize("path", FILES, ids=lambda p: _module(p))
def test_no_private_name_crosses_modules(path):
    me = _module(path)
    tree = ast.parse(path.read_text())
    for module, names in _imports(tree):
        if not module.startswith("shoal"):
            continue
        assert not any(p.startswith("_") for p in module.split(".")), f"{me} imports {module}"
        for name in names:
            private = name.startswith("_") and not name.startswith("__")
            assert not private, f"{me} imports {module}.{name}"
    aliases = {
        a.asname or a.name
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("shoal")
        for a in node.names
    }
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and node.attr.startswith("_")
            and not node.attr.startswith("__")
            and isinstance(node.value, ast.Name)
            and node.value.id in aliases
        ):
            pytest.fail(f"{me} uses {node.value.id}.{node.attr}, a private name of another module")


def test_public_names_import_from_the_package():
    import shoal

    for name in shoal.__all__:
        assert getattr(shoal, name) is not None, name


def _unit(name: str) -> str:
    """The unit a module belongs to for the cycle check: its package when it lies in a
    package below a room (``shoal.sim.metrics.core`` -> ``shoal.sim.metrics``), else itself."""
    parts = name.split(".")
    for k in range(len(parts), 2, -1):
        candidate = ".".join(parts[:k])
        if (SRC.parent / Path(*candidate.split("."))).is_dir() and k >= 3:
            return candidate
    return name


def test_no_circle_between_modules():
    """Module imports (lazy ones included) form no circle: each package counts as one unit,
    so a package's registry importing its own members is no circle."""
    modules = {_module(f): f for f in FILES}
    graph: dict[str, set[str]] = {}
    for me, path in modules.items():
        unit = _unit(me)
        edges = graph.setdefault(unit, set())
        for module, names in _imports(ast.parse(path.read_text())):
            if not module.startswith("shoal.") :
                continue
            for target in [module] + [f"{module}.{n}" for n in names]:
                if target in modules and _unit(target) != unit:
                    edges.add(_unit(target))
    seen: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        seen[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if seen.get(nxt) == 1:
                circle = [*stack[stack.index(nxt):], nxt]
                pytest.fail("import circle: " + " -> ".join(circle))
            if nxt not in seen:
                visit(nxt)
        stack.pop()
        seen[node] = 2

    for node in sorted(graph):
        if node not in seen:
            visit(node)
