"""Physics benchmark: RK4 steps per second for one vehicle, and vehicle-steps per second when the same
model steps N vehicles at once (state (N, N_STATES)).

    python benchmarks/bench_physics.py [--vehicles 1000] [--repeats 7]

Targets (issue 2): one vehicle <= 50 us per RK4 step; >= 1e6 vehicle-steps/s at N = 1000.
Each figure is the median over repeats of a timed block (the machine is shared: the median resists
another process stealing a core for a moment)."""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from taipan_sitl.model import CMD_STERN, TaipanModel, quaternion_from_euler, QUAT, VEL_W
from taipan_sitl.simulation import DEFAULT_PHYSICS_DT, Simulation


def median_seconds(block, repeats: int) -> float:
    block()                                      # warm up (first-call allocations, caches)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        block()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--vehicles", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    model, dt = TaipanModel(), DEFAULT_PHYSICS_DT
    state = model.trim_state()
    state[QUAT] = quaternion_from_euler(0.02, 0.05, 0.3)      # off trim, so every term is exercised
    state[VEL_W] = 0.05
    command = model.trim_command()
    command[CMD_STERN] = 0.1

    def per_step(s0, c, steps: int) -> float:
        def run():
            s = s0
            for _ in range(steps):
                s = model.rk4_step(s, c, dt)
        return median_seconds(run, args.repeats) / steps

    t_single = per_step(state, command, 2000)

    sim = Simulation(model, 50.0)
    periods = 500

    def control_periods():
        for _ in range(periods):
            sim.advance(command)
    t_period = median_seconds(control_periods, args.repeats) / periods

    n = args.vehicles
    rng = np.random.default_rng(0)
    states = np.tile(state, (n, 1))
    states[:, VEL_W] += rng.normal(0.0, 0.05, n)
    t_batch = per_step(states, np.tile(command, (n, 1)), 20)

    print(f"physics step dt = {dt * 1e3:g} ms, vehicle {model.vehicle.name}, median of {args.repeats}")
    print(f"one vehicle:   {t_single * 1e6:8.1f} us per RK4 step   ({1 / t_single:,.0f} steps/s; "
          f"target <= 50 us: {'met' if t_single <= 50e-6 else 'MISSED'})")
    print(f"               {t_period * 1e6:8.1f} us per 50 Hz control period ({sim.substeps} substeps, "
          f"Simulation.advance)")
    print(f"N = {n:5d}:    {t_batch * 1e6:8.1f} us per RK4 step   ({n / t_batch:,.0f} vehicle-steps/s; "
          f"target >= 1e6 at N = 1000: {'met' if n / t_batch >= 1e6 else 'MISSED'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
