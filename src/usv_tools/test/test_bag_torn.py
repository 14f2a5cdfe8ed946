"""Bags that survive any death: torn bags read to their last chunk, ``usvf reindex``, a full disk.

Torn bags are made by truncating a real bag (inside a chunk, metadata.yaml removed) and by
SIGKILLing a real ``usvf run`` while it records; the repaired bags are checked with the official
``mcap`` reader and with rosbags. A full disk is a file-size limit (RLIMIT_FSIZE) in a child.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader as RosbagsReader

from usv_core.protocol import ExitCode
from usv_core.scenario import load_scenario
from usv_sim.batch import simulate
from usv_tools import bag, cli, rundecode
from usv_tools.analysis import analyze
from usv_tools.recmsgs import messages_from_record

VENV_BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def run_bag(tmp_path_factory) -> tuple[Path, object]:
    """A bag of a 4 s default run in small chunks (many chunks to cut between)."""
    sc = load_scenario("default", ["sim.T=4", "metrics.ss_window=1"])
    rec = simulate(sc)
    p = tmp_path_factory.mktemp("run") / "bag"
    data = bag.qos_dict(depth=1000, durability="transient_local")
    with bag.BagWriter(p, chunk_size=16 * 1024) as w:
        for topic, type_name, t, raw in messages_from_record(rec, sc):
            w.add_topic(topic, type_name, [data])
            w.write(topic, raw, t)
    return p, sc


def _official_count(f: Path) -> int:
    """Messages of a file by the official mcap reader (requires footer and summary)."""
    with f.open("rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        n = sum(1 for _ in reader.iter_messages())
        assert n == summary.statistics.message_count
        return n


def _rosbags_count(d: Path) -> int:
    with RosbagsReader(d) as rb:
        n = sum(1 for _ in rb.messages())
        assert n == rb.message_count
        return n


def _cut(src: Path, dst: Path, fraction: float) -> Path:
    """A copy of the bag cut at ``fraction`` of its file, inside a chunk, without metadata.yaml."""
    f = next(src.glob("*.mcap"))
    with f.open("rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    cut = int(f.stat().st_size * fraction)
    inside = [c for c in chunks if c.chunk_start_offset + 9 + 40 + 200 < cut < c.chunk_start_offset + c.chunk_length]
    if not inside:  # move the cut into the next chunk's records
        c = next(c for c in chunks if c.chunk_start_offset > cut)
        cut = c.chunk_start_offset + c.chunk_length // 2
    dst.mkdir()
    (dst / f"{dst.name}_0.mcap").write_bytes(f.read_bytes()[:cut])
    return dst


def test_truncated_run_bag_analyze_and_reindex(run_bag, tmp_path: Path, capsys) -> None:
    """A real bag cut inside a chunk: analyze reads it to the cut (not closed), reindex repairs it for
    the official mcap reader and rosbags, keeping every readable message; the run decodes the same."""
    full, sc = run_bag
    torn = _cut(full, tmp_path / "torn", 0.55)
    r = bag.BagReader(torn)
    assert not r.closed and r.lost and r.lost[0].messages_recovered > 0
    readable = sum(1 for _ in r.messages())
    with pytest.raises((AssertionError, McapError)):
        _official_count(next(torn.glob("*.mcap")))  # the official reader rejects a torn file
    before = rundecode.decode_run(torn)
    assert not before.closed and before.truncated and 0 < before.k_last < sc.sim.K

    res = analyze(torn, tmp_path / "analysis")
    assert not res.summary.closed and not res.summary.intact
    assert res.metrics["K"] == before.k_last

    assert cli.main(["reindex", str(torn)]) == 0
    out = capsys.readouterr().out
    assert "reindexed 1 file(s)" in out and "lost:" in out and "recovered from a torn chunk" in out
    f = next(torn.glob("*.mcap"))
    assert _official_count(f) == readable == _rosbags_count(torn)
    meta = yaml.safe_load((torn / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == readable and meta["relative_file_paths"] == [f.name]
    r2 = bag.BagReader(torn)
    assert r2.closed and r2.lost == ()
    after = rundecode.decode_run(torn)
    assert after.closed and after.k_last == before.k_last
    np.testing.assert_array_equal(after.record.X, before.record.X)
    np.testing.assert_array_equal(after.record.n_u, before.record.n_u)
    # the rewritten bag holds the same messages, bytes and times as the torn one read
    assert [m for m in r2.messages()] == [m for m in bag.BagReader(_cut(full, tmp_path / "again", 0.55)).messages()]
    # a closed bag: nothing to do
    assert cli.main(["reindex", str(torn)]) == 0
    assert "nothing to do" in capsys.readouterr().out


def test_reindex_reports_a_corrupt_chunk_and_rejects_a_non_bag(run_bag, tmp_path: Path) -> None:
    """A flipped byte in a chunk of a torn file: reindex drops that chunk and says so; junk is exit 2."""
    full, _ = run_bag
    torn = _cut(full, tmp_path / "torn", 0.8)
    f = next(torn.glob("*.mcap"))
    with (next(full.glob("*.mcap"))).open("rb") as fh:
        bad = make_reader(fh).get_summary().chunk_indexes[3]
    data = bytearray(f.read_bytes())
    data[bad.chunk_start_offset + bad.chunk_length - 50] ^= 0xFF
    f.write_bytes(bytes(data))
    res = bag.reindex_bag(torn)
    assert res.chunks_dropped == 1 and any("CRC" in x.reason for x in res.lost)
    assert _official_count(f) == res.messages == _rosbags_count(torn)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "junk_0.mcap").write_bytes(b"not an mcap file")
    assert cli.main(["reindex", str(tmp_path / "junk")]) == 2
    assert cli.main(["reindex", str(tmp_path / "nothing")]) == 2


def test_sigkilled_usvf_run_leaves_a_bag_that_analyze_reads_and_reindex_repairs(tmp_path: Path, ros_env) -> None:
    """SIGKILL of a recording ``usvf run`` (lockstep, default): the bag has no footer and no metadata.yaml;
    analyze reads it to its last complete chunk and says it was not closed; reindex makes it valid."""
    out = tmp_path / "run"
    env = {**os.environ, **ros_env}
    proc = subprocess.Popen([str(VENV_BIN / "usvf"), "run", "default", "--set", "sim.T=60", "--out", str(out)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        f = out / "bag" / "bag_0.mcap"
        while time.monotonic() < deadline and proc.poll() is None:
            if f.is_file() and f.stat().st_size > 600_000:  # a few chunks (1 MiB or the recorder's flushes)
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read().decode()[-3000:] if proc.stderr else ""
        assert f.is_file() and f.stat().st_size > 600_000, "the run recorded too little in time"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    time.sleep(1.0)  # the children end on their parent-death signal
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "bag" / "metadata.yaml").exists()
    r = bag.BagReader(out / "bag")
    assert not r.closed
    res = analyze(out, tmp_path / "analysis")
    assert not res.summary.closed and res.summary.truncated and res.summary.steps_recovered > 0
    readable = sum(1 for _ in r.messages())
    rx = bag.reindex_bag(out / "bag")
    assert not rx.was_closed and rx.messages == readable
    assert _official_count(f) == readable == _rosbags_count(out / "bag")
    assert bag.BagReader(out / "bag").closed
    assert rundecode.decode_run(out / "bag").k_last == res.summary.steps_recovered


_FULL_DISK_WRITER = """
import resource, signal, sys
from pathlib import Path
sys.path[:0] = {paths!r}
from usv_tools import bag
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of death at the limit
resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit}))
w = bag.BagWriter(Path({path!r}), chunk_size=16 * 1024)
w.add_topic("/x", "std_msgs/msg/String", [])
payload = bytes([0, 1, 0, 0]) + (200).to_bytes(4, "little") + b"a" * 199 + b"\\0"
try:
    for k in range(100000):
        w.write("/x", payload, k)
