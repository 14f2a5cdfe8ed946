"""Benchmark of spec §16: the cost of the link model and the degradation policy per control step.

Run: ``.venv/bin/python benchmarks/bench_comms.py [--steps 4000] [--repeats 3]``.
Simulates the first ``steps`` control steps of ``default`` (usv_sim.batch.simulate) without a
``comms:`` section (the ideal path), with an empty ``comms:`` section (every §16 step runs: link
receivers, neighbour monitors, command and input holds), and with 10 % loss, with delay + jitter and
with an outage plus a stopped guidance node. The variants are interleaved, each timed ``repeats``
times; the minimum wall and CPU (process) time are reported, as ratios to the ideal path (the target
of issue 12 is < 1.10). On a loaded machine the CPU time is the figure to read.
Figures, not assertions.
"""

from __future__ import annotations

import argparse
import time

from usv_core.scenario import load_scenario
from usv_sim.batch import simulate

VARIANTS = {
    "ideal (no comms:)": [],
    "comms: (no faults)": ["comms.seed=1"],
    "loss 10 %": ["comms.loss=0.1"],
    "delay 0.2 s + jitter 0.05 s": ["comms.delay=0.2", "comms.jitter=0.05"],
    "outage + guidance node stopped": ["comms.outages=[{t0: 5.0, t1: 15.0, vessels: [3]}]",
                                       "comms.node_faults=[{t0: 10.0, t1: 20.0, vessel: 4, node: guidance}]"],
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    scs = {name: load_scenario("default", ov) for name, ov in VARIANTS.items()}
    best = {name: float("inf") for name in scs}
    cpu = {name: float("inf") for name in scs}
    for _ in range(a.repeats):
        for name, sc in scs.items():
            t0, c0 = time.perf_counter(), time.process_time()
            simulate(sc, steps=a.steps)
            best[name] = min(best[name], time.perf_counter() - t0)
            cpu[name] = min(cpu[name], time.process_time() - c0)
    base, cbase = best["ideal (no comms:)"], cpu["ideal (no comms:)"]
    print(f"usvf sim default, first {a.steps} control steps, best of {a.repeats}")
    print(f"{'variant':34s} {'wall (s)':>9s} {'ratio':>6s} {'CPU (s)':>8s} {'ms/step':>8s} {'ratio':>6s}")
    for name, w in best.items():
        c = cpu[name]
        print(f"{name:34s} {w:9.3f} {w / base:6.3f} {c:8.3f} {1e3 * c / a.steps:8.3f} {c / cbase:6.3f}")


if __name__ == "__main__":
    main()
