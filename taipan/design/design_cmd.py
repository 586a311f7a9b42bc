"""`taipan design [--vehicle NAME] [--json]`: the paper's controller design on a vehicle's linearisation.

Everything is computed from the numerical linearisation of the nonlinear model
(taipan_sitl.dynamics.linearize), never from stored matrices: A, B and open-loop poles; the SMC K and S (paper
§IV procedure); the PD pitch gains (paper §III); the closed-loop poles of the paper's own gains on this
vehicle; the relative error of K and S against the printed values; and the surge-free linearisation with how
much its K and S differ.
"""
from __future__ import annotations

import json
import sys

import numpy as np

from autopilot.laws.controllers import PAPER_K, PAPER_S
from autopilot.parameters.param_file import write_parm
from taipan_sitl.files.vehicle import DEFAULT_VEHICLE, VehicleError, list_vehicles, load_vehicle


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "design", help="linearise a vehicle and run the paper's SMC and PD design on it",
        description=__doc__.split("\n\n")[0])
    parser.add_argument("--vehicle", default=DEFAULT_VEHICLE,
                        help=f"vehicle name ({', '.join(list_vehicles())}) or path to a .toml file "
                        f"(default {DEFAULT_VEHICLE})")
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object")
    parser.add_argument("--parm", metavar="FILE", default=None,
                        help="write every law's designed gains for this vehicle (taipan.design.gains) to FILE in "
                        "MAVProxy's .parm format, for taipan-autopilot --param-file or taipan run/compare/"
                        "campaign --param-file")
    parser.set_defaults(func=run)


def run(args) -> int:
    try:
        vehicle = load_vehicle(args.vehicle)
    except VehicleError as exc:
        print(f"taipan design: {exc}", file=sys.stderr)
        return 2
    from taipan_sitl.dynamics.model import TaipanModel

    from taipan.design import gains   # scipy: imported here, not for `taipan --help`

    result = compute(TaipanModel(vehicle))
    try:
        laws = gains.design_laws(vehicle)
    except ValueError as exc:
        print(f"taipan design: {exc}", file=sys.stderr)
        return 1
    result["laws"] = laws
    if args.parm is not None:
        try:
            write_parm(args.parm, laws["params"], comments=parm_comments(vehicle))
        except OSError as exc:
            print(f"taipan design: --parm {args.parm}: {exc.strerror or exc}", file=sys.stderr)
            return 2
    print(json.dumps(result, indent=2) if args.json else report(result) + "\n\n" + laws_report(laws))
    if args.parm is not None and not args.json:
        print(f"wrote {args.parm}")
    return 0


def parm_comments(vehicle) -> list[str]:
    return [f"Every depth law designed for vehicle {vehicle.name} (sha256 {vehicle.sha256[:16]}) by "
            f"`taipan design --vehicle {vehicle.name} --parm`",
            "PD and SMC by the paper's pole placement on its linearisation, "
            "Twisting and Super-Twisting from Levant's conditions", "with bounds computed on its model, the "
            "integral variants by autopilot.laws.design (docs/controllers.md \"Designed for any vehicle\")"]


def _fmt_cycle(c: dict | None) -> str:
    if c is None:
        return "no limit cycle predicted above the surface's frequency (the shared ST_LAMBDA kept)"
    verdict = (f"within the budget {c['budget_deg_s']:.3g}, half the servo's rate" if c["within"] else
               f"beyond the budget {c['budget_deg_s']:.3g} at any lambda: the shared ST_LAMBDA kept")
    return (f"predicted cycle {c['fin_deg']:.3g} deg at {c['hz']:.3g} Hz, peak fin rate "
            f"{c['peak_rate_deg_s']:.3g} deg/s ({verdict})")


