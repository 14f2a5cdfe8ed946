"""usv_core.auth and usv_core.runs: tags over real CDR bytes of the project's messages, forgeries,
key files, replays, other runs' nodes (issue 8 items 1 and 2; no DDS here)."""

from __future__ import annotations

import os
import stat

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from usv_formation_msgs.msg import NeighborBroadcast, QuantizedInput, RunEvent, VesselState

from usv_core.auth import (AuthError, ReplayGuard, create_key_file, load_key_file, read_frame, seal, verify)
from usv_core.runs import other_run_nodes, system_nodes

TOPIC = "/usv4/broadcast"


@pytest.fixture
def rk(tmp_path):
    return create_key_file(tmp_path / "run.key")


def sealed(rk, msg, topic=TOPIC, frame="map") -> bytes:
    msg.header.frame_id = rk.frame_id(frame)
    return bytes(seal(rk, topic, bytearray(serialize_message(msg))))


def bc(**kw) -> NeighborBroadcast:
    m = NeighborBroadcast(vessel_id=4, k=17, hand_point=True, x=1.5, y=-2.0, x_dot=0.3, y_dot=0.1)
    for k, v in kw.items():
        setattr(m, k, v)
    return m


def test_key_file_is_private_and_round_trips(tmp_path, rk):
    p = tmp_path / "run.key"
    assert stat.S_IMODE(p.stat().st_mode) == 0o600
    again = load_key_file(p)
    assert again == rk and again.secure and len(again.key) == 32
    with pytest.raises(FileExistsError):
        create_key_file(p)  # never overwritten
    os.chmod(p, 0o644)
    with pytest.raises(AuthError, match="mode 644"):
        load_key_file(p)
    with pytest.raises(AuthError, match="cannot read"):
        load_key_file(tmp_path / "missing.key")
    bad = tmp_path / "bad.key"
    fd = os.open(bad, os.O_WRONLY | os.O_CREAT, 0o600)
    os.write(fd, b"{not json")
    os.close(fd)
    with pytest.raises(AuthError, match="malformed"):
        load_key_file(bad)


def test_sealed_message_verifies_and_keeps_its_frame_and_fields(rk):
    data = sealed(rk, bc())
    assert verify(rk, TOPIC, data).ok
    frame, run_id, tag = read_frame(data)
    assert (frame, run_id, len(tag)) == ("map", rk.run_id, 32)
    m = deserialize_message(data, NeighborBroadcast)
    assert (m.vessel_id, m.k, m.x, m.y) == (4, 17, 1.5, -2.0)
    # DDS may deliver the payload with padding appended
    assert verify(rk, TOPIC, data + b"\0\0\0").ok


@pytest.mark.parametrize("field,value", [("x", 2.5), ("k", 18), ("vessel_id", 2), ("hand_point", False),
                                         ("y_dot", 0.1000001)])
def test_any_changed_field_is_rejected(rk, field, value):
    """A valid-looking broadcast 1 m off, another step, another claimed sender: the tag fails."""
    good = sealed(rk, bc())
    tag = read_frame(good)[2]
    forged = bc(**{field: value})
    forged.header.frame_id = f"map;{rk.run_id};{tag}"  # the genuine tag copied onto other content
    v = verify(rk, TOPIC, serialize_message(forged))
    assert not v.ok and not v.foreign and "tag" in v.reason


@settings(max_examples=200, deadline=None)
@given(pos=st.integers(min_value=0, max_value=10_000), flip=st.integers(min_value=1, max_value=255))
def test_every_bit_flip_is_rejected(tmp_path_factory, pos, flip):
    rk = create_key_file(tmp_path_factory.mktemp("k") / "run.key")
    data = bytearray(sealed(rk, bc()))
    pos %= len(data)
    if pos < 4:  # the encapsulation header is not part of the message
        return
    data[pos] ^= flip
    if bytes(data).rstrip(b"\0") == sealed(rk, bc()).rstrip(b"\0"):
        return  # only trailing padding changed
    assert not verify(rk, TOPIC, bytes(data)).ok


def test_other_topic_other_key_other_run_unauthenticated(tmp_path, rk):
    data = sealed(rk, bc())
    assert not verify(rk, "/usv3/broadcast", data).ok  # moved to another topic
    other = create_key_file(tmp_path / "other.key")
    v = verify(other, TOPIC, data)
    assert not v.ok and v.foreign and rk.run_id in v.reason  # another run's message
    same_id = create_key_file(tmp_path / "same.key", run_id=rk.run_id)
    v = verify(same_id, TOPIC, data)
    assert not v.ok and not v.foreign  # right run id, wrong key: a forgery
    plain = bc()
    plain.header.frame_id = "map"
    v = verify(rk, TOPIC, serialize_message(plain))
    assert not v.ok and "no run identity" in v.reason
    notag = bc()
    notag.header.frame_id = f"map;{rk.run_id};"
    assert "no tag" in verify(rk, TOPIC, serialize_message(notag)).reason


def test_forged_events_and_inputs_are_rejected(rk):
    ev = RunEvent(level=RunEvent.DONE, node="/plant_node", k=100, text="done")
    data = sealed(rk, ev, topic="/usvf/events", frame="")
    assert verify(rk, "/usvf/events", data).ok
    fatal = RunEvent(level=RunEvent.FATAL, node="/plant_node", k=100, text="done")
    fatal.header.frame_id = f";{rk.run_id};{read_frame(data)[2]}"
    assert not verify(rk, "/usvf/events", serialize_message(fatal)).ok
    q = QuantizedInput(vessel_id=1, k=3, n_u=10, n_r=-2, o_u=0.1, o_r=0.1)
    good = sealed(rk, q, topic="/usv1/quantized_input")
    q.n_u = 3000
    q.header.frame_id = f"map;{rk.run_id};{read_frame(good)[2]}"
    assert not verify(rk, "/usv1/quantized_input", serialize_message(q)).ok


