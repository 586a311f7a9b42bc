"""The whole ALT_HOLD control law: the selected depth controller on the stern planes, a heading hold on
the rudder and a speed hold on the propeller. No sockets, no MAVLink: the in-process comparison
(taipan.inprocess) and the autopilot process call the same ``DepthHold.step``.

Signs (Fossen, and Prestero's REMUS derivatives the vehicle scales from, N_uu_delta_r = M_uu_delta_s < 0):
delta_s > 0 pitches the nose down, delta_r > 0 yaws the nose to port (psi decreases). Gains and their
sources: docs/controllers.md "Heading and speed hold".
"""
from __future__ import annotations

import math
from typing import Mapping, NamedTuple

from autopilot.controllers import ControlOutput, DepthController, Param, _as_float, _as_floats
from autopilot.observation import Observation

PARAMS = (
    # Yaw mirrors pitch on a body of revolution: (Iz - N_rdot) r_dot = N_r r + N_delta delta_r with the
    # calibrated Iy, M_qdot, M_q, M_delta (DESIGN §3) gives r_dot = -2.71 r - 0.885 delta_r; with
    # delta_r = KP e + KD r the heading poles are -0.89 and -2.0 (docs/controllers.md).
    Param("HDG_KP", 2.0, lambda v: v >= 0.0, ">= 0", "heading pole placement, docs/controllers.md"),
    Param("HDG_KD", 0.2, lambda v: v >= 0.0, ">= 0", "heading pole placement, docs/controllers.md"),
    # rpm = cruise_rpm (1 + SPD_KP (u_ref - u) / u_ref): steady speed is proportional to rpm (thrust ~ n^2,
    # drag ~ u^2), so the feed-forward alone holds u_ref at trim; the P term halves a speed error's
    # steady-state effect without fighting the depth loop's transients.
    Param("SPD_KP", 0.5, lambda v: 0.0 <= v <= 5.0, "in [0, 5]", "choice, docs/controllers.md"),
)


# NamedTuples, not frozen dataclasses: two are built per control step, and a frozen dataclass costs
# several times a tuple to build (replay runs thousands of steps a second).
class Setpoint(NamedTuple):
    depth: float
    heading: float = 0.0


class DepthHoldOutput(NamedTuple):
    """What goes to the actuators, in physical units (the autopilot's other modes build one too)."""
    delta_s: float = 0.0  # commanded stern planes, rad, > 0 dives (the actuator saturates)
    delta_r: float = 0.0  # commanded rudder, rad
    rpm: float = 0.0      # commanded propeller speed
    sigma: float = 0.0    # depth controller internals, for telemetry and records
    u: float = 0.0


def wrap_pi(angle: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class DepthHold:
    """Depth controller + heading hold + speed hold at one control rate.

    ``params``/``set_param`` cover the depth controller's gains and this module's PARAMS together; a bad
    value raises ValueError and changes nothing. The only state is the depth controller's.
    """

    def __init__(self, controller: DepthController, cruise_rpm: float, cruise_speed: float,
                 **params: float):
        self.controller = controller
        self.cruise_rpm = _as_float("cruise_rpm", cruise_rpm)
        self.cruise_speed = _as_float("cruise_speed", cruise_speed)
        if self.cruise_rpm <= 0.0 or self.cruise_speed <= 0.0:
            raise ValueError("cruise_rpm and cruise_speed must be > 0")
        self._specs = {p.name: p for p in PARAMS}
        self._params = {p.name: p.default for p in PARAMS}
        self.set_params(params)

    @property
    def params(self) -> dict[str, float]:
        return {**self.controller.params, **self._params}

    def set_param(self, name: str, value: float) -> None:
        self.set_params({name: value})

    def set_params(self, values: Mapping[str, float]) -> None:
        own = {k: v for k, v in values.items() if k in self._specs}
        candidate = dict(self._params)
        for name, value in own.items():
            v = _as_float(name, value)
            if not self._specs[name].check(v):
                raise ValueError(f"depth hold: {name} = {v} refused: must be {self._specs[name].rule}")
            candidate[name] = v
        # The controller validates the rest (unknown names included) before anything is stored.
        self.controller.set_params({k: v for k, v in values.items() if k not in self._specs})
        self._params = candidate

    def get_state(self) -> dict:
        return self.controller.get_state()

    def set_state(self, state: Mapping) -> None:
        self.controller.set_state(state)

    def reset(self) -> None:
        self.controller.reset()

    def rudder(self, psi: float, r: float, heading: float) -> float:
        """Heading hold: PD on the wrapped heading error (positive rudder turns to port)."""
        psi, r, heading = _as_floats(("psi", "r", "heading"), (psi, r, heading))
        return self._params["HDG_KP"] * wrap_pi(psi - heading) + self._params["HDG_KD"] * r

    def propeller(self, u: float) -> float:
        """Speed hold on the cruise speed: cruise-rpm feed-forward plus a small P on the speed error."""
        error = (self.cruise_speed - _as_float("u", u)) / self.cruise_speed
        return self.cruise_rpm * (1.0 + self._params["SPD_KP"] * error)

    def step(self, obs: Observation, setpoint: Setpoint) -> DepthHoldOutput:
        # Rudder and propeller first: they validate their inputs, so a bad observation raises before the
        # depth controller's integrators move.
        delta_r = self.rudder(obs.yaw, obs.r, setpoint.heading)
        rpm = self.propeller(obs.u)
        out: ControlOutput = self.controller.step((obs.w, obs.q, obs.pitch, obs.depth), setpoint.depth)
        return DepthHoldOutput(out.delta_s, delta_r, rpm, out.sigma, out.u)
