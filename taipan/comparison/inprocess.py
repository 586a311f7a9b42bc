"""The in-process closed loop: TAIPAN's nonlinear model and the real autopilot at a fixed control rate.

No sockets and no processes: the simulator's core (`taipan_sitl.core.SitlCore`) and the autopilot's
(`autopilot.core.AutopilotCore`, configured as `taipan run` configures the process: its modes,
failsafes, setpoint checks and output clipping) closed in memory by `taipan.closed_loop.lockstep`, the
messages handed over as objects. The autopilot observes the simulator's truth (as the paper does) or,
when the scenario asks, its sensor estimator on the sensor suite's frames; the command acts a whole
number of periods late when the scenario has a delay (the simulator's one FIFO). A scenario's world is
its plant model's environment (taipan_sitl.dynamics.environment), inside the equations. This is the fast path
of `taipan compare`; the real-process path builds the same Trajectory from recorded messages.
"""
from __future__ import annotations

import functools
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from autopilot.laws import user_laws
from autopilot.estimation.sim_samples import sample_of
from autopilot.estimation.truth_estimator import GroundTruthEstimator
from autopilot.parameters.params import controller_params, depth_hold_params
from taipan.closed_loop import autopilot, lockstep
from taipan.comparison.scenarios import MODES, Scenario
from taipan.trajectory import ESTIMATION_SERIES, Trajectory
from taipan_sitl.dynamics import model as mdl
from taipan_sitl.batch.compiled_step import AUTO_MIN_PERIODS
from taipan_sitl.dynamics.model import TaipanModel
from taipan_sitl.core import SitlCore
from taipan_sitl.sensing.sensors import SensorSuite, load_sensors
from taipan_sitl.dynamics.sea import hull_clearance
from taipan_sitl.files.vehicle import Vehicle, cruise_rpm

DEFAULT_RATE_HZ = 50.0          # the autopilot's default control rate
FRAME_LOCAL_NED = 1             # the truth ODOMETRY's frame_id (a DVL's is BODY_FRD)


@dataclass(frozen=True)
class Plant:
    """Everything a run needs from the vehicle, built once per (vehicle, scenario, mode)."""
    model: TaipanModel
    cruise_rpm: float   # the NOMINAL vehicle's: the autopilot does not know the perturbed plant
    cruise_speed: float
    # The autopilot's parameters the NOMINAL vehicle flies (taipan.design.gains.designed_params: {} on
    # taipan2003, the table's defaults being the paper's gains), its fin and propeller scales with them
    # (`scales`).
    gains: dict = field(default_factory=dict)


def scales(vehicle: Vehicle) -> dict[str, float]:
    """The autopilot parameters that must agree with the vehicle (as taipan.launch.vehicle_setup.vehicle_params gives
    the process them): the fin and propeller scales of HIL_ACTUATOR_CONTROLS and the speed hold's trim."""
    p = vehicle.params
    return {"FIN_MAX_DEG": p["max_deg"], "RPM_MAX": p["rpm_max"], "RPM_CRUISE": cruise_rpm(p), "SPD_CRUISE": p["u0"]}


def make_plant(vehicle: Vehicle, scenario: Scenario, mode: str, gains: dict | None = None) -> Plant:
    """``gains``: the autopilot parameters to fly (a .parm file's); None: the vehicle's designed ones."""
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; known: {MODES}")
    nominal = TaipanModel(vehicle, ideal_fins=True)
    model = TaipanModel(scenario.plant_vehicle(vehicle), ideal_fins=(mode == "paper"),
                        environment=scenario.environment)
    if gains is None:
        from taipan.design.gains import designed_params

        gains = designed_params(vehicle)
    return Plant(model, nominal.cruise_rpm, nominal.u0, {**scales(vehicle), **gains})


def delay_periods(delay_ms: float, rate_hz: float) -> int:
    """The sensor-to-fin delay in whole control periods (the nearest; 20 ms at 50 Hz is one)."""
    return int(round(delay_ms * rate_hz / 1000.0))


