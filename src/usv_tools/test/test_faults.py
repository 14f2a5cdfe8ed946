"""usvf faults (spec §16.4): case file checks, the checks themselves, a tiny campaign end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from usv_core.scenario import ScenarioError
from usv_tools.cli import main
from usv_tools.faults import DEFAULT_CASES, case_scenarios, evaluate_case, load_cases, markdown, plot_case
from usv_tools.metrics import hold_start


def test_shipped_cases_cover_section_16_4_and_validate() -> None:
    cases = load_cases(DEFAULT_CASES)
    names = [c["name"] for c in cases]
    assert len(names) == len(set(names)) >= 9
    scs = case_scenarios("default", cases)
    assert scs["ideal"].comms is None
    lead = scs["leader_lost_40-60"].comms.outages[0]
    assert lead.links == ((1, 2), (1, 3), (1, 4), (1, 5))  # `from: 1` expanded for the fleet
    ring = case_scenarios("ring7", cases)["leader_lost_40-60"].comms.outages[0]
    assert len(ring.links) == 6


def test_bad_case_files(tmp_path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("cases:\n  - {name: a, comms: {loss: 2.0}}\n")
    with pytest.raises(ScenarioError) as ei:
        case_scenarios("default", load_cases(f))
    assert ei.value.key == "comms.loss" and "case a" in ei.value.source
    f.write_text("cases:\n  - {name: a, check: {bogus: 1}}\n")
    with pytest.raises(ScenarioError, match="unknown check"):
        load_cases(f)
    f.write_text("cases:\n  - {name: a}\n  - {name: a}\n")
    with pytest.raises(ScenarioError, match="unique"):
        load_cases(f)


def test_hold_start() -> None:
    t = np.arange(0, 20.0001, 0.5)
    ok = t >= 7.0
    ok[t == 12.0] = False
    assert hold_start(t, ok, 5.0, 3.0) == 7.0
    assert hold_start(t, ok, 10.0, 3.0) == 12.5
    assert hold_start(t, ok, 0.0, 30.0) is None


def test_usvf_faults_tiny_campaign_and_errors(tmp_path, capsys) -> None:
    cases = tmp_path / "cases.yaml"
    cases.write_text(
        "cases:\n"
        "  - {name: loss, comms: {loss: 0.2}, check: {criteria: [pairs, quantized]}}\n"
        "  - {name: g4, comms: {node_faults: [{t0: 0.5, t1: 2.5, vessel: 4, node: guidance}], cmd_lost_after: 0.2,"
        " stop_time: 0.5}, check: {criteria: [pairs], rest: {vessel: 4, t0: 0.5, t1: 2.5}}}\n")
    out = tmp_path / "out"
    sets = ["--set", "sim.T=3.0", "--set", "metrics.ss_window=1.0"]
    assert main(["faults", "default", *sets, "--cases", str(cases), "--jobs", "1", "--out", str(out)]) == 0
    data = json.loads((out / "faults.json").read_text())
    rows = {r["name"]: r for r in data["cases"]}
    assert set(rows) == {"ideal", "loss", "g4"}
    assert rows["g4"]["checks"]["rest"]["pass"] and rows["loss"]["pass"]
    html = (out / "faults.html").read_text()
    assert html.count("data:image/png;base64,") == 2 and "g4" in html
    assert (out / "runs" / "g4" / "metrics.json").is_file() and (out / "runs" / "ideal" / "timeseries.npz").is_file()
    assert "| g4 |" in (out / "faults.md").read_text()
    capsys.readouterr()
    for opts, msg in ((["--isolation", "single"], "need --mode lockstep or realtime"),
                      (["--mode", "realtime", "--hosts", "netns", "--isolation", "single"], "--hosts netns needs"),
                      (["--jobs", "0"], "--jobs must be in 1..64")):
        assert main(["faults", "default", *opts, "--out", str(tmp_path / "x")]) == 2
        assert msg in capsys.readouterr().err
    (out / "runs" / "loss" / "bag").mkdir()  # a distributed campaign never overwrites a bag
    assert main(["faults", "default", *sets, "--cases", str(cases), "--mode", "lockstep", "--out", str(out)]) == 2
    assert "runs/loss/bag exists" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    bad = tmp_path / "bad.yaml"
    bad.write_text("cases:\n  - {name: a, comms: {outages: [{t0: 5, t1: 4, vessels: [3]}]}}\n")
    assert main(["faults", "default", "--cases", str(bad), "--out", str(tmp_path / "y")]) == 2
    assert not (tmp_path / "y").exists()  # checked before anything is written


def test_rejoin_ideal_of_a_record_that_ends_early() -> None:
    """An incomplete record (a realtime bag cut short) is compared over the steps it has, no traceback:
    back in time before it ends -> judged; the hold window not inside the record -> not rejoined."""
    from usv_core.scenario import load_scenario
    sc = load_scenario("default")  # conv_thresh 0.5 m, conv_hold 5 s
    t = np.arange(2001) * 0.01
    ideal = np.zeros((2001, 5, 6))
    X = ideal[:1500].copy()
    X[:500, :, 0] = 3.0  # 3 m off until t = 5 s, then on the ideal path
    case = {"check": {"rejoin_ideal": {"t1": 2.0, "within": 4.0}}}
    ev = evaluate_case(case, sc, {}, {"t": t[:1500], "X": X}, ideal)
    assert ev["checks"]["rejoin_ideal"]["per_vessel"] == pytest.approx([3.0] * 4) and ev["pass"]
    ev = evaluate_case(case, sc, {}, {"t": t[:900], "X": X[:900]}, ideal)  # ends 4 s after the return
    assert ev["checks"]["rejoin_ideal"]["per_vessel"] == [None] * 4 and not ev["pass"]


def test_degraded_realtime_case_is_reported_not_judged() -> None:
    rows = [{"name": "ideal", "min_pair": 6.0, "min_obstacle": 5.0, "follower_rms_max": 0.1, "recovery": [],
             "detection_latency_max": None, "pass": None, "checks": None},
            {"name": "outage3", "min_pair": 6.0, "min_obstacle": 5.0, "follower_rms_max": 0.1, "recovery": [1.0],
             "detection_latency_max": 0.3, "pass": None, "not_judged": "realtime run degraded: x",
             "checks": {"pairs": {"pass": True, "value": 6.0, "target": ">= 5.0"}}}]
    md = markdown(rows, "default", " (realtime)")
    assert "| NOT JUDGED (realtime run degraded) |" in md and "0/0 cases pass; not judged (realtime run degraded): outage3." in md


def test_case_plot_of_records_of_different_lengths(tmp_path) -> None:
    """Realtime: the case's record (incomplete bag) and the ideal one may differ in length: the plot
    draws each on its own time axis (was a matplotlib shape error that ended `usvf faults`)."""
    import base64
    from usv_core.scenario import load_scenario
    sc = load_scenario("default")

    def run(n: int) -> dict:
        return {"t": np.arange(n) * 0.01, "X": np.ones((n, 5, 6)), "p0": np.zeros((n, 2)), "pd": np.zeros((n, 5, 2))}
    png = plot_case("outage3", sc, run(3501), run(3643), [(8.0, 13.0, "outage")], tmp_path / "f.png")
    assert base64.b64decode(png)[:8] == b"\x89PNG\r\n\x1a\n" and (tmp_path / "f.png").stat().st_size > 1000
