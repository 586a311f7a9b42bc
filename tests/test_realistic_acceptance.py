"""The integral depth laws hold depth in the sea the realistic world makes: the default sensors and DVL,
20 ms from sensors to fins, the free surface, the autopilot estimating from those sensors alone. Trim and
current are set one at a time on top of that world, and the depth held is the simulator's truth (its
ODOMETRY), not the autopilot's belief.

Every case runs on the in-memory closed loop (taipan.closed_loop: the simulator's and the autopilot's own
cores, modes, failsafes and clipping included, with no socket between them); one runs through the real
processes too (taipan-sitl, taipan-autopilot, UDP, the recordings), and must hold what its in-memory
twin holds: the wire only rounds the messages to its float32."""
import dataclasses

import numpy as np
import pytest

from autopilot.laws.controllers import INTEGRAL_OF
from taipan.comparison.inprocess import make_plant, run_one
from taipan.comparison.scenarios import CURRENT_45, LIGHT, SCENARIOS
from taipan.launch.runs import RunConfig, run_sitl
from taipan_sitl.dynamics.model import TaipanModel
from taipan_sitl.files.vehicle import load_vehicle

pytestmark = pytest.mark.slow   # 13 runs of 90-150 simulated seconds, one of them through the processes too

INTEGRAL = tuple(INTEGRAL_OF.values())     # pid, smc_i, twisting_i, supertwisting_i
DEPTH = 2.0
# One disturbance at a time, on the realistic world's sensors, delay and surface.
CASES = {
    "light_0.5": {"buoyancy_trim": LIGHT, "current_ned": (0.0, 0.0, 0.0)},
    "current_down": {"buoyancy_trim": 0.0, "current_ned": (0.0, 0.0, 0.05)},
    "current_45": {"buoyancy_trim": 0.0, "current_ned": CURRENT_45},
}


def held_error(tr, tail_s=10.0) -> float:
    """Mean |z - zd| of the truth over the last tail_s seconds (m)."""
    last = tr.t >= tr.t[-1] - tail_s
    return float(np.mean(np.abs(tr.z[last] - DEPTH)))


def in_memory(controller, environment, duration_s, params=None):
    """The realistic scenario (its world, sensors, estimator, delay and seed) with `environment` on it."""
    realistic = SCENARIOS["realistic"]
    scenario = dataclasses.replace(realistic, duration_s=duration_s, depth_step=(0.0, DEPTH),
                                   environment=dataclasses.replace(realistic.environment, **environment))
    return run_one(make_plant(load_vehicle(), scenario, "saturated"), scenario, controller, "saturated",
                   params=params)


def through_processes(tmp_path, controller, environment, duration_s, params=None):
    cfg = RunConfig(controller=controller, depth_m=DEPTH, duration_s=duration_s, log_dir=str(tmp_path),
                    world="realistic", environment={**environment, "surface": True}, estimator="sensors",
                    params=dict(params or {}), echo_stderr=False)
    return run_sitl(cfg)


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("controller", INTEGRAL)
def test_integral_laws_hold_two_metres_within_a_centimetre(controller, case):
    tr = in_memory(controller, CASES[case], 90.0)
    assert held_error(tr) < 0.01, f"{controller} in {case}: {held_error(tr) * 100:.2f} cm off over the last 10 s"
    # The estimate the laws acted on was the sensors', not the truth.
    assert tr.meta["estimator"] == "sensors" and tr.estimation_error is not None


@pytest.mark.process
def test_through_the_processes_the_hold_is_the_in_memory_one(tmp_path):
    """smc_i in the oblique current, the case with every part of the world at work. Measured: the depths
    0.18 mm apart at worst over the 4500 frames, the held errors 2.166 mm both (0.4 um apart)."""
    result = through_processes(tmp_path, "smc_i", CASES["current_45"], 90.0)
    assert result.exit_codes == {"sitl": 0, "autopilot": 0}
    tr, twin = result.trajectory, in_memory("smc_i", CASES["current_45"], 90.0)
    assert tr.meta["estimation_error"]["estimator"] == "sensors"
    assert held_error(tr) < 0.01
    n = min(len(tr.z), len(twin.z))
    assert n >= 0.99 * len(twin.z)
    assert np.max(np.abs(tr.z[:n] - twin.z[:n])) < 1e-3
    assert abs(held_error(tr) - held_error(twin)) < 2e-5


def test_one_percent_light_is_held_at_a_faster_cruise():
    """At 1 % light the vehicle needs 18.8 of its 20 deg of fin just to stay level at 1 m/s, which leaves
    nothing to dive with (tests/test_integral.py); at 1.2 m/s the fins are 44 % stronger and an integral
    law holds 2 m within 1 cm over the last 10 s of 150 s. SPD_CRUISE and RPM_CRUISE are the autopilot's
    parameters for it (rpm in proportion: steady speed is proportional to rpm)."""
    speed = 1.2
    rpm = TaipanModel().cruise_rpm * speed
    tr = in_memory("smc_i", {"buoyancy_trim": 2 * LIGHT, "current_ned": (0.0, 0.0, 0.0)}, 150.0,
                   params={"SPD_CRUISE": speed, "RPM_CRUISE": rpm})
    assert held_error(tr) < 0.01


def test_the_realistic_world_is_what_the_cases_perturb():
    """The cases above change the trim and the current of the `realistic` world and nothing else, and the
    in-memory scenario is that world: its sensors, delay, surface, estimator."""
    from taipan_sitl.files.world import load_world

    world, scenario = load_world("realistic"), SCENARIOS["realistic"]
    assert world.environment.surface and world.sensors == "default" and world.delay_ms == 20.0
    assert (scenario.sensors, scenario.delay_ms, scenario.estimator) == (world.sensors, world.delay_ms, "sensors")
    for case in CASES.values():
        assert set(case) == {"buoyancy_trim", "current_ned"}
        assert dataclasses.replace(world.environment, **case) == dataclasses.replace(scenario.environment, **case)
