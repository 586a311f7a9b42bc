"""`taipan run` and `taipan up`: the simulator and the autopilot as two OS processes on loopback.

`run` is one experiment: start `taipan-sitl` (it waits for its autopilot) and `taipan-autopilot`
(`--start-when-armed`: it answers the GCS at once but contacts the SITL only once armed), configure the
autopilot through the ground-station library exactly as a person would from MAVProxy (controller
parameter, ALT_HOLD, depth setpoint, and arming last), so the simulation's first frame already sees the
final configuration: that is what makes two lockstep runs identical (docs/mavlink.md "Deterministic
start"). The SITL stops itself at `--duration` simulation seconds; the autopilot is then stopped with
SIGINT, and the trajectory is read back from the autopilot's MCAP log.

`up` starts both and keeps them running for MAVProxy, QGroundControl or MAVSDK on UDP 14550.
"""
from __future__ import annotations

import ctypes
import json
import math
import queue
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from groundstation.client import GcsError, GroundStation

STARTUP_TIMEOUT_S = 30.0  # a process prints its ports after importing numpy/scipy: slow on a loaded machine
STOP_GRACE_S = 5.0        # SIGINT -> SIGTERM -> SIGKILL, each after this long
GCS_TIMEOUT_S = 10.0      # first heartbeat from the autopilot


class LaunchError(RuntimeError):
    """A process failed to start, died, or a configuration command failed."""


try:  # looked up here, in the parent: the child between fork and exec must only make the call
    _PRCTL = ctypes.CDLL(None, use_errno=True).prctl if sys.platform == "linux" else None
except (OSError, AttributeError):
    _PRCTL = None
PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """Child side of Popen: get SIGTERM if the launcher itself dies, so no orphan keeps running."""
    _PRCTL(PR_SET_PDEATHSIG, signal.SIGTERM)


class ManagedProcess:
    """A child process whose stdout lines are queued (for `SIM_PORT`/`GCS_PORT`/`LOG`) and whose stderr
    is forwarded with a name prefix and kept (the tail goes into error messages)."""

    def __init__(self, name: str, argv: list[str], echo_stderr: bool | Callable[[str], None] = True):
        self.name = name
        self.argv = argv
        self.stdout_lines: queue.Queue[str] = queue.Queue()
        self.stderr_tail: deque[str] = deque(maxlen=20)
        self._echo = echo_stderr
        self.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, bufsize=1,
                                     preexec_fn=_die_with_parent if _PRCTL is not None else None)
        self._readers = [threading.Thread(target=self._read, args=(stream, sink), daemon=True)
                         for stream, sink in ((self.proc.stdout, self._on_stdout),
                                              (self.proc.stderr, self._on_stderr))]
        for reader in self._readers:
            reader.start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _read(self, stream, sink) -> None:
        for line in stream:  # keeps the pipe drained, so the child never blocks on a full pipe
            sink(line.rstrip("\n"))

    def _on_stdout(self, line: str) -> None:
        self.stdout_lines.put(line)

    def _on_stderr(self, line: str) -> None:
        self.stderr_tail.append(line)
        if callable(self._echo):
            self._echo(f"[{self.name}] {line}")
        elif self._echo:
            print(f"[{self.name}] {line}", file=sys.stderr, flush=True)

    def describe_exit(self) -> str:
        tail = " | ".join(list(self.stderr_tail)[-5:])
        return f"{self.name} exited with code {self.proc.returncode}" + (f": {tail}" if tail else "")

    def read_tag(self, tag: str, timeout_s: float = STARTUP_TIMEOUT_S) -> str:
        """The value of the first stdout line ``TAG value``; `LaunchError` if the process dies first."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.stdout_lines.get(timeout=0.05)
            except queue.Empty:
                if self.proc.poll() is not None and self.stdout_lines.empty():
                    self._readers[1].join(timeout=1.0)  # collect the last stderr lines for the message
                    raise LaunchError(f"{self.describe_exit()} before printing {tag}") from None
                continue
            if line.startswith(tag + " "):
                return line[len(tag) + 1:].strip()
        raise LaunchError(f"{self.name} printed no {tag} line within {timeout_s:g} s")

    def read_port(self, tag: str) -> int:
        value = self.read_tag(tag)
        if not value.isdigit():
            raise LaunchError(f"{self.name}: unparseable {tag} line {value!r}")
        return int(value)

    def poll(self) -> int | None:
        return self.proc.poll()

    def stop(self, grace_s: float = STOP_GRACE_S) -> int:
        """SIGINT, then SIGTERM, then SIGKILL, each after ``grace_s``; returns the exit code."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.proc.poll() is not None:
                break
            self.proc.send_signal(sig)
            try:
                self.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                print(f"{self.name} (pid {self.pid}) ignored {sig.name}", file=sys.stderr)
        self.proc.wait()
        for reader in self._readers:
            reader.join(timeout=1.0)
        return self.proc.returncode


