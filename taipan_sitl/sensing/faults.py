"""Fault injection, as ArduPilot's SITL does it with its SIM_* parameters: a sensor that freezes, reads
NaN, jumps or drifts, a DVL that goes silent, IMU bias steps, a magnetometer offset, a fin stuck at an
angle, the propeller lost.

Each fault is one SIM_* parameter (FAULTS below: name, unit, what a value means; 0 is "no fault"). They
are set two ways, both deterministic in lockstep:

- a schedule, from `taipan-sitl --fault NAME[=VALUE]@T[+DURATION]` (and `taipan run --fault`) or a world
  file's `[faults] schedule`: SIM_<NAME> = VALUE from simulation time T (s) to T + DURATION (then back to 0;
  no duration: to the end). NAME is the parameter without `SIM_`, any case (`baro_freeze@50`,
  `fin_stuck=2@30+10`, `gyr_bias_y=0.5@20`); VALUE defaults to the fault's `default`.
- at run time, a PARAM_SET on the sim link (the autopilot relays its own SIM_* parameters, set by the
  vehicle's owner on the GCS link: docs/faults.md). It takes effect at the first frame sampled after it
  arrives, so the same messages in the same order give the same log.

`FaultySensors` wraps a `taipan_sitl.sensing.sensors.SensorSuite` (same `sample`), changing its samples after
they are drawn, so a fault never changes a random draw: the run before it is bit for bit the run without it.
`actuate` changes the command the model integrates. The model and the sensor models know nothing of this.
"""
from __future__ import annotations

import math
import re
from typing import NamedTuple

# The catalogue (names, units, ranges) is the sim link's: the autopilot hosts the same parameters.
from taipan_link.sim_faults import FAULTS, FaultError, check_value, param_name  # noqa: F401
from taipan_sitl.sensing.time_units import USEC


_SPEC = re.compile(r"^([A-Za-z_0-9]+)(?:=([^@]+))?@([^+]+)(?:\+(.+))?$")


class Entry(NamedTuple):
    param: str
    value: float
    start_us: int
    end_us: int | None   # None: to the end of the run

    def text(self) -> str:
        """The canonical `NAME=VALUE@T[+DURATION]` (what a run record keeps)."""
        tail = "" if self.end_us is None else f"+{(self.end_us - self.start_us) / USEC:g}"
        return f"{self.param[4:].lower()}={self.value!r}@{self.start_us / USEC:g}{tail}"


def parse_entry(text: str) -> Entry:
    """`NAME[=VALUE]@T[+DURATION]` -> Entry; FaultError naming what is wrong."""
    m = _SPEC.match(text.strip()) if isinstance(text, str) else None
    if m is None:
        raise FaultError(f"fault {text!r}: expected NAME[=VALUE]@T[+DURATION] (e.g. baro_freeze@50)")
    param = param_name(m.group(1))
    value = check_value(param, FAULTS[param].default if m.group(2) is None else m.group(2))
    try:
        start = float(m.group(3))
        duration = None if m.group(4) is None else float(m.group(4))
    except ValueError:
        raise FaultError(f"fault {text!r}: the time and duration are seconds") from None
    if not (math.isfinite(start) and 0.0 <= start <= 1e9):
        raise FaultError(f"fault {text!r}: time {start:g} s must be within [0, 1e9]")
    if duration is not None and not (math.isfinite(duration) and 0.0 < duration <= 1e9):
        raise FaultError(f"fault {text!r}: duration {duration:g} s must be > 0")
    start_us = round(start * USEC)
    return Entry(param, value, start_us, None if duration is None else start_us + round(duration * USEC))


def parse_schedule(items) -> tuple[Entry, ...]:
    return tuple(sorted((parse_entry(t) for t in items), key=lambda e: (e.start_us, e.param)))


