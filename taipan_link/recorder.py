"""MCAP recording of every MAVLink frame a process sends or receives.

The calling thread only timestamps the frame and appends it to a queue (about a microsecond); a writer
thread turns queued frames into JSON, writes them and, every `FLUSH_INTERVAL_S`, ends the MCAP chunk and
hands it to the operating system. That keeps the control loop's cost and timing nearly unchanged, lets
the work overlap the other process's step in lockstep, bounds what a SIGKILL can lose to about one
flush interval, and means a signal handler can never interrupt the MCAP writer half-way through a record
(Python runs signal handlers in the main thread only).

Layout (one file per process per run): topic `/<link>/<in|out>/<MSG_NAME>`, message encoding `json`,
one `jsonschema` schema per message type (see `taipan_link.schema`). log_time = wall clock (ns since
the Unix epoch) when the frame was handed over; publish_time = the process's simulation time in ns
(`sim_time_ns`) at that moment, or log_time for a process without a simulation clock; the MCAP
sequence number counts frames in recording order, which is also the order in the file.
"""
from __future__ import annotations

import atexit
import collections
import json
import os
import shlex
import sys
import threading
import time
from datetime import datetime, timezone
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Mapping

from mcap.writer import CompressionType, Writer

from taipan_link.schema import FrameError, frame_to_json

FLUSH_INTERVAL_S = 0.5       # issue 5: at most about 1 s of messages at risk after a SIGKILL
MAX_QUEUED_FRAMES = 200_000  # ~100 MB of JSON if the writer stalls (e.g. a hung disk); beyond: dropped, counted
# The writer thread shares the GIL with the control loop. A thread that wants the GIL gets it when the
# holder blocks, or else after the switch interval (5 ms by default): the control loop, woken by a
# datagram, could wait that long while the writer works through a batch. While a recorder is open the
# process's switch interval is lowered to this; a process can set its own after creating it. Measured
# (benchmarks/bench_recording.py's lockstep exchange, median of 6 runs on the shared machine): 3,200
# steps/s without recording; with recording 1,600 at 0.2 ms, 2,050 at 0.05 ms, 2,000 at 0.02 ms;
# total CPU per frame unchanged.
WRITER_SWITCH_INTERVAL_S = 0.00005
FORMAT_VERSION = "1"         # bump when the layout above changes, so readers can say what is incompatible
RECORDING_METADATA = "taipan.recording"
DEFAULT_LOG_DIR = "logs"

DIRECTIONS = ("in", "out")
_METADATA = object()   # marks a metadata record in the writer's queue


_switch = {"recorders": 0, "saved": None}


def _switch_interval_while_recording(change: int) -> None:
    """Lower the switch interval while at least one recorder is open; restore it after the last one
    closes (unless the process changed it meanwhile)."""
    _switch["recorders"] += change
    if change > 0 and _switch["recorders"] == 1:
        _switch["saved"] = sys.getswitchinterval()
        if _switch["saved"] > WRITER_SWITCH_INTERVAL_S:
            sys.setswitchinterval(WRITER_SWITCH_INTERVAL_S)
    elif change < 0 and _switch["recorders"] == 0 and sys.getswitchinterval() == WRITER_SWITCH_INTERVAL_S:
        sys.setswitchinterval(_switch["saved"])


class RecordingError(Exception):
    """The recording cannot start (directory or file not writable, disk full at start)."""

    def __init__(self, path: Path | str, reason: str):
        super().__init__(f"cannot record to {path}: {reason}")
        self.path = Path(path)
        self.reason = reason


