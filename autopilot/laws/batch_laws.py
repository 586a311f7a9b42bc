"""The ALT_HOLD law over N runs at once: numpy arrays in, arrays out, for Monte Carlo campaigns.

`BatchDepthHold` is built from a scalar `DepthHold` (whose parameters are validated as usual) and steps N
independent copies of it, one per run, each from its reset state: the depth controller's state and the
depth reference model's become arrays. Every equation is the scalar law's own function
(autopilot.laws.paper_laws, autopilot.laws.integral_laws, autopilot.laws.depth_hold) called with ARRAY instead
of the float operations, so there is one source for each law's arithmetic; tests/test_batch_laws.py checks
that N scalar laws and one batched law give the same numbers bit for bit. No sockets, no numba.
"""
from __future__ import annotations

import math

import numpy as np

from autopilot.laws.depth_hold import DepthHold, heading_command, reference_step, speed_command
from autopilot.laws.integral_laws import (PID_XI_SIGN, IntegralAction, IntegralSliding, PIDController,
                                     conditional_integral, feed_forward_inputs, integral_nominal, integral_sigma,
                                     integral_xi_sign, pid_command)
from autopilot.laws.paper_laws import (U_LIMIT, PDController, SMCSign, SMCTanh, SuperTwisting, Twisting,
                                  pd_command, sigma_trend, smc_tanh_switching, super_twisting_terms,
                                  surface_nominal, surface_sigma, twisting_rate)


def _tanh(x: np.ndarray) -> np.ndarray:
    # libm's tanh element by element: numpy's SIMD tanh differs from math.tanh by an ulp on about a
    # quarter of the values, and a batched run must be the scalar run, bit for bit.
    return np.fromiter(map(math.tanh, x.tolist()), dtype=float, count=x.size)


def _power(base: np.ndarray, exponent: float) -> np.ndarray:
    # FloatOps.power's two branches: IEEE sqrt is correctly rounded in numpy's SIMD kernels as in libm;
    # numpy's power is not (its AVX-512 kernel differs from libm's pow in the last bit), so any other
    # exponent is libm's pow element by element, as _tanh.
    if exponent == 0.5:
        return np.sqrt(base)
    return np.fromiter((math.pow(b, exponent) for b in base.tolist()), dtype=float, count=base.size)


class ArrayOps:
    """The float operations of autopilot.laws.paper_laws.FloatOps, element by element over runs."""
    sgn = staticmethod(np.sign)          # sgn(0) = 0, as paper_laws.sgn
    tanh = staticmethod(_tanh)
    abs = staticmethod(np.abs)
    minimum = staticmethod(np.minimum)
    maximum = staticmethod(np.maximum)
    where = staticmethod(np.where)
    power = staticmethod(_power)


ARRAY = ArrayOps()

BATCHED = ("pd", "smc", "smc_sign", "twisting", "supertwisting", "pid", "smc_i", "twisting_i", "supertwisting_i")


