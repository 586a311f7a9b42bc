"""The 2-sliding laws' switching gains bounded by the limit cycle they make on the vehicle's realistic world
(docs/controllers.md "Switching gains for the hold"), predicted by harmonic balance with the vehicle's 20 ms
sensor-to-fin delay, its servo lag and the 50 Hz sampling: Levant's gains (taipan.design.gains) if their
cycle is within a depth and a fin-rate budget, else other gains of the same laws.

Super-twisting: each shape lambda / sqrt(W) is scaled onto the budget. (W, lambda) -> (c W, sqrt(c) lambda)
multiplies every amplitude of the cycle by c and keeps its frequency while |sigma| <= sigma0 (4 W / (pi a)
and lambda a^(rho - 1) at rho = 1/2 are homogeneous of degree -1 in (a, c)). The shape kept is the one
whose gains cover the largest Phi: Levant's conditions are homogeneous of degree 1 in (gains, Phi), so c
times Levant's gains are exactly Levant's for c Phi.

Twisting: the sign of sigma's slope, from successive samples of the estimate, is mostly the estimator's
noise in the realistic world, so its balance uses the relay's random-input describing function
(`noisy_twisting_df`). The cycle then no longer scales with the gains and no gains tried meet the budget
on the shipped vehicles. The rule keeps the gains of the largest Phi among those within budget, else the
gains of the smallest cycle.

The linear chain runs from the switching term u to sigma, to the depth error and to the applied command,
with the fin's servo a first-order lag and no play or limits (the budget keeps the fin inside them). It is
limit_cycles.Loop.transfer with N_act = 1 / (1 + j w tau).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import integrate, optimize

from taipan.design.harmonic import Loop, root_term_gain, sampled_integrator, super_twisting_df
from taipan_sitl.files.vehicle import Vehicle

DEPTH_AMPLITUDE_M = 0.002   # the cycle's depth amplitude: a fifth of the 1 cm hold (the sensors' noise widens it)
RATE_SHARE = 0.5            # of the servo's rate limit the cycle's fin may take (the actuator stays linear)
DESIGN_DELAY_MS = 20.0      # the realistic world's sensor-to-fin delay (taipan.comparison.scenarios "realistic")
RATE_HZ = 50.0              # the autopilot's control rate
SCAN_HZ = (0.02, 20.0, 400)   # where twisting's phase crossing is sought
ST_REFINE = 4               # super-twisting: re-solves at the scaled gains (sigma0 breaks the homogeneity)
BALANCE_TOL = 1e-8          # |1 + N G| accepted as a balance
# The realistic world's estimator noise (the default sensor suite through SensorEstimator at 50 Hz, 20 ms):
# std of the estimate minus the truth of w (m/s), q (rad/s), theta (rad), z (m), and of its difference
# between successive samples, measured on remus100's and taipan-physical's twisting_i hold (realistic, 90 s,
# after 40 s, seed 0, the larger of the two: remus100's; tests/test_integral_design.py measures them again).
# The gyro's white noise sets the difference. Measured again once remus100 flew its own heading gains:
# taipan2003's had kept its heading swinging at 0.25 Hz, which had put 3.14e-3 on w and 5.82e-4 on theta.
NOISE_STD = np.array([1.83e-3, 1.74e-3, 3.98e-4, 0.99e-3])
NOISE_DIFF_STD = np.array([3.74e-4, 2.44e-3, 2.95e-5, 2.15e-4])
TW_SHAPES = 12
TW_SCALES = 2.0 ** -np.arange(6)   # of the noise-free budget's k: the noise grows the cycle as k falls
SHAPES = 24                 # shapes tried per law
TW_RATIO_MAX = 40.0         # VM / Vm tried up to
ST_BETA = (0.3, 300.0, SHAPES)   # lambda / sqrt(W) tried


@dataclass(frozen=True)
class Noise:
    """The estimator's noise on sigma and on sigma's difference between successive samples (std)."""
    sigma: float
    delta: float


@dataclass(frozen=True)
class Cycle:
    """A predicted limit cycle with a linear actuator: sigma's amplitude, the depth error's, the fin's
    first harmonic (deg) and its peak rate (deg/s), at frequency_hz."""
    frequency_hz: float
    sigma_amplitude: float
    depth_amplitude_m: float
    fin_amplitude_deg: float
    fin_rate_deg_s: float


def chain(loop: Loop, tau: float, omega: float) -> tuple[complex, complex, complex]:
    """(u -> sigma, u -> depth error, u -> fin) at omega, the servo a linear lag tau."""
    lag = 1.0 / (1.0 + 1j * omega * tau)
    g_sigma, g_cmd = loop.transfer(omega, lag)
    s = 1j * omega
    P = np.linalg.solve(s * np.eye(len(loop.B)) - loop.A, loop.B.astype(complex))
    g_depth = complex(P[3] * lag * g_cmd)      # x = P fin, fin = lag c_applied; index 3: z - z_d
    return g_sigma, g_depth, complex(lag * g_cmd)


def _cycle(loop: Loop, tau: float, a: float, omega: float, n_law: complex) -> Cycle:
    g_sigma, g_depth, g_fin = chain(loop, tau, omega)
    fin = a * abs(n_law * g_fin)
    return Cycle(omega / (2.0 * math.pi), a, a * abs(g_depth / g_sigma), math.degrees(fin), math.degrees(fin * omega))


def scan(loop: Loop, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """(omegas, u -> sigma at each) over SCAN_HZ: what twisting's balance needs of the chain, whatever
    the gains."""
    omegas = 2.0 * math.pi * np.geomspace(*SCAN_HZ)
    return omegas, np.array([chain(loop, tau, w)[0] for w in omegas])


def twisting_cycle(loop: Loop, tau: float, v_m: float, v_big: float, scanned=None) -> Cycle:
    """Harmonic balance 1 + N G = 0 for twisting: its phase does not depend on a, so w is where
    (r1 + j r2 e^{-jwT/2}) I(w) G(w) is real and negative; then a = 4 |that| / pi. The largest cycle if
    the phase crosses more than once. `scanned`: scan(loop, tau), if already computed."""
    T = 1.0 / loop.rate_hz
    r1, r2 = 0.5 * (v_big + v_m), 0.5 * (v_big - v_m)
    law = lambda w: (r1 + 1j * r2 * np.exp(-0.5j * w * T)) * sampled_integrator(w, T)  # noqa: E731
    f = lambda w: complex(law(w) * chain(loop, tau, w)[0])  # noqa: E731
    omegas, g = scan(loop, tau) if scanned is None else scanned
    values = np.array([law(w) for w in omegas]) * g
    cycles = []
    for i in np.flatnonzero(np.diff(np.sign(values.imag)) != 0):
        if values[i].real < 0.0:
            w = optimize.brentq(lambda x: f(x).imag, omegas[i], omegas[i + 1], xtol=1e-12)
            a = 4.0 * abs(f(w)) / math.pi
            cycles.append(_cycle(loop, tau, a, w, 4.0 / (math.pi * a) * law(w)))
    if not cycles:
        raise RuntimeError("twisting: no harmonic balance on the linear chain")
    return max(cycles, key=lambda c: c.sigma_amplitude)


def noisy_relay_gain(amplitude: float, noise: float) -> float:
    """First harmonic per amplitude of E[sgn(A sin(theta) + v)], v Gaussian of std `noise`: the relay's
    random-input describing function (Gelb and Vander Velde 1968), (2 / (pi A)) int_0^pi erf(A sin / (sqrt 2
    n)) sin; 4 / (pi A) without noise, sqrt(2 / pi) / n where the noise dominates."""
    if noise <= 0.0:
        return 4.0 / (math.pi * amplitude)
    if amplitude < 1e-6 * noise:      # the linear limit (the quadrature's quotient would lose every digit)
        return math.sqrt(2.0 / math.pi) / noise
    value, _ = integrate.quad(lambda th: math.erf(amplitude * math.sin(th) / (math.sqrt(2.0) * noise)) * math.sin(th),
                              0.0, math.pi)
    return 2.0 * value / (math.pi * amplitude)


def noisy_twisting_df(a: float, omega: float, T: float, v_m: float, v_big: float, noise: Noise) -> complex:
    """u_dot = -r1 sgn(sigma) - r2 sgn(sigma_k - sigma_{k-1}) on the estimate, each sign's input a sinusoid plus
    the estimator's noise (its std on sigma, on sigma's sample difference): the trend term's input is
    a (1 - e^{-jwT}), so N = I(w) [r1 g(a; n_sigma) + r2 g(a |1 - e^{-jwT}|; n_delta) (1 - e^{-jwT})]."""
    r1, r2 = 0.5 * (v_big + v_m), 0.5 * (v_big - v_m)
    diff = 1.0 - np.exp(-1j * omega * T)
    return complex(sampled_integrator(omega, T) * (r1 * noisy_relay_gain(a, noise.sigma)
                                                   + r2 * noisy_relay_gain(a * abs(diff), noise.delta) * diff))


def noisy_twisting_cycle(loop: Loop, tau: float, v_m: float, v_big: float, noise: Noise,
                         start: Cycle | None = None) -> Cycle:
    """Twisting's balance with the estimator's noise in both signs: a and w both unknown now (the noise sets a
    scale), from `start`, else from the noise-free cycle."""
    T = 1.0 / loop.rate_hz
    start = twisting_cycle(loop, tau, v_m, v_big) if start is None else start

    def residual(v):
        a, w = math.exp(min(v[0], 10.0)), math.exp(min(v[1], 10.0))
        r = 1.0 + noisy_twisting_df(a, w, T, v_m, v_big, noise) * chain(loop, tau, w)[0]
        return [r.real, r.imag]

    (la, lw), _, _, msg = optimize.fsolve(residual, [math.log(start.sigma_amplitude),
                                                     math.log(2.0 * math.pi * start.frequency_hz)],
                                          full_output=True, xtol=1e-12)
    if np.hypot(*residual([la, lw])) > BALANCE_TOL:
        raise RuntimeError(f"twisting with noise: no harmonic balance on the linear chain ({msg})")
    a, w = math.exp(la), math.exp(lw)
    return _cycle(loop, tau, a, w, noisy_twisting_df(a, w, T, v_m, v_big, noise))


def super_twisting_cycle(loop: Loop, tau: float, w_gain: float, lam: float, rho: float, sigma0: float,
                         start: Cycle | None = None) -> Cycle:
    """Harmonic balance for super-twisting in (a, w), from `start`, else from the balance without sigma0's cap
    (found from the best point of a grid): with the cap the root term fades at large a and a relay-integrator
    balance far below the law's own cycle appears (10 rad of sigma at 0.06 Hz on taipan2003)."""
    T = 1.0 / loop.rate_hz

    def residual(v):
        a, w = math.exp(v[0]), math.exp(v[1])
        r = 1.0 + super_twisting_df(a, w, T, w_gain, lam, rho, sigma0) * chain(loop, tau, w)[0]
        return [r.real, r.imag]

    if start is None and sigma0 < math.inf:
        start = super_twisting_cycle(loop, tau, w_gain, lam, rho, math.inf)
    if start is not None:
        la, lw = math.log(start.sigma_amplitude), math.log(2.0 * math.pi * start.frequency_hz)
    else:
        la, lw = _grid_start(loop, tau, T, w_gain, lam, rho, sigma0)
    (la, lw), _, _, msg = optimize.fsolve(residual, [la, lw], full_output=True, xtol=1e-12)
    if np.hypot(*residual([la, lw])) > BALANCE_TOL:   # fsolve's own flag trips on the quadrature's last digits
        raise RuntimeError(f"super-twisting: no harmonic balance on the linear chain ({msg})")
    a, w = math.exp(la), math.exp(lw)
    return _cycle(loop, tau, a, w, super_twisting_df(a, w, T, w_gain, lam, rho, sigma0))


