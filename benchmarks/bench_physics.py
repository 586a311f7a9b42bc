"""Physics benchmark: RK4 steps per second for one vehicle, and vehicle-steps per second when the same
model steps N vehicles at once (state (N, N_STATES)); and what the batch path's first call costs.

    python benchmarks/bench_physics.py [--vehicles 1000] [--repeats 7] [--skip-first-call] [--cpu-time]

Targets: one vehicle <= 50 us per RK4 step; >= 1e6 vehicle-steps/s at N = 1000. The per-run-parameters
case steps N vehicles that differ (BatchStepper, rows of 50 distinct perturbed vehicles and environments,
split once into PerRunParams as a campaign chunk does), at N and 10 N, and times param_vector (a campaign
converts every draw with it). The one-vehicle figures are given for the Python path and, once loaded, for
the compiled one (TaipanModel.use_compiled: what the SITL steps with).
Each figure is the median over repeats of a timed block (the machine is shared: the median resists
another process stealing a core for a moment); --cpu-time times the blocks in this process's CPU time
(time.process_time) instead of the wall clock, which on a loaded machine counts the other processes too.
The batch path is the one-vehicle step compiled by numba
on first use; its first-call cost is measured in fresh processes with an empty and then a filled numba
cache (NUMBA_CACHE_DIR in a temporary directory, so the repository's cache is not touched)."""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from taipan_sitl.batch.batch_params import BatchStepper, PerRunParams, param_vector
from taipan_sitl.dynamics.environment import Environment
from taipan_sitl.dynamics.model import CMD_STERN, TaipanModel, quaternion_from_euler, QUAT, VEL_W
from taipan_sitl.dynamics.simulation import DEFAULT_PHYSICS_DT, Simulation
from taipan_sitl.files.vehicle import scale_hydrodynamics


CLOCK = [time.perf_counter]          # time.process_time with --cpu-time


def median_seconds(block, repeats: int) -> float:
    block()                                      # warm up (first-call allocations, caches)
    clock = CLOCK[0]
    times = []
    for _ in range(repeats):
        start = clock()
        block()
        times.append(clock() - start)
    return statistics.median(times)


FIRST_BATCH_CALL = """
import time
t0 = time.perf_counter()
import numba, numba.extending
t1 = time.perf_counter()
import numpy as np
from taipan_sitl.dynamics.model import TaipanModel
m = TaipanModel()
states = np.tile(m.trim_state(), (4, 1))
t2 = time.perf_counter()
m.rk4_step(states, m.trim_command(), 0.01)
print(t1 - t0, time.perf_counter() - t2)
"""


def first_batch_call(cache_dir: str) -> tuple[float, float]:
    """(numba's import, the first batch rk4_step after it) in seconds, in a fresh process."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    done = subprocess.run([sys.executable, "-c", FIRST_BATCH_CALL], env=env, capture_output=True,
                          text=True, check=True)
    numba_import, first_call = done.stdout.split()
    return float(numba_import), float(first_call)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--vehicles", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--skip-first-call", action="store_true",
                        help="do not measure the batch path's first call (compile, cache load)")
    parser.add_argument("--cpu-time", action="store_true",
                        help="time the blocks in CPU time (time.process_time), not the wall clock")
    args = parser.parse_args(argv)
    CLOCK[0] = time.process_time if args.cpu_time else time.perf_counter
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

    sim = Simulation(model, 50.0)
    periods = 500

    def control_periods():
        for _ in range(periods):
            sim.advance(command)
    t_single = per_step(state, command, 2000)
    t_period = median_seconds(control_periods, args.repeats) / periods
    model.use_compiled(wait=True)
    t_single_c = per_step(state, command, 2000)
    t_period_c = median_seconds(control_periods, args.repeats) / periods
    model.compiled = None           # the batch figures below do not depend on it

    n = args.vehicles
    rng = np.random.default_rng(0)
    states = np.tile(state, (n, 1))
    states[:, VEL_W] += rng.normal(0.0, 0.05, n)
    t_batch = per_step(states, np.tile(command, (n, 1)), 200)

    draws = [(scale_hydrodynamics(model.vehicle, 0.7 + 0.6 * i / 49),
              Environment(buoyancy_trim=0.001 * (i - 25), current_ned=(0.01 * i, 0.0, 0.0),
                          external_moment_body=(0.0, 0.01 * i, 0.0))) for i in range(50)]
    t_param = median_seconds(lambda: [param_vector(v, e) for v, e in draws], args.repeats) / len(draws)
    rows = np.stack([param_vector(v, e) for v, e in draws])
    stepper = BatchStepper()
    t_runs = {}
    for size in (n, 10 * n):
        params = PerRunParams(rows[np.arange(size) % len(rows)])
        per_run_states = np.tile(state, (size, 1))
        per_run_states[:, VEL_W] += rng.normal(0.0, 0.05, size)
        commands = np.tile(command, (size, 1))

        def run_batch(s0=per_run_states, c=commands, p=params, steps=max(20, 200000 // size)):
            s = s0
            for _ in range(steps):
                s = stepper.step(s, c, p, dt)
        t_runs[size] = median_seconds(run_batch, args.repeats) / max(20, 200000 // size)

    print(f"physics step dt = {dt * 1e3:g} ms, vehicle {model.vehicle.name}, median of {args.repeats}"
          f"{' (CPU time)' if args.cpu_time else ''}")
    print(f"one vehicle:   {t_single * 1e6:8.1f} us per RK4 step   ({1 / t_single:,.0f} steps/s; "
          f"target <= 50 us: {'met' if t_single <= 50e-6 else 'MISSED'})")
    print(f"               {t_period * 1e6:8.1f} us per 50 Hz control period ({sim.substeps} substeps, "
          f"Simulation.advance)")
    print(f"compiled:      {t_single_c * 1e6:8.1f} us per RK4 step, {t_period_c * 1e6:.1f} us per control period "
          f"(use_compiled)")
    print(f"N = {n:5d}:    {t_batch * 1e6:8.1f} us per RK4 step   ({n / t_batch:,.0f} vehicle-steps/s; "
          f"target >= 1e6 at N = 1000: {'met' if n / t_batch >= 1e6 else 'MISSED'}; numba)")
    for size, t in t_runs.items():
        print(f"N = {size:5d}, per-run params: {t * 1e6:8.1f} us per RK4 step   ({size / t:,.0f} "
              f"vehicle-steps/s; BatchStepper, 50 distinct vehicles)")
    print(f"param_vector: {t_param * 1e6:.0f} us per vehicle and environment")
    if not args.skip_first_call:
        with tempfile.TemporaryDirectory() as cache_dir:
            numba_import, cold = first_batch_call(cache_dir)
            _, warm = first_batch_call(cache_dir)
        print(f"first batch call in a fresh process: {cold:.2f} s compiling (empty cache), "
              f"{warm:.2f} s from the cache; numba's import before it {numba_import:.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
