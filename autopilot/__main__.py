"""`taipan-autopilot` (also `python -m autopilot`): the depth autopilot on a sim link and a GCS link.

Flags and exit codes: docs/mavlink.md "Processes, ports and flags".
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys

from autopilot.estimation import estimators
from autopilot.parameters import param_store
from autopilot.laws import user_laws
from autopilot.estimation.sensor_fit import DEFAULT_FIT, FITS
from autopilot.core import COMPONENT_ID, SIM, SYSTEM_ID, AutopilotCore
from autopilot.parameters.param_file import ParmError, read_parm
from autopilot.parameters.params import controller_names, make_param_table
from autopilot.process import AutopilotProcess
from autopilot.protocol.stations import MAX_OUTS
from autopilot.run_record import AutopilotRunRecord
from taipan_link.recording.recorder import DEFAULT_LOG_DIR, RecordingError, open_process_log, software_metadata
from autopilot.protocol.gcs import UNSIGNED_IDS
from taipan_link.endpoint import signing_state
from taipan_link.endpoint.udp import LinkError, MavlinkUdpLink, load_signing_key

EXIT_USAGE = 2
MIN_RATE_HZ, MAX_RATE_HZ = 1.0, 1000.0  # 10-500 Hz is the supported, tested range (docs/mavlink.md)
# The real-time pacing factor's range: taipan-sitl's (taipan_sitl.process.SPEEDUP_MIN/MAX, where the
# bounds are explained; the autopilot may not import the simulator, and both must accept the same N).
SPEEDUP_MIN, SPEEDUP_MAX = 0.1, 100.0


def host_port(text: str) -> tuple[str, int] | None:
    if text == "none":
        return None
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT or none, got {text!r}")
    return host, int(port)


def parse_args(argv):
    p = argparse.ArgumentParser(prog="taipan-autopilot", description="TAIPAN depth autopilot: a MAVLink "
                                "vehicle on the GCS link, PX4's simulator protocol on the sim link. "
                                "See docs/mavlink.md.")
    p.add_argument("--sim-port", type=int, default=4560, help="the SITL's UDP port on 127.0.0.1")
    p.add_argument("--sim-local-port", type=int, default=0, metavar="PORT",
                   help="UDP port the sim link binds on 127.0.0.1 (the launcher gives it to the SITL as its "
                   "--peer-port); 0 = ephemeral")
    p.add_argument("--gcs-port", type=int, default=0, help="UDP port of the GCS link; 0 = ephemeral")
    p.add_argument("--gcs-target", type=host_port, default=("127.0.0.1", 14550),
                   help="where telemetry goes until the owner GCS (SYSID_MYGCS) talks to us (default "
                   "127.0.0.1:14550; none = only answer)")
    p.add_argument("--out", type=host_port, action="append", default=[], metavar="HOST:PORT",
                   help="also send the telemetry to HOST:PORT, always (repeatable, at most "
                   f"{MAX_OUTS}); every ground station that heartbeats gets it too (docs/mavlink.md)")
    p.add_argument("--rate", type=float, default=50.0, help="control rate in Hz (default %(default)s)")
    pacing = p.add_mutually_exclusive_group()
    pacing.add_argument("--realtime", action="store_true",
                        help="wall-clock deadline scheduler, --speedup 1 (default: lockstep)")
    pacing.add_argument("--speedup", type=float, default=None, metavar="N",
                        help="wall-clock deadline scheduler at N control periods per wall period: N "
                        "simulated seconds per wall second (default: lockstep)")
    p.add_argument("--sysid", type=int, default=SYSTEM_ID, metavar="ID",
                   help="MAVLink system id on the GCS link, 1..254 (default %(default)s; the sim link keeps 1)")
    p.add_argument("--controller", default=None, metavar="NAME|module:Class|file.py:Class",
                   help="initial CTRL_TYPE: a built-in law, or your own class (loaded, CTRL_TYPE 9; "
                   "docs/controllers.md \"Your own controller\")")
    p.add_argument("--estimator", choices=estimators.NAMES, default=estimators.DEFAULT,
                   help="what the control law observes: 'sensors' = estimated from HIL_SENSOR and the DVL "
                   "(default), 'truth' = the simulator's truth ODOMETRY (the paper's scenario)")
    p.add_argument("--sensor-fit", choices=tuple(FITS), default=DEFAULT_FIT,
                   help="the sensors the 'sensors' estimator is configured for (autopilot.estimation.sensor_fit): "
                   "default = MS5837, BMI088, RM3100, DVL A50; exact = the truth at the body origin (the "
                   "ideal world's perfect sensors)")
    p.add_argument("--start-depth", type=float, default=None, metavar="M",
                   help="the vehicle's known depth at start (m), when it starts under water: the pressure "
                   "is zeroed on it (default: none; a start under water then keeps the sensor's offset, said)")
    p.add_argument("--depth", type=float, default=0.0, help="initial depth setpoint in m")
    p.add_argument("--param-file", metavar="FILE", default=None,
                   help="load parameters at start from a MAVProxy .parm file (NAME VALUE per line, # comments; "
                   "e.g. `taipan design --vehicle V --parm FILE`); --controller and --param override it")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter at start (repeatable)")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="real time only: run the loop under SCHED_FIFO priority N (1..99; needs the "
                   "privilege; default 0 = ordinary scheduling)")
    p.add_argument("--start-when-armed", action="store_true",
                   help="contact the SITL only once armed (deterministic start, docs/mavlink.md)")
    p.add_argument("--log-dir", default=DEFAULT_LOG_DIR, help="MCAP log directory (default %(default)s)")
    p.add_argument("--no-log", action="store_true", help="do not record")
    p.add_argument("--signing-key", metavar="FILE", default=None,
                   help="MAVLink 2 signing on the GCS link with this 32-byte key (taipan-gcs keygen): only "
                   "signed frames may command; telemetry is signed (docs/mavlink.md)")
    p.add_argument("--param-store", metavar="FILE", default=None,
                   help="parameters that stay (ArduPilot SITL's eeprom): read at start if FILE exists, "
                   "before --param; every accepted change rewrites it (MAVProxy .parm format)")
    p.add_argument("--list-params", action="store_true", help="print the parameter table and exit")
    args = p.parse_args(argv)
    if not MIN_RATE_HZ <= args.rate <= MAX_RATE_HZ:
        p.error(f"--rate must be within [{MIN_RATE_HZ:g}, {MAX_RATE_HZ:g}] Hz")
    if args.speedup is not None:
        if not (math.isfinite(args.speedup) and SPEEDUP_MIN <= args.speedup <= SPEEDUP_MAX):
            p.error(f"--speedup must be within [{SPEEDUP_MIN:g}, {SPEEDUP_MAX:g}]")
        args.realtime = True
    elif args.realtime:
        args.speedup = 1.0
    if not 1 <= args.sysid <= 254:
        p.error("--sysid must be 1..254 (255 is the ground stations')")
    if None in args.out or len(args.out) > MAX_OUTS:
        p.error(f"--out takes HOST:PORT, at most {MAX_OUTS} times")
    if not 0 <= args.rt_priority <= 99:
        p.error("--rt-priority must be 0..99")
    for port in (args.sim_port, args.sim_local_port, args.gcs_port):
        if not 0 <= port <= 65535:
            p.error("ports must be 0..65535")
    args.key = None
    if args.signing_key is not None:
        try:
            args.key = load_signing_key(args.signing_key)
        except ValueError as exc:
            p.error(str(exc))
    return p, args


def build_core(p: argparse.ArgumentParser, args) -> AutopilotCore:
    if args.controller is not None:
        try:   # before the table: a user law's parameters are in it
            args.controller = user_laws.load(args.controller)
        except ValueError as exc:
            p.error(str(exc))
    table = make_param_table()
    changes = {}
    if args.param_file is not None:
        try:
            changes.update(read_parm(args.param_file, known=table.names))
        except ParmError as exc:
            p.error(f"--param-file: {exc}")
    if args.param_store is not None:   # as ArduPilot's eeprom over its defaults file; --param over both
        try:
            changes.update(param_store.read(args.param_store, table.names))
            table.set_many(changes)
        except ValueError as exc:
            p.error(f"--param-store {args.param_store}: {exc}")
    if args.controller is not None:
        changes["CTRL_TYPE"] = controller_names().index(args.controller)
    for item in args.param:
        name, sep, value = item.partition("=")
        if not sep:
            p.error(f"--param {item!r}: expected NAME=VALUE")
        changes[name] = value
    try:
        table.set_many(changes)
        if args.param_store is not None:
            param_store.keep(table, args.param_store)
        return AutopilotCore(rate_hz=args.rate, lockstep=not args.realtime, depth_setpoint=args.depth,
                             start_when_armed=args.start_when_armed, table=table,
                             estimator=estimators.build(args.estimator, table.values(), fit=args.sensor_fit,
                                                        start_depth=args.start_depth), system_id=args.sysid)
    except ValueError as exc:
        p.error(str(exc))


def main(argv: list[str] | None = None) -> int:
    p, args = parse_args(sys.argv[1:] if argv is None else argv)
    core = build_core(p, args)
    if args.list_params:
        print(core.params.describe())
        return 0
    if args.realtime and args.rt_priority:
        # The recorder's writer process, forked later, goes back to ordinary scheduling itself.
        set_realtime_priority(args.rt_priority)
    recorder = None
    if not args.no_log:
        record = AutopilotRunRecord(rate_hz=args.rate, lockstep=not args.realtime,
                                    depth_setpoint=core.depth_ref, start_when_armed=args.start_when_armed,
                                    controller=controller_names()[int(core.params.get("CTRL_TYPE"))],
                                    law=user_laws.law_record(args.controller),
                                    params=core.params.values(), estimator=args.estimator,
                                    estimator_params=estimators.params_of(core.estimator),
                                    speedup=args.speedup or 1.0, system_id=args.sysid)
        metadata = {**record.to_metadata(), "taipan.software": software_metadata()}
        try:
            recorder = open_process_log("autopilot", args.log_dir, metadata, sim_log_time=not args.realtime)
        except RecordingError as exc:
            print(f"taipan-autopilot: {exc}", file=sys.stderr)
            return EXIT_USAGE
    links = []
    try:
        # Sim-link messages are believed only from the SITL's port: a stranger's frames are not read.
        sitl = ("127.0.0.1", args.sim_port)
        links.append(MavlinkUdpLink("sim", bind=("127.0.0.1", args.sim_local_port), remote=sitl, peer=sitl,
                                    source_system=SYSTEM_ID, source_component=COMPONENT_ID, recorder=recorder))
        links.append(MavlinkUdpLink("gcs", bind=("127.0.0.1", args.gcs_port), remote=args.gcs_target,
                                    source_system=args.sysid, source_component=COMPONENT_ID, recorder=recorder,
                                    reply_to_sender=False, signing_key=args.key, allow_unsigned=UNSIGNED_IDS))
    except LinkError as exc:
        print(f"taipan-autopilot: {exc}", file=sys.stderr)
        _close(links, recorder)
        return EXIT_USAGE
    sim_link, gcs_link = links
    process = AutopilotProcess(core, sim_link, gcs_link, recorder, speedup=args.speedup or 1.0, outs=args.out)

    def sitl_exited(watch):   # its port is anyone's now: nothing from it is believed (taipan_link.endpoint.peer_watch)
        text = f"SITL (pid {watch.pid}) exited: port {watch.port} no longer heard"
        print(f"taipan-autopilot: {text}", file=sys.stderr, flush=True)
        process._send(core.text(2, text))   # MAV_SEVERITY_CRITICAL

    sim_link.watch_peer(sitl_exited)
    if args.signing_key is not None:
        # The stored timestamps (beside the key): a restart must not reopen the replay window.
        try:
            signing_state.load(args.signing_key, gcs_link.mav.signing)
        except signing_state.SigningStateError as exc:
            print(f"taipan-autopilot: {exc}", file=sys.stderr)
            _close(links, recorder)
            return EXIT_USAGE
        process.on_second = lambda: _save_signing(args.signing_key, gcs_link, process)

    def stop(signum, frame):
        process.stopping = True

    def report(signum, frame):
        print(f"taipan-autopilot: {status_line(process)}", file=sys.stderr, flush=True)

    # Handlers before the port is announced: whoever reads GCS_PORT may signal at once.
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGUSR1, report)
    print(f"GCS_PORT {gcs_link.port}", flush=True)
    if recorder:
        print(f"LOG {recorder.path}", flush=True)
    try:
        code = process.run()
    finally:
        if process.on_second is not None:
            process.on_second()
        _close(links, recorder)
    print(f"taipan-autopilot: {status_line(process)}", file=sys.stderr, flush=True)
    print(f"STATS {json.dumps(stats(process), allow_nan=False)}", flush=True)  # for launchers, benchmarks
    return code


def _close(links, recorder) -> None:
    for link in links:
        link.close()
    if recorder:
        recorder.close()


def _save_signing(key_path, gcs_link, process: AutopilotProcess) -> None:
    try:
        signing_state.save(key_path, gcs_link.mav.signing)
    except OSError as exc:   # said, and the loop goes on: the next second tries again
        process._internal_error(f"signing timestamps not saved: {exc.strerror or exc}")


def stats(process: AutopilotProcess) -> dict:
    core = process.core
    out = {"sim_time_s": core.clock_us / 1e6, "control_ticks": core.tick_count, "bad_datagrams": core.link_errors,
           "refused_frames": core.frames_refused, "misfit_messages": core.misfits,
           "foreign_datagrams": process.links[SIM].stats.rx_foreign,
           "internal_errors": process.internal_errors,
           "mode": "lockstep" if core.lockstep else "realtime", "gcs": gcs_stats(process)}
    if not core.lockstep:
        out["scheduler"] = {k: (None if isinstance(v, float) and math.isnan(v) else v)
                            for k, v in process.scheduler.summary().items()}
    return out


def gcs_stats(process: AutopilotProcess) -> dict:
    """What the GCS link refused: signing (unsigned, bad signature, replayed), a foreign system id,
    PARAM_REQUEST_LISTs dropped by the pacing, and refusal texts held back by their rate limit."""
    link = process.links["gcs"].stats
    return {"signing": process.gcs_link.signing, "unsigned": link.rx_unsigned,
            "bad_signature": link.rx_bad_signature, "replayed": link.rx_replayed,
            "foreign_sysid": process.core.gcs.refused, "param_lists_dropped": process.param_lists_dropped,
            "datagrams": link.rx_datagrams, "budget_exhausted_ticks": process.gcs_budget_exhausted,
            "over_budget_frames": link.rx_over_budget, "over_budget_bytes": process.rx_budget.dropped_bytes,
            "refusal_texts_suppressed": process.core.gcs.refusal_texts.suppressed,
            "stations_refused": process.stations.refused}


def set_realtime_priority(priority: int) -> None:
    """SCHED_FIFO for this process: the loop sleeps between ticks, so it cannot starve the machine, and
    it is no longer queued behind ordinary processes at its deadlines. Refused: say so and carry on."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        print(f"taipan-autopilot: --rt-priority {priority} refused ({exc}); ordinary scheduling",
              file=sys.stderr, flush=True)


def status_line(process: AutopilotProcess) -> str:
    core = process.core
    text = (f"t={core.clock_us / 1e6:.3f} s, {core.tick_count} control ticks, {core.link_errors} bad "
            f"datagrams, {core.frames_refused} refused frames, {core.misfits} misfit messages, "
            f"{process.links[SIM].stats.rx_foreign} foreign "
            f"datagrams, {process.internal_errors} internal errors")
    g = gcs_stats(process)
    text += (f"; GCS refused: {g['unsigned']} unsigned, {g['bad_signature']} bad signature, {g['replayed']} "
             f"replayed, {g['foreign_sysid']} foreign system id, {g['param_lists_dropped']} param lists, "
             f"{g['over_budget_frames']} frames over budget")
    if not core.lockstep:
        text += "; " + process.scheduler.report()
    return text


if __name__ == "__main__":
    sys.exit(main())
