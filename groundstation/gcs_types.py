"""What the ground-station library speaks: the vehicle's mode names and limits, the errors its calls
raise (groundstation.client's docstring says when each), the telemetry it keeps and a mission item."""
from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

from pymavlink.dialects.v20 import common as mavlink

if TYPE_CHECKING:
    from taipan_link import MavlinkUdpLink

# ArduSub's flight-mode numbers (ArduSub/mode.h), the `custom_mode` of HEARTBEAT and MAV_CMD_DO_SET_MODE,
# so MAVProxy and QGroundControl show the same names (docs/mavlink.md, "Modes").
ARDUSUB_MODES = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "CIRCLE": 7, "SURFACE": 9,
    "POSHOLD": 16, "MANUAL": 19, "MOTOR_DETECT": 20, "SURFTRAK": 21,
}
MODE_NAMES = {number: name for name, number in ARDUSUB_MODES.items()}
# The modes this vehicle has (autopilot.core MODE_NAMES; the ground station does not import the
# autopilot): `taipan-gcs mode` offers these only. The other ArduSub modes it refuses, with the reason.
VEHICLE_MODES = ("MANUAL", "STABILIZE", "ALT_HOLD", "AUTO", "GUIDED", "SURFACE")

# MAVProxy's and QGroundControl's customary GCS identity.
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER  # 190

# Bound on a depth setpoint: TAIPAN is a very-shallow-water AUV (paper ref. [12]); anything deeper than
# this is a typo, refused before it reaches the vehicle (setpoints have no acknowledgement to refuse them).
MAX_DEPTH_M = 100.0
PARAM_NAME_MAX = 16  # MAVLink's char[16] param_id

# Only z is honoured: ignore x, y, velocities, accelerations, yaw and yaw rate (POSITION_TARGET_TYPEMASK).
DEPTH_ONLY_TYPE_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)

ARM_FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that overrides pre-arm checks (ArduPilot, PX4)
LINK_ALIVE_S = 3.0       # a heartbeat younger than this means the link is up (heartbeats are 1 Hz)


class GcsError(Exception):
    """Base of every ground-station failure."""


class LinkTimeout(GcsError):
    """No answer in time (after retries)."""


class CommandDenied(GcsError):
    """The vehicle answered and refused."""


class Unsupported(GcsError):
    """The vehicle does not implement the command."""


class UnknownParameter(GcsError):
    """The link is up, but the vehicle has no parameter of that name."""


class BadInput(GcsError, ValueError):
    """Refused locally, nothing sent."""


def parse_connection(url: str) -> tuple[tuple[str, int] | None, tuple[str, int] | None]:
    """MAVProxy-style connection string -> (bind address or None, fixed remote or None).

    ``udp:HOST:PORT`` / ``udpin:HOST:PORT`` listen on HOST:PORT and answer whoever talks (the vehicle
    sends its telemetry there: ``udp:127.0.0.1:14550``); ``udpout:HOST:PORT`` sends to a vehicle that
    listens on HOST:PORT, from an ephemeral local port.
    """
    scheme, _, rest = url.partition(":")
    host, _, port_text = rest.rpartition(":")
    if scheme not in ("udp", "udpin", "udpout") or not host or not port_text.isdigit():
        raise BadInput(f"connection {url!r}: expected udp:HOST:PORT, udpin:HOST:PORT or udpout:HOST:PORT")
    port = int(port_text)
    if not (0 if scheme != "udpout" else 1) <= port < 65536:  # listening on port 0 takes a free one
        raise BadInput(f"connection {url!r}: port {port} out of range")
    if scheme == "udpout":
        return None, (host, port)  # the link binds an ephemeral port on the interface reaching host
    return (host, port), None


def _finite(name: str, value: float) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise BadInput(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(value):
        raise BadInput(f"{name} must be finite, got {value}")
    return value


def _float32(value: float) -> float:
    """The value as it survives a float32 MAVLink field."""
    return struct.unpack("<f", struct.pack("<f", value))[0]


def _param_name(name: str) -> str:
    if not isinstance(name, str) or not name or len(name) > PARAM_NAME_MAX or not name.isascii():
        raise BadInput(f"parameter name {name!r}: 1 to {PARAM_NAME_MAX} ASCII characters")
    return name


@dataclass
class Telemetry:
    """The latest known vehicle state, updated from whatever telemetry arrives."""
    mode: str | None = None
    armed: bool | None = None
    depth_m: float | None = None
    roll_rad: float | None = None
    pitch_rad: float | None = None
    yaw_rad: float | None = None
    vehicle_time_s: float | None = None  # the vehicle's time_boot_ms: simulation time under SITL
    servo_raw: tuple[int, ...] = ()      # SERVO_OUTPUT_RAW servo1..8 (fins, propeller) in microseconds
    named: dict[str, float] = field(default_factory=dict)  # the law's values (sigma, u, ...), either message
    last_heartbeat: float | None = None  # local monotonic time
    received: int = 0                    # messages from the vehicle
    lost: int = 0                        # messages missing from the vehicle's sequence numbers, per component
    statustext: str | None = None

    def heartbeat_age_s(self, now: float | None = None) -> float | None:
        if self.last_heartbeat is None:
            return None
        return (time.monotonic() if now is None else now) - self.last_heartbeat


@dataclass(frozen=True)
class MissionItem:
    """One item as MISSION_ITEM_INT carries it: x, y in degE7 for a command with a position."""
    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    current: int = 0
    autocontinue: int = 1


class StationPart:
    """A part of `groundstation.client.GroundStation` (ParamClient, MissionClient): the station's members
    every part uses, declared, not made (groundstation.client makes them), so that they are typed in each."""
    link: MavlinkUdpLink
    clock: Callable[[], float]
    telemetry: Telemetry
    _arrivals: dict[str, int]
    wait_for: Callable[..., object]
    _target: Callable[[], tuple[int, int]]
