"""One run of the simulator and the autopilot as two OS processes on loopback (`taipan run`'s code).

Start `taipan-sitl` (it waits for its autopilot) and `taipan-autopilot` (`--start-when-armed`: it answers
the GCS at once but contacts the SITL only once armed), configure the autopilot through the
ground-station library exactly as a person would from MAVProxy (controller parameter, ALT_HOLD, depth
setpoint, and arming last), so the simulation's first frame already sees the final configuration: that
is what makes two lockstep runs identical (docs/mavlink.md "Deterministic start"). The SITL stops itself
at the duration in simulation seconds; the autopilot is then stopped with SIGINT, and the trajectory is
read back from the logs (taipan.launch.run_logs). Meanwhile the launcher keeps the GCS link alive (its 1 Hz
heartbeat: the autopilot's GCS failsafe) and hears only the little telemetry it asked for.
"""
from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from autopilot.protocol.telemetry import STREAMS
from groundstation.client import GcsError, GroundStation
from taipan.launch.laws import controller_number, law_name, law_source
from taipan.launch.processes import LaunchError, Processes, free_udp_port, place_pair
from taipan.launch.vehicle_setup import designed_param_file, vehicle_params
from taipan_link.endpoint.udp import load_signing_key
from taipan_sitl.files.world import WorldError, load_world

if TYPE_CHECKING:
    from taipan.trajectory import Trajectory

GCS_TIMEOUT_S = 10.0      # first heartbeat from the autopilot
# What the launcher needs of the GCS link during a run: the autopilot's HEARTBEAT (it is alive) and
# LOCAL_POSITION_NED (vehicle time and depth, for the progress line and `on_tick`), at their default rates;
# DEBUG_FLOAT_ARRAY (the law's internals, autopilot.protocol.telemetry.LAW_VALUES) is sent at every tick for
# the autopilot's log (the trajectory's sigma, u, z_ref) but read from the log, not here; ATTITUDE likewise,
# for the pitch the Foxglove layout plots (foxglove/taipan-depth.json). Every other stream is turned off
# (MAV_CMD_SET_MESSAGE_INTERVAL, interval -1), NAMED_VALUE_FLOAT too: the array holds its four values.
KEPT_STREAMS = ("HEARTBEAT", "LOCAL_POSITION_NED", "DEBUG_FLOAT_ARRAY", "ATTITUDE")
QUIET_STREAMS = tuple(name for name, (interval, _) in STREAMS.items()
                      if interval is not None and name not in KEPT_STREAMS)
PUMP_PERIOD_S = 0.05      # the launcher looks at the processes and the GCS link this often during a run


