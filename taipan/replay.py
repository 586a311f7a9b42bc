"""`taipan replay`: re-run a recorded process on its recorded inputs, in process, and compare its outputs.

Autopilot log (`taipan replay FILE`): the autopilot's configuration is restored from the file's metadata
(its own parameter table, control rate, lockstep or real time, initial depth setpoint, start-when-armed;
nothing about the vehicle), then every message it received on both links (sensor frames, setpoints,
parameter changes, commands) is fed in file order to a fresh `autopilot.core.AutopilotCore`, the same
object the process runs, without sockets. Time is the log's: in lockstep the core steps on the
simulation time inside HIL_SENSOR; in real time it is ticked at the recorded time of each tick (the
publish time of the HIL_ACTUATOR_CONTROLS that tick sent). Every HIL_ACTUATOR_CONTROLS it produces is
compared with the recorded one, all fields bit for bit (the frame minus its sequence number and CRC:
the sequence also counts wall-clock-timed heartbeats, which are not inputs).

SITL log (`taipan replay --sitl FILE`): the vehicle, rate, paper mode, duration and initial depth come
from the metadata; the recorded HIL_ACTUATOR_CONTROLS (and everything else the SITL received) are fed
through `taipan_sitl.process.Sitl`, the simulator's own loop, on a link that reads the log instead of a
socket; every frame it sends is compared with the recorded one byte for byte (lockstep logs only).

docs/replay.md has the report's fields, the compatibility rules and the exit codes.
"""
from __future__ import annotations

import io
import json
import math
import operator
import sys
import time
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Iterable, Iterator, Mapping

from pymavlink.dialects.v20 import common as mavlink

from autopilot.core import COMPONENT_ID, GCS, SIM, SYSTEM_ID, AutopilotCore
from autopilot.params import CONTROLLER_NAMES, make_param_table
from taipan_link.reader import Frame, check_format, iter_frames, read_head
from taipan_link.schema import MAGIC_V2, codec_for, decode_frame, frame_header

EXIT_OK, EXIT_MISMATCH, EXIT_UNREPLAYABLE = 0, 1, 2
ACTUATORS = "HIL_ACTUATOR_CONTROLS"
AUTOPILOT, SITL = "taipan-autopilot", "taipan-sitl"
REGENERATE_HINT = "python -m taipan.golden"


class ReplayError(Exception):
    """The log cannot be replayed by this software; the message says what is missing or incompatible."""


# ---------------------------------------------------------------------------------------------- report

@dataclass
class Mismatch:
    """The first output that differs: its position among the compared messages and the fields that differ."""
    index: int
    message: str
    time_usec: int | None
    fields: dict[str, dict]       # name -> {"recorded": ..., "replayed": ...}


@dataclass
class ReplayReport:
    path: str
    process: str
    mode: str                      # lockstep | realtime
    complete: bool                 # the file had its footer (else: read up to the torn tail)
    inputs: int = 0                # messages fed to the replayed process
    control_steps: int = 0         # autopilot: control ticks run; SITL: periods integrated
    recorded: int = 0              # outputs in the log that are compared
    replayed: int = 0              # outputs the replay produced
    compared: int = 0
    mismatches: int = 0
    first_mismatch: Mismatch | None = None
    max_difference: float = 0.0    # largest |recorded - replayed| over numeric fields of compared messages
    max_difference_field: str | None = None
    unrecorded_tail: int = 0       # outputs produced after the last recorded one that the log could not
    #                                have (a crashed file's torn chunk; a SITL stopped by a signal)
    wall_time_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return (self.compared > 0 and self.mismatches == 0
                and self.recorded == self.compared and self.replayed == self.compared + self.unrecorded_tail)

    def as_dict(self) -> dict:
        return {**asdict(self), "ok": self.ok}

    def summary(self) -> str:
        verdict = "AGREE" if self.ok else "DIFFER"
        lines = [f"{verdict}: {self.process} {self.mode} log {self.path}",
                 f"  {self.inputs} input messages, {self.control_steps} control steps, "
                 f"{self.compared} outputs compared ({self.recorded} recorded, {self.replayed} replayed), "
                 f"{self.mismatches} mismatches, largest difference {self.max_difference:.9g}"
                 + (f" ({self.max_difference_field})" if self.max_difference_field else "")]
        if self.first_mismatch is not None:
            m = self.first_mismatch
            diffs = ", ".join(f"{k}: recorded {v['recorded']!r} replayed {v['replayed']!r}"
                              for k, v in list(m.fields.items())[:4])
            lines.append(f"  first mismatch: output #{m.index} {m.message} time_usec={m.time_usec}: {diffs}")
        if self.recorded != self.replayed - self.unrecorded_tail:
            lines.append(f"  count differs: {self.recorded} recorded, {self.replayed} replayed")
        if self.unrecorded_tail:
            lines.append(f"  {self.unrecorded_tail} outputs after the last recorded one not compared")
        lines += [f"  note: {n}" for n in self.notes]
        lines.append(f"  replayed in {self.wall_time_s:.3f} s")
        return "\n".join(lines)