class BatchDepthHold:
    """N copies of ``hold`` (its controller's parameters, its heading and speed holds, its depth reference
    model when on), each from its reset state. ``step`` takes arrays of shape (N,) and returns
    (delta_s, delta_r, rpm, sigma, u)."""

    def __init__(self, hold: DepthHold, n: int):
        if hold.controller.NAME not in BATCHED:
            raise ValueError(f"no batched form of controller {hold.controller.NAME!r}; batched: {', '.join(BATCHED)}")
        self.hold, self.n = hold, int(n)
        self.controller = hold.controller
        self.p = hold.params
        self.dt = self.controller.dt
        self.reset()

    def reset(self) -> None:
        zeros = np.zeros(self.n)
        self.u = zeros.copy()          # twisting's u, super-twisting's u1
        self.prev_sigma = None         # twisting: no previous sample after a reset (all runs step together)
        self.xi, self.cmd = zeros.copy(), zeros.copy()   # the integral variants' xi and previous command
        # the depth reference model's (z_r, w_r), set on the first step
        self.ref: tuple[np.ndarray, np.ndarray] | None = None

    def step(self, w, q, theta, z, psi, r, u, depth, heading=0.0):
        delta_r = heading_command(self.p, psi, r, heading)
        rpm = speed_command(self.p, self.hold.cruise_rpm, self.hold.cruise_speed, u)
        if not self.hold.reference_on:
            delta_s, sigma, switch = self._law(w, q, theta, z - depth)
        else:
            if self.ref is None:       # DepthHold.reference: starts at the vehicle's depth, at rest
                self.ref = (np.array(z, dtype=float), np.zeros(self.n))
            z_r, w_r = self.ref
            self.ref = reference_step(self.p, self.dt, z_r, w_r, depth, ARRAY)
            z_r, rate = self.ref
            if isinstance(self.controller, IntegralAction):
                w, theta, fin = feed_forward_inputs(self.p, w, theta, rate)
                delta_s, sigma, switch = self._law(w, q, theta, z - z_r, fin)
            else:
                delta_s, sigma, switch = self._law(w, q, theta, z - z_r)
        return delta_s, delta_r, rpm, sigma, switch

    def _law(self, w, q, theta, z_err, feed_forward=0.0):
        c, p = self.controller, self.p
        fin_max = math.radians(p["FIN_MAX_DEG"]) if isinstance(c, IntegralAction) else None
        if isinstance(c, PDController):
            k_theta, k_q = c.pitch_gains()
            zero = np.zeros(self.n)
            if isinstance(c, PIDController):
                assert fin_max is not None      # an IntegralAction's
                self.xi = conditional_integral(self.xi, self.cmd, z_err, PID_XI_SIGN, fin_max, self.dt, ARRAY)
                self.cmd = pid_command(p, k_theta, k_q, q, theta, z_err, self.xi, feed_forward)
                return self.cmd, zero, zero
            return pd_command(p["PD_G1"], k_theta, k_q, q, theta, z_err), zero, zero
        if isinstance(c, IntegralSliding):
            assert fin_max is not None          # an IntegralAction's
            self.xi = conditional_integral(self.xi, self.cmd, z_err, integral_xi_sign(p), fin_max, self.dt, ARRAY)
            sigma = integral_sigma(p, w, q, theta, z_err, self.xi)
            nominal = integral_nominal(p, w, q, theta, z_err, self.xi)
        else:
            sigma = surface_sigma(p, w, q, theta, z_err)
            nominal = surface_nominal(p, w, q, theta, z_err)
        limit = U_LIMIT if fin_max is None else fin_max   # Levant's band: the fin limit in the variants
        if isinstance(c, SMCTanh):
            u = smc_tanh_switching(sigma, p["SMC_ETA"], p["SMC_PHI"], ARRAY)
        elif isinstance(c, SMCSign):
            u = -p["SMC_ETA"] * ARRAY.sgn(sigma)
        elif isinstance(c, Twisting):
            trend = sigma_trend(sigma, self.prev_sigma, ARRAY)
            self.u = self.u + self.dt * twisting_rate(self.u, sigma, trend, p["TW_VM"], p["TW_VMAX"], limit, ARRAY)
            self.prev_sigma = sigma
            u = self.u
        elif isinstance(c, SuperTwisting):
            lam = p["STI_LAMBDA"] if isinstance(c, IntegralSliding) else p["ST_LAMBDA"]
            u1_dot, u2 = super_twisting_terms(self.u, sigma, p["ST_W"], lam, p["ST_RHO"],
                                              p["ST_SIGMA0"], limit, ARRAY)
            self.u = self.u + self.dt * u1_dot
            u = self.u + u2
        else:   # pragma: no cover - BATCHED lists the classes above
            raise AssertionError(c.NAME)
        if isinstance(c, IntegralSliding):
            self.cmd = feed_forward + nominal + u
            return self.cmd, sigma, u
        return nominal + u, sigma, u