@dataclass
class RunConfig:
    controller: str = "smc"
    depth_m: float = 2.0
    duration_s: float = 60.0
    realtime: bool = False
    speedup: float = 1.0                    # real time: simulated seconds per wall second (--speedup)
    pause_disarmed: bool = False            # lockstep: the SITL sends no frames while disarmed (`up`)
    system_id: int = 1                      # the autopilot's MAVLink system id on the GCS link (--sysid)
    rate_hz: float = 50.0
    vehicle: str | None = None
    log_dir: str = "logs"
    paper: bool = False                     # ideal fins (the SITL's --paper and the autopilot's FIN_LIMIT 0)
    params: dict[str, float] = field(default_factory=dict)  # extra autopilot parameters, set over MAVLink
    timeout_s: float | None = None          # wall-clock bound on the whole run; None: from the duration
    echo_stderr: bool | Callable[[str], None] = True  # the children's stderr: forward, drop, or hand over
    scenario: str = "paper"                 # the label of the Trajectory records (taipan.comparison.scenarios)
    # The simulator's world (taipan_sitl/worlds; docs/mavlink.md "Worlds"): "ideal" is the paper's.
    world: str = "realistic"
    sensors: str | None = None              # sensor suite name or path; None: the world's
    seed: int = 0                           # every random draw of the simulator
    delay_ms: float | None = None           # sensor-to-actuator delay; None: the world's
    environment: dict | None = None         # Environment field overrides (buoyancy_trim, current_ned, ...)
    hydro_scale: float = 1.0                # every hydrodynamic derivative of the plant times this
    signing_key: str | None = None          # autopilot --signing-key FILE (MAVLink 2 signing on the GCS link)
    estimator: str = "sensors"              # autopilot: "truth" (GroundTruthEstimator) or "sensors"
    faults: tuple = ()                      # taipan-sitl --fault entries (taipan_sitl.sensing.faults)
    start_depth: float = 0.0                # the vehicle's depth at start: SITL --depth, autopilot --start-depth
    place_pair: bool = True                 # lockstep: SITL, autopilot on a CPU each, writers niced (place_pair)
    # autopilot --param-file: the gains it flies. None: the vehicle's own design (taipan.design.gains),
    # written to the log folder, on any vehicle but taipan2003, whose printed gains are the autopilot's
    # defaults.
    param_file: str | None = None
    start_params: dict[str, float] = field(default_factory=dict)   # `up`: on the autopilot's command line
    param_store: str | None = None          # `up`: the autopilot's --param-store FILE
    gcs_outs: tuple = ()                    # autopilot --out HOST:PORT each: telemetry there too (`up --out`)
    home: str | None = None                 # SITL --home LAT,LON[,HEADING]; None: its default
    compiled: str = "auto"                  # SITL --compiled auto|on|off: its compiled step (same frames)

    def wall_timeout_s(self) -> float:
        if self.timeout_s is not None:
            return self.timeout_s
        # Real time takes the duration itself; lockstep is normally much faster than real time, but a
        # loaded 2-core machine may slow it: allow half real-time speed, plus the process start-up.
        return 30.0 + (1.0 / self.speedup if self.realtime else 2.0) * self.duration_s


@dataclass
class RunResult:
    config: RunConfig
    trajectory: Trajectory | None   # None: a run whose recording failed (RecordingFailed)
    sim_time_s: float
    wall_time_s: float
    pids: dict[str, int | None]
    logs: dict[str, str]
    exit_codes: dict[str, int]
    reports: dict[str, str]       # each process's closing status line (stderr): frames, ticks, deadlines
    recording_problems: list[str] = field(default_factory=list)   # what the recorders reported (empty: ok)

    @property
    def recording_ok(self) -> bool:
        return not self.recording_problems


class RecordingFailed(LaunchError):
    """The run finished but a recording failed on the way (disk full, I/O error), so its logs cannot give
    the trajectory; `problems` says what the processes reported, `result` the run without a trajectory."""

    def __init__(self, message: str, problems: list[str], result: "RunResult"):
        super().__init__(message)
        self.problems = problems
        self.result = result


def _recording_problems(procs, statustexts: list[str]) -> list[str]:
    """What the processes said of their recordings: the autopilot's STATUSTEXT (recorder.health) and the
    writers' lines on stderr (`recording to ... failed`)."""
    found = [f"autopilot STATUSTEXT: {text}" for text in statustexts]
    for name, p in (("sitl", procs.sitl), ("autopilot", procs.autopilot)):
        found += [f"{name}: {line}" for line in p.stderr_tail if line.startswith("recording") and "fail" in line]
    return list(dict.fromkeys(found))


def sitl_argv(cfg: RunConfig, sim_port: int = 0, duration: bool = True, peer_port: int | None = None) -> list[str]:
    """``peer_port``: the autopilot's sim-link port, the only address the SITL will serve."""
    argv = [sys.executable, "-m", "taipan_sitl", "--sim-port", str(sim_port), "--rate", f"{cfg.rate_hz:g}",
            "--log-dir", cfg.log_dir]
    if peer_port is not None:
        argv += ["--peer-port", str(peer_port)]
    if duration:
        argv += ["--duration", f"{cfg.duration_s:g}"]
    if cfg.vehicle:
        argv += ["--vehicle", cfg.vehicle]
    argv += pacing_flags(cfg)
    if cfg.pause_disarmed and not cfg.realtime:
        argv.append("--pause-disarmed")
    if cfg.paper:
        argv.append("--paper")
    argv += ["--world", cfg.world, "--seed", str(cfg.seed)]
    if cfg.home is not None:
        argv += ["--home", cfg.home]
    if cfg.sensors is not None:
        argv += ["--sensors", cfg.sensors]
    if cfg.delay_ms is not None:
        argv += ["--delay-ms", repr(float(cfg.delay_ms))]
    if cfg.hydro_scale != 1.0:
        argv += ["--hydro-scale", repr(float(cfg.hydro_scale))]
    for name, value in (cfg.environment or {}).items():
        argv += environment_flag(name, value)
    for fault in cfg.faults:
        argv += ["--fault", fault]
    if cfg.start_depth:
        argv += ["--depth", repr(float(cfg.start_depth))]
    if cfg.compiled != "auto":
        argv += ["--compiled", cfg.compiled]
    return argv


