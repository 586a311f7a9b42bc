"""What the simulator sends and takes on the sim link, as functions of the model's state: a frame's
messages (HIL_STATE_QUATERNION, the truth ODOMETRY, the DVL's ODOMETRY, the GNSS fix, HIL_SENSOR), the
model command an HIL_ACTUATOR_CONTROLS asks for, and the frames' clock. docs/mavlink.md "Sim link" is the
specification; `taipan_sitl.core.SitlCore` builds its frames here, and nothing else computes what a
sensor measures.
"""
from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from taipan_sitl.dynamics import model as m
from taipan_sitl.sensing.sensor_messages import dvl_message, gps_message, hil_sensor_message, water_track_message
from taipan_sitl.sensing.sensors import Gnss, SensorSample, SensorSuite, load_sensors
from taipan_sitl.sensing.time_units import USEC

SYSTEM_ID, COMPONENT_ID = 1, mavlink.MAV_COMP_ID_IMU   # the simulator plays the vehicle's sensors

# Environment (docs/mavlink.md "Sim link"): sea water, standard gravity and atmosphere.
SEAWATER_DENSITY = 1025.0            # kg/m^3, a typical sea-water density (docs/sensors.md)
GRAVITY = 9.80665                    # m/s^2, standard gravity
ATMOSPHERE_PA = 101325.0             # standard sea-level pressure
WATER_TEMPERATURE_C = 15.0           # a constant: no thermocline is modelled
# Earth's field near Montpellier (about 43.5 N, 3.9 E; NOAA WMM-2020 rounded): north, east, down in gauss.
MAG_NED_GAUSS = (0.239, 0.006, 0.399)
# Where the local NED origin is on Earth: the sea off Palavas-les-Flots, the coast nearest LIRMM.
# Flat-earth conversion around it (WGS-84 equatorial radius).
ORIGIN_LAT_DEG, ORIGIN_LON_DEG = 43.52, 3.93
EARTH_RADIUS_M = 6378137.0

SENSOR_FIELDS = 0x1BFF  # accel, gyro, mag (bits 0-8), abs_pressure (9), pressure_alt (11), temperature (12)
USED_CHANNELS = 3       # controls[0] stern planes, [1] rudder, [2] propeller; the rest must be 0
CONTROL_CHANNELS = 16   # HIL_ACTUATOR_CONTROLS.controls is float[16]

# Paper mode lets fin commands past the limit (ideal fins), but not without bound: a finite yet absurd
# value would drive the model to inf. 100 x FIN_MAX (35 rad at 20 deg) is 8x the largest the paper's
# laws ask on the 0 -> 2 m dive in paper mode (measured with taipan.comparison.inprocess: PD 4.0 rad = G1 * 2
# m, smc_sign 4.2, smc 3.3, supertwisting 2.1, twisting 1.9).
PAPER_FIN_BOUND = 100.0
# Beyond this any state component is a diverged integration, not a vehicle (1e6 km, 1e9 rpm), and would
# soon not fit the float32 fields of the frame.
STATE_BOUND = 1e9


def pressure_hpa(depth: float) -> float:
    """Absolute pressure at depth (m, positive down) in hPa: atmosphere + rho g z."""
    return (ATMOSPHERE_PA + SEAWATER_DENSITY * GRAVITY * depth) / 100.0


def rotation_rows(qw: float, qx: float, qy: float, qz: float) -> tuple:
    """R (body -> NED) of a unit quaternion, its nine entries row by row, as floats."""
    return (1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy),
            2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx),
            2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy))


def rotation_body_to_ned(qw: float, qx: float, qy: float, qz: float) -> np.ndarray:
    return np.array(rotation_rows(qw, qx, qy, qz)).reshape(3, 3)


ORIGIN = (ORIGIN_LAT_DEG, ORIGIN_LON_DEG)


def home_args(home: tuple | None) -> dict:
    """Sitl's origin and heading keywords from a --home (lat, lon[, heading in degrees]); {} for None."""
    if home is None:
        return {}
    return {"origin": (float(home[0]), float(home[1])),
            "heading": math.radians(home[2]) if len(home) > 2 else 0.0}


