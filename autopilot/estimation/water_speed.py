"""The speed through the water, from the DVL's water track (`WaterTrackSample`): what the speed hold holds,
since the fins' lift and the hull's drag go with it, not with the speed over the ground (docs/estimator.md
"Speed through the water").

Surge through a first-order low-pass (DVL_TAU, as the bottom track's): a ping's noise (1.4 cm/s at
cruise, docs/sensors.md) is the largest error, and the propeller changes u far more slowly. A ping
without echo (quality -1) is a valid message saying there is no velocity: the last value is held, and
after STALE_US without a good ping there is no water speed (None: the autopilot's propeller model takes
over). A sample in another frame, out of range or not finite is refused (the caller counts it) and
changes nothing. Deterministic: the state is the last value and its time.
"""
from __future__ import annotations

import math

from autopilot.estimation.observation import USEC
from autopilot.estimation.sensor_fit import DVL_TAU
from autopilot.estimation.sim_samples import WaterTrackSample

WATER_RANGE = 10.0           # m/s: as the bottom track's; TAIPAN's top speed is under 2 m/s
STALE_US = 1 * USEC          # five pings at 5 Hz: beyond it the speed is a memory, not a measurement


class WaterSpeed:
    def __init__(self, tau: float = DVL_TAU):
        self.tau = tau
        self.reset()

    def reset(self) -> None:
        self._last: tuple[float, int] | None = None   # smoothed surge through the water, its time_usec

    def get_state(self):
        return self._last

    def set_state(self, state) -> None:
        self._last = None if state is None else (float(state[0]), int(state[1]))

    def update(self, sample: WaterTrackSample) -> bool:
        """Take one water-track sample; False if refused."""
        if not sample.body_frame or sample.quality > 100:
            return False
        if sample.quality < 1:
            return True   # no echo from the water: the DVL says so
        vx, vy, vz = sample.velocity
        if not all(math.isfinite(c) and abs(c) <= WATER_RANGE for c in (vx, vy, vz)):
            return False
        t = sample.time_usec
        if self._last is None or t < self._last[1]:
            self._last = (vx, t)
        else:
            u, t_last = self._last
            gap = (t - t_last) / USEC
            self._last = (u + gap / (self.tau + gap) * (vx - u), t)
        return True

    def speed(self, t_us: int) -> float | None:
        """The surge through the water at t_us, m/s; None without a good ping in the last STALE_US."""
        if self._last is None or not 0 <= t_us - self._last[1] <= STALE_US:
            return None
        return self._last[0]