def pacing_flags(cfg: RunConfig) -> list[str]:
    """Both processes' pacing: nothing (lockstep), --realtime, or --speedup N (floats as repr: exact)."""
    if not cfg.realtime:
        return []
    return ["--realtime"] if cfg.speedup == 1.0 else ["--speedup", repr(float(cfg.speedup))]


# RunConfig.environment's keys (taipan_sitl.dynamics.environment.Environment fields) and taipan-sitl's flags.
ENVIRONMENT_FLAGS = {"buoyancy_trim": "--trim", "current_ned": "--current", "current_shear_ned": "--shear",
                     "external_force_body": "--force", "external_moment_body": "--moment", "waves": "--waves",
                     "water_depth": "--water-depth", "current_gm": "--gm-current", "sea_seed": "--sea-seed",
                     "fin_quantum_deg": "--fin-quantum", "fin_deadband_deg": "--fin-deadband",
                     "fin_backlash_deg": "--fin-backlash", "density_profile": "--density-profile"}


def environment_flag(name: str, value) -> list[str]:
    """taipan-sitl's flag for one Environment field override (floats as repr: exact on the way)."""
    if name == "surface":
        if not isinstance(value, bool):
            raise LaunchError(f"environment surface: {value!r} is not true or false")
        return ["--surface" if value else "--no-surface"]
    if name not in ENVIRONMENT_FLAGS:
        raise LaunchError(f"unknown environment key {name!r}; known: surface, {', '.join(ENVIRONMENT_FLAGS)}")
    if name == "sea_seed":
        return [ENVIRONMENT_FLAGS[name], str(int(value))]
    if name in ("buoyancy_trim", "water_depth", "fin_quantum_deg", "fin_deadband_deg", "fin_backlash_deg"):
        return [ENVIRONMENT_FLAGS[name], repr(float(value))]
    return [ENVIRONMENT_FLAGS[name], ",".join(repr(float(v)) for v in value)]


def autopilot_argv(cfg: RunConfig, sim_port: int, gcs_target: str = "none", start_when_armed: bool = True,
                   initial_depth: float | None = None, sim_local_port: int = 0) -> list[str]:
    """``sim_local_port``: the port its sim link binds (the SITL's ``--peer-port``); 0 = ephemeral."""
    argv = [sys.executable, "-m", "autopilot", "--sim-port", str(sim_port), "--gcs-port", "0",
            "--gcs-target", gcs_target, "--rate", f"{cfg.rate_hz:g}", "--log-dir", cfg.log_dir,
            "--estimator", cfg.estimator, "--sensor-fit", sensor_fit(cfg)]
    if sim_local_port:
        argv += ["--sim-local-port", str(sim_local_port)]
    if cfg.start_depth:   # known to the launcher: the autopilot zeroes its pressure on it
        argv += ["--start-depth", repr(float(cfg.start_depth))]
    param_file = cfg.param_file or designed_param_file(cfg.vehicle, cfg.log_dir)
    if param_file:
        argv += ["--param-file", str(param_file)]
    for name, value in {**cfg.start_params, **vehicle_params(cfg.vehicle)}.items():
        argv += ["--param", f"{name}={value!r}"]
    if initial_depth is not None:
        argv += ["--depth", f"{initial_depth:g}"]
    argv += pacing_flags(cfg)
    if cfg.system_id != 1:
        argv += ["--sysid", str(cfg.system_id)]
    if start_when_armed:
        argv.append("--start-when-armed")
    source = law_source(cfg.controller)   # a user's law: loaded by the autopilot at start, CTRL_TYPE 9
    if source is not None:
        argv += ["--controller", source]
    if cfg.param_store is not None:
        argv += ["--param-store", str(Path(cfg.param_store).resolve())]
    if cfg.signing_key is not None:
        argv += ["--signing-key", cfg.signing_key]
    for out in cfg.gcs_outs:
        argv += ["--out", out]
    return argv


