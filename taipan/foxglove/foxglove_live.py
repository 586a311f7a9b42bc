"""`taipan up --foxglove [PORT]`: the run live in Foxglove, over Foxglove's WebSocket protocol
(foxglove.websocket.v1, served by Foxglove's `foxglove-websocket` package: the `foxglove` extra).

What is served is the autopilot's log as it is written (`taipan_link.reading.log_tail`): every topic of the
log with its schema, each message as its decoded JSON document without `_raw` (no raw frame leaves the
machine's log, signed or not), stamped with its log time; and the vehicle for the 3D panel
(`taipan.foxglove.foxglove_scene`: `/vehicle/tf`, `/vehicle/scene`). The log is what the processes recorded,
so the live view and a later "Open local file" of the same log show the same topics, and the bridge
runs in the launcher, not in the control loops. The writer hands a chunk to the file every 0.5 s
(docs/recording.md), so the view is that much behind the vehicle. Loopback unless `--foxglove-host`.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import socket
import sys
import threading
from pathlib import Path

from taipan.launch.processes import LaunchError
from taipan_sitl.files.vehicle import DEFAULT_VEHICLE, load_vehicle
from taipan_link.recording import layout
from taipan_link.cli_args import int_in
from taipan_link.reading.log_tail import LogTail

DEFAULT_PORT = 8765   # Foxglove's default for a WebSocket connection
POLL_S = 0.05
# The documents the scene is built from, by topic (the autopilot's log): the truth and the fins as the
# SITL sent them, the held setpoint as the autopilot reports it.
SCENE_INPUTS = {"/sim/in/ODOMETRY": "ODOMETRY", "/sim/in/ACTUATOR_OUTPUT_STATUS": "ACTUATOR_OUTPUT_STATUS",
                "/gcs/out/DEBUG_FLOAT_ARRAY": "DEBUG_FLOAT_ARRAY",
                "/gcs/out/POSITION_TARGET_LOCAL_NED": "POSITION_TARGET_LOCAL_NED"}
_RAW_CUT = b", " + layout.RAW_OPENING.encode()   # where `_raw`, always last, starts in a document


class _FoxgloveOption(argparse.Action):
    """--foxglove [PORT]: the port, with the extra's presence checked at parsing, so that a missing
    package is one line and exit 2 before anything starts."""

    def __call__(self, parser, namespace, values, option_string=None):
        try:
            import foxglove_websocket  # noqa: F401
        except ImportError:
            parser.error("--foxglove needs the foxglove-websocket package: pip install 'taipan-sitl[foxglove]'")
        setattr(namespace, self.dest, DEFAULT_PORT if values is None else values)


def add_options(parser) -> None:
    parser.add_argument("--foxglove", nargs="?", default=None, type=int_in(0, 65535), action=_FoxgloveOption,
                        metavar="PORT", help=f"serve the run live to Foxglove (Open connection, Foxglove "
                        f"WebSocket, ws://127.0.0.1:PORT; default PORT {DEFAULT_PORT}, 0 a free one): the autopilot "
                        "log's topics, decoded, and the vehicle in 3D (pip install 'taipan-sitl[foxglove]')")
    parser.add_argument("--foxglove-host", default="127.0.0.1", metavar="HOST",
                        help="the address --foxglove listens on (default 127.0.0.1: this machine only)")


def serve(args, log_path) -> "LiveBridge | None":
    """`taipan up`'s bridge on the autopilot's log, started (None without --foxglove); the vehicle drawn
    with its file's [geometry]. Says where to connect; LaunchError when it cannot listen."""
    if args.foxglove is None:
        return None
    from taipan.foxglove.foxglove_scene import Hull

    geometry = load_vehicle(args.vehicle or DEFAULT_VEHICLE).geometry
    hull = Hull(*(geometry.get(k, d) for k, d in zip(("length", "diameter", "fin_span"), Hull())))
    try:
        bridge = LiveBridge(log_path, args.foxglove_host, args.foxglove, hull=hull).start()
    except OSError as exc:   # the port taken, an address not of this machine
        raise LaunchError(f"--foxglove {args.foxglove_host}:{args.foxglove}: {exc.strerror or exc}") from None
    print(f"foxglove: ws://{args.foxglove_host}:{bridge.port} (Open connection, Foxglove WebSocket; "
          "layouts in foxglove/)", flush=True)
    return bridge


def stop(bridge: "LiveBridge | None") -> None:
    if bridge is not None:
        bridge.stop()


