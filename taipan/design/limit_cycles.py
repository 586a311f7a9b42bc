"""Describing-function prediction of the chattering variants' limit cycles (docs/controllers.md "Limit
cycles predicted"): twisting_i and supertwisting_i in the loop with the servo's lag and rate limit, the
fin play, the sensor-to-fin delay and the 50 Hz sampling, on the vehicle's depth-plane linearisation.

Harmonic balance (Gelb and Vander Velde 1968; for the 2-sliding laws Boiko and Fridman 2005): sigma =
a sin(w t) is assumed, each nonlinearity replaced by the complex gain of its first harmonic, and the loop
closes when 1 + N_law(a, w) G(jw) = 0, G being the linear path from the switching term u to sigma:

    fin = N_act c_applied,  c_applied = D(jw) c,  c = -K x + u,  x = P(jw) fin,  sigma = S^T x
    => G = S^T P N_act D / (1 + K P N_act D),  P = (jw I - A)^-1 B,  D = e^{-jw d T} ZOH(jw)

(A, B) the depth-plane model augmented with the depth error's integral (autopilot.laws.design), K and S the
integral surface's, d the delay in control periods. N_act, the actuator chain's describing function
(plays, then the first-order servo with its rate limit and the fin stops), depends on the command's
amplitude, so it is found numerically (the chain integrated over a sinusoid) and the balance iterated
until the command amplitude it assumes is the one it predicts.

The laws' describing functions, sampled at T as the autopilot runs them (u_k = u_{k-1} + T u_dot_k, a
sampled integrator, T z/(z-1) = e^{jwT/2} / (jw sinc(wT/2)); the slope of sigma from successive samples,
j e^{-jwT/2}):
- twisting: u_dot = -Vm sgn(sigma) approaching, -VM sgn(sigma) leaving = -r1 sgn(sigma) - r2 sgn(sigma_dot),
  r1 = (VM + Vm)/2, r2 = (VM - Vm)/2: N = 4 (r1 + j r2 e^{-jwT/2}) / (pi a) x the integrator;
- super-twisting: u1_dot = -W sgn(sigma) (4 W / (pi a) x the integrator) plus u2 = -lambda
  min(|sigma|, sigma0)^rho sgn(sigma), whose first harmonic is computed by quadrature.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import optimize

from taipan.design.harmonic import Loop, super_twisting_df, twisting_df
from taipan_sitl.dynamics.actuators import play
from taipan_sitl.dynamics.linearize import depth_plane_model
from taipan_sitl.dynamics.model import TaipanModel
from taipan_sitl.files.vehicle import Vehicle

ACTUATOR_STEPS = 400      # integration steps per period of the actuator's describing function
TRIM_DEPTH = 2.0
START_TRIES = 8           # grid starts tried when the balance is sought above a frequency
ACTUATOR_PERIODS = 6      # periods integrated, the last one analysed (the lag's transient gone)


@dataclass(frozen=True)
class Actuator:
    """The stern plane's chain as the plant has it (taipan_sitl.dynamics.equations,
    taipan_sitl.dynamics.actuators)."""
    tau: float               # s, first-order servo lag
    rate_max: float          # rad/s
    fin_max: float           # rad, the end stops
    deadband: float = 0.0    # rad, full width (the servo's play)
    backlash: float = 0.0    # rad, full width (the linkage's play)
    bias: float = 0.0        # rad, the mean command (the trim the fin holds)

    @classmethod
    def of(cls, model: TaipanModel) -> Actuator:
        """The plant's chain, its bias the fin that holds the plant level (trim_fin)."""
        env, p = model.environment, model.vehicle.params
        return cls(p["servo_tau"], model.fin_rate_max, model.fin_max_rad, math.radians(env.fin_deadband_deg),
                   math.radians(env.fin_backlash_deg), trim_fin(model))


def trim_fin(model: TaipanModel) -> float:
    """The stern plane that holds the plant level at its depth on the linearisation (rad): w_dot = q_dot =
    z_dot = 0 with q = 0 against the plant's own drift at trim (its light trim's force and moment), solved
    for (w, theta, delta) as autopilot.laws.design.steady_dive solves a dive; at the scenarios' 2 m, clear of
    the free surface."""
    from dataclasses import replace

    from taipan_sitl.dynamics import model as mdl
    from taipan_sitl.dynamics.environment import ZERO

    A, B = depth_plane_model(model)
    if model.water is not None:   # the mean water: waves and the Gauss-Markov current average to nothing
        model = TaipanModel(model.vehicle, environment=replace(model.environment, waves=ZERO,
                                                               current_gm=(0.0, 0.0, 0.0, 0.0)))
    ds = model.derivatives(model.trim_state(depth=TRIM_DEPTH), model.trim_command())
    drift = np.array([ds[mdl.VEL_W], ds[mdl.RATE_Q], ds[mdl.POS_D]])
    m = np.array([[A[0, 0], A[0, 2], B[0]], [A[1, 0], A[1, 2], B[1]], [A[3, 0], A[3, 2], B[3]]])
    return float(np.linalg.solve(m, -drift)[2])