@dataclass
class RunConfig:
    controller: str = "smc"
    depth_m: float = 2.0
    duration_s: float = 60.0
    realtime: bool = False
    rate_hz: float = 50.0
    vehicle: str | None = None
    log_dir: str = "logs"
    paper: bool = False                     # ideal fins (the SITL's --paper and the autopilot's FIN_LIMIT 0)
    params: dict[str, float] = field(default_factory=dict)  # extra autopilot parameters, set over MAVLink
    timeout_s: float | None = None          # wall-clock bound on the whole run; None: from the duration
    echo_stderr: bool | Callable[[str], None] = True  # the children's stderr: forward, drop, or hand over
    scenario: str = "paper"                 # the label of the Trajectory records (taipan.scenarios)

    def wall_timeout_s(self) -> float:
        if self.timeout_s is not None:
            return self.timeout_s
        # Real time takes the duration itself; lockstep is normally much faster than real time, but a
        # loaded 2-core machine may slow it: allow half real-time speed, plus the process start-up.
        return 30.0 + (1.0 if self.realtime else 2.0) * self.duration_s


def sitl_argv(cfg: RunConfig, sim_port: int = 0, duration: bool = True) -> list[str]:
    argv = [sys.executable, "-m", "taipan_sitl", "--sim-port", str(sim_port), "--rate", f"{cfg.rate_hz:g}",
            "--log-dir", cfg.log_dir]
    if duration:
        argv += ["--duration", f"{cfg.duration_s:g}"]
    if cfg.vehicle:
        argv += ["--vehicle", cfg.vehicle]
    if cfg.realtime:
        argv.append("--realtime")
    if cfg.paper:
        argv.append("--paper")
    return argv


def autopilot_argv(cfg: RunConfig, sim_port: int, gcs_target: str = "none", start_when_armed: bool = True,
                   initial_depth: float | None = None) -> list[str]:
    argv = [sys.executable, "-m", "autopilot", "--sim-port", str(sim_port), "--gcs-port", "0",
            "--gcs-target", gcs_target, "--rate", f"{cfg.rate_hz:g}", "--log-dir", cfg.log_dir]
    for name, value in vehicle_params(cfg.vehicle).items():
        argv += ["--param", f"{name}={value!r}"]
    if initial_depth is not None:
        argv += ["--depth", f"{initial_depth:g}"]
    if cfg.realtime:
        argv.append("--realtime")
    if start_when_armed:
        argv.append("--start-when-armed")
    return argv


def controller_number(name: str) -> int:
    """The autopilot's CTRL_TYPE value for a controller name (its parameter table is the authority)."""
    from autopilot.params import CONTROLLER_NAMES
    if name not in CONTROLLER_NAMES:
        raise LaunchError(f"unknown controller {name!r}; the autopilot knows {', '.join(CONTROLLER_NAMES)}")
    return CONTROLLER_NAMES.index(name)


def vehicle_params(vehicle: str | None) -> dict[str, float]:
    """The autopilot parameters that must agree with the simulated vehicle: the fin and propeller scales
    of HIL_ACTUATOR_CONTROLS, and the trim the speed hold starts from (as `taipan.inprocess` uses it).
    They are given on the autopilot's command line, as a vehicle's frame parameters are set at build."""
    from taipan_sitl.model import TaipanModel
    from taipan_sitl.vehicle import DEFAULT_VEHICLE, VehicleError, load_vehicle
    try:
        model = TaipanModel(load_vehicle(vehicle or DEFAULT_VEHICLE))
    except VehicleError as exc:
        raise LaunchError(str(exc)) from exc
    return {"FIN_MAX_DEG": math.degrees(model.fin_max_rad), "RPM_MAX": model.rpm_max,
            "RPM_CRUISE": model.cruise_rpm, "SPD_CRUISE": model.u0}


def configure(gcs: GroundStation, cfg: RunConfig) -> None:
    """Everything the run needs, over MAVLink, arming last (the autopilot starts the simulation then)."""
    gcs.wait_heartbeat(GCS_TIMEOUT_S)
    gcs.set_param("CTRL_TYPE", controller_number(cfg.controller))
    if cfg.paper:
        gcs.set_param("FIN_LIMIT", 0)
    for name, value in cfg.params.items():
        gcs.set_param(name, value)
    # sigma, u, z_ref at every control tick, so the log holds the controller internals at full rate;
    # asking for twice the rate makes that robust to rounding ("faster than the control rate is sent
    # once per control tick", docs/mavlink.md).
    gcs.set_message_interval("NAMED_VALUE_FLOAT", 2 * cfg.rate_hz)
    gcs.set_mode("ALT_HOLD")
    gcs.set_depth(cfg.depth_m)
    gcs.arm()


