"""TAIPAN's nonlinear 6-DOF model (the paper's eq. 1.1, Fossen): M nu_dot + C nu + D nu + g(eta) = tau.

Equations, every coefficient's source and the calibration are in docs/model.md. In short:
- M = M_RB + M_A with the CG at (0, 0, zg) below the origin (the centre of buoyancy);
- C(nu) nu in Kirchhoff form from the same M (rigid-body Coriolis and the added-mass Munk terms);
- damping: lift-like terms |u| (Z_uw w + Z_uq q) calibrated so that the numerical linearisation at trim
  returns the vehicle file's total derivatives, plus quadratic cross-flow drag (zero slope at rest);
- restoring forces from W, B and zg through the rotation matrix (no trig);
- stern planes and rudder with force ~ u|u| delta, a deflection limit, a rate limit and a first-order servo;
  a propeller T = k n|n| with a first-order motor lag; cruise rpm trims u0;
- an Environment (taipan_sitl.environment; docs/model.md §8): buoyancy trim, a current the velocities are
  relative to (eta_dot = J nu_r + v_c(z)), a constant body load, the free surface. A feature that is off
  is a False constant its branch tests, so Environment() runs the ideal world's operations, float for
  float.

State (leading batch dimension allowed): NED position, unit quaternion (scalar first), body velocities
u v w p q r, actuator states (stern-plane and rudder angles, propeller rpm). The derivative is written
in component form without trig, so the SAME function bodies run on Python floats (one vehicle, fast), on
numpy columns (derivatives and forces of N vehicles at once) and, compiled by numba, in the batch RK4
loop (N vehicles stepped at once; docs/model.md §7).

Signs: delta_s > 0 pitches the nose down (dives); delta_r > 0 pushes the stern to starboard and turns
the nose to port (r < 0), Prestero's and MSS remus100's convention, the mirror image of delta_s.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from taipan_sitl.environment import SURFACE_SLICES, Environment
from taipan_sitl.vehicle import Vehicle, cruise_rpm, load_vehicle, mass_matrix

# State indices.
POS_N, POS_E, POS_D = 0, 1, 2
QUAT_W, QUAT_X, QUAT_Y, QUAT_Z = 3, 4, 5, 6
VEL_U, VEL_V, VEL_W = 7, 8, 9
RATE_P, RATE_Q, RATE_R = 10, 11, 12
FIN_S, FIN_R, PROP_RPM = 13, 14, 15
N_STATES = 16
POS, QUAT, NU = slice(0, 3), slice(3, 7), slice(7, 13)
STATE_NAMES = ("n", "e", "d", "qw", "qx", "qy", "qz", "u", "v", "w", "p", "q", "r",
               "delta_s", "delta_r", "rpm")

# Command indices: [delta_s_cmd (rad), delta_r_cmd (rad), rpm_cmd].
CMD_STERN, CMD_RUDDER, CMD_RPM = 0, 1, 2
N_COMMANDS = 3

# Central-difference step for the calibration Jacobian: the cross-flow terms w|w| have zero slope but
# their central difference is h, so h = 1e-7 keeps that bias (Zww h ~ 2e-5) below 1e-6 of Zw.
CALIBRATION_STEP = 1e-7


class TaipanModel:
    """The vehicle's equations of motion and a fixed-step RK4 integrator."""

    def __init__(self, vehicle: Vehicle | str | None = None, ideal_fins: bool = False,
                 environment: Environment | None = None):
        if vehicle is None or isinstance(vehicle, str):
            vehicle = load_vehicle(vehicle) if vehicle else load_vehicle()
        if environment is not None and not isinstance(environment, Environment):
            raise ValueError(f"environment must be an Environment, got {type(environment).__name__}")
        self.vehicle = vehicle
        self.ideal_fins = bool(ideal_fins)
        self.environment = Environment() if environment is None else environment
        p = vehicle.params
        self.u0 = p["u0"]
        self.fin_max_rad = math.radians(p["max_deg"])
        self.fin_rate_max = math.radians(p["rate_max_deg_s"])
        self.rpm_max = p["rpm_max"]
        self.mass_matrix = mass_matrix(p)
        self.cruise_rpm = cruise_rpm(p)
        self.lift = self._calibrate_lift()
        self._forces, self._rates, self._step, self._helpers = _build_equations(
            p, self.mass_matrix, self.lift, self.ideal_fins, self.environment, vehicle.geometry)
        self._batch_step = None       # compiled on first use: numba's import and JIT cost seconds

    # -- states ------------------------------------------------------------------------------------------
    def trim_state(self, depth: float = 0.0, heading: float = 0.0) -> np.ndarray:
        """Level cruise at u0 with cruise rpm and neutral fins: an equilibrium of the model."""
        s = np.zeros(N_STATES)
        s[POS_D] = depth
        s[QUAT] = quaternion_from_euler(0.0, 0.0, heading)
        s[VEL_U] = self.u0
        s[PROP_RPM] = self.cruise_rpm
        return s

    def trim_command(self) -> np.ndarray:
        return np.array([0.0, 0.0, self.cruise_rpm])

    # -- equations of motion -----------------------------------------------------------------------------
    def actuator_targets(self, command):
        """What the actuators move towards: the command, clipped to the limits (fins only when not
        ideal). A (3,) command gives floats, an (N, 3) one arrays."""
        if isinstance(command, np.ndarray) and command.ndim == 2:
            if command.shape[1] != N_COMMANDS:
                raise ValueError(f"command must have {N_COMMANDS} components, got shape {command.shape}")
            if not np.isfinite(command).all():
                raise ValueError("command must be finite")
            ds, dr, rpm = command[:, 0], command[:, 1], command[:, 2]
            if not self.ideal_fins:
                ds = np.clip(ds, -self.fin_max_rad, self.fin_max_rad)
                dr = np.clip(dr, -self.fin_max_rad, self.fin_max_rad)
            return ds, dr, np.clip(rpm, -self.rpm_max, self.rpm_max)
        values = command.tolist() if isinstance(command, np.ndarray) else list(command)
        if len(values) != N_COMMANDS or not all(isinstance(x, (int, float)) for x in values):
            raise ValueError(f"command must be {N_COMMANDS} numbers, got {command!r}")
        ds, dr, rpm = (float(x) for x in values)
        if not (math.isfinite(ds) and math.isfinite(dr) and math.isfinite(rpm)):
            raise ValueError(f"command must be finite, got {values}")
        if not self.ideal_fins:
            ds, dr = _clip(ds, self.fin_max_rad), _clip(dr, self.fin_max_rad)
        return ds, dr, _clip(rpm, self.rpm_max)

    def _batch_targets(self, command, n: int):
        """Targets for N vehicles; one (3,) command is shared by all of them."""
        command = np.asarray(command, dtype=float)
        if command.ndim == 1:
            command = np.broadcast_to(command, (n, command.shape[0]))
        if command.shape[0] != n:
            raise ValueError(f"command must have shape ({n}, {N_COMMANDS}) for {n} vehicles, "
                             f"got {command.shape}")
        return self.actuator_targets(command)

    def generalized_forces(self, state, command) -> np.ndarray:
        """tau - C(nu) nu - D(nu) nu - g(eta): the right side of M nu_dot = f, body frame, [X Y Z K M N].
        With the surface on and the hull partly out of the water, M is M_RB + wet M_A (docs/model.md §8)."""
        state = _checked_state(state)
        targets = (self.actuator_targets(command) if state.ndim == 1
                   else self._batch_targets(command, state.shape[0]))
        fins = targets[:2] if self.ideal_fins else (state[..., FIN_S], state[..., FIN_R])
        if self.environment.surface:      # a per-vehicle branch: one vehicle at a time, on floats
            if state.ndim == 1:
                return np.array(self._loads(state.tolist(), float(fins[0]), float(fins[1])))
            return np.array([self._loads(row, float(fs), float(fr))
                             for row, fs, fr in zip(state.tolist(), *np.broadcast_arrays(*fins))])
        columns = state.T if state.ndim == 2 else state.tolist()
        down = rotation(*columns[QUAT_W:QUAT_Z + 1])[6:]
        return np.array(self._forces(columns, fins[0], fins[1], *down)).T

    def _loads(self, s: list, fin_s: float, fin_r: float) -> tuple:
        down = rotation(*s[QUAT_W:QUAT_Z + 1])[6:]
        emerged, surface_forces = self._helpers[:2]
        if emerged(s[POS_D], *down):
            return surface_forces(s, fin_s, fin_r, *down)[:6]
        return self._forces(s, fin_s, fin_r, *down)

    def derivatives(self, state, command) -> np.ndarray:
        state = _checked_state(state)
        if state.ndim == 1:
            return np.array(self._rates(state.tolist(), self.actuator_targets(command)))
        if self.environment.surface:      # a per-vehicle branch: one vehicle at a time, on floats
            targets = np.stack(self._batch_targets(command, state.shape[0]), axis=1).tolist()
            return np.array([self._rates(row, tuple(t)) for row, t in zip(state.tolist(), targets)])
        return np.array(self._rates(list(state.T), self._batch_targets(command, state.shape[0]))).T

    def submerged_fraction(self, state) -> float:
        """The fraction of the hull's volume under water (1.0 without the surface or fully submerged)."""
        s = _checked_state(state)
        if s.ndim != 1:
            raise ValueError("submerged_fraction takes one vehicle's state")
        s = s.tolist()
        down = rotation(*s[QUAT_W:QUAT_Z + 1])[6:]
        emerged, surface_forces = self._helpers[:2]
        if not (self.environment.surface and emerged(s[POS_D], *down)):
            return 1.0
        return surface_forces(s, 0.0, 0.0, *down)[6]

    def velocity_over_ground(self, state) -> np.ndarray:
        """Body-axes (u, v, w) over the ground: the state's velocity through the water plus the current
        at the vehicle's depth, R^T v_c(z). Works on (N, N_STATES)."""
        state = _checked_state(state)
        if state.ndim == 1:   # one vehicle on floats (the simulator's per-frame path), the same operations
            s = state.tolist()
            u, v, w = s[VEL_U:VEL_W + 1]
            if not self.environment.has_current:
                return np.array([u, v, w])
            r = rotation(*s[QUAT_W:QUAT_Z + 1])
            cn, ce, cd = self.environment.current_at(s[POS_D])
            return np.array([u + (r[0] * cn + r[3] * ce + r[6] * cd), v + (r[1] * cn + r[4] * ce + r[7] * cd),
                             w + (r[2] * cn + r[5] * ce + r[8] * cd)])
        velocity = state[..., VEL_U:VEL_W + 1].copy()
        if self.environment.has_current:
            r = rotation(*(state[..., i] for i in range(QUAT_W, QUAT_Z + 1)))
            c = self.environment.current_at(state[..., POS_D])
            for axis in range(3):     # (R^T c)_axis = sum over rows of R[row][axis] c[row]
                velocity[..., axis] += r[axis] * c[0] + r[3 + axis] * c[1] + r[6 + axis] * c[2]
        return velocity

    def rk4_step(self, state, command, dt: float) -> np.ndarray:
        """One classical RK4 step with the command held; returns a new state (quaternion renormalised,
        fin angles held inside their end stops)."""
        if not 0.0 < dt < math.inf:
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt}")
        state = _checked_state(state)
        if state.ndim == 1:
            return np.array(self._rk4_single(state.tolist(), command, dt))
        targets = self._batch_targets(command, state.shape[0])
        if self._batch_step is None:
            self._batch_step = _compile_batch_step(self._forces, self._rates, self._step, self._helpers)
        return self._batch_step(np.ascontiguousarray(state), *(np.ascontiguousarray(t) for t in targets),
                                float(dt))

    def _rk4_single(self, s, command, dt: float) -> tuple:
        """The one-vehicle path on Python floats: a numpy call's fixed cost exceeds the physics it would do
        (benchmarks/README.md "Physics")."""
        return self._step(s, self.actuator_targets(command), dt)

    # -- calibration -------------------------------------------------------------------------------------
    def _calibrate_lift(self) -> dict[str, float]:
        """Lift-like coefficients = (total derivative from the vehicle file) minus (what every other term
        of the model contributes at trim), per unit |u0|. The model is linear in these coefficients, so one
        numerical Jacobian of the model without them fixes them exactly. The rigid-body m u0 q (and its
        lateral mirror -m u0 r) is the paper's separate term, so it is added to the Zq target."""
        p = self.vehicle.params
        zero = dict.fromkeys(("zuw", "zuq", "muw", "muq", "yuv", "yur", "nuv", "nur"), 0.0)
        forces = _build_equations(p, self.mass_matrix, zero, ideal_fins=True)[0]
        trim = self.trim_state().tolist()

        def total(force_index: int, state_index: int) -> float:
            def f(x: float) -> float:
                s = list(trim)
                s[state_index] = x
                return forces(s, 0.0, 0.0, *rotation(*s[QUAT_W:QUAT_Z + 1])[6:])[force_index]
            return central_difference(f, trim[state_index], CALIBRATION_STEP)

        m, u = p["mass"], abs(self.u0)
        # Vertical targets: the vehicle file; lateral targets: their mirror images (docs/model.md §1).
        targets = {
            "zuw": (2, VEL_W, p["Zw"]), "zuq": (2, RATE_Q, p["Zq"] + m * self.u0),
            "muw": (4, VEL_W, p["Mw"]), "muq": (4, RATE_Q, p["Mq"]),
            "yuv": (1, VEL_V, p["Zw"]), "yur": (1, RATE_R, -p["Zq"] - m * self.u0),
            "nuv": (5, VEL_V, -p["Mw"]), "nur": (5, RATE_R, p["Mq"]),
        }
        return {name: float(goal - total(fi, si)) / u for name, (fi, si, goal) in targets.items()}


