"""Peak memory of the bag tools on a small and a large (>= 1 GB) bag: reading streams.

Run: ``.venv/bin/python benchmarks/bench_bag_memory.py [--gb 1.0] [--dir /tmp]``.

Both bags hold a 20-vessel ring run (``default`` with 20 vessels) as a recording has it: per step
and vessel the state, odometry, guidance command, quantized input and controller diagnostics,
plus /clock, the scenario and the DONE event, written with :class:`usv_tools.bag.BagWriter`.
The messages of 200 steps are simulated with the batch simulator and serialized once; the long
run repeats them with the step index and the stamps rewritten in the CDR bytes (so the bag
decodes as a run of K steps). Each tool runs in its own process (``os.wait4`` gives its peak
RSS): ``usvf analyze`` (metrics, figures, report), ``usvf export`` (CSV of /usv1/state and /usv1/odom: every chunk is read), the
replay plan (``plan_replay``: the pass it would publish, counted, not published) and one full
pass over the bag with ``BagReader.messages()``.

``analyze`` holds the decoded RunRecord (about 0.7 kB per vessel and step, with its k-indexed
staging arrays): that grows with K, the bag reading itself does not. The bags are deleted at
the end (``--keep`` keeps them). Figures, not assertions.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rclpy.serialization import serialize_message

from usv_core import protocol as proto
from usv_core.scenario import scenario_from_dict
from usv_sim.batch import simulate
from usv_tools import recmsgs
from usv_tools import topics as systopics
from usv_tools.bag import BagWriter, qos_dict

sys.path.insert(0, str(Path(__file__).parent))
from bench_sim import ring_scenario  # noqa: E402 - the benchmarks' shared 20-vessel scenario

N = 20
K0 = 200  #: simulated steps, repeated
ODOM_TYPE = "nav_msgs/msg/Odometry"
_SENTINEL = 0x0123456789ABCDEF


def _templates(sc) -> tuple[list[list[tuple[str, str, bytes, int]]], int]:
    """Per step k < K0: (topic, type, CDR bytes, offset of k or -1) of every message; and dt in ns."""
    from nav_msgs.msg import Odometry

    rec = simulate(sc)
    dt = recmsgs.dt_ns(sc)
    out = []
    offsets: dict[str, int] = {}

    def k_offset(type_name: str, msg) -> int:
        if type_name not in offsets:
            k = msg.k
            msg.k = _SENTINEL
            offsets[type_name] = serialize_message(msg).index(struct.pack("<Q", _SENTINEL))
            msg.k = k
        return offsets[type_name]

    for k in range(K0):
        step = []
        t = k * dt
        for i in range(N):
            p = f"/usv{i + 1}"
            m = recmsgs.state_message(rec, k, i, t)
            step.append((proto.state_topic(i + 1), systopics.STATE_TYPE, serialize_message(m),
                         k_offset(systopics.STATE_TYPE, m)))
            o = Odometry()
            o.header.stamp = m.header.stamp
            o.header.frame_id, o.child_frame_id = "map", f"{p}/base_link"
            o.pose.pose.position.x, o.pose.pose.position.y = m.x, m.y
            step.append((proto.odom_topic(i + 1), ODOM_TYPE, serialize_message(o), -1))
            for topic, type_name, msg in (
                    (proto.command_topic(i + 1), systopics.COMMAND_TYPE, recmsgs.command_message(rec, k, i, t)),
                    (proto.input_topic(i + 1), systopics.INPUT_TYPE, recmsgs.input_message(rec, sc, k, i, t)),
                    (proto.diagnostics_topic(i + 1), systopics.DIAG_TYPE,
                     recmsgs.diagnostics_message(rec, k, i, t))):
                step.append((topic, type_name, serialize_message(msg), k_offset(type_name, msg)))
        out.append(step)
    return out, dt


def write_bag(path: Path, raw: dict, templates, dt: int, K: int) -> int:
    """A bag of a K-step run (the templates repeated, k and stamps rewritten); returns its size in bytes."""
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String
    from usv_formation_msgs.msg import RunEvent

    raw = {**raw, "sim": {**raw["sim"], "T": K * dt / 1e9}}
    sc = scenario_from_dict(raw)
    data_qos = [qos_dict(depth=1000, durability="transient_local")]
    with BagWriter(path) as w:
        w.add_topic(proto.SCENARIO, systopics.STRING_TYPE, [qos_dict(depth=1, durability="transient_local")])
        w.write(proto.SCENARIO, serialize_message(String(data=recmsgs.scenario_text(sc))), 0)
        w.add_topic(proto.CLOCK, systopics.CLOCK_TYPE, [qos_dict(depth=1000)])
        for topic, type_name, _, _ in templates[0]:
            w.add_topic(topic, type_name, data_qos)
        clock = Clock()
        stamp = struct.Struct("<iI")
        kfield = struct.Struct("<Q")
        for k in range(K + 1):
            t = k * dt
            sec_nsec = divmod(t, 1_000_000_000)
            clock.clock.sec, clock.clock.nanosec = sec_nsec
            w.write(proto.CLOCK, serialize_message(clock), t)
            for topic, _, data, off in templates[k % K0]:
                if k == K and not topic.endswith(("/state", "/odom")):
                    continue  # the last step has states only (as the plant's)
                b = bytearray(data)
                stamp.pack_into(b, 4, *sec_nsec)
                if off >= 0:
                    kfield.pack_into(b, off, k)
                w.write(topic, bytes(b), t)
        ev = RunEvent()
        ev.header.stamp.sec, ev.header.stamp.nanosec = divmod(K * dt, 1_000_000_000)
        ev.level, ev.node, ev.k, ev.text = systopics.EVENT_DONE, "/plant_node", K, "done"
        w.add_topic(proto.EVENTS, systopics.EVENT_TYPE, [qos_dict(depth=100, durability="transient_local")])
        w.write(proto.EVENTS, serialize_message(ev), K * dt)
    return sum(f.stat().st_size for f in path.glob("*.mcap"))


def peak_rss_mb(cmd: list[str]) -> tuple[float, float]:
    """(peak RSS in MB, wall s) of one command run as a child process."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read().decode() if proc.stderr else ""
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {err[-2000:]}")
    return ru.ru_maxrss / 1024.0, wall


