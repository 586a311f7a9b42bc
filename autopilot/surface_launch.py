"""Leaving the surface: a dive from rest at the surface, and why it is slow.

At the surface the stern planes are the only pitch-down moment and their lift goes with u^2; the
hull, awash, has its waterplane's restoring moment besides BG. A vehicle that floated with the propeller
off has lost its speed (0.16 m/s through the water after 200 s in the realistic world), and the speed hold,
feed-forward RPM_CRUISE plus SPD_KP on the error, rebuilds it on the surge time constant (10.8 s for a
20 % rpm step): measured, 38.6 s from arming to 0.5 m, of which about 30 s to regain 1 m/s and 10 s to
dive at speed (the dive from a trimmed start at 1 m/s takes 10 s). The physics is right; the slowness is
the autopilot's choice of rpm.

So, while the vehicle is at the surface (estimated depth < SURFACE_DEPTH) in a mode that holds a depth
of at least DIVE_MIN_SETPOINT and its speed through the water is below LAUNCH_SPEED_FRACTION of the
cruise speed, the propeller runs at RPM_MAX: 19.8 s to 0.5 m from the same float (thrust ~ rpm^2, 2.3
times the cruise thrust at 1525 rpm). A STATUSTEXT says so at once and every REPORT_S while it lasts,
with the speed, and when the vehicle has left the surface.

The speed is not measured at the surface (the DVL has no bottom lock above its minimum depth, and its
last value is stale), so it is a propeller model: the steady speed is proportional to rpm (thrust ~ n^2,
drag ~ u^2: SPD_CRUISE at RPM_CRUISE) and the speed follows it with the surge time constant TAU_S,
from SPD_CRUISE at the first frame (the simulator starts trimmed at cruise speed; a start from rest
is seen after TAU_S of propeller off). A dive at speed, as every run's start, is not changed. The same
model is the speed hold's speed through the water wherever no water track measures it (autopilot.core).
"""
from __future__ import annotations

import math

from autopilot.estimation.observation import USEC

SURFACE_DEPTH = 0.3          # m: the hull (d = 0.183 m) near or out of the water; the DVL locks from 0.2 m
DIVE_MIN_SETPOINT = 0.5      # m: a setpoint to dive to, not to hold at the surface
LAUNCH_SPEED_FRACTION = 0.9  # below 0.9 SPD_CRUISE the fins lack 19 % of their moment (u^2)
TAU_S = 10.8                 # s: TaipanModel's surge answer to a 20 % rpm step, 63 % (docs/estimator.md)
REPORT_S = 10.0


class SurfaceLaunch:
    """The propeller model's speed and the launch's state; `step` once per control step."""

    def __init__(self):
        self.speed: float | None = None   # modelled speed through the water, m/s
        self._t: int | None = None
        self._since: int | None = None    # launching since
        self._said: int | None = None

    def model_speed(self, params) -> float:
        """The propeller model's speed through the water now (SPD_CRUISE before the first step)."""
        return params.get("SPD_CRUISE") if self.speed is None else self.speed

    def step(self, t_us: int, command, depth: float | None, depth_ref: float, diving: bool, params):
        """(command, texts): the command with the propeller at RPM_MAX while launching, and what to say;
        then the speed model moves on with the rpm applied."""
        cruise, rpm_cruise = params.get("SPD_CRUISE"), params.get("RPM_CRUISE")
        if self.speed is None:
            self.speed = cruise
        texts = []
        surfaced = depth is not None and depth < SURFACE_DEPTH
        if diving and surfaced and depth_ref >= DIVE_MIN_SETPOINT and (
                self._since is not None or self.speed < LAUNCH_SPEED_FRACTION * cruise):
            if self._since is None:
                self._since = t_us
            if self._said is None or t_us - self._said >= REPORT_S * USEC:
                self._said = t_us
                texts.append(f"surface: full rpm to dive, u {self.speed:.2f} m/s, "
                             f"{(t_us - self._since) / USEC:.0f} s")
            command = command._replace(rpm=params.get("RPM_MAX"))
        elif self._since is not None:
            if not surfaced:
                texts.append(f"left the surface after {(t_us - self._since) / USEC:.1f} s")
            self._since = self._said = None
        if self._t is not None and t_us > self._t:
            target = cruise * max(command.rpm, 0.0) / rpm_cruise
            self.speed += (target - self.speed) * (1.0 - math.exp(-(t_us - self._t) / USEC / TAU_S))
        self._t = t_us
        return command, texts
