"""`taipan-gcs`: a command-line ground station on the `groundstation.client` library.

    taipan-gcs [--connect udp:127.0.0.1:14550] [--timeout 5] COMMAND ...
      depth 2.0 [--frame local|global]       depth setpoint, m positive down
      param get NAME | param set NAME VALUE | param list
      arm [--force] | disarm [--force]
      mode ALT_HOLD                           an ArduSub mode name
      watch [--duration S] [--period S]       live depth, pitch, fins, mode, link health
      profile FILE.csv [--clock vehicle|wall] (time s, depth m) rows, sent at their times
      mission upload FILE                     a QGC .plan or a QGC WPL 110 waypoint file (MAVProxy's)
      mission download [FILE]                 print the vehicle's mission (WPL), or write FILE (.plan or WPL)
      mission clear                           remove the vehicle's mission
      keygen FILE [--force] [--passphrase W]  a new MAVLink 2 signing key (32 random bytes, mode 0600)

`--key FILE` signs every frame with that key (the autopilot's --signing-key) and hears only signed ones.

Exit codes (also in docs/usage.md): 0 ok, 1 other failure (e.g. cannot open the port), 2 bad input
(refused locally, or an unknown parameter), 3 timeout (no heartbeat or no answer after retries),
4 denied by the vehicle, 5 unsupported by the vehicle, 130 interrupted.
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import math
import os
import sys

from taipan_link.cli_args import OneLineParser, finite_number, number_in, positive_seconds, signing_key_file
from taipan_link.endpoint.udp import SIGNING_KEY_LEN, load_signing_key
from taipan_link.user_files import read_text
from groundstation.client import (
    VEHICLE_MODES, BadInput, CommandDenied, GcsError, GroundStation, LinkTimeout, MAX_DEPTH_M, Telemetry,
    UnknownParameter, Unsupported,
)
from groundstation.mission_files import plan_text, read_mission, wpl_text

EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT, EXIT_TIMEOUT, EXIT_DENIED, EXIT_UNSUPPORTED = 0, 1, 2, 3, 4, 5
EXIT_INTERRUPTED = 130
EXIT_CODES = [  # most specific first: BadInput is also a ValueError
    (BadInput, EXIT_BAD_INPUT), (UnknownParameter, EXIT_BAD_INPUT), (LinkTimeout, EXIT_TIMEOUT),
    (CommandDenied, EXIT_DENIED), (Unsupported, EXIT_UNSUPPORTED), (GcsError, EXIT_FAILURE),
]

# Rates `watch` asks for: enough for a readable live view without flooding a slow link.
WATCH_RATES_HZ = {"ATTITUDE": 10, "LOCAL_POSITION_NED": 10, "SERVO_OUTPUT_RAW": 5, "SYS_STATUS": 1}


def build_parser() -> argparse.ArgumentParser:
    # Every usage error one line naming the flag, exit 2 (EXIT_BAD_INPUT), before any socket opens.
    parser = OneLineParser(prog="taipan-gcs", description="Command-line MAVLink ground station "
                                     "for the TAIPAN autopilot (or any ArduSub-like vehicle).")
    parser.add_argument("--connect", default="udp:127.0.0.1:14550", metavar="URL",
                        help="udp:HOST:PORT listens where the vehicle sends telemetry (default "
                        "udp:127.0.0.1:14550); udpout:HOST:PORT sends to a vehicle listening there")
    parser.add_argument("--timeout", type=positive_seconds, default=5.0, metavar="S",
                        help="seconds to wait for the vehicle's first heartbeat (default 5)")
    parser.add_argument("--key", type=signing_key_file, metavar="FILE", default=None,
                        help="MAVLink 2 signing key file (taipan-gcs keygen): sign every frame with it")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    keygen = commands.add_parser("keygen", help="write a new signing key: 32 random bytes, mode 0600")
    keygen.add_argument("file")
    keygen.add_argument("--force", action="store_true", help="overwrite an existing file")
    keygen.add_argument("--passphrase", metavar="WORD", default=None,
                        help="derive the key as sha256(WORD), as MAVProxy's `signing key WORD` does, instead of "
                        "drawing it at random")

    depth = commands.add_parser("depth", help="send a depth setpoint (m, positive down)")
    depth.add_argument("depth_m", type=number_in(0.0, MAX_DEPTH_M, "m"))
    depth.add_argument("--frame", choices=("local", "global"), default="local",
                       help="SET_POSITION_TARGET_LOCAL_NED (z = depth) or _GLOBAL_INT (alt = -depth)")

    param = commands.add_parser("param", help="get, set or list parameters")
    actions = param.add_subparsers(dest="action", metavar="ACTION", required=True)
    actions.add_parser("get", help="read one parameter").add_argument("name")
    setter = actions.add_parser("set", help="write one parameter")
    setter.add_argument("name")
    setter.add_argument("value", type=finite_number)
    actions.add_parser("list", help="every parameter")

    for name in ("arm", "disarm"):
        cmd = commands.add_parser(name, help=f"{name} the vehicle")
        cmd.add_argument("--force", action="store_true", help="override the vehicle's checks")

    mode = commands.add_parser("mode", help=f"set the flight mode ({', '.join(VEHICLE_MODES)})")
    mode.add_argument("name", type=str.upper, choices=VEHICLE_MODES)

    watch = commands.add_parser("watch", help="live view of depth, pitch, fins, mode and link health")
    watch.add_argument("--duration", type=positive_seconds, default=None, metavar="S", help="stop after S seconds")
    watch.add_argument("--period", type=positive_seconds, default=0.2, metavar="S", help="refresh period (0.2 s)")

    profile = commands.add_parser("profile", help="follow a depth profile from a CSV of (time s, depth m)")
    profile.add_argument("file")
    profile.add_argument("--clock", choices=("vehicle", "wall"), default="vehicle",
                         help="time base of the CSV: the vehicle's reported time (simulation time under "
                         "SITL, the default) or the wall clock")
    profile.add_argument("--frame", choices=("local", "global"), default="local")

    mission = commands.add_parser("mission", help="upload, download or clear the vehicle's mission")
    steps = mission.add_subparsers(dest="action", metavar="ACTION", required=True)
    steps.add_parser("upload", help="send a QGC .plan or WPL 110 file").add_argument("file")
    down = steps.add_parser("download", help="read the mission: printed as WPL 110, or written to FILE")
    down.add_argument("file", nargs="?", default=None,
                      help="where to write it: a .plan file, or else a WPL 110 file")
    steps.add_parser("clear", help="remove every mission item")
    return parser


def write_mission(path: str, items) -> None:
    text = plan_text(items) if path.endswith(".plan") else wpl_text(items)
    try:
        with open(path, "w", encoding="utf-8") as handle:
            handle.write(text)
    except OSError as exc:
        raise BadInput(f"cannot write {path}: {exc.strerror}") from None


def read_profile(path: str) -> list[tuple[float, float]]:
    """(time s, depth m) rows from a CSV, an optional header first; `BadInput` naming the bad line."""
    try:   # a regular file, capped, UTF-8
        rows = list(csv.reader(read_text(path, "profile").splitlines()))
    except (ValueError, csv.Error) as exc:
        raise BadInput(str(exc)) from None
    points: list[tuple[float, float]] = []
    header_allowed = True  # the first non-comment row may name the columns
    for line_number, row in enumerate(rows, start=1):
        if not row or all(not cell.strip() for cell in row) or row[0].lstrip().startswith("#"):
            continue
        if len(row) != 2:
            raise BadInput(f"{path}:{line_number}: expected 2 columns (time, depth), got {len(row)}")
        try:
            t, depth = float(row[0]), float(row[1])
        except ValueError:
            if header_allowed:
                header_allowed = False
                continue
            raise BadInput(f"{path}:{line_number}: not numbers: {row}") from None
        header_allowed = False
        if not (math.isfinite(t) and math.isfinite(depth)):
            raise BadInput(f"{path}:{line_number}: time and depth must be finite")
        if t < 0 or (points and t < points[-1][0]):
            raise BadInput(f"{path}:{line_number}: times must start at >= 0 and never decrease")
        if not 0.0 <= depth <= MAX_DEPTH_M:
            raise BadInput(f"{path}:{line_number}: depth {depth} m outside 0..{MAX_DEPTH_M:g} m")
        points.append((t, depth))
    if not points:
        raise BadInput(f"{path}: no (time, depth) rows")
    return points


def format_telemetry(t: Telemetry, now: float, fin_max_deg: float | None = None) -> str:
    """One readable line of the vehicle's state and link health.

    Fins come from SERVO_OUTPUT_RAW (1500 + 500 x delta / FIN_MAX us, docs/mavlink.md): in degrees when
    FIN_MAX_DEG is known, else as the fraction of the fin limit.
    """
    def num(value, fmt, scale=1.0):
        return "--" if value is None else format(value * scale, fmt)
    age = t.heartbeat_age_s(now)
    link = "NO LINK" if age is None else (f"hb {age:.1f}s ago" + (" STALE" if age > 3.0 else ""))
    armed = {None: "?", True: "ARMED", False: "disarmed"}[t.armed]
    if len(t.servo_raw) >= 2:
        stern, rudder = ((pwm - 1500) / 500.0 for pwm in t.servo_raw[:2])
        scale, unit = (fin_max_deg, " deg") if fin_max_deg else (1.0, " of limit")
        fins = f"stern {stern * scale:+5.1f} rudder {rudder * scale:+5.1f}{unit}"
    else:
        fins = "fins --"
    named = " ".join(f"{name} {value:+.3f}" for name, value in sorted(t.named.items()))
    return (f"t {num(t.vehicle_time_s, '7.2f')} s | {t.mode or '?':<9} {armed:<8} | depth "
            f"{num(t.depth_m, '6.2f')} m | pitch {num(t.pitch_rad, '+6.1f', 180 / math.pi)} deg | "
            f"{fins} | {named} | {link}, {t.received} msgs, {t.lost} lost")


def run_watch(gcs: GroundStation, duration_s: float | None, period_s: float, out=sys.stdout) -> None:
    for message, rate in WATCH_RATES_HZ.items():
        try:
            gcs.set_message_interval(message, rate)
        except (Unsupported, CommandDenied) as exc:  # a vehicle may fix its own rates; still watch
            print(f"note: {exc}", file=sys.stderr)
    try:
        fin_max_deg = gcs.get_param("FIN_MAX_DEG")
    except GcsError:  # another vehicle: show the fins as a fraction of their limit
        fin_max_deg = None
    live = out.isatty()
    for telemetry in gcs.stream(duration_s=duration_s, period_s=period_s):
        line = format_telemetry(telemetry, gcs.clock(), fin_max_deg)
        out.write(("\r\x1b[K" + line) if live else line + "\n")
        out.flush()
    if live:
        out.write("\n")


def run_profile(gcs: GroundStation, points, clock: str, frame: str, stall_s: float, out=sys.stdout) -> None:
    """Send each setpoint when the chosen clock reaches its time (relative to the profile's start)."""
    def now() -> float | None:
        return gcs.telemetry.vehicle_time_s if clock == "vehicle" else gcs.clock()

    def time_s() -> float:
        t = now()
        assert t is not None      # the vehicle's time, once it came, stays (its last telemetry's)
        return t

    deadline = gcs.clock() + stall_s
    while now() is None:  # the vehicle's time comes with its telemetry
        if gcs.clock() > deadline:
            raise LinkTimeout(f"no vehicle time (ATTITUDE/LOCAL_POSITION_NED) within {stall_s:g} s")
        gcs.pump(0.05)
    start, last_seen, last_progress = time_s(), time_s(), gcs.clock()
    for t, depth in points:
        while time_s() - start < t:
            gcs.pump(0.02)
            if time_s() != last_seen:
                last_seen, last_progress = time_s(), gcs.clock()
            elif gcs.clock() - last_progress > stall_s:
                raise LinkTimeout(f"{clock} time stopped advancing for {stall_s:g} s")
        gcs.set_depth(depth, frame=frame)
        print(f"t {time_s() - start:8.2f} s  depth setpoint {depth:.2f} m", file=out, flush=True)


def keygen(path: str, force: bool, passphrase: str | None = None) -> None:
    """32 bytes from the OS's CSPRNG (or MAVProxy's sha256 of a passphrase), written to a file only its
    owner can read."""
    if passphrase is not None and (not passphrase or not passphrase.isascii()):
        raise BadInput("--passphrase must be non-empty ASCII (MAVProxy encodes it as ASCII)")
    key = os.urandom(SIGNING_KEY_LEN) if passphrase is None else hashlib.sha256(passphrase.encode()).digest()
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if force else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise BadInput(f"{path} exists: not overwritten (--force to replace the key)") from None
    except OSError as exc:   # a path the user gave that cannot hold the key: bad input, exit 2
        raise BadInput(f"cannot write {path}: {exc.strerror}") from None
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), 0o600)   # an existing file replaced with --force keeps no wider mode
            f.write(key)
    except OSError as exc:   # /dev/full, a disk full: said, not a traceback
        raise BadInput(f"cannot write {path}: {exc.strerror}") from None
    print(f"signing key written to {path} (keep it secret; give it to taipan-autopilot --signing-key)")