def central_difference(f, x0: float, h: float) -> float:
    return (f(x0 + h) - f(x0 - h)) / (2.0 * h)


def _build_equations(p: dict[str, float], mm: np.ndarray, lift: dict[str, float], ideal_fins: bool,
                     environment: Environment | None = None, geometry: dict[str, float] | None = None,
                     slices: int = SURFACE_SLICES):
    """Bind every constant as a closure variable (fast local access) and return (forces, rates, step,
    helpers); helpers are the other closures `rates` calls (numba must know them too).
    Constants are plain floats: numpy scalars would make every single-vehicle operation ~5x slower.
    The bodies use only what both Python and numba run (floats, tuples, abs, math.sqrt), so the batch
    path compiles these very functions (_compile_batch_step). An environment feature that is off is a
    False constant its branch tests, so the ideal world runs today's operations, float for float."""
    env = Environment() if environment is None else environment
    lon = np.linalg.inv(mm[np.ix_([0, 2, 4], [0, 2, 4])]).tolist()
    lat = np.linalg.inv(mm[np.ix_([1, 3, 5], [1, 3, 5])]).tolist()
    # M is block diagonal in (u, w, q) and (v, p, r); each block was inverted once above.
    (l00, l01, l02), (l10, l11, l12), (l20, l21, l22) = lon
    (t00, t01, t02), (t10, t11, t12), (t20, t21, t22) = lat
    buoyancy = p["buoyancy"] + env.buoyancy_trim * p["weight"]
    hydro = _hydro_coefficients(p, lift)
    forces = _force_function(mm.tolist(), hydro, p["weight"] - buoyancy, p["weight"] * p["zg"],
                             env.external_force_body + env.external_moment_body, _shear(p, env))
    inv_servo, inv_motor = 1.0 / p["servo_tau"], 1.0 / p["motor_tau"]
    rate_max, fin_max = math.radians(p["rate_max_deg_s"]), math.radians(p["max_deg"])
    has_current = env.has_current
    (cn, ce, cd), (sn, se, sd) = env.current_ned, env.current_shear_ned
    surface = env.surface
    emerged, surface_forces, accelerations, parts = _surface_functions(p, hydro, buoyancy, env, geometry,
                                                                      slices)

    def rates(s, targets):
        _, _, d, e0, e1, e2, e3, u, v, w, pr, q, r, fs, fr, rpm = s
        ts, tr, trpm = targets
        r11, r12, r13, r21, r22, r23, r31, r32, r33 = rotation(e0, e1, e2, e3)
        if ideal_fins:
            fin_s, fin_r = ts, tr
            dfs = dfr = 0.0 * fs        # fins follow the command instantly (set after each step)
        else:
            fin_s, fin_r = fs, fr
            dfs = _clip((ts - fs) * inv_servo, rate_max)
            dfr = _clip((tr - fr) * inv_servo, rate_max)
        if surface and emerged(d, r31, r32, r33):
            au, av, aw, ap, aq, ar = accelerations(surface_forces(s, fin_s, fin_r, r31, r32, r33))
        else:
            fx, fy, fz, mx, my, mz = forces(s, fin_s, fin_r, r31, r32, r33)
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

    def step(s, targets, h):
        """One classical RK4 step of one vehicle (16 floats in a sequence; returns a tuple): quaternion
        renormalised (a projection, which keeps the step fourth-order), fin angles held inside their end
        stops, or in paper mode where they were commanded."""
        h2 = 0.5 * h
        k1 = rates(s, targets)
        k2 = rates(_stage(s, h2, k1), targets)
        k3 = rates(_stage(s, h2, k2), targets)
        k4 = rates(_stage(s, h, k3), targets)
        n, e, d, e0, e1, e2, e3, u, v, w, pr, q, r, fs, fr, rpm = _stage(s, h / 6.0,
                                                                         _rk4_slope(k1, k2, k3, k4))
        scale = 1.0 / math.sqrt(e0 * e0 + e1 * e1 + e2 * e2 + e3 * e3)
        if ideal_fins:
            fs, fr = targets[0], targets[1]
        else:
            fs, fr = _clip(fs, fin_max), _clip(fr, fin_max)
        return (n, e, d, e0 * scale, e1 * scale, e2 * scale, e3 * scale, u, v, w, pr, q, r, fs, fr, rpm)

    return forces, rates, step, (emerged, surface_forces, accelerations, *parts)