def test_insecure_key_checks_the_run_id_only(tmp_path):
    rk = create_key_file(tmp_path / "run.key", insecure=True)
    assert not rk.secure and load_key_file(tmp_path / "run.key") == rk
    st_ = VesselState(vessel_id=1, k=2)
    st_.header.frame_id = rk.frame_id("map")
    data = bytes(seal(rk, "/usv1/state", bytearray(serialize_message(st_))))
    assert verify(rk, "/usv1/state", data).ok
    other = create_key_file(tmp_path / "o.key", insecure=True)
    assert verify(other, "/usv1/state", data).foreign


def test_replay_guard():
    g = ReplayGuard()
    assert g.fresh("/a", 4, 0) and g.fresh("/a", 4, 1) and g.fresh("/a", 2, 0)
    assert not g.fresh("/a", 4, 1) and not g.fresh("/a", 4, 0)  # equal or older step of that sender
    assert g.fresh("/b", 4, 0)  # per topic
    assert g.fresh("/e", "/plant_node", 5, allow_equal=True) and g.fresh("/e", "/plant_node", 5, allow_equal=True)
    assert not g.fresh("/e", "/plant_node", 4, allow_equal=True)


def test_other_run_nodes():
    one = [("plant_node", "/"), ("guidance_node", "/usv1"), ("controller_node", "/usv1"), ("usvf_run", "/"),
           ("usvf_recorder", "/"), ("usvf_test_probe", "/"), ("talker", "/")]
    assert system_nodes(one) == sorted(["/plant_node", "/usv1/guidance_node", "/usv1/controller_node",
                                        "/usvf_run", "/usvf_recorder"])
    assert other_run_nodes(one, 1) == []
    assert other_run_nodes(one + [("plant_node", "/")], 1) == ["/plant_node x2"]
    assert other_run_nodes(one + [("guidance_node", "/usv2")], 1) == ["/usv2/guidance_node"]
    assert other_run_nodes(one + [("guidance_node", "/usv2")], 2) == []


# ---- realtime health (usv_core.health) -----------------------------------------------------------
def test_deadlines_tick_to_tick_count_a_stall_once():
    from usv_core.health import TickDeadlines
    d = TickDeadlines(period=0.01)
    t = 0.0
    for _ in range(100):
        d.tick(t)
        t += 0.01
    t += 5.0  # one stall of 5 s, then on time again
    for _ in range(100):
        d.tick(t)
        t += 0.01
    assert d.missed == 1 and abs(d.worst_late - 5.0) < 1e-9 and d.missed_fraction == 1 / 200
    # p99 over 200 ticks: the 198th smallest lateness; the one stall is the 200th, so p99 is on time
    assert abs(d.late_quantile(0.99)) < 1e-9 and abs(d.late_quantile(1.0) - 5.0) < 1e-9
    d2 = TickDeadlines(period=0.01)
    for i in range(101):
        d2.tick(0.01 * i + (0.004 if i % 10 == 9 else 0.0))  # every 10th tick 4 ms late (the next 4 ms early)
    assert abs(d2.late_quantile(0.99) - 0.004) < 1e-9 and d2.late_quantile(0.5) <= 1e-9


def test_liveness_and_verdict():
    import json as _json
    from usv_core.health import HEALTH_PREFIX, Liveness, realtime_verdict
    lv = Liveness(stale_s=0.5)
    lv.start(["/usv1/controller_node", "/usv2/controller_node"], 0.0)
    stalls, recoveries = [], []
    for k in range(1, 121):
        t = 0.01 * k
        lv.seen("/usv1/controller_node", t)
        if t <= 0.2 or t >= 0.9:
            r = lv.seen("/usv2/controller_node", t)
            if r:
                recoveries.append((round(t, 2), r))
        stalls += [(round(t, 2), x) for x in lv.check(t)]
    assert [(t, x.split()[0]) for t, x in stalls] == [(0.71, "/usv2/controller_node")]
    assert recoveries and recoveries[0][0] == 0.9 and "recovered after 0.70 s" in recoveries[0][1]
    assert lv.stalled_nodes() == {"/usv2/controller_node": 0.7}
    # the texts name the node and the change (usvf run's progress line keeps the stalled set from them)
    from usv_core.health import liveness_change
    assert liveness_change(stalls[0][1]) == ("/usv2/controller_node", True)
    assert liveness_change(recoveries[0][1]) == ("/usv2/controller_node", False)
    assert liveness_change("vessel 2: neighbour 4 fresh -> stale") is None and liveness_change("") is None
    h = {"ticks": 1000, "missed": 5, "missed_fraction": 0.005, "worst_late_ms": 30.0, "stale_s": 0.5,
         "stalled": {}}
    assert realtime_verdict(["x", HEALTH_PREFIX + _json.dumps(h)], 0.01) == (h, None)
    _, why = realtime_verdict([HEALTH_PREFIX + _json.dumps({**h, "missed": 20, "missed_fraction": 0.02})], 0.01)
    assert "20 of 1000 ticks missed" in why
    _, why = realtime_verdict([HEALTH_PREFIX + _json.dumps({**h, "stalled": {"/usv3/controller_node": 5.1}})], 0.01)
    assert "stalled node(s): /usv3/controller_node (silent up to 5.10 s)" in why
