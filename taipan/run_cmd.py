"""`taipan run` and `taipan up`: the command lines of a run through the two processes (taipan.runs).

`run` is one experiment, `taipan.runs.run_sitl`, reported as `taipan compare`'s metrics table (or JSON).
`up` starts both processes and keeps them running for MAVProxy, QGroundControl or MAVSDK on UDP 14550.
"""
from __future__ import annotations

import json
import math
import signal
import sys
import time

from autopilot.params import CONTROLLER_NAMES
from taipan.param_args import parse_params
from taipan.processes import LaunchError
from taipan.progress import Progress
from taipan.runs import LogDirError, RecordingFailed, RunConfig, run_sitl, start_processes
from taipan_sitl.vehicle import DEFAULT_VEHICLE
from taipan_sitl.world import DEFAULT_WORLD


def _config_from_args(args) -> RunConfig:
    try:
        params = parse_params(args.param)
    except ValueError as exc:
        raise LaunchError(str(exc)) from None
    return RunConfig(controller=args.controller, depth_m=args.depth, duration_s=args.duration,
                     realtime=args.realtime, rate_hz=args.rate, vehicle=args.vehicle, log_dir=args.log_dir,
                     paper=args.paper, params=params, timeout_s=args.timeout, estimator=args.estimator,
                     scenario="paper" if args.depth == 2.0 else f"step to {args.depth:g} m",
                     world=args.world, seed=args.seed, delay_ms=args.delay_ms)


