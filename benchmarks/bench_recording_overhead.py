"""What recording costs a whole lockstep run: `taipan run`'s two processes with and without MCAP logs.

    python benchmarks/bench_recording_overhead.py [--repeats 9] [--duration 20] [--controller smc] [--json]

Each repeat starts `taipan-sitl` and `taipan-autopilot` as the launcher does (`taipan.launch.runs`'s argv,
a CPU each, configuration over MAVLink through the ground-station library, arming last), once with recording (the
default) and once with `--no-log` on both, alternating so that a change of machine load hits both alike.
Timed: from the arm command's acknowledgement (the simulation starts then) until the SITL exits at
`--duration` simulated seconds, i.e. the lockstep exchange itself, without interpreter start-up (the same
either way). Reported: median of the repeats for each, the overhead with/without - 1, and the
median of the per-repeat ratios (each repeat runs both back to back); also the
CPU seconds the two processes used in all (start-up included; `getrusage` of the reaped children), which
says what recording costs when the wall time is blurred by other load on a shared machine.
Target (issue 26): overhead at most 20 %.
"""
from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys
import tempfile
import time

from groundstation.client import GroundStation
from taipan.launch.processes import ManagedProcess, place_pair
from taipan.launch.runs import RunConfig, autopilot_argv, configure, sitl_argv

TARGET_OVERHEAD = 0.20   # issue 26


def children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def lockstep_run_s(cfg: RunConfig, record: bool) -> tuple[float, float]:
    """(wall seconds of one lockstep run's simulation phase, CPU seconds of both processes)."""
    no_log = [] if record else ["--no-log"]
    cpu_before = children_cpu_s()
    sitl = ManagedProcess("taipan-sitl", sitl_argv(cfg) + no_log, echo_stderr=False)
    autopilot = None
    try:
        port = sitl.read_port("SIM_PORT")
        autopilot = ManagedProcess("taipan-autopilot", autopilot_argv(cfg, port) + no_log, echo_stderr=False)
        gcs_port = autopilot.read_port("GCS_PORT")
        place_pair(sitl.pid, autopilot.pid)   # as taipan.launch.runs.start_processes does
        with GroundStation.connect(f"udpout:127.0.0.1:{gcs_port}") as gcs:
            configure(gcs, cfg)
            started = time.perf_counter()
            while sitl.poll() is None:
                # As the launcher: the SITL exits on its own, this only notices (within 2 ms: a run is
                # about half a second, so the launcher's 50 ms would blur it by up to 10 %).
                gcs.pump(0.002)
            elapsed = time.perf_counter() - started
        if sitl.poll() != 0:
            raise RuntimeError(sitl.describe_exit())
    finally:
        sitl.stop()
        if autopilot is not None:
            autopilot.stop()
    return elapsed, children_cpu_s() - cpu_before


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=9)
    p.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    p.add_argument("--controller", default="smc")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    times = {True: [], False: []}
    cpu = {True: [], False: []}
    with tempfile.TemporaryDirectory(prefix="taipan-bench-") as tmp:
        cfg = RunConfig(controller=args.controller, duration_s=args.duration, log_dir=tmp, echo_stderr=False)
        for i in range(args.repeats):
            for record in ((True, False) if i % 2 == 0 else (False, True)):
                wall, cpu_s = lockstep_run_s(cfg, record)
                times[record].append(wall)
                cpu[record].append(cpu_s)
    with_log, without = statistics.median(times[True]), statistics.median(times[False])
    overhead = with_log / without - 1.0
    # Each repeat runs both back to back: the ratio within a pair cancels the machine's slower drifts.
    pair_overhead = statistics.median(a / b for a, b in zip(times[True], times[False])) - 1.0
    cpu_with, cpu_without = statistics.median(cpu[True]), statistics.median(cpu[False])
    result = {"controller": args.controller, "sim_duration_s": args.duration, "repeats": args.repeats,
              "median_wall_s_recording": with_log, "median_wall_s_no_log": without,
              "overhead": overhead, "pair_overhead": pair_overhead, "target_overhead": TARGET_OVERHEAD,
              "median_cpu_s_recording": cpu_with, "median_cpu_s_no_log": cpu_without,
              "cpu_overhead": cpu_with / cpu_without - 1.0,
              "samples_recording": times[True], "samples_no_log": times[False]}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"lockstep {args.controller}, {args.duration:g} s simulated, median of {args.repeats}: "
              f"{with_log:.3f} s wall recording, {without:.3f} s without; overhead {overhead:+.1%} "
              f"(median of the pairs' {pair_overhead:+.1%}; target < {TARGET_OVERHEAD:.0%}); CPU of both processes {cpu_with:.2f} s vs {cpu_without:.2f} s "
              f"({cpu_with / cpu_without - 1.0:+.1%})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