# --------------------------------------------------------------------------------------------- frames

def frame_identity(raw: bytes) -> bytes:
    """Everything of a frame but its sequence number and CRC (which covers the sequence)."""
    seq_at = 4 if raw[0] == MAGIC_V2 else 2
    return bytes(raw[:seq_at]) + bytes(raw[seq_at + 1:-2])


def identity_frame(identity: bytes) -> bytes:
    """A frame whose `frame_identity` is `identity` (sequence and CRC zero), to decode for a report."""
    seq_at = 4 if identity[0] == MAGIC_V2 else 2
    return identity[:seq_at] + b"\0" + identity[seq_at:] + b"\0\0"


def message_identity(msg, source_system: int, source_component: int) -> bytes:
    """`frame_identity` of the unsigned MAVLink 2 frame pymavlink's `msg.pack` would give, without
    packing it: the header, and the payload with its trailing zeros trimmed as MAVLink 2 does. One
    `struct` pack: 2.7 us a HIL_ACTUATOR_CONTROLS here, against 6.8 us for pymavlink's `pack` (which also
    builds the header object, the CRC and the signature)."""
    cls = type(msg)
    payload = cls.unpacker.pack(*_wire_values(cls)(msg)).rstrip(b"\x00") or b"\x00"   # pymavlink keeps one byte
    return bytes((MAGIC_V2, len(payload), 0, 0, source_system, source_component, cls.id & 0xFF,
                  cls.id >> 8 & 0xFF, cls.id >> 16)) + payload


@lru_cache(maxsize=None)
def _wire_values(cls):
    """msg -> its field values in wire order, arrays spread, as `struct` packs them. Numbers only:
    pymavlink packs a text field from a raw copy kept by its constructor, not from the attribute (and
    replay compares no text message)."""
    if "char" in cls.fieldtypes:
        raise ValueError(f"{cls.msgname} has text fields: pack it with pymavlink")
    names = cls.ordered_fieldnames
    arrays = [i for i, length in enumerate(cls.array_lengths) if length]
    getter = operator.attrgetter(*names) if len(names) > 1 else (lambda m: (getattr(m, names[0]),))
    if not arrays:
        return getter

    def spread(msg):
        values = list(getter(msg))
        for i in reversed(arrays):   # from the end, so the earlier positions stay put
            values[i:i + 1] = values[i]
        return values
    return spread


def frame_fields(raw: bytes) -> dict:
    """Field name -> value of one frame (for reporting a difference)."""
    msg = decode_frame(raw)
    return {name: getattr(msg, name) for name in msg.get_fieldnames()}


def _numeric_differences(recorded: dict, replayed: dict) -> dict[str, float]:
    """|recorded - replayed| per numeric field (array elements as name[i]); inf where one side is NaN."""
    out = {}
    for name, a in recorded.items():
        b = replayed.get(name)
        pairs = [(name, a, b)] if not isinstance(a, list) else \
            [(f"{name}[{i}]", x, y) for i, (x, y) in enumerate(zip(a, b or []))]
        for key, x, y in pairs:
            if isinstance(x, (int, float)) and isinstance(y, (int, float)):
                if math.isnan(x) and math.isnan(y):
                    d = 0.0
                elif math.isnan(x) or math.isnan(y):
                    d = math.inf
                else:
                    d = abs(float(x) - float(y))
                out[key] = d
    return out