# Hydrodynamic coefficients a force function binds (the added mass is in its mass matrix).
HYDRO_NAMES = ("zuw", "zuq", "muw", "muq", "yuv", "yur", "nuv", "nur", "kup", "xuu", "zww", "zqq", "mww",
               "mqq", "kpp", "yvv", "yrr", "nvv", "nrr", "zd", "md", "yd", "nd", "kt")


def _hydro_coefficients(p: dict[str, float], lift: dict[str, float]) -> dict[str, float]:
    c = {k: float(v) for k, v in lift.items()}
    # Roll damping of four fins at radius r_f, each a quarter of the stern-plane pair's lift slope
    # (docs/model.md §1): K = -2 |Z_uu_delta| r_f^2 |u| p.
    c["kup"] = -2.0 * abs(p["Zuu_delta"]) * p["fin_radius"] ** 2
    c["xuu"], c["zww"], c["zqq"], c["mww"], c["mqq"], c["kpp"] = (p[k] for k in ("Xuu", "Zww", "Zqq", "Mww",
                                                                              "Mqq", "Kpp"))
    # Lateral cross-flow mirrors the vertical (docs/model.md §1).
    c["yvv"], c["yrr"], c["nvv"], c["nrr"] = c["zww"], -c["zqq"], -c["mww"], c["mqq"]
    c["zd"], c["md"] = p["Zuu_delta"], p["Muu_delta"]
    c["yd"], c["nd"] = -c["zd"], c["md"]      # rudder: mirror of the stern planes, delta_r = -delta'
    c["kt"] = p["thrust_coeff"]
    return c


