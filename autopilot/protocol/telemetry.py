"""GCS telemetry: which streams are due when, and the messages, built by plain functions from what they
report (no autopilot state of their own). docs/mavlink.md lists the streams and their default rates.

Each builder returns a list of messages: [] when there is nothing to report yet (no observation, no
frame), so a stream that is due says nothing rather than something made up.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable, Protocol

from pymavlink.dialects.v20 import common as mavlink

from taipan_link.law_telemetry import ESTIMATE_ARRAY_ID, ESTIMATE_ARRAY_NAME, LAW_ARRAY_NAME, LAW_VALUES
from autopilot.estimation.observation import USEC
from autopilot.estimation.truth_estimator import GroundTruthEstimator

if TYPE_CHECKING:
    from autopilot.estimation.estimators import Estimator
    from autopilot.laws.depth_hold import DepthHoldOutput
    from autopilot.protocol.mission_protocol import MissionProtocol


# Fastest stream: 50 Hz, ArduPilot's cap on its stream rates (SRn_* parameters, 0-50 Hz) and the default
# control rate: the state a stream reports changes once per control tick, so a faster stream repeats it.
MIN_INTERVAL_US = 20_000

# name -> (default interval in us or None = off, data-stream group of REQUEST_DATA_STREAM)
STREAMS = {
    "HEARTBEAT": (USEC, None),
    "SYS_STATUS": (USEC, mavlink.MAV_DATA_STREAM_EXTENDED_STATUS),
    # ArduPilot sends it with SYS_STATUS, in the extended-status group.
    "MISSION_CURRENT": (USEC, mavlink.MAV_DATA_STREAM_EXTENDED_STATUS),
    "ATTITUDE": (USEC // 10, mavlink.MAV_DATA_STREAM_EXTRA1),
    "LOCAL_POSITION_NED": (USEC // 5, mavlink.MAV_DATA_STREAM_POSITION),
    "GLOBAL_POSITION_INT": (USEC // 5, mavlink.MAV_DATA_STREAM_POSITION),
    "SCALED_PRESSURE": (USEC // 2, mavlink.MAV_DATA_STREAM_RAW_SENSORS),
    "VFR_HUD": (USEC // 4, mavlink.MAV_DATA_STREAM_EXTRA2),
    "SERVO_OUTPUT_RAW": (USEC // 5, mavlink.MAV_DATA_STREAM_RC_CHANNELS),
    "NAMED_VALUE_FLOAT": (USEC // 10, mavlink.MAV_DATA_STREAM_EXTRA3),
    # The same four values in one message (taipan_link.law_telemetry): what a log asks for every tick.
    "DEBUG_FLOAT_ARRAY": (USEC // 10, mavlink.MAV_DATA_STREAM_EXTRA3),
    "POSITION_TARGET_LOCAL_NED": (None, mavlink.MAV_DATA_STREAM_POSITION),
}
STREAM_IDS = {getattr(mavlink, f"MAVLINK_MSG_ID_{n}"): n for n in STREAMS}
ONE_SHOT_IDS = {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION",
                mavlink.MAVLINK_MSG_ID_HOME_POSITION: "HOME_POSITION"}

# PARAM_ENCODE_C_CAST: integer parameters C-cast into PARAM_VALUE's float (autopilot.protocol.gcs), as the
# HEARTBEAT's MAV_AUTOPILOT_ARDUPILOTMEGA already tells MAVSDK and MAVProxy.
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                # The mission protocol in both item forms (autopilot.protocol.mission_protocol); MAVSDK
                # transfers missions only with a vehicle that says MISSION_INT.
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)
# POSITION_TARGET_LOCAL_NED echo: only z (depth) and yaw (heading) are targets; everything else ignored.
TARGET_MASK = sum(getattr(mavlink, f"POSITION_TARGET_TYPEMASK_{a}_IGNORE")
                  for a in ("X", "Y", "VX", "VY", "VZ", "AX", "AY", "AZ", "YAW_RATE"))


class Schedule:
    """Each stream's interval (None = off) and when it is next due, on the autopilot's clock."""

    def __init__(self):
        self.intervals: dict[str, int | None] = {n: d for n, (d, _) in STREAMS.items()}
        self.next_due: dict[str, int] = {}

    def due(self, now: int) -> list[str]:
        """The streams due at ``now``, in STREAMS order; each is then scheduled one interval on."""
        names = []
        for name in STREAMS:
            interval = self.intervals[name]
            if interval is None:
                continue
            due = self.next_due.get(name, now)
            if now < due:
                continue
            names.append(name)
            due += interval
            self.next_due[name] = due if due > now else now + interval  # late: no catch-up burst
        return names

    def set_interval(self, name: str, interval_us: int | None) -> None:
        """A new interval (None = off), clamped to the fastest stream; due at once if on."""
        self.intervals[name] = None if interval_us is None else max(MIN_INTERVAL_US, int(interval_us))
        self.next_due.pop(name, None)

    def set_default(self, name: str) -> None:
        self.intervals[name] = STREAMS[name][0]
        self.next_due.pop(name, None)

    def set_group(self, group: int, rate_hz: int, start: bool) -> None:
        """REQUEST_DATA_STREAM: every stream of the group (or all) at rate_hz (0 = defaults), or off."""
        for name, (default, stream_group) in STREAMS.items():
            if stream_group is None or (group != mavlink.MAV_DATA_STREAM_ALL and group != stream_group):
                continue
            if not start:
                self.intervals[name] = None
            else:
                self.intervals[name] = default if rate_hz == 0 else max(MIN_INTERVAL_US, USEC // rate_hz)
            self.next_due.pop(name, None)

    def restart(self) -> None:
        """A new simulation run: its clock starts again at 0, so every stream is due at once."""
        self.next_due = {}


def _unhealthy_bits(health) -> int:
    return 0 if health is None else health.unhealthy_bits


class Reported(Protocol):
    """What the builders read of the autopilot at the call (autopilot.core.AutopilotCore is one; not
    imported: the core imports this module); read only."""
    @property
    def armed(self) -> bool: ...
    @property
    def mode(self) -> int: ...
    @property
    def clock_us(self) -> int: ...
    @property
    def sensor(self) -> object: ...    # the last HIL_SENSOR, None before the first
    @property
    def loop_load_permille(self) -> int: ...
    @property
    def link_errors(self) -> int: ...
    @property
    def law_errors(self) -> int: ...
    @property
    def estimator(self) -> Estimator: ...
    @property
    def mission(self) -> MissionProtocol: ...
    @property
    def command(self) -> DepthHoldOutput: ...
    @property
    def controls(self) -> list[float]: ...
    @property
    def depth_ref(self) -> float: ...
    @property
    def heading_ref(self) -> float | None: ...
    @property
    def home(self) -> tuple | None: ...

    def prearm_ok(self) -> bool: ...


# Each stream's and one-shot message's builder, given the core at the call (not bound to one when built:
# a copy of a core reports its own state).
BUILDERS: dict[str, Callable[[Reported], list]] = {
    "HEARTBEAT": lambda core: [heartbeat(core.armed, core.mode)],
    "SYS_STATUS": lambda core: sys_status(core.sensor is not None, core.loop_load_permille, core.link_errors,
                                          core.law_errors, core.armed or core.prearm_ok(),
                                          _unhealthy_bits(core.estimator.health)),
    "MISSION_CURRENT": lambda core: [core.mission.current_message()],
    "ATTITUDE": lambda core: attitude(core.clock_us, core.estimator.observation),
    "LOCAL_POSITION_NED": lambda core: local_position_ned(core.clock_us, core.estimator.observation),
    "GLOBAL_POSITION_INT": lambda core: global_position_int(core.clock_us, core.estimator.observation),
    "SCALED_PRESSURE": lambda core: scaled_pressure(core.clock_us, core.sensor),
    "VFR_HUD": lambda core: vfr_hud(core.estimator.observation, core.controls),
    "SERVO_OUTPUT_RAW": lambda core: servo_output_raw(core.clock_us, core.controls),
    "NAMED_VALUE_FLOAT": lambda core: named_value_float(core.clock_us, core.command, core.depth_ref),
    "DEBUG_FLOAT_ARRAY": lambda core: law_array(core.clock_us, core.command, core.depth_ref)
    + estimate_array(core.clock_us, core.estimator),
    "POSITION_TARGET_LOCAL_NED": lambda core: position_target_local_ned(core.clock_us, core.depth_ref,
                                                                        core.heading_ref),
    "AUTOPILOT_VERSION": lambda core: autopilot_version(),
    "HOME_POSITION": lambda core: home_position(core.clock_us, core.home),
}


def firmware_version() -> int:
    """AUTOPILOT_VERSION.flight_sw_version: major << 24 | minor << 16 | patch << 8 | type (dev = 0)."""
    from importlib import metadata   # here: a GCS asks once, and the launcher imports this module for STREAMS
    try:
        parts = (metadata.version("taipan-sitl").split(".") + ["0", "0"])[:3]
        major, minor, patch = (int("".join(c for c in p if c.isdigit()) or 0) for p in parts)
    except metadata.PackageNotFoundError:
        major = minor = patch = 0
    return (major << 24) | (minor << 16) | (patch << 8) | mavlink.FIRMWARE_VERSION_TYPE_DEV


def base_mode(armed: bool) -> int:
    mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_HIL_ENABLED
    return mode | mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else mode


def heartbeat(armed: bool, custom_mode: int):
    """ArduSub's identity: MAV_TYPE_SUBMARINE from MAV_AUTOPILOT_ARDUPILOTMEGA, so a ground station reads
    custom_mode as ArduSub's modes and the parameters as ArduPilot's encoding (autopilot.protocol.gcs). MAVSDK
    names the modes from its ArduCopter table, whose numbers ArduSub's share: STABILIZE is Stabilized,
    ALT_HOLD Altctl, AUTO Mission, GUIDED Offboard, SURFACE (Copter's LAND, 9) Land; MANUAL (19) it
    calls Unknown, as it does for ArduSub itself."""
    state = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                             base_mode(armed), custom_mode, state, 3)


def sys_status(have_sensors: bool, load_permille: int, link_errors: int, law_errors: int,
               prearm_ok: bool = False, unhealthy: int = 0) -> list:
    """``prearm_ok``: the pre-arm check passes (or the vehicle is armed: MAVLink's rule for the bit),
    which MAVSDK reports as ``health.is_armable``. ``unhealthy``: the sensor bits the estimator's health
    checks clear (autopilot.estimation.sensor_health)."""
    # No fence is present, so none is breached: the geofence health bit says so, as ArduPilot's
    # does (MAVProxy announces "fence breach" on a SYS_STATUS without it).
    present = SENSORS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
    health = ((SENSORS & ~unhealthy if have_sensors else 0) | mavlink.MAV_SYS_STATUS_GEOFENCE
              | (mavlink.MAV_SYS_STATUS_PREARM_CHECK if prearm_ok else 0))
    return [mavlink.MAVLink_sys_status_message(
        present, present, health, min(load_permille, 1000), 0xFFFF, -1, -1, 0, min(link_errors, 0xFFFF),
        min(law_errors, 0xFFFF), 0, 0, 0)]


def attitude(clock_us: int, o) -> list:
    if o is None:
        return []
    return [mavlink.MAVLink_attitude_message(_boot_ms(clock_us), o.roll, o.pitch, o.yaw, o.p, o.q, o.r)]


def local_position_ned(clock_us: int, o) -> list:
    if o is None:
        return []
    return [mavlink.MAVLink_local_position_ned_message(_boot_ms(clock_us), o.north, o.east, o.depth,
                                                       *o.vel_ned)]


def global_position_int(clock_us: int, o) -> list:
    """Without a geodetic position (the sensor estimator has no fix under water) lat = lon = 0, as
    ArduPilot sends its AHRS location before it has an origin: depth, velocity and heading still hold."""
    if o is None:
        return []
    alt_mm = _int_clip(-o.depth * 1000.0, -2**31, 2**31 - 1)
    vel = [_int_clip(v * 100.0, -32768, 32767) for v in o.vel_ned]
    lat, lon = (0, 0) if o.lat_e7 is None else (o.lat_e7, o.lon_e7)
    return [mavlink.MAVLink_global_position_int_message(
        _boot_ms(clock_us), lat, lon, alt_mm, alt_mm, *vel, _heading_cdeg(o.yaw))]


def scaled_pressure(clock_us: int, sensor) -> list:
    """From the last HIL_SENSOR (None before the first)."""
    if sensor is None or not math.isfinite(sensor.abs_pressure) or not math.isfinite(sensor.temperature):
        return []
    return [mavlink.MAVLink_scaled_pressure_message(
        _boot_ms(clock_us), sensor.abs_pressure, 0.0, _int_clip(sensor.temperature * 100.0, -32768, 32767),
        0)]


def vfr_hud(o, controls) -> list:
    if o is None:
        return []
    throttle = _int_clip(100.0 * abs(controls[2]), 0, 100)
    return [mavlink.MAVLink_vfr_hud_message(
        o.u, math.hypot(o.vel_ned[0], o.vel_ned[1]), _heading_cdeg(o.yaw) // 100, throttle,
        -o.depth, -o.vel_ned[2])]


def servo_output_raw(clock_us: int, controls) -> list:
    pwm = [_int_clip(1500 + 500 * c, 1000, 2000) for c in controls[:3]]
    return [mavlink.MAVLink_servo_output_raw_message(clock_us & 0xFFFFFFFF, 0, *pwm, 0, 0, 0, 0, 0)]


def law_values(command, depth_ref: float) -> tuple:
    """LAW_VALUES of the last DepthHoldOutput ``command`` and the depth setpoint it was given."""
    return command.sigma, command.u, depth_ref, command.delta_s


def named_value_float(clock_us: int, command, depth_ref: float) -> list:
    """The depth law's internals and what it was given, one NAMED_VALUE_FLOAT each (LAW_VALUES)."""
    boot_ms = _boot_ms(clock_us)
    return [mavlink.MAVLink_named_value_float_message(boot_ms, name.encode(), value)
            for name, value in zip(LAW_VALUES, law_values(command, depth_ref))]


_ARRAY_ZEROS = [0.0] * 58   # DEBUG_FLOAT_ARRAY.data holds 58 floats; MAVLink 2 trims the zeros off the wire


def _float_array(clock_us: int, name: str, array_id: int, values) -> list:
    """One DEBUG_FLOAT_ARRAY: `values` first, zeros after (trimmed off the wire)."""
    return [mavlink.MAVLink_debug_float_array_message(clock_us, name.encode(), array_id,
                                                      [*values, *_ARRAY_ZEROS[len(values):]])]


def law_array(clock_us: int, command, depth_ref: float) -> list:
    """The same values as `named_value_float`, in one DEBUG_FLOAT_ARRAY (data[i] is LAW_VALUES[i])."""
    return _float_array(clock_us, LAW_ARRAY_NAME, 0, law_values(command, depth_ref))


def estimate_array(clock_us: int, estimator: Estimator) -> list:
    """The estimate the law was given (ESTIMATE_VALUES), in the DEBUG_FLOAT_ARRAY `estimate`: a log of
    every tick then holds it at every frame, which its reader compares with the truth instead of
    replaying the estimator. Nothing before the first estimate, nor from the truth estimator (its
    estimate is the truth ODOMETRY on the sim link: the log has it already)."""
    obs = estimator.observation
    if obs is None or isinstance(estimator, GroundTruthEstimator):
        return []
    return _float_array(clock_us, ESTIMATE_ARRAY_NAME, ESTIMATE_ARRAY_ID, (obs.depth, obs.pitch, obs.w, obs.q))


def position_target_local_ned(clock_us: int, depth_ref: float, heading_ref: float | None) -> list:
    yaw = heading_ref if heading_ref is not None else 0.0
    return [mavlink.MAVLink_position_target_local_ned_message(
        _boot_ms(clock_us), mavlink.MAV_FRAME_LOCAL_NED, TARGET_MASK, 0, 0, depth_ref, 0, 0, 0,
        0, 0, 0, yaw, 0)]


def autopilot_version() -> list:
    return [mavlink.MAVLink_autopilot_version_message(
        CAPABILITIES, firmware_version(), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0, [0] * 18)]


def home_position(clock_us: int, home: tuple | None) -> list:
    """Home: (lat_e7, lon_e7, north, east) where the first frame of the run found the vehicle, at the
    surface; nothing before."""
    if home is None:
        return []
    lat, lon, north, east = home
    return [mavlink.MAVLink_home_position_message(lat, lon, 0, north, east, 0, [1, 0, 0, 0], 0, 0, 0,
                                                  clock_us)]


def _boot_ms(clock_us: int) -> int:
    return (clock_us // 1000) & 0xFFFFFFFF


def _int_clip(value: float, lo: int, hi: int) -> int:
    return int(max(lo, min(hi, round(value)))) if math.isfinite(value) else 0


def _heading_cdeg(yaw: float) -> int:
    return int(round(math.degrees(yaw) * 100.0)) % 36000
