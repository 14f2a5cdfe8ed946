"""usvf run --foxglove: a real WebSocket client (``websockets``) speaking the Foxglove WebSocket protocol
subscribes to /usv1/odom and /usvf/markers during a lockstep run, decodes the messages with the
advertised ros2msg schemas, and finds them byte-identical to the bag's; the server listens on
127.0.0.1 only; bad or busy ports exit 2 before anything starts."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import struct
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from system_runs import usvf  # noqa: E402

websockets = pytest.importorskip("websockets")
psutil = pytest.importorskip("psutil")

from mcap.records import Schema  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402

from usv_tools.bag import BagReader  # noqa: E402

#: The subprotocol foxglove-sdk 0.30 speaks (the successor of foxglove.websocket.v1; same frames).
SUBPROTOCOL = "foxglove.sdk.v1"
WANT = ("/usv1/odom", "/usvf/markers")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _client(port: int, proc, want_each: int, timeout: float) -> tuple[dict, list[tuple[str, int, bytes]], dict]:
    """Connect (retrying while the run starts), subscribe to WANT, collect binary messages."""
    t_end = time.monotonic() + timeout
    while True:
        assert proc.poll() is None, proc.communicate()
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None)
            break
        except OSError:
            assert time.monotonic() < t_end, "live view did not come up"
            await asyncio.sleep(0.2)
    channels: dict[int, dict] = {}
    info: dict = {}
    got: list[tuple[str, int, bytes]] = []
    subs: dict[int, str] = {}
    async with ws:
        assert ws.subprotocol == SUBPROTOCOL
        counts = {t: 0 for t in WANT}
        while min(counts.values()) < want_each:
            assert time.monotonic() < t_end, f"messages received: {counts}"
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=2.0)
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "serverInfo":
                    info = msg
                elif msg["op"] == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        channels[ch["id"]] = ch
                        if ch["topic"] in WANT:
                            sid = len(subs) + 1
                            subs[sid] = ch["topic"]
                            new.append({"id": sid, "channelId": ch["id"]})
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                continue
            if frame[0] == 0x01:  # message data: op, subscription id u32, log time u64, payload
                sid, t = struct.unpack_from("<IQ", frame, 1)
                topic = subs[sid]
                got.append((topic, t, bytes(frame[13:])))
                counts[topic] += 1
    return info, got, {ch["topic"]: ch for ch in channels.values()}


def test_live_view_streams_the_bag_topics_and_schemas(tmp_path, ros_env):
    port = free_port()
    out = tmp_path / "run"
    proc = usvf(["run", "default", "--set", "sim.T=10.0", "--set", "metrics.ss_window=5.0", "--isolation", "single",
                 "--no-figures", "--foxglove", str(port), "--out", str(out)], ros_env)
    try:
        # while the run goes on: the server listens on 127.0.0.1 only
        info, got, channels = asyncio.run(_client(port, proc, want_each=3, timeout=240.0))
        listening = [c.laddr for c in psutil.net_connections(kind="tcp")
                     if c.status == psutil.CONN_LISTEN and c.laddr and c.laddr.port == port]
        assert listening and all(a.ip == "127.0.0.1" for a in listening), listening
        stdout, stderr = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    assert f"ws://127.0.0.1:{port}" in stderr
    assert "time" in info["capabilities"] and info["supportedEncodings"] == ["cdr"]

    bag = BagReader(out / "bag")
    types = bag.topics()
    for topic in WANT:  # every topic of the bag is advertised, with the bag's type and schema text
        ch = channels[topic]
        assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg"
        assert ch["schemaName"] == types[topic]
        assert ch["schema"] == bag.schema(types[topic]).data.decode()
    assert set(types) <= set(channels)

    factory = DecoderFactory()
    decoders = {t: factory.decoder_for("cdr", Schema(id=channels[t]["id"], name=channels[t]["schemaName"], encoding="ros2msg",
                                                   data=channels[t]["schema"].encode())) for t in WANT}
    in_bag = {(m[0], m[2]): m[3] for m in bag.messages(WANT)}
    marker_payloads = {m[3] for m in bag.messages(["/usvf/markers"])}
    odom = [(t, p) for topic, t, p in got if topic == "/usv1/odom"]
    markers = [(t, p) for topic, t, p in got if topic == "/usvf/markers"]
    assert len(odom) >= 3 and len(markers) >= 3
    for t, payload in odom:
        m = decoders["/usv1/odom"](payload)
        assert m.header.frame_id == "map" and m.child_frame_id
        assert m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec == t  # log time = header stamp (sim time)
        assert math.isfinite(m.pose.pose.position.x) and math.isfinite(m.pose.pose.position.y)
        assert in_bag[("/usv1/odom", t)] == payload  # forwarded unchanged
    for _t, payload in markers:
        m = decoders["/usvf/markers"](payload)
        assert len(m.markers) > 0 and all(mk.header.frame_id == "map" for mk in m.markers)
        # MarkerArray has no header: its log time is the latest /clock each subscriber saw, so match bytes only
        assert payload in marker_payloads
    # the run moved on while we watched: several distinct sim times
    assert len({t for t, _ in odom}) >= 3


def test_bad_or_busy_port_exit_2_before_start(tmp_path, ros_env):
    p = usvf(["run", "default", "--foxglove", "70000", "--out", str(tmp_path / "a")], ros_env)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 2 and "--foxglove" in err and "0..65535" in err
    assert not (tmp_path / "a").exists()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        p = usvf(["run", "default", "--foxglove", str(busy), "--out", str(tmp_path / "b")], ros_env)
        _, err = p.communicate(timeout=120)
    assert p.returncode == 2 and f"127.0.0.1:{busy}" in err
    assert not (tmp_path / "b").exists()
