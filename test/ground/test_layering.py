"""The house rules, read from the source: the ground floor imports only itself; the core rooms (sim,
perception, planning, control) import the ground floor and themselves; eval (the harnesses) sits above
them; nodes are the doors. Only nodes import rclpy. Every import counts, function-level ones too."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[2] / "agile_nav"
GROUND = "ground"
CORE = ("sim", "perception", "planning", "control")
# room -> rooms it may import (besides itself)
ALLOWED = {GROUND: set(), **{room: {GROUND} for room in CORE},
           "eval": {GROUND, *CORE}, "nodes": {GROUND, *CORE}}
ROS_MODULES = ("rclpy", "launch", "launch_ros")


def room_of(path: Path) -> str:
    """`sim`, `planning`, ... for files in a room's folder; `ground` for the top-level modules and robot/."""
    rel = path.relative_to(PKG)
    if len(rel.parts) == 1 or rel.parts[0] == "robot":
        return GROUND
    return rel.parts[0]


def module_room(module: str) -> str | None:
    """The room an `agile_nav...` module belongs to (None: not ours)."""
    parts = module.split(".")
    if parts[0] != "agile_nav":
        return None
    if len(parts) == 1 or parts[1] == "robot" or (PKG / f"{parts[1]}.py").exists():
        return GROUND
    return parts[1]


def imports_in(src: str, package: str, filename: str = "<src>"):
    """(line, module) of every import in a module's source, relative ones resolved against `package`."""
    for node in ast.walk(ast.parse(src, filename)):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            yield node.lineno, mod
            if mod == "agile_nav":  # `from agile_nav import conversions`
                for a in node.names:
                    yield node.lineno, f"agile_nav.{a.name}"


def violations(room: str, found) -> list[str]:
    bad = []
    for line, mod in found:
        target = module_room(mod)
        if target is not None and target != room and target not in ALLOWED[room]:
            bad.append(f"line {line}: {room} imports {mod} ({target})")
        if room != "nodes" and mod.split(".")[0] in ROS_MODULES:
            bad.append(f"line {line}: {mod} imported outside agile_nav/nodes/")
    return bad


def imports(path: Path):
    package = ".".join(("agile_nav", *path.relative_to(PKG).parent.parts))
    return imports_in(path.read_text(), package, str(path))


SOURCES = sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def test_the_rooms_are_the_expected_ones():
    rooms = {room_of(p) for p in SOURCES}
    assert rooms == set(ALLOWED), f"rooms found {sorted(rooms)}; update ALLOWED when a room is added"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(PKG)))
def test_imports_follow_the_floors(path):
    bad = violations(room_of(path), imports(path))
    assert not bad, f"{path.relative_to(PKG)}:\n" + "\n".join(bad)


def test_the_checker_sees_violations():
    """Not vacuous: rclpy, another core room, a room above, relative imports are all caught."""
    src = ("import rclpy\nfrom agile_nav.sim.world import World\nfrom agile_nav.gridmap import GridMap\n"
           "def f():\n    from ..eval import report\n    from . import search\n    from agile_nav import nodes\n")
    bad = violations("planning", imports_in(src, "agile_nav.planning"))
    assert len(bad) == 4, bad
    assert [b.split(":")[0] for b in bad] == ["line 1", "line 2", "line 5", "line 7"]
    assert violations("eval", imports_in("from agile_nav.planning import search\n", "agile_nav.eval")) == []


def test_nodes_holds_nodes_only():
    """Every module in nodes/ but the shared helpers is a node: it has a main() run by an executable."""
    setup = (PKG.parent / "setup.py").read_text()
    for path in (PKG / "nodes").glob("*.py"):
        if path.name in ("__init__.py", "common.py"):
            continue
        assert f"agile_nav.nodes.{path.stem}:main" in setup, f"nodes/{path.name} is not an executable's node"
