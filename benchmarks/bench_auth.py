"""Cost of message authentication (usv_core.auth, usv_runtime.secure) per message and per control step.

Run: ``.venv/bin/python benchmarks/bench_auth.py [--vessels 5] [--reps 20000]`` (no DDS, no domain).

Per message type, the publishing side (plain: rclpy serializes in publish(); sealed: serialize +
HMAC + publish the bytes) and the receiving side (plain: rclpy deserializes; checked: HMAC over
the bytes + deserialize + replay check) are timed; the extra cost is sealed - plain. One lockstep
control step of N vessels seals 6N + 1 messages (state, contacts, broadcast, command, input,
diagnostics, reference) and checks each at every subscriber (the recorder included), which gives
the per-step figure. Figures, not assertions; compare with ``usvf run`` CPU per step (run.json).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from rclpy.serialization import deserialize_message, serialize_message
from usv_formation_msgs.msg import (Contacts, ControllerDiagnostics, FormationReference, GuidanceCommand,
                                    NeighborBroadcast, QuantizedInput, VesselState)

from usv_core.auth import ReplayGuard, create_key_file, seal, verify


def _msgs(n: int) -> dict[str, object]:
    return {
        "state": VesselState(vessel_id=1, k=5, x=1.0, y=2.0, psi=0.3, u=1.0, v=0.1, r=0.01),
        "contacts": Contacts(vessel_id=1, k=5, ids=list(range(2, n + 1)), x=[1.0] * (n - 1), y=[2.0] * (n - 1),
                             obstacle_x=[40.0], obstacle_y=[41.0]),
        "broadcast": NeighborBroadcast(vessel_id=1, k=5, hand_point=True, x=1.0, y=2.0, x_dot=1.0, y_dot=1.0),
        "command": GuidanceCommand(vessel_id=1, k=5, u_d=1.0, r_d=0.1),
        "input": QuantizedInput(vessel_id=1, k=5, n_u=10, n_r=-3, o_u=0.1, o_r=0.1),
        "diagnostics": ControllerDiagnostics(vessel_id=1, k=5),
        "reference": FormationReference(k=5, slot_x=[0.0] * n, slot_y=[0.0] * n),
    }


#: Subscribers per message of one kind (recorder included); broadcasts: average listeners of default + 1.
_RECEIVERS = {"state": 3, "contacts": 2, "broadcast": 2.2, "command": 2, "input": 2, "diagnostics": 1,
              "reference": 1}


def _time(fn, reps: int) -> float:
    """Seconds per call (best of 3)."""
    best = float("inf")
    for _ in range(3):
        t0 = time.process_time()
        for _ in range(reps):
            fn()
        best = min(best, (time.process_time() - t0) / reps)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vessels", type=int, default=5)
    ap.add_argument("--reps", type=int, default=20000)
    a = ap.parse_args()
    rk = create_key_file(Path(tempfile.mkdtemp()) / "run.key")
    topic = "/usv1/state"
    per_step_extra = 0.0
    print(f"{'message':<12} {'bytes':>5} {'pub plain':>10} {'pub sealed':>10} {'recv plain':>10} "
          f"{'recv checked':>12}   (us per message)")
    for kind, msg in _msgs(a.vessels).items():
        cls = type(msg)
        msg.header.frame_id = "map"
        plain = serialize_message(msg)
        msg.header.frame_id = rk.frame_id("map")
        guard = ReplayGuard()

        def pub_plain() -> None:
            serialize_message(msg)

        def pub_sealed() -> None:
            bytes(seal(rk, topic, bytearray(serialize_message(msg))))

        data = bytes(seal(rk, topic, bytearray(serialize_message(msg))))

        def recv_plain() -> None:
            deserialize_message(plain, cls)

        def recv_checked() -> None:
            v = verify(rk, topic, data)
            m = deserialize_message(data, cls)
            guard.fresh(topic, 1, m.k if hasattr(m, "k") else 0, allow_equal=True)
            assert v.ok

        t = [_time(f, a.reps) * 1e6 for f in (pub_plain, pub_sealed, recv_plain, recv_checked)]
        n_pub = a.vessels if kind != "reference" else 1
        per_step_extra += n_pub * ((t[1] - t[0]) + _RECEIVERS[kind] * (t[3] - t[2]))
        print(f"{kind:<12} {len(data):>5} {t[0]:>10.2f} {t[1]:>10.2f} {t[2]:>10.2f} {t[3]:>12.2f}")
    print(f"\nextra CPU of authentication per control step, N = {a.vessels}: {per_step_extra / 1e3:.3f} ms "
          f"(all processes together)")


if __name__ == "__main__":
    main()
