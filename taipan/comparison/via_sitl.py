"""`taipan compare --via-sitl`: the comparison's cases run through the real processes, as `Trajectory`
records in the in-process runner's order (taipan.launch.run_logs reads each run back from its logs).

A scenario (taipan.comparison.scenarios) maps onto a RunConfig field for field: its world is taipan-sitl's
`realistic` when it has sensors, `ideal` (the paper's: W = B, perfect sensors, no DVL, no delay)
otherwise, and everything the scenario sets is passed explicitly on top of that world (environment,
hydrodynamic scale, sensor file, seed, delay, estimator), so the world's defaults never decide a number.
"""
from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from taipan.launch.processes import LaunchError
from taipan.launch.run_logs import estimation_series
from taipan.launch.runs import RunConfig, run_sitl
from taipan.trajectory import ESTIMATION_SERIES, SERIES, Trajectory
from taipan_sitl.dynamics.environment import Environment
from taipan_sitl.files.world import environment_mapping


def run_config(vehicle, scenario, controller: str, mode: str, rate_hz: float = 50.0, log_dir: str = "logs",
               params: dict | None = None, param_file: str | None = None, compiled: str = "auto") -> RunConfig:
    """The RunConfig of one (scenario, controller, mode); `LaunchError` for what the processes cannot do.
    ``param_file``: the autopilot's gains (None: the vehicle's, taipan.launch.vehicle_setup.designed_param_file)."""
    if scenario.noise_std:
        raise LaunchError(f"scenario {scenario.name!r} adds noise to the observed state itself, which only "
                          "the in-process loop can; through the processes noise comes from the sensors "
                          "(scenario 'realistic')")
    if scenario.depth_step[0] != 0.0:
        raise LaunchError(f"scenario {scenario.name!r} starts at {scenario.depth_step[0]} m; the SITL starts at 0 m")
    world = "realistic" if scenario.sensors else "ideal"
    environment = None if world == "ideal" and scenario.environment == Environment() \
        else environment_mapping(scenario.environment)   # the moving water's keys only when on
    return RunConfig(controller=controller, depth_m=scenario.depth_step[1], duration_s=scenario.duration_s,
                     rate_hz=rate_hz, vehicle=str(vehicle.path), log_dir=log_dir, paper=(mode == "paper"),
                     params=dict(params or {}), scenario=scenario.name, echo_stderr=False, world=world,
                     sensors=scenario.sensors, seed=scenario.seed, delay_ms=scenario.delay_ms,
                     environment=environment, hydro_scale=scenario.hydro_scale, estimator=scenario.estimator,
                     param_file=param_file, compiled=compiled)


def run_via_config(cfg: RunConfig, progress=None) -> Trajectory:
    """One lockstep run; its record with the estimation error when the autopilot ran on its sensors.
    ``progress`` (a `taipan.progress.Progress`) advances by one when the run is done."""
    result = run_sitl(cfg)
    if progress is not None:
        progress.advance(detail=f"{cfg.controller}/{'paper' if cfg.paper else 'saturated'}/{cfg.scenario} "
                         f"{result.sim_time_s:g} s in {result.wall_time_s:.1f} s")
    assert result.trajectory is not None    # run_sitl returned: the run has its trajectory
    tr = without_final_frame(result.trajectory)
    if cfg.estimator == "sensors":
        tr = dataclasses.replace(tr, estimation_error=estimation_rows(result.logs["autopilot"], tr))
    return tr


def run_via_sitl(vehicle, scenarios, controllers=None, modes=None, rate_hz: float = 50.0,
                 jobs: int = 1, log_dir: str = "logs", progress=None,
                 param_file: str | None = None, compiled: str = "auto") -> list[Trajectory]:
    """`taipan compare --via-sitl`: every (scenario, mode, controller) as a lockstep `taipan run`
    (None: each scenario's own controllers and modes); ``progress`` advances by one per run.

    Returns the records in `taipan.comparison.inprocess.run_in_process`'s order, so the report and figures are
    the same code and the same layout. Every configuration is built (and refused, naming the scenario)
    before any process starts."""
    cases = [run_config(vehicle, s, c, m, rate_hz, log_dir, param_file=param_file, compiled=compiled)
             for s in scenarios for m in (s.modes if modes is None else modes)
             for c in (s.controllers if controllers is None else controllers)]
    # Each run is two processes in lockstep, mostly waiting on each other: a few at once use the cores.
    # Then the scheduler places them; pinning each pair to the same two CPUs would crowd them there.
    if jobs > 1:
        cases = [dataclasses.replace(cfg, place_pair=False) for cfg in cases]
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        return list(pool.map(lambda cfg: run_via_config(cfg, progress), cases))


def estimation_rows(autopilot_log, tr: Trajectory) -> dict:
    """Estimate minus truth at each row of ``tr`` (the autopilot's own estimate, replayed from its log by
    `taipan.launch.run_logs.estimation_series`); a row whose frame gave no estimate is NaN."""
    _, errors, _ = estimation_series(autopilot_log)
    rows = np.array([errors.get(int(round(t * 1e6)), (np.nan,) * 4) for t in tr.t], dtype=float)
    return {name: rows[:, i] for i, name in enumerate(ESTIMATION_SERIES)}


def without_final_frame(tr: Trajectory) -> Trajectory:
    """The record without its frame at t = duration, which the SITL sends (the autopilot sees the final
    state) but the in-process loop does not: both then have rows t = k / rate for k < duration x rate."""
    series = {name: getattr(tr, name)[:-1] for name in SERIES}
    err = None if tr.estimation_error is None else {k: v[:-1] for k, v in tr.estimation_error.items()}
    return Trajectory(controller=tr.controller, mode=tr.mode, scenario=tr.scenario, source=tr.source,
                      meta=tr.meta, estimation_error=err, **series)
