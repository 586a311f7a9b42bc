"""Integral variants of the paper's laws (docs/controllers.md "Integral variants"): pid, smc_i,
twisting_i, supertwisting_i, each the paper's law plus xi = integral of z - z_d, with conditional
integration against the fin limit and a feed-forward of the reference's dive rate. The paper's classes
(autopilot.laws.paper_laws) are untouched; these subclass them."""
from __future__ import annotations

import math
from typing import Callable, Mapping, Sequence, cast

from autopilot.laws.paper_laws import (_STEP_INPUTS, FLOAT, SURFACE_PARAMS, ControlOutput, Param, PDController,
                                  SlidingController, SMCTanh, SuperTwisting, Twisting, _any, _as_floats,
                                  _nonneg, sigma_trend, super_twisting_terms, twisting_rate)

# autopilot.laws.design.smc_integral_design on taipan2003's depth-plane linearisation
# (taipan_sitl.dynamics.linearize, ideal fins): poles [0, -0.4, -0.5, -0.6, -0.7] of the model augmented with
# xi, S scaled to the paper design's S^T B = +2.353 (tests/test_integral.py recomputes both).
INTEGRAL_K = (4.73504, 1.56614, 0.17535, 0.12517, 0.0)
INTEGRAL_S = (0.66627, -2.88032, -3.84906, 2.00388, 0.29456)
# autopilot.laws.design.pid_integral_gains with the paper's pitch gains (swapped order): the depth and
# integral gains of the largest decay rate, two pairs at -0.578 +- 0.484j (damping 0.77) and -6.81 (the
# paper's G1 = 2 alone with an integral reaches only -0.056; tests/test_integral.py recomputes both).
PID_G1_DEFAULT, PID_KI_DEFAULT = 11.2257, 3.2807

# autopilot.laws.design.steady_dive on the same linearisation: w, theta and delta_s per m/s of steady dive.
DIVE_PER_RATE = (-0.29437, -1.29437, 2.47237)

PID_XI_SIGN = -1.0   # PID_KI >= 0: more xi, less delta

# taipan.design.limit_cycles.derived_sti_lambda on taipan2003 (the paper's W, rho, sigma0, the realistic
# world's 20 ms and light trim): the largest root-term gain whose predicted limit cycle moves the fin at
# no more than half the servo's rate limit (docs/controllers.md "Super-Twisting's own lambda";
# tests/test_limit_cycles.py recomputes it).
STI_LAMBDA_DEFAULT = 0.46

FIN_MAX_PARAM = Param("FIN_MAX_DEG", 20.0, lambda v: 1.0 <= v <= 60.0, "in [1, 60]",
                      "taipan2003 fins.max_deg (MSS remus100.m +-20 deg, an assumption)")


FEED_FORWARD_PARAMS = tuple(
    Param(name, DIVE_PER_RATE[i], _any, "finite", "autopilot.laws.design.steady_dive, docs/controllers.md")
    for i, name in enumerate(("FF_W", "FF_THETA", "FF_FIN"))
)


def conditional_integral(xi, prev_cmd, z_err, xi_sign: float, fin_max: float, dt: float, ops=FLOAT):
    """xi + dt (z - z_d) unless the previous command was at or beyond +-fin_max and integrating would push
    it further out; floats or arrays over runs (autopilot.laws.batch_laws)."""
    if ops is FLOAT:
        if not (abs(prev_cmd) >= fin_max and xi_sign * z_err * prev_cmd > 0.0):
            xi += dt * z_err
        return xi
    held = (ops.abs(prev_cmd) >= fin_max) & (xi_sign * z_err * prev_cmd > 0.0)
    return ops.where(held, xi, xi + dt * z_err)


def feed_forward_inputs(p: Mapping[str, float], w, theta, rate):
    """(w, theta, fin) of the steady dive at the reference's rate: w and theta references subtracted from
    the state, the fin added to the command (DIVE_PER_RATE); floats or arrays."""
    return w - p["FF_W"] * rate, theta - p["FF_THETA"] * rate, p["FF_FIN"] * rate


