"""Sensor health: is each sensor's reading one to use? Per sensor (pressure, gyro, accelerometer,
magnetometer, DVL) four faults, as ArduSub and ArduPilot's EKF look for them (docs/faults.md):

- non-finite or out of range: that reading is dropped at once (the rest of the frame is used: a NaN
  pressure costs no IMU sample) and the sensor is unhealthy until HEALTHY_S of good readings;
- stale: no good reading for STALE_S (the sensor or its link went silent);
- stuck: the reading bit for bit the same for STUCK_S, from a sensor whose noise model (the estimator's
  own parameters) says a live reading changes at almost every sample. A noisy sensor, noise sigma at
  least its quantum Q, repeats its last reading with probability at most Q / (2 sqrt(pi) sigma) < 0.29
  (the difference of two readings is N(0, 2 sigma^2), rounded to Q); 2 s is 20 pressure samples at
  10 Hz, so a live MS5837 (sigma 20 Pa, Q 10 Pa, p = 0.14) looks frozen once in 10^17 windows. An exact
  sensor (the ideal world's, sigma < Q: float32's steps) repeats for good reason when the vehicle is
  steady, so it has no stuck check; ArduSub's "2 s without change" rule assumes a noisy barometer too.
- inconsistent (pressure only): the depth filter's innovation gate refused every reading for GATE_S
  (a glitch), autopilot.estimation.navigation.

No MAVLink here: the core turns `texts` into STATUSTEXT and `unhealthy_bits` into SYS_STATUS, and asks
`failsafe` for the sensor failsafe's action (FS_SENSOR_ENABLE).
"""
from __future__ import annotations

import math

from autopilot.estimation.observation import USEC

PRESSURE, GYRO, ACCEL, MAG, DVL = "pressure", "gyro", "accel", "mag", "dvl"
# MAV_SYS_STATUS_SENSOR bits (MAVLink common.xml), so this module needs no MAVLink: 3D gyro, 3D accel,
# 3D mag, absolute pressure. The DVL has no bit of its own: STATUSTEXT only.
SYS_STATUS_BITS = {GYRO: 0x01, ACCEL: 0x02, MAG: 0x04, PRESSURE: 0x08}
# Seconds without a good reading before a sensor is stale: 10 samples of the slowest (pressure 10 Hz,
# DVL 5 Hz); the IMU samples at every frame, so 0.5 s is 25 lost frames.
STALE_S = {PRESSURE: 1.0, GYRO: 0.5, ACCEL: 0.5, MAG: 1.0, DVL: 2.0}
STUCK_S = 2.0        # ArduSub: the barometer is unhealthy after 2 s without change (AP_Baro)
HEALTHY_S = 1.0      # good readings for this long before a sensor counts as healthy again
GATE_S = 1.0         # the pressure refused by the innovation gate for this long: inconsistent
CHECK_EVERY_S = 0.1  # stale and stuck are looked for this often: detection at most 0.1 s late
# Sensors without which the depth cannot be held: the pressure (depth), the IMU (attitude and heave).
DEPTH_SENSORS = (PRESSURE, GYRO, ACCEL)
# FS_SENSOR_ENABLE values: append only (docs/faults.md).
FS_DISABLED, FS_WARN, FS_NEUTRAL = 0, 1, 2
FS_ACTION_NAMES = ("disabled", "warn only", "MANUAL, fins neutral, propeller off")
CRITICAL, WARNING, NOTICE = 2, 4, 5       # MAV_SEVERITY


class _Monitor:
    __slots__ = ("noisy", "last", "changed_us", "good_us", "bad_us", "why", "seen")

    def __init__(self, noisy: bool):
        self.noisy = noisy              # has a stuck check
        self.last: object = None        # last good reading
        self.changed_us: int | None = None   # when it last changed
        self.good_us: int | None = None      # last good reading's time
        self.bad_us: int | None = None       # last fault's time (non-finite, range, gate)
        self.why: str | None = None          # what is wrong now; None: healthy
        self.seen = False               # the sensor has ever reported (a DVL-less world is never stale)


