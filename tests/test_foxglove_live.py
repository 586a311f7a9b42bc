"""`taipan up --foxglove`: a real WebSocket client speaking foxglove.websocket.v1 (the websockets package,
as Foxglove's app does) against the live bridge following a real log as it grows, and against a real
`taipan up --foxglove`: the log's topics advertised with their schemas, decoded documents without `_raw`,
stamped with the log's times at the log's rates, and the vehicle's pose and fins for the 3D panel."""
import asyncio
import json
import math
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("foxglove_websocket")
websockets = pytest.importorskip("websockets")

from mcap.reader import make_reader  # noqa: E402

from taipan.foxglove.foxglove_live import LiveBridge  # noqa: E402
from taipan_link.reading.reader import iter_records  # noqa: E402

# foxglove-websocket 0.1.4 serves with websockets' legacy API (deprecated since websockets 14; pinned below 18).
pytestmark = [pytest.mark.process, pytest.mark.filterwarnings("ignore::DeprecationWarning")]
ROOT = Path(__file__).resolve().parent.parent
SUBPROTOCOL = "foxglove.websocket.v1"
MESSAGE_DATA = struct.Struct("<BIQ")   # opcode 1, subscription id, timestamp ns; then the payload


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Client:
    """What a Foxglove client does: read serverInfo, subscribe to every channel advertised, keep what
    arrives by topic as (timestamp, decoded JSON)."""

    def __init__(self, ws):
        self.ws, self.channels, self.topic_of, self.got, self.info = ws, {}, {}, {}, None

    async def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                frame = await asyncio.wait_for(self.ws.recv(), left)
            except asyncio.TimeoutError:
                return
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "serverInfo":
                    self.info = op
                elif op["op"] == "advertise":
                    subscriptions = []
                    for channel in op["channels"]:
                        self.channels[channel["topic"]] = channel
                        self.topic_of[channel["id"] + 1000] = channel["topic"]
                        subscriptions.append({"id": channel["id"] + 1000, "channelId": channel["id"]})
                    await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
            else:
                opcode, subscription, stamp = MESSAGE_DATA.unpack_from(frame)
                assert opcode == 1
                self.got.setdefault(self.topic_of[subscription], []).append(
                    (stamp, json.loads(frame[MESSAGE_DATA.size:])))


@pytest.fixture(scope="module")
def fresh_log(tmp_path_factory):
    """A 4 s lockstep run's autopilot log (the SITL's ACTUATOR_OUTPUT_STATUS in it)."""
    folder = tmp_path_factory.mktemp("live")
    subprocess.run([sys.executable, "-m", "taipan", "run", "--duration", "4", "--log-dir", str(folder), "--quiet"],
                   check=True, capture_output=True, timeout=300, cwd=ROOT)
    (log,) = folder.glob("*-autopilot-*.mcap")
    return log


