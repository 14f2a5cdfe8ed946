"""usvf compare: run dirs and an ablation dir side by side; best value per row; self-contained HTML; plots."""

from __future__ import annotations

import io
import json
import math
import re
from pathlib import Path

import pytest

from usv_tools.ablation import ABLATIONS, run_ablation
from usv_tools.cli import main
from usv_tools.results import run_sim
from usv_tools.compare import ROWS, Row, best_columns, compare_runs
from usv_core.scenario import load_scenario

SHORT = ["sim.T=0.6", "metrics.ss_window=0.5"]
PLOTS = ["formation_error.png", "min_obstacle_distance.png", "min_pair_distance.png"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> tuple[Path, Path]:
    """Two short sim runs that differ (lead compensation off in the second)."""
    d = tmp_path_factory.mktemp("cmp")
    run_sim(load_scenario("default", SHORT), d / "base", figures=False)
    run_sim(load_scenario("default", [*SHORT, "guidance.lead_comp=false"]), d / "nolead", figures=False)
    return d / "base", d / "nolead"


def _rows_md(md: str) -> dict[str, list[str]]:
    out = {}
    for line in md.splitlines():
        if line.startswith("| ") and not line.startswith("| metric") and "---" not in line:
            cells = [c.strip() for c in line.strip("|").split("|")]
            out[cells[0]] = cells[1:]
    return out


def test_compare_two_runs(runs, tmp_path: Path, capsys) -> None:
    """Table with one column per run, the metrics' own numbers, best marked per row; plots; HTML self-contained."""
    a, b = runs
    out = tmp_path / "cmp"
    assert main(["compare", str(a), str(b), "--out", str(out)]) == 0
    assert "compared 2 runs" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == sorted(["compare.html", "compare.json", "compare.md", *PLOTS])
    ma = json.loads((a / "metrics.json").read_text())
    mb = json.loads((b / "metrics.json").read_text())
    table = json.loads((out / "compare.json").read_text())
    assert [r["label"] for r in table["runs"]] == ["base", "nolead"]
    assert all(r["series"] == "timeseries.npz" for r in table["runs"])
    rows = {r["key"]: r for r in table["rows"]}
    assert rows["max_follower_rms"]["values"] == [ma["formation_rms_ss_max_follower"], mb["formation_rms_ss_max_follower"]]
    assert rows["rms_usv3"]["values"] == [ma["formation_rms_ss"][2], mb["formation_rms_ss"][2]]
    assert rows["min_pair_distance"]["values"] == [ma["min_pair_distance"], mb["min_pair_distance"]]
    assert rows["max_chattering_u"]["values"] == [max(ma["chattering_u"]), max(mb["chattering_u"])]
    assert rows["pass_all"]["values"] == [ma["pass_all"], mb["pass_all"]]
    for key in ("max_follower_rms", "min_pair_distance", "min_obstacle_distance", "max_chattering_u",
                "max_chattering_r", "quantization_max_fraction", "t_conv_max", "pass.formation", "pass_all"):
        assert key in rows
    # best: lower RMS, higher distance
    v = rows["max_follower_rms"]["values"]
    assert v[0] != v[1] and rows["max_follower_rms"]["best"] == [v.index(min(v))]
    d = rows["min_obstacle_distance"]["values"]
    assert rows["min_obstacle_distance"]["best"] == [d.index(max(d))]
    md = (out / "compare.md").read_text()
    cells = _rows_md(md)["max follower RMS ‖e‖ (m)"]
    assert cells[v.index(min(v))].startswith("**") and not cells[v.index(max(v))].startswith("**")
    html = (out / "compare.html").read_text()
    assert html.count('src="data:image/png;base64,') == 3 and "<script" not in html
    assert not re.search(r'(?:src|href)="(?!data:|#)', html)
    best_cells = re.findall(r'<td class="num best" data-row="([^"]+)"', html)
    assert set(best_cells) == {r["key"] for r in table["rows"] if r["best"]}


def test_compare_ablation_dir(runs, tmp_path: Path) -> None:
    """An usvf ablation output expands to its lines in table order, labelled by the line names."""
    abl = tmp_path / "abl"
    run_ablation("default", abl, jobs=1, extra=SHORT, lines=ABLATIONS[:2], stream=io.StringIO())
    res = compare_runs([abl, runs[0]], tmp_path / "cmp")
    labels = [r.label for r in res.runs]
    assert labels == ["baseline", "C1 degree_normalize off", "base"]
    table = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    abl_rows = json.loads((abl / "ablation.json").read_text())
    rows = {r["key"]: r for r in table["rows"]}
    assert rows["max_follower_rms"]["values"][:2] == [r["max_follower_rms"] for r in abl_rows]
    assert rows["min_pair_distance"]["values"][:2] == [r["min_pair"] for r in abl_rows]
    assert rows["max_follower_rms"]["values"][0] == rows["max_follower_rms"]["values"][2]  # same run twice
    md = (tmp_path / "cmp" / "compare.md").read_text()
    assert md.splitlines()[0] == "| metric | 1. baseline | 2. C1 degree_normalize off | 3. base |"
    html = (tmp_path / "cmp" / "compare.html").read_text()
    assert "1. baseline" in html and "2. C1 degree_normalize off" in html


def test_compare_errors_write_nothing(runs, tmp_path: Path, capsys) -> None:
    """Not a run dir -> exit 2, no output; non-empty --out refused."""
    (tmp_path / "empty").mkdir()
    assert main(["compare", str(runs[0]), str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 2
    assert "no metrics.json and no ablation.json" in capsys.readouterr().err
    assert main(["compare", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()
    assert main(["compare", str(runs[0]), "--out", str(tmp_path / "empty")]) == 0  # an empty dir is fine
    assert main(["compare", str(runs[0]), "--out", str(tmp_path / "empty")]) == 2
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_compare_without_time_series(runs, tmp_path: Path) -> None:
    """A run dir with metrics.json only: in the table, not in the plots, and said so."""
    only = tmp_path / "only"
    only.mkdir()
    (only / "metrics.json").write_text((runs[1] / "metrics.json").read_text())
    res = compare_runs([runs[0], only], tmp_path / "cmp")
    assert [r.source for r in res.runs] == ["timeseries.npz", ""]
    assert "(no time series: not plotted)" in res.markdown


def test_best_columns_rules() -> None:
    """Lower/higher/true; ties all marked; all equal or a single value: none; never = worst; None skipped."""
    low = Row(key="x", label="x", unit="", get=lambda m: None, better="lower")
    high = Row(key="y", label="y", unit="", get=lambda m: None, better="higher")
    flag = Row(key="z", label="z", unit="", get=lambda m: None, better="true")
    never = next(r for r in ROWS if r.key == "t_conv_max")
    info = next(r for r in ROWS if r.key == "scenario")
    assert best_columns(low, [3.0, 1.0, 2.0]) == {1}
    assert best_columns(high, [3.0, 1.0, 3.0]) == {0, 2}
    assert best_columns(low, [1.0, 1.0]) == set() and best_columns(low, [1.0, None]) == set()
    assert best_columns(high, [None, 2.0, 1.0]) == {1}
    assert best_columns(flag, [False, True, True]) == {1, 2} and best_columns(flag, [True, True]) == set()
    assert best_columns(never, [None, 4.0]) == {1} and best_columns(never, [None, None]) == set()
    assert best_columns(never, [math.inf, 4.0]) == {1}
    assert best_columns(info, ["a", "b"]) == set()
