"""The autopilot without sockets: parameters, modes, arming, setpoints, commands, telemetry, control tick.

Everything that changes the autopilot's behaviour arrives through ``handle_message(link, msg)`` (or, in
real time, the scheduler's ``tick(now_usec)``) and everything it says comes back as a list of
``(link, message)`` pairs, so the process around it only moves bytes, and a replay can feed recorded
messages into the same object and compare what comes out. The behaviour is specified in docs/mavlink.md.

The clock: in lockstep it is the simulation time carried by HIL_SENSOR (integer microseconds), so two
runs with the same inputs produce the same outputs message for message. In real time it is the
scheduler's wall clock since start, passed to ``tick``.

The process also tells the core a few facts that only shape telemetry, never the control: bad datagram
counts (``link_errors``), the loop's load (``loop_load_permille``) and a wall second without frames in
lockstep (``frames_stopped``).
"""
from __future__ import annotations

import math
from importlib import metadata

from pymavlink.dialects.v20 import common as mavlink

from autopilot import params as paramdefs
from autopilot.depth_hold import DepthHoldOutput as Command, Setpoint
from autopilot.estimator import GroundTruthEstimator

SIM, GCS = "sim", "gcs"
SYSTEM_ID = 1
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1

# ArduSub's custom_mode numbers (ArduSub/mode.h) so MAVProxy and QGroundControl name them.
MANUAL, STABILIZE, ALT_HOLD, GUIDED, SURFACE = 19, 0, 2, 4, 9
MODE_NAMES = {MANUAL: "MANUAL", STABILIZE: "STABILIZE", ALT_HOLD: "ALT_HOLD", GUIDED: "GUIDED",
              SURFACE: "SURFACE"}
DEPTH_MODES = (ALT_HOLD, GUIDED, SURFACE)

USEC = 1_000_000
MIN_INTERVAL_US = 2_000      # fastest stream: 500 Hz, the top of the supported control rates
_UNUSED_CONTROLS = (0.0,) * 13   # HIL_ACTUATOR_CONTROLS channels 3..15

