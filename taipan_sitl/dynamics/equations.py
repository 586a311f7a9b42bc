"""The equations of motion as functions of their constants (docs/model.md §1, §7): `equation_constants`
computes every number they read from a vehicle's parameters, its calibrated lift and an environment, as
nested tuples of plain floats; `rates` and `step` take them as an argument. The one-vehicle model
(taipan_sitl.dynamics.model) runs these functions in Python, the batch (taipan_sitl.batch.batch_kernel)
compiles the same functions with numba and passes each run's row (`flatten_constants`, PARAM_NAMES)."""
from __future__ import annotations

import math

import numpy as np

from taipan_sitl.batch.batch_step import rk4_slope, stage
from taipan_sitl.dynamics.environment import SURFACE_SLICES, Environment
from taipan_sitl.dynamics.forces import (FORCE_NAMES, clip, force_constants, forces, hydro_coefficients, rotation,
                                shear_term)
from taipan_sitl.dynamics.hull import (HULL_NAMES, SURFACE_PARTS, accelerations, emerged, surface_constants,
                              surface_forces)


# The constants `rates` and `step` read, in the order they unpack them: the inverses of M's two blocks,
# the actuators' lags and limits, the current and its shear, and the flags of the current and the surface.
RATES_NAMES = (*(f"lon_inv{i}" for i in range(9)), *(f"lat_inv{i}" for i in range(9)), "inv_servo",
               "inv_motor", "rate_max", "fin_max", "rpm_max", "has_current", "current_n", "current_e",
               "current_d", "shear_n", "shear_e", "shear_d", "surface")
FIN_MAX, RPM_MAX, SURFACE = (RATES_NAMES.index(name) for name in ("fin_max", "rpm_max", "surface"))


def body_constants(p: dict[str, float], mm: np.ndarray, lift: dict[str, float], env: Environment):
    """(buoyancy with the trim, hydrodynamic coefficients, the submerged force body's constants): the
    forces part of equation_constants, alone for the lift calibration."""
    buoyancy = p["buoyancy"] + env.buoyancy_trim * p["weight"]
    hydro = hydro_coefficients(p, lift)
    return buoyancy, hydro, force_constants(mm.tolist(), hydro, p["weight"] - buoyancy, p["weight"] * p["zg"],
                                            env.external_force_body + env.external_moment_body,
                                            shear_term(p, env))


def equation_constants(p: dict[str, float], mm: np.ndarray, lift: dict[str, float],
                       environment: Environment | None = None, geometry: dict[str, float] | None = None,
                       slices: int = SURFACE_SLICES) -> tuple:
    """(rates, forces, surface): every number the equations read, as nested tuples of plain floats
    (RATES_NAMES; forces.FORCE_NAMES; hull.surface_constants). The equations take them as an argument, so
    one compiled batch step serves every vehicle (taipan_sitl.batch.batch_params flattens them to one row per
    run). Plain floats: numpy scalars would make every single-vehicle operation ~5x slower. An
    environment feature that is off is a zero flag its branch tests, so the ideal world runs today's
    operations, float for float."""
    env = Environment() if environment is None else environment
    # M is block diagonal in (u, w, q) and (v, p, r); each block is inverted once here.
    lon = np.linalg.inv(mm[np.ix_([0, 2, 4], [0, 2, 4])]).ravel().tolist()
    lat = np.linalg.inv(mm[np.ix_([1, 3, 5], [1, 3, 5])]).ravel().tolist()
    buoyancy, hydro, force_k = body_constants(p, mm, lift, env)
    rates_k = tuple(float(x) for x in (
        *lon, *lat, 1.0 / p["servo_tau"], 1.0 / p["motor_tau"], math.radians(p["rate_max_deg_s"]),
        math.radians(p["max_deg"]), p["rpm_max"], env.has_current, *env.current_ned, *env.current_shear_ned,
        env.surface))
    return rates_k, force_k, surface_constants(p, hydro, buoyancy, env, geometry, slices)


def clipped_targets(ds, dr, rpm, rates_k, ideal_fins):
    """What the actuators move towards: the command clipped to the limits (fins only when not ideal);
    floats or arrays."""
    if not ideal_fins:
        ds, dr = clip(ds, rates_k[FIN_MAX]), clip(dr, rates_k[FIN_MAX])
    return ds, dr, clip(rpm, rates_k[RPM_MAX])