def run_command(args) -> int:
    try:
        cfg = _config_from_args(args)
        # Refused before any process starts; ranges the processes own (rate, vehicle) they check.
        for name, value, ok in (("--duration", cfg.duration_s, cfg.duration_s > 0),
                                ("--depth", cfg.depth_m, cfg.depth_m >= 0),
                                ("--timeout", cfg.timeout_s, cfg.timeout_s is None or cfg.timeout_s > 0)):
            if value is not None and not (math.isfinite(value) and ok):
                raise LaunchError(f"{name} {value}: must be a finite number"
                                  + (" >= 0" if name == "--depth" else " > 0"))
        with Progress(cfg.duration_s, enabled=None if not args.json else False) as progress:
            cfg.echo_stderr = progress.note  # the children's messages go above the progress line
            result = run_sitl(cfg, progress)
    except RecordingFailed as exc:
        print(f"taipan run: {exc}", file=sys.stderr)
        if args.json:
            r = exc.result
            print(json.dumps({"controller": cfg.controller, "metrics": None, "recording_ok": False,
                              "recording_problems": exc.problems, "wall_time_s": r.wall_time_s,
                              "processes": r.pids, "logs": r.logs, "reports": r.reports}, indent=2))
        return 1
    except LaunchError as exc:
        print(f"taipan run: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, LogDirError) else 1
    from taipan.metrics import metrics_table, step_metrics   # after the run: numpy is not needed before
    from taipan.run_logs import estimation_table
    metrics = step_metrics(result.trajectory)
    report = {
        "controller": cfg.controller, "metrics": metrics,
        "final_depth": float(result.trajectory.z[-1]), "sim_time_s": result.sim_time_s,
        "wall_time_s": result.wall_time_s, "processes": result.pids, "logs": result.logs,
        "reports": result.reports, "recording_ok": result.recording_ok,
        "recording_problems": result.recording_problems,
        "realtime": cfg.realtime, "rate_hz": cfg.rate_hz, "depth_setpoint": cfg.depth_m,
        "estimator": cfg.estimator, "estimation_error": result.trajectory.meta["estimation_error"],
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(metrics_table([(cfg.controller, metrics)]))
        print(f"final depth {report['final_depth']:.3f} m after {result.sim_time_s:.2f} s simulated "
              f"in {result.wall_time_s:.2f} s wall; pids sitl {result.pids['sitl']} autopilot "
              f"{result.pids['autopilot']}")
        print(estimation_table(report["estimation_error"]))
        for name, path in result.logs.items():
            print(f"log {name}: {path}")
    if not result.recording_ok:   # the run went on, but its logs miss what the recorders could not write
        print(f"taipan run: recording failed: {result.recording_problems[0]}", file=sys.stderr)
        return 1
    return 0


class _Terminate(Exception):
    pass


def _raise_terminate(signum, frame):
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # shutting down now: a second Ctrl-C must not cut it
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # short (Processes.stop escalates on its own)
    raise _Terminate()


def up_command(args) -> int:
    """Keep both processes running for an interactive ground station until interrupted."""
    cfg = RunConfig(realtime=args.realtime, rate_hz=args.rate, vehicle=args.vehicle, log_dir=args.log_dir,
                    world=args.world, seed=args.seed, delay_ms=args.delay_ms, estimator=args.estimator,
                    signing_key=args.signing_key)
    target = f"127.0.0.1:{args.gcs_port}"
    # Both signals explicitly: a shell starts background jobs with SIGINT ignored, and Python then never
    # raises KeyboardInterrupt, so `kill -INT` would not stop us.
    previous = {sig: signal.signal(sig, _raise_terminate) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        # Lockstep runs as fast as the machine allows, so it waits for the arm command before simulating;
        # real time starts at once, so a ground station sees live telemetry straight away.
        with start_processes(cfg, gcs_target=target, start_when_armed=not args.realtime, duration=False,
                       initial_depth=args.depth) as procs:
            print(f"taipan-sitl pid {procs.sitl.pid} (sim port {procs.sim_port}), taipan-autopilot pid "
                  f"{procs.autopilot.pid}: telemetry to udp {target}, commands on udp "
                  f"127.0.0.1:{procs.gcs_port}", flush=True)
            key = f" --key {args.signing_key}" if args.signing_key else ""
            print(f"connect: mavproxy.py --master=udp:{target}   or   taipan-gcs --connect udp:{target}{key} "
                  f"watch   ({'real time' if args.realtime else 'lockstep: starts when armed'}); "
                  "Ctrl-C stops", flush=True)
            for name, path in procs.logs.items():
                print(f"log {name}: {path}", flush=True)
            while (dead := procs.dead()) is None:
                time.sleep(0.2)
            print(f"taipan up: {dead.describe_exit()}", file=sys.stderr)
            return 1
    except _Terminate:
        print("taipan up: stopped", file=sys.stderr)
        return 0
    except LaunchError as exc:
        print(f"taipan up: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, LogDirError) else 1
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def register(subparsers) -> None:
    run = subparsers.add_parser("run", help="one depth-hold run through the SITL and autopilot processes",
                                description="Start taipan-sitl and taipan-autopilot on free loopback "
                                "ports, configure the autopilot over MAVLink, run for --duration "
                                "simulated seconds, and print the metrics of `taipan compare`.")
    run.add_argument("--controller", choices=CONTROLLER_NAMES, default="smc",
                     help="depth controller, the autopilot's CTRL_TYPE (default smc)")
    run.add_argument("--depth", type=float, default=2.0, help="depth setpoint, m (default 2)")
    run.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default 60)")
    _common_options(run)
    run.add_argument("--paper", action="store_true", help="paper mode: ideal, unbounded fins")
    run.add_argument("--param", action="append", metavar="NAME=VALUE",
                     help="set an autopilot parameter over MAVLink before the start (repeatable)")
    run.add_argument("--timeout", type=float, default=None, metavar="S",
                     help="wall-clock limit for the whole run (default: 30 s + 2 x duration)")
    run.add_argument("--json", action="store_true", help="print a JSON report instead of the table")
    run.set_defaults(func=run_command)

    up = subparsers.add_parser("up", help="start SITL and autopilot for MAVProxy / QGroundControl / MAVSDK",
                               description="Start both processes and keep them running until interrupted; "
                               "the autopilot sends telemetry to UDP --gcs-port, where MAVProxy "
                               "(--master=udp:127.0.0.1:14550) and QGroundControl listen.")
    up.add_argument("--gcs-port", type=int, default=14550, help="UDP port of the ground station (14550)")
    up.add_argument("--depth", type=float, default=0.0,
                    help="initial depth setpoint, m (default 0): MAVProxy and QGroundControl have no "
                    "absolute-depth command, so ALT_HOLD holds this until a setpoint message arrives")
    up.add_argument("--signing-key", metavar="FILE", default=None,
                    help="MAVLink 2 signing on the GCS link with this key file (taipan-gcs keygen FILE): "
                    "only signed frames may command the vehicle")
    _common_options(up)
    up.set_defaults(func=up_command)


def _common_options(parser) -> None:
    parser.add_argument("--realtime", action="store_true", help="wall-clock paced instead of lockstep")
    parser.add_argument("--estimator", choices=("sensors", "truth"), default="sensors",
                        help="the autopilot's --estimator (default sensors; truth = the paper's observation, "
                        "and the only one with a geodetic position for a GCS map)")
    parser.add_argument("--rate", type=float, default=50.0, help="control rate, Hz (default 50)")
    parser.add_argument("--vehicle", default=None,
                        help=f"vehicle file name or path (default: {DEFAULT_VEHICLE}, the paper-calibrated one)")
    parser.add_argument("--log-dir", default="logs", help="where the MCAP logs go (default logs/)")
    parser.add_argument("--world", default=DEFAULT_WORLD,
                        help="the simulator's world: ideal (the paper's), realistic or a .toml path "
                        "(default %(default)s; docs/mavlink.md \"Worlds\")")
    parser.add_argument("--seed", type=int, default=0, help="the simulator's random seed (default 0)")
    parser.add_argument("--delay-ms", type=float, default=None, metavar="MS",
                        help="sensor-to-actuator delay, whole frames (default: the world's)")