def _shear(p: dict[str, float], env: Environment):
    """(m, m zg, current_d at z = 0, shear_n, shear_e, shear_d) for the rigid-body term of a sheared
    current, or None without shear."""
    if env.current_shear_ned == (0.0, 0.0, 0.0):
        return None
    return (p["mass"], p["mass"] * p["zg"], env.current_ned[2], *env.current_shear_ned)


def _force_function(mm, c: dict[str, float], net_weight: float, w_zg: float, load: tuple,
                    shear: tuple | None = None):
    """The generalized forces of a mass matrix mm (nested lists), hydrodynamic coefficients c, a net
    weight W - B through the origin, a weight moment arm W zg, a constant body load (6 numbers) and
    the rigid-body term of a sheared current (_shear, or None).
    Every term is linear in these constants, so the surface model builds its parts (rigid body and
    weight; added mass and damping; fins) from this one body with the other constants zero."""
    # Momenta [p_lin; h] = M nu: only the non-zero entries of M.
    m_uu, m_uq = mm[0][0], mm[0][4]
    m_vv, m_vp, m_vr = mm[1][1], mm[1][3], mm[1][5]
    m_ww, m_wq = mm[2][2], mm[2][4]
    m_pv, m_pp = mm[3][1], mm[3][3]
    m_qu, m_qw, m_qq = mm[4][0], mm[4][2], mm[4][4]
    m_rv, m_rr = mm[5][1], mm[5][5]
    zuw, zuq, muw, muq, yuv, yur, nuv, nur, kup, xuu, zww, zqq, mww, mqq, kpp, yvv, yrr, nvv, nrr, \
        zd, md, yd, nd, kt = (float(c[k]) for k in HYDRO_NAMES)
    net_weight, w_zg = float(net_weight), float(w_zg)
    lx, ly, lz, lk, lm, ln = (float(x) for x in load)
    has_load = any(load)
    has_shear = shear is not None
    m_rb, m_zg, c_d, s_n, s_e, s_d = (float(x) for x in shear) if has_shear else (0.0,) * 6

    def forces(s, fin_s, fin_r, gx, gy, gz):
        """Generalized forces [X Y Z K M N]; (gx, gy, gz) is the down direction in body axes."""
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

    return forces