def sensor_fit(cfg: RunConfig) -> str:
    """The autopilot's sensor fit for the SITL's suite, as the launcher configures both sides of one
    vehicle (as it gives the autopilot the vehicle's fin and propeller scales): `exact` for the perfect
    suite (the ideal world's: the truth at the body origin), else `default`
    (autopilot.estimation.sensor_fit)."""
    try:
        suite = cfg.sensors or load_world(cfg.world).sensors
    except WorldError as exc:
        raise LaunchError(str(exc)) from exc
    return "exact" if suite == "perfect" else "default"


def start_processes(cfg: RunConfig, gcs_target: str = "none", start_when_armed: bool = True,
                    duration: bool = True, initial_depth: float | None = None, sim_relay=None) -> Processes:
    """The SITL and the autopilot of `cfg`, started and announced (ports, logs); stop them in any case.

    Each is told the other's sim-link port, so the SITL serves only this autopilot and the autopilot
    believes only this SITL (docs/mavlink.md "Sim link"). The autopilot's port is chosen here, before
    the SITL starts, since the SITL needs it at start; the SITL's too, so that an autopilot that waits
    for its arming can start with the SITL. A lockstep pair is placed on a CPU each (`cfg.place_pair`).
    ``sim_relay(sitl_port, autopilot_port) -> (sitl_peer_port, autopilot_sim_port)``: something put between
    the two on the sim link (tests/sim_relay.py holds a lockstep run between frames); the SITL serves the
    first port it returns, the autopilot sends to the second."""
    check_log_dir(cfg.log_dir)
    peer_port = free_udp_port()
    sim_port = free_udp_port()
    while sim_port == peer_port:
        sim_port = free_udp_port()
    sitl_peer, autopilot_to = (peer_port, sim_port) if sim_relay is None else sim_relay(sim_port, peer_port)
    procs = Processes(sitl_argv(cfg, sim_port, duration=duration, peer_port=sitl_peer),
                      autopilot_argv(cfg, autopilot_to, gcs_target, start_when_armed, initial_depth,
                                     sim_local_port=peer_port),
                      sim_port, cfg.echo_stderr, at_once=start_when_armed or cfg.realtime)
    if cfg.place_pair and not cfg.realtime:
        # Not in real time: a pinned SITL cannot move off a busy CPU when its frame is due (measured:
        # the answer comes sooner, but the frames' period error at p99 doubled, benchmarks/README.md).
        assert procs.autopilot is not None      # Processes started both
        place_pair(procs.sitl.pid, procs.autopilot.pid)
    return procs


class LogDirError(LaunchError):
    """--log-dir cannot hold the logs (under a regular file, not writable): a usage error, exit 2."""


def check_log_dir(log_dir: str) -> None:
    """Create `log_dir` and make sure a file can be created in it, before any process starts, so that
    a bad --log-dir is one clear line and not a process's exit during the start-up."""
    try:
        Path(log_dir).mkdir(parents=True, exist_ok=True)
        if not os.access(log_dir, os.W_OK | os.X_OK):
            raise PermissionError(13, "Permission denied", log_dir)
    except OSError as exc:
        raise LogDirError(f"--log-dir {log_dir}: {exc.strerror or exc}") from None