@dataclass
class RunResult:
    config: RunConfig
    trajectory: object            # taipan.trajectory.Trajectory
    sim_time_s: float
    wall_time_s: float
    pids: dict[str, int]
    logs: dict[str, str]
    exit_codes: dict[str, int]
    reports: dict[str, str]       # each process's closing status line (stderr): frames, ticks, deadlines


class Processes:
    """The SITL and the autopilot of one run; `stop` them in any case (a context manager)."""

    def __init__(self, cfg: RunConfig, gcs_target: str = "none", start_when_armed: bool = True,
                 duration: bool = True, initial_depth: float | None = None):
        Path(cfg.log_dir).mkdir(parents=True, exist_ok=True)
        self.sitl = ManagedProcess("taipan-sitl", sitl_argv(cfg, duration=duration), cfg.echo_stderr)
        self.autopilot: ManagedProcess | None = None
        try:
            self.sim_port = self.sitl.read_port("SIM_PORT")
            self.logs = {"sitl": self.sitl.read_tag("LOG")}
            self.autopilot = ManagedProcess(
                "taipan-autopilot", autopilot_argv(cfg, self.sim_port, gcs_target, start_when_armed,
                                                   initial_depth), cfg.echo_stderr)
            self.gcs_port = self.autopilot.read_port("GCS_PORT")
            self.logs["autopilot"] = self.autopilot.read_tag("LOG")
        except BaseException:
            self.stop()
            raise

    @property
    def pids(self) -> dict[str, int]:
        return {"sitl": self.sitl.pid, "autopilot": self.autopilot.pid if self.autopilot else None}

    def dead(self) -> ManagedProcess | None:
        for process in (self.sitl, self.autopilot):
            if process is not None and process.poll() is not None:
                return process
        return None

    def stop(self) -> dict[str, int]:
        """SITL first (stopping the autopilot first would leave a lockstep SITL waiting for an answer
        until its timeout, then exiting with "autopilot stopped answering"), then the autopilot."""
        codes = {"sitl": self.sitl.stop()}  # an exited process just gives its code
        if self.autopilot is not None:
            codes["autopilot"] = self.autopilot.stop()
        return codes

    def __enter__(self) -> "Processes":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def run_sitl(cfg: RunConfig, progress=None, on_tick=None) -> RunResult:
    """One lockstep (or real-time) run through the two processes; raises `LaunchError` on any failure.

    ``progress`` (a `taipan.progress.Progress`) is updated from GCS telemetry; ``on_tick(gcs, procs)`` is
    called about every 50 ms while the simulation runs (tests use it to change a parameter mid-run).
    """
    from taipan.via_sitl import LogError, trajectory_from_logs

    started = time.monotonic()
    with Processes(cfg) as procs, GroundStation.connect(f"udpout:127.0.0.1:{procs.gcs_port}") as gcs:
        try:
            configure(gcs, cfg)
        except GcsError as exc:
            raise LaunchError(f"configuring the autopilot: {type(exc).__name__}: {exc}") from exc
        deadline = started + cfg.wall_timeout_s()
        while procs.sitl.poll() is None:
            gcs.pump(0.05)
            if progress is not None:
                progress.update(gcs.telemetry.vehicle_time_s or 0.0, gcs.telemetry.depth_m)
            if on_tick is not None:
                on_tick(gcs, procs)
            if procs.autopilot.poll() is not None:
                raise LaunchError(procs.autopilot.describe_exit() + " during the run")
            if time.monotonic() > deadline:
                raise LaunchError(f"run not finished after {cfg.wall_timeout_s():g} s wall time")
        if procs.sitl.proc.returncode != 0:
            raise LaunchError(procs.sitl.describe_exit())
        codes = procs.stop()
    wall_time_s = time.monotonic() - started
    if codes.get("autopilot") != 0:
        raise LaunchError(procs.autopilot.describe_exit() + " on SIGINT")
    try:
        trajectory = trajectory_from_logs(procs.logs["autopilot"], procs.logs["sitl"], cfg.controller,
                                          cfg.scenario)
    except LogError as exc:  # the run finished but its logs cannot be read back: a failed run, not a crash
        raise LaunchError(f"reading the run's logs: {exc}") from exc
    reports = {name: (p.stderr_tail[-1] if p.stderr_tail else "")
               for name, p in (("sitl", procs.sitl), ("autopilot", procs.autopilot))}
    return RunResult(cfg, trajectory, float(trajectory.t[-1]), wall_time_s, procs.pids, procs.logs, codes,
                     reports)