def run_one(plant: Plant, scenario: Scenario, controller: str, mode: str,
            rate_hz: float = DEFAULT_RATE_HZ, params: dict | None = None,
            delay_ms: float | None = None, *, initial_state=None, noise=None, z_ref=None) -> Trajectory:
    """One closed-loop run of the scenario's depth step (``delay_ms``: the scenario's unless given);
    ``params``: autopilot parameters over the plant's (gains, DEPTH_MAX, ...), as `taipan run --param`.

    A campaign member (taipan.campaigns.campaign_sim) also gives its own start (``initial_state``, else the
    trim at the step's first depth), its measurement noise on (w, q, theta, z) per frame (``noise``, (n, 4),
    else the scenario's draws) and its setpoint per frame (``z_ref``, else the step's final depth; a
    change is a new setpoint sent to the autopilot before that frame).

    Per frame k: the truth (the simulator's truth ODOMETRY of frame k), the autopilot's answer (its
    command, the law's internals), the fin angle, and the simulator integrating one period on the
    command d periods old (the trim command before that)."""
    z0, z_final = scenario.depth_step
    model = plant.model
    n = int(round(scenario.duration_s * rate_hz))
    z_ref = np.full(n, z_final) if z_ref is None else np.asarray(z_ref, dtype=float)
    delay = delay_periods(scenario.delay_ms if delay_ms is None else delay_ms, rate_hz)
    suite = None if scenario.sensors is None else \
        SensorSuite(load_sensors(scenario.sensors), scenario.seed, model.environment.surface)
    sitl = SitlCore(model, rate_hz, initial_depth=z0, state=initial_state, sensors=suite,
                    dvl=suite is not None, delay_frames=delay)
    draw = None
    if noise is not None:
        noise = np.asarray(noise, dtype=float)
        draw = lambda t: noise[round(t * rate_hz / 1e6)].tolist()   # noqa: E731
    elif scenario.noise_std:
        rng = np.random.default_rng(scenario.seed)
        draw = lambda t: rng.normal(0.0, scenario.noise_std).tolist()   # noqa: E731
    values = {**plant.gains, **({"FIN_LIMIT": 0} if mode == "paper" else {}), **(params or {})}
    peer = autopilot(rate_hz, controller, values, float(z_ref[0]), estimator=scenario.estimator,
                     sensor_fit="default" if scenario.sensors not in (None, "perfect") else "exact",
                     start_depth=z0, noise=draw)
    core = peer.core
    rec: dict[str, Any] = {k: np.empty(n) for k in ("z", "theta", "q", "w", "u", "delta_s_cmd", "delta_s", "sigma",
                                                     "u_switch")}
    err = {k: np.empty(n) for k in ESTIMATION_SERIES} if scenario.estimator == "sensors" else None
    clearance = np.empty(n) if model.water is not None else None   # the hull top below the waves
    # The truth as the records have it, from the frame's ODOMETRY: the autopilot's own estimator when it
    # is the plain truth one, else one beside it.
    own = type(core.estimator) is GroundTruthEstimator
    truth = core.estimator if own else GroundTruthEstimator()
    k = 0
    for frame in lockstep(sitl, peer, frames=n):
        for msg in () if own else frame:
            if msg.get_type() == "ODOMETRY" and msg.frame_id == FRAME_LOCAL_NED:
                truth.update(sample_of(msg))
        obs, out, state = truth.observation, core.command, sitl.sim.state
        assert obs is not None      # every frame carries the truth's ODOMETRY
        rec["w"][k], rec["q"][k], rec["theta"][k], rec["z"][k] = obs.w, obs.q, obs.pitch, obs.depth
        rec["u"][k] = obs.u
        if clearance is not None and model.water is not None:    # (one with the other)
            clearance[k] = hull_clearance(state.tolist(), sitl.time_usec / 1e6, model.constants, model.water)
        rec["delta_s"][k] = state[mdl.FIN_S]
        rec["delta_s_cmd"][k], rec["sigma"][k], rec["u_switch"][k] = out.delta_s, out.sigma, out.u
        if err is not None:
            seen = core.estimator.observation
            assert seen is not None     # the core answered the frame from it
            err["z_est_error"][k], err["theta_est_error"][k] = seen.depth - obs.depth, seen.pitch - obs.pitch
            err["w_est_error"][k], err["q_est_error"][k] = seen.w - obs.w, seen.q - obs.q
        k += 1
        if k < n and z_ref[k] != z_ref[k - 1]:
            peer.set_depth(float(z_ref[k]))
    if k < n:
        raise RuntimeError(f"{controller}/{mode}/{scenario.name}: the loop stopped at frame {k} of {n} "
                           f"(autopilot said: {'; '.join(peer.texts[-3:]) or 'nothing'})")
    table = core.params.values()
    meta = {"vehicle": model.vehicle.name, "vehicle_sha256": model.vehicle.sha256,
            "rate_hz": rate_hz, "physics_dt": sitl.sim.dt, "fin_max_deg": None if mode == "paper"
            else float(np.degrees(model.fin_max_rad)),
            "params": {**controller_params(controller, table), **{p.name: table[p.name] for p in depth_hold_params()}},
            "estimator": scenario.estimator, "sensors": scenario.sensors, "seed": scenario.seed,
            "delay_periods": delay, "delay_ms": delay * 1000.0 / rate_hz, "autopilot_texts": peer.texts}
    if clearance is not None:
        meta["surface_clearance_m"] = surface_clearance(rec["z"], z_final, clearance)
    return Trajectory(controller=controller, mode=mode, scenario=scenario.name,
                      t=np.arange(n) / rate_hz, z_ref=z_ref, meta=meta, estimation_error=err, **rec)