class _Comparator:
    """Pairs recorded and replayed outputs in order and keeps the report's statistics.

    `recorded` holds frames, compared by their `identity`; `replayed` holds the identities of what the
    replay produced (the autopilot's answers: `message_identity`, taken as each is produced so that the
    message need not be kept; the SITL's: the frames themselves), turned back into a frame by
    `replayed_frame` only to report a difference."""

    def __init__(self, report: ReplayReport, identity=frame_identity, replayed_frame=identity_frame):
        self.report = report
        self.identity = identity
        self.replayed_frame = replayed_frame
        self.recorded: list[bytes] = []
        self.replayed: list = []

    def finish(self, excusable_tail: int = 0) -> None:
        """Compare; up to `excusable_tail` outputs beyond the recorded ones are the log's end, not a
        disagreement."""
        r = self.report
        r.recorded, r.replayed = len(self.recorded), len(self.replayed)
        for index, (rec, rep) in enumerate(zip(self.recorded, self.replayed)):
            r.compared += 1
            if self.identity(rec) == rep:
                continue
            r.mismatches += 1
            rep = self.replayed_frame(rep)
            rec_name, rep_name = (codec_for(frame_header(f)[0]).name for f in (rec, rep))
            rec_fields = frame_fields(rec)
            if rec_name != rep_name:
                diffs = {"message": math.inf}
                differing = {"message": {"recorded": rec_name, "replayed": rep_name}}
            else:
                rep_fields = frame_fields(rep)
                diffs = _numeric_differences(rec_fields, rep_fields)
                differing = {k: {"recorded": v, "replayed": rep_fields[k]} for k, v in rec_fields.items()
                             if repr(v) != repr(rep_fields[k])}   # repr: NaN equals NaN
                if not differing:   # same fields, other header bytes (ids, flags)
                    differing = {"header": {"recorded": rec[:10].hex(), "replayed": rep[:10].hex()}}
            worst = max(diffs, key=diffs.get, default=None)
            if worst is not None and diffs[worst] > r.max_difference:
                r.max_difference, r.max_difference_field = diffs[worst], worst
            if r.first_mismatch is None:
                r.first_mismatch = Mismatch(index, rec_name, rec_fields.get("time_usec"), differing)
        extra = r.replayed - r.recorded
        if 0 < extra <= excusable_tail:
            r.unrecorded_tail = extra


# ------------------------------------------------------------------------------------------- metadata

def _json_value(section: dict, key: str, where: str):
    if key not in section:
        raise ReplayError(f"{where} has no {key!r}: this log lacks what replay needs")
    value = section[key]
    try:
        return json.loads(value)
    except (TypeError, ValueError):
        return value


def checked_head(path: Path, process: str):
    """(summary or None if the file is not complete, metadata) of a log `process` wrote in this
    version's format; ReplayError saying what is wrong otherwise."""
    try:
        summary, metadata = read_head(path)
    except OSError as exc:
        raise ReplayError(f"cannot read {path}: {exc.strerror or exc}") from exc
    except Exception as exc:  # noqa: BLE001 - mcap raises many kinds on a file that is not MCAP
        raise ReplayError(f"{path} is not a readable MCAP recording: {type(exc).__name__}: {exc}") from exc
    try:
        check_format(metadata)
    except ValueError as exc:
        written_by = metadata.get("taipan.software", {}).get("taipan_sitl", "unknown")
        raise ReplayError(f"{path}: {exc} (written by taipan-sitl {written_by}); replay it with that "
                          "version, or regenerate it") from None
    run = metadata.get("taipan.run")
    if run is None:
        raise ReplayError(f"{path}: no 'taipan.run' metadata: not a taipan-sitl or taipan-autopilot log")
    found = run.get("process")
    if found != process:
        hint = {SITL: " (a simulator log: use `taipan replay --sitl`)",
                AUTOPILOT: " (an autopilot log: use `taipan replay` without --sitl)"}.get(found, "")
        raise ReplayError(f"{path} was recorded by {found!r}, not {process}{hint}")
    mode = run.get("mode")
    if mode not in ("lockstep", "realtime"):
        raise ReplayError(f"{path}: unknown run mode {mode!r} (expected lockstep or realtime)")
    return summary, metadata


