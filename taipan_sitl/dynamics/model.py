"""TAIPAN's nonlinear 6-DOF model (the paper's eq. 1.1, Fossen): M nu_dot + C nu + D nu + g(eta) = tau.

Equations, every coefficient's source and the calibration are in docs/model.md. In short:
- M = M_RB + M_A with the CG at (0, 0, zg) below the origin (the centre of buoyancy);
- C(nu) nu in Kirchhoff form from the same M (rigid-body Coriolis and the added-mass Munk terms);
- damping: lift-like terms |u| (Z_uw w + Z_uq q) calibrated so that the numerical linearisation at trim
  returns the vehicle file's total derivatives, plus quadratic cross-flow drag (zero slope at rest);
- restoring forces from W, B and zg through the rotation matrix (no trig);
- stern planes and rudder with force ~ u|u| delta, a deflection limit, a rate limit and a first-order servo;
  a propeller T = k n|n| with a first-order motor lag; cruise rpm trims u0;
- an Environment (taipan_sitl.dynamics.environment; docs/model.md §8): buoyancy trim, a current the velocities
are
  relative to (eta_dot = J nu_r + v_c(z)), a constant body load, the free surface. A feature that is off
  is a False constant its branch tests, so Environment() runs the ideal world's operations, float for
  float.

State (leading batch dimension allowed): NED position, unit quaternion (scalar first), body velocities
u v w p q r, actuator states (stern-plane and rudder angles, propeller rpm). The derivative is written
in component form without trig, so the SAME function bodies (taipan_sitl.dynamics.equations, taking their
constants as an argument) run on Python floats (one vehicle, fast), on numpy columns (derivatives and
forces of N vehicles at once) and, compiled by numba, in the batch RK4 loop (N vehicles, each with its own
parameters, stepped at once; taipan_sitl.batch.batch_params, docs/model.md §7).

Signs: delta_s > 0 pitches the nose down (dives); delta_r > 0 pushes the stern to starboard and turns
the nose to port (r < 0), Prestero's and MSS remus100's convention, the mirror image of delta_s.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from taipan_sitl.dynamics.environment import Environment
from taipan_sitl.dynamics.equations import (body_constants, clipped_targets, equation_constants,
                                   flatten_constants, rates, step)
from taipan_sitl.dynamics.forces import forces, rotation
from taipan_sitl.dynamics.hull import emerged, surface_forces
from taipan_sitl.dynamics.sea import ground_terms, sea_rates, sea_step
from taipan_sitl.files.vehicle import Vehicle, cruise_rpm, load_vehicle, mass_matrix
from taipan_sitl.dynamics.waves import water_of

if TYPE_CHECKING:
    from taipan_sitl.batch.compiled_step import CompiledStep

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

_NO_INDEX = np.empty(0, dtype=np.int64)       # the batch's varying parameters when all runs share one row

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
        self.constants = equation_constants(p, self.mass_matrix, self.lift, self.environment,
                                            vehicle.geometry)
        self._batch: tuple | None = None  # (compiled step, its parameter row): numba's import and JIT cost seconds
        # Waves or a Gauss-Markov current (taipan_sitl.dynamics.sea): the methods that take a time t use it;
        # None leaves every operation as it was (the time is then ignored).
        self.water = water_of(self.environment)
        self.compiled: CompiledStep | None = None  # a CompiledStep once use_compiled() is called

    def use_compiled(self, wait: bool = False, compile_here: bool = False, compile_missing: bool = True):
        """Step one vehicle (Simulation.integrate) and compute the accelerometer's derivative
        (body_accelerations) through numba's compiled form of the same functions once it is loaded, in a
        background thread (taipan_sitl.batch.compiled_step); the Python path meanwhile, the same results
        either way. `wait`: block until it is loaded; `compile_here`: compile in this process, not in a child,
        if the cache has nothing; `compile_missing` False: give up if the cache has nothing. Returns the
        CompiledStep; no effect in moving water."""
        if self.compiled is None:
            from taipan_sitl.batch.compiled_step import CompiledStep
            self.compiled = CompiledStep(self, wait, compile_here, compile_missing)
        elif wait:
            self.compiled.wait()
        return self.compiled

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
            _check_commands(command)
            return clipped_targets(command[:, 0], command[:, 1], command[:, 2], self.constants[0],
                                   self.ideal_fins)
        values = command.tolist() if isinstance(command, np.ndarray) else list(command)
        if len(values) != N_COMMANDS or not all(isinstance(x, (int, float)) for x in values):
            raise ValueError(f"command must be {N_COMMANDS} numbers, got {command!r}")
        ds, dr, rpm = (float(x) for x in values)
        if not (math.isfinite(ds) and math.isfinite(dr) and math.isfinite(rpm)):
            raise ValueError(f"command must be finite, got {values}")
        return clipped_targets(ds, dr, rpm, self.constants[0], self.ideal_fins)

    def _batch_targets(self, command, n: int):
        """Targets for N vehicles; one (3,) command is shared by all of them."""
        return self.actuator_targets(_batch_commands(command, n))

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
        return np.array(forces(columns, fins[0], fins[1], *down, self.constants[1])).T

    def _loads(self, s: list, fin_s: float, fin_r: float) -> tuple:
        down = rotation(*s[QUAT_W:QUAT_Z + 1])[6:]
        _, force_k, surface_k = self.constants
        if emerged(s[POS_D], *down, surface_k):
            return surface_forces(s, fin_s, fin_r, *down, surface_k)[:6]
        return forces(s, fin_s, fin_r, *down, force_k)

    def derivatives(self, state, command, t: float = 0.0) -> np.ndarray:
        """d state / dt; t (s) is the time, read only in moving water (self.water)."""
        state = _checked_state(state)
        k, ideal = self.constants, self.ideal_fins
        if state.ndim == 1:
            if self.water is not None:
                return np.array(self._sea_rates(state.tolist(), self.actuator_targets(command), t))
            return np.array(rates(state.tolist(), self.actuator_targets(command), k, ideal))
        if self.water is not None:
            targets = np.stack(self._batch_targets(command, state.shape[0]), axis=1).tolist()
            return np.array([self._sea_rates(row, tuple(x), t) for row, x in zip(state.tolist(), targets)])
        if self.environment.surface:      # a per-vehicle branch: one vehicle at a time, on floats
            targets = np.stack(self._batch_targets(command, state.shape[0]), axis=1).tolist()
            return np.array([rates(row, tuple(t), k, ideal) for row, t in zip(state.tolist(), targets)])
        return np.array(rates(list(state.T), self._batch_targets(command, state.shape[0]), k, ideal)).T

    def body_accelerations(self, s: list, command, t: float = 0.0) -> tuple:
        """(u_dot, v_dot, w_dot) of one vehicle, its state a list of floats: `derivatives`' values
        without its arrays (the simulator's accelerometer, once per frame). In moving water, plus the
        water's acceleration along the path in body axes, R^T a_path (docs/model.md §8), so that the
        accelerometer's nu_dot + omega x nu_r - R^T g stays the specific force over the ground."""
        if self.water is None:
            targets = self.actuator_targets(command)
            if self.compiled is not None and self.compiled.ready:
                fast = self.compiled.rates(np.array(s), targets)
                if fast is not None:        # ready: never None (None is for a step still loading)
                    return tuple(fast.tolist()[VEL_U:VEL_W + 1])
            return rates(s, targets, self.constants, self.ideal_fins)[VEL_U:VEL_W + 1]
        du, dv, dw = self._sea_rates(s, self.actuator_targets(command), t)[VEL_U:VEL_W + 1]
        ax, ay, az = ground_terms(s, t, self.constants, self.water)[1]
        return du + ax, dv + ay, dw + az

    def _sea_rates(self, s, targets, t: float) -> tuple:
        assert self.water is not None       # called in moving water only
        return sea_rates(s, targets, self.constants, self.ideal_fins, t, self.water, self.environment.surface)

    def submerged_fraction(self, state, t: float = 0.0) -> float:
        """The fraction of the hull's volume under water (1.0 without the surface or fully submerged);
        under waves, below the local surface at time t."""
        s = _checked_state(state)
        if s.ndim != 1:
            raise ValueError("submerged_fraction takes one vehicle's state")
        s = s.tolist()
        if self.water is not None:
            s[POS_D] -= self.water.elevation(t, s[POS_N], s[POS_E])
        down = rotation(*s[QUAT_W:QUAT_Z + 1])[6:]
        surface_k = self.constants[2]
        if not (self.environment.surface and emerged(s[POS_D], *down, surface_k)):
            return 1.0
        return surface_forces(s, 0.0, 0.0, *down, surface_k)[6]

    def velocity_over_ground(self, state, t: float = 0.0) -> np.ndarray:
        """Body-axes (u, v, w) over the ground: the state's velocity through the water plus the current
        at the vehicle's depth, R^T v_c(z), and in moving water the water's velocity there at time t.
        Works on (N, N_STATES)."""
        state = _checked_state(state)
        if self.water is not None:
            rows = state.reshape(-1, N_STATES)
            out = np.array([self._ground_in_sea(row, t) for row in rows.tolist()])
            return out[0] if state.ndim == 1 else out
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

    def _ground_in_sea(self, s: list, t: float) -> list:
        assert self.water is not None       # called in moving water only
        uf = ground_terms(s, t, self.constants, self.water)[0]
        cn, ce, cd = self.environment.current_ned        # no shear with a sea (Environment refuses it)
        r = rotation(*s[QUAT_W:QUAT_Z + 1])
        wn, we, wd = cn + uf[0], ce + uf[1], cd + uf[2]
        u, v, w = s[VEL_U:VEL_W + 1]
        return [u + (r[0] * wn + r[3] * we + r[6] * wd), v + (r[1] * wn + r[4] * we + r[7] * wd),
                w + (r[2] * wn + r[5] * we + r[8] * wd)]

    def rk4_step(self, state, command, dt: float, t: float = 0.0) -> np.ndarray:
        """One classical RK4 step with the command held; returns a new state (quaternion renormalised,
        fin angles held inside their end stops). t (s): the step's start, read only in moving water,
        which the compiled batch does not have (a ValueError)."""
        if not 0.0 < dt < math.inf:
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt}")
        state = _checked_state(state)
        if state.ndim == 1:
            compiled = self.compiled
            new = None if compiled is None else compiled.period(state, self.actuator_targets(command), dt, 1)
            return new if new is not None else np.array(self._rk4_single(state.tolist(), command, dt, t))
        if self.water is not None:
            raise ValueError("the compiled batch step has no waves or Gauss-Markov current: step one "
                             "vehicle at a time (state (16,)) in moving water")
        n = state.shape[0]
        # The checks of actuator_targets, not its clip: the kernel clips (~30 us a call at N = 1,000).
        commands = np.ascontiguousarray(_check_commands(_batch_commands(command, n)).T)
        if self._batch is None:
            from taipan_sitl.batch.batch_kernel import batch_step   # imports numba: only the batch path pays it
            self._batch = batch_step, flatten_constants(self.constants)
        batch_step, row = self._batch     # the per-run batch step (batch_params) with nothing varying
        return batch_step(np.ascontiguousarray(state.T), commands, row, _NO_INDEX, np.empty((0, n)), float(dt),
                          self.ideal_fins).T            # the kernel's (16, N) columns

    def _rk4_single(self, s, command, dt: float, t: float = 0.0) -> tuple:
        """The one-vehicle path on Python floats: a numpy call's fixed cost exceeds the physics it would do
        (benchmarks/README.md "Physics")."""
        return self.step_floats(s, self.actuator_targets(command), dt, t)

    def step_floats(self, s, targets: tuple, dt: float, t: float = 0.0) -> tuple:
        """One RK4 step of one vehicle on Python floats, from the actuator targets of a command
        (`actuator_targets`), unchecked: for a loop that holds one command over several substeps. t (s):
        the step's start, read only in moving water."""
        if self.water is not None:
            return sea_step(s, targets, dt, self.constants, self.ideal_fins, t, self.water,
                            self.environment.surface)
        return step(s, targets, dt, self.constants, self.ideal_fins)

    # -- calibration -------------------------------------------------------------------------------------
    def _calibrate_lift(self) -> dict[str, float]:
        """Lift-like coefficients = (total derivative from the vehicle file) minus (what every other term
        of the model contributes at trim), per unit |u0|. The model is linear in these coefficients, so one
        numerical Jacobian of the model without them fixes them exactly. The rigid-body m u0 q (and its
        lateral mirror -m u0 r) is the paper's separate term, so it is added to the Zq target."""
        p = self.vehicle.params
        zero = dict.fromkeys(("zuw", "zuq", "muw", "muq", "yuv", "yur", "nuv", "nur"), 0.0)
        force_k = body_constants(p, self.mass_matrix, zero, Environment())[2]
        trim = self.trim_state().tolist()

        def total(force_index: int, state_index: int) -> float:
            def f(x: float) -> float:
                s = list(trim)
                s[state_index] = x
                return forces(s, 0.0, 0.0, *rotation(*s[QUAT_W:QUAT_Z + 1])[6:], force_k)[force_index]
            return central_difference(f, trim[state_index], CALIBRATION_STEP)

        m, u = p["mass"], abs(self.u0)
        # Vertical targets: the vehicle file; lateral targets: the file's, or else the mirror images of the
        # vertical ones (docs/model.md §1).
        yv, yr = p.get("Yv", p["Zw"]), p.get("Yr", -p["Zq"])
        nv, nr = p.get("Nv", -p["Mw"]), p.get("Nr", p["Mq"])
        targets = {
            "zuw": (2, VEL_W, p["Zw"]), "zuq": (2, RATE_Q, p["Zq"] + m * self.u0),
            "muw": (4, VEL_W, p["Mw"]), "muq": (4, RATE_Q, p["Mq"]),
            "yuv": (1, VEL_V, yv), "yur": (1, RATE_R, yr - m * self.u0),
            "nuv": (5, VEL_V, nv), "nur": (5, RATE_R, nr),
        }
        return {name: float(goal - total(fi, si)) / u for name, (fi, si, goal) in targets.items()}