class SensorHealth:
    """Per-sensor health from the readings the estimator is handed. ``noisy``: the sensors whose noise
    model has them change at every sample (the stuck check runs on them)."""

    def __init__(self, noisy: dict[str, bool]):
        self._noisy = dict(noisy)
        self.reset()

    def reset(self) -> None:
        self._m = {name: _Monitor(self._noisy.get(name, False)) for name in STALE_S}
        self.texts: list[tuple[int, str]] = []     # (severity, text), drained by the core
        self.dropped = {name: 0 for name in STALE_S}   # readings refused, per sensor
        self._fs_acted = False
        self._next_us: float | None = None   # the next time `update` looks

    # ------------------------------------------------------------------ what the estimator tells
    def good(self, name: str, t: int, value) -> None:
        """A finite, in-range reading at time t (us)."""
        m = self._m[name]
        m.seen = True
        if value != m.last or m.changed_us is None:
            m.last, m.changed_us = value, t
        m.good_us = t

    def bad(self, name: str, t: int, why: str) -> None:
        """A reading refused (dropped): non-finite, out of range, refused by the gate."""
        m = self._m[name]
        m.seen = True
        self.dropped[name] += 1
        m.bad_us = t
        if m.why is None or m.why in ("stale", "stuck"):
            self._set(name, why)

    def screen(self, name: str, t: int, values, bound: float, nonzero: bool = False) -> bool:
        """Check one sensor's reading (a tuple): True if usable (and noted good), else noted bad."""
        for v in values:   # the frame's path: comparisons, False for NaN too
            if not -bound <= v <= bound:
                break
        else:
            if not nonzero or any(values):
                self.good(name, t, values)
                return True
        if not all(map(math.isfinite, values)):
            self.bad(name, t, "non-finite")
            return False
        if not all(-bound <= v <= bound for v in values) or (nonzero and not any(values)):
            self.bad(name, t, "out of range")
            return False
        self.good(name, t, values)
        return True

    # ------------------------------------------------------------------ the verdict, once per frame
    def update(self, t: int) -> None:
        """Stale and stuck at frame time t, and recoveries; transitions go to `texts`. Every
        CHECK_EVERY_S at most: the thresholds are 0.5 s and more (a refused reading is said at once)."""
        if self._next_us is not None and t < self._next_us:
            return
        self._next_us = t + CHECK_EVERY_S * USEC
        for name, m in self._m.items():
            if not m.seen:
                continue
            if m.bad_us is not None and t - m.bad_us < HEALTHY_S * USEC:
                why = m.why or "refused"     # a refused reading lately: what was said of it stands
            elif m.good_us is None or t - m.good_us > STALE_S[name] * USEC:
                why = "stale"
            elif m.noisy and m.changed_us is not None and t - m.changed_us >= STUCK_S * USEC:
                why = "stuck"
            else:
                why = None
            self._set(name, why)

    def _set(self, name: str, why: str | None) -> None:
        m = self._m[name]
        if why == m.why:
            return
        m.why = why
        if why is None:
            self.texts.append((NOTICE, f"{name} sensor healthy again"))
        else:
            severity = CRITICAL if name in DEPTH_SENSORS else WARNING
            self.texts.append((severity, f"{name} sensor unhealthy: {why}"))

    def healthy(self, name: str) -> bool:
        return self._m[name].why is None

    def why(self, name: str) -> str | None:
        return self._m[name].why

    @property
    def unhealthy_bits(self) -> int:
        """SYS_STATUS onboard_control_sensors_health bits to clear."""
        return sum(bit for name, bit in SYS_STATUS_BITS.items() if self._m[name].why is not None)

    def failsafe(self, enable: int, armed: bool, depth_mode: bool) -> str | None:
        """The sensor failsafe (FS_SENSOR_ENABLE): the text of its action when it acts now (once per
        loss of a depth sensor while armed in a mode that holds depth), else None."""
        lost = [n for n in DEPTH_SENSORS if self._m[n].why is not None]
        if not lost:
            self._fs_acted = False
            return None
        if self._fs_acted or not armed or not depth_mode or enable < FS_NEUTRAL:
            return None
        self._fs_acted = True
        return f"failsafe: {lost[0]} {self._m[lost[0]].why}: MANUAL, neutral"

    def get_state(self) -> dict:
        return {"m": {n: tuple(getattr(m, s) for s in _Monitor.__slots__) for n, m in self._m.items()},
                "texts": list(self.texts), "dropped": dict(self.dropped), "fs": self._fs_acted,
                "next": self._next_us}

    def set_state(self, state) -> None:
        for n, values in state["m"].items():
            for slot, v in zip(_Monitor.__slots__, values):
                setattr(self._m[n], slot, v)
        self.texts, self.dropped, self._fs_acted = list(state["texts"]), dict(state["dropped"]), state["fs"]
        self._next_us = state["next"]
