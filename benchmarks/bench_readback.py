"""`taipan run`'s reading of its result back from the two logs: `taipan.launch.run_logs.trajectory_from_logs`
(the autopilot log's rows, with the fins' angle and the estimation error as the processes recorded them;
a log without those records replays the autopilot and the simulator for them).

    python benchmarks/bench_readback.py [--duration 120] [--repeats 3] [--logs DIR] [--json]

Without `--logs`, one lockstep `taipan run` of `--duration` simulated seconds (smc_i, realistic world,
as `taipan run` defaults) writes the two logs; with `--logs DIR`, the logs already in DIR are read (so a
copy of another commit can read the same files: run both in turn, `PYTHONPATH` pointing at each).
Reported: the wall and CPU seconds of each read-back (this process and its children), median of the
repeats, and the load average. Target (issue 26): <= 0.3x the time before the change.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

from taipan.launch.run_logs import trajectory_from_logs
from taipan.launch.runs import RunConfig, run_sitl


def cpu_s() -> float:
    me, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + children.ru_utime + children.ru_stime


def logs_in(folder: Path) -> tuple[str, str]:
    found = {kind: sorted(folder.glob(f"*-{kind}-*.mcap")) for kind in ("autopilot", "sitl")}
    if len(found["autopilot"]) != 1 or len(found["sitl"]) != 1:
        raise SystemExit(f"{folder}: expected one autopilot and one sitl log, found {found}")
    return str(found["autopilot"][0]), str(found["sitl"][0])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=120.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--controller", default="smc_i")
    p.add_argument("--logs", type=Path, help="read the logs in this folder instead of running")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="taipan-readback-") as tmp:
        if args.logs is None:
            run_sitl(RunConfig(controller=args.controller, duration_s=args.duration, log_dir=tmp,
                               echo_stderr=False))
        autopilot, sitl = logs_in(args.logs or Path(tmp))
        wall, cpu = [], []
        for _ in range(args.repeats):
            started, cpu_started = time.perf_counter(), cpu_s()
            trajectory_from_logs(autopilot, sitl, args.controller, "bench")
            wall.append(time.perf_counter() - started)
            cpu.append(cpu_s() - cpu_started)
    result = {"wall_s": statistics.median(wall), "cpu_s": statistics.median(cpu), "samples_wall_s": wall,
              "load_average": os.getloadavg()[0], "logs": [autopilot, sitl]}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"read-back of {Path(autopilot).name} + {Path(sitl).name}: {result['wall_s']:.3f} s wall, "
              f"{result['cpu_s']:.3f} s CPU (median of {args.repeats}; load average {result['load_average']:.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
