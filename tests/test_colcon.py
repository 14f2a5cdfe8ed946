"""colcon, as a ROS user builds and tests the workspace: build of src/, install/setup.bash, colcon test.

A colcon build of every package of ``src/`` (against the venv as the underlay, ``.venv/setup.bash``)
into a temporary workspace; ``source install/setup.bash`` in a fresh shell gives the packages from
that install (``usvf --help`` runs: every dependency is declared and installed); ``colcon test``
runs every package's tests (not "Ran 0 tests") and ``colcon test-result`` counts them.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
COLCON = VENV_BIN / "colcon"
UNDERLAY = Path(sys.prefix) / "setup.bash"
pytestmark = [
    pytest.mark.colcon, pytest.mark.slow,
    pytest.mark.skipif(not COLCON.exists(), reason=f"colcon not installed ({COLCON}): ./setup.sh installs "
                       "colcon-common-extensions (requirements.txt)"),
    pytest.mark.skipif(not UNDERLAY.exists(), reason=f"{UNDERLAY} missing: run ./setup.sh"),
]


def bash(script: str, env: dict, cwd: Path, timeout: float = 900) -> subprocess.CompletedProcess:
    """``script`` in a fresh bash with only the test's ROS environment and the venv underlay."""
    keep = {k: env[k] for k in ("HOME", "ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "USVF_TEST_DOMAIN_SPAN",
                                "TMPDIR") if k in env}
    keep["PATH"] = "/usr/local/bin:/usr/bin:/bin"
    return subprocess.run(["bash", "-c", f"set -e\n. {UNDERLAY}\n{script}"], cwd=cwd, env=keep,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    """A colcon workspace with ros2_ws's colcon_defaults.yaml (base path: the repository's src/), built."""
    ws = tmp_path_factory.mktemp("ws")
    (ws / "colcon_defaults.yaml").write_text(
        (ROOT / "ros2_ws" / "colcon_defaults.yaml").read_text().replace("../src", str(ROOT / "src")))
    r = bash("colcon build --symlink-install --event-handlers console_direct-", {}, ws, timeout=1800)
    assert r.returncode == 0, r.stdout[-5000:] + r.stderr[-5000:]
    return ws


def test_build_installs_every_package_and_its_entry_points(workspace: Path, ros_env: dict) -> None:
    """Every package of src/ is in install/; with install/setup.bash sourced the console scripts are
    those of the install and `usvf --help` works (no undeclared module)."""
    pkgs = sorted(p.name for p in (ROOT / "src").iterdir() if (p / "package.xml").is_file())
    assert sorted(p.name for p in (workspace / "install").iterdir() if p.is_dir()) == pkgs
    r = bash(". install/setup.bash\n"
             "echo AMENT=$AMENT_PREFIX_PATH\n"
             "install/usv_tools/lib/usv_tools/usvf --help\n"
             "python3 -c 'import usv_sim.plant_node, usv_tools.cli; print(usv_sim.plant_node.__file__)'",
             ros_env, workspace)
    assert r.returncode == 0, r.stdout + r.stderr
    assert str(workspace / "install" / "usv_sim") in r.stdout and str(sys.prefix) in r.stdout
    assert "usage: usvf" in r.stdout
    ros2 = VENV_BIN / "ros2"
    if ros2.exists():
        r = bash(". install/setup.bash\nros2 pkg prefix usv_sim\nros2 run usv_tools usvf --help\n"
                 "ls $(ros2 pkg prefix usv_sim)/share/usv_sim/launch", ros_env, workspace)
        assert r.returncode == 0, r.stdout + r.stderr
        assert str(workspace / "install" / "usv_sim") in r.stdout and "fleet.launch.py" in r.stdout


@pytest.mark.timeout(3600)
def test_colcon_test_runs_every_package_test(workspace: Path, ros_env: dict) -> None:
    """`colcon test` runs pytest over every package's tests and `colcon test-result` reports them:
    none failed, none is "Ran 0 tests", and each package has its pytest.xml with its tests."""
    pkgs = sorted(p.name for p in (ROOT / "src").iterdir() if (p / "test").is_dir())
    # sequential: the packages' DDS tests each take domains from ROS_DOMAIN_ID + 1 ... (conftest.py).
    # Not the tests marked slow: ./test.sh runs every package test itself; this is about colcon finding,
    # running and reporting them (pytest options go through --pytest-args: colcon sets PYTEST_ADDOPTS
    # itself). A per-test timeout turns a hang into a failure with its stack.
    r = bash("colcon test --executor sequential --event-handlers console_direct- "
             "--pytest-args -m 'not slow' --timeout=600\n"
             "colcon test-result --verbose --all || true", ros_env, workspace, timeout=3000)
    assert r.returncode == 0, r.stdout[-5000:] + r.stderr[-5000:]
    assert "Ran 0 tests" not in r.stdout
    for pkg in pkgs:
        xml = workspace / "build" / pkg / "pytest.xml"
        assert xml.is_file(), f"{pkg}: no test result ({xml}): " + r.stdout[-3000:]
        m = re.search(r'<testsuite [^>]*errors="(\d+)" failures="(\d+)" skipped="(\d+)" tests="(\d+)"',
                      xml.read_text())
        assert m, f"{pkg}: unreadable {xml}"
        errors, failures, _, n_tests = (int(g) for g in m.groups())
        assert errors == 0 and failures == 0, f"{pkg}: {m.group(0)}\n" + r.stdout[-5000:]
        n_files = len(list((ROOT / "src" / pkg / "test").glob("test_*.py")))
        assert n_tests >= n_files, f"{pkg}: {n_tests} tests from {n_files} files"
    m = re.search(r"Summary: (\d+) tests?, (\d+) errors?, (\d+) failures?, (\d+) skipped", r.stdout)
    assert m, r.stdout[-3000:]
    assert int(m.group(1)) > 500 and m.group(2) == "0" and m.group(3) == "0", m.group(0)