# --- the `taipan run` and `taipan up` commands -------------------------------------------------------

def _config_from_args(args) -> RunConfig:
    params = {}
    for item in args.param or ():
        name, sep, value = item.partition("=")
        try:
            params[name] = float(value)
        except ValueError:
            sep = ""
        if not sep or not math.isfinite(params.get(name, math.nan)):
            raise LaunchError(f"--param {item!r}: expected NAME=NUMBER")
    return RunConfig(controller=args.controller, depth_m=args.depth, duration_s=args.duration,
                     realtime=args.realtime, rate_hz=args.rate, vehicle=args.vehicle, log_dir=args.log_dir,
                     paper=args.paper, params=params, timeout_s=args.timeout,
                     scenario="paper" if args.depth == 2.0 else f"step to {args.depth:g} m")


def run_command(args) -> int:
    from taipan.compare import metrics_table
    from taipan.metrics import step_metrics
    from taipan.progress import Progress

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
    except LaunchError as exc:
        print(f"taipan run: {exc}", file=sys.stderr)
        return 1
    metrics = step_metrics(result.trajectory)
    report = {
        "controller": cfg.controller, "metrics": metrics,
        "final_depth": float(result.trajectory.z[-1]), "sim_time_s": result.sim_time_s,
        "wall_time_s": result.wall_time_s, "processes": result.pids, "logs": result.logs,
        "reports": result.reports,
        "realtime": cfg.realtime, "rate_hz": cfg.rate_hz, "depth_setpoint": cfg.depth_m,
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(metrics_table([(cfg.controller, metrics)]))
        print(f"final depth {report['final_depth']:.3f} m after {result.sim_time_s:.2f} s simulated "
              f"in {result.wall_time_s:.2f} s wall; pids sitl {result.pids['sitl']} autopilot "
              f"{result.pids['autopilot']}")
        for name, path in result.logs.items():
            print(f"log {name}: {path}")
    return 0


class _Terminate(Exception):
    pass


def _raise_terminate(signum, frame):
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # shutting down now: a second Ctrl-C must not cut it
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # short (Processes.stop escalates on its own)
    raise _Terminate()


def up_command(args) -> int:
    """Keep both processes running for an interactive ground station until interrupted."""
    cfg = RunConfig(realtime=args.realtime, rate_hz=args.rate, vehicle=args.vehicle, log_dir=args.log_dir)
    target = f"127.0.0.1:{args.gcs_port}"
    # Both signals explicitly: a shell starts background jobs with SIGINT ignored, and Python then never
    # raises KeyboardInterrupt, so `kill -INT` would not stop us.
    previous = {sig: signal.signal(sig, _raise_terminate) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        # Lockstep runs as fast as the machine allows, so it waits for the arm command before simulating;
        # real time starts at once, so a ground station sees live telemetry straight away.
        with Processes(cfg, gcs_target=target, start_when_armed=not args.realtime, duration=False,
                       initial_depth=args.depth) as procs:
            print(f"taipan-sitl pid {procs.sitl.pid} (sim port {procs.sim_port}), taipan-autopilot pid "
                  f"{procs.autopilot.pid}: telemetry to udp {target}, commands on udp "
                  f"127.0.0.1:{procs.gcs_port}", flush=True)
            print(f"connect: mavproxy.py --master=udp:{target}   or   taipan-gcs --connect udp:{target} "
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
        return 1
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def register(subparsers) -> None:
    run = subparsers.add_parser("run", help="one depth-hold run through the SITL and autopilot processes",
                                description="Start taipan-sitl and taipan-autopilot on free loopback "
                                "ports, configure the autopilot over MAVLink, run for --duration "
                                "simulated seconds, and print the metrics of `taipan compare`.")
    from autopilot.params import CONTROLLER_NAMES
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
    _common_options(up)
    up.set_defaults(func=up_command)


def _common_options(parser) -> None:
    parser.add_argument("--realtime", action="store_true", help="wall-clock paced instead of lockstep")
    parser.add_argument("--rate", type=float, default=50.0, help="control rate, Hz (default 50)")
    from taipan_sitl.vehicle import DEFAULT_VEHICLE
    parser.add_argument("--vehicle", default=None,
                        help=f"vehicle file name or path (default: {DEFAULT_VEHICLE}, the paper-calibrated one)")
    parser.add_argument("--log-dir", default="logs", help="where the MCAP logs go (default logs/)")
