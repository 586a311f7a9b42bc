"""Ground-station library: drive a MAVLink vehicle (the TAIPAN autopilot, or any ArduSub-like vehicle).

Everything a person does from MAVProxy or QGroundControl, as calls that either return or raise one of
the errors below, so scripts and the `taipan-gcs` command can tell a lost link from a refusal:

- `LinkTimeout`: nothing (or not the expected answer) arrived in time, after the retries.
- `CommandDenied`: the vehicle answered and refused (`MAV_RESULT_DENIED`/`FAILED`/`TEMPORARILY_REJECTED`,
  or a `PARAM_SET` answered with the old value).
- `Unsupported`: the vehicle answered `MAV_RESULT_UNSUPPORTED`.
- `UnknownParameter`: the link is alive but the vehicle never answers for that parameter name.
- `BadInput`: refused locally before anything was sent (NaN, negative depth, unknown mode name ...).

UDP loses datagrams, so every request that has an answer is retried (commands carry MAVLink's
`confirmation` counter, parameters are re-requested by name or, in a listing, by missing index).
Setpoints have no answer in MAVLink; `set_depth` sends them `repeat` times.
"""
from __future__ import annotations

import math
import time
from typing import Callable, Iterator

from pymavlink.dialects.v20 import common as mavlink

from taipan_link import MavlinkUdpLink
from taipan_link.law_telemetry import law_array_values

# The vocabulary (modes, limits, errors, Telemetry, MissionItem: groundstation.gcs_types), importable
# from here as it always was; parameters and missions are groundstation.param_client and mission_client.
from groundstation.gcs_types import (  # noqa: F401
    ARDUSUB_MODES, MODE_NAMES, VEHICLE_MODES, GCS_SYSTEM_ID, GCS_COMPONENT_ID, MAX_DEPTH_M,
    PARAM_NAME_MAX, DEPTH_ONLY_TYPE_MASK, ARM_FORCE_MAGIC, LINK_ALIVE_S, GcsError, LinkTimeout,
    CommandDenied, Unsupported, UnknownParameter, BadInput, parse_connection, _finite,
    _float32, _param_name, Telemetry, MissionItem)
from groundstation.mission_client import MissionClient
from groundstation.param_client import ParamClient


