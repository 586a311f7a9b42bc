"""The nonlinear model's physics: trim, rest, release, symmetry, agreement with its linearisation where it
should and departure where it should not, RK4 order, actuator limits, batch = single, bad input."""
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.linalg import expm

from taipan_sitl.dynamics.linearize import depth_plane_model
from taipan_sitl.dynamics.model import (CMD_RPM, CMD_RUDDER, CMD_STERN, FIN_R, FIN_S, N_STATES, POS_D, POS_E,
                               POS_N, PROP_RPM, QUAT, RATE_Q, RATE_R, VEL_U, VEL_W, TaipanModel,
                               depth_plane_state, euler_angles, quaternion_from_euler)
from taipan_sitl.dynamics.simulation import DEFAULT_PHYSICS_DT, Simulation

DT = DEFAULT_PHYSICS_DT
PAPER_K = np.array([4.905, 1.9838, 0.5528, 0.0])         # paper §IV, delta = -K x (docs/controllers.md, decisions)
PAPER_S = np.array([-1.0, -2.4572, -2.2206, 0.7364])


@pytest.fixture(scope="module")
def model():
    return TaipanModel()


@pytest.fixture(scope="module")
def paper_mode():
    return TaipanModel(ideal_fins=True)


def simulate(model, state, command, duration, dt=DT):
    """States after every step, command held (a function of (t, state) or a constant)."""
    n = int(round(duration / dt))
    out = np.empty((n + 1, N_STATES))
    out[0] = state
    for k in range(n):
        c = command(k * dt, out[k]) if callable(command) else command
        out[k + 1] = model.rk4_step(out[k], c, dt)
    return out


def linear_response(A, B, x0, delta, times):
    """Exact solution of x_dot = A x + B delta (delta constant) on a uniform time grid."""
    m = np.zeros((5, 5))
    m[:4, :4], m[:4, 4] = A, B * delta
    step = expm(m * (times[1] - times[0]))
    xs = np.empty((len(times), 5))
    xs[0] = [*x0, 1.0]
    for k in range(1, len(times)):
        xs[k] = step @ xs[k - 1]
    return xs[:, :4]


def command(model, delta_s=0.0, delta_r=0.0):
    c = model.trim_command()
    c[CMD_STERN], c[CMD_RUDDER] = delta_s, delta_r
    return c


# --- equilibria ------------------------------------------------------------------------------------
def test_trim_is_an_equilibrium(model):
    s = model.trim_state(depth=2.0, heading=1.0)
    assert np.abs(model.derivatives(s, model.trim_command())[QUAT.stop:]).max() < 1e-12
    out = simulate(model, s, model.trim_command(), 60.0)
    x = depth_plane_state(out)
    # Exact equilibrium: what moves is rounding only (1e-9 is far below any physical effect).
    assert np.abs(out[:, VEL_U] - model.u0).max() < 1e-9
    assert np.abs(x[:, 3] - 2.0).max() < 1e-9 and np.abs(x[:, 2]).max() < 1e-9
    assert np.abs(np.diff(out[:, POS_N])[0] - model.u0 * DT * math.cos(1.0)) < 1e-12


def test_cruise_rpm_brings_the_speed_to_u0_within_one_percent(model):
    s = model.trim_state()
    s[VEL_U] = 0.7                                   # released slow, propeller at cruise rpm
    out = simulate(model, s, model.trim_command(), 80.0)
    # Surge time constant (m - Xudot) / (2 |Xuu| u0) = 13.9 s: after 80 s within 1 % of u0.
    assert abs(out[-1, VEL_U] - 1.0) < 0.01
    assert np.all(np.diff(out[:, VEL_U]) >= -1e-12)  # monotonic approach, no overshoot
    # Accelerating with the CG below the CB pitches the vehicle a little (the m*zg surge-pitch coupling
    # the paper neglects): bounded, well under a degree and a few centimetres.
    x = depth_plane_state(out)
    assert np.abs(x[:, 2]).max() < math.radians(1.0) and np.abs(x[:, 3]).max() < 0.05


def test_at_rest_with_no_input_it_stays_put(model):
    s = np.zeros(N_STATES)
    s[QUAT] = quaternion_from_euler(0.0, 0.0, 0.3)
    out = simulate(model, s, np.zeros(3), 60.0)
    # Neutral buoyancy (W = B) and CG straight below CB: no force, no moment, nothing moves.
    assert np.abs(out - s).max() < 1e-15


