"""The describing functions shared by the limit-cycle prediction (taipan.design.limit_cycles) and the
switching gains bounded by it (taipan.design.integral_design): the linear loop of the integral surface on the
vehicle's depth-plane linearisation, with its delay and zero-order hold, and the first harmonics of the
sampled twisting and super-twisting laws (docs/controllers.md "Limit cycles predicted"). Apart from the
simulated cycles limit_cycles compares with, so that the design can use them without depending on the
comparison runner (which flies the design)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import special

from autopilot.laws.design import augment_with_integral
from taipan_sitl.dynamics.linearize import depth_plane_model
from taipan_sitl.dynamics.model import TaipanModel
from taipan_sitl.files.vehicle import Vehicle


@dataclass(frozen=True)
class Loop:
    """The linear part: the augmented depth-plane model and the law's surface, the delay, the rate."""
    A: np.ndarray
    B: np.ndarray
    K: np.ndarray
    S: np.ndarray
    delay_periods: int
    rate_hz: float

    @classmethod
    def of(cls, vehicle: Vehicle | TaipanModel, params: dict, delay_periods: int, rate_hz: float) -> Loop:
        model = vehicle if isinstance(vehicle, TaipanModel) else TaipanModel(vehicle, ideal_fins=True)
        A, B = augment_with_integral(*depth_plane_model(model))
        K = np.array([params[f"SMCI_K{i}"] for i in range(1, 6)])
        S = np.array([params[f"SMCI_S{i}"] for i in range(1, 6)])
        return cls(A, B, K, S, delay_periods, rate_hz)

    def transfer(self, omega: float, n_act: complex) -> tuple[complex, complex]:
        """(G: u -> sigma, H: u -> the applied command c_applied), with the actuator's gain n_act."""
        T = 1.0 / self.rate_hz
        s = 1j * omega
        zoh = (1.0 - np.exp(-s * T)) / (s * T)
        d = np.exp(-s * self.delay_periods * T) * zoh
        P = np.linalg.solve(s * np.eye(len(self.B)) - self.A, self.B.astype(complex))
        loop = 1.0 + (self.K @ P) * n_act * d
        return complex(self.S @ P * n_act * d / loop), complex(d / loop)


def sampled_integrator(omega: float, T: float) -> complex:
    """T z / (z - 1) at z = e^{jwT}: u_k = u_{k-1} + T v_k."""
    x = 0.5 * omega * T
    return complex(np.exp(1j * x) / (1j * omega * (math.sin(x) / x)))


def twisting_df(a: float, omega: float, T: float, v_m: float, v_big: float) -> complex:
    r1, r2 = 0.5 * (v_big + v_m), 0.5 * (v_big - v_m)
    slope = 1j * np.exp(-0.5j * omega * T)      # sgn of the sampled slope: a quarter period ahead, T/2 late
    return complex(4.0 / (math.pi * a) * (r1 + r2 * slope) * sampled_integrator(omega, T))


def root_term_gain(a: float, lam: float, rho: float, sigma0: float) -> float:
    """First harmonic of lambda min(|sigma|, sigma0)^rho sgn(sigma) over sigma = a sin(theta), per a.

    In closed form: 2 lam / (pi a) times the integral over [0, pi] of min(a sin, sigma0)^rho sin, which
    is a^rho times the incomplete beta function B(x^2; rho/2 + 1, 1/2) up to theta0 = asin(x), x = sigma0/a,
    plus sigma0^rho cos(theta0) on each side of the flat top (the whole beta function, x = 1, when a <=
    sigma0). It agrees with a 30-digit quadrature to 1e-15 (scipy's adaptive quad, used before: 1e-6) and
    costs 1 % of it, which was three quarters of a design's time (tests/test_limit_cycles.py)."""
    p = 0.5 * rho + 1.0
    if a <= sigma0:
        value = a ** rho * special.beta(p, 0.5)
    else:
        x = sigma0 / a
        flat_top = 2.0 * sigma0 ** rho * math.sqrt(1.0 - x * x)
        value = a ** rho * special.betainc(p, 0.5, x * x) * special.beta(p, 0.5) + flat_top
    return 2.0 * lam * value / (math.pi * a)


def super_twisting_df(a: float, omega: float, T: float, w: float, lam: float, rho: float, sigma0: float) -> complex:
    return complex(4.0 * w / (math.pi * a) * sampled_integrator(omega, T) + root_term_gain(a, lam, rho, sigma0))