def configure(gcs: GroundStation, cfg: RunConfig) -> None:
    """Everything the run needs, over MAVLink, arming last (the autopilot starts the simulation then),
    and of the GCS telemetry only the streams the run needs (KEPT_STREAMS)."""
    gcs.wait_heartbeat(GCS_TIMEOUT_S)
    gcs.set_param("CTRL_TYPE", controller_number(cfg.controller))
    if cfg.paper:
        gcs.set_param("FIN_LIMIT", 0)
    for name, value in cfg.params.items():
        gcs.set_param(name, value)
    # sigma, u, z_ref at every control tick, so the log holds the controller internals at full rate;
    # asking for twice the rate makes that robust to rounding ("faster than the control rate is sent
    # once per control tick", docs/mavlink.md).
    gcs.set_message_interval("DEBUG_FLOAT_ARRAY", 2 * cfg.rate_hz)
    # Lockstep streams run on simulation time, tens of times faster than the wall clock: whatever the run
    # does not need would cost the autopilot, its recorder and this process for nothing. Set before
    # arming, so the autopilot's log is the same on every run.
    for name in QUIET_STREAMS:
        gcs.set_message_interval(name, 0)
    gcs.set_mode("ALT_HOLD")
    gcs.set_depth(cfg.depth_m)
    gcs.arm()


def run_sitl(cfg: RunConfig, progress=None, on_tick=None, sim_relay=None) -> RunResult:
    """One lockstep (or real-time) run through the two processes; raises `LaunchError` on any failure.

    ``progress`` (a `taipan.progress.Progress` over the duration in simulated seconds) is updated from GCS
    telemetry; ``on_tick(gcs, procs)`` is
    called about every 50 ms while the simulation runs (tests use it to change a parameter mid-run);
    ``sim_relay``: as in `start_processes`.
    """
    started = time.monotonic()
    try:
        key = None if cfg.signing_key is None else load_signing_key(cfg.signing_key)
    except ValueError as exc:
        raise LaunchError(str(exc)) from None
    with start_processes(cfg, sim_relay=sim_relay) as procs, \
            GroundStation.connect(f"udpout:127.0.0.1:{procs.gcs_port}", signing_key=key) as gcs:
        assert procs.autopilot is not None      # Processes started both
        try:
            configure(gcs, cfg)
        except GcsError as exc:
            raise LaunchError(f"configuring the autopilot: {type(exc).__name__}: {exc}") from exc
        deadline = started + cfg.wall_timeout_s()
        if progress is not None:
            progress.begin()   # armed: the simulation starts now
        statustexts: list[str] = []
        gcs.ignore("DEBUG_FLOAT_ARRAY")
        while procs.sitl.poll() is None:
            # Sleep, then take what has come: waiting on the socket would wake for every datagram. What
            # overflows the socket's buffer meanwhile is dropped by the kernel (the heartbeat and the
            # position come again; a command's answer, in `on_tick`, is waited for actively).
            time.sleep(PUMP_PERIOD_S)
            gcs.pump(0.0)
            text = gcs.telemetry.statustext
            if text and text.startswith("recording") and not any(t.startswith(text) for t in statustexts):
                # A long STATUSTEXT arrives in chunks: keep the whole text, not each prefix of it.
                statustexts[:] = [t for t in statustexts if not text.startswith(t)] + [text]
            if progress is not None:
                depth = gcs.telemetry.depth_m
                progress.update(min(gcs.telemetry.vehicle_time_s or 0.0, cfg.duration_s),
                                detail="depth   --   m" if depth is None else f"depth {depth:6.2f} m")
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
    reports = {name: (p.stderr_tail[-1] if p.stderr_tail else "")
               for name, p in (("sitl", procs.sitl), ("autopilot", procs.autopilot))}
    problems = _recording_problems(procs, statustexts)
    # Imported once the run is over: the log reader and its numpy are not needed before, and the run's
    # first step comes that much sooner.
    from taipan.launch.run_logs import LogError, trajectory_from_logs
    try:
        trajectory = trajectory_from_logs(procs.logs["autopilot"], procs.logs["sitl"], law_name(cfg.controller),
                                          cfg.scenario)
    except LogError as exc:  # the run finished but its logs cannot be read back: a failed run, not a crash
        if problems:
            raise RecordingFailed(f"the recording failed during the run ({problems[0]}); its logs give no "
                                  "trajectory", problems,
                                  RunResult(cfg, None, math.nan, wall_time_s, procs.pids, procs.logs, codes,
                                            reports, problems)) from exc
        raise LaunchError(f"reading the run's logs: {exc}") from exc
    return RunResult(cfg, trajectory, float(trajectory.t[-1]), wall_time_s, procs.pids, procs.logs, codes,
                     reports, problems)
