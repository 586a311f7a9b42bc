"""Every depth law designed for a vehicle, as the paper designs its own (docs/controllers.md "Designed for
any vehicle"): the autopilot parameters of PD, SMC, Twisting, Super-Twisting and the integral variants,
from the vehicle's numerical linearisation and its nonlinear model, never from stored numbers.

- PD: pitch gains for the paper's poles -3 +- 2j on the reduced pitch model (3.1), in the order the
  paper intends (gain on theta, gain on q: PD_SWAP_G23 = 0); G1 the paper's 2.
- Heading hold: HDG_KP, HDG_KD for taipan2003's heading poles (-0.89, -2.0) on the vehicle's yaw model,
  checked on its sway-yaw model (the report's heading_lateral_poles).
- SMC: pole placement for [0, -0.5, -0.6, -0.7] on the depth plane (K); S the left null vector of
  A - B K, oriented so that S^T B > 0 (autopilot.laws.design.oriented); the paper's eta and phi.
- Twisting, Super-Twisting: Levant's sufficient conditions with Gamma_m, Gamma_M, Phi computed on the
  nonlinear model over ENVELOPE (sigma_dot = S^T x_dot(x, -K x + u), its sensitivity gamma to u and its
  rate phi with u held), the fin limit bounding the fin, the realistic world's light trim either way;
  s0 the reach of |sigma| over that envelope: no force depends on depth, so the bounds hold for every
  depth error the autopilot accepts (DEPTH_MAX, 20 m).
- Integral variants: autopilot.laws.design's procedures on the same linearisation (integral surface scaled to
  this S^T B; PID's depth and integral gains; the steady-dive feed-forward); the reference model's dive
  rate at 70 % of the steady dive at full fin, as docs/controllers.md chooses it for taipan2003 (and at
  most 70 % of the one at the envelope's pitch); supertwisting_i's own lambda (STI_LAMBDA) from the limit
  cycle the describing function predicts with those gains (taipan.design.limit_cycles.derived_sti_lambda).

`designed_params(vehicle)` is what compare, run and campaign fly on a vehicle unless told otherwise: {} on
the paper's taipan2003, whose printed gains stay the default, the design on any other.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from autopilot.laws import design
from autopilot.laws.paper_laws import PAPER_S
from autopilot.parameters.params import OWN_PARAMS
from taipan.design import integral_design
from taipan.design import limit_cycles
from taipan_sitl.dynamics import model as mdl
from taipan_sitl.dynamics.environment import Environment
from taipan_sitl.dynamics.linearize import depth_plane_model, lateral_model, pitch_model, yaw_model
from taipan_sitl.dynamics.model import TaipanModel
from taipan_sitl.files.vehicle import DEFAULT_VEHICLE, Vehicle, cruise_rpm

PAPER_VEHICLE = DEFAULT_VEHICLE       # its printed gains are the default; every other vehicle flies its design
PAPER_G1 = 2.0                        # paper §III: the PD's depth gain
# The depth error the envelope spans: the deepest setpoint the autopilot accepts (nothing in the model
# depends on depth below the surface, so the bounds hold for any depth error).
DEPTH_SPAN_M = next(p.default for p in OWN_PARAMS if p.name == "DEPTH_MAX")
PAPER_SMC = {"SMC_ETA": 2.5, "SMC_PHI": 0.4, "ST_RHO": 0.5, "ST_SIGMA0": 0.05}   # paper (4.5), §V.A


@dataclass(frozen=True)
class Envelope:
    """Where the bounds must hold: the paper's dive and its disturbances. Per axis, samples evenly spread
    over +-the limit (surge over its band)."""
    w: float = 0.15                   # m/s: a 2 m dive's heave stays within 0.1 m/s (logs/golden)
    q: float = math.radians(10.0)     # rad/s
    theta: float = math.radians(15.0)  # the paper's dives pitch to 11 deg (logs/golden)
    speed: tuple = (0.9, 1.0, 1.1)    # x u0: the speed hold's band
    trims: tuple = (-0.005, 0.0, 0.005)   # the realistic world's 0.5 % light, either way
    samples: int = 5


ENVELOPE = Envelope()
H = 1e-6   # central differences of sigma_dot (its terms are smooth away from w = q = 0; the grid avoids 0)


def _states(model: TaipanModel, w, q, theta, speed) -> np.ndarray:
    s = np.zeros((len(w), mdl.N_STATES))
    s[:, mdl.QUAT_W], s[:, mdl.QUAT_Y] = np.cos(theta / 2.0), np.sin(theta / 2.0)
    s[:, mdl.VEL_U], s[:, mdl.VEL_W], s[:, mdl.RATE_Q] = speed, w, q
    s[:, mdl.PROP_RPM] = model.cruise_rpm
    return s


def _sigma_dot(model: TaipanModel, states, u, K, S) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """S^T x_dot for x = [w, q, theta, z] with the fin at -K x + u (ideal fins: the fin is the command); and
    the derivatives and the commands it is computed from."""
    theta = 2.0 * np.arctan2(states[:, mdl.QUAT_Y], states[:, mdl.QUAT_W])
    x = np.stack([states[:, mdl.VEL_W], states[:, mdl.RATE_Q], theta, np.zeros(len(theta))], axis=1)
    command = np.zeros((len(theta), 3))
    command[:, 0] = -x @ K + u
    command[:, 2] = model.cruise_rpm
    ds = model.derivatives(states, command)
    x_dot = np.stack([ds[:, mdl.VEL_W], ds[:, mdl.RATE_Q], states[:, mdl.RATE_Q], ds[:, mdl.POS_D]], axis=1)
    return x_dot @ S, ds, command


def surface_bounds(vehicle: Vehicle, K, S, envelope: Envelope = ENVELOPE) -> design.SurfaceBounds:
    """Gamma_m, Gamma_M (the range of d sigma_dot / d u) and Phi (the largest |d sigma_dot / dt| with u
    held) over the envelope, the fin within its limit; s0 = the largest |sigma| the envelope spans,
    sum |S_i| x limit_i with DEPTH_SPAN_M of depth error (the region where the bounds were found)."""
    K, S = np.asarray(K, dtype=float), np.asarray(S, dtype=float)
    n = envelope.samples
    axis = lambda limit: np.linspace(-limit, limit, n)   # noqa: E731 (odd n: 0 included)
    fin_max = math.radians(vehicle.params["max_deg"])
    grid = np.array(np.meshgrid(axis(envelope.w), axis(envelope.q), axis(envelope.theta),
                                np.asarray(envelope.speed) * vehicle.params["u0"], axis(fin_max),
                                indexing="ij")).reshape(5, -1)
    w, q, theta, speed, fin = grid
    x = np.stack([w, q, theta, np.zeros_like(w)], axis=1)
    u = fin + x @ K                       # the high-order term that puts the fin at `fin`
    keep = np.abs(u) <= 1.0               # Levant's band |u| <= 1 (paper 5.2, 5.3)
    w, q, theta, speed, u = w[keep], q[keep], theta[keep], speed[keep], u[keep]
    gammas, phis = [], []
    for trim in envelope.trims:
        model = TaipanModel(vehicle, ideal_fins=True, environment=Environment(buoyancy_trim=trim))
        s = _states(model, w, q, theta, speed)
        gammas.append((_sigma_dot(model, s, u + H, K, S)[0] - _sigma_dot(model, s, u - H, K, S)[0]) / (2 * H))
        _, ds, _ = _sigma_dot(model, s, u, K, S)
        ds[:, mdl.FIN_S:] = 0.0           # ideal fins: the actuator states play no part
        phis.append((_sigma_dot(model, s + H * ds, u, K, S)[0] - _sigma_dot(model, s - H * ds, u, K, S)[0]) / (2 * H))
    gamma, phi = np.concatenate(gammas), np.concatenate(phis)
    if gamma.min() <= 0.0:
        raise ValueError(f"{vehicle.name}: d sigma_dot / d u changes sign on the envelope (min {gamma.min():.3g}); "
                         "no 2-sliding design from Levant's conditions")
    return design.SurfaceBounds(gamma_m=float(gamma.min()), gamma_M=float(gamma.max()),
                                phi=float(np.abs(phi).max()),
                                s0=float(np.abs(S) @ [envelope.w, envelope.q, envelope.theta, DEPTH_SPAN_M]))


def design_laws(vehicle: Vehicle) -> dict:
    """{"params": {NAME: value} for the autopilot, "report": what each came from, with the closed-loop
    poles and Levant's conditions as checked}."""
    model = TaipanModel(vehicle)
    A, B = depth_plane_model(model)
    A3, B3 = pitch_model(model)
    smc = design.oriented(design.smc_design(A, B))
    theta_gain, q_gain = design.pd_pitch_gains(A3, B3)
    bounds = surface_bounds(vehicle, smc.K, smc.S)
    v_m, v_big = design.twisting_gains(bounds)
    st_w, st_lambda = design.super_twisting_gains(bounds)
    integral = design.smc_integral_design(A, B)
    integral_S = integral.S * (smc.StB / integral.StB)        # the integral surface at this S^T B, > 0
    pid_g1, pid_ki = design.pid_integral_gains(A, B, theta_gain, q_gain)
    ff_w, ff_theta, ff_fin = design.steady_dive(A, B)
    yaw_A, yaw_B = yaw_model(model)
    hdg_kp, hdg_kd = design.heading_gains(yaw_A, yaw_B)
    lateral_A, lateral_B = lateral_model(model)
    p = vehicle.params
    fin_max = math.radians(p["max_deg"])
    # 70 % of the steady dive rate at full fin, and of the one at the envelope's pitch (a plant with little
    # pitch stiffness dives steeply on a small fin: taipan-physical's full fin would ask for 58 deg of pitch)
    ref_w_max = 0.7 * min(fin_max / abs(ff_fin), ENVELOPE.theta / abs(ff_theta))
    params = {
        "PD_G1": PAPER_G1, "PD_G2": theta_gain, "PD_G3": q_gain, "PD_SWAP_G23": 0.0,
        **{f"SMC_K{i + 1}": float(k) for i, k in enumerate(smc.K)},
        **{f"SMC_S{i + 1}": float(s) for i, s in enumerate(smc.S)},
        "SMC_ETA": PAPER_SMC["SMC_ETA"], "SMC_PHI": PAPER_SMC["SMC_PHI"],
        "TW_VM": v_m, "TW_VMAX": v_big, "ST_W": st_w, "ST_LAMBDA": st_lambda,
        "ST_RHO": PAPER_SMC["ST_RHO"], "ST_SIGMA0": PAPER_SMC["ST_SIGMA0"],
        "PID_G1": pid_g1, "PID_KI": pid_ki,
        **{f"SMCI_K{i + 1}": float(k) for i, k in enumerate(integral.K)},
        **{f"SMCI_S{i + 1}": float(s) for i, s in enumerate(integral_S)},
        "FF_W": ff_w, "FF_THETA": ff_theta, "FF_FIN": ff_fin,
        "REF_W_MAX": ref_w_max, "REF_A_MAX": ref_w_max / 2.0,
        "HDG_KP": hdg_kp, "HDG_KD": hdg_kd,
        "FIN_MAX_DEG": p["max_deg"], "RPM_MAX": p["rpm_max"], "RPM_CRUISE": cruise_rpm(p), "SPD_CRUISE": p["u0"],
    }
    hold = integral_design.bounded_gains(vehicle, params, bounds)     # Levant's switching gains bounded by their cycle
    params.update(hold["params"])
    # supertwisting_i's own lambda, from the limit cycle the describing function predicts with these gains
    params["STI_LAMBDA"], sti_cycle = limit_cycles.derived_sti_lambda(vehicle, params)
    Aa, Ba = design.augment_with_integral(A, B)
    report = {
        "vehicle": vehicle.name, "vehicle_sha256": vehicle.sha256, "A": A.tolist(), "B": B.tolist(),
        "smc_poles": _pairs(design.closed_loop_poles(A, B, smc.K)), "StB": smc.StB,
        "pd_pitch_poles": _pairs(design.pitch_closed_loop_poles(A3, B3, theta_gain, q_gain)),
        "pd_depth_poles": _pairs(design.closed_loop_poles(A, B, design.pd_gain_vector(PAPER_G1, theta_gain, q_gain))),
        "smc_i_poles": _pairs(design.closed_loop_poles(Aa, Ba, integral.K)),
        "pid_poles": _pairs(design.pid_closed_loop_poles(A, B, pid_g1, theta_gain, q_gain, pid_ki)),
        # the yaw model the heading gains place, and the sway-yaw model they are checked on
        "heading_poles": _pairs(design.heading_closed_loop_poles(yaw_A, yaw_B, hdg_kp, hdg_kd)),
        "heading_lateral_poles": _pairs(design.heading_closed_loop_poles(lateral_A, lateral_B, hdg_kp, hdg_kd)),
        "bounds": {"gamma_m": bounds.gamma_m, "gamma_M": bounds.gamma_M, "phi": bounds.phi, "s0": bounds.s0,
                   "envelope": {"w": ENVELOPE.w, "q": ENVELOPE.q, "theta": ENVELOPE.theta,
                                "speed": list(ENVELOPE.speed), "trims": list(ENVELOPE.trims)}},
        "twisting_conditions": design.twisting_conditions(bounds, v_m, v_big),
        "super_twisting_conditions": design.super_twisting_conditions(bounds, st_w, st_lambda, PAPER_SMC["ST_RHO"]),
        "sti_lambda_cycle": sti_cycle,
        "paper_surface": {"S": list(PAPER_S)},
        "levant_gains": {"TW_VM": v_m, "TW_VMAX": v_big, "ST_W": st_w, "ST_LAMBDA": st_lambda},
        "hold_gains": hold["report"],
    }
    return {"params": params, "report": report}


def predicted_offsets(vehicle: Vehicle, params: dict) -> dict[str, float]:
    """The steady depth error of each paper law with `params` on the vehicle's linearisation, its drift
    at trim the constant force (a vehicle whose B differs from W, remus100's 7 N light)."""
    model = TaipanModel(vehicle, ideal_fins=True)
    A, B = depth_plane_model(model)
    state = model.trim_state()
    ds = model.derivatives(state, model.trim_command())
    drift = [ds[mdl.VEL_W], ds[mdl.RATE_Q], ds[mdl.QUAT_Y] * 2.0, ds[mdl.POS_D]]   # level: theta_dot = 2 qy_dot
    return design.steady_offsets(A, B, drift, params)


def _pairs(poles) -> list[list[float]]:
    return [[float(z.real), float(z.imag)] for z in np.asarray(poles, dtype=complex)]


@functools.lru_cache(maxsize=16)
def _designed(path: str, sha256: str) -> dict:
    from taipan_sitl.files.vehicle import load_vehicle

    vehicle = load_vehicle(path)
    if vehicle.sha256 != sha256:     # the file changed since: design the vehicle as it was handed over
        raise ValueError(f"{path} changed while designing")
    return design_laws(vehicle)


def designed(vehicle: Vehicle) -> dict:
    """design_laws(vehicle), once per vehicle file and content in a process."""
    try:
        return _designed(str(vehicle.path), vehicle.sha256)
    except (ValueError, OSError):
        return design_laws(vehicle)    # a vehicle built in memory (a campaign's draw, a scaled copy)


def designed_params(vehicle: Vehicle) -> dict[str, float]:
    """What a run flies on `vehicle` unless told otherwise: {} (the paper's printed gains, the table's
    defaults) on taipan2003, its own design on any other vehicle."""
    if vehicle.name == PAPER_VEHICLE:
        return {}
    return dict(designed(vehicle)["params"])