def laws_report(laws: dict) -> str:
    r, p = laws["report"], laws["params"]
    b = r["bounds"]

    def ok(conditions):
        return "all hold" if all(conditions.values()) else "NOT ALL HOLD: " + ", ".join(
            k for k, v in conditions.items() if not v)
    return "\n".join([
        "Every law designed for this vehicle (taipan.design.gains; `--parm FILE` writes them):",
        f"  PD: gain on theta {p['PD_G2']:.5g}, on q {p['PD_G3']:.5g} (PD_SWAP_G23 = 0), "
        f"G1 {p['PD_G1']:g}; pitch poles {_fmt_poles(r['pd_pitch_poles'])}; "
        f"depth loop {_fmt_poles(r['pd_depth_poles'])}",
        f"  SMC: K = {_fmt_vec([p[f'SMC_K{i}'] for i in range(1, 5)])}, S = "
        f"{_fmt_vec([p[f'SMC_S{i}'] for i in range(1, 5)])} (S^T B = {r['StB']:+.4f} > 0); "
        f"poles {_fmt_poles(r['smc_poles'])}",
        f"  bounds on the envelope: Gamma_m {b['gamma_m']:.4g}, Gamma_M {b['gamma_M']:.4g}, "
        f"Phi {b['phi']:.4g}, s0 {b['s0']:.4g}",
        f"  Twisting: Levant's Vm {r['levant_gains']['TW_VM']:.4g}, VM {r['levant_gains']['TW_VMAX']:.4g}: "
        f"conditions {ok(r['twisting_conditions'])}",
        f"  Super-Twisting: Levant's W {r['levant_gains']['ST_W']:.4g}, lambda {r['levant_gains']['ST_LAMBDA']:.4g}, "
        f"rho {p['ST_RHO']:g}: conditions {ok(r['super_twisting_conditions'])}",
        *_hold_lines(p, r["hold_gains"]),
        f"  supertwisting_i: lambda {p['STI_LAMBDA']:.4g} (STI_LAMBDA): {_fmt_cycle(r['sti_lambda_cycle'])}",
        f"  PID: G1 {p['PID_G1']:.5g}, ki {p['PID_KI']:.5g}; poles {_fmt_poles(r['pid_poles'])}",
        f"  integral surface: K = {_fmt_vec([p[f'SMCI_K{i}'] for i in range(1, 6)])}, S = "
        f"{_fmt_vec([p[f'SMCI_S{i}'] for i in range(1, 6)])}; poles {_fmt_poles(r['smc_i_poles'])}",
        f"  feed-forward per m/s of dive: w {p['FF_W']:.5g}, theta {p['FF_THETA']:.5g}, "
        f"fin {p['FF_FIN']:.5g}; reference dive rate {p['REF_W_MAX']:.4g} m/s",
        f"  heading hold: HDG_KP {p['HDG_KP']:.4g}, HDG_KD {p['HDG_KD']:.4g}; "
        f"yaw poles {_fmt_poles(r['heading_poles'])}; with sway {_fmt_poles(r['heading_lateral_poles'])}",
    ])


def _hold_lines(p: dict, hold: dict) -> list[str]:
    """The switching gains flown (taipan.design.integral_design) and the cycle each predicts."""
    if "error" in hold:
        return [f"  flown: Levant's ({hold['error']})"]
    budget = f"{1000 * hold['depth_amplitude_m']:g} mm of depth, {hold['rate_budget_deg_s']:g} deg/s of fin"
    lines = [f"  flown (cycle budget {budget}; {hold['delay_ms']:g} ms, the servo lag; Phi {hold['phi']:.4g} "
             "on the envelope):"]
    for law, gains, noise in (("twisting", f"Vm {p['TW_VM']:.4g}, VM {p['TW_VMAX']:.4g}", " with the sensors' noise"),
                              ("super_twisting", f"W {p['ST_W']:.4g}, lambda {p['ST_LAMBDA']:.4g}", "")):
        c = hold[law]["flown"]
        within = (c["depth_amplitude_m"] <= hold["depth_amplitude_m"] * (1 + 1e-6)
                  and c["fin_rate_deg_s"] <= hold["rate_budget_deg_s"] * (1 + 1e-6))
        lines.append(f"    {law.replace('_', '-')}: {gains}: cycle{noise} {1000 * c['depth_amplitude_m']:.2g} mm, fin "
                     f"{c['fin_amplitude_deg']:.3g} deg at {c['frequency_hz']:.3g} Hz "
                     f"({'within the budget' if within else 'BEYOND the budget: the smallest found'}); "
                     f"covers Phi {hold[law]['phi_covered']:.3g}")
    return lines


