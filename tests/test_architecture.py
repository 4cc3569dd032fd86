"""The shape of the code: the onboard side never imports the world side, and no module
uses another module's private names."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "shoal"

#: The onboard software (what would fly on a UAV) and what it may build on.
ONBOARD = {
    "shoal.controller",
    "shoal.contract",
    "shoal.protocol",
    "shoal.implicit",
    "shoal.sharing",
    "shoal.estimation",
    "shoal.forces",
    "shoal.equations",
    "shoal.boundary",
    "shoal.params",
    "shoal.config",
    "shoal.inputs",
    "shoal.jit",
    "shoal.batch",
    "shoal.controller_template",
    "shoal.ros",  # the package's docstring only
    "shoal.ros.wire",
    "shoal.ros.node",
}
#: The world and the tools around it: never imported by the onboard side.
WORLD = {
    "shoal.sensors",
    "shoal.radio",
    "shoal.vehicles",
    "shoal.interferers",
    "shoal.simulate",
    "shoal.engines",
    "shoal.neighbors",
    "shoal.recording",
    "shoal.metrics",
    "shoal.scenario",
    "shoal.cli",
    "shoal.plots",
    "shoal.animate",
    "shoal.export",
    "shoal.reproduce",
    "shoal.runs",
    "shoal.stopping",
    "shoal.registry",
    "shoal.hostile",
    "shoal.faults",
    "shoal.obstacles",
    "shoal.claims",
    "shoal.sweeps",
    "shoal.ensemble",
    "shoal.ensemble_kernels",
    "shoal.ros.world",
    "shoal.envs",
}


def _module(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _top(name: str) -> str:
    """``shoal.batch.forces`` -> ``shoal.batch``; ``shoal.forces`` -> ``shoal.forces``; a
    module classed by its own name (``shoal.ros.node``) stays itself."""
    if name in ONBOARD or name in WORLD:
        return name
    return ".".join(name.split(".")[:2])


def _imports(tree: ast.AST) -> list[tuple[str, list[str]]]:
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.module, [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            out.extend((a.name, []) for a in node.names)
    return out


FILES = sorted(SRC.rglob("*.py"))


def test_every_module_is_classed():
    tops = {_top(_module(f)) for f in FILES} - {"shoal"}
    assert tops <= ONBOARD | WORLD, tops - ONBOARD - WORLD
    assert not ONBOARD & WORLD


@pytest.mark.parametrize("path", FILES, ids=lambda p: _module(p))
def test_onboard_imports_nothing_of_the_world(path):
    me = _module(path)
    if _top(me) not in ONBOARD:
        return
    for module, _ in _imports(ast.parse(path.read_text())):
        if module.startswith("shoal"):
            assert _top(module) not in WORLD, f"{me} imports {module} (world side)"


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
