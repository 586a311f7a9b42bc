"""Moving water (taipan_sitl.dynamics.waves, taipan_sitl.dynamics.sea; docs/model.md §8): linear theory's
figures at a fixed point, the forces of an accelerating current, the still world unchanged, the batch refusing
a sea."""
import dataclasses
import math

import numpy as np
import pytest

from taipan_sitl.dynamics.environment import Environment
from taipan_sitl.dynamics.model import TaipanModel
from taipan_sitl.sensing.sensors import SensorSuite, load_sensors
from taipan_sitl.dynamics.simulation import Simulation
from taipan_sitl.dynamics.waves import Water
from taipan_sitl.files.world import environment_mapping, load_world

WAVES = Environment(waves=(0.5, 5.0, 0.0), water_depth=10.0, surface=True)
SEEDS = range(5)


def pooled_std(series: list[np.ndarray]) -> float:
    """The standard deviation of every sample of every seed about its common mean (zero for waves)."""
    x = np.concatenate(series)
    return float(np.sqrt(np.mean((x - x.mean()) ** 2)))


@pytest.mark.slow
def test_pressure_and_orbital_velocity_at_2m_match_linear_theory_within_5_percent():
    """Hs 0.5 m, Tp 5 s, 10 m of water; a fixed point at 2 m, 5 seeds x 300 s at 50 Hz: the dynamic
    pressure head (the pressure sensor of the perfect suite, which reads the pressure over rho g) and the
    orbital velocity's two components, pooled over the seeds, against the continuous JONSWAP spectrum's
    integrals (Waves.spectral_std, the theory, not the components' sum)."""
    t = np.arange(0, 300.0, 0.02)
    heads, us, ws = [], [], []
    for seed in SEEDS:
        water = Water(dataclasses.replace(WAVES, sea_seed=seed))
        suite = SensorSuite(load_sensors("perfect"), 0, surface=True)
        level = (1.0, 0.0, 0.0, 0.0)
        head, u, w = [], [], []
        for ti in t:
            sample = suite.sample(round(ti * 1e6), level, (0.0, 0.0, 0.0), (0.0, 0.0, -9.81), 2.0,
                                  (0.0, 0.0, 0.0), water=(water, 0.0, 0.0))
            head.append(sample.pressure_depth - 2.0)
            _, (un, ue, ud), _, _ = water.at(ti, 0.0, 0.0, 2.0)
            u.append(-un)                     # from the north: travelling south
            w.append(ud)
        heads.append(np.array(head))
        us.append(np.array(u))
        ws.append(np.array(w))
    theory = water.waves
    for measured, what in ((heads, "head"), (us, "u"), (ws, "w")):
        assert pooled_std(measured) == pytest.approx(theory.spectral_std(what, 2.0), rel=0.05), what
    # The magnitudes the issue names: +-0.18 m of head (2 sigma) and about 0.23 m/s of orbital velocity.
    assert 0.07 < theory.spectral_std("head", 2.0) < 0.10
    assert 0.2 < 2.0 * math.hypot(theory.spectral_std("u", 2.0), theory.spectral_std("w", 2.0)) / math.sqrt(2) < 0.35


def test_the_band_holds_the_variance_and_the_surface_elevation_has_hs():
    water = Water(WAVES).waves
    t = np.arange(0.0, 600.0, 0.05)
    eta = np.array([water.elevation(ti, 3.0, -2.0) for ti in t])
    assert 4.0 * eta.std() == pytest.approx(0.5, rel=0.05)
    assert 4.0 * math.sqrt(0.5 * float(water.amp @ water.amp)) == pytest.approx(0.5, rel=1e-12)
    # Dispersion in 10 m of water: the peak's k above deep water's (omega^2 / g), below it by tanh.
    k = water.k[np.argmin(np.abs(water.omega - 2 * math.pi / 5))]
    assert (2 * math.pi / 5) ** 2 / 9.81 < k < 1.2 * (2 * math.pi / 5) ** 2 / 9.81


def test_the_velocity_field_is_irrotational_and_divergence_free():
    """The gradient's two sums against central differences of the velocity itself."""
    waves = Water(WAVES).waves
    t, n, z, h = 12.3, 4.0, 2.5, 1e-5
    _, _, _, _, _, sk, ck = waves.kinematics(t, n, 0.0, z)
    du_dx = (waves.kinematics(t, n - h, 0.0, z)[1] - waves.kinematics(t, n + h, 0.0, z)[1]) / (2 * h)  # x: south
    du_dz = (waves.kinematics(t, n, 0.0, z + h)[1] - waves.kinematics(t, n, 0.0, z - h)[1]) / (2 * h)
    dw_dz = (waves.kinematics(t, n, 0.0, z + h)[2] - waves.kinematics(t, n, 0.0, z - h)[2]) / (2 * h)
    assert du_dx == pytest.approx(-sk, rel=1e-5) and du_dz == pytest.approx(-ck, rel=1e-5)
    assert dw_dz == pytest.approx(sk, rel=1e-5)
    dudt = (waves.kinematics(t + h, n, 0.0, z)[1] - waves.kinematics(t - h, n, 0.0, z)[1]) / (2 * h)
    assert dudt == pytest.approx(waves.kinematics(t, n, 0.0, z)[3], rel=1e-5)