def surface_clearance(z, z_final: float, clearance) -> float | None:
    """The least depth of the hull top below the local surface after the dive (from the first frame
    within 0.1 m of the final depth); None if it never got there."""
    there = np.flatnonzero(np.abs(z - z_final) <= 0.1)
    return float(np.min(clearance[there[0]:])) if there.size else None


def run_case(vehicle: Vehicle, scenario: Scenario, mode: str, controllers,
             rate_hz: float = DEFAULT_RATE_HZ, progress=None, gains: dict | None = None,
             compiled: bool = False) -> list[Trajectory]:
    """Every controller on one (scenario, mode): one plant, built once; ``progress.advance()`` after each.
    ``gains`` as make_plant's. ``compiled``: the plant steps through the compiled step once loaded, if the
    cache holds it (the same bits: taipan_sitl.batch.compiled_step)."""
    plant = make_plant(vehicle, scenario, mode, gains)
    if compiled:
        plant.model.use_compiled(compile_missing=False)
    runs = []
    for c in controllers:
        runs.append(run_one(plant, scenario, c, mode, rate_hz))
        if progress is not None:
            progress.advance(detail=f"{c}/{mode}/{scenario.name}")
    return runs


def _advance(progress, n: int, detail: str, _future) -> None:
    progress.advance(n, detail=detail)


def load_laws(sources) -> None:
    """A worker's initializer: the user's laws the parent loaded (autopilot.laws.user_laws)."""
    for source in sources:
        user_laws.load(source)


def run_in_process(vehicle: Vehicle, scenarios, controllers=None, modes=None,
                   rate_hz: float = DEFAULT_RATE_HZ, jobs: int = 1, progress=None,
                   gains: dict | None = None) -> list[Trajectory]:
    """Every controller in every mode on every scenario (None: each scenario's own): the runner
    `taipan compare` uses by default. ``progress`` (a `taipan.progress.Progress`) advances by one per run.

    With jobs > 1 the (scenario, mode) cases run in worker processes (``progress`` advancing by a case's
    runs when it is back); each case is deterministic and the results come back in the order asked, so
    the output does not depend on jobs."""
    cases = [(vehicle, s, m, tuple(s.controllers if controllers is None else controllers), rate_hz)
             for s in scenarios for m in (s.modes if modes is None else modes)]
    # The physics is the biggest cost of a period here (the SITL's frame and step, more than the autopilot's
    # core): compiled when this process runs enough periods to pay its load back (AUTO_MIN_PERIODS).
    periods = sum(s.duration_s * r * len(names) for _, s, _, names, r in cases) / max(1, min(jobs, len(cases)))
    compiled = periods >= AUTO_MIN_PERIODS
    if jobs <= 1 or len(cases) == 1:
        results = [run_case(*c, progress=progress, gains=gains, compiled=compiled) for c in cases]
    else:
        laws = tuple(user_laws.source(n) for n in user_laws.user_names())
        # The user's laws loaded in each worker too, whatever the start method (a fork has them already).
        with ProcessPoolExecutor(max_workers=min(jobs, len(cases)), initializer=load_laws, initargs=(laws,)) as pool:
            futures = [pool.submit(run_case, *c, gains=gains, compiled=compiled) for c in cases]
            if progress is not None:
                for future, (_, s, m, names, _) in zip(futures, cases):
                    n, d = len(names), f"{m}/{s.name}"
                    future.add_done_callback(functools.partial(_advance, progress, n, d))
            results = [future.result() for future in futures]
    return [tr for case in results for tr in case]