def restore_autopilot(metadata: Mapping[str, Mapping[str, str]],
                      param_overrides: Mapping[str, float] | None = None, notes: list[str] | None = None):
    """An `AutopilotCore` configured as the recorded one was at its start (plus `param_overrides`)."""
    notes = [] if notes is None else notes
    run = metadata["taipan.run"]
    logged = metadata.get("taipan.params")
    if logged is None:
        raise ReplayError("no 'taipan.params' metadata: the autopilot's parameters were not recorded")
    table = make_param_table()
    values = {name: _json_value(logged, name, "taipan.params") for name in logged}
    unknown = sorted(set(values) - set(table.names))
    if unknown:
        raise ReplayError(f"the log sets parameters this autopilot does not have: {', '.join(unknown)} "
                          "(renamed or removed since the log was written)")
    missing = sorted(set(table.names) - set(values))
    if missing:
        notes.append(f"parameters not in the log (newer than it), defaults used: {', '.join(missing)}")
    try:
        table.set_many(values)
    except ValueError as exc:
        raise ReplayError(f"recorded parameters refused by this autopilot: {exc}") from None
    controller = run.get("controller")
    if controller is not None and controller != CONTROLLER_NAMES[int(table.get("CTRL_TYPE"))]:
        raise ReplayError(f"taipan.run says controller {controller!r} but CTRL_TYPE is "
                          f"{table.get('CTRL_TYPE'):g}: inconsistent metadata")
    if param_overrides:
        try:
            table.set_many(dict(param_overrides))
        except ValueError as exc:
            raise ReplayError(f"--param: {exc}") from None
        notes.append("parameters changed from the recorded ones: "
                     + ", ".join(f"{k}={v:g}" for k, v in param_overrides.items()))
    try:
        return AutopilotCore(rate_hz=float(_json_value(run, "rate_hz", "taipan.run")),
                             lockstep=run["mode"] == "lockstep",
                             depth_setpoint=float(_json_value(run, "depth_setpoint", "taipan.run")),
                             start_when_armed=bool(_json_value(run, "start_when_armed", "taipan.run")),
                             table=table)
    except (TypeError, ValueError) as exc:
        raise ReplayError(f"recorded configuration refused: {exc}") from None


# ----------------------------------------------------------------------------------------- autopilot

def read_frames(path: Path, topics: Iterable[str] | None = None) -> Iterator[Frame]:
    """The recorded frames (topic, log time, publish time, raw frame) in recording order; a file that
    cannot be read (torn tails are not that: they end the iteration) raises ReplayError."""
    try:
        # An exception the consumer raises is not thrown in here: only the reading's land in `except`.
        yield from iter_frames(path, topics)
    except Exception as exc:  # noqa: BLE001 - mcap and zstandard raise many kinds on a damaged file
        raise ReplayError(f"{path}: unreadable: {type(exc).__name__}: {exc}") from exc


def _is_input(topic: str) -> bool:
    return topic.split("/")[2] == "in"   # /link/direction/NAME


def _check_read_whole(path: Path, summary, topic: str, read: int) -> None:
    """A complete file whose reading stopped early is damaged: its summary counts more `topic` messages
    than were read (a crashed file has no summary, and its torn tail is expected)."""
    if summary is None or summary.statistics is None:
        return
    ids = [c.id for c in summary.channels.values() if c.topic == topic]
    expected = sum(summary.statistics.channel_message_counts.get(i, 0) for i in ids)
    if read < expected:
        raise ReplayError(f"{path} is damaged: its summary counts {expected} {topic} messages, "
                          f"{read} could be read")


def _decoded(raw: bytes):
    """`decode_frame`, a frame that does not decode being a damaged log (only whole, valid frames
    are recorded)."""
    try:
        return decode_frame(raw)
    except Exception as exc:  # noqa: BLE001 - struct.error, FrameError, TypeError from a damaged frame
        raise ReplayError(f"a recorded frame does not decode ({type(exc).__name__}: {exc}): the log is "
                          f"damaged; frame {bytes(raw[:12]).hex()}...") from exc


