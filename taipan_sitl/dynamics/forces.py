"""The model's force body (docs/model.md §1): the generalized forces of one mass matrix, one set of
hydrodynamic coefficients, a net weight, a body load and a sheared current, written in component form
without trig so the same function runs on floats, on numpy columns and compiled by numba; and the two
float helpers every equation shares (the rotation matrix from the quaternion, a symmetric clip)."""
from __future__ import annotations

from typing import Any

import numpy as np

from taipan_sitl.dynamics.environment import Environment


# Hydrodynamic coefficients a force function binds (the added mass is in its mass matrix).
HYDRO_NAMES = ("zuw", "zuq", "muw", "muq", "yuv", "yur", "nuv", "nur", "kup", "xuu", "zww", "zqq", "mww",
               "mqq", "kpp", "yvv", "yrr", "nvv", "nrr", "zd", "md", "yd", "nd", "kt", "kq")


def hydro_coefficients(p: dict[str, float], lift: dict[str, float]) -> dict[str, float]:
    c = {k: float(v) for k, v in lift.items()}
    # Roll damping of four fins at radius r_f, each a quarter of the stern-plane pair's lift slope
    # (docs/model.md §1): K = -2 |Z_uu_delta| r_f^2 |u| p; or the file's total Kp at u0.
    c["kup"] = p["Kp"] / abs(p["u0"]) if "Kp" in p else -2.0 * abs(p["Zuu_delta"]) * p["fin_radius"] ** 2
    c["xuu"], c["zww"], c["zqq"], c["mww"], c["mqq"], c["kpp"] = (p[k] for k in ("Xuu", "Zww", "Zqq", "Mww",
                                                                              "Mqq", "Kpp"))
    # Lateral cross-flow: the file's, or the mirror of the vertical (docs/model.md §1).
    c["yvv"], c["yrr"], c["nvv"], c["nrr"] = (float(p[k]) if k in p else mirror for k, mirror in (
        ("Yvv", c["zww"]), ("Yrr", -c["zqq"]), ("Nvv", -c["mww"]), ("Nrr", c["mqq"])))
    c["zd"], c["md"] = p["Zuu_delta"], p["Muu_delta"]
    # Rudder: the file's, or the mirror of the stern planes, delta_r = -delta'.
    c["yd"] = float(p["Yuu_delta"]) if "Yuu_delta" in p else -c["zd"]
    c["nd"] = float(p["Nuu_delta"]) if "Nuu_delta" in p else c["md"]
    c["kt"] = p["thrust_coeff"]
    c["kq"] = float(p.get("torque_coeff", 0.0))     # propeller roll torque K = kq n|n| (docs/model.md §1)
    return c


def shear_term(p: dict[str, float], env: Environment):
    """(m, m zg, current_d at z = 0, shear_n, shear_e, shear_d) for the rigid-body term of a sheared
    current, or None without shear."""
    if env.current_shear_ned == (0.0, 0.0, 0.0):
        return None
    return (p["mass"], p["mass"] * p["zg"], env.current_ned[2], *env.current_shear_ned)


# The constants of one force body, in the order `forces` unpacks them: the non-zero entries of M, the
# hydrodynamic coefficients, the net weight and weight moment arm, the body load, the sheared current's
# rigid-body term, and the two flags that skip the load and shear terms when they are absent.
MASS_NAMES = ("m_uu", "m_uq", "m_vv", "m_vp", "m_vr", "m_ww", "m_wq", "m_pv", "m_pp", "m_qu", "m_qw", "m_qq",
              "m_rv", "m_rr")
FORCE_NAMES = (*MASS_NAMES, *HYDRO_NAMES, "net_weight", "w_zg", "load_x", "load_y", "load_z", "load_k",
               "load_m", "load_n", "has_load", "shear_m", "shear_m_zg", "shear_c_d", "shear_n", "shear_e",
               "shear_d", "has_shear")


def force_constants(mm, c: dict[str, float], net_weight: float, w_zg: float, load: tuple,
                    shear: tuple | None = None) -> tuple:
    """The constants `forces` reads (FORCE_NAMES, plain floats) for a mass matrix mm (nested lists),
    hydrodynamic coefficients c, a net weight W - B through the origin, a weight moment arm W zg, a
    constant body load (6 numbers) and the rigid-body term of a sheared current (shear_term, or None).
    Every term is linear in these constants, so the surface model builds its parts (rigid body and
    weight; added mass and damping; fins) from this one body with the other constants zero."""
    mass = (mm[0][0], mm[0][4], mm[1][1], mm[1][3], mm[1][5], mm[2][2], mm[2][4], mm[3][1], mm[3][3],
            mm[4][0], mm[4][2], mm[4][4], mm[5][1], mm[5][5])
    has_shear = shear is not None
    return tuple(float(x) for x in (*mass, *(c[k] for k in HYDRO_NAMES), net_weight, w_zg, *load,
                                    any(load), *(shear if shear is not None else (0.0,) * 6), has_shear))