@lru_cache(maxsize=4096)   # the balance asks for the same (amplitude, w) often
def actuator_response(act: Actuator, amplitude: float, omega: float):
    """The fin over one period of the command bias + amplitude sin(w t), continuous (the control
    period's hold is the loop's ZOH): (first-harmonic gain fin / command, complex; the fin's half
    peak-to-peak, rad)."""
    period = 2.0 * math.pi / omega
    n = ACTUATOR_STEPS
    h = period / n
    servo = fin_target = fin = act.bias
    decay, max_step, fin_max = 1.0 - math.exp(-h / act.tau), act.rate_max * h, act.fin_max
    bias, deadband, backlash, sin = act.bias, act.deadband, act.backlash, math.sin
    last = (ACTUATOR_PERIODS - 1) * n
    fins = [0.0] * n
    # Comparisons written out rather than min/max (the same values, NaN and signed zeros included:
    # min(a, y) is a unless y < a): this loop is most of a design's time.
    for k in range(ACTUATOR_PERIODS * n):
        t = k * h
        c = bias + amplitude * sin(omega * (t + 0.5 * h))   # the step's midpoint
        servo = play(servo, c, deadband) if deadband > 0.0 else c
        fin_target = play(fin_target, servo, backlash) if backlash > 0.0 else servo
        # the lag's exact step, its move held within the rate limit
        move = (fin_target - fin) * decay
        move = move if move < max_step else max_step
        move = move if move > -max_step else -max_step
        fin = fin + move
        fin = fin if fin < fin_max else fin_max
        fin = fin if fin > -fin_max else -fin_max
        if k >= last:
            fins[k - last] = fin
    out = np.array(fins)
    times = (np.arange(n) + 1) * h + (ACTUATOR_PERIODS - 1) * period   # out[k]: the fin after step k
    # Phasors: x(t) = Im(X e^{jwt}), so the command's is `amplitude` and 2/n sum x e^{-jwt} is -jX.
    gain = 1j * (2.0 / n) * np.sum((out - out.mean()) * np.exp(-1j * omega * times)) / amplitude
    return complex(gain), float(np.ptp(out)) / 2.0


def law_df(law: str, params: dict, a: float, omega: float, T: float) -> complex:
    if law == "twisting_i":
        return twisting_df(a, omega, T, params["TW_VM"], params["TW_VMAX"])
    if law == "supertwisting_i":
        return super_twisting_df(a, omega, T, params["ST_W"], params["STI_LAMBDA"], params["ST_RHO"],
                                 params["ST_SIGMA0"])
    raise ValueError(f"no describing function for {law!r} (twisting_i, supertwisting_i)")


@dataclass(frozen=True)
class Prediction:
    sigma_amplitude: float     # a
    frequency_hz: float
    command_amplitude_deg: float   # of the applied command, first harmonic
    fin_amplitude_deg: float       # the fin's half peak-to-peak (the actuator chain's own waveform)
    fin_first_harmonic_deg: float
    iterations: int

    @property
    def chattering_deg_s(self) -> float:
        """The fin's travel per second the cycle makes (taipan.metrics' chattering): 4 half-swings a period."""
        return 4.0 * self.fin_amplitude_deg * self.frequency_hz


def predict(law: str, params: dict, loop: Loop, act: Actuator, iterations: int = 40,
            min_hz: float | None = None) -> Prediction:
    """Solve 1 + N_law(a, w) G(jw; N_act(A_c, w)) = 0 for (a, w), A_c the command amplitude the solution
    implies, by fixed-point iteration on A_c; the first balance starts from the best point of a grid
    (sigma amplitudes 1e-4..1, 0.05..10 Hz). ``min_hz``: only balances above it (the grid starts there and
    the frequency is solved for as min_hz + e^v, so the solver cannot slide below it)."""
    T = 1.0 / loop.rate_hz
    floor = 0.0 if min_hz is None else 2.0 * math.pi * min_hz
    to_omega = lambda v: floor + math.exp(v)   # noqa: E731

    def residual(la, lw, amp_c):
        omega = to_omega(lw)
        g, _ = loop.transfer(omega, actuator_response(act, amp_c, omega)[0])
        r = 1.0 + law_df(law, params, math.exp(la), omega, T) * g
        return [r.real, r.imag]

    def balance(la, lw):
        amp_c = math.radians(5.0)
        for i in range(1, iterations + 1):  # noqa: B007 - i reported after the loop
            (la, lw), _, ok, msg = optimize.fsolve(lambda v, c=amp_c: residual(v[0], v[1], c), [la, lw],
                                                      full_output=True, xtol=1e-10)
            if ok != 1:
                raise RuntimeError(f"{law}: harmonic balance did not converge ({msg})")
            a, omega = math.exp(la), to_omega(lw)
            _, h = loop.transfer(omega, actuator_response(act, amp_c, omega)[0])
            new_c = abs(h) * abs(law_df(law, params, a, omega, T)) * a
            done = abs(new_c - amp_c) <= 1e-5 * amp_c
            amp_c = 0.5 * (amp_c + new_c)
            if done:
                break
        n_act, half_ptp = actuator_response(act, amp_c, omega)
        return Prediction(a, omega / (2.0 * math.pi), math.degrees(amp_c), math.degrees(half_ptp),
                          math.degrees(abs(n_act) * amp_c), i)

    grid = sorted((abs(complex(*residual(la, lw, math.radians(5.0)))), la, lw)
                  for lw in np.log(2.0 * math.pi * np.geomspace(min_hz or 0.05, 10.0, 40) - 0.999 * floor)
                  for la in np.log(np.geomspace(1e-4, 1.0, 25)))
    # Unbounded: the best start, as before. Bounded: the next best starts too, the floor repelling some.
    for k, (_, la, lw) in enumerate(grid[:1 if min_hz is None else START_TRIES]):
        try:
            return balance(la, lw)
        except RuntimeError:
            if k == (0 if min_hz is None else START_TRIES - 1):
                raise
    raise AssertionError("unreachable")


