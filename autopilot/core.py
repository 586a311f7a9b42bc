"""The autopilot without sockets: modes, arming, setpoints and the control tick, over the sim link.

Everything that changes the autopilot's behaviour arrives through ``handle_message(link, msg)`` (or, in
real time, the scheduler's ``tick(now_usec)``) and everything it says comes back as a list of
``(link, message)`` pairs, so the process around it only moves bytes, and a replay can feed recorded
messages into the same object and compare what comes out. The behaviour is specified in docs/mavlink.md.
The ground-station protocol (parameters, commands, MAVFTP, STATUSTEXT) is ``autopilot.protocol.gcs``; the
telemetry streams and their messages are ``autopilot.protocol.telemetry``. The class is in three parts by job:
here the sim link, the control tick and the state; ``autopilot.flight`` what each mode flies and the
failsafes decide; ``autopilot.vehicle_commands`` what a GCS commands (modes, arming, setpoints, sticks).
The estimator takes samples (``autopilot.estimation.sim_samples``), made here of the sim link's messages.

The clock: in lockstep it is the simulation time carried by HIL_SENSOR (integer microseconds), so two
runs with the same inputs produce the same outputs message for message. In real time it is the
scheduler's wall clock since start, passed to ``tick``.

The process also tells the core a few facts that only shape telemetry, never the control: bad datagram
counts (``link_errors``), the loop's load (``loop_load_permille``) and a wall second without frames in
lockstep (``frames_stopped``). One fact does reach the control, through the GCS failsafe: the wall
clock (``wall_us``) GCS heartbeats are timed on, in both modes, since a ground station lives in wall
time whatever the simulation's pace. Left None (a replay, an in-process run) there is no GCS failsafe.
"""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from autopilot import failsafe
from autopilot.protocol import field_types, telemetry
from autopilot.parameters import params as paramdefs, sim_relay
from autopilot.estimation import sim_samples
from autopilot.surface_launch import SurfaceLaunch
from autopilot.laws.depth_hold import DepthHoldOutput as Command, Setpoint
from autopilot.estimation import estimators
from autopilot.protocol.mission_protocol import MissionProtocol
# COMPONENT_ID and USEC too: the process and replay take the autopilot's identity and clock unit from here.
from autopilot.protocol.gcs import COMPONENT_ID, GCS, SIM, SYSTEM_ID, GcsProtocol, StatusText  # noqa: F401
from autopilot.estimation.observation import USEC
# What each mode flies and the failsafes decide (autopilot.flight), and what a GCS commands
# (autopilot.vehicle_commands): the core's other two parts; NEUTRAL importable from here as it always was.
from autopilot.flight import NEUTRAL, Flight
from autopilot.vehicle_commands import VehicleCommands

# ArduSub's modes and setpoint frames (autopilot.protocol.ardusub); importable from here as they always were.
from autopilot.protocol.ardusub import (ALT_HOLD, AUTO, DEPTH_MODES, GLOBAL_FRAMES, GUIDED, LOCAL_FRAMES,  # noqa: F401
                               MANUAL, MODE_NAMES, STABILIZE, SURFACE)

_UNUSED_CONTROLS = (0.0,) * 13   # HIL_ACTUATOR_CONTROLS channels 3..15

# A sim-link time_usec must lie in [0, MAX_TIME_US): 2^53 us (285 years) keeps it exact as a float and its
# nanoseconds within the recorder's int64 (2^63 ns is 292 years). Nor may it run more than MAX_JUMP_US
# ahead of the last accepted HIL_SENSOR, unless it is a restart at 0: a frame is 1-100 ms of simulation,
# so a jump of seconds is a forged or corrupt frame, which would otherwise end the run (every real frame
# after it would be "older" and ignored). A SITL whose clock really jumps must restart at 0.
MAX_TIME_US = 1 << 53
MAX_JUMP_US = 10 * USEC


