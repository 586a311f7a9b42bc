"""The whole ALT_HOLD control law: the selected depth controller on the stern planes, a heading hold on
the rudder and a speed hold on the propeller. No sockets, no MAVLink: the in-process comparison
(taipan.comparison.inprocess) and the autopilot process call the same ``DepthHold.step``.

Signs (Fossen, and Prestero's REMUS derivatives the vehicle scales from, N_uu_delta_r = M_uu_delta_s < 0):
delta_s > 0 pitches the nose down, delta_r > 0 yaws the nose to port (psi decreases). Gains and their
sources: docs/controllers.md "Heading and speed hold".
"""
from __future__ import annotations

import math
from typing import Mapping, NamedTuple

from autopilot.laws.integral_laws import IntegralAction
from autopilot.laws.paper_laws import FLOAT, ControlOutput, DepthController, Param, _as_float, _as_floats
from autopilot.estimation.observation import Observation

PARAMS = (
    # Yaw mirrors pitch on a body of revolution: (Iz - N_rdot) r_dot = N_r r + N_delta delta_r with the
    # calibrated Iy, M_qdot, M_q, M_delta (docs/model.md §2-3) gives r_dot = -2.71 r - 0.885 delta_r; with
    # delta_r = KP e + KD r the heading poles are -0.89 and -2.0 (docs/controllers.md).
    Param("HDG_KP", 2.0, lambda v: v >= 0.0, ">= 0", "heading pole placement, docs/controllers.md"),
    Param("HDG_KD", 0.2, lambda v: v >= 0.0, ">= 0", "heading pole placement, docs/controllers.md"),
    # rpm = cruise_rpm (1 + SPD_KP (u_ref - u) / u_ref): steady speed is proportional to rpm (thrust ~ n^2,
    # drag ~ u^2), so the feed-forward alone holds u_ref at trim; the P term halves a speed error's
    # steady-state effect without fighting the depth loop's transients.
    Param("SPD_KP", 0.5, lambda v: 0.0 <= v <= 5.0, "in [0, 5]", "choice, docs/controllers.md"),
    # Depth reference model (docs/controllers.md "Depth reference model"): a critically damped
    # second-order filter of the depth setpoint, its rate and acceleration clipped. Off for the paper's
    # laws by default (they are the paper's step response, bit for bit), on for the integral variants.
    Param("REF_MODE", 2.0, lambda v: v in (0.0, 1.0, 2.0), "0 off, 1 on, 2 on for the integral variants",
          "decision, docs/controllers.md"),
    # 0.1 m/s: 70 % of the steady dive rate at full stern plane (0.141 m/s at 20 deg on taipan2003's
    # linearisation), so a dive leaves 6 deg of fin for regulation and disturbances.
    Param("REF_W_MAX", 0.1, lambda v: 0.01 <= v <= 2.0, "in [0.01, 2] m/s",
          "steady dive at full fin, docs/controllers.md"),
    # 0.05 m/s^2: reaches REF_W_MAX in 2 s, the time constant of the paper surface's slowest pole (-0.5).
    Param("REF_A_MAX", 0.05, lambda v: 0.001 <= v <= 2.0, "in [0.001, 2] m/s^2",
          "slowest surface pole, docs/controllers.md"),
    # 0.4 rad/s, critically damped: the integral surface's slowest pole, so the reference never asks the
    # loop for a faster approach than it has.
    Param("REF_WN", 0.4, lambda v: 0.01 <= v <= 5.0, "in [0.01, 5] rad/s",
          "integral surface's slowest pole, docs/controllers.md"),
)

# The reference model's state: the setpoint shaped into z_r and its rate w_r (docs/controllers.md), which
# the law then tracks as its z_ref; "set" once started from the vehicle's depth.
REF_KEYS = ("shaped_z", "shaped_w", "shaped_set")


# NamedTuples, not frozen dataclasses: two are built per control step, and a frozen dataclass costs
# several times a tuple to build (replay runs thousands of steps a second).
class Setpoint(NamedTuple):
    depth: float
    heading: float = 0.0
    speed: float | None = None   # m/s; None: the cruise speed (AUTO's DO_CHANGE_SPEED sets another)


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


def reference_step(p: Mapping[str, float], dt: float, z_r, w_r, depth, ops=FLOAT):
    """One forward-Euler step of the depth reference model towards ``depth``: the new (z_r, w_r), floats
    or arrays over runs (autopilot.laws.batch_laws)."""
    wn, a_max, w_max = p["REF_WN"], p["REF_A_MAX"], p["REF_W_MAX"]
    accel = ops.maximum(-a_max, ops.minimum(a_max, wn * wn * (depth - z_r) - 2.0 * wn * w_r))
    w_r = ops.maximum(-w_max, ops.minimum(w_max, w_r + dt * accel))
    return z_r + dt * w_r, w_r


def heading_command(p: Mapping[str, float], psi, r, heading):
    """The rudder of the heading hold, floats or arrays over runs (autopilot.laws.batch_laws)."""
    return p["HDG_KP"] * wrap_pi(psi - heading) + p["HDG_KD"] * r


