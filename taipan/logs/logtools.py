"""`taipan log info|plot|export|recover`: look into MCAP recordings (complete or crashed alike).

Everything reads through `taipan_link.reading.reader`, so a file left by a killed process shows everything up
to its last flushed chunk.
"""
from __future__ import annotations

import csv
import json
import sys
from dataclasses import asdict
from datetime import datetime, timezone
from pathlib import Path

from taipan_link.reading.log_recover import recover
from taipan_link.reading.log_summary import summarize
from taipan_link.reading.reader import NotARecording, iter_records


def register(subparsers) -> None:
    parser = subparsers.add_parser("log", help="inspect, plot, export or recover MCAP recordings",
                                   description=__doc__.split("\n\n")[0])
    verbs = parser.add_subparsers(dest="log_command", metavar="VERB", required=True)

    info = verbs.add_parser("info", help="duration, message counts per topic, metadata, completeness")
    info.add_argument("file", type=Path)
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.set_defaults(func=run_info)

    plot = verbs.add_parser("plot", help="depth and the setpoint held, pitch, fins, sigma and u against time, "
                           "armed and mode spans shaded")
    plot.add_argument("file", type=Path)
    plot.add_argument("-o", "--output", type=Path, required=True, help="PNG file to write")
    plot.set_defaults(func=run_plot)

    export = verbs.add_parser("export", help="one CSV per topic: t_s (simulation seconds, or wall seconds "
                              "since the first message without a simulation clock), then flat columns "
                              "(controls_0, ...)")
    export.add_argument("file", type=Path)
    kind = export.add_mutually_exclusive_group(required=True)
    kind.add_argument("--csv", action="store_true", help="write CSV, one file per topic")
    kind.add_argument("--tlog", action="store_true", help="write a MAVLink .tlog (MAVExplorer, UAV Log "
                      "Viewer, mavlogdump): the recorded frames after 8-byte big-endian microsecond stamps")
    export.add_argument("--links", choices=("gcs", "all"), default="gcs",
                        help="with --tlog: the ground-station link only (default), or the simulator link too")
    export.add_argument("-o", "--output", type=Path, help="directory (default: FILE's name + _csv), or with "
                        "--tlog the file (default: FILE's name + .tlog)")
    export.set_defaults(func=run_export)

    rec = verbs.add_parser("recover", help="write a complete, indexed copy of a crashed recording")
    rec.add_argument("file", type=Path)
    rec.add_argument("-o", "--output", type=Path, help="default: FILE's name + .recovered.mcap")
    rec.set_defaults(func=run_recover)


# Exit codes of every verb (docs/recording.md "Tools"): 0 the file is complete and every check passed;
# 1 it was read but is incomplete (a crash) or damaged: what was lost is said (`recover` still wrote its
# copy); 2 it cannot be read at all (missing, not a regular file, not MCAP) or the command is wrong.
EXIT_OK, EXIT_DAMAGED, EXIT_UNREADABLE = 0, 1, 2


def _fail(verb: str, message: str) -> int:
    print(f"taipan log {verb}: {message}", file=sys.stderr)
    return EXIT_UNREADABLE


def _guard(verb: str, action, args) -> int:
    """Turn every failure into one line and exit 2: a damaged file is never a traceback."""
    try:
        return action(args)
    except (FileNotFoundError, IsADirectoryError, PermissionError, FileExistsError, NotADirectoryError) as exc:
        return _fail(verb, f"{exc.strerror}: {exc.filename}")
    except (NotARecording, ValueError) as exc:
        return _fail(verb, str(exc))
    except BrokenPipeError:
        raise   # the CLI's own handling (a reader that left)
    except (Exception, MemoryError, RecursionError) as exc:  # noqa: BLE001 - a file crafted to break a reader
        return _fail(verb, f"{args.file}: unreadable ({type(exc).__name__}: {str(exc)[:200]})")


def _state(summary) -> str:
    """complete, DAMAGED or INCOMPLETE, with why and what was lost, in one line."""
    why = "; ".join(([f"reading stopped: {summary.stopped}"] if summary.stopped else []) + summary.damage[:3]
                    + ([f"{len(summary.damage) - 3} more"] if len(summary.damage) > 3 else []))
    lost = f" [{summary.lost}]" if summary.lost else ""
    if summary.ok:
        return "complete"
    if summary.complete or summary.damage:
        return f"DAMAGED ({why}){lost}"
    return f"INCOMPLETE (no summary; {why}){lost}"


