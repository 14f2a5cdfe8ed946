"""usvf analyze: the metrics of the record a bag was written from, exactly; cut and unclosed bags; non-bags."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest
from mcap.reader import make_reader

from usv_tools import bag
from usv_tools import topics as systopics
from usv_tools.analysis import NotABagError, analyze, atomic_dir, resolve_bag
from usv_sim.batch import simulate
from usv_tools.cli import main
from usv_tools.figures import FIGURE_NAMES
from usv_tools.metrics import MetricsConfig, compute_metrics
from usv_tools.recmsgs import messages_from_record
from usv_core.scenario import load_scenario

QOS = [bag.qos_dict(depth=1000, durability="transient_local")]
K = 60


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """(scenario, record, bag dir) of a short default run (K = 60 steps), bag in small chunks."""
    sc = load_scenario("default", ["sim.T=0.6", "metrics.ss_window=0.5", "metrics.conv_hold=0.1"])
    rec = simulate(sc)
    assert rec.K == K
    p = tmp_path_factory.mktemp("analysis") / "bag"
    with bag.BagWriter(p, chunk_size=8 * 1024) as w:
        for topic, type_name, t, data in messages_from_record(rec, sc):
            w.add_topic(topic, type_name, QOS)
            w.write(topic, data, t)
    return sc, rec, p


def _expected(rec, sc, **extra) -> dict:
    """compute_metrics as metrics.json holds it (JSON round trip), with the two run-only keys."""
    m = compute_metrics(rec, MetricsConfig.from_scenario(sc))
    m.update({"wall_time_s": None, "real_time_factor": None}, **extra)
    return json.loads(json.dumps(m))


def _report_text(out: Path) -> str:
    """The visible text of report.html (tags and entities stripped, whitespace collapsed)."""
    html = (out / "report.html").read_text(encoding="utf-8")
    text = re.sub(r"<[^>]+>", " ", re.sub(r'src="data:[^"]*"', "", html))
    return re.sub(r"\s+", " ", text.replace("&quot;", '"').replace("&#x27;", "'"))


def test_analyze_gives_the_metrics_of_the_record(run, tmp_path: Path) -> None:
    """Bag -> analyze: metrics.json equals compute_metrics of the simulated record (every key, every number)."""
    sc, rec, p = run
    out = tmp_path / "an"
    assert main(["analyze", str(p), "--out", str(out)]) == 0
    got = json.loads((out / "metrics.json").read_text())
    assert got == _expected(rec, sc)
    assert sorted(f.name for f in (out / "figures").iterdir()) == sorted(FIGURE_NAMES)
    info = json.loads((out / "analysis.json").read_text())
    assert info["intact"] and info["steps_recovered"] == info["steps_expected"] == K and info["lost"] == []
    html = (out / "report.html").read_text()
    assert 'id="pass-fail"' in html and 'id="per-vessel"' in html and 'id="bag-notice"' not in html
    assert html.count('src="data:image/png;base64,') == len(FIGURE_NAMES)
    # self-contained: no URL but data: URIs, no script
    assert not re.search(r'(?:src|href)="(?!data:|#)', html) and "<script" not in html and "url(" not in html
    text = _report_text(out)
    assert "scenario default" in text and "vessels N 5" in text and "O3 79.48" in text
    assert sorted(p.name for p in out.iterdir()) == ["analysis.json", "figures", "metrics.json", "report.html", "scenario.yaml", "timeseries.npz"]  # noqa: E501
    assert not [q for q in tmp_path.iterdir() if q.name.startswith(".")]


def test_analyze_run_dir_and_mcap_file(run, tmp_path: Path) -> None:
    """A run directory (bag/ + run.json) gives the run's wall time; a .mcap file works as the bag."""
    sc, rec, p = run
    rd = tmp_path / "run"
    rd.mkdir()
    shutil.copytree(p, rd / "bag")
    (rd / "run.json").write_text(json.dumps({"wall_steps_s": 1.25, "real_time_factor": 0.48}))
    res = analyze(rd, tmp_path / "a1", figures=False)
    assert res.metrics == _expected(rec, sc, wall_time_s=1.25, real_time_factor=0.48)
    f = next(p.glob("*.mcap"))
    res = analyze(f, tmp_path / "a2", figures=False)
    assert json.loads((tmp_path / "a2" / "metrics.json").read_text()) == _expected(rec, sc)
    assert not res.summary.has_metadata  # a lone file has no metadata.yaml: said so, nothing lost
    assert "no metadata.yaml" in _report_text(tmp_path / "a2")