def _surface_functions(p: dict[str, float], hydro: dict[str, float], buoyancy: float, env: Environment,
                       geometry: dict[str, float] | None, slices: int):
    """(emerged, surface_forces, accelerations, parts) for the free surface at z = 0 (docs/model.md §8).

    emerged(d, gx, gy, gz): is any of the hull or fins above the surface (cheap; otherwise the fully
    submerged equations run, today's floats). surface_forces: the generalized forces with buoyancy from
    the submerged volume at its centroid, added mass and damping times the submerged fraction, fin lift
    times the fins' wetted fraction; returns them and that fraction. accelerations: nu_dot from
    M(wet) = M_RB + wet M_A, solved per block (a closed-form 3 x 3 solve). parts: the force functions
    surface_forces calls."""
    if env.surface and not geometry:
        raise ValueError("the free surface needs the vehicle's [geometry] section (length, diameter, "
                         "fin_span); this vehicle has none")
    geometry = geometry or {"length": 1.0, "diameter": 1.0, "fin_span": 1.0}   # unused when surface off
    half_length, radius = 0.5 * geometry["length"], 0.5 * geometry["diameter"]
    fin_span = geometry["fin_span"]
    half_span = 0.5 * fin_span
    # The fins' centre of pressure: the stern-plane force's lever, M_delta = -x_fin Z_delta.
    fin_x = -p["Muu_delta"] / p["Zuu_delta"] if p["Zuu_delta"] else -half_length
    slice_dx = 2.0 * half_length / slices
    slice_first = -half_length + 0.5 * slice_dx
    weight, w_zg = p["weight"], p["weight"] * p["zg"]
    rigid = mass_matrix(dict(p, Xudot=0.0, Zwdot=0.0, Zqdot=0.0, Mwdot=0.0, Mqdot=0.0, Kpdot=0.0))
    added = mass_matrix(dict(p, mass=0.0, Ix=0.0, Iy=0.0, Iz=0.0))
    zero_hydro = dict.fromkeys(HYDRO_NAMES, 0.0)
    # Three parts of one force body, linear in its constants: dry (rigid-body Coriolis, thrust, weight at
    # the CG, the external load), wet (added-mass Coriolis, damping, lift), fins (their lift alone).
    dry = _force_function(rigid.tolist(), dict(zero_hydro, kt=hydro["kt"]), weight, w_zg,
                          env.external_force_body + env.external_moment_body, _shear(p, env))
    wet_part = _force_function(added.tolist(), dict(hydro, zd=0.0, md=0.0, yd=0.0, nd=0.0, kt=0.0),
                               0.0, 0.0, (0.0,) * 6)
    fin_part = _force_function(np.zeros((6, 6)).tolist(),
                               dict(zero_hydro, **{k: hydro[k] for k in ("zd", "md", "yd", "nd")}),
                               0.0, 0.0, (0.0,) * 6)
    lon_rb, lon_a = (tuple(m[np.ix_([0, 2, 4], [0, 2, 4])].ravel().tolist()) for m in (rigid, added))
    lat_rb, lat_a = (tuple(m[np.ix_([1, 3, 5], [1, 3, 5])].ravel().tolist()) for m in (rigid, added))

    def emerged(d, gx, gy, gz):
        hull_top = d - abs(gx) * half_length - radius * math.sqrt(gy * gy + gz * gz)
        return hull_top < 0.0 or d + gx * fin_x - half_span < 0.0

    def surface_forces(s, fin_s, fin_r, gx, gy, gz):
        d = s[2]
        # Each slice's section is a circle of the hull's radius; the water line cuts it at a distance
        # -depth / sin_axis from its centre along the section's down direction, leaving a segment.
        section_down = math.sqrt(gy * gy + gz * gz)      # |down projected on the section's plane|
        volume = moment_x = moment_eta = 0.0
        for i in range(slices):
            x = slice_first + i * slice_dx
            depth = d + gx * x
            if radius * section_down <= 1e-12 * radius:  # hull vertical: sections all in or all out
                area, eta = (1.0 if depth > 0.0 else 0.0), 0.0
            else:
                k = -depth / (radius * section_down)     # water line, in radii, up the section
                if k <= -1.0:
                    area, eta = 1.0, 0.0
                elif k >= 1.0:
                    area, eta = 0.0, 0.0
                else:
                    root = math.sqrt(1.0 - k * k)
                    segment = math.acos(k) - k * root    # submerged area / radius^2
                    area = segment / math.pi
                    eta = 2.0 * radius * root * root * root / (3.0 * segment)
            volume += area
            moment_x += area * x
            moment_eta += area * eta
        wet = volume / slices
        if volume > 0.0:
            xb = moment_x / volume
            eta_b = moment_eta / volume
            yb, zb = (eta_b * gy / section_down, eta_b * gz / section_down) if section_down > 0.0 \
                else (0.0, 0.0)
        else:
            xb = yb = zb = 0.0
        fin_wet = (d + gx * fin_x + half_span) / fin_span
        fin_wet = 0.0 if fin_wet < 0.0 else (1.0 if fin_wet > 1.0 else fin_wet)
        dx, dy, dz, dk, dm, dn = dry(s, 0.0, 0.0, gx, gy, gz)
        hx, hy, hz, hk, hm, hn = wet_part(s, 0.0, 0.0, gx, gy, gz)
        fx, fy, fz, fk, fm, fn = fin_part(s, fin_s, fin_r, gx, gy, gz)
        b = buoyancy * wet                                # upward, at the submerged centroid
        bx, by, bz = -b * gx, -b * gy, -b * gz
        return (dx + wet * hx + fin_wet * fx + bx,
                dy + wet * hy + fin_wet * fy + by,
                dz + wet * hz + fin_wet * fz + bz,
                dk + wet * hk + fin_wet * fk + (yb * bz - zb * by),
                dm + wet * hm + fin_wet * fm + (zb * bx - xb * bz),
                dn + wet * hn + fin_wet * fn + (xb * by - yb * bx),
                wet)

    def accelerations(f):
        fx, fy, fz, mx, my, mz, wet = f
        au, aw, aq = _solve3(_blend9(lon_rb, lon_a, wet), fx, fz, my)
        av, ap, ar = _solve3(_blend9(lat_rb, lat_a, wet), fy, mx, mz)
        return au, av, aw, ap, aq, ar

    return emerged, surface_forces, accelerations, (dry, wet_part, fin_part)