# What an autopilot replay reads: every inbound topic there can be, and the recorded answers. The reader
# skips the rest (most of a log is GCS telemetry) before copying it.
INPUT_LINKS = {f"/{link}/in/{cls.msgname}": link for link in (SIM, GCS) for cls in mavlink.mavlink_map.values()}
ANSWERS = f"/{SIM}/out/{ACTUATORS}"
AUTOPILOT_TOPICS = frozenset(INPUT_LINKS) | {ANSWERS}


def replay_autopilot(path: Path | str, param_overrides: Mapping[str, float] | None = None) -> ReplayReport:
    """Replay an autopilot log through `AutopilotCore` and compare its HIL_ACTUATOR_CONTROLS."""
    path = Path(path)
    started = time.perf_counter()
    summary, metadata = checked_head(path, AUTOPILOT)
    report = ReplayReport(str(path), AUTOPILOT, metadata["taipan.run"]["mode"], summary is not None)
    core = restore_autopilot(metadata, param_overrides, report.notes)
    compare = feed_autopilot(core, read_frames(path, AUTOPILOT_TOPICS), report)
    if report.complete:
        _check_read_whole(path, summary, ANSWERS, len(compare.recorded))
    # A crashed file loses the frames of its torn chunk: answers to the last inputs may be missing.
    compare.finish(excusable_tail=0 if report.complete else len(compare.replayed))
    if report.unrecorded_tail:
        report.notes.append("the file is incomplete (no footer): the answers to its last inputs were lost "
                            "with the torn chunk")
    report.wall_time_s = time.perf_counter() - started
    return report


def feed_autopilot(core, frames: Iterable[Frame], report: ReplayReport) -> _Comparator:
    """The replay loop: recorded inputs into `core` in order (ticked on the recorded tick times in real
    time); returns the recorded and the produced HIL_ACTUATOR_CONTROLS, paired for comparison."""
    compare = _Comparator(report)
    core.gcs_telemetry = False   # only the sim link's answers are compared: no telemetry to build
    dropped = inputs = 0
    answer_type = mavlink.MAVLink_hil_actuator_controls_message
    for topic, _, publish_time, raw in frames:
        link = INPUT_LINKS.get(topic)
        if link is not None:
            inputs += 1
            msg = _decoded(raw)
            try:
                outgoing = core.handle_message(link, msg)
            except Exception:  # noqa: BLE001 - as AutopilotProcess: a message that raises is dropped
                dropped += 1
                continue
        elif topic == ANSWERS:
            compare.recorded.append(raw)
            if core.lockstep:
                continue
            outgoing = core.tick(publish_time // 1000)   # real time: the recorded tick, on its own clock
        else:
            continue
        for out_link, msg in outgoing:
            if type(msg) is answer_type and out_link == SIM:
                compare.replayed.append(message_identity(msg, SYSTEM_ID, COMPONENT_ID))
    report.inputs += inputs
    if dropped:
        report.notes.append(f"{dropped} input messages raised in the core and were dropped, as the process "
                            "drops them")
    report.control_steps = core.tick_count
    return compare


# ---------------------------------------------------------------------------------------------- SITL

class _RecordedLink:
    """The SITL's sim link with the log in place of the socket: `poll` hands over the recorded inbound
    messages one at a time, in order; `send` encodes as `MavlinkUdpLink.send` does (same ids, sequence
    counted per sent frame) and keeps the frame. When the inputs run out, `on_exhausted` is called."""

    def __init__(self, inbound: Iterator[bytes], source_system: int, source_component: int, on_exhausted):
        self._inbound = inbound
        self._mav = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self._on_exhausted = on_exhausted
        self.sent: list[bytes] = []
        self.received = 0
        self.sent_at_last_input = 0

    def send(self, msg) -> bool:
        self.sent.append(bytes(msg.pack(self._mav)))
        self._mav.seq = (self._mav.seq + 1) % 256
        return True

    def poll(self, timeout_s: float = 0.0) -> list:
        raw = next(self._inbound, None)
        if raw is None:
            self._on_exhausted()
            return []
        self.received += 1
        self.sent_at_last_input = len(self.sent)
        return [_decoded(raw)]


def restore_vehicle(metadata: Mapping[str, Mapping[str, str]], notes: list[str]):
    """The recorded vehicle, rebuilt from the parameters in the log (so a later edit of the vehicle file
    does not change the replay); `notes` says whether today's file still has the recorded hash."""
    from taipan_sitl.vehicle import SCHEMA, Vehicle, VehicleError, load_vehicle

    section = metadata.get("taipan.vehicle")
    if section is None:
        raise ReplayError("no 'taipan.vehicle' metadata: the simulated vehicle was not recorded")
    params = _json_value(section, "params", "taipan.vehicle")
    expected = {key for keys in SCHEMA.values() for key in keys}
    if not isinstance(params, dict) or set(params) != expected:
        found = set(params) if isinstance(params, dict) else set()
        raise ReplayError("the recorded vehicle parameters do not match this simulator's vehicle schema: "
                          f"missing {sorted(expected - found)}, unknown {sorted(found - expected)}")
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in params.values()):
        raise ReplayError("the recorded vehicle parameters are not all finite numbers")
    name, sha = section.get("name", "?"), section.get("sha256", "")
    try:
        current = load_vehicle(name).sha256
    except (VehicleError, OSError):
        current = None
    if current != sha:
        notes.append(f"vehicle {name!r} rebuilt from the log's parameters (today's file "
                     + ("is missing" if current is None else "has changed") + ")")
    return Vehicle(name=name, description="restored from a log", path=Path(section.get("path", name)),
                   params={k: float(v) for k, v in params.items()}, units={}, sources={}, sha256=sha)