def test_coriolis_terms_do_no_work():
    """C(nu) nu in Kirchhoff form is power-free: nu . C(nu) nu = 0 for any nu. Checked on the model's own
    force function with every dissipative and driving term zeroed (level attitude: no restoring work)."""
    from taipan_sitl.dynamics.model import equation_constants, forces, rotation
    from taipan_sitl.files.vehicle import load_vehicle, mass_matrix
    p = dict(load_vehicle().params)
    for key in ("Xuu", "Zww", "Zqq", "Mww", "Mqq", "Kpp", "Zuu_delta", "Muu_delta"):
        p[key] = 0.0
    zero = dict.fromkeys(("zuw", "zuq", "muw", "muq", "yuv", "yur", "nuv", "nur"), 0.0)
    force_k = equation_constants(p, mass_matrix(p), zero)[1]
    rng = np.random.default_rng(2)
    for _ in range(20):
        s = np.zeros(N_STATES)
        s[QUAT.start] = 1.0
        s[VEL_U:RATE_R + 1] = rng.normal(0.0, 1.0, 6)
        f = np.array(forces(s.tolist(), 0.0, 0.0, *rotation(1.0, 0.0, 0.0, 0.0)[6:], force_k))
        nu = s[VEL_U:RATE_R + 1]
        assert abs(nu @ f) < 1e-12 * np.abs(f).max() * np.abs(nu).max() * 6
        assert np.abs(f).max() > 1.0                      # and the terms are really there


# --- release and mirror ----------------------------------------------------------------------------
def test_released_pitched_up_returns_level_as_the_linear_model_predicts(paper_mode):
    theta0 = math.radians(3.0)
    s = paper_mode.trim_state()
    s[QUAT] = quaternion_from_euler(0.0, theta0, 0.0)
    out = simulate(paper_mode, s, command(paper_mode), 30.0)
    A, B = depth_plane_model(paper_mode)
    times = np.arange(len(out)) * DT
    lin = linear_response(A, B, np.array([0.0, 0.0, theta0, 0.0]), 0.0, times)
    x = depth_plane_state(out)
    # Poles -0.680 +- 0.222j and -3.24: theta decays to below 1e-4 of theta0 within 30 s.
    assert abs(x[-1, 2]) < 1e-4 * theta0
    # At 3 deg the neglected second-order terms are a few % of the first-order ones: agreement within
    # 2 % of theta0 on theta and 2 % of the peak depth excursion on z.
    assert np.abs(x[:, 2] - lin[:, 2]).max() < 0.02 * theta0
    assert np.abs(x[:, 3] - lin[:, 3]).max() < 0.02 * np.abs(lin[:, 3]).max()
    # Damping as the linear model predicts: the times to decay to 50 % and to 10 % of theta0 agree
    # within 2 %. (The complex pair -0.680 +- 0.222j is so well damped that theta undershoots by only
    # 7e-5 theta0, so a zero crossing would measure rounding, not the period.)
    for fraction in (0.5, 0.1):
        t_nl = times[np.argmax(x[:, 2] < fraction * theta0)]
        t_lin = times[np.argmax(lin[:, 2] < fraction * theta0)]
        assert t_nl == pytest.approx(t_lin, rel=0.02)


def test_plus_and_minus_stern_plane_mirror_and_positive_dives(model):
    up = simulate(model, model.trim_state(), command(model, math.radians(3.0)), 20.0)
    down = simulate(model, model.trim_state(), command(model, -math.radians(3.0)), 20.0)
    zu, zd = depth_plane_state(up), depth_plane_state(down)
    assert zu[-1, 3] > 0.3 and zu[-1, 2] < 0.0          # delta_s > 0: nose down, deeper
    # Mirror images up to the even (second-order) terms that m*zg and C(nu) bring, which at 3 deg are
    # below 0.5 % of each state's excursion (measured 0.08 %).
    assert (np.abs(zu + zd).max(axis=0) < 0.005 * np.abs(zu).max(axis=0)).all()


def test_small_step_matches_the_linear_model_and_a_large_one_does_not(paper_mode):
    A, B = depth_plane_model(paper_mode)
    times = np.arange(0, 2001) * DT
    errors = {}
    for deg in (0.5, 20.0):
        delta = math.radians(deg)
        out = simulate(paper_mode, paper_mode.trim_state(), command(paper_mode, delta), 20.0)
        lin = linear_response(A, B, np.zeros(4), delta, times)
        x = depth_plane_state(out)
        errors[deg] = np.abs(x - lin).max(axis=0) / np.abs(lin).max(axis=0)
    # 0.5 deg: every state within 0.5 % of its peak (measured 0.16 %).
    assert errors[0.5].max() < 0.005
    # 20 deg: cross-flow drag, Coriolis and the trig kinematics move it by more than 4 % (measured
    # 5.4 %): the departure grows with the amplitude, as second-order terms do (a linear model: 0).
    assert errors[20.0].max() > 0.04
    assert errors[20.0].max() > 10 * errors[0.5].max()