def _blend9(a, b, t):
    """a + t b for two 3 x 3 matrices, row-major 9-tuples."""
    return (a[0] + t * b[0], a[1] + t * b[1], a[2] + t * b[2], a[3] + t * b[3], a[4] + t * b[4],
            a[5] + t * b[5], a[6] + t * b[6], a[7] + t * b[7], a[8] + t * b[8])


def _solve3(a, b0, b1, b2):
    """x with A x = b for a 3 x 3 A (row-major 9-tuple): the adjugate over the determinant."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    c00, c01, c02 = a11 * a22 - a12 * a21, a12 * a20 - a10 * a22, a10 * a21 - a11 * a20
    inv_det = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
    return ((c00 * b0 + (a02 * a21 - a01 * a22) * b1 + (a01 * a12 - a02 * a11) * b2) * inv_det,
            (c01 * b0 + (a00 * a22 - a02 * a20) * b1 + (a02 * a10 - a00 * a12) * b2) * inv_det,
            (c02 * b0 + (a01 * a20 - a00 * a21) * b1 + (a00 * a11 - a01 * a10) * b2) * inv_det)


# One vehicle's RK4 stages, written out: numba has no tuple comprehension, and in Python this form is
# also faster than a list comprehension over zip (benchmarks/README.md "Physics").
def _as_tuple(s):
    """The 16 states of one vehicle (a row of the batch: numba unpacks tuples much faster than arrays)."""
    return (s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11], s[12], s[13], s[14],
            s[15])


def _stage(s, h, k):
    """s + h k, element by element (16 states)."""
    return (s[0] + h * k[0], s[1] + h * k[1], s[2] + h * k[2], s[3] + h * k[3], s[4] + h * k[4],
            s[5] + h * k[5], s[6] + h * k[6], s[7] + h * k[7], s[8] + h * k[8], s[9] + h * k[9],
            s[10] + h * k[10], s[11] + h * k[11], s[12] + h * k[12], s[13] + h * k[13],
            s[14] + h * k[14], s[15] + h * k[15])


def _rk4_slope(k1, k2, k3, k4):
    """k1 + 2 (k2 + k3) + k4, element by element (16 states)."""
    return (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0], k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1],
            k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2], k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3],
            k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4], k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5],
            k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6], k1[7] + 2.0 * (k2[7] + k3[7]) + k4[7],
            k1[8] + 2.0 * (k2[8] + k3[8]) + k4[8], k1[9] + 2.0 * (k2[9] + k3[9]) + k4[9],
            k1[10] + 2.0 * (k2[10] + k3[10]) + k4[10], k1[11] + 2.0 * (k2[11] + k3[11]) + k4[11],
            k1[12] + 2.0 * (k2[12] + k3[12]) + k4[12], k1[13] + 2.0 * (k2[13] + k3[13]) + k4[13],
            k1[14] + 2.0 * (k2[14] + k3[14]) + k4[14], k1[15] + 2.0 * (k2[15] + k3[15]) + k4[15])


def rotation(e0, e1, e2, e3):
    """R(q), body -> NED, row by row, from a unit quaternion (floats or arrays). Its third row is the
    down direction in body axes, which the restoring forces use."""
    x2, y2, z2 = e1 + e1, e2 + e2, e3 + e3
    wx, wy, wz = e0 * x2, e0 * y2, e0 * z2
    xx, xy, xz = e1 * x2, e1 * y2, e1 * z2
    yy, yz, zz = e2 * y2, e2 * z2, e3 * z2
    return (1.0 - yy - zz, xy - wz, xz + wy,
            xy + wz, 1.0 - xx - zz, yz - wx,
            xz - wy, yz + wx, 1.0 - xx - yy)


def _clip(x, limit):
    """Symmetric clip for a float or an array (min/max do not broadcast over arrays)."""
    if isinstance(x, float):
        return -limit if x < -limit else (limit if x > limit else x)
    return np.clip(x, -limit, limit)


def _compile_batch_step(forces, rates, step, helpers=()):
    """The batch RK4: a compiled loop over the vehicles that calls the one-vehicle `step` of
    _build_equations, compiled by numba from the same Python function. No fastmath: numba then keeps
    Python's IEEE operations in source order, and each vehicle's step is bit for bit the one-vehicle
    path's. register_jitable leaves the Python functions as they are and lets numba compile them where
    compiled code calls them; njit dispatchers in the closures would not do, because numba's cache key
    hashes the pickled closure and a dispatcher pickles with a random per-process id (the cache would
    never hit). cache=True keeps the machine code in __pycache__ between processes, one entry per vehicle
    and fin mode (their numbers are compile-time constants)."""
    numba = _numba()
    for function in (*helpers, forces, rates, step):
        numba.extending.register_jitable(function)

    @numba.njit(cache=True)
    def step_all(states, target_s, target_r, target_rpm, h):
        out = np.empty_like(states)
        for i in range(states.shape[0]):
            new = step(_as_tuple(states[i]), (target_s[i], target_r[i], target_rpm[i]), h)
            for j in range(N_STATES):
                out[i, j] = new[j]
        return out

    return step_all


@functools.cache
def _numba():
    """Import numba (only the batch path needs it) and let it compile the module's float helpers."""
    try:
        import numba
        import numba.extending
    except ImportError as error:
        raise ImportError("stepping a batch of vehicles (state (N, N_STATES)) needs numba: "
                          "pip install 'numba>=0.60'") from error

    for helper in (rotation, _clip, _as_tuple, _stage, _rk4_slope, _blend9, _solve3):
        numba.extending.register_jitable(helper)
    return numba