def compute(model) -> dict:
    """`model`: a taipan_sitl.dynamics.model.TaipanModel."""
    # Here, not at the top: scipy.signal costs seconds, which `taipan --help` need not pay.
    from autopilot.laws import design
    from taipan_sitl.dynamics.linearize import depth_plane_model, longitudinal_model, pitch_model

    A, B = depth_plane_model(model)
    smc = design.smc_design(A, B)
    A3, B3 = pitch_model(model)
    g2, g3 = design.pd_pitch_gains(A3, B3)
    pd = design.PAPER_PD
    paper_smc_poles = design.closed_loop_poles(A, B, PAPER_K)

    def pd_case(theta_gain: float, q_gain: float) -> dict:
        full = design.closed_loop_poles(A, B, design.pd_gain_vector(pd["PD_G1"], theta_gain, q_gain))
        return {"theta_gain": theta_gain, "q_gain": q_gain,
                "pitch_poles": _poles(design.pitch_closed_loop_poles(A3, B3, theta_gain, q_gain)),
                "closed_loop_poles": _poles(full), "stable": _stable(full)}

    A5, B5 = longitudinal_model(model)
    # Surge free: the controllers still feed back x = [w, q, theta, z]; design on the (w, q, theta, z)
    # block of the surge-free model (the m*zg inertia coupling is in its M^-1), and check the 5-state loop.
    free = design.smc_design(A5[1:, 1:], B5[1:])
    free_loop = design.closed_loop_poles(A5, B5, np.concatenate([[0.0], smc.K]))
    return {
        "vehicle": model.vehicle.name,
        "vehicle_sha256": model.vehicle.sha256,
        "u0": model.u0,
        "cruise_rpm": model.cruise_rpm,
        "states": ["w", "q", "theta", "z"],
        "A": A.tolist(), "B": B.tolist(),
        "open_loop_poles": _poles(design.sort_poles(np.linalg.eigvals(A))),
        "smc": {"poles": list(design.SMC_POLES), "K": smc.K.tolist(), "S": smc.S.tolist(),
                "StB": smc.StB, "closed_loop_poles": _poles(smc.closed_loop_poles)},
        "pd": {"G2": g2, "G3": g3, "pitch_poles": _poles(design.PD_PITCH_POLES),
               "pitch_model": {"A": A3.tolist(), "B": B3.tolist()}},
        "paper_gains": {
            "smc": {"K": list(PAPER_K), "closed_loop_poles": _poles(paper_smc_poles),
                    "stable": _stable(paper_smc_poles)},
            "pd_printed": pd_case(pd["PD_G2"], pd["PD_G3"]),
            "pd_swapped": pd_case(pd["PD_G3"], pd["PD_G2"]),
        },
        "paper_error": design.paper_errors(smc),
        "surge_free": {
            "states": ["u - u0", "w", "q", "theta", "z"], "A": A5.tolist(), "B": B5.tolist(),
            "open_loop_poles": _poles(design.sort_poles(np.linalg.eigvals(A5))),
            "K": free.K.tolist(), "S": free.S.tolist(),
            "K_change": design.relative_error(free.K, smc.K),
            "S_change": design.relative_error(free.S, smc.S),
            "closed_loop_poles_with_decoupled_K": _poles(free_loop),
        },
    }


