"""What the autopilot believes about the vehicle, from the sim-link messages.

``GroundTruthEstimator`` takes the simulator's ground truth (ODOMETRY: float32 position, attitude, body
velocities and rates) as the paper does: no noise, no filter. An estimator from the raw sensors
(pressure depth, IMU attitude) can replace it: anything with ``update(msg) -> bool`` and ``observation``
will do. The autopilot never imports the simulator; attitude maths are redone here from the message.
"""
from __future__ import annotations

import math
from typing import NamedTuple


# A NamedTuple, not a frozen dataclass: one is built per ODOMETRY, and a frozen dataclass's __init__ costs
# several times a tuple's (it sets each field through object.__setattr__); replay builds thousands.
class Observation(NamedTuple):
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
    quaternion: tuple[float, float, float, float]  # w, x, y, z (body FRD -> NED)
    lat_e7: int | None = None              # from the latest HIL_STATE_QUATERNION (degE7)
    lon_e7: int | None = None

    @property
    def vel_ned(self) -> tuple[float, float, float]:
        """m/s; computed when asked (telemetry, at a few Hz), not for every control step."""
        return rotate_body_to_ned(self.quaternion, (self.u, self.v, self.w))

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
        kind = msg.get_type()
        if kind == "HIL_STATE_QUATERNION":
            if -900_000_000 <= msg.lat <= 900_000_000 and -1_800_000_000 <= msg.lon <= 1_800_000_000:
                self._latlon = (int(msg.lat), int(msg.lon))
            else:
                self.rejected += 1
            return False
        if kind != "ODOMETRY":
            return False
        x, y, z, vx, vy, vz = msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz
        p, q, r = msg.rollspeed, msg.pitchspeed, msg.yawspeed
        qw, qx, qy, qz = msg.q
        # The norm is NaN or infinite if a component is: the range check below refuses both.
        norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if not (0.9 < norm < 1.1 and all(map(math.isfinite, (x, y, z, vx, vy, vz, p, q, r)))):
            self.rejected += 1
            return False
        quat = (qw / norm, qx / norm, qy / norm, qz / norm)
        roll, pitch, yaw = euler_from_quaternion(*quat)
        latlon = self._latlon or (None, None)
        self.observation = Observation(int(msg.time_usec), float(x), float(y), float(z), roll, pitch, yaw,
                                       float(vx), float(vy), float(vz), float(p), float(q), float(r), quat,
                                       *latlon)
        return True