def pid_command(p: Mapping[str, float], k_theta: float, k_q: float, q, theta, z_err, xi, feed_forward):
    return feed_forward - p["PID_G1"] * z_err - p["PID_KI"] * xi + k_theta * theta + k_q * q


def integral_sigma(p: Mapping[str, float], w, q, theta, z_err, xi):
    """sigma = S^T [w, q, theta, z - z_d, xi] of the integral surface; floats or arrays."""
    return (p["SMCI_S1"] * w + p["SMCI_S2"] * q + p["SMCI_S3"] * theta + p["SMCI_S4"] * z_err
            + p["SMCI_S5"] * xi)


def integral_nominal(p: Mapping[str, float], w, q, theta, z_err, xi):
    """-K [w, q, theta, z - z_d, xi]; floats or arrays."""
    return -(p["SMCI_K1"] * w + p["SMCI_K2"] * q + p["SMCI_K3"] * theta + p["SMCI_K4"] * z_err
             + p["SMCI_K5"] * xi)


def integral_xi_sign(p: Mapping[str, float]) -> float:
    """d delta / d xi's sign on the integral surface: -sgn(S5) (xi acts through sigma)."""
    return -1.0 if p["SMCI_S5"] >= 0.0 else 1.0


class IntegralAction:
    """Conditional integration of the depth error, tied to the fin limit.

    xi integrates z - z_d unless the previous command was at or beyond +-FIN_MAX and integrating would push
    it further out (xi_sign is the sign of d delta / d xi). A one-sample-old command, so the decision needs
    no second evaluation of the law (whose switching term is itself an integrator)."""

    # What the law it is mixed into has (paper_laws.DepthController and its _law).
    dt: float
    _params: dict[str, float]
    _state: dict[str, float | None]
    _law: Callable[..., ControlOutput]

    def step(self, x: Sequence[float], z_ref: float, z_rate_ref: float = 0.0) -> ControlOutput:
        """As DepthController.step, with the reference's dive rate: the steady dive it needs (w and theta
        references, a fin feed-forward; DIVE_PER_RATE) is subtracted from the state and added to the fin."""
        if len(x) != 4:
            raise ValueError(f"x must be [w, q, theta, z], got {len(x)} values")
        w, q, theta, z, z_ref, rate = _as_floats(_STEP_INPUTS + ("z_rate_ref",), (*x, z_ref, z_rate_ref))
        w, theta, fin = feed_forward_inputs(self._params, w, theta, rate)
        return self._law(w, q, theta, z - z_ref, fin)

    def fin_max(self) -> float:
        return math.radians(self._params["FIN_MAX_DEG"])

    def _integrate(self, z_err: float, xi_sign: float) -> float:
        return conditional_integral(self._state["xi"], self._state["cmd"], z_err, xi_sign, self.fin_max(), self.dt)


class PIDController(IntegralAction, PDController):
    """PD plus integral: delta_s = -PID_G1 (z - zd) - PID_KI xi + k_theta theta + k_q q, the paper's pitch
    gains (PD_G2, PD_G3, PD_SWAP_G23 shared with pd), its own depth gain."""

    NAME = "pid"
    STATE_KEYS = ("xi", "cmd")
    PARAMS = PDController.PARAMS[1:] + (
        Param("PID_G1", PID_G1_DEFAULT, _nonneg, ">= 0",
              "autopilot.laws.design.pid_integral_gains (fastest slowest pole), docs/controllers.md"),
        Param("PID_KI", PID_KI_DEFAULT, _nonneg, ">= 0",
              "autopilot.laws.design.pid_integral_gains (fastest slowest pole), docs/controllers.md"),
        FIN_MAX_PARAM,
    ) + FEED_FORWARD_PARAMS

    def _law(self, w, q, theta, z_err, feed_forward=0.0):
        xi = self._integrate(z_err, PID_XI_SIGN)
        k_theta, k_q = self.pitch_gains()
        delta = pid_command(self._params, k_theta, k_q, q, theta, z_err, xi, feed_forward)
        self._state = {"xi": xi, "cmd": delta}
        return ControlOutput(delta, 0.0, 0.0)


