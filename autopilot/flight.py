"""The control step's decisions besides the depth law, a part of `autopilot.core.AutopilotCore`: AUTO's
target from the mission, MANUAL's sticks, the estimator's speed prior, and the failsafes (what they
decide, autopilot.failsafe; what the sensor estimator's health says, autopilot.estimation.sensor_health),
applied to the core's state. Split from the core by job; it reads and sets the core's attributes (`self` is
the core).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable

from pymavlink.dialects.v20 import common as mavlink

from autopilot import failsafe
from autopilot.protocol.ardusub import ALT_HOLD, AUTO, DEPTH_MODES, MANUAL, MODE_NAMES, SURFACE
from autopilot.laws.depth_hold import DepthHoldOutput as Command, Setpoint
from autopilot.protocol.gcs import GCS
from autopilot.estimation.observation import USEC

if TYPE_CHECKING:
    from autopilot.estimation.estimators import Estimator
    from autopilot.parameters.params import ParamTable
    from autopilot.protocol.mission_protocol import MissionProtocol

NEUTRAL = Command()   # fins centred, propeller stopped
PILOT_TIMEOUT_US = USEC  # real time: pilot input older than this is no input (ArduSub's failsafe: 1-3 s)


class Flight:
    # The core's members this part reads and sets (autopilot.core.AutopilotCore makes them): declared, not
    # made, so that they are typed here.
    mission: MissionProtocol
    params: ParamTable
    estimator: Estimator
    failsafes: failsafe.Failsafes
    mode: int
    armed: bool
    depth_ref: float
    heading_ref: float | None
    clock_us: int
    wall_us: int | None
    last_gcs_heartbeat_us: int | None
    home: tuple | None
    pilot: tuple | None
    lockstep: bool
    text: Callable[[int, str], list]
    command_arm: Callable[..., list]
    _set_mode: Callable[[int], list]

    def _auto_setpoint(self, obs) -> tuple[Setpoint, list]:
        """AUTO: the mission's target this step (autopilot.mission), and what it says: items reached,
        the item now flown, the end of the mission (ALT_HOLD at the last depth, as ArduSub falls back to
        when it cannot loiter: a torpedo cannot hover)."""
        nav = self.mission.navigator
        heading = obs.yaw if self.heading_ref is None else self.heading_ref   # (the step has set it: the yaw)
        if nav.target is None:
            nav.start(nav.current, self.depth_ref, heading)
        progress = nav.step(self.clock_us, obs.north, obs.east, obs.depth, obs.vel_ned[2], self.home)
        target = nav.target
        assert target is not None       # step keeps the target that start gave
        out = [(GCS, self.mission.reached_message(seq)) for seq in progress.reached]
        depth_max = self.params.get("DEPTH_MAX")
        if target.depth > depth_max:
            # DEPTH_MAX lowered after the upload checked the item: the envelope wins, AUTO ends.
            self.depth_ref = min(self.depth_ref, depth_max)
            nav.target, self.mode = None, ALT_HOLD
            self._speed_prior(None)
            out += self.text(mavlink.MAV_SEVERITY_WARNING, f"AUTO: item {nav.current} depth {target.depth:g} m > "
                             f"DEPTH_MAX: ALT_HOLD")
            return Setpoint(self.depth_ref, heading), out
        self.depth_ref, self.heading_ref = target.depth, target.heading
        self._speed_prior(target.speed)
        for note in progress.notes:
            out += self.text(mavlink.MAV_SEVERITY_INFO, note)
        if progress.current_changed:
            out.append((GCS, self.mission.current_message()))
        if progress.finished:
            # Not _set_mode: the same law goes on to the same depth, so its state (integrators, the
            # reference model) is kept and the hand-over makes no transient.
            nav.target, self.mode = None, ALT_HOLD
            self._speed_prior(None)
            out += self.text(mavlink.MAV_SEVERITY_INFO, f"mode {MODE_NAMES[ALT_HOLD]}")
        return Setpoint(target.depth, target.heading, target.speed), out

    def _speed_prior(self, speed: float | None) -> None:
        """The sensor estimator's forward-speed prior (used without a DVL) follows the speed held: AUTO's
        DO_CHANGE_SPEED, else SPD_CRUISE."""
        self.estimator.cruise_speed = float(self.params.get("SPD_CRUISE") if speed is None else speed)

    def _failsafe_step(self, obs) -> list:
        """Run the failsafes (autopilot.failsafe) on this step's estimate and apply what they decide."""
        actions = self.failsafes.check(
            self.params, armed=self.armed, surfacing=self.mode == SURFACE,
            depth=None if obs is None else obs.depth, pitch=None if obs is None else obs.pitch,
            depth_ref=self.depth_ref, wall_us=self.wall_us, last_gcs_us=self.last_gcs_heartbeat_us)
        out: list = []
        for action in actions:
            out += self.text(action.severity, action.text)
            if action.kind == failsafe.SETPOINT:
                self.depth_ref = action.depth
            elif action.kind == failsafe.HOLD:
                self.depth_ref = action.depth
                out += self._set_mode(ALT_HOLD)
            elif action.kind == failsafe.SURFACE:
                out += self._set_mode(SURFACE)
            elif action.kind == failsafe.DISARM:
                out += self.command_arm((0.0,))[1]
        return out

    def _sensor_failsafe(self) -> list:
        """The sensor estimator's health (autopilot.estimation.sensor_health): its texts, and the sensor
        failsafe (FS_SENSOR_ENABLE) as ArduSub's: a depth sensor lost in a mode that holds depth -> MANUAL,
        which with no pilot input is fins neutral and the propeller off, and the vehicle, trimmed light,
        rises."""
        health = self.estimator.health
        if health is None:
            return []
        out: list = []
        for severity, text in health.texts:
            out += self.text(severity, text)
        health.texts.clear()
        why = health.failsafe(int(self.params.get("FS_SENSOR_ENABLE")), self.armed,
                              self.mode in DEPTH_MODES or self.mode == AUTO)
        if why is not None:
            out += self.text(mavlink.MAV_SEVERITY_CRITICAL, why)
            self.pilot = None
            out += self._set_mode(MANUAL)
        return out

    def _pilot_command(self) -> Command:
        """MANUAL: the pilot's sticks (MANUAL_CONTROL, ArduSub's axes) straight to the actuators. Real
        time: no input for PILOT_TIMEOUT_US means neutral and stopped. Lockstep holds the last input, as
        simulation time may run many times faster than the pilot's messages come."""
        if self.pilot is None:
            return NEUTRAL
        x, z, r, at = self.pilot
        if not self.lockstep and self.clock_us - at > PILOT_TIMEOUT_US:
            return NEUTRAL
        fin_max = math.radians(self.params.get("FIN_MAX_DEG"))
        # z < 500 is "down": stern planes down (delta_s > 0 dives); r > 0 is "yaw right": nose to
        # starboard, which is delta_r < 0 on this vehicle (delta_r > 0 turns the nose to port).
        return Command(delta_s=(500 - z) / 500 * fin_max, delta_r=-r / 1000 * fin_max,
                       rpm=x / 1000 * self.params.get("RPM_MAX"))