def _verdict(verb: str, summary) -> int:
    """What a verb that has written its output exits with: 0 if the file was whole, else 1 with the
    status line on stderr (docs/recording.md "Tools": every verb)."""
    if summary.ok:
        return EXIT_OK
    print(f"taipan log {verb}: {summary.path}: {_state(summary)}", file=sys.stderr)
    return EXIT_DAMAGED


# -- info ------------------------------------------------------------------------------------------

def run_info(args) -> int:
    return _guard("info", _info, args)


def _info(args) -> int:
    summary = summarize(args.file)
    estimation = None
    if summary.metadata.get("taipan.run", {}).get("process") == "taipan-autopilot":
        with _reading("log info: replaying the estimator", summary, _estimator_input) as progress:
            estimation = _estimation(summary, progress)
            progress.update(progress.total)
    if args.json:
        document = asdict(summary)
        document["duration_s"] = summary.duration_s
        for name in ("first_sim_time", "last_sim_time", "first_wall_time", "last_wall_time"):
            document[name] = getattr(summary, name)   # the MCAP fields as the file's clocks name them
        if estimation is not None:
            document["estimation_error"] = estimation
        document["ok"] = summary.ok
        print(json.dumps(document, indent=2))
        return EXIT_OK if summary.ok else EXIT_DAMAGED
    print(f"{summary.path}: {_state(summary)}")
    if summary.first_wall_time is not None:
        start = datetime.fromtimestamp(summary.first_wall_time / 1e9, tz=timezone.utc)
        print(f"  start     {start.isoformat(timespec='milliseconds')}")
        print(f"  duration  {summary.duration_s:.3f} s wall clock", end="")
        first, last = summary.first_sim_time, summary.last_sim_time
        if summary.sim_time and first is not None and last is not None:    # (set with sim_time)
            span = (last - first) / 1e9
            print(f", {span:.3f} s simulation time", end="")
        print()
    print(f"  messages  {summary.message_count} on {len(summary.topics)} topics")
    width = max((len(t) for t in summary.topics), default=0)
    for topic, stats in summary.topics.items():
        print(f"    {topic:<{width}}  {stats.count:>8}")
    for name, values in summary.metadata.items():
        print(f"  metadata {name}")
        for key, value in values.items():
            print(f"    {key} = {value}")
    if isinstance(estimation, dict):
        from taipan.launch.run_logs import estimation_table

        print("  " + estimation_table(estimation).replace("\n", "\n  "))
    elif estimation is not None:
        print(f"  estimation error unavailable: {estimation}")
    return _verdict("info", summary)


# Below this many messages a log is read in under about 2 s (the estimator's replay runs at about 11,000
# messages/s on a 2-core machine), so no progress is shown: decided by the file, not the clock, so what a
# command prints (a damaged file's one line, say) does not depend on the machine's speed.
PROGRESS_MIN_MESSAGES = 20_000


def _reading(label: str, summary, topics=None):
    """A Progress over the messages of `summary` on `topics` (a predicate on the topic; None: all), on
    stderr: reading a large log takes seconds (13 s for 25 MB); quiet for a small one."""
    from taipan.progress import Progress

    total = sum(s.count for t, s in summary.topics.items() if topics is None or topics(t))
    return Progress(total, label, unit="messages", quiet=total < PROGRESS_MIN_MESSAGES)


def _estimator_input(topic: str) -> bool:
    """What the estimator replay reads: every inbound message and the sim link's answers."""
    return "/in/" in topic or topic.endswith("/out/HIL_ACTUATOR_CONTROLS")


def _estimation(summary, progress=None):
    """An autopilot log's estimation error (`taipan.launch.run_logs.estimation_error`), the reason it has none
    as a string, or None for another process's log."""
    from taipan.launch.run_logs import LogError, estimation_error

    if summary.metadata.get("taipan.run", {}).get("process") != "taipan-autopilot":
        return None
    try:
        return estimation_error(summary.path, progress)
    except LogError as exc:
        return str(exc)


# -- plot ------------------------------------------------------------------------------------------