def forces(s, fin_s, fin_r, gx, gy, gz, k):
    """Generalized forces [X Y Z K M N] of the force body k (force_constants); (gx, gy, gz) is the down
    direction in body axes."""
    m_uu, m_uq, m_vv, m_vp, m_vr, m_ww, m_wq, m_pv, m_pp, m_qu, m_qw, m_qq, m_rv, m_rr, \
        zuw, zuq, muw, muq, yuv, yur, nuv, nur, kup, xuu, zww, zqq, mww, mqq, kpp, yvv, yrr, nvv, nrr, \
        zd, md, yd, nd, kt, kq, net_weight, w_zg, lx, ly, lz, lk, lm, ln, has_load, \
        m_rb, m_zg, c_d, s_n, s_e, s_d, has_shear = k
    u, v, w, pr, q, r = s[7:13]
    # Kirchhoff: C(nu) nu = [w x p_lin ; v x p_lin + w x h] with [p_lin; h] = M nu.
    px = m_uu * u + m_uq * q
    py = m_vv * v + m_vp * pr + m_vr * r
    pz = m_ww * w + m_wq * q
    hx = m_pv * v + m_pp * pr
    hy = m_qu * u + m_qw * w + m_qq * q
    hz = m_rv * v + m_rr * r
    # Lift-like (~|u|) and cross-flow (~|x|) damping, grouped per velocity component.
    au, aw, aq, av, ar = abs(u), abs(w), abs(q), abs(v), abs(r)
    uu = u * au
    ufs, ufr = uu * fin_s, uu * fin_r
    fx = r * py - q * pz + xuu * uu + kt * s[15] * abs(s[15])
    fy = (pr * pz - r * px + v * (yuv * au + yvv * av) + r * (yur * au + yrr * ar) + yd * ufr)
    fz = (q * px - pr * py + w * (zuw * au + zww * aw) + q * (zuq * au + zqq * aq) + zd * ufs)
    mx = (w * py - v * pz + r * hy - q * hz + pr * (kup * au + kpp * abs(pr)) - w_zg * gy)
    my = (u * pz - w * px + pr * hz - r * hx + w * (muw * au + mww * aw) + q * (muq * au + mqq * aq)
          + md * ufs + w_zg * gx)
    mz = (v * px - u * py + q * hx - pr * hy + v * (nuv * au + nvv * av) + r * (nur * au + nrr * ar)
          + nd * ufr)
    if kq:                                  # the propeller's roll torque, where the file gives one
        mx = mx + kq * s[15] * abs(s[15])
    if net_weight:                          # skipped for a neutrally buoyant vehicle (W = B)
        fx, fy, fz = fx + net_weight * gx, fy + net_weight * gy, fz + net_weight * gz
    if has_load:                            # a constant external force and moment, body axes
        fx, fy, fz, mx, my, mz = fx + lx, fy + ly, fz + lz, mx + lk, my + lm, mz + ln
    if has_shear:
        # The current changes along the path at a_c = shear z_dot (NED); nu = nu_r + nu_c, so the
        # rigid body's M_RB nu_dot gains M_RB [R^T a_c; 0], moved to the right side (docs/model.md §8).
        r11, r12, r13, r21, r22, r23, _, _, _ = rotation(s[3], s[4], s[5], s[6])
        z_dot = gx * u + gy * v + gz * w + (c_d + s[2] * s_d)
        ax = z_dot * (r11 * s_n + r21 * s_e + gx * s_d)
        ay = z_dot * (r12 * s_n + r22 * s_e + gy * s_d)
        az = z_dot * (r13 * s_n + r23 * s_e + gz * s_d)
        fx, fy, fz = fx - m_rb * ax, fy - m_rb * ay, fz - m_rb * az
        mx, my = mx + m_zg * ay, my - m_zg * ax     # -(m S(r_g)) rows: r_g x (m a) with r_g = (0,0,zg)
    return fx, fy, fz, mx, my, mz


def rotation(e0, e1, e2, e3) -> tuple[Any, Any, Any, Any, Any, Any, Any, Any, Any]:
    """R(q), body -> NED, row by row, from a unit quaternion (floats or arrays). Its third row is the
    down direction in body axes, which the restoring forces use. (Nine items, typed so: a `*` of its
    last three fills three parameters.)"""
    x2, y2, z2 = e1 + e1, e2 + e2, e3 + e3
    wx, wy, wz = e0 * x2, e0 * y2, e0 * z2
    xx, xy, xz = e1 * x2, e1 * y2, e1 * z2
    yy, yz, zz = e2 * y2, e2 * z2, e3 * z2
    return (1.0 - yy - zz, xy - wz, xz + wy,
            xy + wz, 1.0 - xx - zz, yz - wx,
            xz - wy, yz + wx, 1.0 - xx - yy)


def clip(x, limit):
    """Symmetric clip for a float or an array (min/max do not broadcast over arrays)."""
    if isinstance(x, float):
        return -limit if x < -limit else (limit if x > limit else x)
    return np.clip(x, -limit, limit)
