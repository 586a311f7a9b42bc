"""Lockstep `taipan run` against the bare exchange it is built on, and where its CPU goes.

    python benchmarks/bench_lockstep.py [--duration 600] [--rates 50,200] [--repeats 3]
                                        [--exchange-steps 10000] [--controller smc] [--json]
                                        [--world realistic] [--compiled auto[,off,on]]

Each repeat runs, at each rate, half of the bare two-process pymavlink exchange's steps
(benchmarks/bench_exchange.py: the sim link's messages, nothing else), the full stack of
`taipan run --duration D --rate R` (`taipan.launch.runs.run_sitl`: the SITL, the autopilot, their recording
writers and this process as the launcher and ground station, recording on), then the exchange's other
half: the exchange is measured around the run, in the same minute, so a change of machine load hits
both alike. Reported per rate, medians of the repeats: wall microseconds per
simulated step of each, the run's rate over the exchange's (the target is a ratio, since both scale
with the machine), the run's real-time factor, and the CPU microseconds per simulated step of every
process of the run.

The run is timed from the first call of run_sitl's `on_tick` (the autopilot is armed: the simulation is
running) to the exit of both processes (run_sitl's wall_time_s, before it reads the logs back), which
they do once their recording writers have written the last frame and closed the logs ("to the logs closed": the figure the ratio and
the real-time factor use, so a writer that falls behind is counted), and, for the CPU shares, to the last
`on_tick` before the SITL exits ("while it ran"). The launcher calls `on_tick` every 50 ms, which is why
D should be long (a 600 s run at 50 Hz is 30000 steps, about 10 s of wall time). CPU per process is utime + stime from /proc/<pid>/stat (the launcher's own, the SITL's,
the autopilot's and each one's writer child from /proc/<pid>/task/<pid>/children), sampled at each
`on_tick`: the difference between the first and the last sample, so the start-up and the closing
flush of the logs are not counted, divided by the steps run between them; and the whole run's CPU
(getrusage of the children: both processes and their writers, start-up and closing included, and a compiling
child if any) over its steps. `--compiled off,on`: each repeat runs the SITL with each setting in turn
(taipan-sitl --compiled), each with its own exchange around it, so the two are compared in the same minutes.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_exchange import exchange  # noqa: E402
from bench_realtime import answer_latency  # noqa: E402

from taipan.launch.runs import RunConfig, run_sitl  # noqa: E402

CLOCK_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")
# Run rate / bare exchange rate at 50 Hz (issue 26's targets): the realistic world, whose frame of delay lets
# the SITL compute the next frame while the autopilot works, and the ideal one, where the two take turns.
TARGET_RATIO_50HZ = {"realistic": 0.6, "ideal": 0.5}
TARGET_REALTIME_50HZ = 70.0


def cpu_s(pid: int | str) -> float | None:
    """utime + stime of one process (all its threads), seconds; None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rpartition(")")[2].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) * CLOCK_TICK_S   # fields 14 and 15 of proc(5)


def children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(c) for c in f.read().split()]
    except OSError:
        return []


class Sampler:
    """run_sitl's on_tick: the CPU of every process of the run, at each call."""

    def __init__(self):
        self.first: tuple[float, dict] | None = None
        self.last: tuple[float, dict] | None = None
        self.first_sim_s: float | None = None   # the simulation time the launcher had heard at the first

    def __call__(self, gcs, procs) -> None:
        now = time.monotonic()
        sample = {"launcher": cpu_s("self")}
        for name, proc in (("sitl", procs.sitl), ("autopilot", procs.autopilot)):
            sample[name] = cpu_s(proc.pid)
            for i, child in enumerate(children(proc.pid)):
                sample[f"{name}_writer" + (f"{i}" if i else "")] = cpu_s(child)
        if any(v is None for v in sample.values()) or (self.first and sample.keys() != self.first[1].keys()):
            return   # a process is closing (the SITL's writer first): the previous sample is the last whole one
        if self.first is None:
            self.first = (now, sample)
            self.first_sim_s = gcs.telemetry.vehicle_time_s
        self.last = (now, sample)


def children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_once(cfg: RunConfig) -> dict:
    sampler = Sampler()
    called = time.monotonic()
    cpu_before = children_cpu_s()
    said: list[str] = []
    result = run_sitl(dataclasses.replace(cfg, echo_stderr=said.append), on_tick=sampler)
    total_cpu_s = children_cpu_s() - cpu_before
    closed = called + result.wall_time_s   # run_sitl's clock, from its start to both processes' exit
    (t0, first), (t1, last) = sampler.first, sampler.last
    steps = round(cfg.duration_s * cfg.rate_hz) + 1
    # Steps between the samples, from the pace of the whole phase (the last sample is < 50 ms from the end).
    wall_per_step = (t1 - t0) / steps
    cpu = {name: (last[name] - first[name]) / (t1 - t0) * wall_per_step * 1e6 for name in first}
    # Until the logs are closed: the processes exit once their writers have written the last frame, so a
    # writer that fell behind during the run is counted here, not hidden.
    steps_after_first = (cfg.duration_s - (sampler.first_sim_s or 0.0)) * cfg.rate_hz + 1
    return {"us_per_step": wall_per_step * 1e6, "closed_us_per_step": (closed - t0) / steps_after_first * 1e6,
            "cpu_us_per_step": cpu, "sim_time_s": result.sim_time_s, "whole_wall_s": result.wall_time_s,
            "whole_cpu_us_per_step": total_cpu_s / steps * 1e6,
            # The autopilot's share of a step: its HIL_SENSOR's receipt to its answer's sending.
            "answer_ms": answer_latency(result.logs["autopilot"], lockstep=True).get("median_ms"),
            "compiled": next((line.split(": ", 1)[1] for line in said if "compiled step" in line), "")}


