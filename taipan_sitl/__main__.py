"""`taipan-sitl` (also `python -m taipan_sitl`): the TAIPAN simulator on a UDP sim link.

Flags and exit codes: docs/mavlink.md "Processes, ports and flags".
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import signal
import sys

from taipan_link.recording.recorder import DEFAULT_LOG_DIR, RecordingError, open_process_log, software_metadata
from taipan_link.endpoint.udp import LinkError, MavlinkUdpLink
from taipan_sitl.batch.compiled_step import AUTO_MIN_PERIODS as COMPILED_AUTO_MIN_PERIODS
from taipan_sitl.sensing.faults import FaultError, Faults, parse_schedule
from taipan_sitl.dynamics.model import TaipanModel
from taipan_link.cli_args import home_position
from taipan_sitl.process import (COMPONENT_ID, EXIT_USAGE, ORIGIN, SPEEDUP_MAX, SPEEDUP_MIN, SYSTEM_ID, Sitl,
                                 check_speedup, home_args)
from taipan_sitl.run_record import SitlRunRecord, WorldRecord
from taipan_sitl.sensing.sensors import SensorError, SensorSuite, load_sensors
from taipan_sitl.files.vehicle import DEFAULT_VEHICLE, Vehicle, VehicleError, load_vehicle, scale_hydrodynamics
from taipan_sitl.files.world import DEFAULT_WORLD, WorldError, check_delay_ms, delay_frames, load_world

MIN_RATE_HZ, MAX_RATE_HZ = 1.0, 1000.0  # 10-500 Hz is the supported, tested range (docs/mavlink.md)
# The flags that override one Environment field of the world each.
ENVIRONMENT_FLAGS = {"trim": "buoyancy_trim", "current": "current_ned", "shear": "current_shear_ned",
                     "force": "external_force_body", "moment": "external_moment_body", "surface": "surface",
                     "waves": "waves", "water_depth": "water_depth", "gm_current": "current_gm",
                     "sea_seed": "sea_seed", "fin_quantum": "fin_quantum_deg", "fin_deadband": "fin_deadband_deg",
                     "fin_backlash": "fin_backlash_deg", "density_profile": "density_profile"}


def _vector(text: str) -> tuple[float, float, float]:
    """'a,b,c' -> three finite floats (argparse turns the ValueError into a usage error naming the flag)."""
    parts = text.split(",")
    values = tuple(float(p) for p in parts)        # ValueError on a non-number
    if len(values) != 3 or not all(map(math.isfinite, values)):
        raise ValueError(text)
    return values


_vector.__name__ = "three comma-separated finite numbers"   # argparse names the type in its error


def _four(text: str) -> tuple[float, float, float, float]:
    values = tuple(float(p) for p in text.split(","))
    if len(values) != 4 or not all(map(math.isfinite, values)):
        raise ValueError(text)
    return values


_four.__name__ = "four comma-separated finite numbers"


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        """One line naming the flag (the whole usage is in --help), exit code 2."""
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see --help)\n")


def parse_args(argv):
    p = _Parser(prog="taipan-sitl", description="TAIPAN AUV simulator (MAVLink sim link, "
                                "PX4 simulator protocol over UDP). See docs/mavlink.md.")
    p.add_argument("--vehicle", default=DEFAULT_VEHICLE, help="vehicle name or .toml path (default %(default)s)")
    p.add_argument("--sim-port", type=int, default=4560, help="UDP port to bind on 127.0.0.1; 0 = ephemeral")
    p.add_argument("--peer-port", type=int, default=None, metavar="PORT",
                   help="the autopilot's sim-link port on 127.0.0.1: serve only that address (the launcher "
                   "gives it); without it, the first address that talks is served (a warning)")
    p.add_argument("--rate", type=float, default=50.0, help="frame rate in Hz (default %(default)s)")
    pacing = p.add_mutually_exclusive_group()
    pacing.add_argument("--realtime", action="store_true",
                        help="pace frames by the wall clock, --speedup 1 (default: lockstep)")
    pacing.add_argument("--speedup", type=float, default=None, metavar="N",
                        help=f"pace frames by the wall clock, N simulated seconds per wall second "
                        f"({SPEEDUP_MIN:g}..{SPEEDUP_MAX:g}; default: lockstep)")
    p.add_argument("--pause-disarmed", action="store_true",
                   help="lockstep: send no frames while the autopilot's answers say disarmed (default: "
                   "simulate whatever the autopilot says)")
    p.add_argument("--duration", type=float, default=None, help="stop at this simulation time (s)")
    p.add_argument("--timeout", type=float, default=5.0,
                   help="wall seconds without an answer before the autopilot counts as lost (default %(default)s)")
    p.add_argument("--paper", action="store_true",
                   help="paper mode: ideal fins (no limit, no rate limit, no lag), values beyond +-1 accepted")
    p.add_argument("--depth", type=float, default=0.0, help="initial depth in m (default %(default)s)")
    p.add_argument("--home", type=home_position, default=None, metavar="LAT,LON[,HEADING]",
                   help="where the local NED origin is, degrees, and the initial heading from north (default "
                   f"{ORIGIN[0]:g},{ORIGIN[1]:g},0: the Gulf of Lion off Palavas, near Montpellier)")
    w = p.add_argument_group("world", "the environment, sensors and latency (docs/mavlink.md \"Worlds\")")
    w.add_argument("--world", default=DEFAULT_WORLD,
                   help="world name (ideal, realistic) or .toml path (default %(default)s)")
    w.add_argument("--sensors", default=None, help="sensor suite name or .toml path (default: the world's)")
    w.add_argument("--seed", type=int, default=0, help="seed of every random draw (default %(default)s)")
    w.add_argument("--delay-ms", type=float, default=None, metavar="MS",
                   help="sensor-to-actuator delay, rounded to whole frames (default: the world's)")
    w.add_argument("--trim", type=float, default=None, metavar="F",
                   help="buoyancy trim fraction, > 0 light (default: the world's)")
    for flag, what in (("current", "current at z = 0, NED m/s"), ("shear", "current shear, NED (m/s)/m"),
                       ("force", "constant body force, N"), ("moment", "constant body moment K,M,N, N m")):
        w.add_argument(f"--{flag}", type=_vector, default=None, metavar="X,Y,Z", help=f"{what} (default: the world's)")
    w.add_argument("--surface", action=argparse.BooleanOptionalAction, default=None,
                   help="model the free surface at z = 0 (default: the world's)")
    w.add_argument("--waves", type=_vector, default=None, metavar="HS,TP,FROM",
                   help="JONSWAP waves: Hs m, Tp s, coming from deg (docs/model.md §8; default: the world's)")
    w.add_argument("--water-depth", type=float, default=None, metavar="M",
                   help="water depth for the waves, m; inf: deep (default: the world's)")
    w.add_argument("--gm-current", type=_four, default=None, metavar="SN,SE,SD,TAU",
                   help="Gauss-Markov current: sigma per NED axis m/s, tau s (default: the world's)")
    w.add_argument("--density-profile", type=_four, default=None, metavar="TOP,DEEP,DEPTH,THICK",
                   help="the water's density excess over the sensor file's at the surface and below a "
                   "pycnocline (fractions), its depth and thickness, m (default: the world's)")
    w.add_argument("--sea-seed", type=int, default=None, metavar="N",
                   help="seed of the wave phases and the Gauss-Markov current (default: the world's)")
    for flag, what in (("quantum", "command resolution"), ("deadband", "servo deadband, full width"),
                       ("backlash", "linkage backlash, full width")):
        w.add_argument(f"--fin-{flag}", type=float, default=None, metavar="DEG",
                       help=f"the fins' {what}, deg (taipan_sitl.dynamics.actuators; default: the world's)")
    w.add_argument("--fault", action="append", default=[], metavar="NAME[=VALUE]@T[+DURATION]",
                   help="inject a fault (SIM_NAME = VALUE) from T s for DURATION s, after the world's "
                   "(repeatable; names and units: docs/faults.md), e.g. baro_freeze@50, fin_stuck=1@30+10")
    w.add_argument("--hydro-scale", type=float, default=1.0, metavar="S",
                   help="every hydrodynamic derivative of the plant times S (default %(default)s)")
    p.add_argument("--compiled", choices=("auto", "on", "off"), default="auto",
                   help="step the vehicle with numba's compiled form of the same step, the same bits "
                   "(docs/model.md §7): on (compiling it in the background the first time, switched in "
                   "when ready), off, or auto (the default): on for lockstep runs of --duration x --rate >= "
                   f"{COMPILED_AUTO_MIN_PERIODS} periods once the cache holds it")
    p.add_argument("--log-dir", default=DEFAULT_LOG_DIR, help="MCAP log directory (default %(default)s)")
    p.add_argument("--no-log", action="store_true", help="do not record")
    args = p.parse_args(argv)
    if args.speedup is not None:
        try:
            check_speedup(args.speedup)
        except ValueError as exc:
            p.error(f"--speedup {exc}")
        args.realtime = True
    elif args.realtime:
        args.speedup = 1.0
    if args.pause_disarmed and args.realtime:
        p.error("--pause-disarmed is for lockstep: real time runs on the wall clock whatever the arming")
    if not MIN_RATE_HZ <= args.rate <= MAX_RATE_HZ:
        p.error(f"--rate must be within [{MIN_RATE_HZ:g}, {MAX_RATE_HZ:g}] Hz")
    if not 0 <= args.sim_port <= 65535:
        p.error("--sim-port must be 0..65535")
    if args.peer_port is not None and not 0 < args.peer_port <= 65535:
        p.error("--peer-port must be 1..65535")
    if args.duration is not None and not args.duration >= 0:
        p.error("--duration must be >= 0")
    if not args.timeout > 0:
        p.error("--timeout must be > 0")
    if not 0.0 <= args.depth <= 1000.0:
        p.error("--depth must be within [0, 1000] m")
    if not 0 <= args.seed < 2**63:
        p.error("--seed must be within [0, 2^63)")
    if args.delay_ms is not None:
        try:
            check_delay_ms(args.delay_ms)
        except ValueError as exc:
            p.error(f"--delay-ms {exc}")
    if args.trim is not None and not (math.isfinite(args.trim) and args.trim > -1.0):
        p.error("--trim must be a finite fraction > -1")
    if not (math.isfinite(args.hydro_scale) and args.hydro_scale > 0.0):
        p.error("--hydro-scale must be a finite number > 0")
    try:
        parse_schedule(args.fault)
    except FaultError as exc:
        p.error(f"--fault: {exc}")
    if args.home is not None:
        args.home = tuple(float(v) for v in args.home.split(","))
    return args


def resolve_world(args, vehicle: Vehicle) -> tuple[WorldRecord, Vehicle]:
    """The world file with the command line's overrides, and the vehicle as simulated in it; ValueError
    naming the flag or the file's key."""
    world = load_world(args.world)
    overrides = {field: getattr(args, flag) for flag, field in ENVIRONMENT_FLAGS.items()
                 if getattr(args, flag) is not None}
    try:
        environment = dataclasses.replace(world.environment, **overrides)
    except ValueError as exc:
        flag = next((f for f, field in ENVIRONMENT_FLAGS.items() if str(exc).startswith(field)), "world")
        raise ValueError(f"--{flag}: {exc}") from None
    sensors = load_sensors(args.sensors or world.sensors)
    delay_ms = world.delay_ms if args.delay_ms is None else float(args.delay_ms)
    if args.hydro_scale != 1.0:
        vehicle = scale_hydrodynamics(vehicle, args.hydro_scale)
    faults = tuple(e.text() for e in parse_schedule((*world.faults, *args.fault)))
    record = WorldRecord(name=world.name, environment=environment, sensors=sensors, dvl=world.dvl,
                         delay_ms=delay_ms, delay_frames=delay_frames(delay_ms, args.rate),
                         hydro_scale=float(args.hydro_scale), faults=faults)
    return record, vehicle