class AutopilotCore(Flight, VehicleCommands):
    def __init__(self, rate_hz: float = 50.0, lockstep: bool = True, depth_setpoint: float = 0.0,
                 start_when_armed: bool = False, table: paramdefs.ParamTable | None = None,
                 estimator: estimators.Estimator | None = None, system_id: int = SYSTEM_ID):
        if not 1.0 <= rate_hz <= 1000.0:
            raise ValueError(f"control rate must be within [1, 1000] Hz, got {rate_hz}")
        if isinstance(system_id, bool) or not isinstance(system_id, int) or not 1 <= system_id <= 254:
            raise ValueError(f"system id must be 1..254 (255 is the ground stations'), got {system_id!r}")
        self.system_id = system_id   # the GCS link's: commands for another system are not ours
        self.rate_hz = float(rate_hz)
        self.lockstep = lockstep
        self.start_when_armed = start_when_armed
        self.params = paramdefs.make_param_table() if table is None else table
        # None: the truth estimator, the paper's observation (replays and in-process runs give theirs).
        self.estimator = estimators.build(estimators.TRUTH) if estimator is None else estimator
        self.depth_ref = self._checked_depth(depth_setpoint)
        self.heading_ref: float | None = None
        self.armed = False
        self.mode = MANUAL
        self.clock_us = 0
        self.sim_started = False     # a HIL_SENSOR has arrived
        self.sensor_time_us: int | None = None
        self.sensor = None           # last HIL_SENSOR
        self.tick_count = 0          # control ticks run
        self._next_tick_us = 0       # lockstep: sim time of the next control tick
        self.command = NEUTRAL
        self.controls = [0.0] * 16
        self.law_errors = 0          # observations the control law refused (non-finite)
        self.frames_refused = 0      # sim messages refused for their time_usec (MAX_TIME_US, MAX_JUMP_US)
        # messages refused because a field does not fit its type (autopilot.protocol.field_types)
        self.misfits = 0
        self.link_errors = 0         # set by the process: malformed datagrams on both links
        self.loop_load_permille = 0  # set by the real-time process: work / period of the last tick
        self.schedule = telemetry.Schedule()
        self._sim_heartbeat_due = 0  # clock of the next 1 Hz heartbeat on the sim link
        self.statustext = StatusText()
        self.home: tuple | None = None
        self.pilot: tuple | None = None  # MANUAL: last MANUAL_CONTROL (x, z, r, clock_us)
        self._frames_lost = False    # reported that the SITL went quiet, not yet back
        self._frames_paused = False  # ... and it went quiet disarmed, in lockstep: a pause, armable
        self.failsafes = failsafe.Failsafes()
        self.wall_us: int | None = None              # set by the process: monotonic wall clock (us)
        self.last_gcs_heartbeat_us: int | None = None  # wall_us of the last GCS HEARTBEAT
        self._ticks_on_frame = 0     # real time: control ticks since the last new frame
        self._fault_relay = sim_relay.FaultRelay()   # SIM_* parameters on to the SITL
        self._launch = SurfaceLaunch()               # a dive from rest at the surface: full rpm
        self._hold = paramdefs.build_depth_hold(self.params.values(), self.rate_hz)
        self._built_key = self._hold_key()
        self._params_version = self.params.version
        self._output_scale = self._output_scales()
        # False: no GCS telemetry streams (a replay, which compares only the sim link: building them
        # only reads the state, and their schedule touches nothing else).
        self.gcs_telemetry = True
        self.mission = MissionProtocol(self)
        self.gcs = GcsProtocol(self)
        self._telemetry_pending = False   # lockstep: a frame answered, its GCS streams not built yet

    # ------------------------------------------------------------------ public entry points
    def handle_message(self, link: str, msg, telemetry: bool = True,
                       authenticated: bool = True) -> list[tuple[str, object]]:
        """Feed one received message; return what to send. ``telemetry=False``: a lockstep frame's GCS
        streams are left for `pending_telemetry` (the process sends the answer to the SITL first, which
        then steps while the streams are built). ``authenticated=False``: a GCS frame that could not
        command (unsigned on a signing link), which therefore cannot keep the GCS failsafe quiet."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return []
        why = field_types.misfit(msg)
        if why is not None:
            self.misfits += 1
            if self.misfits == 1:
                return self.text(mavlink.MAV_SEVERITY_WARNING, f"{kind} refused: {why}")
            return []
        if link == SIM:
            out = self._handle_sim(msg, kind)
            return out + self.pending_telemetry() if telemetry else out
        if (kind == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_GCS and self.wall_us is not None
                and authenticated and self.gcs.owner_id(msg)):   # only a ground station's id keeps the vehicle
            self.last_gcs_heartbeat_us = self.wall_us   # the GCS failsafe's clock starts at the first one
        return self.gcs.handle(msg)

    def tick(self, now_us: int, telemetry: bool = True) -> list[tuple[str, object]]:
        """Real time: one scheduler deadline. Runs the control step on the latest observation.
        ``telemetry=False``: without the GCS streams due, which `due_telemetry` then gives (the process
        sends the answer to the SITL first, before building them)."""
        self.clock_us = int(now_us)
        out = []
        if self.sim_started and not self._frames_lost:
            # FS_SIM_TIMEOUT of ticks on one frame: the SITL has gone quiet (the tick counts, not the wall).
            self._ticks_on_frame += 1
            if failsafe.sim_link_lost(self._ticks_on_frame, self.rate_hz, self.params):
                out += self.frames_stopped(f"failsafe: no SITL frames for "
                                           f"{self.params.get('FS_SIM_TIMEOUT'):g} s: fins neutral")
        if self._sim_link_open():
            out += self._control_step()
            out += self._sim_heartbeat()
            out.append((SIM, self._actuator_message(self.sensor_time_us or 0)))
        return out + self.due_telemetry() if telemetry else out

    def frames_stopped(self, why: str = "no frames from the SITL for 1 s",
                       paused: bool = False) -> list[tuple[str, object]]:
        """The frames stopped coming (lockstep: the process saw a wall second without one; real time:
        FS_SIM_TIMEOUT of ticks, and the commands go neutral until they come back): tell the GCS, once
        until they come back."""
        if self._frames_lost:
            return []
        self._frames_lost, self._frames_paused = True, paused
        return self.text(mavlink.MAV_SEVERITY_WARNING, why)

    def idle(self, sim_hello: bool = True) -> list[tuple[str, object]]:
        """No frames flowing (before the first, or the SITL went quiet): a heartbeat on each link.

        The process calls this once a wall second; it keeps a GCS informed and tells the SITL we are up.
        ``sim_hello=False``: the process sent the SITL something within the last second already.
        """
        out = [(GCS, self._heartbeat())]
        if sim_hello and self._sim_link_open():
            out.append((SIM, self._heartbeat()))
        return out

    # ------------------------------------------------------------------ sim link
    def _sim_link_open(self) -> bool:
        return self.armed or not self.start_when_armed or self.sim_started

    def _handle_sim(self, msg, kind: str) -> list:
        if kind == "STATUSTEXT":
            return self.text(msg.severity, f"SITL: {msg.text}")
        stamp = getattr(msg, "time_usec", None)
        if stamp is not None and not self._time_acceptable(int(stamp)):
            self.frames_refused += 1
            if self.frames_refused == 1:
                return self.text(mavlink.MAV_SEVERITY_WARNING, f"sim {kind} refused: time_usec {int(stamp)}")
            return []
        if kind != "HIL_SENSOR":
            sample = sim_samples.sample_of(msg)
            if sample is not None:
                self.estimator.update(sample)
            return []
        t = int(msg.time_usec)
        out = []
        if self.sensor_time_us is not None and t <= self.sensor_time_us:
            if t == self.sensor_time_us:
                # A repeated frame (the SITL re-sent it): answer again, identically, without a new step.
                return [(SIM, self._actuator_message(t))] if self.lockstep else []
            if t != 0:
                return []  # older than what we acted on: out of order, ignored
            out += self._simulation_restarted()
        # The frame's tick: the estimator takes it before the control step reads the observation (the
        # sensor estimator's observation comes from it; the truth estimator ignores it).
        self.estimator.update(sim_samples.sample_of(msg))
        self.sensor, self.sensor_time_us, self.sim_started = msg, t, True
        self._ticks_on_frame = 0
        if self._frames_lost:
            self._frames_lost = False
            out += self.text(mavlink.MAV_SEVERITY_NOTICE, "frames from the SITL again")
        obs = self.estimator.observation
        if self.home is None and obs is not None and obs.lat_e7 is not None:
            self.home = (obs.lat_e7, obs.lon_e7, obs.north, obs.east)
        if not self.lockstep:
            return out
        self.clock_us = t
        # Control ticks fall on k / rate in sim time; frames in between repeat the last command.
        if t >= self._next_tick_us:
            out += self._control_step()
            k = math.floor(t * self.rate_hz / USEC + 1e-9) + 1  # 1e-9: t = round(k / rate) exactly
            self._next_tick_us = round(k * USEC / self.rate_hz)
        # The answer last: the SITL reads up to it, so nothing of ours for frame t arrives after it and
        # both processes record the sim link in the same order on every run.
        out += self._sim_heartbeat()
        out.append((SIM, self._actuator_message(t)))
        self._telemetry_pending = True
        return out

    def _time_acceptable(self, t: int) -> bool:
        if not 0 <= t < MAX_TIME_US:
            return False
        last = self.sensor_time_us
        return last is None or t == 0 or t - last <= MAX_JUMP_US

    def _sim_heartbeat(self) -> list:
        """1 Hz on the autopilot's clock: the SITL hears its autopilot even when it is disarmed."""
        if self.clock_us < self._sim_heartbeat_due:
            return []
        self._sim_heartbeat_due = self.clock_us + USEC
        return [(SIM, self._heartbeat())]

    def _simulation_restarted(self) -> list:
        """A frame at t = 0 after later ones: a new SITL run. Sim-time schedules start again; modes,
        parameters, arming and setpoints stay, as on a vehicle whose simulator was restarted."""
        self.sensor_time_us = None
        self._next_tick_us = 0
        self.schedule.restart()
        self._sim_heartbeat_due = 0
        self.home = None
        self._launch = SurfaceLaunch()     # a new run's vehicle starts trimmed at cruise speed
        self._hold.reset()
        self.mission.navigator.target = None   # AUTO: the current item starts again on the new run's clock
        # A new run's vehicle: the sensor estimator starts again (the truth estimator has no memory to
        # reset, and its observation is already the new run's: ODOMETRY comes before HIL_SENSOR).
        self.estimator.reset()
        return self.text(mavlink.MAV_SEVERITY_NOTICE, "simulation restarted at t = 0")

    def _actuator_message(self, time_usec: int):
        return mavlink.MAVLink_hil_actuator_controls_message(
            time_usec, self.controls, telemetry.base_mode(self.armed), 1 if self.lockstep else 0)

    # ------------------------------------------------------------------ control
    def _control_step(self) -> list:
        """One control period: refresh parameters, run the mode's law, set the actuator outputs."""
        self.tick_count += 1
        self._apply_params()
        obs = self.estimator.observation
        if obs is not None and obs.u_water is None:
            # Nothing measures the speed through the water (no water track, or at the surface): the
            # propeller model's (autopilot.surface_launch), as at the surface.
            obs = obs._replace(u_water=self._launch.model_speed(self.params))
        out = [(SIM, m) for m in self._fault_relay.messages(self.params)]
        out += self._failsafe_step(obs) + self._sensor_failsafe()
        command = NEUTRAL
        if self._frames_lost and not self.lockstep:
            pass  # the sim-link failsafe: no frame for FS_SIM_TIMEOUT, fins neutral and propeller off
        elif self.armed and self.mode == MANUAL:
            command = self._pilot_command()
        elif self.armed and obs is not None:
            if self.heading_ref is None:
                self.heading_ref = obs.yaw
            try:
                if self.mode == AUTO:
                    setpoint, said = self._auto_setpoint(obs)
                    out += said
                    command = self._hold.step(obs, setpoint)
                elif self.mode in DEPTH_MODES:
                    depth = 0.0 if self.mode == SURFACE else self.depth_ref
                    command = self._hold.step(obs, Setpoint(depth, self.heading_ref))
                else:  # STABILIZE: stern planes neutral, heading and speed held
                    command = Command(0.0, self._hold.rudder(obs.yaw, obs.r, self.heading_ref),
                                      self._hold.propeller(obs.u if obs.u_water is None else obs.u_water))
            except ValueError as exc:
                self.law_errors += 1
                command = NEUTRAL
                if self.law_errors == 1:
                    out += self.text(mavlink.MAV_SEVERITY_ERROR, f"control law refused observation: {exc}")
        if self.failsafes.pitch_limited and obs is not None:
            command = command._replace(delta_s=failsafe.limit_stern(command.delta_s, obs.pitch, self.params))
        diving = self.armed and self.mode in (ALT_HOLD, GUIDED, AUTO)
        command, said = self._launch.step(self.clock_us, command, None if obs is None else obs.depth,
                                          self.depth_ref, diving, self.params)
        for text in said:
            out += self.text(mavlink.MAV_SEVERITY_INFO, text)
        self.command = command
        self.controls = self._normalise(command)
        return out

    def _output_scales(self) -> tuple[float, float, float]:
        """(fin limit in rad, |controls| limit of the fins, rpm at controls = 1): read from the table
        when it changes, not every step."""
        fin_limit = 1.0 if self.params.get("FIN_LIMIT") else math.inf
        return math.radians(self.params.get("FIN_MAX_DEG")), fin_limit, self.params.get("RPM_MAX")

    def _normalise(self, c: Command) -> list[float]:
        fin_max, limit, rpm_max = self._output_scale
        stern = max(-limit, min(limit, c.delta_s / fin_max))
        rudder = max(-limit, min(limit, c.delta_r / fin_max))
        prop = max(-1.0, min(1.0, c.rpm / rpm_max))
        return [stern, rudder, prop, *_UNUSED_CONTROLS]

    def _hold_key(self) -> tuple:
        """What DepthHold takes at construction: a change of these builds a new one."""
        return tuple(self.params.get(n) for n in ("CTRL_TYPE", "RPM_CRUISE", "SPD_CRUISE"))

    def _apply_params(self) -> None:
        """Parameter changes take effect here, at the start of the next control step. A gain change
        keeps the controller's state; a controller change starts the new one fresh."""
        if self.params.version == self._params_version:
            return
        self._params_version = self.params.version
        self._output_scale = self._output_scales()
        values = self.params.values()
        self.estimator.cruise_speed = float(values["SPD_CRUISE"])  # its prior follows the speed held
        key = self._hold_key()
        if key == self._built_key:
            name = paramdefs.controller_name(values)
            self._hold.set_params({**paramdefs.controller_params(name, values),
                                   **{p.name: values[p.name] for p in paramdefs.depth_hold_params()}})
            return
        same_controller = key[0] == self._built_key[0]
        state = self._hold.get_state()
        self._hold = paramdefs.build_depth_hold(values, self.rate_hz)
        self._built_key = key
        if same_controller:
            self._hold.set_state(state)

    @property
    def in_auto(self) -> bool:
        return self.mode == AUTO

    # ------------------------------------------------------------------ what the core says
    def text(self, severity: int, text: str) -> list:
        """A STATUSTEXT (chunked if long) for the GCS."""
        return self.statustext.to_gcs(severity, text)

    def refusal(self, text: str) -> list:
        """Why input was refused, as a WARNING STATUSTEXT, rate-limited
        (autopilot.protocol.gcs.RefusalTexts)."""
        return self.gcs.refusal(text)

    def build(self, name: str) -> list:
        """The message(s) of a stream or request; [] if there is nothing to report yet."""
        return telemetry.BUILDERS[name](self)

    def _heartbeat(self):
        return telemetry.heartbeat(self.armed, self.mode)

    def pending_telemetry(self) -> list:
        """The GCS streams due at the lockstep frame just answered (`handle_message(..., telemetry=False)`),
        once; nothing if no frame was answered since."""
        if not self._telemetry_pending:
            return []
        self._telemetry_pending = False
        return self.due_telemetry()

    def due_telemetry(self) -> list:
        """The GCS streams due at the clock's time (real time: after `tick(..., telemetry=False)`)."""
        if not self.gcs_telemetry:
            return []
        return [(GCS, m) for name in self.schedule.due(self.clock_us) for m in telemetry.BUILDERS[name](self)]