def speed_command(p: Mapping[str, float], cruise_rpm: float, cruise_speed: float, u, speed=None):
    """The propeller of the speed hold on the cruise speed (or ``speed``, a float > 0), floats or arrays
    over runs: rpm feed-forward plus a small P on the speed error. Steady speed is proportional to rpm
    (thrust ~ n^2, drag ~ u^2), so the feed-forward of another speed is the cruise rpm scaled by
    speed / cruise speed."""
    if speed is None:
        error = (cruise_speed - u) / cruise_speed
        return cruise_rpm * (1.0 + p["SPD_KP"] * error)
    error = (speed - u) / speed
    return cruise_rpm * speed / cruise_speed * (1.0 + p["SPD_KP"] * error)


class DepthHold:
    """Depth controller + heading hold + speed hold at one control rate.

    ``params``/``set_param`` cover the depth controller's gains and this module's PARAMS together; a bad
    value raises ValueError and changes nothing. The state is the depth controller's and, when it is on,
    the depth reference model's (z_r, its rate): the controller then tracks z_r, not the setpoint.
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
        self._reset_reference()
        self.set_params(params)

    @property
    def params(self) -> dict[str, float]:
        return {**self.controller.params, **self._params}

    @property
    def reference_on(self) -> bool:
        mode = self._params["REF_MODE"]
        return mode == 1.0 or (mode == 2.0 and isinstance(self.controller, IntegralAction))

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
        was_on = self.reference_on
        self._params = candidate
        if self.reference_on != was_on:
            self._reset_reference()   # switched on: start from the vehicle's depth at the next step

    # --- state: the controller's, plus the reference model's when it is on --------------------------
    def _reset_reference(self) -> None:
        self._shaped_z, self._shaped_w, self._shaped_set = 0.0, 0.0, False

    def get_state(self) -> dict:
        state = self.controller.get_state()
        if self.reference_on:
            state.update(shaped_z=self._shaped_z, shaped_w=self._shaped_w, shaped_set=float(self._shaped_set))
        return state

    def set_state(self, state: Mapping) -> None:
        """The reference keys are optional (a state taken with the reference off leaves it to start
        afresh); the rest is the controller's, checked by it."""
        own = {k: _as_float(k, state[k]) for k in REF_KEYS if k in state}
        if own and set(own) != set(REF_KEYS):
            raise ValueError(f"depth hold: reference state needs all of {REF_KEYS}, got {sorted(own)}")
        self.controller.set_state({k: v for k, v in state.items() if k not in REF_KEYS})
        if own:
            self._shaped_z, self._shaped_w, self._shaped_set = own["shaped_z"], own["shaped_w"], bool(own["shaped_set"])
        else:
            self._reset_reference()

    def reset(self) -> None:
        self.controller.reset()
        self._reset_reference()

    def reference(self, z: float, depth: float) -> tuple[float, float]:
        """One step of the depth reference model towards ``depth``; (z_r, z_r rate). Starts at the
        vehicle's depth z, at rest, on the first step after a reset."""
        if not self._shaped_set:
            self._shaped_z, self._shaped_w, self._shaped_set = z, 0.0, True
        self._shaped_z, self._shaped_w = reference_step(self._params, self.controller.dt, self._shaped_z,
                                                        self._shaped_w, depth)
        return self._shaped_z, self._shaped_w

    def rudder(self, psi: float, r: float, heading: float) -> float:
        """Heading hold: PD on the wrapped heading error (positive rudder turns to port)."""
        psi, r, heading = _as_floats(("psi", "r", "heading"), (psi, r, heading))
        return heading_command(self._params, psi, r, heading)

    def propeller(self, u: float, speed: float | None = None) -> float:
        """Speed hold on the cruise speed (or ``speed``, m/s > 0): speed_command."""
        if speed is not None:
            speed = _as_float("speed", speed)
            if speed <= 0.0:
                raise ValueError(f"speed {speed} must be > 0")
        return speed_command(self._params, self.cruise_rpm, self.cruise_speed, _as_float("u", u), speed)

    def step(self, obs: Observation, setpoint: Setpoint) -> DepthHoldOutput:
        # Rudder and propeller first: they validate their inputs, so a bad observation raises before the
        # depth controller's integrators move.
        delta_r = self.rudder(obs.yaw, obs.r, setpoint.heading)
        # The speed through the water (docs/estimator.md "Speed through the water"): the fins' lift and the
        # hull's drag go with it; an observation without one holds its u.
        rpm = self.propeller(obs.u if obs.u_water is None else obs.u_water, setpoint.speed)
        depth = setpoint.depth
        if self.reference_on:
            # Checked before the reference moves, so a bad observation changes no state.
            *_, z, depth = _as_floats(("w", "q", "pitch", "depth", "setpoint"),
                                      (obs.w, obs.q, obs.pitch, obs.depth, depth))
            depth, rate = self.reference(z, depth)
            if isinstance(self.controller, IntegralAction):
                out: ControlOutput = self.controller.step((obs.w, obs.q, obs.pitch, obs.depth), depth, rate)
            else:   # REF_MODE 1 on a paper law: the reference's depth only (the paper's laws take no rate)
                out = self.controller.step((obs.w, obs.q, obs.pitch, obs.depth), depth)
        else:
            out = self.controller.step((obs.w, obs.q, obs.pitch, obs.depth), depth)
        return DepthHoldOutput(out.delta_s, delta_r, rpm, out.sigma, out.u)