def _grid_start(loop: Loop, tau: float, T: float, w_gain: float, lam: float, rho: float, sigma0: float):
    """(log a, log w) of the grid point nearest the balance; the chain at each frequency and the root term at
    each amplitude computed once."""
    amps, omegas = np.geomspace(1e-6, 1e3, 37), 2.0 * math.pi * np.geomspace(0.05, 20.0, 41)
    g = np.array([chain(loop, tau, w)[0] for w in omegas])
    integ = np.array([sampled_integrator(w, T) for w in omegas])
    root = np.array([root_term_gain(a, lam, rho, sigma0) for a in amps])
    n = 4.0 * w_gain / (math.pi * amps[:, None]) * integ[None, :] + root[:, None]
    i, j = np.unravel_index(np.argmin(np.abs(1.0 + n * g[None, :])), n.shape)
    return math.log(amps[i]), math.log(omegas[j])


def _excess(cycle: Cycle, rate_max_deg_s: float) -> float:
    """How many times the cycle exceeds its budget (<= 1: within)."""
    return max(cycle.depth_amplitude_m / DEPTH_AMPLITUDE_M, cycle.fin_rate_deg_s / (RATE_SHARE * rate_max_deg_s))


def twisting_phi(gamma_m: float, gamma_big: float, v_m: float, v_big: float) -> float:
    """The largest Phi for which (Vm, VM) meet Levant's conditions Gamma_m Vm > Phi and
    Gamma_m VM - Phi > Gamma_M Vm + Phi (the s0 condition aside: the bounds hold at any depth error)."""
    return max(0.0, min(gamma_m * v_m, 0.5 * (gamma_m * v_big - gamma_big * v_m)))


