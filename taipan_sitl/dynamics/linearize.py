"""Numerical linearisation of the nonlinear model at trim (u0, level, fins neutral), the paper's way.

- `depth_plane_model`: the paper's (2.3)-(2.5), x = [w, q, theta, z], input delta_s. Surge decoupled:
  u held at u0, so only the w-q block of the mass matrix enters. The force and moment derivatives are
  central differences of the model's generalized forces; the kinematic rows are central differences of
  the model's own depth rate and of the pitch rate read back from its quaternion.
- `longitudinal_model`: the same with surge free, x = [u, w, q, theta, z], the full (u, w, q) mass block
  (so the m*zg surge-pitch inertia coupling the paper neglects is in).
- `pitch_model`: the reduced pitch model (3.1), x = [q, theta, z]: the pitch equation alone, w dropped.
- `yaw_model`: its mirror in the horizontal plane, x = [r, psi], input delta_r: the yaw equation alone,
  sway dropped (what the heading hold is designed on).
- `lateral_model`: x = [v, r, psi] with the (v, r) mass block: the sway-yaw coupling the yaw model drops
  (the Munk moment N_v v), on which a heading design is checked.

Nothing here is stored: every matrix comes from the model's equations.
"""
from __future__ import annotations

import numpy as np

from taipan_sitl.dynamics.model import (CMD_RUDDER, CMD_STERN, POS_D, QUAT, RATE_Q, RATE_R, VEL_U, VEL_V, VEL_W,
                                        TaipanModel, euler_angles, quaternion_from_euler)

# Central-difference step. The cross-flow terms w|w| have zero slope at trim but a central difference of
# h, so the bias is |Zww| h / |Zw| ~ 1e-7 relative; rounding error is ~1e-16 * |force terms| / h ~ 1e-7.
STEP = 1e-7

DEPTH_STATES = ("w", "q", "theta", "z")
LONGITUDINAL_STATES = ("u", "w", "q", "theta", "z")
PITCH_STATES = ("q", "theta", "z")
YAW_STATES = ("r", "psi")
LATERAL_STATES = ("v", "r", "psi")


def _paper_mode(model: TaipanModel) -> TaipanModel:
    """Linearise with respect to the fin angle itself (B is a force per radian of fin), not the servo."""
    return model if model.ideal_fins else TaipanModel(model.vehicle, ideal_fins=True)


def _state(model: TaipanModel, u: float, w: float, q: float, theta: float, z: float) -> np.ndarray:
    s = model.trim_state(depth=z)
    s[QUAT] = quaternion_from_euler(0.0, theta, 0.0)
    s[VEL_U], s[VEL_W], s[RATE_Q] = u, w, q
    return s


