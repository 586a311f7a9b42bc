"""The paper's controller design procedures, from a linear model (A, B). numpy and scipy only.

- SMC (paper §IV, after Healey and Lienard): pole placement for [0, -0.5, -0.6, -0.7] gives K
  (delta = -K x); S is the left eigenvector of Ac = A - B K for the pole at 0, scaled so S[0] = -1 as
  printed. Then S^T Ac = 0, so on the linear model sigma_dot = (S^T B) * (switching term).
- PD (paper §III, Bjorn's NDRE law delta = -G1 (z - zd) + G2 theta + G3 q): G2, G3 place the poles of
  the reduced pitch model (3.1) at -3 +- 2j.
- Heading hold (not in the paper): HDG_KP, HDG_KD place the poles of the yaw model (the pitch model's
  mirror) at HEADING_POLES.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import place_poles

from autopilot.laws.controllers import PAPER_K, PAPER_S, PDController

SMC_POLES = (0.0, -0.5, -0.6, -0.7)           # paper §IV
PD_PITCH_POLES = (-3.0 + 2.0j, -3.0 - 2.0j)   # paper §III
PAPER_PD = {p.name: p.default for p in PDController.PARAMS}   # G1 = 2.0, G2 = 5.209, G3 = 12.963
# The heading hold's poles: those of its default gains (HDG_KP 2, HDG_KD 0.2) on taipan2003's yaw model
# (docs/controllers.md "Heading and speed hold"), well damped and slower than the depth loop's fastest.
# Every other vehicle's gains place the same poles on its own yaw model: taipan2003's gains on remus100,
# whose rudder is twice as strong and yaw damping a seventh, leave its sway-yaw loop unstable.
HEADING_POLES = (-0.89, -2.0)


@dataclass(frozen=True)
class SmcDesign:
    K: np.ndarray              # delta = -K x
    S: np.ndarray              # sigma = S^T x_err, S[0] = -1
    closed_loop_poles: np.ndarray
    StB: float                 # S^T B: the switching term must oppose its sign


def smc_design(A, B, poles=SMC_POLES) -> SmcDesign:
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float).reshape(-1)
    K = place_poles(A, B[:, None], np.asarray(poles)).gain_matrix[0]
    ac = A - np.outer(B, K)
    values, left = np.linalg.eig(ac.T)
    zero = int(np.argmin(np.abs(values)))
    S = left[:, zero].real
    S = -S / S[0]
    return SmcDesign(K=K, S=S, closed_loop_poles=sort_poles(np.linalg.eigvals(ac)), StB=float(S @ B))


def pd_pitch_gains(A3, B3, poles=PD_PITCH_POLES) -> tuple[float, float]:
    """(G2 on theta, G3 on q) for the reduced pitch model x = [q, theta, z] (3.1).

    With q_dot = a q + b theta + c delta and delta = G2 theta + G3 q the characteristic polynomial is
    s^2 - (a + c G3) s - (b + c G2); match it to prod(s - pole)."""
    a, b, c = A3[0][0], A3[0][1], np.asarray(B3).reshape(-1)[0]
    _, c1, c0 = np.real(np.poly(poles))          # s^2 + c1 s + c0
    return float((-c0 - b) / c), float((-c1 - a) / c)


def heading_gains(A2, B2, poles=HEADING_POLES) -> tuple[float, float]:
    """(HDG_KP, HDG_KD) for the yaw model x = [r, psi] (taipan_sitl.dynamics.linearize.yaw_model).

    With r_dot = a r + b delta_r and delta_r = KP (psi - psi_ref) + KD r the characteristic polynomial is
    s^2 - (a + b KD) s - b KP; matched to prod(s - pole). KD stays at 0, its parameter's floor, on a
    vehicle whose own yaw damping is already past the poles' sum (the poles then faster than asked)."""
    a, b = float(np.asarray(A2)[0][0]), float(np.asarray(B2).reshape(-1)[0])
    if not b < 0.0:
        raise ValueError(f"the rudder's yaw effect is {b:.3g} per rad: the heading hold's convention (delta_r > 0 "
                         "turns the nose to port) needs it negative")
    _, c1, c0 = np.real(np.poly(poles))          # s^2 + c1 s + c0
    return float(-c0 / b), max(0.0, float((-c1 - a) / b))