def _poles(poles) -> list[list[float]]:
    """Complex poles as [re, im] pairs (JSON has no complex numbers)."""
    return [[float(p.real), float(p.imag)] for p in np.asarray(poles, dtype=complex)]


def _stable(poles) -> bool:
    """Stable apart from the depth integrator (the free z, a pole at 0 by construction)."""
    real = np.sort(np.asarray(poles, dtype=complex).real)[::-1]
    return bool(real[0] < 1e-9 and (len(real) < 2 or real[1] < -1e-9))


def _fmt_poles(pairs) -> str:
    def one(re, im):
        if abs(im) < 5e-5:
            return f"{re:.4g}"
        return f"{re:.4g}{'+' if im > 0 else '-'}{abs(im):.4g}j"
    return ", ".join(one(*p) for p in pairs)


def _fmt_vec(values, digits=5) -> str:
    return "[" + ", ".join(f"{v:.{digits}g}" if abs(v) > 1e-9 else "0" for v in values) + "]"


def report(r: dict) -> str:
    smc, pd, pg, sf = r["smc"], r["pd"], r["paper_gains"], r["surge_free"]
    lines = [
        f"TAIPAN design for vehicle '{r['vehicle']}' (u0 = {r['u0']:g} m/s, "
        f"cruise {r['cruise_rpm']:.1f} rpm)",
        "",
        "Depth-plane linearisation (numerical, surge decoupled), x = [w, q, theta, z], u = delta_s:",
        *(f"  A[{i}] = {_fmt_vec(row)}" for i, row in enumerate(r["A"])),
        f"  B    = {_fmt_vec(r['B'])}",
        f"  open-loop poles: {_fmt_poles(r['open_loop_poles'])}",
        "",
        f"SMC (paper §IV): poles {smc['poles']}",
        f"  K = {_fmt_vec(smc['K'])}   (delta = -K x; paper {_fmt_vec(PAPER_K)})",
        f"  S = {_fmt_vec(smc['S'])}   (paper {_fmt_vec(PAPER_S)})",
        f"  S^T B = {smc['StB']:+.4f}; largest relative error vs paper: "
        f"K {r['paper_error']['K']:.2e}, S {r['paper_error']['S']:.2e}",
        "",
        "PD (paper §III) for pitch poles -3 +- 2j on the reduced pitch model (3.1):",
        f"  gain on theta G2 = {pd['G2']:.4f}, gain on q G3 = {pd['G3']:.4f}   (paper prints G2 = 5.209, "
        "G3 = 12.963)",
        "",
        "The paper's own gains on this vehicle:",
        f"  SMC K: closed-loop poles {_fmt_poles(pg['smc']['closed_loop_poles'])}"
        f" -> {'stable' if pg['smc']['stable'] else 'UNSTABLE'}",
    ]
    for key, label in (("pd_printed", "PD as printed (5.209 on theta, 12.963 on q)"),
                       ("pd_swapped", "PD swapped (12.963 on theta, 5.209 on q)")):
        case = pg[key]
        lines += [f"  {label}:",
                  f"    pitch poles (3.1): {_fmt_poles(case['pitch_poles'])}",
                  f"    depth loop with G1 = 2: {_fmt_poles(case['closed_loop_poles'])}"
                  f" -> {'stable' if case['stable'] else 'UNSTABLE'}"]
    lines += [
        "",
        "Surge free (full (u, w, q) mass matrix; m*zg couples surge and pitch):",
        f"  open-loop poles: {_fmt_poles(sf['open_loop_poles'])}",
        f"  K = {_fmt_vec(sf['K'])}  (changes by {100 * sf['K_change']:.3f} %)",
        f"  S = {_fmt_vec(sf['S'])}  (changes by {100 * sf['S_change']:.3f} %)",
        f"  5-state loop with the decoupled K: {_fmt_poles(sf['closed_loop_poles_with_decoupled_K'])}",
    ]
    return "\n".join(lines)