# name -> (default interval in us or None = off, data-stream group of REQUEST_DATA_STREAM)
STREAMS = {
    "HEARTBEAT": (USEC, None),
    "SYS_STATUS": (USEC, mavlink.MAV_DATA_STREAM_EXTENDED_STATUS),
    "ATTITUDE": (USEC // 10, mavlink.MAV_DATA_STREAM_EXTRA1),
    "LOCAL_POSITION_NED": (USEC // 5, mavlink.MAV_DATA_STREAM_POSITION),
    "GLOBAL_POSITION_INT": (USEC // 5, mavlink.MAV_DATA_STREAM_POSITION),
    "SCALED_PRESSURE": (USEC // 2, mavlink.MAV_DATA_STREAM_RAW_SENSORS),
    "VFR_HUD": (USEC // 4, mavlink.MAV_DATA_STREAM_EXTRA2),
    "SERVO_OUTPUT_RAW": (USEC // 5, mavlink.MAV_DATA_STREAM_RC_CHANNELS),
    "NAMED_VALUE_FLOAT": (USEC // 10, mavlink.MAV_DATA_STREAM_EXTRA3),
    "POSITION_TARGET_LOCAL_NED": (None, mavlink.MAV_DATA_STREAM_POSITION),
}
STREAM_IDS = {getattr(mavlink, f"MAVLINK_MSG_ID_{n}"): n for n in STREAMS}
ONE_SHOT_IDS = {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION",
                mavlink.MAVLINK_MSG_ID_HOME_POSITION: "HOME_POSITION"}

CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)

# MAVFTP (https://mavlink.io/en/services/ftp.html): header layout and the codes we answer with.
FTP_NAK, FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 129, 7, 10
FTP_OPEN_OPCODES = (3, 4, 6, 11)  # ListDirectory, OpenFileRO, CreateFile, OpenFileWO

LOCAL_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED,)
GLOBAL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
                 mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)

NEUTRAL = Command()   # fins centred, propeller stopped
STATUSTEXT_LEN = 50
PILOT_TIMEOUT_US = USEC  # real time: pilot input older than this is no input (ArduSub's failsafe: 1-3 s)
AXIS_UNUSED = 32767      # MANUAL_CONTROL: INT16_MAX = axis not provided
# POSITION_TARGET_LOCAL_NED echo: only z (depth) and yaw (heading) are targets; everything else ignored.
TARGET_MASK = sum(getattr(mavlink, f"POSITION_TARGET_TYPEMASK_{a}_IGNORE")
                  for a in ("X", "Y", "VX", "VY", "VZ", "AX", "AY", "AZ", "YAW_RATE"))


def firmware_version() -> int:
    """AUTOPILOT_VERSION.flight_sw_version: major << 24 | minor << 16 | patch << 8 | type (dev = 0)."""
    try:
        parts = (metadata.version("taipan-sitl").split(".") + ["0", "0"])[:3]
        major, minor, patch = (int("".join(c for c in p if c.isdigit()) or 0) for p in parts)
    except metadata.PackageNotFoundError:
        major = minor = patch = 0
    return (major << 24) | (minor << 16) | (patch << 8) | mavlink.FIRMWARE_VERSION_TYPE_DEV


class AutopilotCore:
    def __init__(self, rate_hz: float = 50.0, lockstep: bool = True, depth_setpoint: float = 0.0,
                 start_when_armed: bool = False, table: paramdefs.ParamTable | None = None,
                 estimator=None):
        if not 1.0 <= rate_hz <= 1000.0:
            raise ValueError(f"control rate must be within [1, 1000] Hz, got {rate_hz}")
        self.rate_hz = float(rate_hz)
        self.lockstep = lockstep
        self.start_when_armed = start_when_armed
        self.params = paramdefs.make_param_table() if table is None else table
        self.estimator = estimator or GroundTruthEstimator()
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
        self.link_errors = 0         # set by the process: malformed datagrams on both links
        self.loop_load_permille = 0  # set by the real-time process: work / period of the last tick
        self.intervals = {n: d for n, (d, _) in STREAMS.items()}
        self.next_due: dict[str, int] = {}
        self._statustext_id = 0
        self.home: tuple | None = None
        self.pilot: tuple | None = None  # MANUAL: last MANUAL_CONTROL (x, z, r, clock_us)
        self._frames_lost = False    # reported that the SITL went quiet, not yet back
        self._ticks_on_frame = 0     # real time: control ticks since the last new frame
        self._hold = paramdefs.build_depth_hold(self.params.values(), self.rate_hz)
        self._built_key = self._hold_key()
        self._params_version = self.params.version
        self._output_scale = self._output_scales()
        # False: no GCS telemetry streams (a replay, which compares only the sim link: building them
        # only reads the state, and their schedule touches nothing else).
        self.gcs_telemetry = True

    # ------------------------------------------------------------------ public entry points
    def handle_message(self, link: str, msg) -> list[tuple[str, object]]:
        """Feed one received message; return what to send."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return []
        if link == SIM:
            return self._handle_sim(msg, kind)
        return self._handle_gcs(msg)

    def tick(self, now_us: int) -> list[tuple[str, object]]:
        """Real time: one scheduler deadline. Runs the control step on the latest observation."""
        self.clock_us = int(now_us)
        out = []
        if self.sim_started and not self._frames_lost:
            # A second of ticks on one frame: the SITL has gone quiet (the tick counts, not the wall).
            self._ticks_on_frame += 1
            if self._ticks_on_frame > self.rate_hz:
                out += self.frames_stopped()
        if self._sim_link_open():
            out += self._control_step()
            out += self._sim_heartbeat()
            out.append((SIM, self._actuator_message(self.sensor_time_us or 0)))
        return out + self._due_telemetry()

    def frames_stopped(self) -> list[tuple[str, object]]:
        """The frames stopped coming (lockstep: the process saw a wall second without one): tell the GCS,
        once until they come back."""
        if self._frames_lost:
            return []
        self._frames_lost = True
        return self._text(mavlink.MAV_SEVERITY_WARNING, "no frames from the SITL for 1 s")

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
            return [(GCS, m) for m in self._statustext(msg.severity, f"SITL: {msg.text}")]
        if kind != "HIL_SENSOR":
            self.estimator.update(msg)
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
        self.sensor, self.sensor_time_us, self.sim_started = msg, t, True
        self._ticks_on_frame = 0
        if self._frames_lost:
            self._frames_lost = False
            out += self._text(mavlink.MAV_SEVERITY_NOTICE, "frames from the SITL again")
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
        return out + self._due_telemetry()

    def _sim_heartbeat(self) -> list:
        """1 Hz on the autopilot's clock: the SITL hears its autopilot even when it is disarmed."""
        if self.clock_us < self.next_due.get("SIM_HEARTBEAT", 0):
            return []
        self.next_due["SIM_HEARTBEAT"] = self.clock_us + USEC
        return [(SIM, self._heartbeat())]

    def _simulation_restarted(self) -> list:
        """A frame at t = 0 after later ones: a new SITL run. Sim-time schedules start again; modes,
        parameters, arming and setpoints stay, as on a vehicle whose simulator was restarted."""
        self.sensor_time_us = None
        self._next_tick_us = 0
        self.next_due = {}
        self.home = None
        self._hold.reset()
        return self._text(mavlink.MAV_SEVERITY_NOTICE, "simulation restarted at t = 0")

    def _actuator_message(self, time_usec: int):
        return mavlink.MAVLink_hil_actuator_controls_message(
            time_usec, self.controls, self._base_mode(), 1 if self.lockstep else 0)

    # ------------------------------------------------------------------ control
    def _control_step(self) -> list:
        """One control period: refresh parameters, run the mode's law, set the actuator outputs."""
        self.tick_count += 1
        self._apply_params()
        obs = self.estimator.observation
        command, out = NEUTRAL, []
        if self.armed and self.mode == MANUAL:
            command = self._pilot_command()
        elif self.armed and obs is not None:
            if self.heading_ref is None:
                self.heading_ref = obs.yaw
            try:
                if self.mode in DEPTH_MODES:
                    depth = 0.0 if self.mode == SURFACE else self.depth_ref
                    command = self._hold.step(obs, Setpoint(depth, self.heading_ref))
                else:  # STABILIZE: stern planes neutral, heading and speed held
                    command = Command(0.0, self._hold.rudder(obs.yaw, obs.r, self.heading_ref),
                                      self._hold.propeller(obs.u))
            except ValueError as exc:
                self.law_errors += 1
                command = NEUTRAL
                if self.law_errors == 1:
                    out += [(GCS, m) for m in self._statustext(
                        mavlink.MAV_SEVERITY_ERROR, f"control law refused observation: {exc}")]
        self.command = command
        self.controls = self._normalise(command)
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

    def _on_manual_control(self, msg):
        if msg.target not in (0, SYSTEM_ID):
            return []
        # INT16_MAX marks an axis the sender does not provide (MAVLink): neutral for it.
        x = 0 if msg.x == AXIS_UNUSED else msg.x
        z = 500 if msg.z == AXIS_UNUSED else msg.z
        r = 0 if msg.r == AXIS_UNUSED else msg.r
        if not (-1000 <= x <= 1000 and 0 <= z <= 1000 and -1000 <= r <= 1000):
            return self._text(mavlink.MAV_SEVERITY_WARNING, f"manual control out of range: x {x} z {z} r {r}")
        self.pilot = (x, z, r, self.clock_us)
        return []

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

    # ------------------------------------------------------------------ GCS link
    def _handle_gcs(self, msg) -> list:
        if getattr(msg, "target_system", 0) not in (0, SYSTEM_ID) \
                or getattr(msg, "target_component", 0) not in (0, COMPONENT_ID):
            return []
        handler = getattr(self, f"_on_{msg.get_type().lower()}", None)
        return handler(msg) if handler else []

    def _on_param_request_list(self, msg):
        return [(GCS, self._param_value(n)) for n in self.params.names]

    def _on_param_request_read(self, msg):
        if msg.param_index >= 0:
            if msg.param_index >= len(self.params):
                return self._text(mavlink.MAV_SEVERITY_WARNING, f"no parameter index {msg.param_index}")
            return [(GCS, self._param_value(self.params.names[msg.param_index]))]
        name = _param_name(msg.param_id)
        if name not in self.params:
            return self._text(mavlink.MAV_SEVERITY_WARNING, f"unknown parameter {name}")
        return [(GCS, self._param_value(name))]

    def _on_param_set(self, msg):
        name = _param_name(msg.param_id)
        if name not in self.params:
            return self._text(mavlink.MAV_SEVERITY_WARNING, f"unknown parameter {name}")
        try:
            self.params.set(name, msg.param_value)
        except ValueError as exc:
            return [(GCS, self._param_value(name))] + self._text(mavlink.MAV_SEVERITY_WARNING, str(exc))
        return [(GCS, self._param_value(name))]

    def _param_value(self, name: str):
        return mavlink.MAVLink_param_value_message(
            name.encode(), self.params.get(name), mavlink.MAV_PARAM_TYPE_REAL32, len(self.params),
            self.params.index(name))

    def _on_set_mode(self, msg):
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or msg.custom_mode not in MODE_NAMES:
            return self._text(mavlink.MAV_SEVERITY_WARNING, f"mode {msg.custom_mode} refused")
        return self._set_mode(msg.custom_mode)

    def _set_mode(self, mode: int) -> list:
        if mode == self.mode:
            return []
        self.mode = mode
        self._hold.reset()  # a mode entry must not reuse a switching term integrated for another law
        return self._text(mavlink.MAV_SEVERITY_INFO, f"mode {MODE_NAMES[mode]}")

    def _on_ping(self, msg):
        if msg.target_system != 0:  # a reply to someone's ping, not a request
            return []
        return [(GCS, mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                   msg.get_srcComponent()))]

    def _on_request_data_stream(self, msg):
        group = msg.req_stream_id
        rate = msg.req_message_rate
        for name, (default, stream_group) in STREAMS.items():
            if stream_group is None or (group != mavlink.MAV_DATA_STREAM_ALL and group != stream_group):
                continue
            if not msg.start_stop:
                self.intervals[name] = None
            else:
                self.intervals[name] = default if rate == 0 else max(MIN_INTERVAL_US, USEC // rate)
            self.next_due.pop(name, None)
        return []

    def _on_file_transfer_protocol(self, msg):
        payload = bytes(msg.payload)
        seq = payload[0] | payload[1] << 8
        session, opcode = payload[2], payload[3]
        error = FTP_ERR_FILE_NOT_FOUND if opcode in FTP_OPEN_OPCODES else FTP_ERR_UNKNOWN_COMMAND
        reply = bytes([(seq + 1) & 0xFF, ((seq + 1) >> 8) & 0xFF, session, FTP_NAK, 1, opcode, 0, 0,
                       0, 0, 0, 0, error]).ljust(251, b"\0")
        return [(GCS, mavlink.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)))]

    # --- setpoints
    def _on_set_position_target_local_ned(self, msg):
        if msg.coordinate_frame not in LOCAL_FRAMES:
            return self._reject_setpoint(f"frame {msg.coordinate_frame} not supported")
        return self._setpoint(msg.type_mask, msg.z, msg.yaw)

    def _on_set_position_target_global_int(self, msg):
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
        return self._text(mavlink.MAV_SEVERITY_WARNING, f"setpoint rejected: {why}")

    # --- commands
    def _on_command_long(self, msg):
        """COMMAND_LONG and COMMAND_INT alike: none of our commands takes a position (x, y, z)."""
        p = (msg.param1, msg.param2, msg.param3, msg.param4)
        handler = COMMAND_HANDLERS.get(msg.command)
        out: list = []
        if handler is None:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        else:
            result, out = handler(self, p)
        ack = mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                  msg.get_srcComponent())
        return out + [(GCS, ack)]

    _on_command_int = _on_command_long

    def _cmd_arm(self, p):
        if p[0] not in (0.0, 1.0):
            return mavlink.MAV_RESULT_DENIED, []
        arm = p[0] == 1.0
        out: list = []
        if arm != self.armed:
            self.armed = arm
            self._hold.reset()
            obs = self.estimator.observation
            if arm:
                self.heading_ref = obs.yaw if obs is not None else None
            out = self._text(mavlink.MAV_SEVERITY_INFO, "armed" if arm else "disarmed")
            if arm and self.start_when_armed and not self.sim_started:
                out.append((SIM, self._heartbeat()))  # the SITL starts on hearing us
        return mavlink.MAV_RESULT_ACCEPTED, out

    def _cmd_set_mode(self, p):
        if not math.isfinite(p[0]) or not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED \
                or p[1] not in MODE_NAMES:
            return mavlink.MAV_RESULT_DENIED, []
        return mavlink.MAV_RESULT_ACCEPTED, self._set_mode(int(p[1]))

    def _cmd_set_message_interval(self, p):
        name = STREAM_IDS.get(_message_id(p[0]))
        interval = p[1]
        # MESSAGE_INTERVAL reports it as int32 microseconds: longer ones (35 min) cannot be said back.
        if name is None or not math.isfinite(interval) or not -1 <= interval <= 2**31 - 1:
            return mavlink.MAV_RESULT_DENIED, []
        if interval == -1:
            self.intervals[name] = None
        elif interval == 0:
            self.intervals[name] = STREAMS[name][0]
        else:
            self.intervals[name] = max(MIN_INTERVAL_US, int(interval))
        self.next_due.pop(name, None)
        return mavlink.MAV_RESULT_ACCEPTED, []

    def _cmd_get_message_interval(self, p):
        name = STREAM_IDS.get(_message_id(p[0]))
        if name is None:
            return mavlink.MAV_RESULT_DENIED, []
        interval = self.intervals[name]
        return mavlink.MAV_RESULT_ACCEPTED, [(GCS, mavlink.MAVLink_message_interval_message(
            int(p[0]), -1 if interval is None else interval))]

    def _cmd_request_message(self, p):
        msg_id = _message_id(p[0])
        name = STREAM_IDS.get(msg_id) or ONE_SHOT_IDS.get(msg_id)
        messages = self._build(name) if name else []
        if not messages:
            return mavlink.MAV_RESULT_DENIED, []
        return mavlink.MAV_RESULT_ACCEPTED, [(GCS, m) for m in messages]

    def _cmd_capabilities(self, p):
        return mavlink.MAV_RESULT_ACCEPTED, [(GCS, m) for m in self._build("AUTOPILOT_VERSION")]

    def _cmd_home(self, p):
        home = self._build("HOME_POSITION")
        if not home:  # no frame yet: like ArduPilot without a position fix
            return mavlink.MAV_RESULT_FAILED, []
        return mavlink.MAV_RESULT_ACCEPTED, [(GCS, m) for m in home]

    # ------------------------------------------------------------------ telemetry
    def _due_telemetry(self) -> list:
        if not self.gcs_telemetry:
            return []
        out = []
        now = self.clock_us
        for name in STREAMS:
            interval = self.intervals[name]
            if interval is None:
                continue
            due = self.next_due.get(name, now)
            if now < due:
                continue
            out += [(GCS, m) for m in self._build(name)]
            due += interval
            self.next_due[name] = due if due > now else now + interval  # late: no catch-up burst
        return out

    def _build(self, name: str) -> list:
        """The message(s) for a stream or request; [] if there is nothing to report yet."""
        builder = getattr(self, f"_msg_{name.lower()}")
        return builder()

    def _base_mode(self) -> int:
        mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_HIL_ENABLED
        return mode | mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else mode

    def _heartbeat(self):
        state = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_GENERIC,
                                                 self._base_mode(), self.mode, state, 3)

    def _msg_heartbeat(self):
        return [self._heartbeat()]

    @property
    def _boot_ms(self) -> int:
        return (self.clock_us // 1000) & 0xFFFFFFFF

    def _msg_sys_status(self):
        # No fence is present, so none is breached: the geofence health bit says so, as ArduPilot's
        # does (MAVProxy announces "fence breach" on a SYS_STATUS without it).
        health = (SENSORS if self.sensor is not None else 0) | mavlink.MAV_SYS_STATUS_GEOFENCE
        return [mavlink.MAVLink_sys_status_message(
            SENSORS, SENSORS, health, min(self.loop_load_permille, 1000), 0xFFFF, -1, -1, 0,
            min(self.link_errors, 0xFFFF),
            min(self.law_errors, 0xFFFF), 0, 0, 0)]

    def _msg_attitude(self):
        o = self.estimator.observation
        if o is None:
            return []
        return [mavlink.MAVLink_attitude_message(self._boot_ms, o.roll, o.pitch, o.yaw, o.p, o.q, o.r)]

    def _msg_local_position_ned(self):
        o = self.estimator.observation
        if o is None:
            return []
        return [mavlink.MAVLink_local_position_ned_message(self._boot_ms, o.north, o.east, o.depth, *o.vel_ned)]

    def _msg_global_position_int(self):
        o = self.estimator.observation
        if o is None or o.lat_e7 is None:
            return []
        lat, lon = o.lat_e7, o.lon_e7
        alt_mm = _int_clip(-o.depth * 1000.0, -2**31, 2**31 - 1)
        vel = [_int_clip(v * 100.0, -32768, 32767) for v in o.vel_ned]
        return [mavlink.MAVLink_global_position_int_message(
            self._boot_ms, lat, lon, alt_mm, alt_mm, *vel, _heading_cdeg(o.yaw))]

    def _msg_scaled_pressure(self):
        s = self.sensor
        if s is None or not math.isfinite(s.abs_pressure) or not math.isfinite(s.temperature):
            return []
        return [mavlink.MAVLink_scaled_pressure_message(
            self._boot_ms, s.abs_pressure, 0.0, _int_clip(s.temperature * 100.0, -32768, 32767), 0)]

    def _msg_vfr_hud(self):
        o = self.estimator.observation
        if o is None:
            return []
        throttle = _int_clip(100.0 * abs(self.controls[2]), 0, 100)
        return [mavlink.MAVLink_vfr_hud_message(
            o.u, math.hypot(o.vel_ned[0], o.vel_ned[1]), _heading_cdeg(o.yaw) // 100, throttle,
            -o.depth, -o.vel_ned[2])]

    def _msg_servo_output_raw(self):
        pwm = [_int_clip(1500 + 500 * c, 1000, 2000) for c in self.controls[:3]]
        return [mavlink.MAVLink_servo_output_raw_message(self.clock_us & 0xFFFFFFFF, 0, *pwm, 0, 0, 0, 0, 0)]

    def _msg_named_value_float(self):
        return [mavlink.MAVLink_named_value_float_message(self._boot_ms, name.encode(), value)
                for name, value in (("sigma", self.command.sigma), ("u", self.command.u),
                                    ("z_ref", self.depth_ref), ("ds_cmd", self.command.delta_s))]

    def _msg_position_target_local_ned(self):
        yaw = self.heading_ref if self.heading_ref is not None else 0.0
        return [mavlink.MAVLink_position_target_local_ned_message(
            self._boot_ms, mavlink.MAV_FRAME_LOCAL_NED, TARGET_MASK, 0, 0, self.depth_ref, 0, 0, 0,
            0, 0, 0, yaw, 0)]

    def _msg_autopilot_version(self):
        return [mavlink.MAVLink_autopilot_version_message(
            CAPABILITIES, firmware_version(), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0, [0] * 18)]

    def _msg_home_position(self):
        """Home: where the first frame of the run found the vehicle, at the surface; nothing before."""
        if self.home is None:
            return []
        lat, lon, north, east = self.home
        return [mavlink.MAVLink_home_position_message(lat, lon, 0, north, east, 0, [1, 0, 0, 0], 0, 0, 0,
                                                      self.clock_us)]

    # ------------------------------------------------------------------ STATUSTEXT
    def _text(self, severity: int, text: str) -> list:
        return [(GCS, m) for m in self._statustext(severity, text)]

    def _statustext(self, severity: int, text: str) -> list:
        """One STATUSTEXT, or MAVLink 2 chunks (shared id, chunk_seq) for a text over 50 characters."""
        data = text.encode("ascii", "replace")
        if len(data) <= STATUSTEXT_LEN:
            return [mavlink.MAVLink_statustext_message(severity, data, 0, 0)]
        self._statustext_id = self._statustext_id % 0xFFFF + 1
        chunks = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
        return [mavlink.MAVLink_statustext_message(severity, c, self._statustext_id, i)
                for i, c in enumerate(chunks)]


COMMAND_HANDLERS = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: AutopilotCore._cmd_arm,
    mavlink.MAV_CMD_DO_SET_MODE: AutopilotCore._cmd_set_mode,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: AutopilotCore._cmd_set_message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: AutopilotCore._cmd_get_message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: AutopilotCore._cmd_request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: AutopilotCore._cmd_capabilities,
    mavlink.MAV_CMD_GET_HOME_POSITION: AutopilotCore._cmd_home,
}


def _message_id(param: float) -> int:
    """A message id carried in a float command parameter; -1 (no message) if it is not an integer."""
    return int(param) if math.isfinite(param) and param == int(param) else -1


def _param_name(param_id) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return param_id.rstrip("\0")


def _int_clip(value: float, lo: int, hi: int) -> int:
    return int(max(lo, min(hi, round(value)))) if math.isfinite(value) else 0


def _heading_cdeg(yaw: float) -> int:
    return int(round(math.degrees(yaw) * 100.0)) % 36000