def heading_closed_loop_poles(A, B, kp: float, kd: float) -> np.ndarray:
    """Poles of a model whose last two states are (r, psi) (the yaw model, or the lateral one with sway
    first) under delta_r = kp psi + kd r."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float).reshape(-1)
    gain = np.zeros(len(B))
    gain[-2:] = kd, kp
    return sort_poles(np.linalg.eigvals(A + np.outer(B, gain)))


def pd_gain_vector(G1: float, theta_gain: float, q_gain: float) -> np.ndarray:
    """K with delta = -K x, x = [w, q, theta, z], for delta = -G1 z + theta_gain theta + q_gain q."""
    return np.array([0.0, -q_gain, -theta_gain, G1])


def pitch_closed_loop_poles(A3, B3, theta_gain: float, q_gain: float) -> np.ndarray:
    """Poles of the pitch loop of (3.1) (the q, theta block) under delta = theta_gain theta + q_gain q."""
    a = np.asarray(A3, dtype=float)[:2, :2]
    b = np.asarray(B3, dtype=float).reshape(-1)[:2]
    return sort_poles(np.linalg.eigvals(a + np.outer(b, [q_gain, theta_gain])))


def closed_loop_poles(A, B, K) -> np.ndarray:
    return sort_poles(np.linalg.eigvals(np.asarray(A) - np.outer(np.asarray(B).reshape(-1), K)))


def sort_poles(poles) -> np.ndarray:
    """Fastest last is hard to read; slowest (largest real part) first, conjugates positive imag first."""
    poles = np.asarray(poles, dtype=complex)
    return poles[np.lexsort((-poles.imag, -poles.real))]


def relative_error(value, reference) -> float:
    """Largest elementwise |value - reference| / |reference|; entries whose reference is 0 (K[3]) are
    compared relative to the largest |reference| instead, so an exact zero can be checked."""
    value, reference = np.asarray(value, dtype=float), np.asarray(reference, dtype=float)
    scale = np.where(reference != 0.0, np.abs(reference), np.max(np.abs(reference)))
    return float(np.max(np.abs(value - reference) / scale))


def paper_errors(design: SmcDesign) -> dict[str, float]:
    return {"K": relative_error(design.K, PAPER_K), "S": relative_error(design.S, PAPER_S)}


# --- integral variants (docs/controllers.md "Integral variants") -----------------------------------
# The integral pole sits just inside the paper's slowest surface pole (-0.5): faster than the PD's
# dominant -0.114 so a trim error is cancelled within a minute, slower than the surface so the integral
# mode does not reshape the paper's transient.
SMC_I_POLES = (0.0, -0.4, -0.5, -0.6, -0.7)


def augment_with_integral(A, B) -> tuple[np.ndarray, np.ndarray]:
    """x_aug = [w, q, theta, z - z_d, xi] with xi_dot = z - z_d: the depth-plane model plus the integral
    of the depth error (z is the last state of x)."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float).reshape(-1)
    n = A.shape[0]
    Aa = np.zeros((n + 1, n + 1))
    Aa[:n, :n] = A
    Aa[n, n - 1] = 1.0
    return Aa, np.append(B, 0.0)


