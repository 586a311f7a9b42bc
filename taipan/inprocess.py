"""The in-process closed loop: TAIPAN's nonlinear model and the ALT_HOLD law at a fixed control rate.

No sockets and no processes: the same DepthHold the autopilot runs, fed with the model's ground truth
(as the paper does), its command held over each control period while the model integrates (the
simulator's Simulation: RK4, an integer number of substeps). A scenario's current and moment are its
plant model's environment (taipan_sitl.environment), inside the equations. This is the fast path of
`taipan compare`; the real-process path builds the same Trajectory from recorded messages.
"""
from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from autopilot.controllers import make_controller
from autopilot.depth_hold import DepthHold, Setpoint
from autopilot.observation import Observation
from taipan.scenarios import Scenario
from taipan.trajectory import Trajectory
from taipan_sitl import model as mdl
from taipan_sitl.model import TaipanModel, euler_angles
from taipan_sitl.simulation import Simulation
from taipan_sitl.vehicle import Vehicle

MODES = ("saturated", "paper")  # vehicle fin limits; paper mode = ideal fins (TaipanModel ideal_fins)
DEFAULT_RATE_HZ = 50.0          # DESIGN §1: control loop 50 Hz


@dataclass(frozen=True)
class Plant:
    """Everything a run needs from the vehicle, built once per (vehicle, scenario, mode)."""
    model: TaipanModel
    cruise_rpm: float   # the NOMINAL vehicle's: the autopilot does not know the perturbed plant
    cruise_speed: float


def make_plant(vehicle: Vehicle, scenario: Scenario, mode: str) -> Plant:
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; known: {MODES}")
    nominal = TaipanModel(vehicle, ideal_fins=True)
    model = TaipanModel(scenario.plant_vehicle(vehicle), ideal_fins=(mode == "paper"),
                        environment=scenario.environment)
    return Plant(model, nominal.cruise_rpm, nominal.u0)


def observe(model: TaipanModel, state: np.ndarray, time_usec: int = 0) -> Observation:
    """Ground truth as the autopilot would get it, with w over the ground (the model's heave through the
    water plus the body-z component of the current)."""
    phi, theta, psi = euler_angles(state)
    w_ground = model.velocity_over_ground(state)[2]
    return Observation(time_usec, state[mdl.POS_N], state[mdl.POS_E], state[mdl.POS_D], phi, theta, psi,
                       state[mdl.VEL_U], state[mdl.VEL_V], w_ground, state[mdl.RATE_P], state[mdl.RATE_Q],
                       state[mdl.RATE_R], tuple(state[mdl.QUAT].tolist()))


def run_one(plant: Plant, scenario: Scenario, controller: str, mode: str,
            rate_hz: float = DEFAULT_RATE_HZ, params: dict | None = None) -> Trajectory:
    """One closed-loop run of the scenario's depth step."""
    z0, z_ref = scenario.depth_step
    hold = DepthHold(make_controller(controller, rate_hz, **(params or {})), plant.cruise_rpm,
                     plant.cruise_speed)
    sim = Simulation(plant.model, rate_hz, state=plant.model.trim_state(depth=z0))
    rng = np.random.default_rng(scenario.seed)
    n = int(round(scenario.duration_s * rate_hz))
    rec = {k: np.empty(n) for k in ("z", "theta", "q", "w", "u", "delta_s_cmd", "delta_s", "sigma", "u_switch")}
    setpoint = Setpoint(depth=z_ref, heading=0.0)
    for k in range(n):
        state = sim.state
        obs = observe(plant.model, state, round(k * 1e6 / rate_hz))
        seen = obs
        if scenario.noise_std:  # measurement noise on (w, q, theta, z), the paper's x
            nw, nq, ntheta, nz = rng.normal(0.0, scenario.noise_std)
            seen = obs._replace(w=obs.w + nw, q=obs.q + nq, pitch=obs.pitch + ntheta, depth=obs.depth + nz)
        out = hold.step(seen, setpoint)
        rec["w"][k], rec["q"][k], rec["theta"][k], rec["z"][k] = obs.w, obs.q, obs.pitch, obs.depth
        rec["u"][k] = obs.u
        rec["delta_s"][k] = state[mdl.FIN_S]
        rec["delta_s_cmd"][k], rec["sigma"][k], rec["u_switch"][k] = out.delta_s, out.sigma, out.u
        sim.advance((out.delta_s, out.delta_r, out.rpm))
    meta = {"vehicle": plant.model.vehicle.name, "vehicle_sha256": plant.model.vehicle.sha256,
            "rate_hz": rate_hz, "physics_dt": sim.dt, "fin_max_deg": None if mode == "paper"
            else float(np.degrees(plant.model.fin_max_rad)), "params": hold.params}
    return Trajectory(controller=controller, mode=mode, scenario=scenario.name,
                      t=np.arange(n) / rate_hz, z_ref=np.full(n, z_ref), meta=meta, **rec)


def run_case(vehicle: Vehicle, scenario: Scenario, mode: str, controllers,
             rate_hz: float = DEFAULT_RATE_HZ) -> list[Trajectory]:
    """Every controller on one (scenario, mode): one plant, built once."""
    plant = make_plant(vehicle, scenario, mode)
    return [run_one(plant, scenario, c, mode, rate_hz) for c in controllers]


def run_in_process(vehicle: Vehicle, scenarios, controllers, modes=MODES, rate_hz: float = DEFAULT_RATE_HZ,
                   jobs: int = 1) -> list[Trajectory]:
    """Every controller in every mode on every scenario: the runner `taipan compare` uses by default.

    With jobs > 1 the (scenario, mode) cases run in worker processes; each case is deterministic and the
    results come back in the order asked, so the output does not depend on jobs."""
    cases = [(vehicle, s, m, tuple(controllers), rate_hz) for s in scenarios for m in modes]
    if jobs <= 1 or len(cases) == 1:
        results = [run_case(*c) for c in cases]
    else:
        with ProcessPoolExecutor(max_workers=min(jobs, len(cases))) as pool:
            results = list(pool.map(run_case, *zip(*cases)))
    return [tr for case in results for tr in case]