def super_twisting_phi(gamma_m: float, gamma_big: float, w: float, lam: float) -> float:
    """The largest Phi for which (W, lambda) meet W > Phi / Gamma_m, W > Phi and lambda^2 >= 4 Phi Gamma_M
    (W + Phi) / (Gamma_m^3 (W - Phi)): the positive root of 4 Gamma_M Phi^2 + (4 Gamma_M W + lambda^2
    Gamma_m^3) Phi - lambda^2 Gamma_m^3 W."""
    a, b, c = 4.0 * gamma_big, 4.0 * gamma_big * w + lam ** 2 * gamma_m ** 3, -lam ** 2 * gamma_m ** 3 * w
    root = (-b + math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)
    return min(root, gamma_m * w, w)


def estimator_noise(S) -> Noise:
    """The realistic world's estimator noise through the surface S (w, q, theta, z, xi): the channels taken
    as independent (their sum matches the measured sigma's within 2 %, tests)."""
    S = np.asarray(S, dtype=float)[:4]
    return Noise(float(np.hypot.reduce(S * NOISE_STD)), float(np.hypot.reduce(S * NOISE_DIFF_STD)))


def _clean_or_none(loop: Loop, tau: float, v_m: float, v_big: float, scanned) -> Cycle | None:
    try:
        return twisting_cycle(loop, tau, v_m, v_big, scanned)
    except RuntimeError:     # the phase never crosses -pi on the scan: no cycle for these gains
        return None