def smc_integral_design(A, B, poles=SMC_I_POLES) -> SmcDesign:
    """The paper's SMC procedure on the model augmented with the depth error's integral: K (5 gains) places
    A_aug - B_aug K at ``poles`` (one of them 0) and S is the left eigenvector of that pole.

    S is scaled so that S^T B equals the paper design's on the same (A, B) (+2.353 on taipan2003), not
    S[0] = -1: sigma_dot = (S^T B) u then has the paper's sign and size, so the paper's switching laws
    and their gains (eta, phi, Vm, VM, W, lambda, sigma0) apply unchanged. K[4] comes out 0: the
    integral acts only through sigma, i.e. through the switching term."""
    Aa, Ba = augment_with_integral(A, B)
    d = smc_design(Aa, Ba, poles=poles)
    S = d.S * (smc_design(A, B).StB / d.StB)
    return SmcDesign(K=d.K, S=S, closed_loop_poles=d.closed_loop_poles, StB=float(S @ Ba))


def pid_closed_loop_poles(A, B, G1: float, theta_gain: float, q_gain: float, ki: float) -> np.ndarray:
    """Poles of the augmented model under delta = -G1 (z - z_d) - ki xi + theta_gain theta + q_gain q."""
    Aa, Ba = augment_with_integral(A, B)
    return closed_loop_poles(Aa, Ba, np.append(pd_gain_vector(G1, theta_gain, q_gain), ki))


def pid_integral_gains(A, B, theta_gain: float, q_gain: float, start=(2.0, 0.05)) -> tuple[float, float]:
    """The PD's pitch gains kept, (G1, ki) that make the slowest augmented pole fastest (the largest decay
    rate min(-Re p) the depth gain and the integral gain together reach), from the paper's G1."""
    from scipy.optimize import minimize

    def slowest(g):
        return float(np.max(pid_closed_loop_poles(A, B, g[0], theta_gain, q_gain, g[1]).real))

    r = minimize(slowest, start, method="Nelder-Mead", options={"xatol": 1e-7, "fatol": 1e-10, "maxiter": 4000})
    return float(r.x[0]), float(r.x[1])