def test_a_neutral_vehicle_is_carried_by_an_accelerating_current():
    """A uniform Gauss-Markov current, fins and propeller still: the Froude-Krylov force of the water's
    acceleration (rho V a) cancels the rigid body's inertia of the moving water (m a, W = B), so the
    velocity through the water stays at zero to the interpolation's kinks and the vehicle's path over the
    ground is the current's integral."""
    env = Environment(current_gm=(0.05, 0.03, 0.02, 20.0), sea_seed=3)
    model = TaipanModel(environment=env)
    s = model.trim_state(depth=5.0)
    s[7] = s[15] = 0.0
    sim = Simulation(model, 50.0, state=s)
    for _ in range(50 * 60):
        sim.advance([0.0, 0.0, 0.0])
    assert np.max(np.abs(sim.state[7:10])) < 2e-3       # m/s through the water, against 0.05 of current
    drift = np.array([sum(model.water.current.at(k * 0.02)[0][a] * 0.02 for k in range(3000)) for a in range(3)])
    assert np.allclose(sim.state[:3] - [0.0, 0.0, 5.0], drift, atol=0.01)


@pytest.mark.slow
@pytest.mark.parametrize("env", [WAVES, Environment(current_gm=(0.05, 0.05, 0.05, 10.0), sea_seed=1)],
                         ids=["waves", "gauss-markov"])
def test_the_accelerometer_and_the_dvl_see_the_vehicle_over_the_ground(env):
    """Under way at 1 m/s, 1.5 m deep: the velocity over the ground (the DVL's) and the specific force
    (the accelerometer's, as the simulator's frame has it) against a central
    difference of the NED velocity over the ground along the integrated path: R f + g e_down."""
    from observations import accelerometer
    from taipan_sitl.frames import GRAVITY
    from taipan_sitl.dynamics.forces import rotation
    model = TaipanModel(environment=env)
    command = [0.05, 0.0, model.cruise_rpm]
    sim = Simulation(model, 100.0, physics_dt=0.001, state=model.trim_state(depth=1.5))
    for _ in range(730):
        sim.advance(command)

    def v_ned(state, t):
        r = np.array(rotation(*state[3:7])).reshape(3, 3)
        return r @ model.velocity_over_ground(state, t)
    h = sim.period
    before, now = sim.state, sim.advance(command)
    t = sim.time_s
    after = sim.advance(command)
    measured = (v_ned(after, t + h) - v_ned(before, t - h)) / (2 * h)
    r = np.array(rotation(*now[3:7])).reshape(3, 3)
    f = np.array(accelerometer(model, now, command, round(t * 1e6)))
    assert r @ f + [0.0, 0.0, GRAVITY] == pytest.approx(measured, abs=1e-4)   # 0.1 % of 0.1 m/s^2
    assert np.linalg.norm(measured) > 0.01                   # the water does accelerate the vehicle


def test_without_moving_water_the_model_is_the_still_one_float_for_float():
    """Environment() has no sea: the model has no Water and a step with a time is today's step."""
    still = TaipanModel(environment=load_world("realistic").environment)
    assert still.water is None
    s = still.trim_state(depth=1.0).tolist()
    targets = still.actuator_targets([0.1, 0.0, 900.0])
    assert still.step_floats(s, targets, 0.01, 123.0) == still.step_floats(s, targets, 0.01)


def test_the_batch_refuses_moving_water():
    model = TaipanModel(environment=WAVES)
    with pytest.raises(ValueError, match="no waves"):
        model.rk4_step(np.tile(model.trim_state(), (2, 1)), [0.0, 0.0, 900.0], 0.01)
    from taipan_sitl.batch.batch_params import param_vector
    with pytest.raises(ValueError, match="no waves"):
        param_vector(model.vehicle, WAVES)


@pytest.mark.parametrize("bad, match", [
    ({"waves": (-0.5, 5.0, 0.0)}, "waves"), ({"waves": (0.5, 0.0, 0.0)}, "waves"),
    ({"water_depth": 0.0}, "water_depth"), ({"current_gm": (0.1, 0.0, 0.0, 0.0)}, "tau"),
    ({"current_gm": (0.1, 0.0)}, "current_gm"), ({"sea_seed": -1}, "sea_seed"), ({"sea_seed": 1.5}, "sea_seed"),
    ({"waves": (0.5, 5.0, 0.0), "current_shear_ned": (0.0, 0.0, 0.01)}, "shear"),
])
def test_a_bad_sea_is_refused_by_name(bad, match):
    with pytest.raises(ValueError, match=match):
        Environment(**bad)