def replay_sitl(path: Path | str) -> ReplayReport:
    """Replay a lockstep SITL log through `taipan_sitl.process.Sitl` and compare every frame it sent."""
    from taipan_sitl.model import TaipanModel
    from taipan_sitl.process import COMPONENT_ID as SITL_COMPONENT, SYSTEM_ID as SITL_SYSTEM, Sitl

    path = Path(path)
    started = time.perf_counter()
    summary, metadata = checked_head(path, SITL)
    run = metadata["taipan.run"]
    report = ReplayReport(str(path), SITL, run["mode"], summary is not None)
    if run["mode"] != "lockstep":
        raise ReplayError(f"{path}: a real-time SITL log is paced by the wall clock (which command a frame "
                          "used depends on when it arrived), so it cannot be replayed exactly; "
                          "only lockstep SITL logs replay")
    model = TaipanModel(restore_vehicle(metadata, report.notes),
                        ideal_fins=bool(_json_value(run, "paper", "taipan.run")))
    recorded: list[bytes] = []

    def inbound() -> Iterator[bytes]:
        for topic, _, _, raw in read_frames(path):
            if _is_input(topic):
                yield raw
            else:
                recorded.append(raw)

    sitl: Sitl | None = None

    def stop() -> None:
        sitl.stopping = True

    inputs = inbound()
    link = _RecordedLink(inputs, SITL_SYSTEM, SITL_COMPONENT, stop)
    duration = _json_value(run, "duration_s", "taipan.run")
    try:
        sitl = Sitl(model, link, rate_hz=float(_json_value(run, "rate_hz", "taipan.run")), realtime=False,
                    duration_s=None if duration is None else float(duration),
                    timeout_s=float(_json_value(run, "timeout_s", "taipan.run")),
                    initial_depth=float(_json_value(run, "initial_depth", "taipan.run")), stderr=io.StringIO())
    except (TypeError, ValueError) as exc:
        raise ReplayError(f"recorded configuration refused: {exc}") from None
    sitl.run()
    unused = sum(1 for _ in inputs)   # the rest of the log: outputs to compare, inputs after the end
    if unused:
        report.notes.append(f"{unused} messages received after the simulation ended (not used)")
    report.inputs = link.received
    report.control_steps = sitl.sim.periods
    if report.complete:
        sensors = sum(frame_header(f)[0] == mavlink.MAVLINK_MSG_ID_HIL_SENSOR for f in recorded)
        _check_read_whole(path, summary, f"/{SIM}/out/HIL_SENSOR", sensors)
    # The SITL's whole stream is deterministic: every byte of every frame is compared.
    compare = _Comparator(report, identity=bytes, replayed_frame=bytes)
    compare.recorded, compare.replayed = recorded, link.sent
    # Frames sent after the last input the SITL received exist only if the recorded run stopped before
    # sending them (a signal between an answer and the next frame), or were lost with a torn chunk.
    after_last_input = len(link.sent) - link.sent_at_last_input
    compare.finish(excusable_tail=len(link.sent) if not report.complete else
                   after_last_input if len(recorded) >= link.sent_at_last_input else 0)
    if report.unrecorded_tail:
        report.notes.append("the recorded run ended before sending the frames the replay produced after its "
                            "last input" if report.complete else "the file is incomplete (no footer)")
    report.wall_time_s = time.perf_counter() - started
    return report