class GroundStation(ParamClient, MissionClient):
    """A MAVLink ground station on one UDP link, talking to one vehicle."""

    def __init__(self, link: MavlinkUdpLink, clock: Callable[[], float] = time.monotonic):
        self.link = link
        self.clock = clock
        self.telemetry = Telemetry()
        self.target_system: int | None = None
        self.target_component: int = mavlink.MAV_COMP_ID_AUTOPILOT1
        self.params: dict[str, float] = {}
        self._last_seq: dict[int, int] = {}  # component id -> last sequence number
        self._last_gcs_heartbeat = -math.inf
        self.latest: dict[str, object] = {}   # message type -> the last one received
        self._arrivals: dict[str, int] = {}   # message type -> how many received
        self._text_id = 0                     # id of the STATUSTEXT being reassembled

    @classmethod
    def connect(cls, url: str = "udp:127.0.0.1:14550", recorder=None, signing_key: bytes | None = None,
                system_id: int = GCS_SYSTEM_ID) -> "GroundStation":
        """`signing_key`: MAVLink 2 signing (the vehicle's key): every frame sent is signed and only
        frames signed with the key are heard. `system_id`: this GCS's id (the vehicle's SYSID_MYGCS)."""
        bind, remote = parse_connection(url)
        try:
            link = MavlinkUdpLink("gcs", bind, remote=remote, source_system=system_id,
                                  source_component=GCS_COMPONENT_ID, recorder=recorder, signing_key=signing_key)
        except ValueError as exc:
            raise BadInput(str(exc)) from exc
        except OSError as exc:
            raise GcsError(f"cannot open {url}: {exc}") from exc
        return cls(link)

    def close(self) -> None:
        self.link.close()

    def __enter__(self) -> "GroundStation":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- receiving ---------------------------------------------------------------------------------

    def ignore(self, *messages: str | int) -> None:
        """Drop these message types unread from now on (by name or id; none: hear everything again):
        for a stream the vehicle must send, e.g. for its own log, that this station does not need.
        Their sequence numbers go unseen too, so `telemetry.lost` then counts them as lost."""
        self.link.skip_ids = frozenset(self._message_id(m) for m in messages)

    def pump(self, timeout_s: float = 0.0) -> list:
        """Receive what has arrived (waiting up to ``timeout_s``), update `telemetry`, return the messages."""
        self._heartbeat_if_due()
        messages = []
        for msg in self.link.poll(timeout_s):
            if not self._from_vehicle(msg):
                continue
            messages.append(msg)
            self._update(msg)
        return messages

    def _from_vehicle(self, msg) -> bool:
        """Whether ``msg`` is the vehicle's; the first vehicle HEARTBEAT locks onto its system at once, so
        the messages after it in the same batch are heard (and their sequence numbers counted) too."""
        if msg.get_type() == "BAD_DATA":
            return False
        if self.target_system is None:  # lock onto the first vehicle, never onto another ground station
            if not (msg.get_type() == "HEARTBEAT" and msg.type != mavlink.MAV_TYPE_GCS
                    and msg.get_srcSystem() != GCS_SYSTEM_ID):
                return False
            self.target_system, self.target_component = msg.get_srcSystem(), msg.get_srcComponent()
        return msg.get_srcSystem() == self.target_system

    def _update(self, msg) -> None:
        t = self.telemetry
        t.received += 1
        source, seq = msg.get_srcComponent(), msg.get_seq()  # each component numbers its own messages
        if source in self._last_seq:
            t.lost += (seq - self._last_seq[source] - 1) % 256
        self._last_seq[source] = seq
        kind = msg.get_type()
        self.latest[kind] = msg
        self._arrivals[kind] = self._arrivals.get(kind, 0) + 1
        if kind == "HEARTBEAT":
            t.last_heartbeat = self.clock()
            t.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            t.mode = MODE_NAMES.get(msg.custom_mode, f"MODE({msg.custom_mode})")
        elif kind == "ATTITUDE":
            t.roll_rad, t.pitch_rad, t.yaw_rad = msg.roll, msg.pitch, msg.yaw
            t.vehicle_time_s = msg.time_boot_ms / 1000.0
        elif kind == "LOCAL_POSITION_NED":
            t.depth_m = msg.z
            t.vehicle_time_s = msg.time_boot_ms / 1000.0
        elif kind == "GLOBAL_POSITION_INT" and t.depth_m is None:
            t.depth_m = -msg.relative_alt / 1000.0
        elif kind == "SERVO_OUTPUT_RAW":
            t.servo_raw = tuple(getattr(msg, f"servo{i}_raw") for i in range(1, 9))
        elif kind == "NAMED_VALUE_FLOAT":
            t.named[msg.name] = msg.value
        elif kind == "DEBUG_FLOAT_ARRAY":
            t.named.update(law_array_values(msg.name, msg.data))
        elif kind == "STATUSTEXT":
            # MAVLink 2 splits a long text into 50-character chunks sharing a non-zero id.
            if msg.id == 0 or msg.chunk_seq == 0 or msg.id != self._text_id:
                t.statustext = msg.text
            else:
                t.statustext += msg.text
            self._text_id = msg.id
        elif kind == "PARAM_VALUE":
            self.params[msg.param_id] = msg.param_value

    def _heartbeat_if_due(self) -> None:
        """A 1 Hz GCS heartbeat, as MAVProxy sends: it also tells a listening vehicle where we are."""
        now = self.clock()
        if now - self._last_gcs_heartbeat >= 1.0:
            self._last_gcs_heartbeat = now
            self.link.send(mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3))

    def wait_for(self, accept: Callable, timeout_s: float, what: str):
        """Pump until a message for which ``accept(msg)`` is true; `LinkTimeout` naming ``what`` if none."""
        deadline = self.clock() + timeout_s
        while True:
            remaining = deadline - self.clock()
            if remaining <= 0:
                raise LinkTimeout(f"timed out after {timeout_s:g} s waiting for {what}")
            for msg in self.pump(min(remaining, 0.05)):
                if accept(msg):
                    return msg

    def wait_heartbeat(self, timeout_s: float = 5.0):
        """Wait for the vehicle's heartbeat and lock onto its system id.

        A vehicle beats once a second; asking every system for a HEARTBEAT now (MAV_CMD_REQUEST_MESSAGE
        broadcast, target 0) usually gets one at once. A vehicle without the command answers UNSUPPORTED
        and the 1 Hz beat still arrives.
        """
        if self.link.remote is not None:
            self.link.send(mavlink.MAVLink_command_long_message(
                0, 0, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0))
        msg = self.wait_for(lambda m: m.get_type() == "HEARTBEAT", timeout_s, "a vehicle HEARTBEAT")
        if self.target_system is None:
            self.target_system = msg.get_srcSystem()
            self.target_component = msg.get_srcComponent()
        return msg

    def link_alive(self) -> bool:
        age = self.telemetry.heartbeat_age_s(self.clock())
        return age is not None and age < LINK_ALIVE_S

    def _target(self) -> tuple[int, int]:
        if self.target_system is None:
            self.wait_heartbeat()
        assert self.target_system is not None    # wait_heartbeat sets it (or raises)
        return self.target_system, self.target_component

    # --- commands ----------------------------------------------------------------------------------

    def command_long(self, command: int, params=(), timeout_s: float = 1.0, retries: int = 3) -> int:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; returns MAV_RESULT_ACCEPTED or raises."""
        if len(params) > 7:
            raise BadInput("COMMAND_LONG takes at most 7 parameters")
        values = [_finite(f"param{i + 1}", p) for i, p in enumerate(params)] + [0.0] * (7 - len(params))
        system, component = self._target()
        name = mavlink.enums["MAV_CMD"][command].name if command in mavlink.enums["MAV_CMD"] else str(command)
        for confirmation in range(retries + 1):
            self.telemetry.statustext = None   # the vehicle says why it refuses in a STATUSTEXT before its ACK
            self.link.send(mavlink.MAVLink_command_long_message(
                system, component, command, confirmation, *values))
            try:
                ack = self._wait_ack(command, timeout_s, name)
            except LinkTimeout:
                continue
            return self._check_result(name, ack.result, self.telemetry.statustext)
        raise LinkTimeout(f"{name}: no COMMAND_ACK after {retries + 1} tries of {timeout_s:g} s")

    def _wait_ack(self, command: int, timeout_s: float, name: str):
        # IN_PROGRESS acks restart nothing: keep waiting for the final answer within the same window.
        return self.wait_for(
            lambda m: m.get_type() == "COMMAND_ACK" and m.command == command
            and m.result != mavlink.MAV_RESULT_IN_PROGRESS, timeout_s, f"COMMAND_ACK for {name}")

    @staticmethod
    def _check_result(name: str, result: int, why: str | None = None) -> int:
        if result == mavlink.MAV_RESULT_ACCEPTED:
            return result
        result_name = mavlink.enums["MAV_RESULT"][result].name if result in mavlink.enums["MAV_RESULT"] \
            else str(result)
        because = f" ({why})" if why else ""
        if result == mavlink.MAV_RESULT_UNSUPPORTED:
            raise Unsupported(f"{name}: vehicle answered {result_name}{because}")
        raise CommandDenied(f"{name}: vehicle answered {result_name}{because}")

    def arm(self, force: bool = False) -> None:
        self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, ARM_FORCE_MAGIC if force else 0))
        self.telemetry.armed = True

    def disarm(self, force: bool = False) -> None:
        self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0, ARM_FORCE_MAGIC if force else 0))
        self.telemetry.armed = False

    def set_mode(self, name: str) -> None:
        """Switch to an ArduSub mode by name (``ALT_HOLD`` is depth hold)."""
        key = str(name).upper()
        if key not in ARDUSUB_MODES:
            raise BadInput(f"unknown mode {name!r}; ArduSub modes: {', '.join(ARDUSUB_MODES)}")
        self.command_long(mavlink.MAV_CMD_DO_SET_MODE,
                          (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ARDUSUB_MODES[key]))
        self.telemetry.mode = key

    def set_message_interval(self, message: str | int, rate_hz: float) -> None:
        """Ask for a telemetry message at ``rate_hz`` (0 stops it), by name or id."""
        msg_id = self._message_id(message)
        rate_hz = _finite("rate", rate_hz)
        if rate_hz < 0:
            raise BadInput(f"rate must be >= 0 Hz, got {rate_hz}")
        interval_us = -1 if rate_hz == 0 else 1e6 / rate_hz  # -1: disable (MAV_CMD_SET_MESSAGE_INTERVAL)
        self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us))

    def request_message(self, message: str | int, timeout_s: float = 1.0):
        """MAV_CMD_REQUEST_MESSAGE; returns the message (which may arrive before or after the ack)."""
        msg_id = self._message_id(message)
        name = mavlink.mavlink_map[msg_id].msgname
        before = self._arrivals.get(name, 0)
        self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, (msg_id,))
        if self._arrivals.get(name, 0) == before:
            self.wait_for(lambda m: m.get_type() == name, timeout_s, f"message {name}")
        return self.latest[name]

    @staticmethod
    def _message_id(message: str | int) -> int:
        if isinstance(message, int):
            if message not in mavlink.mavlink_map:
                raise BadInput(f"unknown MAVLink message id {message}")
            return message
        for msg_id, cls in mavlink.mavlink_map.items():
            if cls.msgname == str(message).upper():
                return msg_id
        raise BadInput(f"unknown MAVLink message {message!r}")

    # --- setpoints ---------------------------------------------------------------------------------

    def set_depth(self, depth_m: float, frame: str = "local", repeat: int = 3, confirm: bool = True) -> None:
        """Depth setpoint (m, positive down): LOCAL_NED z = depth, or GLOBAL_INT alt = -depth (ArduSub).

        MAVLink has no acknowledgement for setpoints, so the message is sent ``repeat`` times against
        loss (it is idempotent), and with ``confirm`` the active setpoint is read back with
        MAV_CMD_REQUEST_MESSAGE(POSITION_TARGET_LOCAL_NED): a different value means the vehicle refused it.
        """
        depth_m = _finite("depth", depth_m)
        if not 0.0 <= depth_m <= MAX_DEPTH_M:
            raise BadInput(f"depth {depth_m} m outside 0..{MAX_DEPTH_M:g} m (positive down)")
        system, component = self._target()
        if frame == "local":
            msg = mavlink.MAVLink_set_position_target_local_ned_message(
                0, system, component, mavlink.MAV_FRAME_LOCAL_NED, DEPTH_ONLY_TYPE_MASK,
                0, 0, depth_m, 0, 0, 0, 0, 0, 0, 0, 0)
        elif frame == "global":
            msg = mavlink.MAVLink_set_position_target_global_int_message(
                0, system, component, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, DEPTH_ONLY_TYPE_MASK,
                0, 0, -depth_m, 0, 0, 0, 0, 0, 0, 0, 0)
        else:
            raise BadInput(f"frame {frame!r}: 'local' or 'global'")
        before = self._arrivals.get("STATUSTEXT", 0)
        for _ in range(max(1, repeat)):
            self.link.send(msg)
        if not confirm:
            return
        target = self.request_message("POSITION_TARGET_LOCAL_NED")
        if target.z != _float32(depth_m):
            reason = self.telemetry.statustext if self._arrivals.get("STATUSTEXT", 0) > before else None
            raise CommandDenied(f"depth {depth_m:g} m: vehicle holds {target.z:g} m"
                                + (f" ({reason})" if reason else ""))

    # --- telemetry ---------------------------------------------------------------------------------

    def stream(self, rates_hz: dict[str, float] | None = None, duration_s: float | None = None,
               period_s: float = 0.1) -> Iterator[Telemetry]:
        """Request ``rates_hz`` (message name -> Hz), then yield `telemetry` every ``period_s``."""
        for message, rate in (rates_hz or {}).items():
            self.set_message_interval(message, rate)
        end = math.inf if duration_s is None else self.clock() + duration_s
        while self.clock() < end:
            next_tick = self.clock() + period_s
            while (remaining := next_tick - self.clock()) > 0:
                self.pump(remaining)
            yield self.telemetry