class Faults:
    """The SIM_* values in force, from the schedule and the run-time sets; `at(t)` moves to frame time t."""

    def __init__(self, schedule: tuple[Entry, ...] = ()):
        self.schedule = tuple(schedule)
        self.values = {name: 0.0 for name in FAULTS}
        self.set_at_us = {name: 0 for name in FAULTS}   # when each value was set (the drift's start)
        self._pending: list[tuple[str, float]] = []     # run-time sets, applied at the next frame
        self._events = sorted([(e.start_us, 1, i) for i, e in enumerate(self.schedule)]
                              + [(e.end_us, 0, i) for i, e in enumerate(self.schedule) if e.end_us is not None])
        self._next = 0
        self.active = False                              # any fault set: the fast path when not

    def set(self, name: str, value) -> tuple[str, float]:
        """A run-time set (PARAM_SET): checked now, in force from the next frame; FaultError if refused."""
        param = param_name(name)
        v = check_value(param, value)
        self._pending.append((param, v))
        return param, v

    def at(self, t_us: int) -> list[str]:
        """Bring the values to frame time t (non-decreasing); what changed, as texts for a STATUSTEXT."""
        changed = []
        events = self._events
        while self._next < len(events) and events[self._next][0] <= t_us:
            _, starting, i = events[self._next]
            self._next += 1
            e = self.schedule[i]
            changed.append(self._put(e.param, e.value if starting else 0.0, t_us))
        for param, v in self._pending:
            changed.append(self._put(param, v, t_us))
        self._pending.clear()
        if changed:
            self.active = any(self.values.values())
        return changed

    def _put(self, param: str, value: float, t_us: int) -> str:
        self.values[param] = value
        self.set_at_us[param] = t_us
        return f"fault {param} = {value:g} at {t_us / USEC:.2f} s"

    def actuate(self, command, fin_limit_rad: float):
        """The command the model integrates: `command` itself without an actuator fault."""
        v = self.values
        stuck, prop = int(v["SIM_FIN_STUCK"]), v["SIM_PROP_FAIL"]
        if not (stuck or prop):
            return command
        out = command.copy()
        angle = max(-fin_limit_rad, min(fin_limit_rad, math.radians(v["SIM_FIN_DEG"])))
        if stuck & 1:
            out[0] = angle
        if stuck & 2:
            out[1] = angle
        if prop:
            out[2] = 0.0
        return out


class FaultySensors:
    """A SensorSuite whose samples pass through the faults in force (same `sample` and attributes)."""

    def __init__(self, suite, faults: Faults, on_change=None):
        self.suite = suite
        self.faults = faults
        self._on_change = on_change          # called with each change's text (the SITL's STATUSTEXT)
        env = suite.config.params["environment"]
        self._rho_g = env["water_density"] * env["gravity"]
        self._held: tuple[float, float] | None = None   # the pressure a frozen sensor repeats

    def __getattr__(self, name):
        return getattr(self.suite, name)

    def sample(self, time_usec: int, *args, **kwargs):
        s = self.suite.sample(time_usec, *args, **kwargs)
        for text in self.faults.at(time_usec):
            if self._on_change is not None:
                self._on_change(text)
        f = self.faults
        if not f.active:
            self._held = None
            return s
        v = f.values
        changes: dict[str, object] = {}
        pa, pd = s.pressure_pa, s.pressure_depth
        if v["SIM_BARO_FREEZE"]:
            if self._held is None:
                self._held = (pa, pd)
            pa, pd = self._held
        else:
            self._held = None
        head = v["SIM_BARO_GLITCH"] + v["SIM_BARO_DRIFT"] * (time_usec - f.set_at_us["SIM_BARO_DRIFT"]) / USEC
        if head:
            pa, pd = pa + self._rho_g * head, pd + head
        if v["SIM_BARO_NAN"]:
            pa = pd = math.nan
        if (pa, pd) != (s.pressure_pa, s.pressure_depth):
            changes.update(pressure_pa=pa, pressure_depth=pd)
        gyro = tuple(g + math.radians(v[f"SIM_GYR_BIAS_{a}"]) for g, a in zip(s.gyro, "XYZ"))
        accel = tuple(x + v[f"SIM_ACC_BIAS_{a}"] for x, a in zip(s.accel, "XYZ"))
        mag = tuple(x + v[f"SIM_MAG_OFS_{a}"] / 1000.0 for x, a in zip(s.mag, "XYZ"))
        for name, new, old in (("gyro", gyro, s.gyro), ("accel", accel, s.accel), ("mag", mag, s.mag)):
            if new != old:
                changes[name] = new
        if v["SIM_DVL_FAIL"]:
            changes["dvl_updated"] = False
        return s._replace(**changes) if changes else s
