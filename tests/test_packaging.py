"""Every package declares what it imports (package.xml and setup.py), and colcon finds the tests.

The imports are read from the source (AST of every module of the package, its tests apart): a
third-party module maps to its PyPI name (setup.py ``install_requires``, or ``extras_require["test"]``
for the tests) and to its rosdep key (package.xml ``exec_depend`` / ``test_depend``); a ROS
package (rclpy, a message package, another package of the project) to itself in package.xml.
"""

from __future__ import annotations

import ast
import sys
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import setuptools  # noqa: F401  (first: makes `distutils` setuptools' copy)
from distutils.core import run_setup  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PY_PACKAGES = sorted(p.name for p in SRC.iterdir() if (p / "setup.py").is_file())
ALL_PACKAGES = sorted(p.name for p in SRC.iterdir() if (p / "package.xml").is_file())

#: third-party module -> (PyPI name, rosdep key)
THIRD_PARTY = {
    "numpy": ("numpy", "python3-numpy"),
    "yaml": ("PyYAML", "python3-yaml"),
    "matplotlib": ("matplotlib", "python3-matplotlib"),
    "mcap": ("mcap", "python3-mcap"),
    "mcap_ros2": ("mcap-ros2-support", "python3-mcap-ros2-support"),
    "rosbags": ("rosbags", "python3-rosbags"),
    "lz4": ("lz4", "python3-lz4"),
    "zstandard": ("zstandard", "python3-zstandard"),
    "pytest": ("pytest", "python3-pytest"),
    "hypothesis": ("hypothesis", "python3-hypothesis"),
    "ament_index_python": (None, "ament_index_python"),
    "dask": ("dask", "python3-dask"),
    "distributed": ("distributed", "python3-distributed"),
    "foxglove": ("foxglove-sdk", "python3-foxglove-sdk"),
    "websockets": ("websockets", "python3-websockets"),
}
#: ROS packages (declared in package.xml only: they are not PyPI names)
ROS = {"rclpy", "rcl_interfaces", "builtin_interfaces", "std_msgs", "nav_msgs", "geometry_msgs",
       "visualization_msgs", "rosgraph_msgs", "usv_formation_msgs", "launch", "launch_ros",
       "ament_index_python", *PY_PACKAGES}


def _imports(files: list[Path]) -> set[str]:
    out: set[str] = set()
    for f in files:
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                out |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                out.add(node.module.split(".")[0])
    return out


def _package_xml(pkg: str) -> dict[str, set[str]]:
    root = ET.parse(SRC / pkg / "package.xml").getroot()
    deps: dict[str, set[str]] = {}
    for tag in ("depend", "exec_depend", "test_depend", "build_depend", "buildtool_depend"):
        deps[tag] = {e.text.strip() for e in root.findall(tag)}
    return deps


def _setup(pkg: str) -> tuple[set[str], set[str]]:
    old = Path.cwd()
    try:
        import os
        os.chdir(SRC / pkg)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            dist = run_setup("setup.py", stop_after="init")
    finally:
        os.chdir(old)
    req = {r.split("=")[0].split(">")[0].split("<")[0].strip().lower() for r in dist.install_requires or []}
    test = {r.split("=")[0].split(">")[0].strip().lower() for r in (dist.extras_require or {}).get("test", [])}
    return req, test


def _needed_code(pkg: str) -> set[str]:
    """Project packages the package's modules (not its tests, not its launch files) import."""
    return {m for m in _imports(list((SRC / pkg / pkg).rglob("*.py"))) if m in PY_PACKAGES and m != pkg}


def _needed(pkg: str) -> tuple[set[str], set[str]]:
    code = [f for f in (SRC / pkg / pkg).rglob("*.py")]
    code += [f for d in ("launch",) for f in (SRC / pkg / d).rglob("*.py")]
    tests = list((SRC / pkg / "test").rglob("*.py"))
    stdlib = set(sys.stdlib_module_names)
    run = {m for m in _imports(code) if m not in stdlib and m != pkg}
    test = {m for m in _imports(tests) if m not in stdlib and m != pkg} - run
    return run, test


def _depends_on(pkg: str, target: str) -> bool:
    """``pkg`` exec-depends (transitively) on ``target`` (project packages)."""
    seen, todo = set(), [pkg]
    while todo:
        p = todo.pop()
        for d in _package_xml(p)["exec_depend"] if (SRC / p / "package.xml").is_file() else ():
            if d == target:
                return True
            if d in ALL_PACKAGES and d not in seen:
                seen.add(d)
                todo.append(d)
    return False


@pytest.mark.parametrize("pkg", PY_PACKAGES)
def test_every_import_is_declared(pkg: str) -> None:
    """Each module a package (or its tests) imports is an exec_depend/test_depend and an install/test requirement.

    Exception: a test or a launch file that imports a project package above this one (a
    closed-loop test of usv_guidance runs usv_sim's simulator; usv_sim's fleet launch writes the
    params with usv_tools) cannot declare it: a dependency on a package that depends on this one
    is a cycle colcon refuses. colcon builds every package before ``colcon test``, so they are
    there. The package's own modules never import upward (checked here too).
    """
    run, test = _needed(pkg)
    upward = {m for m in run | test if m in PY_PACKAGES and _depends_on(m, pkg)}
    assert not upward & _needed_code(pkg), f"{pkg}: its modules import {sorted(upward)}, which depend on it"
    run -= upward
    test -= upward
    unknown = sorted(m for m in run | test if m not in THIRD_PARTY and m not in ROS)
    assert not unknown, f"{pkg}: imports of unknown origin {unknown}: add them to THIRD_PARTY or ROS"
    xml = _package_xml(pkg)
    exec_deps = xml["exec_depend"] | xml["depend"]
    test_deps = xml["test_depend"] | exec_deps
    req, test_req = _setup(pkg)
    problems = []
    for kind, mods, xml_have, pip_have in (("exec", run, exec_deps, req), ("test", test, test_deps, test_req | req)):
        for m in sorted(mods):
            pip_name, key = THIRD_PARTY.get(m, (None, m))
            if key not in xml_have:
                problems.append(f"package.xml: <{kind}_depend>{key}</{kind}_depend> ({m})")
            if pip_name is not None and pip_name.lower() not in pip_have:
                problems.append(f"setup.py: {pip_name!r} in {'install_requires' if kind == 'exec' else 'extras_require[test]'} ({m})")  # noqa: E501
    assert not problems, f"{pkg}: undeclared dependencies:\n  " + "\n  ".join(problems)


@pytest.mark.parametrize("pkg", PY_PACKAGES)
def test_colcon_finds_the_tests(pkg: str) -> None:
    """colcon's pytest step matches a package whose setup.py names pytest as a test requirement
    (extras_require["test"]: setuptools >= 72 ignores tests_require) and whose test/ exists."""
    _, test_req = _setup(pkg)
    assert "pytest" in test_req, f"{pkg}: setup.py extras_require['test'] must name pytest"
    assert (SRC / pkg / "test").is_dir() and list((SRC / pkg / "test").glob("test_*.py")), f"{pkg}: no test/test_*.py"
    assert "python3-pytest" in _package_xml(pkg)["test_depend"]


def test_msgs_package_declares_its_build() -> None:
    """usv_formation_msgs: ament_cmake + rosidl, its message dependencies."""
    xml = _package_xml("usv_formation_msgs")
    assert "ament_cmake" in xml["buildtool_depend"] and "rosidl_default_generators" in xml["buildtool_depend"]
    assert {"std_msgs", "builtin_interfaces"} <= xml["depend"] | xml["build_depend"] | xml["exec_depend"]