def test_the_waves_world_and_its_record():
    world = load_world("waves")
    env = world.environment
    assert env.waves == (0.5, 5.0, 0.0) and env.water_depth == 10.0 and env.has_sea
    # The record names the moving water only when it is on (a still world's is what it was).
    assert "waves" in environment_mapping(env)
    assert set(environment_mapping(load_world("realistic").environment)) == {
        "buoyancy_trim", "current_ned", "current_shear_ned", "external_force_body", "external_moment_body",
        "surface"}


@pytest.mark.process
def test_the_waves_scenario_through_the_processes_agrees_with_the_in_process_run(tmp_path):
    """The dive from the moving surface, smc_i, the lockstep SITL and autopilot against the in-process
    loop: the depth to the third digit over the first 20 s (the float32 of the wire is all that differs).
    Measured on the whole 300 s of seed 0 (issue 24's report): 0.64 mm at most, the table's figures equal
    to the third digit (fin rms 16.107 deg both, truth z rms after 30 s 0.0916 m both)."""
    from taipan.comparison.inprocess import run_in_process
    from taipan.comparison.scenarios import get_scenario
    from taipan.comparison.via_sitl import run_via_sitl
    from taipan_sitl.files.vehicle import load_vehicle

    vehicle = load_vehicle()
    scenario = dataclasses.replace(get_scenario("waves"), duration_s=20.0)
    (via,) = run_via_sitl(vehicle, [scenario], ("smc_i",), ("saturated",), log_dir=str(tmp_path))
    (own,) = run_in_process(vehicle, [scenario], ("smc_i",), ("saturated",))
    assert len(via.t) == len(own.t) == 1000
    assert own.z[-1] > 0.9                                   # under way down, through the waves
    assert np.max(np.abs(via.z - own.z)) < 1e-3
    rms = [float(np.sqrt(np.mean(tr.delta_s ** 2))) for tr in (via, own)]
    assert rms[0] == pytest.approx(rms[1], rel=1e-3)


def test_a_density_profile_sets_the_pressure_head_and_the_buoyancy():
    """Water 0.34 % denser than the sensor file's at the surface and 0.54 % below a pycnocline at 1.5 m,
    0.5 m thick: the port reads the integral of rho / rho_0 over the depth (what the autopilot, assuming
    rho_0, takes for depth), and the vehicle, trimmed in the surface water, is lighter below it by the
    density ratio."""
    env = Environment(density_profile=(0.0034, 0.0054, 1.5, 0.5))
    water = Water(env)
    for z in (0.5, 1.5, 3.0):
        s = np.linspace(0.0, z, 100001)
        rho = 1.0034 + 0.001 * (1.0 + np.tanh((s - 1.5) / 0.5))
        assert water.pressure_head(0.0, 0.0, 0.0, z) == pytest.approx(np.trapezoid(rho, s), abs=1e-8)
    assert water.pressure_head(0.0, 0.0, 0.0, 2.0) - 2.0 == pytest.approx(0.0079, abs=2e-4)   # 8 mm at 2 m
    model = TaipanModel(environment=env)
    still = model.trim_state(depth=3.0)
    still[7] = still[15] = 0.0
    w_dot = model.derivatives(still, [0.0, 0.0, 0.0])[9]
    extra = model.vehicle.params["buoyancy"] * (water.buoyancy_ratio(3.0) - 1.0)     # N, upward
    assert water.buoyancy_ratio(3.0) == pytest.approx((1.0034 + 0.001 * (1 + math.tanh(3.0))) / 1.0034, rel=1e-12)
    assert w_dot == pytest.approx(-extra * np.linalg.inv(model.mass_matrix)[2, 2], rel=1e-9)   # rises


@pytest.mark.process
@pytest.mark.parametrize("name", ["fin_play", "gm_current", "pycnocline"])
def test_the_new_still_enough_scenarios_through_the_processes_agree_to_the_third_digit(name, tmp_path):
    """20 s of the dive, smc_i, saturated at first: the lockstep processes against the in-process loop,
    the depth within 1 mm all along (measured 1e-4 to 4e-4 m)."""
    from taipan.comparison.inprocess import run_in_process
    from taipan.comparison.scenarios import get_scenario
    from taipan.comparison.via_sitl import run_via_sitl
    from taipan_sitl.files.vehicle import load_vehicle

    vehicle = load_vehicle()
    scenario = dataclasses.replace(get_scenario(name), duration_s=20.0)
    (via,) = run_via_sitl(vehicle, [scenario], ("smc_i",), ("saturated",), log_dir=str(tmp_path))
    (own,) = run_in_process(vehicle, [scenario], ("smc_i",), ("saturated",))
    assert len(via.t) == len(own.t) == 1000 and own.z[-1] > 0.5
    assert np.max(np.abs(via.z - own.z)) < 1e-3
