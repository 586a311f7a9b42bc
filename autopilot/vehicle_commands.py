"""What a ground station commands, a part of `autopilot.core.AutopilotCore`: modes (SET_MODE,
MAV_CMD_DO_SET_MODE), arming, depth and heading setpoints, the pilot's MANUAL_CONTROL. Each handler
checks its input, refuses what does not fit with a STATUSTEXT (the core's `refusal`) and changes the
core's state; `autopilot.protocol.gcs` dispatches to them. Split from the core by job (`self` is the core).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable

from pymavlink.dialects.v20 import common as mavlink

from autopilot.protocol.ardusub import AUTO, GLOBAL_FRAMES, LOCAL_FRAMES, MODE_NAMES
from autopilot.protocol.gcs import SIM

if TYPE_CHECKING:
    from autopilot.estimation.estimators import Estimator
    from autopilot.laws.depth_hold import DepthHold
    from autopilot.parameters.params import ParamTable
    from autopilot.protocol.mission_protocol import MissionProtocol

AXIS_UNUSED = 32767      # MANUAL_CONTROL: INT16_MAX = axis not provided


def _mode_refusal(base_mode: float, custom_mode: float) -> str | None:
    """Why a mode request (SET_MODE or DO_SET_MODE) is refused; None if it is not."""
    if not math.isfinite(base_mode) or not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return "mode refused: no custom-mode flag in base_mode"
    if custom_mode not in MODE_NAMES:
        return f"mode {custom_mode:g} refused: not one of " + " ".join(MODE_NAMES[m] for m in sorted(MODE_NAMES))
    return None


class VehicleCommands:
    # The core's members this part reads and sets (autopilot.core.AutopilotCore makes them): declared, not
    # made, so that they are typed here.
    mission: MissionProtocol
    params: ParamTable
    estimator: Estimator
    system_id: int
    lockstep: bool
    start_when_armed: bool
    sim_started: bool
    mode: int
    armed: bool
    depth_ref: float
    heading_ref: float | None
    clock_us: int
    pilot: tuple | None
    _frames_lost: bool
    _frames_paused: bool
    _hold: DepthHold
    text: Callable[[int, str], list]
    refusal: Callable[[str], list]
    _heartbeat: Callable[[], object]
    _speed_prior: Callable[[float | None], None]

    def on_manual_control(self, msg):
        if msg.target not in (0, self.system_id):
            return []
        # INT16_MAX marks an axis the sender does not provide (MAVLink): neutral for it.
        x = 0 if msg.x == AXIS_UNUSED else msg.x
        z = 500 if msg.z == AXIS_UNUSED else msg.z
        r = 0 if msg.r == AXIS_UNUSED else msg.r
        if not (-1000 <= x <= 1000 and 0 <= z <= 1000 and -1000 <= r <= 1000):
            return self.refusal(f"manual control out of range: x {x} z {z} r {r}")
        self.pilot = (x, z, r, self.clock_us)
        return []

    # ------------------------------------------------------------------ modes
    def on_set_mode(self, msg):
        why = _mode_refusal(msg.base_mode, msg.custom_mode)
        if why:
            return self.refusal(why)
        if msg.custom_mode == AUTO and not self.mission.flyable:
            return self._no_mission()
        return self._set_mode(msg.custom_mode)

    def _no_mission(self) -> list:
        # ArduSub's ModeAuto::init refuses a mission of home alone.
        return self.refusal("mode AUTO refused: no mission")

    def command_set_mode(self, p):
        """MAV_CMD_DO_SET_MODE: p = (base mode, custom mode, ...)."""
        why = _mode_refusal(p[0], p[1])
        if why:
            return mavlink.MAV_RESULT_DENIED, self.refusal(why)
        if p[1] == AUTO and not self.mission.flyable:
            return mavlink.MAV_RESULT_DENIED, self._no_mission()
        return mavlink.MAV_RESULT_ACCEPTED, self._set_mode(int(p[1]))

    def _set_mode(self, mode: int) -> list:
        if mode == self.mode:
            return []
        if self.mode == AUTO:
            self.mission.navigator.target = None   # left AUTO: entered again, it starts from the current item
            self._speed_prior(None)
        self.mode = mode
        self._hold.reset()  # a mode entry must not reuse a switching term integrated for another law
        return self.text(mavlink.MAV_SEVERITY_INFO, f"mode {MODE_NAMES[mode]}")

    # ------------------------------------------------------------------ arming
    def command_arm(self, p):
        """MAV_CMD_COMPONENT_ARM_DISARM: p[0] = 1 arms, 0 disarms."""
        if p[0] not in (0.0, 1.0):
            return mavlink.MAV_RESULT_DENIED, self.refusal(f"arming refused: param1 {p[0]:g} is not 1 (arm) or 0")
        arm = p[0] == 1.0
        out: list = []
        if arm != self.armed:
            self.armed = arm
            self._hold.reset()
            obs = self.estimator.observation
            if arm:
                self.heading_ref = obs.yaw if obs is not None else None
            out = self.text(mavlink.MAV_SEVERITY_INFO, "armed" if arm else "disarmed")
            if arm and (self.start_when_armed and not self.sim_started or self.lockstep and self.sim_started):
                # The SITL starts on hearing us, or resumes (taipan-sitl --pause-disarmed holds a
                # lockstep simulation while the answers say disarmed).
                out.append((SIM, self._heartbeat()))
        return mavlink.MAV_RESULT_ACCEPTED, out

    def prearm_ok(self) -> bool:
        """The pre-arm check (SYS_STATUS's MAV_SYS_STATUS_PREARM_CHECK): the SITL's frames flow, or,
        with --start-when-armed before the first one, the simulation starts on arming."""
        if self.sim_started:
            # A paused lockstep SITL (taipan-sitl --pause-disarmed) resumes on arming: armable.
            return not self._frames_lost or self._frames_paused
        return self.start_when_armed

    # ------------------------------------------------------------------ setpoints
    def on_set_position_target_local_ned(self, msg):
        if msg.coordinate_frame not in LOCAL_FRAMES:
            return self._reject_setpoint(f"frame {msg.coordinate_frame} not supported")
        return self._setpoint(msg.type_mask, msg.z, msg.yaw)

    def on_set_position_target_global_int(self, msg):
        if msg.coordinate_frame not in GLOBAL_FRAMES:
            return self._reject_setpoint(f"frame {msg.coordinate_frame} not supported")
        return self._setpoint(msg.type_mask, -msg.alt, msg.yaw)

    def _setpoint(self, type_mask: int, depth: float, yaw: float) -> list:
        use_depth = not type_mask & mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
        use_yaw = not type_mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
        try:
            new_depth = self._checked_depth(depth) if use_depth else self.depth_ref
        except ValueError as exc:
            return self._reject_setpoint(str(exc))
        if use_yaw and not math.isfinite(yaw):
            return self._reject_setpoint(f"yaw {yaw} is not finite")
        self.depth_ref = new_depth
        if use_yaw:
            self.heading_ref = math.remainder(yaw, 2.0 * math.pi)
        return []

    def _checked_depth(self, depth: float) -> float:
        depth = float(depth)
        if not math.isfinite(depth):
            raise ValueError(f"depth {depth} is not finite")
        # Short texts: "setpoint rejected: " + this fits one 50-character STATUSTEXT.
        if depth < 0.0:
            raise ValueError(f"depth {depth:g} m < 0")
        if depth > self.params.get("DEPTH_MAX"):
            raise ValueError(f"depth {depth:g} m > DEPTH_MAX {self.params.get('DEPTH_MAX'):g}")
        return depth

    def _reject_setpoint(self, why: str) -> list:
        return self.refusal(f"setpoint rejected: {why}")