# --- integrator ------------------------------------------------------------------------------------
def test_rk4_error_divides_by_16_when_the_step_halves(paper_mode):
    s = paper_mode.trim_state()
    s[QUAT] = quaternion_from_euler(0.05, 0.1, 0.0)
    c = command(paper_mode, math.radians(5.0), math.radians(5.0))
    # Steps small against the fastest mode (roll, sqrt(W zg / (Ix - Kpdot)) = 7.4 rad/s), so that RK4
    # is in its asymptotic regime.
    reference = simulate(paper_mode, s, c, 8.0, dt=0.001)[-1]
    errors = [np.abs(simulate(paper_mode, s, c, 8.0, dt=h)[-1] - reference).max() for h in (0.04, 0.02)]
    # Fourth order: ratio 2^4 = 16; the reference's own error and higher-order terms leave +-25 %.
    assert 12.0 < errors[0] / errors[1] < 20.0


def test_default_step_keeps_the_paper_dive_within_1_mm_of_a_10x_finer_step(model):
    """The paper's 0 -> 2 m dive at 50 Hz control, driven by the SMC law written inline (delta = -K x
    - 2.5 tanh(sigma / 0.4), sigma = S^T (x - x_ref), paper §IV with the signs of docs/controllers.md), fins with
    their limits: the default physics step against one 10x finer."""
    def dive(physics_dt):
        sim = Simulation(model, 50.0, physics_dt=physics_dt)
        depths = []
        for _ in range(50 * 30):                      # 30 s: the dive is over by 25 s
            x = depth_plane_state(sim.state)
            sigma = PAPER_S @ (x - [0.0, 0.0, 0.0, 2.0])
            delta = -PAPER_K @ x - 2.5 * math.tanh(sigma / 0.4)
            sim.advance(command(model, delta))
            depths.append(sim.state[POS_D])
        return np.array(depths)
    coarse, fine = dive(DEFAULT_PHYSICS_DT), dive(DEFAULT_PHYSICS_DT / 10)
    assert abs(coarse[-1] - 2.0) < 0.01                # the dive really happens
    # Measured 1.1e-9 m at 10 ms (and 2.7e-8 m at 20 ms): docs/model.md §5.
    assert np.abs(coarse - fine).max() < 1e-3


# --- lateral ---------------------------------------------------------------------------------------
def test_rudder_turns_are_mirror_images_and_positive_turns_to_port(model):
    port = simulate(model, model.trim_state(), command(model, 0.0, math.radians(10.0)), 30.0)
    stbd = simulate(model, model.trim_state(), command(model, 0.0, -math.radians(10.0)), 30.0)
    assert port[-1, RATE_R] < 0.0 and port[-1, POS_E] < 0.0
    # Reflection in the x-z plane is an exact symmetry of the model: rounding-level agreement.
    phi_p, theta_p, psi_p = euler_angles(port)
    phi_s, theta_s, psi_s = euler_angles(stbd)
    np.testing.assert_allclose(psi_p, -psi_s, atol=1e-9)
    np.testing.assert_allclose(phi_p, -phi_s, atol=1e-9)
    np.testing.assert_allclose(port[:, POS_D], stbd[:, POS_D], atol=1e-9)
    np.testing.assert_allclose(port[:, POS_E], -stbd[:, POS_E], atol=1e-9)