def _checked_state(state) -> np.ndarray:
    state = np.asarray(state, dtype=float)
    if state.ndim not in (1, 2) or state.shape[-1] != N_STATES:
        raise ValueError(f"state must have shape ({N_STATES},) or (N, {N_STATES}), got {state.shape}")
    return state


# -- attitude helpers ------------------------------------------------------------------------------------
def quaternion_from_euler(phi: float, theta: float, psi: float) -> np.ndarray:
    """Unit quaternion [w, x, y, z] of the zyx (yaw, pitch, roll) rotation, body -> NED."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def euler_angles(state):
    """(phi, theta, psi) in rad from the state's quaternion; psi in (-pi, pi]. Works on (N, N_STATES)."""
    state = np.asarray(state, dtype=float)
    e0, e1, e2, e3 = (state[..., i] for i in range(QUAT_W, QUAT_Z + 1))
    phi = np.arctan2(2.0 * (e0 * e1 + e2 * e3), 1.0 - 2.0 * (e1 * e1 + e2 * e2))
    theta = np.arcsin(np.clip(2.0 * (e0 * e2 - e3 * e1), -1.0, 1.0))
    psi = np.arctan2(2.0 * (e0 * e3 + e1 * e2), 1.0 - 2.0 * (e2 * e2 + e3 * e3))
    if state.ndim == 1:
        return float(phi), float(theta), float(psi)
    return phi, theta, psi


def depth_plane_state(state) -> np.ndarray:
    """The paper's x = [w, q, theta, z] (z = depth, positive down). Works on (N, N_STATES)."""
    state = np.asarray(state, dtype=float)
    _, theta, _ = euler_angles(state)
    return np.stack([state[..., VEL_W], state[..., RATE_Q], np.asarray(theta), state[..., POS_D]],
                    axis=-1)