def execute(args, gcs: GroundStation) -> None:
    if args.command == "depth":
        gcs.set_depth(args.depth_m, frame=args.frame)
        print(f"depth setpoint {args.depth_m:g} m sent ({args.frame} frame)")
    elif args.command == "param" and args.action == "get":
        print(f"{args.name} = {gcs.get_param(args.name):g}")
    elif args.command == "param" and args.action == "set":
        print(f"{args.name} = {gcs.set_param(args.name, args.value):g}")
    elif args.command == "param":
        for name, value in gcs.list_params().items():
            print(f"{name:<16} {value:g}")
    elif args.command in ("arm", "disarm"):
        getattr(gcs, args.command)(force=args.force)
        print(f"{args.command}ed")
    elif args.command == "mode":
        gcs.set_mode(args.name)
        print(f"mode {args.name.upper()}")
    elif args.command == "watch":
        run_watch(gcs, args.duration, args.period)
    elif args.command == "profile":
        run_profile(gcs, read_profile(args.file), args.clock, args.frame, stall_s=args.timeout)
    elif args.command == "mission" and args.action == "upload":
        items = read_mission(args.file)
        gcs.upload_mission(items)
        print(f"mission: {len(items)} items uploaded (home and {len(items) - 1} more)")
    elif args.command == "mission" and args.action == "download":
        items = gcs.download_mission()
        if args.file is None:
            sys.stdout.write(wpl_text(items))
        else:
            write_mission(args.file, items)
            print(f"mission: {len(items)} items written to {args.file}")
    elif args.command == "mission":
        gcs.clear_mission()
        print("mission cleared")


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:   # a usage error (its one line is out) or --help: the code, as a return
        return int(exc.code or 0)
    try:
        if args.command == "keygen":
            keygen(args.file, args.force, args.passphrase)
            return EXIT_OK
        if args.command == "profile":
            read_profile(args.file)  # bad input fails before any connection is made
        if args.command == "mission" and args.action == "upload":
            read_mission(args.file)
        key = None
        if args.key is not None:
            try:
                key = load_signing_key(args.key)
            except ValueError as exc:
                raise BadInput(str(exc)) from None
        with GroundStation.connect(args.connect, signing_key=key) as gcs:
            gcs.wait_heartbeat(args.timeout)
            execute(args, gcs)
        sys.stdout.flush()   # here, inside the try: a reader that left shows now, not at exit
        return EXIT_OK
    except GcsError as exc:
        print(f"taipan-gcs: {type(exc).__name__}: {exc}", file=sys.stderr)
        return next(code for kind, code in EXIT_CODES if isinstance(exc, kind))
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except BrokenPipeError:   # `taipan-gcs telemetry | head`: the reader left; quiet, as taipan's CLI
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
