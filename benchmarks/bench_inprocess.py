"""In-process closed loop: what one 50 Hz control period costs `taipan compare`'s loop (taipan.closed_loop
through taipan.comparison.inprocess.run_one: the simulator's core, its frame's messages, and the real
`AutopilotCore` with its estimator, modes and failsafes), against the bare loop the issue's "before" was
(the plant's `Simulation` and `DepthHold` alone, the state read straight into an Observation: no frame, no
messages, no core).

    python benchmarks/bench_inprocess.py [--repeats 5] [--duration 60] [--profile]

Cases: the paper scenario (the truth estimator, smc) and the realistic one (the sensors, SensorEstimator,
20 ms of delay, smc_i), each with the plant's Python step and its compiled one (TaipanModel.use_compiled,
waited for: the cache is filled first, so no case pays a compilation). Each figure is the median over
repeats of one run's CPU time (time.process_time: the machine is shared) per period, after a warm-up run;
the ratio is the full loop's median over the bare loop's, measured in the same invocation, case by case in
turn. Target (issue 26): the full loop at <= 0.55x the bare loop's 101-114 us (the issue's machine), i.e. a
ratio <= ~0.55 on the same machine. --profile prints cProfile's 20 costliest functions (own time) of one
compiled run of each scenario.
"""
from __future__ import annotations

import argparse
import cProfile
import dataclasses
import functools
import io
import pstats
import statistics
import time

from autopilot.estimation.observation import Observation
from autopilot.laws.controllers import make_controller
from autopilot.laws.depth_hold import DepthHold, Setpoint
from taipan.comparison.inprocess import DEFAULT_RATE_HZ, make_plant, run_one
from taipan.comparison.scenarios import get_scenario
from taipan_sitl.dynamics import model as mdl
from taipan_sitl.dynamics.simulation import Simulation
from taipan_sitl.files.vehicle import load_vehicle

CASES = (("paper", "smc"), ("realistic", "smc_i"))


def bare_loop(plant, scenario, controller: str, periods: int) -> None:
    """The plant and the depth law alone: the truth read off the state, no frame, no messages, no core."""
    model = plant.model
    z0, z_final = scenario.depth_step
    sim = Simulation(model, DEFAULT_RATE_HZ, state=model.trim_state(depth=z0))
    hold = DepthHold(make_controller(controller, DEFAULT_RATE_HZ), plant.cruise_rpm, plant.cruise_speed)
    setpoint = Setpoint(depth=z_final, heading=0.0)
    for k in range(periods):
        s = sim.state.tolist()
        roll, pitch, yaw = mdl.euler_angles(sim.state)
        obs = Observation(k * 20000, s[mdl.POS_N], s[mdl.POS_E], s[mdl.POS_D], roll, pitch, yaw,
                          s[mdl.VEL_U], s[mdl.VEL_V], s[mdl.VEL_W], s[mdl.RATE_P], s[mdl.RATE_Q], s[mdl.RATE_R],
                          tuple(s[mdl.QUAT]))
        out = hold.step(obs, setpoint)
        sim.advance((out.delta_s, out.delta_r, out.rpm))


def cpu_us_per_period(run, periods: int, repeats: int) -> float:
    run()                                           # warm-up: imports, first-call allocations
    samples = []
    for _ in range(repeats):
        start = time.process_time()
        run()
        samples.append((time.process_time() - start) / periods * 1e6)
    return statistics.median(samples)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run")
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args(argv)
    vehicle = load_vehicle("taipan2003")
    periods = int(round(args.duration * DEFAULT_RATE_HZ))
    print(f"in-process closed loop, taipan2003, {args.duration:g} s ({periods} periods) a run, "
          f"median of {args.repeats} runs, CPU time per period")
    for name, controller in CASES:
        scenario = dataclasses.replace(get_scenario(name), duration_s=args.duration)
        for compiled in (False, True):
            plant = make_plant(vehicle, scenario, "saturated")
            if compiled:
                plant.model.use_compiled(wait=True, compile_here=True)
            full = cpu_us_per_period(functools.partial(run_one, plant, scenario, controller, "saturated"),
                                     periods, args.repeats)
            bare = cpu_us_per_period(functools.partial(bare_loop, plant, scenario, controller, periods),
                                     periods, args.repeats)
            print(f"  {name:9s} {controller:6s} {'compiled' if compiled else 'python':8s}: full loop {full:6.1f} us, "
                  f"bare loop {bare:6.1f} us, ratio {full / bare:.2f}")
            if args.profile and compiled:
                profiler = cProfile.Profile()
                profiler.enable()
                run_one(plant, scenario, controller, "saturated")
                profiler.disable()
                text = io.StringIO()
                pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(20)
                print("\n".join(line for line in text.getvalue().splitlines()[4:] if line.strip()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
