"""Campaign benchmark: vehicle-steps per second of the batched closed loop (the laws batched, the vehicles
through the batch step), and the wall time of a campaign of RUNS members x 4 controllers x 60 s.

    python benchmarks/bench_campaign.py [--members 1000] [--runs 10000] [--fraction 1.0] [--workers 2]

Part 1 runs one chunk of --members members of campaigns/robustness.toml (every input uncertain) under
one controller for 10 s and counts member control steps and vehicle RK4 steps per wall second (median of
3). Part 2 runs campaigns/robustness.toml's inputs on the paper's four laws with R = fraction x RUNS members
(`taipan campaign`'s chunking and workers) and reports the wall time, extrapolated to RUNS when the fraction is < 1 (the
time is linear in the members: each chunk is independent). The machine is shared: say how loaded it was.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from taipan.campaigns.campaign import execute  # noqa: E402
from taipan.campaigns.campaign_draw import draw  # noqa: E402
from taipan.campaigns.campaign_file import load_campaign  # noqa: E402
from taipan.campaigns.campaign_sim import chunk_inputs, simulate  # noqa: E402


def loop_rate(campaign, members: int, repeats: int = 3) -> tuple[float, float, float]:
    """(member control steps / s, vehicle RK4 steps / s by the wall clock and by CPU time) of `simulate` over
    one chunk, median of repeats."""
    campaign = dataclasses.replace(campaign, duration_s=10.0, controllers={"supertwisting": {}})
    chunk = chunk_inputs(campaign, [draw(campaign, i) for i in range(members)])
    plants = chunk[0]
    args = (campaign, "supertwisting", *chunk, campaign.setpoint_series())
    simulate(*args)    # warm up: numba compiles (or loads its cache) here
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        simulate(*args)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    wall, cpu = statistics.median(times), statistics.median(cpu)
    control_steps = members * campaign.steps
    return control_steps / wall, control_steps * plants.substeps / wall, control_steps * plants.substeps / cpu


def _cpu() -> float:
    """CPU seconds of this process and of its reaped children (the worker processes)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--members", type=int, default=1000, help="members in the loop-rate chunk (part 1)")
    p.add_argument("--runs", type=int, default=10_000, help="members per controller of the campaign (part 2)")
    p.add_argument("--fraction", type=float, default=1.0, help="run this fraction of --runs and extrapolate")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--skip-loop", action="store_true", help="part 2 only")
    args = p.parse_args()
    campaign = load_campaign("robustness")
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the start")
    if not args.skip_loop:
        control, vehicle, per_cpu = loop_rate(campaign, args.members)
        print(f"part 1: {args.members} members, laws batched: {control:.3g} member control steps/s, "
              f"{vehicle:.3g} vehicle-steps/s ({per_cpu:.3g} per CPU second)")
    runs = max(1, int(round(args.runs * args.fraction)))
    paper_four = {c: campaign.controllers[c] for c in ("pd", "smc", "twisting", "supertwisting")}
    campaign = dataclasses.replace(campaign, runs=runs, controllers=paper_four)
    t0, c0 = time.perf_counter(), _cpu()
    execute(campaign, args.workers)
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    scale = args.runs / runs
    print(f"part 2: {runs} members x {len(campaign.controllers)} controllers x {campaign.duration_s:g} s on "
          f"{args.workers} workers: {wall:.1f} s wall, {cpu:.1f} s CPU (all processes)"
          + (f"; extrapolated to {args.runs} members: {wall * scale:.0f} s wall ({wall * scale / 60:.1f} min)"
             if runs != args.runs else ""))
    # On a loaded machine the wall time measures the other jobs too; the CPU time over the cores is what
    # the campaign itself needs of an otherwise idle machine (an estimate: it ignores contention costs).
    print(f"        CPU over {args.workers} cores: {cpu * scale / args.workers:.0f} s "
          f"({cpu * scale / args.workers / 60:.1f} min) for {args.runs} members")
    print(f"machine: load average {os.getloadavg()[0]:.1f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
