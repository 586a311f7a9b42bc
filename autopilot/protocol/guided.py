"""MAVProxy's habits on a depth-controlled torpedo: `guided` (MAV_CMD_DO_REPOSITION) and `rc`
(RC_CHANNELS_OVERRIDE), docs/mavlink.md "GUIDED and the sticks". Both act through the core's own state:
the depth and heading setpoints, the mode, the pilot's sticks.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Protocol

from pymavlink.dialects.v20 import common as mavlink

from autopilot.protocol.ardusub import GLOBAL_FRAMES, GUIDED
from autopilot.mission import local_offset

if TYPE_CHECKING:
    from autopilot.estimation.estimators import Estimator


class GuidedHost(Protocol):
    """What a reposition reads and sets of the autopilot (autopilot.core.AutopilotCore is one; not imported:
    the core imports this module): the setpoints, the mode, the home and the estimate."""
    mode: int
    depth_ref: float
    heading_ref: float | None
    home: tuple | None
    estimator: Estimator

    def refusal(self, text: str) -> list: ...

    def _checked_depth(self, depth: float) -> float: ...

    def _set_mode(self, mode: int) -> list: ...

# ArduSub's RC input channels (ArduSub's RCMAP defaults, 1-based): 1 pitch, 2 roll, 3 throttle (heave),
# 4 yaw, 5 forward, 6 lateral. On TAIPAN: heave drives the stern planes (down dives, as MANUAL_CONTROL's
# z), yaw the rudder, forward the propeller. Pitch, roll and lateral have no actuator of their own: the
# one stern-plane pair is heave's, there are no ailerons and no lateral thruster; they are ignored.
HEAVE, YAW, FORWARD = 3, 4, 5
PWM_NEUTRAL, PWM_SPAN = 1500, 400      # ArduSub's 1100..1900 us sticks
RC_UNUSED = (0, 65535)                 # MAVLink: 0 releases the channel, UINT16_MAX leaves it unchanged
CHANGE_MODE = mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE


def rc_to_manual_control(msg, target: int):
    """The RC_CHANNELS_OVERRIDE as ArduSub's MANUAL_CONTROL axes (x forward, z heave 0..1000 with 500
    neutral, r yaw): a channel not given is neutral, as MANUAL_CONTROL's INT16_MAX."""
    def axis(channel: int, full: int) -> int:
        pwm = getattr(msg, f"chan{channel}_raw")
        if pwm in RC_UNUSED:
            return 0
        return max(-full, min(full, round((pwm - PWM_NEUTRAL) * full / PWM_SPAN)))
    return mavlink.MAVLink_manual_control_message(target, axis(FORWARD, 1000), 0, 500 + axis(HEAVE, 500),
                                                  axis(YAW, 1000), 0)


def reposition(core: GuidedHost, msg) -> tuple[int, list]:
    """MAV_CMD_DO_REPOSITION (MAVProxy's `guided [LAT LON] ALT`): depth = -alt; lat = lon = 0 (or NaN in a
    COMMAND_LONG) the depth alone, else the heading is set once to the bearing from the vehicle to that
    point (a torpedo cannot stop there). param2 bit 0 (MAV_DO_REPOSITION_FLAGS_CHANGE_MODE) switches to
    GUIDED; without it the command is for a vehicle already in GUIDED, as ArduCopter takes it."""
    if msg.get_type() == "COMMAND_INT":
        if msg.frame not in GLOBAL_FRAMES:
            return mavlink.MAV_RESULT_DENIED, core.refusal(f"DO_REPOSITION: frame {msg.frame} not supported")
        lat, lon, alt = int(msg.x), int(msg.y), float(msg.z)
    else:
        lat, lon = (round(v * 1e7) if math.isfinite(v) else 0 for v in (msg.param5, msg.param6))
        alt = float(msg.param7)
    change = math.isfinite(msg.param2) and int(msg.param2) & CHANGE_MODE
    if not change and core.mode != GUIDED:
        return mavlink.MAV_RESULT_DENIED, core.refusal("DO_REPOSITION: not in GUIDED (param2 bit 0 switches)")
    if not (-900_000_000 <= lat <= 900_000_000 and -1_800_000_000 <= lon <= 1_800_000_000):
        return mavlink.MAV_RESULT_DENIED, core.refusal("DO_REPOSITION: latitude or longitude out of range")
    try:
        depth = core._checked_depth(-alt)
    except ValueError as exc:
        return mavlink.MAV_RESULT_DENIED, core.refusal(f"DO_REPOSITION: {exc}")
    heading = core.heading_ref
    obs = core.estimator.observation
    if lat or lon:
        if core.home is None or obs is None:
            return mavlink.MAV_RESULT_DENIED, core.refusal("DO_REPOSITION: no position yet for lat/lon")
        north, east = local_offset(core.home, lat, lon)
        heading = math.atan2(east - obs.east, north - obs.north)
    core.depth_ref, core.heading_ref = depth, heading
    return mavlink.MAV_RESULT_ACCEPTED, core._set_mode(GUIDED) if change else []