_PLAN = ("import sys; from pathlib import Path; from usv_tools.replay import ReplayOptions, plan_replay; "
         "p = plan_replay(Path(sys.argv[1]), options=ReplayOptions(), type_loader=lambda t: object); "
         "print(len(p.messages))")
_SCAN = ("import sys; from usv_tools.bag import BagReader; r = BagReader(sys.argv[1]); "
         "print(sum(len(d) for _, _, _, d in r.messages()))")


def measure(bag: Path, work: Path) -> dict[str, tuple[float, float]]:
    """Peak RSS and wall time of each tool on one bag."""
    usvf = str(Path(sys.executable).parent / "usvf")
    out: dict[str, tuple[float, float]] = {}
    out["read (BagReader.messages)"] = peak_rss_mb([sys.executable, "-c", _SCAN, str(bag)])
    out["replay plan"] = peak_rss_mb([sys.executable, "-c", _PLAN, str(bag)])
    topics = ["--topic", proto.state_topic(1), "--topic", proto.odom_topic(1)]  # flat and dynamic decoding
    out["usvf export (2 topics)"] = peak_rss_mb([usvf, "export", str(bag), "--out", str(work / "export"),
                                                 "--force", *topics])
    shutil.rmtree(work / "export", ignore_errors=True)
    out["usvf analyze"] = peak_rss_mb([usvf, "analyze", str(bag), "--out", str(work / "analysis"), "--force"])
    shutil.rmtree(work / "analysis", ignore_errors=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gb", type=float, default=1.0, help="size of the large bag in GB (default 1.0)")
    ap.add_argument("--small-steps", type=int, default=500, help="steps of the small bag (default 500)")
    ap.add_argument("--dir", default=tempfile.gettempdir(), help="where the bags are written (deleted after)")
    ap.add_argument("--keep", action="store_true", help="keep the bags")
    args = ap.parse_args()

    raw = ring_scenario(N)
    raw["sim"] = {**raw["sim"], "T": K0 * float(raw["sim"]["dt_ctrl"])}
    raw["metrics"] = {**raw.get("metrics", {}), "ss_window": 1.0}
    sc0 = scenario_from_dict(raw)
    t0 = time.perf_counter()
    templates, dt = _templates(sc0)
    per_step = sum(len(d) + 31 for _, _, d, _ in templates[0]) + 60
    K_big = math.ceil(args.gb * 1e9 / per_step * 1.02)
    work = Path(tempfile.mkdtemp(prefix="bench_bag_memory.", dir=args.dir))
    print(f"templates of {K0} steps x {N} vessels in {time.perf_counter() - t0:.1f} s; "
          f"~{per_step / 1e3:.1f} kB per step; writing bags under {work}", flush=True)
    rows = []
    try:
        for name, K in (("small", args.small_steps), ("large", K_big)):
            t0 = time.perf_counter()
            size = write_bag(work / name, raw, templates, dt, K)
            print(f"{name}: K = {K} steps, {size / 1e9:.3f} GB written in {time.perf_counter() - t0:.0f} s",
                  flush=True)
            res = measure(work / name, work)
            rows.append((name, K, size, res))
            if not args.keep:
                shutil.rmtree(work / name, ignore_errors=True)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    tools = list(rows[0][3])
    print()
    print("| tool | " + " | ".join(f"{n} bag: {s / 1e6:,.0f} MB, K = {K}, N = {N}" for n, K, s, _ in rows) + " |")
    print("|---|" + "---|" * len(rows))
    for tool in tools:
        print(f"| {tool} | " + " | ".join(f"{r[3][tool][0]:.0f} MB peak RSS ({r[3][tool][1]:.0f} s)"
                                         for r in rows) + " |")
    big, small = rows[-1], rows[0]
    print(f"\nbag size ratio {big[2] / small[2]:.0f}x; peak RSS ratio: " + ", ".join(
        f"{tool} {big[3][tool][0] / small[3][tool][0]:.2f}x" for tool in tools))


if __name__ == "__main__":
    main()
