"""`taipan compare --via-sitl`: the comparison's cases run through the real processes, as `Trajectory`
records in the in-process runner's order (taipan.run_logs reads each run back from its logs)."""
from __future__ import annotations

import sys
from concurrent.futures import ThreadPoolExecutor

from taipan.processes import LaunchError
from taipan.runs import RunConfig, run_sitl
from taipan.trajectory import SERIES, Trajectory


def run_via_sitl(vehicle, scenarios, controllers, modes=("saturated", "paper"), rate_hz: float = 50.0,
                 jobs: int = 1, log_dir: str = "logs") -> list[Trajectory]:
    """`taipan compare --via-sitl`: every (scenario, mode, controller) as a lockstep `taipan run`.

    Returns the records in `taipan.inprocess.run_in_process`'s order, so the report and figures are the
    same code and the same layout. Only scenarios the processes can reproduce are accepted: the SITL has
    no disturbance input and the autopilot observes the exact state, so a current, a pitch moment,
    sensor noise or a perturbed plant stay in process (`LaunchError` naming the scenario).
    """
    for s in scenarios:
        if s.vertical_current or s.pitch_moment or s.noise_std or s.derivative_scale != 1.0:
            raise LaunchError(f"scenario {s.name!r} needs in-process disturbances; --via-sitl runs only "
                              "undisturbed scenarios such as 'paper'")
        if s.depth_step[0] != 0.0:
            raise LaunchError(f"scenario {s.name!r} starts at {s.depth_step[0]} m; the SITL starts at 0 m")
    cases = [RunConfig(controller=c, depth_m=s.depth_step[1], duration_s=s.duration_s, rate_hz=rate_hz,
                       vehicle=str(vehicle.path), log_dir=log_dir, paper=(m == "paper"), scenario=s.name,
                       world="ideal", echo_stderr=False)
             for s in scenarios for m in modes for c in controllers]

    def one(cfg):
        result = run_sitl(cfg)
        print(f"via SITL: {cfg.controller}/{'paper' if cfg.paper else 'saturated'}/{cfg.scenario}: "
              f"{result.sim_time_s:g} s simulated in {result.wall_time_s:.1f} s", file=sys.stderr, flush=True)
        return without_final_frame(result.trajectory)

    # Each run is two processes in lockstep, mostly waiting on each other: a few at once use the cores.
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        return list(pool.map(one, cases))


def without_final_frame(tr: Trajectory) -> Trajectory:
    """The record without its frame at t = duration, which the SITL sends (the autopilot sees the final
    state) but the in-process loop does not: both then have rows t = k / rate for k < duration x rate."""
    series = {name: getattr(tr, name)[:-1] for name in SERIES}
    return Trajectory(controller=tr.controller, mode=tr.mode, scenario=tr.scenario, source=tr.source,
                      meta=tr.meta, **series)
