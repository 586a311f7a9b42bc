"""The horizontal position from GNSS fixes at the surface and dead reckoning under water (docs/estimator.md
"Horizontal position"), for autopilot.estimation.navigation's SensorEstimator.

The first 3D fix (HIL_GPS fix_type >= 3) ties the dead-reckoned local frame to the Earth: the reference is
that fix's lat/lon at the local position the estimator had then. Each later fix, converted to the local
frame flat-earth (WGS-84 equatorial radius, as the simulator and autopilot.mission convert), pulls the
position a fraction GAIN of the way to it; between fixes (under water: no fix) the position is the
estimator's dead reckoning (DVL and heading). With the reference known, every observation carries lat/lon.
"""
from __future__ import annotations

import math

EARTH_RADIUS_M = 6378137.0
# Per fix: 0.1 at 5 Hz is a 2 s time constant. On white fix noise of sigma per axis the position's error
# is sqrt(GAIN / (2 - GAIN)) sigma = 0.23 sigma (a first-order low-pass); an error left by dead reckoning
# falls by 0.9 a fix, from 5 m to 0.5 m in 22 fixes (4.4 s at 5 Hz).
GAIN = 0.1
FIX_3D = 3   # GPS_FIX_TYPE_3D_FIX


class GnssBlend:
    def __init__(self, gain: float = GAIN):
        if not (math.isfinite(gain) and 0.0 < gain <= 1.0):
            raise ValueError(f"GNSS gain {gain} refused: within (0, 1]")
        self.gain = float(gain)
        self.reset()

    def reset(self) -> None:
        self.reference: tuple | None = None   # (lat_e7, lon_e7, north, east) of the first fix
        self.pending: tuple | None = None     # the last fix, in the local frame, for the next position
        self.fixes = 0

    def get_state(self) -> tuple:
        return self.reference, self.pending, self.fixes

    def set_state(self, state) -> None:
        self.reference, self.pending, self.fixes = state

    def on_gps(self, msg, north: float, east: float) -> bool:
        """A HIL_GPS; (north, east) the position the estimator has now. False (refused) if its position is
        absurd; a valid no-fix message is accepted and changes nothing."""
        if msg.fix_type < FIX_3D:
            return True
        lat, lon = int(msg.lat), int(msg.lon)
        if not (-900_000_000 < lat < 900_000_000 and -1_800_000_000 <= lon <= 1_800_000_000):
            return False
        if self.reference is None:
            self.reference = (lat, lon, north, east)
        self.pending = self.local(lat, lon)
        self.fixes += 1
        return True

    def local(self, lat_e7: int, lon_e7: int) -> tuple[float, float]:
        assert self.reference is not None     # the first fix set it
        lat0, lon0, n0, e0 = self.reference
        return (n0 + math.radians((lat_e7 - lat0) * 1e-7) * EARTH_RADIUS_M,
                e0 + math.radians((lon_e7 - lon0) * 1e-7) * EARTH_RADIUS_M * math.cos(math.radians(lat0 * 1e-7)))

    def correct(self, north: float, east: float) -> tuple[float, float]:
        """The position after the fix that came since the last call, if any."""
        if self.pending is None:
            return north, east
        fn, fe = self.pending
        self.pending = None
        return north + self.gain * (fn - north), east + self.gain * (fe - east)

    def geodetic(self, north: float, east: float) -> tuple[int | None, int | None]:
        """(lat_e7, lon_e7) of a local position; (None, None) before the first fix."""
        if self.reference is None:
            return None, None
        lat0, lon0, n0, e0 = self.reference
        lat = lat0 * 1e-7 + math.degrees((north - n0) / EARTH_RADIUS_M)
        lon = lon0 * 1e-7 + math.degrees((east - e0) / (EARTH_RADIUS_M * math.cos(math.radians(lat0 * 1e-7))))
        return int(round(lat * 1e7)), int(round(lon * 1e7))
