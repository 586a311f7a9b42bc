"""The sensor samples the estimators take, and the sim link's messages turned into them: the core's
MAVLink boundary on the estimator's side (the estimators know no MAVLink message, field or frame id).

docs/mavlink.md "Sim link" is the source of each: HIL_SENSOR -> `ImuSample` (the fields its
fields_updated bits mark, None for the others), the DVL's ODOMETRY (frame MAV_FRAME_BODY_FRD) ->
`DvlSample` (its water track, `estimator_type` NAIVE, -> `WaterTrackSample`), HIL_GPS -> `GnssSample`,
the simulator's truth (ODOMETRY in MAV_FRAME_LOCAL_NED) -> `TruthSample` and HIL_STATE_QUATERNION ->
`OriginSample` (the local origin's place on Earth). Values are passed as received: range checks are the
estimators' (they count what they refuse).
"""
from __future__ import annotations

from typing import NamedTuple

Vector = tuple[float, float, float]

# HIL_SENSOR fields_updated bits (docs/mavlink.md "Sim link").
ACCEL_BITS, GYRO_BITS, MAG_BITS, PRESSURE_BIT = 0x007, 0x038, 0x1C0, 0x200
FRAME_LOCAL_NED, FRAME_BODY_FRD = 1, 12   # MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD
ESTIMATOR_NAIVE = 1                       # MAV_ESTIMATOR_TYPE_NAIVE: the DVL's water track, not its bottom track


class ImuSample(NamedTuple):
    """One frame's IMU, magnetometer and pressure; a sensor that did not sample in it is None."""
    time_usec: int
    accel: Vector | None          # specific force, m/s^2, body FRD
    gyro: Vector | None           # rad/s
    mag: Vector | None            # gauss
    pressure_hpa: float | None    # absolute


class DvlSample(NamedTuple):
    time_usec: int
    velocity: Vector              # m/s over the ground, body FRD
    quality: int                  # 0-100; < 1: no bottom lock
    variance: float               # of each axis, m^2/s^2 (NaN: not given)
    body_frame: bool              # the velocity is in the body frame (any other is refused)


class WaterTrackSample(NamedTuple):
    """The DVL's water track: the bottom track's form, velocity relative to the water around the vehicle."""
    time_usec: int
    velocity: Vector              # m/s through the water, body FRD
    quality: int                  # 0-100; < 1: no echo from the water
    variance: float
    body_frame: bool


class GnssSample(NamedTuple):
    time_usec: int
    fix_type: int                 # GPS_FIX_TYPE: 3 and above is a 3D fix
    lat: int                      # degE7
    lon: int


class TruthSample(NamedTuple):
    """The simulator's ground truth (the paper's observation)."""
    time_usec: int
    position: Vector              # m, local NED
    velocity: Vector              # m/s, body FRD
    rates: Vector                 # rad/s, body FRD
    quaternion: tuple[float, float, float, float]   # w, x, y, z (body FRD -> NED)


class OriginSample(NamedTuple):
    lat: int                      # degE7
    lon: int


Sample = ImuSample | DvlSample | WaterTrackSample | GnssSample | TruthSample | OriginSample


def _vector(msg, x: str, y: str, z: str) -> Vector:
    return float(getattr(msg, x)), float(getattr(msg, y)), float(getattr(msg, z))


def _imu(msg) -> ImuSample:
    bits = int(msg.fields_updated)
    return ImuSample(int(msg.time_usec),
                     _vector(msg, "xacc", "yacc", "zacc") if bits & ACCEL_BITS == ACCEL_BITS else None,
                     _vector(msg, "xgyro", "ygyro", "zgyro") if bits & GYRO_BITS == GYRO_BITS else None,
                     _vector(msg, "xmag", "ymag", "zmag") if bits & MAG_BITS == MAG_BITS else None,
                     float(msg.abs_pressure) if bits & PRESSURE_BIT else None)


def _odometry(msg):
    if msg.frame_id == FRAME_LOCAL_NED:
        return TruthSample(int(msg.time_usec), _vector(msg, "x", "y", "z"), _vector(msg, "vx", "vy", "vz"),
                           _vector(msg, "rollspeed", "pitchspeed", "yawspeed"), tuple(msg.q))
    if msg.frame_id == FRAME_BODY_FRD:
        kind = WaterTrackSample if msg.estimator_type == ESTIMATOR_NAIVE else DvlSample
        return kind(int(msg.time_usec), _vector(msg, "vx", "vy", "vz"), int(msg.quality),
                    float(msg.velocity_covariance[0]), msg.child_frame_id == FRAME_BODY_FRD)
    return None


_CONVERT = {
    "HIL_SENSOR": _imu,
    "ODOMETRY": _odometry,
    "HIL_GPS": lambda msg: GnssSample(int(msg.time_usec), int(msg.fix_type), int(msg.lat), int(msg.lon)),
    "HIL_STATE_QUATERNION": lambda msg: OriginSample(int(msg.lat), int(msg.lon)),
}


def sample_of(msg) -> Sample | None:
    """The sample a sim-link message carries; None for one that carries none (HEARTBEAT, STATUSTEXT ...)."""
    convert = _CONVERT.get(msg.get_type())
    return None if convert is None else convert(msg)