# ----------------------------------------------------------------------------------------------- CLI

def _jsonable(value):
    """The report as strict JSON: bytes as text, NaN/infinity as strings."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (bytes, bytearray)):
        return bytes(value).decode("ascii", "replace")
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def _overrides(items: list[str] | None) -> dict[str, float]:
    out = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        try:
            out[name] = float(value)
        except ValueError:
            sep = ""
        if not sep or not name:
            raise ReplayError(f"--param {item!r}: expected NAME=NUMBER")
    return out


def _recorded_by(path: Path) -> str | None:
    """The process that wrote `path`, from its metadata; None if that cannot be read (the replay then
    says why)."""
    try:
        return read_head(path)[1].get("taipan.run", {}).get("process")
    except Exception:  # noqa: BLE001 - any unreadable file: the replay itself reports it
        return None


def _replay_one(path: Path, sitl: bool, overrides: dict[str, float]) -> ReplayReport:
    """`--sitl` insists on a simulator log; without it the log's metadata says which process to replay."""
    if sitl or _recorded_by(path) == SITL:
        if overrides:
            raise ReplayError("--param changes autopilot parameters: not with a simulator log")
        return replay_sitl(path)
    return replay_autopilot(path, overrides)


def replay_command(args) -> int:
    if args.regenerate_golden:
        from taipan.golden import regenerate
        return regenerate()
    if not args.files:
        print("taipan replay: a log FILE is required (or --regenerate-golden)", file=sys.stderr)
        return EXIT_UNREPLAYABLE
    try:
        overrides = _overrides(args.param)
    except ReplayError as exc:
        print(f"taipan replay: {exc}", file=sys.stderr)
        return EXIT_UNREPLAYABLE
    documents, exits = [], []
    for path in args.files:
        try:
            report = _replay_one(path, args.sitl, overrides)
        except ReplayError as exc:
            print(f"taipan replay: {exc}", file=sys.stderr)
            documents.append({"path": str(path), "ok": False, "error": str(exc)})
            exits.append(EXIT_UNREPLAYABLE)
            continue
        documents.append(_jsonable(report.as_dict()))
        exits.append(EXIT_OK if report.ok else EXIT_MISMATCH)
        if not args.json:
            print(report.summary())
    if args.json:
        print(json.dumps(documents[0] if len(documents) == 1 else documents, indent=2))
    elif len(exits) > 1:
        print(f"{len(exits)} logs: {exits.count(EXIT_OK)} agree, {exits.count(EXIT_MISMATCH)} differ, "
              f"{exits.count(EXIT_UNREPLAYABLE)} cannot be replayed")
    return max(exits)   # cannot be replayed (2) over differ (1) over agree (0)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "replay", help="re-run recorded autopilots and simulators on their logged inputs and compare",
        description="Restore the recorded process's configuration from the log's metadata, feed it the "
        "recorded inputs in log order on log time, in process, and compare its outputs with the recorded "
        "ones (bit for bit for a lockstep log). Exit 0: they agree; 1: they differ; 2: the log cannot be "
        "replayed (with several files, the worst of them). See docs/replay.md.")
    p.add_argument("files", nargs="*", type=Path, metavar="FILE",
                   help="MCAP logs written by taipan-autopilot or taipan-sitl (the metadata says which)")
    p.add_argument("--sitl", action="store_true", help="the files must be simulator logs: recorded actuator "
                   "commands in, recorded state frames compared")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="replay with an autopilot parameter changed from the recorded value (repeatable); "
                   "the outputs are then expected to differ")
    p.add_argument("--regenerate-golden", action="store_true",
                   help=f"rewrite logs/golden/ from fresh runs of the paper scenario (same as `{REGENERATE_HINT}`)")
    p.set_defaults(func=replay_command)
