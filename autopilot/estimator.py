"""What the autopilot believes about the vehicle, from the sim-link messages.

``GroundTruthEstimator`` takes the simulator's ground truth (ODOMETRY: float32 position, attitude, body
velocities and rates) as the paper does: no noise, no filter. An estimator from the raw sensors
(pressure depth, IMU attitude) can replace it: anything with ``update(msg) -> bool`` and ``observation``
will do. The autopilot never imports the simulator; attitude maths are redone here from the message.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Observation:
    time_usec: int                         # of the ODOMETRY it came from (sim time)
    north: float                           # m, NED
    east: float
    depth: float                           # z, m, positive down
    roll: float                            # rad (phi)
    pitch: float                           # rad (theta > 0 nose up)
    yaw: float                             # rad (psi), in (-pi, pi]
    u: float                               # body velocities, m/s (FRD)
    v: float
    w: float
    p: float                               # body rates, rad/s
    q: float
    r: float
    vel_ned: tuple[float, float, float]    # m/s
    quaternion: tuple[float, float, float, float]  # w, x, y, z (body FRD -> NED)
    lat_e7: int | None = None              # from the latest HIL_STATE_QUATERNION (degE7)
    lon_e7: int | None = None

    @property
    def depth_plane(self) -> tuple[float, float, float, float]:
        """The paper's x = [w, q, theta, z]."""
        return (self.w, self.q, self.pitch, self.depth)


def euler_from_quaternion(qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float]:
    """ZYX (yaw, pitch, roll) Euler angles of a unit quaternion, as (roll, pitch, yaw)."""
    roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (qw * qy - qz * qx))))
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return roll, pitch, yaw


def rotate_body_to_ned(q: tuple[float, float, float, float], v: tuple[float, float, float]):
    """v_ned = R(q) v_body for a unit quaternion (w, x, y, z)."""
    qw, qx, qy, qz = q
    x, y, z = v
    # v' = v + 2 qw (q_vec x v) + 2 q_vec x (q_vec x v)
    cx, cy, cz = qy * z - qz * y, qz * x - qx * z, qx * y - qy * x
    ccx, ccy, ccz = qy * cz - qz * cy, qz * cx - qx * cz, qx * cy - qy * cx
    return (x + 2.0 * (qw * cx + ccx), y + 2.0 * (qw * cy + ccy), z + 2.0 * (qw * cz + ccz))


class GroundTruthEstimator:
    """Observation = the last valid ODOMETRY, with the geodetic position of the last HIL_STATE_QUATERNION
    (the simulator owns the local origin's place on Earth). Invalid messages are counted and ignored."""

    def __init__(self):
        self.observation: Observation | None = None
        self.rejected = 0
        self._latlon: tuple[int, int] | None = None

    def update(self, msg) -> bool:
        """Feed one sim-link message; True if the observation changed."""
        if msg.get_type() == "HIL_STATE_QUATERNION":
            if -900_000_000 <= msg.lat <= 900_000_000 and -1_800_000_000 <= msg.lon <= 1_800_000_000:
                self._latlon = (int(msg.lat), int(msg.lon))
            else:
                self.rejected += 1
            return False
        if msg.get_type() != "ODOMETRY":
            return False
        values = [msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.rollspeed, msg.pitchspeed,
                  msg.yawspeed, *msg.q]
        norm = math.sqrt(sum(c * c for c in msg.q)) if all(map(math.isfinite, msg.q)) else 0.0
        if not all(map(math.isfinite, values)) or not 0.9 < norm < 1.1:
            self.rejected += 1
            return False
        quat = tuple(float(c) / norm for c in msg.q)
        roll, pitch, yaw = euler_from_quaternion(*quat)
        body_vel = (float(msg.vx), float(msg.vy), float(msg.vz))
        self.observation = Observation(
            time_usec=int(msg.time_usec), north=float(msg.x), east=float(msg.y), depth=float(msg.z),
            roll=roll, pitch=pitch, yaw=yaw, u=body_vel[0], v=body_vel[1], w=body_vel[2],
            p=float(msg.rollspeed), q=float(msg.pitchspeed), r=float(msg.yawspeed),
            vel_ned=rotate_body_to_ned(quat, body_vel), quaternion=quat,
            lat_e7=self._latlon[0] if self._latlon else None, lon_e7=self._latlon[1] if self._latlon else None)
        return True