except bag.BagDiskFullError as exc:
    print("FULL", exc.errno, exc.closed, exc.kept, exc.dropped, flush=True)
    print(exc, flush=True)
    sys.exit(4)
sys.exit(0)
"""


def test_full_disk_raises_one_error_and_closes_the_bag(tmp_path: Path) -> None:
    """A file-size limit hit while writing: BagDiskFullError, the bag closed in place with what fit
    (official mcap reader and rosbags read it), metadata.yaml written."""
    paths = [str(Path(bag.__file__).parents[1]), *sys.path]
    limit = 300_000
    code = _FULL_DISK_WRITER.format(paths=paths, path=str(tmp_path / "b"), limit=limit)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120)
    assert proc.returncode == 4, proc.stderr.decode()[-3000:]
    first, text = proc.stdout.decode().splitlines()[:2]
    _, errno_, closed, kept, dropped = first.split()
    assert int(errno_) == 27 and closed == "True" and int(kept) > 0 and int(dropped) > 0  # EFBIG
    assert "disk full while writing bag" in text and "closed with what fit" in text
    f = tmp_path / "b" / "b_0.mcap"
    assert f.stat().st_size <= limit
    assert _official_count(f) == int(kept) == _rosbags_count(tmp_path / "b")
    r = bag.BagReader(tmp_path / "b")
    assert r.closed and [t for _, _, t, _ in r.messages()] == list(range(int(kept)))
    meta = yaml.safe_load((tmp_path / "b" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == int(kept)
    assert ExitCode.DISK_FULL == 4


def _fsize_limit(limit: int):
    def pre() -> None:  # in the child before exec: inherited by every process of the run
        import resource
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return pre


def test_usvf_run_on_a_full_disk_exits_4_with_the_bag_closed(tmp_path: Path, ros_env) -> None:
    """``usvf run`` whose bag hits a file-size limit: exit 4 (DISK_FULL) with one clear message, no
    traceback, the bag closed with what fit (official mcap reader, rosbags) and run.json written."""
    out = tmp_path / "run"
    env = {**os.environ, **ros_env}
    proc = subprocess.run([str(VENV_BIN / "usvf"), "run", "default", "--set", "sim.T=120", "--out", str(out)],
                          env=env, capture_output=True, timeout=560, preexec_fn=_fsize_limit(3_000_000))
    err = proc.stderr.decode()
    assert proc.returncode == int(ExitCode.DISK_FULL), err[-3000:]
    assert "disk full while writing bag" in err and "Traceback" not in err
    f = out / "bag" / "bag_0.mcap"
    n = _official_count(f)
    assert n > 0 and n == _rosbags_count(out / "bag")
    assert bag.BagReader(out / "bag").closed
    info = yaml.safe_load((out / "run.json").read_text())
    assert info["exit_code"] == 4 and "disk full" in info["failure"]


@pytest.mark.parametrize("torn", [False, True])
def test_reading_streams_with_memory_independent_of_the_file(tmp_path: Path, torn: bool) -> None:
    """messages() of a 12 MB file (intact, or cut without summary) allocates a few chunks at most."""
    import tracemalloc

    payload = bytes([0, 1, 0, 0]) + (200).to_bytes(4, "little") + b"a" * 199 + b"\0"
    p = tmp_path / "b"
    with bag.BagWriter(p, chunk_size=256 * 1024) as w:
        w.add_topic("/x", "std_msgs/msg/String", [])
        w.add_topic("/y", "std_msgs/msg/String", [])
        for k in range(50_000):
            w.write("/x" if k % 2 else "/y", payload, k)
    f = p / "b_0.mcap"
    size = f.stat().st_size
    if torn:
        (p / "metadata.yaml").unlink()
        with f.open("r+b") as fh:
            fh.truncate(int(size * 0.9))
    r = bag.BagReader(p)
    assert r.closed != torn
    tracemalloc.start()
    n, last = 0, -1
    for _, _, t, data in r.messages():
        assert t > last and data == payload
        n, last = n + 1, t
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert n == 50_000 if not torn else 0.7 * 50_000 < n < 0.95 * 50_000  # to the cut (message indexes: 16 B a message)
    assert size > 11_000_000 and peak < 4 * 256 * 1024 * 4, peak  # a few chunks and their records


def test_sighup_stops_usvf_run_like_sigterm(tmp_path: Path, ros_env) -> None:
    """SIGHUP (terminal or ssh connection closed) ends ``usvf run`` with exit 130, the bag closed
    (official reader) and run.json naming the signal."""
    out = tmp_path / "run"
    env = {**os.environ, **ros_env}
    proc = subprocess.Popen([str(VENV_BIN / "usvf"), "run", "default", "--set", "sim.T=60", "--out", str(out),
                             "--no-figures", "--isolation", "vessel"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        f = out / "bag" / "bag_0.mcap"
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None and not (f.is_file() and f.stat().st_size > 50_000):
            time.sleep(0.2)
        assert proc.poll() is None and f.is_file(), proc.stderr.read().decode()[-3000:] if proc.stderr else ""
        proc.send_signal(signal.SIGHUP)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == int(ExitCode.INTERRUPTED), err.decode()[-3000:]
    assert (out / "bag" / "metadata.yaml").is_file() and _official_count(f) > 0
    assert "SIGHUP" in yaml.safe_load((out / "run.json").read_text())["failure"]
