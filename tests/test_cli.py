"""The usvf command line: validate, sim, params (run as a user would, in a subprocess)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import yaml
from usv_runtime.install import executable

USVF = executable("usv_tools", "usvf")

REQUIRED_KEYS = ["formation_rms_ss", "formation_max_ss", "t_conv", "min_pair_distance", "min_pair",
                 "min_obstacle_distance", "quantization_max_fraction", "quantization_levels_u",
                 "quantization_levels_r", "chattering_u", "chattering_r", "pass"]


def usvf(*args: str, env=None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([str(USVF), *args], capture_output=True, text=True, timeout=timeout, env=env)


def test_help_lists_subcommands():
    r = usvf("--help")
    assert r.returncode == 0
    for cmd in ("validate", "sim", "params", "ablation"):
        assert cmd in r.stdout


def test_validate_ok_and_errors(tmp_path):
    r = usvf("validate", "default")
    assert r.returncode == 0 and "N = 5" in r.stdout
    r = usvf("validate", "paper", "--set", "apf.R_lo=9.0")
    assert r.returncode == 2 and "apf.R_lo" in r.stderr and "R_hi" in r.stderr
    bad = tmp_path / "bad.yaml"
    raw = yaml.safe_load((Path(__file__).parents[1] / "src/usv_core/usv_core/scenarios/default.yaml").read_text())
    raw["quant"]["o_u"] = -0.1
    bad.write_text(yaml.safe_dump(raw))
    r = usvf("validate", str(bad))
    assert r.returncode == 2 and "quant.o_u" in r.stderr and "> 0" in r.stderr
    # the laws' own conditions are validated up front (before: OK here, then a traceback in `usvf sim`)
    r = usvf("validate", "default", "--set", "apf.eps_b=0")
    assert r.returncode == 2 and "apf.eps_b" in r.stderr and "clamp" in r.stderr, r.stdout + r.stderr
    r = usvf("validate", "default", "--set", "apf.Ro_lo=9.995")
    assert r.returncode == 2 and "apf.Ro_lo" in r.stderr and "rho_min" in r.stderr, r.stdout + r.stderr
    r = usvf("validate", "no-such-scenario")
    assert r.returncode == 2 and "default" in r.stderr


def test_sim_writes_metrics_timeseries_figures(tmp_path):
    out = tmp_path / "run"
    r = usvf("sim", "default", "--out", str(out), "--set", "sim.T=5.0", "--set", "metrics.ss_window=5.0")
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    for key in REQUIRED_KEYS:
        assert key in m, key
    assert set(m["pass"]) == {"formation", "pairs", "obstacles", "quantized"}
    assert len(m["formation_rms_ss"]) == 5 and m["K"] == 500
    with np.load(out / "timeseries.npz") as ts:
        for key in ("X", "u_d", "r_d", "u_dc", "r_dc", "tau_u", "Q_u", "n_u", "n_r", "s_u", "alpha_u",
                    "Fhat_u", "q", "z_if", "pair_dist", "obst_dist"):
            assert key in ts, key
        assert ts["X"].shape == (501, 5, 6) and ts["n_u"].dtype.kind == "i"
    pngs = sorted(p.name for p in (out / "figures").glob("*.png"))
    for name in ("fig2_paths.png", "fig3_lateral_error.png", "fig4_longitudinal_error.png",
                 "fig5_surge_force.png", "fig6_yaw_moment.png", "pair_distances.png", "obstacle_distances.png"):
        assert name in pngs
    assert (out / "scenario.yaml").exists()
    assert "PASS" in r.stdout or "FAIL" in r.stdout


def test_sim_override_changes_the_run(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    common = ["--set", "sim.T=3.0", "--set", "metrics.ss_window=3.0", "--no-figures"]
    assert usvf("sim", "default", "--out", str(a), *common).returncode == 0
    assert usvf("sim", "default", "--out", str(b), *common, "--set", "guidance.K=[1.0, 1.0]").returncode == 0
    xa = np.load(a / "timeseries.npz")["X"]
    xb = np.load(b / "timeseries.npz")["X"]
    assert not np.array_equal(xa, xb)


def test_params_files_load_into_ros_nodes(tmp_path, ros_domain):
    """What `usvf params` writes is what rclpy's --params-file takes, and decodes to the sim's objects."""
    import rclpy
    from rclpy.parameter import Parameter

    from usv_control.smc import ControllerParams
    from usv_guidance.guidance import GuidanceParams
    from usv_core.paramcodec import decode, parameter_types
    from usv_sim import fleet
    from usv_core.scenario import load_scenario

    r = usvf("params", "default", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    sc = load_scenario("default")
    for i, cls, make in [(1, GuidanceParams, fleet.guidance_params), (2, ControllerParams, fleet.controller_params),
                         (1, ControllerParams, fleet.controller_params), (4, GuidanceParams, fleet.guidance_params)]:
        kind = "guidance" if cls is GuidanceParams else "controller"
        f = tmp_path / f"usv{i + 1}_{kind}.yaml"
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=ros_domain, args=["--ros-args", "--params-file", str(f)])
        try:
            node = rclpy.create_node(f"{kind}_node", namespace=f"usv{i + 1}", context=ctx)
            values = {}
            for name, t in parameter_types(cls).items():
                ptype = getattr(Parameter.Type, t.upper())
                p = node.declare_parameter(name, ptype)
                values[name] = [] if p.type_ == Parameter.Type.NOT_SET else p.value
            assert decode(cls, values) == make(sc, i)
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)


def test_ablation_table_machinery(tmp_path):
    """Two lines of spec §13.3 on a short run: table written with ours beside the spec's figures."""
    from usv_tools.ablation import ABLATIONS, run_ablation
    import io
    lines = [ABLATIONS[0], ABLATIONS[1]]
    table = run_ablation("default", tmp_path, jobs=2, extra=("sim.T=3.0", "metrics.ss_window=3.0"),
                         stream=io.StringIO(), lines=lines)
    assert [r["name"] for r in table] == ["baseline", "C1 degree_normalize off"]
    md = (tmp_path / "ablation.md").read_text()
    assert "baseline" in md and "degree_normalize" in md
    rows = json.loads((tmp_path / "ablation.json").read_text())
    assert rows[0]["spec"]["min_pair"] == 5.64 and isinstance(rows[0]["verdict_match"], bool)
    assert (tmp_path / rows[1]["run_dir"] / "metrics.json").exists()