def plot_series(path: Path | str) -> tuple[dict[str, tuple[list[float], list[float]]], dict[str, str], str]:
    """(series name -> (t [s], values), absent quantity -> why, time axis label) of a recording
    (`taipan.logs.log_plot.read_plot_data`, which also has the armed and mode spans)."""
    from taipan.logs.log_plot import read_plot_data

    data = read_plot_data(path)
    return data.series, data.absent, data.time_label


def run_plot(args) -> int:
    return _guard("plot", _plot, args)


def _plot(args) -> int:
    from taipan.logs.log_plot import draw, read_plot_data

    with _reading("log plot: reading", summarize(args.file)) as progress:
        data = read_plot_data(args.file, progress)
        progress.update(progress.total, detail="drawing")
        if data.series:
            draw(data, args.output, Path(args.file).name)
    if not data.series:
        return _fail("plot", f"{args.file}: none of the standard messages ("
                     + "; ".join(f"{k}: {v}" for k, v in data.absent.items()) + ")")
    print(f"wrote {args.output}")
    for quantity, why in data.absent.items():
        print(f"absent: {quantity} ({why})")
    return _verdict("plot", summarize(args.file))


# -- export ----------------------------------------------------------------------------------------

def flat_row(data: dict) -> dict[str, object]:
    """One CSV row: arrays become name_0, name_1, ...; null (NaN) an empty cell; _raw base64."""
    import base64
    row: dict[str, object] = {}
    for key, value in data.items():
        if key == "_raw":
            row[key] = base64.b64encode(value).decode()
        elif isinstance(value, list):
            for i, item in enumerate(value):
                row[f"{key}_{i}"] = "" if item is None else item
        else:
            row[key] = "" if value is None else value
    return row


def run_export(args) -> int:
    return _guard("export", _export, args)


def _export(args) -> int:
    if args.tlog:
        from taipan.logs.log_tlog import export_tlog

        out = args.output or args.file.with_suffix(".tlog")
        count = export_tlog(args.file, out, args.links)
        print(f"{out}: {count} frames ({args.links} link{'s' if args.links == 'all' else ''})")
        return 0
    out_dir = args.output or args.file.with_name(args.file.stem + "_csv")
    out_dir.mkdir(parents=True, exist_ok=True)
    from taipan.logs.log_plot import time_axis

    summary = summarize(args.file)
    _, seconds = time_axis(summary)
    files, counts = {}, {}
    writers: dict[str, csv.DictWriter] = {}
    try:
        for record in iter_records(args.file):
            row = {"t_s": f"{seconds(record):.6f}", "log_time_ns": record.log_time,
                   "publish_time_ns": record.publish_time, **flat_row(record.data)}
            writer = writers.get(record.topic)
            if writer is None:
                name = record.topic.strip("/").replace("/", "_") + ".csv"
                files[record.topic] = open(out_dir / name, "w", newline="")
                writer = writers[record.topic] = csv.DictWriter(files[record.topic], fieldnames=list(row))
                writer.writeheader()
                counts[record.topic] = 0
            writer.writerow(row)
            counts[record.topic] += 1
    finally:
        for stream in files.values():
            stream.close()
    if not counts:
        print(f"{args.file}: no messages; nothing written")
    for topic, count in sorted(counts.items()):
        print(f"{out_dir / (topic.strip('/').replace('/', '_') + '.csv')}: {count} rows")
    return _verdict("export", summary)


# -- recover ---------------------------------------------------------------------------------------

def run_recover(args) -> int:
    return _guard("recover", _recover, args)


def _recover(args) -> int:
    output = args.output or args.file.with_name(args.file.stem + ".recovered.mcap")
    report = recover(args.file, output)
    if report.source_ok:
        print(f"{report.source} was already complete and undamaged; copied {report.messages} messages "
              f"to {report.output}")
        return EXIT_OK
    why = "; ".join(([f"reading stopped: {report.stopped}"] if report.stopped else []) + report.damage[:3])
    lost = f" [{report.lost}]" if report.lost else ""
    print(f"recovered {report.messages} messages from {report.source} into {report.output} "
          f"({'damaged' if report.damage else 'incomplete'}: {why}){lost}", file=sys.stderr)
    return EXIT_DAMAGED
