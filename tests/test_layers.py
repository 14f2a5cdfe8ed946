"""The layer order of docs/ARCHITECTURE.md, checked on the import statements of every package module.

interfaces (usv_formation_msgs) <- core (usv_core) <- laws (guidance, controller, plant model,
batch simulator) <- runtime (usv_runtime) <- nodes (the three nodes, display builders)
<- tools (orchestration, recorder, bag I/O, analysis) <- cli (usvf).

Every import statement counts, also those inside functions. A module may import its own layer or
a lower one; the graph has no cycle; no private name (``_x``) of another module is imported; the
pure layers (core, laws) import neither rclpy nor a ROS message package.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
CORE, LAWS, RUNTIME, NODES, TOOLS, CLI = 1, 2, 3, 4, 5, 6
LAYER_NAMES = {CORE: "core", LAWS: "laws", RUNTIME: "runtime", NODES: "nodes", TOOLS: "tools", CLI: "cli"}
#: Modules of a package that sit above the package's own layer.
NODE_MODULES = {"usv_guidance.guidance_node", "usv_control.controller_node", "usv_sim.plant_node", "usv_sim.viz"}
PACKAGE_LAYER = {"usv_core": CORE, "usv_guidance": LAWS, "usv_control": LAWS, "usv_sim": LAWS,
                 "usv_runtime": RUNTIME, "usv_tools": TOOLS}
ROS_PREFIXES = ("rclpy", "rosidl", "rcl_interfaces", "builtin_interfaces", "rosgraph_msgs")


def layer_of(module: str) -> int:
    """Layer of a project module (dotted name below its package)."""
    if module in NODE_MODULES:
        return NODES
    pkg = module.split(".")[0]
    if pkg == "usv_tools" and module.split(".")[-1].startswith("cli"):
        return CLI
    return PACKAGE_LAYER[pkg]


def package_modules() -> dict[str, Path]:
    """Dotted name -> file of every module of the ament_python packages (tests and launch files excluded)."""
    mods: dict[str, Path] = {}
    for pkg_dir in sorted(SRC.iterdir()):
        if not (pkg_dir / "setup.py").is_file():
            continue
        for f in sorted((pkg_dir / pkg_dir.name).rglob("*.py")):
            parts = list(f.relative_to(pkg_dir).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = f
    return mods


def imports_of(name: str, path: Path, mods: dict[str, Path]) -> list[tuple[str, str, int]]:
    """(imported module, imported name or '', line) for every import statement of a module."""
    out: list[tuple[str, str, int]] = []
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, "", node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            for a in node.names:
                full = f"{base}.{a.name}"
                out.append((full, "", node.lineno) if full in mods else (base, a.name, node.lineno))
    return out


MODS = package_modules()
EDGES = {n: imports_of(n, f, MODS) for n, f in MODS.items()}


def test_every_module_has_a_layer() -> None:
    assert len(MODS) > 30
    for name in MODS:
        assert layer_of(name) in LAYER_NAMES, name


@pytest.mark.parametrize("name", sorted(MODS))
def test_imports_follow_the_layer_order(name: str) -> None:
    mine = layer_of(name)
    for target, _, line in EDGES[name]:
        if target in MODS and target != name:
            assert layer_of(target) <= mine, (
                f"{name} ({LAYER_NAMES[mine]}) imports {target} ({LAYER_NAMES[layer_of(target)]}) at line {line}: "
                f"against the layer order")
        if mine <= LAWS:
            top = target.split(".")[0]
            assert not (top.startswith(ROS_PREFIXES) or top.endswith("_msgs")), (
                f"{name} is pure ({LAYER_NAMES[mine]}) but imports {target} at line {line}")


@pytest.mark.parametrize("name", sorted(MODS))
def test_no_private_name_of_another_module(name: str) -> None:
    for target, imported, line in EDGES[name]:
        own = target.split(".")[0] in PACKAGE_LAYER
        private = imported.startswith("_") or any(p.startswith("_") and p != "__init__" for p in target.split("."))
        assert not (own and target != name and private), f"{name}:{line} imports a private name {target} {imported}"


def private_attributes(path: Path, mods: dict[str, Path]) -> list[tuple[str, int]]:
    """``alias._name`` uses where ``alias`` is a project module imported by this module."""
    tree = ast.parse(path.read_text(), str(path))
    aliases: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            aliases |= {(a.asname or a.name) for a in node.names if a.name in mods}
        elif isinstance(node, ast.ImportFrom):
            aliases |= {(a.asname or a.name) for a in node.names
                        if f"{node.module}.{a.name}" in mods or (node.level and a.name in {m.rpartition(".")[2] for m in mods})}
    return [(f"{n.value.id}.{n.attr}", n.lineno) for n in ast.walk(tree)
            if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id in aliases
            and n.attr.startswith("_") and not n.attr.startswith("__")]


@pytest.mark.parametrize("name", sorted(MODS))
def test_no_private_attribute_of_another_module(name: str) -> None:
    assert private_attributes(MODS[name], MODS) == [], f"{name} uses private names of other modules"


def test_no_import_cycle() -> None:
    graph = {n: {t for t, _, _ in EDGES[n] if t in MODS and t != n} for n in MODS}
    # packages: `from pkg import x` of a package __init__ is an edge to the package module
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph[n]):
            if state.get(m) == 1:
                cycle = stack[stack.index(m):] + [m]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)


def test_the_checker_finds_a_cycle_and_an_upward_import(tmp_path: Path) -> None:
    """The walker itself: an upward import and a private import are seen (so the tests above can fail)."""
    f = tmp_path / "m.py"
    f.write_text("from usv_tools.cli import main\nfrom usv_core.scenario import _yaml_load\n"
                 "def f():\n    from . import batch\n")
    found = imports_of("usv_sim.fake", f, {**MODS, "usv_sim.fake": f})
    assert ("usv_tools.cli", "main", 1) in found
    assert ("usv_core.scenario", "_yaml_load", 2) in found
    assert ("usv_sim.batch", "", 4) in found
    assert layer_of("usv_tools.cli") > layer_of("usv_sim.batch")
    g = tmp_path / "g.py"
    g.write_text("from usv_runtime import ros_common as rc\nx = rc._PY_TYPES\n")
    assert private_attributes(g, MODS) == [("rc._PY_TYPES", 2)]
