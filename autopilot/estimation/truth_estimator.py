"""What the autopilot believes about the vehicle, from the simulator's ground truth.

``GroundTruthEstimator`` takes the simulator's ground truth (a `TruthSample`, from the truth ODOMETRY:
float32 position, attitude, body velocities and rates) as the paper does: no noise, no filter.
``autopilot.estimation.navigation.SensorEstimator`` estimates from the raw sensors instead (the choice, and
the interface both have, ``Estimator``: ``autopilot.estimation.estimators``). The autopilot never imports the
simulator; attitude maths are redone here from the sample.
"""
from __future__ import annotations

import math

from autopilot.estimation.observation import Observation
from autopilot.estimation.sim_samples import OriginSample, TruthSample

# What a truth ODOMETRY can say of this vehicle; beyond it a value is a forged or corrupt message, refused
# before it reaches a control law. Horizontal position: 10 000 km, a quarter of Earth's circumference, past
# which a local NED plane means nothing. Depth: 100 m above the water (a breach is centimetres) to 11 000 m
# (Challenger Deep, 10 935 m). Speed: 10 m/s, ten times the paper's cruise speed u0 = 1 m/s (§II.B) and
# the DVL's range (autopilot.estimation.navigation). Rates: 2000 deg/s, a MEMS gyro's widest range (ditto).
POSITION_BOUND = 1e7
DEPTH_RANGE = (-100.0, 11_000.0)
SPEED_BOUND = 10.0
RATE_BOUND = math.radians(2000.0)


def _within(values, bound: float) -> bool:
    return all(-bound <= v <= bound for v in values)


def euler_from_quaternion(qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float]:
    """ZYX (yaw, pitch, roll) Euler angles of a unit quaternion, as (roll, pitch, yaw)."""
    roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (qw * qy - qz * qx))))
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return roll, pitch, yaw


class GroundTruthEstimator:
    """Observation = the last valid `TruthSample`, with the geodetic position of the last `OriginSample`
    (the simulator owns the local origin's place on Earth). Invalid samples are counted and ignored;
    every other kind (the sensors') is not ours."""

    health = None          # no sensors to watch: the simulator's truth is never unhealthy
    cruise_speed = 0.0     # no speed prior: the truth carries the velocity

    def __init__(self):
        self.observation: Observation | None = None
        self.rejected = 0
        self._latlon: tuple[int, int] | None = None

    def reset(self) -> None:
        """A new run: nothing to forget. Each ODOMETRY replaces the whole observation (a restarted
        simulator's first one comes before its first HIL_SENSOR), and the origin's place on Earth is the
        simulator's until it says another."""

    def update(self, sample) -> bool:
        """Take one sample (autopilot.estimation.sim_samples); True if the observation changed."""
        if isinstance(sample, OriginSample):
            if -900_000_000 <= sample.lat <= 900_000_000 and -1_800_000_000 <= sample.lon <= 1_800_000_000:
                self._latlon = (sample.lat, sample.lon)
            else:
                self.rejected += 1
            return False
        # Only the simulator's truth; a DVL's velocity or a sensor frame is not ours.
        if not isinstance(sample, TruthSample):
            return False
        (x, y, z), (vx, vy, vz), (p, q, r) = sample.position, sample.velocity, sample.rates
        qw, qx, qy, qz = sample.quaternion
        # The norm is NaN or infinite if a component is: the range check below refuses both.
        norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        # Chained comparisons, each False for NaN: one test refuses NaN, inf and the absurd.
        if not (0.9 < norm < 1.1 and _within((x, y), POSITION_BOUND) and DEPTH_RANGE[0] <= z <= DEPTH_RANGE[1]
                and _within((vx, vy, vz), SPEED_BOUND) and _within((p, q, r), RATE_BOUND)):
            self.rejected += 1
            return False
        quat = (qw / norm, qx / norm, qy / norm, qz / norm)
        roll, pitch, yaw = euler_from_quaternion(*quat)
        latlon = self._latlon or (None, None)
        # The truth ODOMETRY's velocity is over the ground; the speed hold takes it as the speed through
        # the water, which it is without current (the paper's world; docs/estimator.md "Speed through the water").
        self.observation = Observation(sample.time_usec, x, y, z, roll, pitch, yaw, vx, vy, vz, p, q, r, quat,
                                       latlon[0], latlon[1], vx)
        return True