def test_a_client_gets_the_log_as_it_grows_decoded_with_the_vehicle_for_the_3d_panel(fresh_log, tmp_path):
    data = fresh_log.read_bytes()
    with open(fresh_log, "rb") as stream:
        starts = sorted(c.chunk_start_offset for c in make_reader(stream).get_summary().chunk_indexes)
    growing = tmp_path / "growing.mcap"
    growing.write_bytes(data[:starts[0]])     # the header and metadata: as the autopilot starts
    records = list(iter_records(fresh_log))

    async def session(bridge):
        async with websockets.connect(f"ws://127.0.0.1:{bridge.port}", subprotocols=[SUBPROTOCOL]) as ws:
            client = Client(ws)
            await client.pump(0.5)
            for end in starts[1:] + [len(data)]:   # the writer's chunks, one by one
                with open(growing, "ab") as f:
                    f.write(data[growing.stat().st_size:end])
                await client.pump(0.1)   # two of the bridge's polls (POLL_S): it sees the file grow chunk by chunk
            deadline = time.monotonic() + 30       # a loaded machine: until the bridge has read it all
            while bridge.published < len(records) and time.monotonic() < deadline:
                await client.pump(0.2)
            await client.pump(0.5)
            return client

    with LiveBridge(growing, port=0) as bridge:
        client = asyncio.run(session(bridge))
    assert client.info["name"] == "taipan" and bridge.published == len(records)
    topics = {r.topic for r in records}
    assert set(client.channels) == topics | {"/vehicle/tf", "/vehicle/scene"}
    odometry = client.channels["/sim/in/ODOMETRY"]
    assert (odometry["encoding"], odometry["schemaName"], odometry["schemaEncoding"]) == \
        ("json", "mavlink.ODOMETRY", "jsonschema")
    assert "_raw" not in json.loads(odometry["schema"])["properties"]
    assert "z" in json.loads(odometry["schema"])["properties"]
    # Everything after the first chunk (what was advertised before it was written) arrived, decoded,
    # without the raw frame, at the log's times: HIL_SENSOR every 20 ms of the lockstep log's sim clock.
    sensors = [(r.log_time, {k: v for k, v in r.data.items() if k != "_raw"})
               for r in records if r.topic == "/sim/in/HIL_SENSOR"]
    got = client.got["/sim/in/HIL_SENSOR"]
    assert len(got) >= 0.8 * len(sensors) and got == sensors[-len(got):]
    assert all("_raw" not in document for _, document in got)
    assert {b[0] - a[0] for a, b in zip(got, got[1:])} == {20_000_000}
    # The 3D panel: ned -> body at the truth ODOMETRY's position, and the stern planes turned by the
    # SITL's actual angle, both at the same log time.
    truth = {r.log_time: r.data for r in records if r.topic == "/sim/in/ODOMETRY" and r.data["frame_id"] == 1}
    fins = {r.log_time: r.data["actuator"] for r in records if r.topic == "/sim/in/ACTUATOR_OUTPUT_STATUS"}
    poses = [(t, m) for t, m in client.got["/vehicle/tf"] if m["child_frame_id"] == "body"]
    assert len(poses) >= 0.8 * len(truth)
    stamp, pose = poses[-1]
    assert (pose["translation"]["x"], pose["translation"]["z"]) == (truth[stamp]["x"], truth[stamp]["z"])
    assert pose["translation"]["z"] > 0.1          # it dived towards 2 m in 4 s
    assert pose["timestamp"]["sec"] * 10**9 + pose["timestamp"]["nsec"] == stamp
    stamp, update = client.got["/vehicle/scene"][-1]
    vehicle = next(e for e in update["entities"] if e["id"] == "vehicle")
    stern = 2 * math.asin(vehicle["cubes"][0]["pose"]["orientation"]["y"])
    assert stern == pytest.approx(fins[stamp][0], abs=1e-9) and abs(stern) > 0.01
    setpoint = next(e for e in update["entities"] if e["id"] == "setpoint")
    assert setpoint["cubes"][0]["pose"]["position"]["z"] == pytest.approx(2.0)


def test_taipan_up_foxglove_serves_the_run_live_at_the_logs_rates(tmp_path):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    up = subprocess.Popen([sys.executable, "-m", "taipan", "up", "--foxglove", "0", "--gcs-port", str(free_udp_port()),
                           "--log-dir", str(tmp_path)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    try:
        port = None
        deadline = time.monotonic() + 60
        while port is None and time.monotonic() < deadline:
            line = up.stdout.readline()
            assert line, up.stderr.read()
            if match := re.match(r"foxglove: ws://127\.0\.0\.1:(\d+) ", line):
                port = int(match.group(1))

        async def session():
            async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL]) as ws:
                client = Client(ws)
                await client.pump(5.0)
                return client

        client = asyncio.run(session())
    finally:
        up.send_signal(signal.SIGINT)
        up.wait(30)
    assert {"/sim/in/HIL_SENSOR", "/sim/in/ACTUATOR_OUTPUT_STATUS", "/gcs/out/HEARTBEAT",
            "/vehicle/tf", "/vehicle/scene"} <= set(client.channels)
    # Real time: the stamps are the wall clock; 50 frames a second of it, as the log records them.
    stamps = [t for t, _ in client.got["/sim/in/HIL_SENSOR"]]
    assert len(stamps) > 100
    rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9)
    assert rate == pytest.approx(50.0, rel=0.05)
    (log,) = tmp_path.glob("*-autopilot-*.mcap")
    logged = [r.log_time for r in iter_records(log, ["/sim/in/HIL_SENSOR"])]
    assert stamps == logged[logged.index(stamps[0]):][:len(stamps)]
    _, last = client.got["/sim/in/ODOMETRY"][-1]
    assert isinstance(last["vx"], float) and "_raw" not in last