def compiled_wanted(args) -> str | None:
    """What --compiled asks of this run: None (the Python step), "cached" (the compiled step if the cache
    holds it) or "compile" (compiled in the background if the cache does not hold it)."""
    if args.compiled == "on":
        return "compile"
    if args.compiled == "auto" and not args.realtime and args.duration is not None \
            and args.duration * args.rate >= COMPILED_AUTO_MIN_PERIODS:
        return "cached"
    return None


def start_compiled(args, model: TaipanModel) -> None:
    """Start loading the compiled step (in a thread: the process goes on at once) when --compiled asks."""
    wanted = compiled_wanted(args)
    if wanted is not None and model.water is None:
        model.use_compiled(compile_missing=wanted == "compile")


def compiled_report(model: TaipanModel, periods: int) -> str | None:
    step = model.compiled
    if step is None:
        return None
    if step.periods:
        return f"taipan-sitl: compiled step: {step.periods} periods integrated with it, {periods} simulated"
    return f"taipan-sitl: compiled step not used: {step.error or 'not loaded before the end'}"


def main(argv: list[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        world, vehicle = resolve_world(args, load_vehicle(args.vehicle))
        model = TaipanModel(vehicle, ideal_fins=args.paper, environment=world.environment)
    except (VehicleError, WorldError, SensorError, OSError, ValueError) as exc:
        print(f"taipan-sitl: {exc}", file=sys.stderr)
        return EXIT_USAGE
    start_compiled(args, model)   # first: numba's import overlaps the wait for the autopilot
    recorder = None
    if not args.no_log:
        record = SitlRunRecord(rate_hz=args.rate, lockstep=not args.realtime, paper=args.paper,
                               duration_s=args.duration, timeout_s=args.timeout, initial_depth=args.depth,
                               vehicle=vehicle, world=world, seed=args.seed, speedup=args.speedup or 1.0,
                               home=args.home)
        metadata = {**record.to_metadata(), "taipan.software": software_metadata()}
        try:
            recorder = open_process_log("sitl", args.log_dir, metadata, sim_log_time=not args.realtime)
        except RecordingError as exc:
            print(f"taipan-sitl: {exc}", file=sys.stderr)
            return EXIT_USAGE
    if args.peer_port is None:
        print("taipan-sitl: no --peer-port: serving the first address that talks to the sim port "
              "(a stranger talking first would be served instead of the autopilot)", file=sys.stderr, flush=True)
    peer = None if args.peer_port is None else ("127.0.0.1", args.peer_port)
    try:
        link = MavlinkUdpLink("sim", bind=("127.0.0.1", args.sim_port), remote=peer, peer=peer,
                              reply_to_sender=peer is None, source_system=SYSTEM_ID,
                              source_component=COMPONENT_ID, recorder=recorder)
    except LinkError as exc:
        print(f"taipan-sitl: {exc}", file=sys.stderr)
        if recorder:
            recorder.close()
        return EXIT_USAGE
    sitl = Sitl(model, link, rate_hz=args.rate, realtime=args.realtime, duration_s=args.duration,
                timeout_s=args.timeout, initial_depth=args.depth, recorder=recorder,
                sensors=SensorSuite(world.sensors, args.seed, world.environment.surface), dvl=world.dvl,
                delay_frames=world.delay_frames, speedup=args.speedup or 1.0,
                pause_disarmed=args.pause_disarmed, faults=Faults(parse_schedule(world.faults)),
                **home_args(args.home))

    def stop(signum, frame):
        sitl.stopping = True

    # Handlers before the port is announced: whoever reads SIM_PORT may signal at once.
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    print(f"SIM_PORT {link.port}", flush=True)
    if recorder:
        print(f"LOG {recorder.path}", flush=True)
    try:
        code = sitl.run()
    finally:
        link.close()
        if recorder:
            recorder.close()
    s = sitl.stats
    line = compiled_report(model, sitl.sim.periods)
    if line:
        print(line, file=sys.stderr, flush=True)
    print(f"taipan-sitl: t={sitl.time_usec / 1e6:.3f} s, {s.frames} frames, {s.rejected_commands} commands "
          f"rejected, {s.stale_answers} stale answers, {s.late_frames} late frames, "
          f"{link.stats.bad_datagrams} bad datagrams, {link.stats.rx_foreign} foreign datagrams",
          file=sys.stderr, flush=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
