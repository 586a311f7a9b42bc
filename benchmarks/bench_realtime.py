"""Real-time control period of taipan-autopilot: start lateness, period error, missed deadlines.

    python benchmarks/bench_realtime.py [--rate 50] [--duration 30] [--controller smc] [--json]

Runs taipan-sitl and taipan-autopilot as two real-time processes (the same launcher and ground-station
configuration as `taipan run --realtime`: ALT_HOLD, 2 m), lets the simulation run for `--duration`
simulated = wall seconds, stops both and prints the autopilot's own scheduler statistics (its `STATS`
line): how late each tick started after its deadline (median, p99, max), how far each interval between
tick starts was from the period (|error| median, p99, max), deadlines missed (a tick that started after
the next deadline had passed: the skipped deadlines) and overruns (a tick whose work ran past the next
deadline), and from the autopilot's log the latency from each HIL_SENSOR's receipt to the sending of the
HIL_ACTUATOR_CONTROLS that echoes it. The numbers depend on the machine and on what else runs on it; run it on an idle machine to
measure the software rather than the neighbours.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time

from groundstation.client import GroundStation
from taipan.launch.processes import ManagedProcess
from taipan.launch.runs import RunConfig, autopilot_argv, configure, sitl_argv
from taipan_link.reading.reader import iter_records


def answer_latency(autopilot_log: str, lockstep: bool = False) -> dict:
    """From the autopilot's log: each HIL_SENSOR's receipt to the sending of the HIL_ACTUATOR_CONTROLS
    that echoes its time_usec, on the autopilot's wall clock (log_time; a lockstep log keeps it in
    publish_time, docs/recording.md "Two clocks"), in ms."""
    received, latency = {}, []
    for record in iter_records(autopilot_log, ["/sim/in/HIL_SENSOR", "/sim/out/HIL_ACTUATOR_CONTROLS"]):
        t = record.data["time_usec"]
        wall = record.publish_time if lockstep else record.log_time
        if record.topic.endswith("HIL_SENSOR"):
            received[t] = wall
        elif t in received:
            latency.append((wall - received.pop(t)) / 1e6)
    latency.sort()
    if not latency:
        return {"answers": 0}
    return {"answers": len(latency), "median_ms": statistics.median(latency),
            "p99_ms": latency[min(len(latency) - 1, int(0.99 * len(latency)))], "max_ms": latency[-1]}


def measure(rate_hz: float, duration_s: float, controller: str, rt_priority: int = 0) -> dict:
    with tempfile.TemporaryDirectory() as log_dir:
        cfg = RunConfig(controller=controller, depth_m=2.0, duration_s=duration_s, realtime=True,
                        rate_hz=rate_hz, log_dir=log_dir, echo_stderr=False)
        sitl = ManagedProcess("taipan-sitl", sitl_argv(cfg), echo_stderr=False)
        autopilot = None
        try:
            ap_argv = autopilot_argv(cfg, sitl.read_port("SIM_PORT")) + ["--rt-priority", str(rt_priority)]
            autopilot = ManagedProcess("taipan-autopilot", ap_argv, echo_stderr=False)
            gcs_port = autopilot.read_port("GCS_PORT")
            log = autopilot.read_tag("LOG")
            with GroundStation.connect(f"udpout:127.0.0.1:{gcs_port}") as gcs:
                configure(gcs, cfg)
                started = time.monotonic()
                if sitl.proc.wait(duration_s + 30) != 0:
                    raise RuntimeError(sitl.describe_exit())
                wall_s = time.monotonic() - started
            if autopilot.stop() != 0:
                raise RuntimeError(autopilot.describe_exit())
            stats = json.loads(autopilot.read_tag("STATS", timeout_s=5.0))
            stats["answer_latency"] = answer_latency(log)
        finally:
            sitl.stop()
            if autopilot is not None:
                autopilot.stop()
    stats.update(wall_time_s=wall_s, rate_hz=rate_hz, rt_priority=rt_priority,
                 refused_priority=any("refused" in line for line in autopilot.stderr_tail))
    return stats


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rate", type=float, default=50.0)
    p.add_argument("--duration", type=float, default=30.0)
    p.add_argument("--controller", default="smc")
    p.add_argument("--rt-priority", type=int, default=0,
                   help="the autopilot's --rt-priority (SCHED_FIFO); 0 = ordinary scheduling")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    stats = measure(args.rate, args.duration, args.controller, args.rt_priority)
    if args.json:
        print(json.dumps(stats, indent=2))
        return 0
    s = stats["scheduler"]
    how = f"SCHED_FIFO {args.rt_priority}" if args.rt_priority and not stats["refused_priority"] else "ordinary scheduling"
    print(f"taipan-autopilot real time at {args.rate:g} Hz ({how}), {s['ticks']} ticks over "
          f"{stats['wall_time_s']:.1f} s wall")
    print(f"  start lateness   median {s['lateness_median_us']:8.0f} us   p99 {s['lateness_p99_us']:8.0f} us"
          f"   max {s['lateness_max_us']:8.0f} us")
    print(f"  |period error|   median {s['period_error_median_us']:8.0f} us   p99 {s['period_error_p99_us']:8.0f} us"
          f"   max {s['period_error_max_us']:8.0f} us   (period {1e6 / args.rate:.0f} us)")
    print(f"  missed deadlines {s['missed_deadlines']}   overruns {s['overruns']}")
    lat = stats["answer_latency"]
    if lat["answers"]:
        print(f"  HIL_SENSOR -> answer  median {lat['median_ms']:.3f} ms   p99 {lat['p99_ms']:.3f} ms   "
              f"max {lat['max_ms']:.3f} ms   ({lat['answers']} answers)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