def spread(values) -> str:
    return f"{min(values):.0f}-{max(values):.0f}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=600.0, help="simulated seconds of each run")
    parser.add_argument("--rates", default="50,200", help="comma-separated simulation rates (Hz)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--exchange-steps", type=int, default=10000)
    parser.add_argument("--controller", default="smc")
    parser.add_argument("--world", default="realistic")
    parser.add_argument("--compiled", default="auto",
                        help="comma-separated taipan-sitl --compiled settings, run in turn (e.g. off,on)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rates = [float(r) for r in args.rates.split(",")]
    modes = args.compiled.split(",")
    report = {"duration_s": args.duration, "repeats": args.repeats, "cpus": os.cpu_count(), "world": args.world,
              "load_before": os.getloadavg(), "rates": {}}
    with tempfile.TemporaryDirectory() as log_dir:
        samples = {(rate, mode): {"exchange": [], "runs": []} for rate in rates for mode in modes}
        half = max(1, args.exchange_steps // 2)
        for _ in range(args.repeats):
            for rate in rates:
                for mode in modes:
                    # The exchange's steps half before the run and half after it, within the same minute: the
                    # ratio compares the run with the machine as it was around it.
                    before = exchange(half, rate) / half * 1e6
                    cfg = RunConfig(controller=args.controller, duration_s=args.duration, rate_hz=rate,
                                    log_dir=log_dir, echo_stderr=False, world=args.world, compiled=mode)
                    samples[rate, mode]["runs"].append(run_once(cfg))
                    samples[rate, mode]["exchange"].append((before + exchange(half, rate) / half * 1e6) / 2)
    report["load_after"] = os.getloadavg()
    for (rate, mode), sample in samples.items():
        ex = sample["exchange"]
        runs = sample["runs"]
        run_us = [r["us_per_step"] for r in runs]
        closed_us = [r["closed_us_per_step"] for r in runs]
        ratios = [e / r for e, r in zip(ex, closed_us)]
        names = sorted({n for r in runs for n in r["cpu_us_per_step"]})
        cpu = {n: statistics.median(r["cpu_us_per_step"].get(n, 0.0) for r in runs) for n in names}
        report["rates"][f"{rate:g}" + ("" if len(modes) == 1 else f" compiled {mode}")] = {
            "exchange_us_per_step": ex, "run_us_per_step": run_us,
            "exchange_median_us": statistics.median(ex), "run_median_us": statistics.median(run_us),
            "closed_us_per_step": closed_us, "closed_median_us": statistics.median(closed_us),
            "ratios": ratios, "ratio_median": statistics.median(ratios),
            "run_realtime_factor": 1e6 / statistics.median(closed_us) / rate,
            "exchange_realtime_factor": 1e6 / statistics.median(ex) / rate,
            "cpu_us_per_step": cpu, "target_ratio": TARGET_RATIO_50HZ.get(args.world) if rate == 50.0 else None,
            "whole_wall_s": [r["whole_wall_s"] for r in runs],
            "whole_cpu_us_per_step": [r["whole_cpu_us_per_step"] for r in runs],
            "compiled": [r["compiled"] for r in runs],
            "answer_us": [None if r["answer_ms"] is None else r["answer_ms"] * 1e3 for r in runs],
            "cpu_us_per_step_runs": [r["cpu_us_per_step"] for r in runs]}
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"lockstep run ({args.controller}, {args.world} world, {args.duration:g} s simulated, recording on) vs "
          f"the bare exchange, {args.repeats} repeats, {os.cpu_count()} CPUs, load "
          f"{report['load_before'][0]:.1f} -> {report['load_after'][0]:.1f}")
    for rate, r in report["rates"].items():
        target = r["target_ratio"]
        print(f"  {rate:>4} Hz: exchange {r['exchange_median_us']:.0f} us/step "
              f"({r['exchange_realtime_factor']:.0f}x real time), run {r['closed_median_us']:.0f} us/step "
              f"({spread(r['closed_us_per_step'])}) "
              f"to the logs closed ({r['run_realtime_factor']:.1f}x real time; "
              f"{r['run_median_us']:.0f} while it ran), ratio {r['ratio_median']:.2f} "
              f"({min(r['ratios']):.2f}-{max(r['ratios']):.2f})"
              + (f" (target >= {target:g})" if target else ""))
        print("        CPU us per simulated step: "
              + ", ".join(f"{n} {v:.0f}" for n, v in r["cpu_us_per_step"].items())
              + f"; total {sum(r['cpu_us_per_step'].values()):.0f}; whole run, start-up included: "
              + f"{statistics.median(r['whole_cpu_us_per_step']):.0f} ({spread(r['whole_cpu_us_per_step'])}), "
              + f"wall {statistics.median(r['whole_wall_s']):.1f} s")
        answers = [a for a in r["answer_us"] if a is not None]
        if answers:
            print(f"        autopilot, HIL_SENSOR received -> answer sent: median {statistics.median(answers):.0f} us "
                  f"a step ({spread(answers)})")
        if any(r["compiled"]):
            print(f"        {r['compiled'][0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
