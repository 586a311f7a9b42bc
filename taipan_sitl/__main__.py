"""`taipan-sitl` (also `python -m taipan_sitl`): the TAIPAN simulator on a UDP sim link.

Flags and exit codes: docs/mavlink.md "Processes, ports and flags".
"""
from __future__ import annotations

import argparse
import signal
import sys

from taipan_link.recorder import DEFAULT_LOG_DIR, RecordingError, open_process_log, software_metadata
from taipan_link.udp import LinkError, MavlinkUdpLink
from taipan_sitl.model import TaipanModel
from taipan_sitl.process import COMPONENT_ID, EXIT_USAGE, SYSTEM_ID, Sitl
from taipan_sitl.run_record import SitlRunRecord
from taipan_sitl.vehicle import DEFAULT_VEHICLE, VehicleError, load_vehicle

MIN_RATE_HZ, MAX_RATE_HZ = 1.0, 1000.0  # 10..500 Hz is the supported, tested range (DESIGN.md §1)


def parse_args(argv):
    p = argparse.ArgumentParser(prog="taipan-sitl", description="TAIPAN AUV simulator (MAVLink sim link, "
                                "PX4 simulator protocol over UDP). See docs/mavlink.md.")
    p.add_argument("--vehicle", default=DEFAULT_VEHICLE, help="vehicle name or .toml path (default %(default)s)")
    p.add_argument("--sim-port", type=int, default=4560, help="UDP port to bind on 127.0.0.1; 0 = ephemeral")
    p.add_argument("--rate", type=float, default=50.0, help="frame rate in Hz (default %(default)s)")
    p.add_argument("--realtime", action="store_true", help="pace frames by the wall clock (default: lockstep)")
    p.add_argument("--duration", type=float, default=None, help="stop at this simulation time (s)")
    p.add_argument("--timeout", type=float, default=5.0,
                   help="wall seconds without an answer before the autopilot counts as lost (default %(default)s)")
    p.add_argument("--paper", action="store_true",
                   help="paper mode: ideal fins (no limit, no rate limit, no lag), values beyond +-1 accepted")
    p.add_argument("--depth", type=float, default=0.0, help="initial depth in m (default %(default)s)")
    p.add_argument("--log-dir", default=DEFAULT_LOG_DIR, help="MCAP log directory (default %(default)s)")
    p.add_argument("--no-log", action="store_true", help="do not record")
    args = p.parse_args(argv)
    if not MIN_RATE_HZ <= args.rate <= MAX_RATE_HZ:
        p.error(f"--rate must be within [{MIN_RATE_HZ:g}, {MAX_RATE_HZ:g}] Hz")
    if not 0 <= args.sim_port <= 65535:
        p.error("--sim-port must be 0..65535")
    if args.duration is not None and not args.duration >= 0:
        p.error("--duration must be >= 0")
    if not args.timeout > 0:
        p.error("--timeout must be > 0")
    if not 0.0 <= args.depth <= 1000.0:
        p.error("--depth must be within [0, 1000] m")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        vehicle = load_vehicle(args.vehicle)
    except (VehicleError, OSError) as exc:
        print(f"taipan-sitl: {exc}", file=sys.stderr)
        return EXIT_USAGE
    model = TaipanModel(vehicle, ideal_fins=args.paper)
    recorder = None
    if not args.no_log:
        record = SitlRunRecord(rate_hz=args.rate, lockstep=not args.realtime, paper=args.paper,
                               duration_s=args.duration, timeout_s=args.timeout, initial_depth=args.depth,
                               vehicle=vehicle)
        metadata = {**record.to_metadata(), "taipan.software": software_metadata()}
        try:
            recorder = open_process_log("sitl", args.log_dir, metadata)
        except RecordingError as exc:
            print(f"taipan-sitl: {exc}", file=sys.stderr)
            return EXIT_USAGE
    try:
        link = MavlinkUdpLink("sim", bind=("127.0.0.1", args.sim_port), source_system=SYSTEM_ID,
                              source_component=COMPONENT_ID, recorder=recorder)
    except LinkError as exc:
        print(f"taipan-sitl: {exc}", file=sys.stderr)
        if recorder:
            recorder.close()
        return EXIT_USAGE
    sitl = Sitl(model, link, rate_hz=args.rate, realtime=args.realtime, duration_s=args.duration,
                timeout_s=args.timeout, initial_depth=args.depth, recorder=recorder)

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
    print(f"taipan-sitl: t={sitl.time_usec / 1e6:.3f} s, {s.frames} frames, {s.rejected_commands} commands "
          f"rejected, {s.stale_answers} stale answers, {s.late_frames} late frames, "
          f"{link.stats.bad_datagrams} bad datagrams", file=sys.stderr, flush=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