def without_raw(document: bytes) -> bytes:
    """A recorded JSON document without its `_raw` key (always last: taipan_link.recording.layout)."""
    at = document.rfind(_RAW_CUT)
    return document if at < 0 else document[:at] + b"}"


def schema_without_raw(data: bytes) -> str:
    schema = json.loads(data)
    schema.get("properties", {}).pop(layout.RAW_KEY, None)
    if layout.RAW_KEY in schema.get("required", ()):
        schema["required"] = [k for k in schema["required"] if k != layout.RAW_KEY]
    return json.dumps(schema)


class LiveBridge:
    """A Foxglove WebSocket server fed from a log being written. The socket is bound at construction
    (OSError if it cannot be: nothing started); `start()` serves and follows the log in a thread of its
    own, `stop()` ends both; `port` is the port bound (0 asks for a free one). `published` counts the
    log's messages handed to the server, `stopped` says why following ended early."""

    def __init__(self, log_path: Path | str, host: str = "127.0.0.1", port: int = DEFAULT_PORT, hull=None):
        from taipan.foxglove.foxglove_scene import Hull, SceneState

        self.log_path = Path(log_path)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._socket = socket.socket(family, socket.SOCK_STREAM)
        try:
            self._socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._socket.bind((host, port))
            self._socket.listen()
        except OSError:
            self._socket.close()
            raise
        self.port = self._socket.getsockname()[1]
        self._scene = SceneState(hull or Hull())
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="foxglove-live", daemon=True)
        self.published = 0
        self.stopped: str | None = None

    def start(self) -> "LiveBridge":
        self._thread.start()
        self._ready.wait(10)
        return self

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10)
        self._socket.close()

    def __enter__(self) -> "LiveBridge":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _run(self) -> None:
        asyncio.run(self._serve())

    async def _serve(self) -> None:
        # The package, and the event loop it needs, only here: every other command runs without it.
        from foxglove_websocket.server import FoxgloveServer

        from taipan.foxglove.foxglove_scene import SCHEMAS

        self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
        quiet = logging.getLogger("taipan.foxglove")   # the package logs every connection at INFO
        quiet.setLevel(logging.WARNING)
        async with FoxgloveServer(None, None, "taipan", logger=quiet,
                                  server_kwargs={"compression": None, "sock": self._socket}) as server:
            await server.wait_opened()
            scene_channels = {topic: await server.add_channel(
                {"topic": topic, "encoding": "json", "schemaName": name, "schema": schema,
                 "schemaEncoding": "jsonschema"}) for topic, (name, schema) in SCHEMAS.items()}
            self._ready.set()
            while not self.log_path.exists():   # the autopilot creates it as it starts
                if await self._wait():
                    return
            channels: dict[int, int] = {}   # the log's channel id -> the server's
            with LogTail(self.log_path) as tail:
                while True:
                    for message in tail.poll():
                        await self._publish(server, tail, channels, scene_channels, message)
                    if tail.stopped or tail.finished:
                        self.stopped = tail.stopped or "the log is closed"
                        if tail.stopped:   # a damaged record: said once, the server stays up
                            print(f"taipan up: --foxglove stopped following {self.log_path}: {tail.stopped}",
                                  file=sys.stderr, flush=True)
                        await self._stop.wait()
                        return
                    if await self._wait():
                        return

    async def _wait(self) -> bool:
        """Sleep one poll period; True when asked to stop."""
        assert self._stop is not None     # _serve made it first
        try:
            await asyncio.wait_for(self._stop.wait(), POLL_S)
        except asyncio.TimeoutError:
            return False
        return True

    async def _publish(self, server, tail: LogTail, channels: dict, scene_channels: dict, message) -> None:
        """One message of the log on its topic's channel, and the scene's messages it calls for."""
        channel = channels.get(message.channel.id)
        if channel is None:
            schema = tail.schemas[message.channel.schema_id]
            channel = channels[message.channel.id] = await server.add_channel(
                {"topic": message.channel.topic, "encoding": message.channel.message_encoding,
                 "schemaName": schema.name, "schema": schema_without_raw(schema.data),
                 "schemaEncoding": schema.encoding})
        await server.send_message(channel, message.log_time, without_raw(message.data))
        self.published += 1
        name = SCENE_INPUTS.get(message.channel.topic)
        if name is not None:
            for topic, out in self._scene.update(name, json.loads(message.data), message.log_time):
                await server.send_message(scene_channels[topic], message.log_time, json.dumps(out).encode())