def test_analyze_bag_cut_inside_a_chunk(run, tmp_path: Path) -> None:
    """Cut in the middle of a chunk, no metadata.yaml: the complete steps, and the report says what was lost."""
    sc, rec, p = run
    f = next(p.glob("*.mcap"))
    with f.open("rb") as fh:
        chunks = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    mid = chunks[len(chunks) // 2]
    cut = mid.chunk_start_offset + mid.chunk_length // 2
    d = tmp_path / "cut"
    d.mkdir()
    (d / "cut_0.mcap").write_bytes(f.read_bytes()[:cut])
    out = tmp_path / "an"
    assert main(["analyze", str(d), "--out", str(out), "--no-figures"]) == 0  # figures: test_report_browser
    info = json.loads((out / "analysis.json").read_text())
    k = info["steps_recovered"]
    assert info["truncated"] and not info["done_event"] and not info["metadata_yaml"] and 0 < k < K
    assert info["steps_expected"] == K
    loss = info["lost"][0]
    assert loss["offset"] == mid.chunk_start_offset and loss["bytes_unread"] == cut - mid.chunk_start_offset
    assert loss["messages_recovered"] > 0 and "torn" in loss["reason"]
    got = json.loads((out / "metrics.json").read_text())
    assert got == _expected(rec.truncated(k), sc)
    text = _report_text(out)
    assert "Incomplete bag" in text and f"{k} of {K} control steps recovered" in text
    assert f"{loss['bytes_unread']} bytes unreadable from offset {loss['offset']}" in text
    assert "no metadata.yaml" in text and "no DONE event" in text
    assert 'id="bag-notice"' in (out / "report.html").read_text()
    # readable message counts are reported per topic
    assert all(t["readable"] is not None for t in info["topics"])


def test_analyze_intact_bag_without_metadata_yaml(run, tmp_path: Path) -> None:
    """metadata.yaml missing (recorder killed after the last chunk): full metrics, report says so."""
    sc, rec, p = run
    d = tmp_path / "b"
    shutil.copytree(p, d)
    (d / "metadata.yaml").unlink()
    out = tmp_path / "an"
    assert main(["analyze", str(d), "--out", str(out), "--no-figures"]) == 0
    assert json.loads((out / "metrics.json").read_text()) == _expected(rec, sc)
    info = json.loads((out / "analysis.json").read_text())
    assert not info["metadata_yaml"] and not info["truncated"] and info["lost"] == [] and not info["intact"]
    text = _report_text(out)
    assert "Bag not closed normally" in text and f"all {K} of {K} control steps are complete" in text
    assert "no metadata.yaml" in text


@pytest.mark.parametrize("kind", ["text", "empty", "dir", "missing", "no-run"])
def test_not_a_bag_exits_2_and_writes_nothing(tmp_path: Path, capsys, kind: str) -> None:
    """Not a bag (or a bag of no run): exit 2, a clear message, no output directory, no temporary."""
    src = tmp_path / "in"
    if kind == "text":
        src = tmp_path / "notes.mcap"
        src.write_text("hello\n")
    elif kind == "empty":
        src = tmp_path / "empty.mcap"
        src.write_bytes(b"")
    elif kind == "dir":
        src.mkdir()
        (src / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    elif kind == "no-run":  # a valid bag without /usvf/scenario
        with bag.BagWriter(src) as w:
            w.add_topic("/chatter", systopics.STRING_TYPE, [bag.qos_dict()])
            w.write("/chatter", b"\x00\x01\x00\x00\x03\x00\x00\x00hi\x00", 0)
    out = tmp_path / "sub" / "out"
    assert main(["analyze", str(src), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usvf analyze: ") and str(src.name) in err
    assert {"text": "not an MCAP file", "empty": "empty", "dir": "no .mcap file", "missing": "no such file",
            "no-run": "no run of usv-formation"}[kind] in err
    assert not out.exists() and not (tmp_path / "sub").exists()


def test_out_not_empty_exit_2_then_force(run, tmp_path: Path, capsys) -> None:
    """A non-empty --out is refused (exit 2, untouched); --force replaces it completely."""
    sc, rec, p = run
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    assert main(["analyze", str(p), "--out", str(out), "--no-figures"]) == 2
    assert "not empty" in capsys.readouterr().err and (out / "keep.txt").exists()
    assert main(["analyze", str(p), "--out", str(out), "--no-figures", "--force"]) == 0
    assert sorted(q.name for q in out.iterdir()) == ["analysis.json", "metrics.json", "report.html", "scenario.yaml", "timeseries.npz"]  # noqa: E501
    assert not [q for q in tmp_path.iterdir() if q.name.startswith(".")]


def test_atomic_dir_failure_leaves_nothing(tmp_path: Path) -> None:
    """An exception while building removes the temporary and leaves no output directory."""
    with pytest.raises(RuntimeError), atomic_dir(tmp_path / "o") as tmp:
        (tmp / "half.txt").write_text("half")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_resolve_bag(run, tmp_path: Path) -> None:
    """Run dir -> its bag/, bag dir, .mcap file; anything else NotABagError."""
    _, _, p = run
    (tmp_path / "r").mkdir()
    shutil.copytree(p, tmp_path / "r" / "bag")
    assert resolve_bag(tmp_path / "r") == tmp_path / "r" / "bag"
    assert resolve_bag(p) == p
    with pytest.raises(NotABagError):
        resolve_bag(p / "metadata.yaml")
