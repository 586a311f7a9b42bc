"""A GNSS receiver on a mast: a position fix only while its antenna is out of the water (docs/sensors.md
"GNSS"). Radio does not go through sea water (a few centimetres stop L1), so a submerged AUV has no fix
and dead-reckons; the receiver needs `reacquire_s` in the air before its first fix again (a hot start).

Optional in a sensor file: a suite without a [gnss] section has no receiver (the `perfect` suite: the
ideal world's sim link is what it was before GNSS). Deterministic like every sensor: its own PCG64
stream, two normal draws per sample whatever the fix.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from taipan_sitl.sensing.time_units import USEC

# Entry kinds as taipan_sitl.sensing.sensor_files.SCHEMA's.
GNSS_SCHEMA = {"rate_hz": "+", "antenna_lever_arm": "vec3", "horizontal_std": "0+", "reacquire_s": "0+"}


class GnssSample(NamedTuple):
    time_usec: int
    fix: bool          # a 3D fix: the antenna has been out of the water for reacquire_s
    north: float       # the antenna's measured position, m, local NED (NaN without a fix)
    east: float


class Gnss:
    """`sample(...)` at every frame; a GnssSample at the receiver's rate, None between."""

    def __init__(self, config: dict, seed: np.random.SeedSequence):
        self.rate_hz = config["rate_hz"]
        self.lever = config["antenna_lever_arm"]
        self.sigma = config["horizontal_std"]
        self.reacquire_us = round(config["reacquire_s"] * USEC)
        self._gen = np.random.Generator(np.random.PCG64(seed))
        self._tick: int | None = None
        self._dry_since: int | None = None   # when the antenna last came out of the water

    def antenna_depth(self, depth: float, quat) -> float:
        """Depth of the antenna (m, down): the body origin's plus the lever arm's down component."""
        w, x, y, z = quat
        lx, ly, lz = self.lever
        return depth + (2.0 * (x * z - w * y) * lx + 2.0 * (y * z + w * x) * ly + (1.0 - 2.0 * (x * x + y * y)) * lz)

    def sample(self, time_usec: int, north: float, east: float, depth: float, quat) -> GnssSample | None:
        dry = self.antenna_depth(depth, quat) < 0.0
        if not dry:
            self._dry_since = None
        elif self._dry_since is None:
            # At the first frame the receiver has been on at the surface before the run: it has its fix.
            self._dry_since = time_usec - (self.reacquire_us if self._tick is None else 0)
        tick = int(time_usec * self.rate_hz // USEC)
        if tick == self._tick:
            return None
        self._tick = tick
        n0, n1 = self._gen.standard_normal(2).tolist()
        if self._dry_since is None or time_usec - self._dry_since < self.reacquire_us:
            return GnssSample(time_usec, False, float("nan"), float("nan"))
        # The antenna's position, as the receiver measures it (the autopilot takes the lever arm off).
        w, x, y, z = quat
        lx, ly, lz = self.lever
        an = north + (1 - 2 * (y * y + z * z)) * lx + 2 * (x * y - w * z) * ly + 2 * (x * z + w * y) * lz
        ae = east + 2 * (x * y + w * z) * lx + (1 - 2 * (x * x + z * z)) * ly + 2 * (y * z - w * x) * lz
        return GnssSample(time_usec, True, an + self.sigma * n0, ae + self.sigma * n1)