def _euler_rates(model: TaipanModel, s: np.ndarray, command: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The nonlinear model's derivative of `s`, and (phi_dot, theta_dot, psi_dot) by differentiating the
    Euler angles of its quaternion along the quaternion rate."""
    ds = model.derivatives(s, command)
    ahead, behind = s.copy(), s.copy()
    ahead[QUAT] += STEP * ds[QUAT]
    behind[QUAT] -= STEP * ds[QUAT]
    return ds, (np.asarray(euler_angles(ahead)) - np.asarray(euler_angles(behind))) / (2.0 * STEP)


def _kinematics(model: TaipanModel, s: np.ndarray, command: np.ndarray) -> tuple[float, float]:
    """(theta_dot, z_dot) of the nonlinear model: z_dot from its NED rate, theta_dot from its quaternion's."""
    ds, angle_rates = _euler_rates(model, s, command)
    return angle_rates[1], ds[POS_D]


def _rates(model: TaipanModel, x: np.ndarray, delta_s: float, surge_free: bool) -> np.ndarray:
    u, w, q, theta, z = x if surge_free else (model.u0, *x)
    s = _state(model, u, w, q, theta, z)
    command = model.trim_command()
    command[CMD_STERN] = delta_s
    f = model.generalized_forces(s, command)
    mm = model.mass_matrix
    dofs = [0, 2, 4] if surge_free else [2, 4]              # (u,) w, q rows of M nu_dot = f
    accelerations = np.linalg.solve(mm[np.ix_(dofs, dofs)], f[dofs])
    return np.concatenate([accelerations, _kinematics(model, s, command)])


def _jacobians(rates, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = len(x0)
    a = np.empty((n, n))
    for j in range(n):
        dx = np.zeros(n)
        dx[j] = STEP
        a[:, j] = (rates(x0 + dx, 0.0) - rates(x0 - dx, 0.0)) / (2.0 * STEP)
    b = (rates(x0, STEP) - rates(x0, -STEP)) / (2.0 * STEP)
    return a, b


def depth_plane_model(model: TaipanModel) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of x_dot = A x + B delta_s, x = [w, q, theta, z], surge decoupled (the paper's 2.5)."""
    model = _paper_mode(model)
    return _jacobians(lambda x, d: _rates(model, x, d, surge_free=False), np.zeros(4))


def longitudinal_model(model: TaipanModel) -> tuple[np.ndarray, np.ndarray]:
    """(A, B), x = [u - u0, w, q, theta, z], surge free with the full (u, w, q) mass matrix block."""
    model = _paper_mode(model)
    x0 = np.array([model.u0, 0.0, 0.0, 0.0, 0.0])
    return _jacobians(lambda x, d: _rates(model, x, d, surge_free=True), x0)


def pitch_model(model: TaipanModel) -> tuple[np.ndarray, np.ndarray]:
    """The reduced pitch model (3.1), x = [q, theta, z]: (Iy - Mqdot) q_dot = Mq q + Mtheta theta
    + Mdelta delta_s, theta_dot = q, z_dot = -u0 theta. Heave w and the Mwdot coupling are dropped."""
    model = _paper_mode(model)
    command = model.trim_command()

    def rates(x: np.ndarray, delta_s: float) -> np.ndarray:
        q, theta, z = x
        s = _state(model, model.u0, 0.0, q, theta, z)
        cmd = command.copy()
        cmd[CMD_STERN] = delta_s
        pitch_moment = model.generalized_forces(s, cmd)[4]
        return np.array([pitch_moment / model.mass_matrix[4, 4], *_kinematics(model, s, cmd)])

    return _jacobians(rates, np.zeros(3))


def _lateral_rates(model: TaipanModel, v: float, r: float, delta_r: float, sway: bool) -> np.ndarray:
    """(v_dot,) r_dot, psi_dot at level trim with sway v and yaw rate r, the rudder at delta_r (heading 0:
    psi enters no force, so its column is zero). sway False: the yaw equation alone, r_dot = N / (Iz - N_rdot)."""
    s = model.trim_state()
    s[VEL_V], s[RATE_R] = v, r
    command = model.trim_command()
    command[CMD_RUDDER] = delta_r
    f = model.generalized_forces(s, command)
    mm = model.mass_matrix
    if sway:
        accelerations = np.linalg.solve(mm[np.ix_([1, 5], [1, 5])], f[[1, 5]])
    else:
        accelerations = np.array([f[5] / mm[5, 5]])
    return np.concatenate([accelerations, [_euler_rates(model, s, command)[1][2]]])


def yaw_model(model: TaipanModel) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of x_dot = A x + B delta_r, x = [r, psi]: (Iz - Nrdot) r_dot = Nr r + Ndelta delta_r,
    psi_dot = r; sway and the N_v coupling dropped, as pitch_model drops heave."""
    model = _paper_mode(model)
    return _jacobians(lambda x, d: _lateral_rates(model, 0.0, x[0], d, sway=False), np.zeros(2))


def lateral_model(model: TaipanModel) -> tuple[np.ndarray, np.ndarray]:
    """(A, B), x = [v, r, psi]: sway and yaw with the (v, r) mass block, at level trim."""
    model = _paper_mode(model)
    return _jacobians(lambda x, d: _lateral_rates(model, x[0], x[1], d, sway=True), np.zeros(3))