def _noisy_or_none(loop: Loop, tau: float, v_m: float, v_big: float, noise: Noise, start: Cycle) -> Cycle | None:
    try:
        return noisy_twisting_cycle(loop, tau, v_m, v_big, noise, start)
    except RuntimeError:     # no cycle found (gains far beyond the budget): not a candidate
        return None


def _budget_scale(loop: Loop, tau: float, ratio: float, rate_max: float, scanned) -> float:
    """The k that puts the noise-free (k, k ratio) cycle on its budget (the cycle is linear in k)."""
    return 1.0 / _excess(twisting_cycle(loop, tau, 1.0, ratio, scanned), rate_max)


def hold_gains(vehicle: Vehicle, params: dict, bounds) -> dict:
    """{"params": the switching gains to fly (TW_VM, TW_VMAX, ST_W, ST_LAMBDA), "report": per law the
    cycle Levant's gains predict, the gains flown, their cycle and the Phi they cover}. `params` holds
    Levant's gains and the integral surface (SMCI_K*, SMCI_S*) designed for the vehicle, `bounds` the
    design's Gamma_m, Gamma_M, Phi (design.SurfaceBounds). The module's docstring gives the rule."""
    loop = Loop.of(vehicle, params, round(DESIGN_DELAY_MS * RATE_HZ / 1000.0), RATE_HZ)
    tau, rate_max = vehicle.params["servo_tau"], vehicle.params["rate_max_deg_s"]
    gm, gM = bounds.gamma_m, bounds.gamma_M
    v_m, v_big = params["TW_VM"], params["TW_VMAX"]
    scanned = scan(loop, tau)
    tw_levant = _clean_or_none(loop, tau, v_m, v_big, scanned)
    noise = estimator_noise(loop.S)
    candidates = [(v_m, v_big)] + [(k, k * ratio) for ratio in np.geomspace(1.01 * gM / gm, TW_RATIO_MAX, TW_SHAPES)
                                   for k in _budget_scale(loop, tau, ratio, rate_max, scanned) * TW_SCALES]
    found = []
    for gains_ in candidates:
        clean = _clean_or_none(loop, tau, *gains_, scanned)
        cycle = None if clean is None else _noisy_or_none(loop, tau, *gains_, noise, clean)
        if cycle is not None:
            found.append((_excess(cycle, rate_max), twisting_phi(gm, gM, *gains_), gains_, cycle))
    levant_noisy = found[0][3].__dict__ if found and found[0][2] == (v_m, v_big) else None
    within = [f for f in found if f[0] <= 1.0]
    if not found:
        raise RuntimeError(f"{vehicle.name}: no twisting limit cycle predicted for any gains tried")
    # within budget: the most Phi covered; none: the smallest cycle
    _, _, tw_gains, tw_noisy = max(within, key=lambda f: f[1]) if within else min(found, key=lambda f: f[0])
    tw = twisting_cycle(loop, tau, *tw_gains, scanned)

    w_gain, lam, rho, sigma0 = params["ST_W"], params["ST_LAMBDA"], params["ST_RHO"], params["ST_SIGMA0"]
    try:
        st_levant: Cycle | None = super_twisting_cycle(loop, tau, w_gain, lam, rho, sigma0)
    except RuntimeError:     # no cycle found: design on the budget as for one beyond it
        st_levant = None
    if st_levant is not None and _excess(st_levant, rate_max) <= 1.0:
        st_gains, st = (w_gain, lam), st_levant
    else:
        options = []
        for beta in np.geomspace(*ST_BETA):   # lambda / sqrt(W); sigma0 aside the cycle is homogeneous in c
            try:
                scale = 1.0 / _excess(super_twisting_cycle(loop, tau, 1.0, beta, rho, math.inf), rate_max)
            except RuntimeError:      # no cycle found for this shape: not a candidate
                continue
            options.append((super_twisting_phi(gm, gM, scale, beta * math.sqrt(scale)), scale, beta))
        if not options:
            raise RuntimeError(f"{vehicle.name}: no super-twisting limit cycle predicted for any shape tried")
        _, c, beta = max(options)
        st = None
        for _ in range(ST_REFINE):   # with sigma0: c <- c / excess until within (one step if |sigma| <= sigma0)
            st = super_twisting_cycle(loop, tau, c, beta * math.sqrt(c), rho, sigma0, start=st)
            excess = _excess(st, rate_max)
            if excess <= 1.0 + 1e-6:
                break
            c /= excess
        st_gains = (c, beta * math.sqrt(c))
    gains = {"TW_VM": tw_gains[0], "TW_VMAX": tw_gains[1], "ST_W": st_gains[0], "ST_LAMBDA": st_gains[1]}
    report = {"depth_amplitude_m": DEPTH_AMPLITUDE_M, "rate_share": RATE_SHARE, "delay_ms": DESIGN_DELAY_MS,
              "rate_budget_deg_s": RATE_SHARE * rate_max, "phi": bounds.phi, "noise": noise.__dict__,
              "twisting": {"levant": None if tw_levant is None else tw_levant.__dict__,
                           "levant_with_noise": levant_noisy,
                           "flown": tw_noisy.__dict__, "flown_without_noise": tw.__dict__,
                           "phi_covered": twisting_phi(gm, gM, *tw_gains)},
              "super_twisting": {"levant": None if st_levant is None else st_levant.__dict__, "flown": st.__dict__,
                                 "phi_covered": super_twisting_phi(gm, gM, *st_gains)}}
    return {"params": {k: float(v) for k, v in gains.items()}, "report": report}


def bounded_gains(vehicle: Vehicle, params: dict, bounds) -> dict:
    """hold_gains, or Levant's gains left as they are ({"params": {}}) with the reason when no cycle is
    predicted: a vehicle's design never fails on its prediction."""
    try:
        return hold_gains(vehicle, params, bounds)
    except RuntimeError as exc:
        return {"params": {}, "report": {"error": str(exc)}}