def local_to_global(north: float, east: float, origin: tuple = ORIGIN) -> tuple[int, int]:
    """Flat-earth lat/lon (degE7) of a local NED position around the origin (lat, lon in degrees)."""
    lat0, lon0 = origin
    lat = lat0 + math.degrees(north / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return int(round(lat * 1e7)), int(round(lon * 1e7))


_NAN21 = [math.nan] * 21  # covariances unknown (MAVLink: NaN first element = unknown)
ACTUATORS_ACTIVE, _UNUSED_ACTUATORS = 0b111, [0.0] * 29   # ACTUATOR_OUTPUT_STATUS: actuator[0..2] only


def _clip_int(value: float, lo: int, hi: int) -> int:
    return int(max(lo, min(hi, round(value))))


class Sensors(Protocol):
    """What a frame reads of its sensors: a SensorSuite, or one behind the faults in force (FaultySensors)."""
    gnss: Gnss | None
    water_track: bool

    def sample(self, time_usec: int, quat, rates, specific_force, depth: float, velocity,
               altitude: float | None = None, water=None, water_velocity=None) -> SensorSample: ...


def frame_messages(model: m.TaipanModel, state: np.ndarray, command: np.ndarray, time_usec: int,
                   sensors: Sensors | None = None, dvl: bool = False, origin: tuple = ORIGIN) -> list:
    """HIL_STATE_QUATERNION, truth ODOMETRY, ACTUATOR_OUTPUT_STATUS, the DVL's ODOMETRY (when `dvl` and
    it sampled; its water track's after it, in a suite with one), HIL_GPS (when the GNSS sampled) and
    HIL_SENSOR (last: the tick) for the state at time_usec. `sensors` measures the truth (called once per
    frame, time non-decreasing); None: the perfect suite, freshly built (every sensor samples)."""
    if sensors is None:
        sensors = SensorSuite(load_sensors("perfect"), 0, model.environment.surface)
    # On Python floats: numpy's fixed cost per call is more than these few operations.
    s = state.tolist()
    quat = s[m.QUAT]
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = rotation_rows(*quat)
    u, v, w, p, q, r = s[m.NU]   # velocity through the water (the model's nu_r), body rates
    rates_f = [p, q, r]
    # Over the ground: what a GPS, a DVL or a motion-capture system sees; through the water without current.
    t = time_usec / USEC       # read only in moving water (model.water)
    vel_ground_f = model.velocity_over_ground(state, t).tolist() \
        if model.environment.has_current or model.water is not None else [u, v, w]
    gu, gv, gw = vel_ground_f
    # Summed left to right (numpy's matrix product may differ in the last bit): only the cm/s integers
    # of HIL_STATE_QUATERNION come from it.
    vel_ned = (r11 * gu + r12 * gv + r13 * gw, r21 * gu + r22 * gv + r23 * gw, r31 * gu + r32 * gv + r33 * gw)
    # Accelerometer: specific force in body axes, f = v_dot + omega x v - R^T g (-g on z at rest, level),
    # with v through the water: exact for a uniform current (its body-axes rate is -omega x R^T v_c, which
    # cancels the difference of the omega x v terms). R^T g is the third row of R times g.
    ud, vd, wd = model.body_accelerations(s, command, t)
    gx, gy, gz = r31 * GRAVITY, r32 * GRAVITY, r33 * GRAVITY
    accel = ((ud + (q * w - r * v)) - gx, (vd + (r * u - p * w)) - gy, (wd + (p * v - q * u)) - gz)
    depth, north, east = s[m.POS_D], s[m.POS_N], s[m.POS_E]
    sample = sensors.sample(time_usec, quat, rates_f, accel, depth, vel_ground_f,
                            water=None if model.water is None else (model.water, north, east),
                            water_velocity=[u, v, w])
    lat, lon = local_to_global(north, east, origin)
    mg = [_clip_int(a / GRAVITY * 1000.0, -32768, 32767) for a in accel]
    cms = [_clip_int(v * 100.0, -32768, 32767) for v in vel_ned]
    speed_cms = _clip_int(abs(u) * 100.0, 0, 65535)   # airspeed: through the water
    messages = [
        mavlink.MAVLink_hil_state_quaternion_message(
            time_usec, quat, *rates_f, lat, lon, _clip_int(-depth * 1000.0, -2**31, 2**31 - 1),
            *cms, speed_cms, speed_cms, *mg),
        # The truth (frame LOCAL_NED, MOCAP, quality 100): for logging, comparison and the paper scenario.
        mavlink.MAVLink_odometry_message(
            time_usec, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
            north, east, depth, quat, *vel_ground_f, *rates_f,
            _NAN21, _NAN21, 0, mavlink.MAV_ESTIMATOR_TYPE_MOCAP, 100),
        # The fins as the equations hold them (after lag, rate limit, stops, play): for logs and Foxglove.
        mavlink.MAVLink_actuator_output_status_message(
            time_usec, ACTUATORS_ACTIVE, [s[m.FIN_S], s[m.FIN_R], s[m.PROP_RPM], *_UNUSED_ACTUATORS]),
    ]
    if dvl and sample.dvl_updated:
        messages.append(dvl_message(sample))
        if sensors.water_track:
            messages.append(water_track_message(sample))
    gnss = sensors.gnss
    if gnss is not None and (fix := gnss.sample(time_usec, north, east, depth, quat)) is not None:
        messages.append(gps_message(fix, local_to_global(fix.north, fix.east, origin) if fix.fix else (0, 0),
                                    vel_ned, gnss.sigma))
    messages.append(hil_sensor_message(sample))
    return messages


def command_from_controls(controls, fin_max_rad: float, rpm_max: float, paper: bool) -> np.ndarray:
    """HIL_ACTUATOR_CONTROLS.controls -> model command [delta_s, delta_r, rpm]; ValueError if refused."""
    try:
        values = [float(c) for c in controls]
    except (TypeError, ValueError):
        raise ValueError("actuator values are not numbers") from None
    if len(values) != CONTROL_CHANNELS:
        raise ValueError(f"{len(values)} actuator values, not {CONTROL_CHANNELS}")
    if not all(map(math.isfinite, values)):
        raise ValueError("non-finite actuator value")
    if any(v != 0.0 for v in values[USED_CHANNELS:]):
        raise ValueError("unused actuator channel set")
    stern, rudder, prop = values[:USED_CHANNELS]
    fin_bound = PAPER_FIN_BOUND if paper else 1.0
    if abs(prop) > 1.0 or abs(stern) > fin_bound or abs(rudder) > fin_bound:
        raise ValueError(f"actuator value beyond +-1 (fins +-{fin_bound:g}): {values[:USED_CHANNELS]}")
    return np.array([stern * fin_max_rad, rudder * fin_max_rad, prop * rpm_max])


def frame_time_usec(frame: int, rate_hz: float) -> int:
    """Simulation time of frame k: k / rate, rounded once (no accumulated drift)."""
    return round(frame * USEC / rate_hz)