def test_a_full_circle_has_no_surprise_at_360_degrees_of_yaw(model):
    c = command(model, 0.0, -math.radians(20.0))
    out = simulate(model, model.trim_state(), c, 120.0)
    _, _, psi = euler_angles(out)
    turned = np.unwrap(psi)
    assert turned[-1] > 2.5 * math.pi                    # more than a full turn to starboard
    # Smooth throughout: yaw rate steady once turning, quaternion unit, speed and depth bounded.
    steady = out[len(out) // 2:, RATE_R]
    assert steady.max() - steady.min() < 1e-3 * abs(steady.mean())
    assert np.abs(np.linalg.norm(out[:, QUAT], axis=1) - 1.0).max() < 1e-12
    assert np.abs(np.diff(turned)).max() < 0.01


# --- actuators -------------------------------------------------------------------------------------
def test_fin_saturation_rate_limit_and_servo_lag(model):
    out = simulate(model, model.trim_state(), command(model, 1.0, -1.0), 2.0)
    limit, rate = model.fin_max_rad, model.fin_rate_max
    assert np.abs(out[:, FIN_S:FIN_R + 1]).max() <= limit + 1e-15
    assert out[-1, FIN_S] == pytest.approx(limit, abs=1e-6)
    assert np.abs(np.diff(out[:, FIN_S])).max() <= rate * DT * (1 + 1e-12)
    # Large step: rate-limited ramp 60 deg/s, so 20 deg takes 1/3 s, not the 0.1 s time constant.
    t_half = np.argmax(out[:, FIN_S] >= limit / 2) * DT
    assert t_half == pytest.approx(limit / 2 / rate, abs=2 * DT)
    # Small step (rate limit inactive): first-order lag, 63.2 % after one time constant.
    small = math.radians(1.0)
    out = simulate(model, model.trim_state(), command(model, small), 0.1)
    assert out[-1, FIN_S] == pytest.approx(small * (1 - math.exp(-1.0)), rel=1e-6)


def test_paper_mode_fins_are_instant_and_unlimited(paper_mode):
    out = paper_mode.rk4_step(paper_mode.trim_state(), command(paper_mode, 0.6), DT)
    assert out[FIN_S] == 0.6


def test_propeller_rpm_follows_with_lag_and_is_limited(model):
    c = model.trim_command()
    c[CMD_RPM] = 5000.0
    out = simulate(model, model.trim_state(), c, 3.0)
    assert out[-1, PROP_RPM] == pytest.approx(model.rpm_max, rel=1e-5)
    assert out[-1, VEL_U] > model.u0


# --- batch, determinism, bad input -----------------------------------------------------------------
@pytest.mark.bitexact
@pytest.mark.parametrize("ideal", [False, True])
def test_batch_steps_equal_single_steps(ideal):
    """The batch RK4 is the one-vehicle step compiled by numba (no fastmath: the same IEEE operations in
    the same order), so it must agree bit for bit, also over many steps through fin saturation. The batch
    derivatives run the same equations on numpy columns, where only rounding may differ (1e-12 of
    rates of order 1)."""
    m = TaipanModel(ideal_fins=ideal)
    rng = np.random.default_rng(1)
    n = 6
    states = np.tile(m.trim_state(), (n, 1))
    states[:, VEL_W:RATE_R + 1] += rng.normal(0, 0.2, (n, 4))
    states[:, QUAT] = [quaternion_from_euler(*rng.normal(0, 0.5, 3)) for _ in range(n)]
    # |delta| ~ 0.4 rad: beyond the fin limit for some, so saturation and the rate limit are exercised.
    commands = np.column_stack([rng.normal(0, 0.4, n), rng.normal(0, 0.4, n), rng.uniform(0, 1500, n)])
    batch, single = states, list(states)
    for _ in range(50):
        batch = m.rk4_step(batch, commands, DT)
        single = [m.rk4_step(s, c, DT) for s, c in zip(single, commands)]
        assert (batch == np.array(single)).all()
    shared = m.rk4_step(states, commands[0], DT)            # one command for the whole batch
    assert (shared == [m.rk4_step(s, commands[0], DT) for s in states]).all()
    strided = np.repeat(states, 2, axis=1)[:, ::2]          # a non-contiguous view of the same states
    assert (m.rk4_step(strided, commands, DT) == m.rk4_step(states, commands, DT)).all()
    np.testing.assert_allclose(m.derivatives(states, commands),
                               [m.derivatives(s, c) for s, c in zip(states, commands)], atol=1e-12)


def run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


@pytest.mark.process
def test_one_vehicle_never_imports_numba_and_the_batch_without_it_says_so():
    """numba's import and JIT cost seconds: a one-vehicle user (the SITL, the tests) must not pay them.
    Without numba the one-vehicle path still works and the batch path says what it needs."""
    one_vehicle = (
        "import sys\n"
        "from taipan_sitl.dynamics.model import TaipanModel\n"
        "from taipan_sitl.dynamics.simulation import Simulation\n"
        "m = TaipanModel()\n"
        "Simulation(m, 50.0).advance(m.trim_command())\n"
        "m.rk4_step(m.trim_state(), m.trim_command(), 0.01)\n"
        "from taipan_sitl.batch.batch_params import param_vector\n"     # a campaign's draws, converted
        "param_vector(m.vehicle)\n")
    done = run_python(one_vehicle + "assert 'numba' not in sys.modules, 'numba imported'\n")
    assert done.returncode == 0, done.stderr
    no_numba = run_python(
        "import sys\n"
        "sys.modules['numba'] = None     # what a machine without numba gives: ImportError\n"
        + one_vehicle +
        "import numpy as np\n"
        "try:\n"
        "    m.rk4_step(np.tile(m.trim_state(), (2, 1)), m.trim_command(), 0.01)\n"
        "except ImportError as error:\n"
        "    print(error)\n")
    assert no_numba.returncode == 0, no_numba.stderr
    assert "needs numba" in no_numba.stdout


def test_same_inputs_same_outputs(model):
    a = simulate(model, model.trim_state(), command(model, 0.1, 0.05), 5.0)
    b = simulate(model, model.trim_state(), command(model, 0.1, 0.05), 5.0)
    assert (a == b).all()


def test_bad_state_or_command_is_refused_and_changes_nothing(model):
    with pytest.raises(ValueError, match="state must have shape"):
        model.rk4_step(np.zeros(5), model.trim_command(), DT)
    with pytest.raises(ValueError, match="command must be 3 numbers"):
        model.rk4_step(model.trim_state(), [0.0, 0.0], DT)
    with pytest.raises(ValueError, match="command must be finite"):
        model.rk4_step(model.trim_state(), [0.0, math.inf, 0.0], DT)
    with pytest.raises(ValueError, match="command must be finite"):
        model.rk4_step(np.tile(model.trim_state(), (2, 1)), [[0.0, 0.0, 0.0], [math.nan, 0, 0]], DT)
    # The batch path checks its commands as actuator_targets does, without its clip (the kernel clips).
    for bad, why in ((np.zeros((2, 3, 1)), "command must have shape"), (1.0, "command must have shape"),
                     (np.zeros((3, 3)), "command must have shape"), (np.zeros((2, 2)), "3 components")):
        with pytest.raises(ValueError, match=why):
            model.rk4_step(np.tile(model.trim_state(), (2, 1)), bad, DT)
    with pytest.raises(ValueError, match="dt must be"):
        model.rk4_step(model.trim_state(), model.trim_command(), math.nan)
    sim = Simulation(model, 50.0)
    before = sim.state.copy()
    with pytest.raises(ValueError, match="finite"):
        sim.advance([math.nan, 0.0, 1000.0])
    assert (sim.state == before).all() and sim.time_s == 0.0
    with pytest.raises(ValueError):
        Simulation(model, 0.0)


def test_simulation_uses_an_integer_number_of_substeps():
    m = TaipanModel()
    for rate, substeps in ((50.0, 2), (10.0, 10), (500.0, 1), (30.0, 4)):
        sim = Simulation(m, rate)
        assert sim.substeps == substeps and sim.dt <= DEFAULT_PHYSICS_DT
        assert sim.dt * sim.substeps == pytest.approx(1.0 / rate, rel=1e-15)
    sim = Simulation(m, 50.0)
    for _ in range(50):
        sim.advance(m.trim_command())
    assert sim.time_s == 1.0
    assert sim.state[POS_N] == pytest.approx(1.0, rel=1e-12)


def test_euler_angles_at_steep_pitch_and_depth_plane_state():
    s = np.zeros(N_STATES)
    for theta in (math.radians(89.0), -math.radians(89.0), 0.3):
        s[QUAT] = quaternion_from_euler(0.1, theta, 3.0)
        phi, th, psi = euler_angles(s)
        assert (phi, th, psi) == pytest.approx((0.1, theta, 3.0), abs=1e-9)
    s[VEL_W], s[RATE_Q], s[POS_D] = 0.1, 0.2, 3.0
    assert depth_plane_state(s) == pytest.approx([0.1, 0.2, 0.3, 3.0])
    # Straight down (theta = -90 deg, where Euler-angle kinematics are singular): the quaternion model
    # has no singularity; at u0 with the nose down the vehicle's depth rate is u0.
    m = TaipanModel()
    s = m.trim_state()
    s[QUAT] = quaternion_from_euler(0.0, -math.pi / 2, 0.0)
    rates = m.derivatives(s, m.trim_command())
    assert np.isfinite(rates).all() and rates[POS_D] == pytest.approx(m.u0, abs=1e-12)
    assert depth_plane_state(np.tile(s, (3, 1))).shape == (3, 4)
