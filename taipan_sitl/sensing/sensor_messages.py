"""The MAVLink form of one frame's sensor sample (taipan_sitl.sensing.sensors.SensorSample): HIL_SENSOR and
the DVL's ODOMETRY (bottom track, and water track). One place for it, so the simulator process and the
in-process comparison put the same numbers in the same fields. docs/mavlink.md "Sim link" is the specification.
"""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

NAN = math.nan
# ODOMETRY.velocity_covariance is the upper triangle of the 6x6 (vx vy vz p q r) matrix, row-major: the
# diagonal entries of vx, vy, vz sit at 0, 6 and 11, those of the rates at 15, 18 and 20.
_VELOCITY_DIAGONAL = (0, 6, 11)
_RATE_DIAGONAL = (15, 18, 20)
_UNKNOWN_POSE = [NAN] * 21                   # MAVLink: NaN first element = unknown
_UNKNOWN_QUATERNION = [NAN, NAN, NAN, NAN]   # MAVLink: NaN first element = unknown attitude
DVL_QUALITY_LOCKED, DVL_QUALITY_LOST = 100, -1   # ODOMETRY.quality: -1 = "odometry has failed"
# MAVLink has no water-referenced frame or estimator type; the water track takes NAIVE (1) where the
# bottom track keeps UNKNOWN (0): as the vehicle's velocity it is naive, blind to the current.
WATER_TRACK_ESTIMATOR = mavlink.MAV_ESTIMATOR_TYPE_NAIVE


def hil_sensor_message(sample) -> mavlink.MAVLink_hil_sensor_message:
    """HIL_SENSOR with the sample's measured values; fields_updated = the sensors that sampled now."""
    ax, ay, az = sample.accel
    gx, gy, gz = sample.gyro
    mx, my, mz = sample.mag
    return mavlink.MAVLink_hil_sensor_message(
        sample.time_usec, ax, ay, az, gx, gy, gz, mx, my, mz, sample.pressure_pa / 100.0, 0.0,
        -sample.pressure_depth, sample.temperature_c, sample.updated, 0)


def dvl_message(sample) -> mavlink.MAVLink_odometry_message | None:
    """The DVL's ODOMETRY when it sampled at this frame, else None.

    Pose unknown (frame_id = child_frame_id = BODY_FRD tells it from the simulator's truth, which is in
    LOCAL_NED); velocity over the ground in body axes with its variance; quality -1 and NaN velocity
    without bottom lock, so a dropout is on the wire and in the log, not a silent gap."""
    if not sample.dvl_updated:
        return None
    return _body_velocity(sample.time_usec, sample.dvl_valid, sample.dvl_velocity, sample.dvl_sigma,
                          mavlink.MAV_ESTIMATOR_TYPE_UNKNOWN)


def _body_velocity(time_usec: int, valid: bool, velocity, sigma: float, estimator_type: int):
    if valid:
        vx, vy, vz = velocity
        variance = sigma * sigma
        quality = DVL_QUALITY_LOCKED
    else:
        vx = vy = vz = NAN
        variance = NAN
        quality = DVL_QUALITY_LOST
    covariance = [0.0] * 21
    for i in _VELOCITY_DIAGONAL:
        covariance[i] = variance
    for i in _RATE_DIAGONAL:
        covariance[i] = NAN
    return mavlink.MAVLink_odometry_message(
        time_usec, mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_BODY_FRD, NAN, NAN, NAN,
        _UNKNOWN_QUATERNION, vx, vy, vz, NAN, NAN, NAN, _UNKNOWN_POSE, covariance, 0, estimator_type, quality)


def water_track_message(sample) -> mavlink.MAVLink_odometry_message:
    """The DVL's water track of the same ping (a suite with one): the bottom track's form, told from it by
    `estimator_type` MAV_ESTIMATOR_TYPE_NAIVE (docs/mavlink.md "Sim link", 3a); velocity through the
    water in body axes, quality 100, or -1 with NaN velocity when it had no echo."""
    return _body_velocity(sample.time_usec, sample.wt_valid, sample.wt_velocity, sample.wt_sigma,
                          WATER_TRACK_ESTIMATOR)


def is_dvl(msg) -> bool:
    """An ODOMETRY from the DVL (body-frame pose), as opposed to the simulator's truth (LOCAL_NED): its
    bottom track or its water track."""
    return msg.get_type() == "ODOMETRY" and msg.frame_id == mavlink.MAV_FRAME_BODY_FRD


def is_water_track(msg) -> bool:
    return is_dvl(msg) and msg.estimator_type == WATER_TRACK_ESTIMATOR


def gps_message(fix, lat_lon: tuple[int, int], vel_ned, horizontal_std: float):
    """HIL_GPS of a GNSS sample (taipan_sitl.sensing.gnss) at `lat_lon` (degE7), as PX4's simulator protocol
    sends it: fix_type 3 (3D) with the position, else 1 (no fix) with lat = lon = 0 and the unknowns at
    UINT16_MAX; eph = the per-axis std in cm; velocity over the ground (cm/s), satellites 10 with a fix."""
    if not fix.fix:
        return mavlink.MAVLink_hil_gps_message(fix.time_usec, 1, 0, 0, 0, 65535, 65535, 65535, 0, 0, 0, 65535, 0)
    vn, ve, _ = vel_ned
    cms = [_clip(v * 100.0, -32768, 32767) for v in vel_ned]
    speed = _clip(math.hypot(vn, ve) * 100.0, 0, 65534)
    cog = _clip(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0, 0, 35999)
    return mavlink.MAVLink_hil_gps_message(fix.time_usec, 3, *lat_lon, 0, _clip(horizontal_std * 100.0, 0, 65534),
                                           65535, speed, *cms, cog, 10)


def _clip(value: float, lo: int, hi: int) -> int:
    return int(max(lo, min(hi, round(value))))