def rates(s, targets, k, ideal_fins, free_surface=True):
    """The state's derivative for actuator targets (clipped_targets) and constants k
    (equation_constants); floats, numpy columns or compiled. free_surface=False: the caller has checked
    that k's surface flag is off, so the compiled batch step, where it is a constant, leaves the surface
    code out (its call would stop LLVM from vectorising the step across runs, docs/model.md §7)."""
    _, _, d, e0, e1, e2, e3, u, v, w, pr, q, r, fs, fr, rpm = s
    ts, tr, trpm = targets
    rates_k, force_k, surface_k = k
    l00, l01, l02, l10, l11, l12, l20, l21, l22, t00, t01, t02, t10, t11, t12, t20, t21, t22, \
        inv_servo, inv_motor, rate_max, _, _, has_current, cn, ce, cd, sn, se, sd, surface = rates_k
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = rotation(e0, e1, e2, e3)
    if ideal_fins:
        fin_s, fin_r = ts, tr
        dfs = dfr = 0.0 * fs        # fins follow the command instantly (set after each step)
    else:
        fin_s, fin_r = fs, fr
        dfs = clip((ts - fs) * inv_servo, rate_max)
        dfr = clip((tr - fr) * inv_servo, rate_max)
    if free_surface and surface and emerged(d, r31, r32, r33, surface_k):
        au, av, aw, ap, aq, ar = accelerations(surface_forces(s, fin_s, fin_r, r31, r32, r33, surface_k),
                                               surface_k)
    else:
        fx, fy, fz, mx, my, mz = forces(s, fin_s, fin_r, r31, r32, r33, force_k)
        au, aw, aq = l00 * fx + l01 * fz + l02 * my, l10 * fx + l11 * fz + l12 * my, \
            l20 * fx + l21 * fz + l22 * my
        av, ap, ar = t00 * fy + t01 * mx + t02 * mz, t10 * fy + t11 * mx + t12 * mz, \
            t20 * fy + t21 * mx + t22 * mz
    # eta_dot = J(eta) nu_r + v_c(z): the velocities are the water's, the current carries the vehicle.
    dn, de, dd = r11 * u + r12 * v + r13 * w, r21 * u + r22 * v + r23 * w, r31 * u + r32 * v + r33 * w
    if has_current:
        dn, de, dd = dn + (cn + d * sn), de + (ce + d * se), dd + (cd + d * sd)
    # Quaternion kinematics: q_dot = 1/2 q * (0, omega).
    hp, hq, hr = 0.5 * pr, 0.5 * q, 0.5 * r
    return (dn, de, dd,
            -e1 * hp - e2 * hq - e3 * hr,
            e0 * hp + e2 * hr - e3 * hq,
            e0 * hq + e3 * hp - e1 * hr,
            e0 * hr + e1 * hq - e2 * hp,
            au, av, aw, ap, aq, ar,
            dfs, dfr, (trpm - rpm) * inv_motor)


def step(s, targets, h, k, ideal_fins, free_surface=True):
    """One classical RK4 step of one vehicle (16 floats in a sequence; returns a tuple): quaternion
    renormalised (a projection, which keeps the step fourth-order), fin angles held inside their end
    stops, or in paper mode where they were commanded. free_surface: as `rates`."""
    h2 = 0.5 * h
    k1 = rates(s, targets, k, ideal_fins, free_surface)
    k2 = rates(stage(s, h2, k1), targets, k, ideal_fins, free_surface)
    k3 = rates(stage(s, h2, k2), targets, k, ideal_fins, free_surface)
    k4 = rates(stage(s, h, k3), targets, k, ideal_fins, free_surface)
    return finish_step(s, rk4_slope(k1, k2, k3, k4), h, targets, k, ideal_fins)


def finish_step(s, slope, h, targets, k, ideal_fins):
    """The end of an RK4 step from its slope (rk4_slope of the four stages): the new state, quaternion
    renormalised, fins held inside their end stops or, in paper mode, where they were commanded; shared by
    `step` and the moving water's step (taipan_sitl.dynamics.sea)."""
    n, e, d, e0, e1, e2, e3, u, v, w, pr, q, r, fs, fr, rpm = stage(s, h / 6.0, slope)
    scale = 1.0 / math.sqrt(e0 * e0 + e1 * e1 + e2 * e2 + e3 * e3)
    if ideal_fins:
        fs, fr = targets[0], targets[1]
    else:
        fin_max = k[0][FIN_MAX]
        fs, fr = clip(fs, fin_max), clip(fr, fin_max)
    return (n, e, d, e0 * scale, e1 * scale, e2 * scale, e3 * scale, u, v, w, pr, q, r, fs, fr, rpm)


# The constants as one row per run (taipan_sitl.batch.batch_params): the blocks in the order of
# equation_constants' nesting, (rates, forces, (hull, dry, wet, fin)).
BLOCKS = (("rates", RATES_NAMES), ("forces", FORCE_NAMES), ("hull", HULL_NAMES),
          *((part, FORCE_NAMES) for part in SURFACE_PARTS))
PARAM_NAMES: tuple[str, ...] = tuple(f"{block}.{name}" for block, names in BLOCKS for name in names)
N_PARAMS = len(PARAM_NAMES)
# (start, stop) of each block in a row, and the same flattened, as the compiled step takes them.
BOUNDS = tuple((sum(len(n) for _, n in BLOCKS[:i]), sum(len(n) for _, n in BLOCKS[:i + 1]))
               for i in range(len(BLOCKS)))
FLAT_BOUNDS = tuple(x for bound in BOUNDS for x in bound)


def flatten_constants(constants: tuple) -> np.ndarray:
    """equation_constants' nesting as one row (N_PARAMS,) of float64, in PARAM_NAMES order."""
    rates_k, force_k, (hull_k, *parts) = constants
    return np.array([*rates_k, *force_k, *hull_k, *(x for part in parts for x in part)], dtype=np.float64)