def log_path(process: str, log_dir: Path | str = DEFAULT_LOG_DIR, *, time_ns: int | None = None,
             pid: int | None = None) -> Path:
    """`<log_dir>/<UTC yyyymmdd-HHMMSS.mmm>-<process>-<pid>.mcap`: fixed-width UTC time first, so
    file names sort by start time."""
    if not process or any(c in process for c in "/\\ \t\n"):
        raise ValueError(f"process name {process!r} must be non-empty, without slashes or spaces")
    time_ns = time.time_ns() if time_ns is None else time_ns
    stamp = datetime.fromtimestamp(time_ns // 1_000_000_000, tz=timezone.utc).strftime("%Y%m%d-%H%M%S")
    millis = (time_ns // 1_000_000) % 1000
    return Path(log_dir) / f"{stamp}.{millis:03d}-{process}-{os.getpid() if pid is None else pid}.mcap"


def open_process_log(process: str, log_dir: Path | str, metadata: dict) -> "McapRecorder":
    """A simulation process's recording of one run, in `log_path(process, log_dir)`. Its simulation
    clock starts at 0, so what arrives before the first frame is stamped 0, not with the wall clock.
    Raises RecordingError (path and reason) when the file cannot be created."""
    recorder = McapRecorder(log_path(process, log_dir), metadata)
    recorder.sim_time_ns = 0
    return recorder


def software_metadata() -> dict[str, str]:
    """Versions and the command line, for the caller's run metadata."""
    def version(package: str) -> str:
        try:
            return importlib_metadata.version(package)
        except importlib_metadata.PackageNotFoundError:
            return "unknown"
    return {
        "taipan_sitl": version("taipan-sitl"),
        "pymavlink": version("pymavlink"),
        "mcap": version("mcap"),
        "python": sys.version.split()[0],
        "command_line": shlex.join([sys.executable] + sys.argv),
        "pid": str(os.getpid()),
    }


def _metadata_strings(name: str, data: Mapping) -> dict[str, str]:
    """MCAP metadata values are strings: keep str as is, write anything else as JSON text (exact for
    floats, so a replay can restore gains bit for bit)."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"metadata name must be a non-empty string, not {name!r}")
    if not isinstance(data, Mapping):
        raise TypeError(f"metadata {name!r} must be a mapping of key -> value, not {type(data).__name__}")
    out = {}
    for key, value in data.items():
        if not isinstance(key, str):
            raise TypeError(f"metadata {name!r}: key {key!r} is not a string")
        try:
            out[key] = value if isinstance(value, str) else json.dumps(value, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"metadata {name}.{key}: {value!r} cannot be stored ({exc})") from None
    return out


class McapRecorder:
    """Record MAVLink frames to one MCAP file; `close()` (or the `with` block) writes the summary.

    Never raises into the caller after start: a failure while writing is reported once on stderr, shown
    by `health` and `ok`, and every frame that may be missing from the file is counted in `dropped`.
    """

    def __init__(self, path: Path | str, metadata: Mapping[str, Mapping] | None = None, *,
                 flush_interval_s: float = FLUSH_INTERVAL_S, stderr=None):
        self.path = Path(path)
        self.sim_time_ns: int | None = None   # the process sets this as its simulation clock advances
        self.recorded = 0                     # frames written to the file (writer thread only)
        self.failure: str | None = None       # the first write failure, if any
        self._dropped_by_caller = 0           # two counters: each thread increments only its own
        self._dropped_by_writer = 0
        self._unflushed = 0                   # frames in the chunk not yet handed to the OS
        self._stderr = stderr
        self._flush_interval_s = float(flush_interval_s)
        self._queue: collections.deque = collections.deque()
        self._sequence = 0
        self._channels: dict[tuple[str, str, int], int] = {}
        self._schemas: dict[int, int] = {}
        self._closed = False       # no more frames accepted; the writer finishes the file
        self._finished = False     # close() saw the writer thread end
        self._reported_full = False          # each "reported once" flag belongs to one thread
        self._reported_bad_call = False
        self._reported_bad_frame = False
        self._wake = threading.Event()
        sections = {RECORDING_METADATA: {"format_version": FORMAT_VERSION, "encoding": "json",
                                         "dialect": "common", "mavlink_version": "2"}}
        for name, data in (metadata or {}).items():
            if name in sections:
                raise ValueError(f"metadata name {name!r} is reserved")
            sections[name] = _metadata_strings(name, data)
        self._file = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # "x": a recording never overwrites another one.
            self._file = open(self.path, "xb")
            self._writer = Writer(self._file, compression=CompressionType.ZSTD)
            self._writer.start(profile="", library=f"taipan-sitl {software_metadata()['taipan_sitl']}")
            for name, data in sections.items():
                self._writer.add_metadata(name, data)
            self._writer.flush()  # a full disk shows here, at start, not minutes later
        except OSError as exc:
            if self._file is not None:
                self._file.close()
                self.path.unlink(missing_ok=True)
            raise RecordingError(self.path, exc.strerror or str(exc)) from exc
        _switch_interval_while_recording(+1)
        self._thread = threading.Thread(target=self._write_loop, name=f"mcap-writer {self.path.name}",
                                        daemon=True)
        self._thread.start()
        atexit.register(self.close)   # an interpreter exit without close() still writes the summary

    # -- calling thread ---------------------------------------------------------------------------

    def record(self, direction: str, link: str, raw: bytes) -> None:
        """Queue one whole MAVLink frame as sent (`out`) or received (`in`) on `link`. Never raises."""
        if self._closed or self.failure is not None or len(self._queue) >= MAX_QUEUED_FRAMES:
            if not self._closed and self.failure is None and not self._reported_full:
                self._reported_full = True
                self._report(f"recording to {self.path}: the writer is {MAX_QUEUED_FRAMES} frames behind "
                             "(disk stalled?); frames are counted, not recorded, until it catches up")
            self._dropped_by_caller += 1
            return
        if direction not in DIRECTIONS or not isinstance(link, str) or not link or "/" in link:
            self._dropped_by_caller += 1
            if not self._reported_bad_call:
                self._reported_bad_call = True
                self._report(f"recording: frame not recorded: direction must be 'in' or 'out' and the link "
                             f"a name without '/', not {direction!r}, {link!r} (further ones are counted silently)")
            return
        log_time = time.time_ns()
        sim_time = self.sim_time_ns
        # deque.append is atomic: the writer thread may pop concurrently.
        self._queue.append((direction, link, bytes(raw), log_time, log_time if sim_time is None else sim_time))
        if self._closed:   # close() ran in between (a signal handler): the frame may not be written
            self._dropped_by_caller += 1

    def add_metadata(self, name: str, data: Mapping) -> None:
        """Add a metadata record later in the run (bad input raises ValueError/TypeError here)."""
        strings = _metadata_strings(name, data)
        if name == RECORDING_METADATA:
            raise ValueError(f"metadata name {name!r} is reserved")
        self._queue.append((_METADATA, name, strings, 0, 0))

    @property
    def dropped(self) -> int:
        """Frames handed to `record()` that may be missing from the file."""
        return self._dropped_by_caller + self._dropped_by_writer

    @property
    def ok(self) -> bool:
        return self.failure is None and self.dropped == 0

    @property
    def health(self) -> str:
        """One line for a STATUSTEXT or a log: "recording ok", or what failed and what was lost."""
        if self.failure is not None:
            return f"recording failed ({self.failure}); {self.dropped} messages not recorded"
        if self.dropped:
            return f"recording: {self.dropped} messages not recorded"
        return "recording ok"

    def close(self, timeout_s: float = 60.0) -> None:
        """Write what is queued and the summary, close the file. Idempotent, and safe from a signal
        handler or after a second Ctrl-C: it only asks the writer thread to finish and waits for it
        (signals never interrupt that thread); a close() interrupted while waiting is completed by the
        next call or at interpreter exit."""
        self._closed = True
        self._wake.set()
        self._thread.join(timeout_s)
        if self._finished:
            return
        if self._thread.is_alive():
            self._report(f"recording to {self.path}: not finished after {timeout_s:g} s (disk stalled?); "
                         "the file has no summary: use `taipan log recover`")
            return
        self._finished = True
        _switch_interval_while_recording(-1)
        atexit.unregister(self.close)
        self._dropped_by_caller += len(self._queue)   # appended after the writer's last look

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    # -- writer thread ----------------------------------------------------------------------------

    def _write_loop(self) -> None:
        while True:
            started = time.monotonic()
            closing = self._closed
            self._write_queued()
            if closing:
                break
            self._guarded(self._flush)
            # One cycle per interval, writing included: a frame waits at most about one interval.
            self._wake.wait(max(0.0, self._flush_interval_s - (time.monotonic() - started)))
        self._guarded(self._finish)

    def _write_queued(self) -> None:
        queue = self._queue
        while queue:
            item = queue.popleft()
            is_frame = item[0] is not _METADATA
            if self.failure is not None:
                self._dropped_by_writer += is_frame
            elif is_frame:
                self._guarded(self._write_frame, *item)
            else:
                self._guarded(self._writer.add_metadata, item[1], item[2])

    def _guarded(self, write, *args) -> None:
        """Run one write step; any failure (disk full, I/O error, or a bug) stops recording, reported."""
        try:
            write(*args)
        except Exception as exc:   # noqa: BLE001 - a thread boundary: report it, never die silently
            self._fail(exc, frames_in_hand=1 if write == self._write_frame else 0)

    def _write_frame(self, direction: str, link: str, raw: bytes, log_time: int, publish_time: int) -> None:
        try:
            codec, data = frame_to_json(raw)
        except FrameError as exc:
            # The link only records whole frames of the dialect; anything else is a caller bug. Count it,
            # say so the first time.
            self._dropped_by_writer += 1
            if not self._reported_bad_frame:
                self._reported_bad_frame = True
                self._report(f"recording: a frame on {link}/{direction} was not recorded: {exc} "
                             "(further ones are counted silently)")
            return
        key = (link, direction, codec.msgid)
        channel_id = self._channels.get(key)
        if channel_id is None:
            schema_id = self._schemas.get(codec.msgid)
            if schema_id is None:
                schema_id = self._writer.register_schema(f"mavlink.{codec.name}", "jsonschema",
                                                         codec.schema_bytes)
                self._schemas[codec.msgid] = schema_id
            channel_id = self._writer.register_channel(
                f"/{link}/{direction}/{codec.name}", "json", schema_id,
                {"link": link, "direction": direction, "msgid": str(codec.msgid)})
            self._channels[key] = channel_id
        self._writer.add_message(channel_id, log_time, data, publish_time, self._sequence)
        self._sequence += 1
        self.recorded += 1
        self._unflushed += 1

    def _flush(self) -> None:
        if self.failure is None and self._unflushed:
            self._writer.flush()   # ends the chunk and hands it to the OS: a SIGKILL cannot lose it now
            self._unflushed = 0

    def _finish(self) -> None:
        try:
            if self.failure is None:
                self._writer.finish()
        finally:
            self._file.close()   # after a failure: the file keeps every chunk flushed before it

    def _fail(self, exc: Exception, frames_in_hand: int) -> None:
        # The frames of the chunk that did not reach the OS are lost with it, and the frame in hand.
        self.recorded -= self._unflushed
        self._dropped_by_writer += self._unflushed + frames_in_hand
        self._unflushed = 0
        if self.failure is None:
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else repr(exc)
            self.failure = f"{self.path}: {reason}"
            self._report(f"recording to {self.path} failed: {reason}; "
                         "later messages are counted, not recorded")

    def _report(self, text: str) -> None:
        print(text, file=self._stderr or sys.stderr, flush=True)