def central_difference(f, x0: float, h: float) -> float:
    return (f(x0 + h) - f(x0 - h)) / (2.0 * h)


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


def _batch_commands(command, n: int) -> np.ndarray:
    """N vehicles' commands as (N, 3) (one (3,) command shared by all of them), or ValueError for a shape
    that does not fit n."""
    command = np.asarray(command, dtype=float)
    if command.ndim == 1:
        command = np.broadcast_to(command, (n, command.shape[0]))
    if command.ndim != 2 or command.shape[0] != n:
        raise ValueError(f"command must have shape ({n}, {N_COMMANDS}) for {n} vehicles, got {command.shape}")
    return command


def _check_commands(command: np.ndarray) -> np.ndarray:
    """`command` (N, 3) if it is N finite 3-component commands, else ValueError."""
    if command.ndim != 2 or command.shape[1] != N_COMMANDS:
        raise ValueError(f"command must have {N_COMMANDS} components, got shape {command.shape}")
    if not np.isfinite(command).all():
        raise ValueError("command must be finite")
    return command


def euler_angles(state):
    """(phi, theta, psi) in rad from the state's quaternion; psi in (-pi, pi]. Works on (N, N_STATES)."""
    state = np.asarray(state, dtype=float)
    e0, e1, e2, e3 = (state[..., i] for i in range(QUAT_W, QUAT_Z + 1))
    phi = np.arctan2(2.0 * (e0 * e1 + e2 * e3), 1.0 - 2.0 * (e1 * e1 + e2 * e2))
    theta, psi = pitch_heading(e0, e1, e2, e3)
    if state.ndim == 1:
        return float(phi), float(theta), float(psi)
    return phi, theta, psi


def pitch_heading(e0, e1, e2, e3):
    """euler_angles' (theta, psi) from the quaternion's components (floats or arrays): what a campaign's
    laws observe, without the roll they do not."""
    theta = np.arcsin(np.clip(2.0 * (e0 * e2 - e3 * e1), -1.0, 1.0))
    psi = np.arctan2(2.0 * (e0 * e3 + e1 * e2), 1.0 - 2.0 * (e2 * e2 + e3 * e3))
    return theta, psi


def depth_plane_state(state) -> np.ndarray:
    """The paper's x = [w, q, theta, z] (z = depth, positive down). Works on (N, N_STATES)."""
    state = np.asarray(state, dtype=float)
    _, theta, _ = euler_angles(state)
    return np.stack([state[..., VEL_W], state[..., RATE_Q], np.asarray(theta), state[..., POS_D]],
                    axis=-1)
