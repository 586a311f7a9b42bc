"""What the autopilot believes about the vehicle at one instant: the one type the estimator produces and
the control law, the telemetry and the tools read. No MAVLink, no numpy."""
from __future__ import annotations

from typing import NamedTuple

USEC = 1_000_000   # microseconds a second: the unit of every time_usec and clock_us of the autopilot


# A NamedTuple, not a frozen dataclass: one is built per ODOMETRY (and per in-process step), and a frozen
# dataclass's __init__ costs several times a tuple's (it sets each field through object.__setattr__).
class Observation(NamedTuple):
    time_usec: int                         # of the measurement it came from (sim time)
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
    lat_e7: int | None = None              # geodetic position, degE7, when the source gives one
    lon_e7: int | None = None
    u_water: float | None = None           # surge through the water, m/s (the speed hold's); None: unmeasured

    @property
    def vel_ned(self) -> tuple[float, float, float]:
        """m/s; computed when asked (telemetry, at a few Hz), not for every control step."""
        return rotate_body_to_ned(self.quaternion, (self.u, self.v, self.w))


def rotate_body_to_ned(q: tuple[float, float, float, float], v: tuple[float, float, float]):
    """v_ned = R(q) v_body for a unit quaternion (w, x, y, z)."""
    qw, qx, qy, qz = q
    x, y, z = v
    # v' = v + 2 qw (q_vec x v) + 2 q_vec x (q_vec x v)
    cx, cy, cz = qy * z - qz * y, qz * x - qx * z, qx * y - qy * x
    ccx, ccy, ccz = qy * cz - qz * cy, qz * cx - qx * cz, qx * cy - qy * cx
    return (x + 2.0 * (qw * cx + ccx), y + 2.0 * (qw * cy + ccy), z + 2.0 * (qw * cz + ccz))
