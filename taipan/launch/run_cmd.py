"""`taipan run` and `taipan up`: the command lines of a run through the two processes (taipan.launch.runs).

`run` is one experiment, `taipan.launch.runs.run_sitl`, reported as `taipan compare`'s metrics table (or
JSON). `up` starts both processes and keeps them running for MAVProxy, QGroundControl or MAVSDK on UDP 14550:
in real time by default (`--speedup N` for N times faster), or `--lockstep`, flat out while armed and
paused while disarmed. `--instance I` runs vehicle I beside others: telemetry to UDP --gcs-port + 10 I
(14550, 14560, ...), system id 1 + I; the other ports are picked free, so they never collide.
"""
from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from autopilot.parameters.param_file import read_parm
from autopilot.parameters.params import make_param_table
from taipan.foxglove import foxglove_live
from taipan.launch.laws import controller_number, default_controller, law_name, law_source
from taipan.param_args import parse_params
from taipan.launch.processes import LaunchError
from taipan.progress import Progress
from taipan.launch.run_options import common_options, pacing_options
from taipan.launch.runs import LogDirError, RecordingFailed, RunConfig, run_sitl, start_processes
from taipan_link.cli_args import (depth_m, home_position, int_in, positive_seconds,
                                  signing_key_file, udp_out, udp_port)
from taipan_sitl.files.vehicle import DEFAULT_VEHICLE, VehicleError, load_vehicle
from taipan_sitl.files.world import WorldError, load_world


def _config_from_args(args) -> RunConfig:
    try:
        params = parse_params(args.param)
    except ValueError as exc:
        raise LaunchError(str(exc)) from None
    return RunConfig(controller=args.controller, depth_m=args.depth, duration_s=args.duration,
                     realtime=args.speedup is not None, speedup=args.speedup or 1.0, rate_hz=args.rate,
                     vehicle=args.vehicle, log_dir=args.log_dir,
                     paper=args.paper, params=params, timeout_s=args.timeout, estimator=args.estimator,
                     scenario="paper" if args.depth == 2.0 else f"step to {args.depth:g} m",
                     world=args.world, seed=args.seed, delay_ms=args.delay_ms, faults=tuple(args.fault),
                     start_depth=args.start_depth, param_file=args.param_file, compiled=args.compiled)


def check_setup(args, params: dict[str, float]) -> None:
    """What the parser cannot judge one flag at a time (each flag's own range it checked:
    taipan_link.cli_args), before any process starts: ValueError naming the user's flag. The parameters as
    the autopilot's table takes them, the depth against their DEPTH_MAX, the vehicle and world files as the
    SITL loads them."""
    if getattr(args, "controller", None) is not None:
        try:   # a user's law is loaded now (its parameters are in the table), then named by its NAME
            args.controller = law_name(args.controller)
        except ValueError as exc:
            raise ValueError(f"--controller: {exc}") from None
    table = make_param_table()
    if getattr(args, "param_file", None) is not None:
        try:
            table.set_many(read_parm(args.param_file, known=table.names))
        except ValueError as exc:   # ParmError names the file and line; the table names the parameter
            raise ValueError(f"--param-file: {exc}") from None
    try:
        table.set_many(params)
    except ValueError as exc:
        raise ValueError(f"--param: {exc}") from None
    if args.depth > table.get("DEPTH_MAX"):
        raise ValueError(f"--depth {args.depth:g}: deeper than DEPTH_MAX {table.get('DEPTH_MAX'):g} m"
                         + (" (--param DEPTH_MAX=M)" if "param" in args else ""))
    try:
        load_vehicle(args.vehicle or DEFAULT_VEHICLE)
    except VehicleError as exc:
        raise ValueError(f"--vehicle: {exc}") from None
    try:
        load_world(args.world)
    except WorldError as exc:
        raise ValueError(f"--world: {exc}") from None