INTEGRAL_SURFACE_PARAMS = tuple(
    Param(f"SMCI_K{i + 1}", INTEGRAL_K[i], _any, "finite",
          "autopilot.laws.design.smc_integral_design, delta = -K [x, xi]") for i in range(5)
) + tuple(
    Param(f"SMCI_S{i + 1}", INTEGRAL_S[i], _any, "finite",
          "autopilot.laws.design.smc_integral_design, S^T B = paper's") for i in range(5)
)


class IntegralSliding(IntegralAction, SlidingController):
    """delta_s = -K [x_err, xi] + u with sigma = S^T [w, q, theta, z - zd, xi] (integral sliding surface).

    On the linear model sigma_dot = (S^T B) u as for the paper's surface; on sigma = 0 the depth error
    obeys the poles -0.4..-0.7, and since xi_dot = z - zd an equilibrium has z = zd whatever constant
    force or moment holds it there. xi acts through sigma (K5 = 0): increasing xi raises sigma, which the
    switching term opposes, so d delta / d xi has the sign of -S5."""

    def _law(self, w, q, theta, z_err, feed_forward=0.0):
        p = self._params
        xi = self._integrate(z_err, integral_xi_sign(p))
        sigma = integral_sigma(p, w, q, theta, z_err, xi)
        nominal = integral_nominal(p, w, q, theta, z_err, xi)
        u = self._switching(sigma)
        delta = feed_forward + nominal + u
        self._state = {**self._state, "xi": xi, "cmd": delta}
        return ControlOutput(delta, sigma, u)


class SMCTanhIntegral(IntegralSliding, SMCTanh):
    """smc on the integral surface: u = -eta tanh(sigma / phi), the paper's eta and phi."""

    NAME = "smc_i"
    STATE_KEYS = ("xi", "cmd")
    PARAMS = (INTEGRAL_SURFACE_PARAMS + SMCTanh.PARAMS[len(SURFACE_PARAMS):] + (FIN_MAX_PARAM,)
              + FEED_FORWARD_PARAMS)


class TwistingIntegral(IntegralSliding, Twisting):
    """twisting on the integral surface; Levant's anti-windup band is the fin limit, not 1 rad."""

    NAME = "twisting_i"
    STATE_KEYS = ("xi", "cmd", "u", "prev_sigma")
    PARAMS = (INTEGRAL_SURFACE_PARAMS + Twisting.PARAMS[len(SURFACE_PARAMS):] + (FIN_MAX_PARAM,)
              + FEED_FORWARD_PARAMS)

    def _switching(self, sigma):
        trend = sigma_trend(sigma, self._state["prev_sigma"])
        u = cast(float, self._state["u"])   # a float: only prev_sigma is ever None
        u += self.dt * twisting_rate(u, sigma, trend, self._params["TW_VM"], self._params["TW_VMAX"],
                                     self.fin_max())
        self._state = {**self._state, "u": u, "prev_sigma": sigma}
        return u


class SuperTwistingIntegral(IntegralSliding, SuperTwisting):
    """super-twisting on the integral surface; Levant's anti-windup band is the fin limit, not 1 rad."""

    NAME = "supertwisting_i"
    STATE_KEYS = ("xi", "cmd", "u1")
    # Its own root-term gain (the paper's ST_LAMBDA stays the paper law's): W, rho, sigma0 are shared.
    PARAMS = (INTEGRAL_SURFACE_PARAMS
              + tuple(p for p in SuperTwisting.PARAMS[len(SURFACE_PARAMS):] if p.name != "ST_LAMBDA")
              + (Param("STI_LAMBDA", STI_LAMBDA_DEFAULT, _nonneg, ">= 0",
                       "taipan.design.limit_cycles.derived_sti_lambda, docs/controllers.md"),
                 FIN_MAX_PARAM) + FEED_FORWARD_PARAMS)

    def _switching(self, sigma):
        p = self._params
        u1 = cast(float, self._state["u1"])   # a float: only prev_sigma is ever None
        u1_dot, u2 = super_twisting_terms(u1, sigma, p["ST_W"], p["STI_LAMBDA"], p["ST_RHO"], p["ST_SIGMA0"],
                                          self.fin_max())
        u1 += self.dt * u1_dot
        self._state = {**self._state, "u1": u1}
        return u1 + u2