# --- the chattering variants' own gains, from the cycle each predicts (docs/controllers.md "Gains of their own") -
RATE_SHARE = 0.5      # of the servo's rate limit the law's own cycle may take; the rest is the disturbances'
DESIGN_TRIM = 0.005   # the realistic world's 0.5 % light: the held fin the cycle rides on
BISECTIONS = 10


def surface_hz(loop: Loop) -> float:
    """The integral surface's fastest closed-loop pole (Hz): a switching law's cycle is faster than the
    surface it holds, so the balance is sought above it (below lie the fin's stop-to-stop solutions)."""
    return float(np.max(np.abs(np.linalg.eigvals(loop.A - np.outer(loop.B, loop.K))))) / (2.0 * math.pi)


def peak_fin_rate(p: Prediction) -> float:
    """The fin's peak rate over the predicted cycle (deg/s): its first harmonic's amplitude x w."""
    return 2.0 * math.pi * p.frequency_hz * p.fin_first_harmonic_deg


def design_loop(vehicle: Vehicle, params: dict, delay_periods: int = 1, rate_hz: float = 50.0):
    """(Loop, Actuator) the gains are derived on: the vehicle's linearisation and fin chain, no play, its
    fin held at the realistic world's light trim, one control period of delay (its 20 ms at 50 Hz)."""
    from taipan_sitl.dynamics.environment import Environment

    act = Actuator.of(TaipanModel(vehicle, environment=Environment(buoyancy_trim=DESIGN_TRIM)))
    return Loop.of(vehicle, params, delay_periods, rate_hz), act


def design_cycle(vehicle: Vehicle, params: dict, loop: Loop | None = None, act: Actuator | None = None) -> dict | None:
    """supertwisting_i's predicted cycle with params' STI_LAMBDA on the design loop, beside the budget
    (RATE_SHARE of the servo's rate); None when no balance is found above the surface's frequency."""
    if loop is None or act is None:
        loop, act = design_loop(vehicle, params)
    try:
        p = predict("supertwisting_i", params, loop, act, min_hz=surface_hz(loop))
    except RuntimeError:
        return None
    budget = RATE_SHARE * math.degrees(act.rate_max)
    return {"lambda": params["STI_LAMBDA"], "fin_deg": p.fin_amplitude_deg, "hz": p.frequency_hz,
            "chattering_deg_s": p.chattering_deg_s, "peak_rate_deg_s": peak_fin_rate(p), "budget_deg_s": budget,
            "within": peak_fin_rate(p) <= budget}


def derived_sti_lambda(vehicle: Vehicle, params: dict, delay_periods: int = 1,
                       rate_hz: float = 50.0) -> tuple[float, dict | None]:
    """(supertwisting_i's root-term gain, its design_cycle): the shared ST_LAMBDA (the paper's, or Levant's
    on a designed vehicle) if its predicted cycle is within budget or no cycle is predicted, else the
    largest lambda below it whose cycle is (bisection, BISECTIONS halvings, rounded down to a thousandth);
    the shared one again if none is (the W term's own cycle beyond the budget; design_cycle says so).
    The root term sets the cycle's size (W, rho, sigma0 stay the shared ones); Levant's conditions,
    written for relative degree 1, do not bound a cycle the servo's lag and rate limit make."""
    loop, act = design_loop(vehicle, params, delay_periods, rate_hz)
    cycle = lambda lam: design_cycle(vehicle, {**params, "STI_LAMBDA": lam}, loop, act)  # noqa: E731
    hi = float(params["ST_LAMBDA"])
    top = cycle(hi)
    if top is None or top["within"]:
        return hi, top
    lo, best = 0.0, None
    for _ in range(BISECTIONS):
        mid = 0.5 * (lo + hi)
        c = cycle(mid)
        if c is not None and c["within"]:
            lo, best = mid, c
        else:
            hi = mid
    if best is None:      # W's own cycle is beyond the budget: lambda cannot help, the shared one kept
        return float(params["ST_LAMBDA"]), top
    lam = math.floor(lo * 1e3) / 1e3    # down to a thousandth: still within the budget
    return lam, cycle(lam)