def run_command(args) -> int:
    try:
        if args.controller is None:
            args.controller = default_controller(args.world)   # the world's own, which holds its depth
        params = parse_params(args.param)
        check_setup(args, params)
    except ValueError as exc:
        print(f"taipan run: {exc}", file=sys.stderr)
        return 2
    try:
        cfg = _config_from_args(args)
        with Progress(cfg.duration_s, "run", unit="s sim", quiet=args.quiet, started=False,
                      rate_text=lambda rate: f"{rate:.1f}x real time") as progress:   # shown once armed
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
    from taipan.launch.run_logs import estimation_table
    assert result.trajectory is not None    # run_sitl returned: the run has its trajectory
    metrics = step_metrics(result.trajectory)
    report = {
        "controller": cfg.controller, "metrics": metrics,
        "final_depth": float(result.trajectory.z[-1]), "sim_time_s": result.sim_time_s,
        "wall_time_s": result.wall_time_s, "processes": result.pids, "logs": result.logs,
        "reports": result.reports, "recording_ok": result.recording_ok,
        "recording_problems": result.recording_problems,
        "realtime": cfg.realtime, "speedup": cfg.speedup if cfg.realtime else None, "rate_hz": cfg.rate_hz,
        "depth_setpoint": cfg.depth_m,
        "estimator": cfg.estimator, "estimation_error": result.trajectory.meta["estimation_error"],
        # What the fin metrics (max δs, fin travel, chattering, limit cycle) are computed from.
        "delta_s_source": result.trajectory.meta["delta_s_source"],
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(metrics_table([(cfg.controller, metrics)]))
        print(f"final depth {report['final_depth']:.3f} m after {result.sim_time_s:.2f} s simulated "
              f"in {result.wall_time_s:.2f} s wall; pids sitl {result.pids['sitl']} autopilot "
              f"{result.pids['autopilot']}")
        print(estimation_table(report["estimation_error"]))
        if report["delta_s_source"].startswith("commanded"):   # not the fin's angle: say so, by the table
            print(f"fin metrics: from the {report['delta_s_source']}")
        for name, path in result.logs.items():
            print(f"log {name}: {path}")
    if args.plot is not None:
        print(f"plot: {write_run_plot(result, args.plot)}", file=sys.stderr if args.json else sys.stdout)
    if not result.recording_ok:   # the run went on, but its logs miss what the recorders could not write
        print(f"taipan run: recording failed: {result.recording_problems[0]}", file=sys.stderr)
        return 1
    return 0


def write_run_plot(result, output) -> str:
    """`taipan log plot`'s figure of the run's autopilot log, with the stern plane's actual angle."""
    import numpy as np   # after the run, as the metrics: matplotlib and numpy are not needed before it
    from taipan.logs.log_plot import ACTUAL_FIN, draw, read_plot_data

    data = read_plot_data(result.logs["autopilot"])
    tr, cfg = result.trajectory, result.config
    assert tr is not None                   # a finished run's
    data.series[ACTUAL_FIN] = (list(tr.t), list(np.degrees(tr.delta_s)))
    title = (f"taipan run: {cfg.controller}, {cfg.depth_m:g} m, {cfg.world} world, "
             f"{'real time' if cfg.realtime else 'lockstep'} ({Path(result.logs['autopilot']).name})")
    return str(draw(data, output, title))


class _Terminate(Exception):
    pass


def _raise_terminate(signum, frame):
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # shutting down now: a second Ctrl-C must not cut it
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # short (Processes.stop escalates on its own)
    raise _Terminate()


def up_command(args) -> int:
    """Keep both processes running for an interactive ground station until interrupted."""
    try:
        params = parse_params(args.param)
        stored = up_stored(args)
        if args.controller is None and "CTRL_TYPE" not in {**stored, **params}:
            args.controller = default_controller(args.world)   # else the store's or --param's CTRL_TYPE
        check_setup(args, {**stored, **params})
    except ValueError as exc:
        print(f"taipan up: {exc}", file=sys.stderr)
        return 2
    if args.controller is not None and law_source(args.controller) is None:   # a built-in law
        params = {"CTRL_TYPE": float(controller_number(args.controller)), **params}
    mavproxy = shutil.which("mavproxy.py") if args.console or args.map else None
    if (args.console or args.map) and mavproxy is None:
        print("taipan up: --console and --map start MAVProxy, which is not installed (pip install MAVProxy)",
              file=sys.stderr)
        return 2
    lockstep = args.speedup is None
    system_id = 1 + args.instance if args.sysid is None else args.sysid   # both within 1..254 (parsing)
    cfg = RunConfig(realtime=not lockstep, speedup=args.speedup or 1.0, pause_disarmed=lockstep,
                    system_id=system_id, rate_hz=args.rate, vehicle=args.vehicle, log_dir=args.log_dir,
                    world=args.world, seed=args.seed, delay_ms=args.delay_ms, estimator=args.estimator,
                    signing_key=args.signing_key, faults=tuple(args.fault), controller=args.controller,
                    start_params=params, param_store=args.param_store, param_file=args.param_file,
                    home=args.home, compiled=args.compiled)
    gcs_port = args.gcs_port + INSTANCE_PORT_STEP * args.instance
    if not 0 < gcs_port <= 65535:
        print(f"taipan up: --gcs-port {args.gcs_port} + {INSTANCE_PORT_STEP} x --instance {args.instance} = "
              f"{gcs_port}: must be 1..65535", file=sys.stderr)
        return 2
    target = f"127.0.0.1:{gcs_port}"
    # The ground station's port keeps the telemetry whoever owns the vehicle (a one-shot taipan-gcs
    # would otherwise take it to a port that is gone), as sim_vehicle.py's MAVProxy always outputs there.
    cfg.gcs_outs = tuple(dict.fromkeys([target, *args.out]))
    # Both signals explicitly: a shell starts background jobs with SIGINT ignored, and Python then never
    # raises KeyboardInterrupt, so `kill -INT` would not stop us.
    previous = {sig: signal.signal(sig, _raise_terminate) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        # Both start at once, so a ground station hears the vehicle straight away. Lockstep runs as fast
        # as the machine allows while armed; disarmed, the SITL holds the simulation (--pause-disarmed).
        with start_processes(cfg, gcs_target=target, start_when_armed=False, duration=False,
                             initial_depth=args.depth) as procs:
            assert procs.autopilot is not None  # Processes started both
            print(f"taipan-sitl pid {procs.sitl.pid} (sim port {procs.sim_port}), taipan-autopilot pid "
                  f"{procs.autopilot.pid} (system id {system_id}): telemetry to udp "
                  f"{', '.join(cfg.gcs_outs)}, commands on "
                  f"udp 127.0.0.1:{procs.gcs_port}", flush=True)
            key = f" --key {args.signing_key}" if args.signing_key else ""
            pace = ("lockstep: flat out while armed, paused while disarmed" if lockstep else
                    "real time" if cfg.speedup == 1.0 else f"{cfg.speedup:g} x real time")
            print(f"connect: mavproxy.py --master=udp:{target}   or   taipan-gcs --connect udp:{target}{key} "
                  f"watch   ({pace}); Ctrl-C stops", flush=True)
            for name, path in procs.logs.items():
                print(f"log {name}: {path}", flush=True)
            console = None if mavproxy is None else start_mavproxy(mavproxy, args, target, gcs_port + 1)
            live = foxglove_live.serve(args, procs.logs["autopilot"])
            try:
                while (dead := procs.dead()) is None:
                    if console is not None and console.poll() is not None:
                        print("taipan up: MAVProxy ended", file=sys.stderr)
                        return 0
                    time.sleep(0.2)
            finally:
                foxglove_live.stop(live)
                if console is not None and console.poll() is None:
                    console.terminate()
                    console.wait(10)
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


def start_mavproxy(mavproxy: str, args, target: str, out_port: int) -> subprocess.Popen:
    """MAVProxy as sim_vehicle.py starts it: the vehicle's ground station on `target`, with an output for
    another ground station or script on UDP `out_port`, its console and map if asked; its state files
    (mav.tlog, mav.parm) in the log folder. It reads this terminal, as it does under sim_vehicle.py."""
    argv = [mavproxy, f"--master=udp:{target}", f"--out=udp:127.0.0.1:{out_port}",
            f"--state-basedir={args.log_dir}"] + ["--console"] * args.console + ["--map"] * args.map
    print(f"MAVProxy: {' '.join(argv[1:])} (its output for another ground station: udp 127.0.0.1:{out_port})",
          flush=True)
    return subprocess.Popen(argv)


def register(subparsers) -> None:
    run = subparsers.add_parser("run", help="one depth-hold run through the SITL and autopilot processes",
                                description="Start taipan-sitl and taipan-autopilot on free loopback "
                                "ports, configure the autopilot over MAVLink, run for --duration "
                                "simulated seconds, and print the metrics of `taipan compare`.")
    run.add_argument("--controller", default=None, metavar="LAW", help=CONTROLLER_HELP)
    run.add_argument("--depth", type=depth_m, default=2.0, help="depth setpoint, m (default 2)")
    run.add_argument("--duration", type=positive_seconds, default=60.0, help="simulated seconds (default 60)")
    run.add_argument("--start-depth", type=depth_m, default=0.0, metavar="M",
                     help="start the vehicle at this depth (default 0: at the surface); the autopilot is told "
                     "it, and zeroes its pressure on it")
    pacing_options(run, lockstep_default=True)
    common_options(run)
    run.add_argument("--paper", action="store_true", help="paper mode: ideal, unbounded fins")
    run.add_argument("--param", action="append", metavar="NAME=VALUE",
                     help="set an autopilot parameter over MAVLink before the start (repeatable)")
    run.add_argument("--param-file", metavar="FILE", default=None,
                     help="the autopilot's gains from this .parm file (taipan design --parm) instead of the "
                     "vehicle's: the paper's printed gains on taipan2003, its own design on any other")
    run.add_argument("--timeout", type=positive_seconds, default=None, metavar="S",
                     help="wall-clock limit for the whole run (default: 30 s + 2 x duration)")
    run.add_argument("--json", action="store_true", help="print a JSON report instead of the table")
    run.add_argument("--plot", metavar="FILE", default=None,
                     help="after the run, write the figure of `taipan log plot` (with the stern plane's "
                     "actual angle) to this PNG")
    run.add_argument("--quiet", action="store_true",
                     help="no progress line on stderr (a terminal gets one line updated in place, "
                     "anything else a line per 10 %% or 5 s)")
    run.set_defaults(func=run_command)

    up = subparsers.add_parser("up", help="start SITL and autopilot for MAVProxy / QGroundControl / MAVSDK",
                               description="Start both processes and keep them running until interrupted; "
                               "the autopilot sends telemetry to UDP --gcs-port, where MAVProxy "
                               "(--master=udp:127.0.0.1:14550) and QGroundControl listen.")
    up.add_argument("--gcs-port", type=udp_port, default=GCS_PORT_BASE, metavar="PORT",
                    help=f"UDP port of the ground station, of instance 0 (default %(default)s); instance I "
                    f"sends to PORT + {INSTANCE_PORT_STEP} I")
    up.add_argument("--instance", type=int_in(0, MAX_INSTANCE), default=0, metavar="I",
                    help=f"vehicle I of several side by side, as ArduPilot's -I: telemetry to UDP "
                    f"--gcs-port + {INSTANCE_PORT_STEP} I, system id 1 + I (default 0)")
    up.add_argument("--sysid", type=int_in(1, 254), default=None, metavar="ID",
                    help="the autopilot's MAVLink system id, 1..254 (default 1 + --instance)")
    up.add_argument("--depth", type=depth_m, default=0.0,
                    help="initial depth setpoint, m (default 0): MAVProxy and QGroundControl have no "
                    "absolute-depth command, so ALT_HOLD holds this until a setpoint message arrives")
    up.add_argument("--signing-key", type=signing_key_file, metavar="FILE", default=None,
                    help="MAVLink 2 signing on the GCS link with this key file (taipan-gcs keygen FILE): "
                    "only signed frames may command the vehicle")
    up.add_argument("--controller", default=None, metavar="LAW", help=CONTROLLER_HELP)
    up.add_argument("--param", action="append", metavar="NAME=VALUE",
                    help="set an autopilot parameter at start (repeatable; over a --param-store value)")
    up.add_argument("--param-file", metavar="FILE", default=None,
                    help="parameters at start from a MAVProxy .parm file (under --param-store and --param)")
    up.add_argument("--param-store", default=None, metavar="FILE",
                    help="parameters that stay, as ArduPilot SITL's eeprom: read at start when FILE exists, "
                    "rewritten at every accepted change (MAVProxy .parm format)")
    up.add_argument("--out", type=udp_out, action="append", default=[], metavar="udp:HOST:PORT",
                    help="also send the telemetry there, always (repeatable, as MAVProxy's --out); every "
                    "ground station that heartbeats gets it too")
    up.add_argument("--console", action="store_true",
                    help="start MAVProxy with its console on the ground station's port, with --out to the "
                    "next port, as sim_vehicle.py does (needs MAVProxy)")
    up.add_argument("--map", action="store_true", help="the same, with MAVProxy's map (both together: both)")
    up.add_argument("--home", type=home_position, default=None, metavar="LAT,LON[,HEADING]",
                    help="where the vehicle starts, at the surface: degrees north, east, heading from north "
                    "(default 43.52,3.93,0: the Gulf of Lion off Palavas, near Montpellier)")
    foxglove_live.add_options(up)
    pacing_options(up, lockstep_default=False)
    common_options(up)
    up.set_defaults(func=up_command)


CONTROLLER_HELP = ("the depth law: a built-in name (pd, smc, smc_sign, twisting, supertwisting, pid, smc_i, "
                   "twisting_i, supertwisting_i), your own module:Class or path/to/file.py:Class, or a "
                   "taipan.controllers entry point (docs/controllers.md \"Your own controller\"; default: "
                   "the world's, smc in ideal, smc_i in realistic)")


def up_stored(args) -> dict[str, float]:
    """The --param-store file's values (none yet: {}), to check them before any process starts."""
    if args.param_store is None:
        return {}
    from autopilot.parameters import param_store

    try:
        if args.controller is not None:
            law_name(args.controller)   # its parameters may be in the store
        table = make_param_table()
        stored = param_store.read(args.param_store, table.names)
        table.set_many(stored)
    except ValueError as exc:
        hint = "" if args.controller else " (a law of yours the store holds: name it again with --controller)"
        raise ValueError(f"--param-store {args.param_store}: {exc}{hint}") from None
    return stored


GCS_PORT_BASE = 14550      # where MAVProxy and QGroundControl listen by default (instance 0)
INSTANCE_PORT_STEP = 10    # ArduPilot's SITL moves every port by 10 per instance (-I)
MAX_INSTANCE = 253         # system id 1 + I must stay within 1..254