def steady_dive(A, B) -> tuple[float, float, float]:
    """(w, theta, delta) per m/s of steady dive rate on the linear model: q = 0, w_dot = q_dot = 0 and
    z_dot = 1. The integral variants' feed-forward of the reference model's rate."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float).reshape(-1)
    # unknowns (w, theta, delta); rows w_dot = 0, q_dot = 0, z_dot = 1 (x = [w, q, theta, z])
    m = np.array([[A[0, 0], A[0, 2], B[0]], [A[1, 0], A[1, 2], B[1]], [A[3, 0], A[3, 2], B[3]]])
    w, theta, delta = np.linalg.solve(m, [0.0, 0.0, 1.0])
    return float(w), float(theta), float(delta)


# --- any vehicle: the surface oriented, and the 2-sliding gains from Levant's sufficient conditions -----
def oriented(d: SmcDesign) -> SmcDesign:
    """The same surface with S's sign chosen so that S^T B > 0 (|S[0]| = 1 kept): the paper's switching
    laws oppose sgn(sigma) on that assumption (docs/controllers.md, decision 1). On taipan2003 S^T B is
    already +2.353 (unchanged); on a plant whose S[0] = -1 surface has S^T B < 0, S flips."""
    if d.StB >= 0.0:
        return d
    return SmcDesign(K=d.K, S=-d.S, closed_loop_poles=d.closed_loop_poles, StB=-d.StB)


@dataclass(frozen=True)
class SurfaceBounds:
    """Levant's bounds for sigma_ddot = phi + gamma u_dot on the operating envelope (relative degree 1,
    the high-order term u the control): 0 < gamma_m <= gamma <= gamma_M, |phi| <= phi_max, |sigma| < s0."""
    gamma_m: float
    gamma_M: float
    phi: float
    s0: float


GAIN_MARGIN = 1.2   # each gain 20 % beyond the bound its condition sets


def twisting_conditions(b: SurfaceBounds, v_m: float, v_big: float) -> dict[str, bool]:
    """Levant 1993's sufficient conditions for the twisting algorithm (the paper's §V.A, its last one
    read as Levant writes it: Gamma_m VM - Phi > Gamma_M Vm + Phi)."""
    return {"VM > Vm": v_big > v_m, "Vm > 4 Gamma_M / s0": v_m > 4.0 * b.gamma_M / b.s0,
            "Vm > Phi / Gamma_m": v_m > b.phi / b.gamma_m,
            "Gamma_m VM - Phi > Gamma_M Vm + Phi": b.gamma_m * v_big - b.phi > b.gamma_M * v_m + b.phi}


def twisting_gains(b: SurfaceBounds, margin: float = GAIN_MARGIN) -> tuple[float, float]:
    """(Vm, VM): each the margin beyond the largest bound its conditions set."""
    v_m = margin * max(4.0 * b.gamma_M / b.s0, b.phi / b.gamma_m)
    v_big = margin * (b.gamma_M * v_m + 2.0 * b.phi) / b.gamma_m
    return v_m, v_big


def super_twisting_conditions(b: SurfaceBounds, w: float, lam: float, rho: float) -> dict[str, bool]:
    """Levant 1993's sufficient conditions for the super-twisting algorithm (the paper's §V.A; W > Phi
    as well, which the lambda bound needs to be finite and positive)."""
    ok_w = w > b.phi / b.gamma_m and w > b.phi
    bound = 4.0 * b.phi * b.gamma_M * (w + b.phi) / (b.gamma_m ** 3 * (w - b.phi)) if ok_w else math.inf
    return {"W > Phi / Gamma_m and W > Phi": ok_w, "0 < rho <= 0.5": 0.0 < rho <= 0.5,
            "lambda^2 >= 4 Phi Gamma_M (W + Phi) / (Gamma_m^3 (W - Phi))": lam * lam >= bound}


def super_twisting_gains(b: SurfaceBounds, margin: float = GAIN_MARGIN, floor_w: float = 0.0) -> tuple[float, float]:
    """(W, lambda) with rho = 0.5: W the margin beyond Phi / Gamma_m and Phi (and at least floor_w), lambda
    the margin beyond the root of its bound."""
    w = max(margin * max(b.phi / b.gamma_m, b.phi), floor_w)
    lam = margin * math.sqrt(4.0 * b.phi * b.gamma_M * (w + b.phi) / (b.gamma_m ** 3 * (w - b.phi)))
    return w, lam


def steady_offsets(A, B, drift, params) -> dict[str, float]:
    """The steady depth error z - z_d each of the paper's laws holds on the linear model x_dot = A x + B delta
    + drift (a constant force, e.g. a light trim: the model's x_dot at trim): PD and the tanh SMC (its
    tanh linearised, eta / phi) as static feedbacks, (A - B K) x = -drift; Twisting and Super-Twisting
    hold sigma = 0 with their integrator, so (A - B K) x + B u = -drift and S^T x = 0."""
    A, B, drift = np.asarray(A, float), np.asarray(B, float).reshape(-1), np.asarray(drift, float)
    p = params
    K = np.array([p[f"SMC_K{i}"] for i in range(1, 5)])
    S = np.array([p[f"SMC_S{i}"] for i in range(1, 5)])
    k_theta, k_q = (p["PD_G3"], p["PD_G2"]) if p["PD_SWAP_G23"] else (p["PD_G2"], p["PD_G3"])
    out = {}
    static = {"pd": pd_gain_vector(p["PD_G1"], k_theta, k_q), "smc": K + p["SMC_ETA"] / p["SMC_PHI"] * S}
    for law, gain in static.items():
        out[law] = float(np.linalg.solve(A - np.outer(B, gain), -drift)[3])
    m = np.zeros((5, 5))
    m[:4, :4], m[:4, 4], m[4, :4] = A - np.outer(B, K), B, S
    out["twisting"] = out["supertwisting"] = float(np.linalg.solve(m, np.append(-drift, 0.0))[3])
    return out
