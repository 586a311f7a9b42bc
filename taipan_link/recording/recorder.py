"""MCAP recording of every MAVLink frame a process sends or receives: the recording process's side.

`record()` only timestamps each frame and writes it to a pipe; a writer process
(`taipan_link.recording.writer_process`), forked when the recorder opens, encodes and writes the file, so the
control loop never shares an interpreter lock with the encoding. The file's layout is
`taipan_link.recording.layout`.

What this gives:
- a SIGKILL (or a crash) of the recording process loses nothing it handed over: the writer sees the
  pipe close and finishes the file, summary included;
- if the writer itself dies (the whole process group killed, the machine stopping), the file keeps
  every chunk flushed before: at most about one flush interval is lost, and `taipan log recover` reads
  the rest;
- a signal handler can never interrupt the MCAP writer half-way through a record.

The simulation clock is the caller's: `set_sim_time_ns(t)` once per frame stamps every frame recorded
after it until the next call; without a clock publish_time repeats log_time. It goes to publish_time,
the wall clock to log_time; with `sim_log_time` (a lockstep process) the other way round, so that a
lockstep run's timeline is its simulated time (the file says which: `layout.sim_clock_in_log_time`).

Needs `os.fork` (Linux, macOS). `record`, `set_sim_time_ns` and `add_metadata` are called from one thread.
"""
from __future__ import annotations

import atexit
import fcntl
import json
import mmap
import os
import select
import signal
import sys
import time
import weakref
from pathlib import Path
from typing import Mapping

from taipan_link.recording import layout
# Where a process log goes and what it says of the software: taipan_link.recording.log_names, importable from
# here too.
from taipan_link.recording.log_names import DEFAULT_LOG_DIR, log_path, open_private, software_metadata
from taipan_link.recording.mcap_writer import McapWriter
from taipan_link.reading.metadata import metadata_strings
from taipan_link.recording.writer_process import (FLUSH_INTERVAL_S, KIND_METADATA, KIND_OF_DIRECTION, MAX_NAME_BYTES,
                                        PIPE_RECORD, PIPE_SIZE, STATUS_SIZE, read_status, run_writer)

# Frames the writer has not taken yet wait in the pipe, then in the recording process's memory (a
# writer stalled by a hung disk); beyond this many bytes (~300,000 frames) they are dropped and counted.
MAX_UNSENT_BYTES = 64 * 1024 * 1024
_MAX_SIM_TIME_NS = 2**63 - 1   # publish_time travels the pipe as a signed 64-bit integer

_open_recorders: "weakref.WeakSet[McapRecorder]" = weakref.WeakSet()


def _after_fork_in_child() -> None:
    """Any process forked from a recording one (a writer included) lets go of the recorders' pipes: a
    writer only sees the end of its input once every copy of the pipe's write end is closed."""
    for recorder in list(_open_recorders):
        recorder._release_after_fork()


os.register_at_fork(after_in_child=_after_fork_in_child)

__all__ = ["DEFAULT_LOG_DIR", "MAX_UNSENT_BYTES", "McapRecorder", "RecordingError", "log_path",
           "open_process_log", "software_metadata"]


class RecordingError(Exception):
    """The recording cannot start (directory or file not writable, disk full at start)."""

    def __init__(self, path: Path | str, reason: str):
        super().__init__(f"cannot record to {path}: {reason}")
        self.path = Path(path)
        self.reason = reason


def open_process_log(process: str, log_dir: Path | str, metadata: dict,
                     sim_log_time: bool = False) -> "McapRecorder":
    """A simulation process's recording of one run, in `log_path(process, log_dir)`. Its simulation
    clock starts at 0, so what arrives before the first frame is stamped 0, not with the wall clock;
    `sim_log_time` (lockstep) puts that clock in log_time. Raises RecordingError (path and reason)
    when the file cannot be created."""
    recorder = McapRecorder(log_path(process, log_dir), metadata, sim_log_time=sim_log_time)
    recorder.set_sim_time_ns(0)
    return recorder


class McapRecorder:
    """Record MAVLink frames to one MCAP file; `close()` (or the `with` block) writes the summary.

    Never raises into the caller after start: a failure while writing is reported once on stderr, shown
    by `health` and `ok`, and every frame that may be missing from the file is counted in `dropped`.
    """

    def __init__(self, path: Path | str, metadata: Mapping[str, Mapping] | None = None, *,
                 flush_interval_s: float = FLUSH_INTERVAL_S, sim_log_time: bool = False):
        self.path = Path(path)
        # The simulation time of what is recorded now (None: none, the wall clock instead); from 0 when it
        # is the log_time, so that a lockstep file's timeline never holds the wall clock.
        self._sim_time_ns: int | None = 0 if sim_log_time else None
        self._sim_log_time = bool(sim_log_time)   # the writer swaps the two times (module docstring)
        self._flush_interval_s = float(flush_interval_s)
        self._sent = 0                 # frames handed to the writer (in the pipe or waiting to go in)
        self._dropped_here = 0         # frames refused or lost before they reached the writer
        self._failure_here: str | None = None
        self._unsent = bytearray()     # records the pipe had no room for yet, in order
        self._names: dict[str, bytes] = {}
        self._closed = False           # no more frames accepted; the writer finishes the file
        self._finished = False         # close() saw the writer exit
        self._reported_full = False
        self._reported_bad_call = False
        sections = {layout.RECORDING_METADATA: layout.recording_metadata(
            layout.LOG_TIME_SIMULATION if sim_log_time else layout.LOG_TIME_WALL)}
        for name, data in (metadata or {}).items():
            if name in sections:
                raise ValueError(f"metadata name {name!r} is reserved")
            sections[name] = metadata_strings(name, data)
        file = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # A recording never overwrites another one, and only its owner may read it.
            file = open_private(self.path)
            writer = McapWriter(file)
            writer.start(profile="", library=f"taipan-sitl {software_metadata()['taipan_sitl']}")
            for name, data in sections.items():
                writer.add_metadata(name, data)
            writer.flush()
            file.flush()   # a full disk shows here, at start, not minutes later; and nothing stays
            # buffered in this process's copy of the file when the writer takes it over
        except OSError as exc:
            if file is not None:
                try:
                    file.close()   # flushes again, fails again on a full disk, but closes the descriptor
                except OSError:
                    pass
                self.path.unlink(missing_ok=True)   # nothing left behind: not even an empty file
            raise RecordingError(self.path, exc.strerror or str(exc)) from exc
        self._status = mmap.mmap(-1, STATUS_SIZE)   # anonymous and shared: the forked writer writes it
        read_fd, self._pipe = os.pipe()
        try:
            self._start_writer(writer, file, read_fd)
        except OSError as exc:   # no process to be had (EAGAIN, ENOMEM): as clear as a file not writable
            _open_recorders.discard(self)
            os.close(self._pipe)
            self.path.unlink(missing_ok=True)
            raise RecordingError(self.path, f"cannot start the writer process: {exc.strerror or exc}") from exc
        finally:
            file.close()       # the writer has its own copy; this one had nothing left to write
            os.close(read_fd)
        os.set_blocking(self._pipe, False)
        atexit.register(self.close)   # an interpreter exit without close() still writes the summary

    def _start_writer(self, writer: McapWriter, file, read_fd: int) -> None:
        if hasattr(fcntl, "F_SETPIPE_SZ"):
            try:
                fcntl.fcntl(self._pipe, fcntl.F_SETPIPE_SZ, PIPE_SIZE)
            except OSError:
                pass   # the default (64 KB) only means the memory buffer takes over sooner
        _open_recorders.add(self)
        # Ctrl-C reaches the whole process group and a launcher's SIGTERM may too: the writer ignores
        # both and finishes when the recording process closes the pipe (or dies). Blocked across the
        # fork so that the writer never runs the recording process's handlers.
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        try:
            self._pid = os.fork()
            if self._pid == 0:
                run_writer(writer, file, read_fd, self._status, self._flush_interval_s, blocked,
                           self._sim_log_time)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)

    def _release_after_fork(self) -> None:
        """In a forked child: this recorder belongs to the parent. Close our copy of its pipe and make
        every later call a no-op here."""
        if not self._closed:
            self._closed = self._finished = True
            try:
                os.close(self._pipe)
            except OSError:
                pass
        atexit.unregister(self.close)

    # -- the recording process's side -------------------------------------------------------------

    @property
    def sim_time_ns(self) -> int | None:
        """The simulation time (ns) stamped on frames recorded now; None: they get the wall clock."""
        return self._sim_time_ns

    def set_sim_time_ns(self, t: int | None) -> None:
        """The process's simulation clock, set as it advances (once per frame): every frame recorded
        until the next call gets `t` as its publish_time. A value the file cannot hold is a ValueError
        (TypeError if not an int) and changes nothing."""
        if t is not None and (type(t) is not int or not 0 <= t <= _MAX_SIM_TIME_NS):
            if type(t) is not int:   # bool and float included: a caller's bug, not a time
                raise TypeError(f"simulation time must be an int of nanoseconds or None, not {t!r}")
            raise ValueError(f"simulation time {t} ns is outside 0 .. 2**63 - 1")
        self._sim_time_ns = t

    def record(self, direction: str, link: str, raw: bytes) -> None:
        """Hand one whole MAVLink frame, as sent (`out`) or received (`in`) on `link`, to the writer.
        Never raises, never blocks."""
        if self._closed or self._failure_here is not None:
            self._dropped_here += 1
            return
        name = self._names.get(link) if isinstance(link, str) else None
        if name is None or direction not in KIND_OF_DIRECTION:
            if not self._valid_call(direction, link):
                return
            name = self._names[link] = link.encode()
        log_time = time.time_ns()
        sim_time = self._sim_time_ns
        try:
            record = PIPE_RECORD.pack(KIND_OF_DIRECTION[direction], len(name), len(raw), log_time,
                                      log_time if sim_time is None else sim_time) + name + raw
        except TypeError:   # not bytes: counted like a call with a bad direction or link
            self._valid_call(direction, None)
            return
        self._send(record)

    def record_many(self, direction: str, link: str, frames: list) -> None:
        """`record` of each frame in turn (the frames of one datagram), handed over in one write: the
        same records, one system call and one wake-up of the writer. Never raises, never blocks."""
        if len(frames) == 1:
            self.record(direction, link, frames[0])
            return
        if self._closed or self._failure_here is not None:
            self._dropped_here += len(frames)
            return
        name = self._names.get(link) if isinstance(link, str) else None
        if name is None or direction not in KIND_OF_DIRECTION:
            if not self._valid_call(direction, link):
                self._dropped_here += len(frames) - 1   # _valid_call counted one
                return
            name = self._names[link] = link.encode()
        log_time = time.time_ns()
        sim_time = self._sim_time_ns
        kind, publish_time, pack = KIND_OF_DIRECTION[direction], log_time if sim_time is None else sim_time, \
            PIPE_RECORD.pack
        try:
            records = b"".join([pack(kind, len(name), len(raw), log_time, publish_time) + name + raw
                                for raw in frames])
        except TypeError:   # one is not bytes: one by one, so the others are recorded and it is counted
            for raw in frames:
                self.record(direction, link, raw)
            return
        self._send(records, len(frames))

    def _valid_call(self, direction, link) -> bool:
        if (direction in KIND_OF_DIRECTION and layout.is_link_name(link)
                and len(link.encode()) <= MAX_NAME_BYTES):
            return True
        self._dropped_here += 1
        if not self._reported_bad_call:
            self._reported_bad_call = True
            self._report(f"recording: frame not recorded: direction must be 'in' or 'out' and the link a "
                         f"name without '/', not {direction!r}, {link!r} (further ones are counted silently)")
        return False

    def _send(self, record: bytes, frame: int = 1) -> None:
        """Into the pipe if it has room, else behind what is already waiting; `frame` frames (0 for
        metadata) counted in `_sent`."""
        if len(self._unsent) + len(record) > MAX_UNSENT_BYTES:
            self._dropped_here += frame
            if not self._reported_full:
                self._reported_full = True
                self._report(f"recording to {self.path}: the writer is {MAX_UNSENT_BYTES >> 20} MB behind "
                             "(disk stalled?); frames are counted, not recorded, until it catches up")
            return
        self._sent += frame
        try:
            if self._unsent:
                self._unsent += record
                del self._unsent[:os.write(self._pipe, self._unsent)]
            else:
                written = os.write(self._pipe, record)
                if written < len(record):
                    self._unsent += record[written:]
        except BlockingIOError:   # the pipe is full: behind the rest (already there if there was a rest)
            if not self._unsent:
                self._unsent += record
        except OSError as exc:   # EPIPE: the writer is gone (EBADF: close() ran in between, from a
            if not self._closed:  # signal handler; the frame counts as sent, and so as dropped)
                self._writer_lost(exc)

    def _writer_lost(self, exc: OSError) -> None:
        if self._failure_here is None:
            self._failure_here = f"{self.path}: the writer process has stopped ({exc.strerror or exc})"
            self._report(f"recording to {self.path} failed: the writer process has stopped; "
                         "later messages are counted, not recorded")
        self._unsent.clear()

    def add_metadata(self, name: str, data: Mapping) -> None:
        """Add a metadata record later in the run (bad input raises ValueError/TypeError here)."""
        strings = metadata_strings(name, data)
        if name == layout.RECORDING_METADATA:
            raise ValueError(f"metadata name {name!r} is reserved")
        if self._closed or self._failure_here is not None:
            self._report(f"recording to {self.path}: metadata {name!r} not recorded: "
                         + ("the recorder is closed" if self._closed else self._failure_here or ""))
            return
        encoded_name, payload = name.encode(), json.dumps(strings).encode()
        if len(encoded_name) > MAX_NAME_BYTES:
            raise ValueError(f"metadata name {name[:40]!r}... is longer than {MAX_NAME_BYTES} bytes")
        self._send(PIPE_RECORD.pack(KIND_METADATA, len(encoded_name), len(payload), 0, 0)
                   + encoded_name + payload, frame=False)

    @property
    def recorded(self) -> int:
        """Frames written to the file so far (the writer's count)."""
        return read_status(self._status)[0]

    def _state(self) -> tuple[str | None, int]:
        """(failure, dropped) from one read of the writer's shared status."""
        recorded, dropped_by_writer, failure = read_status(self._status)
        if self._failure_here is not None:
            failure = self._failure_here
        if self._finished:   # whatever the writer did not record is missing, even if it was killed
            return failure, self._dropped_here + self._sent - recorded
        return failure, self._dropped_here + dropped_by_writer

    @property
    def failure(self) -> str | None:
        """The first write failure, if any."""
        return self._state()[0]

    @property
    def dropped(self) -> int:
        """Frames handed to `record()` that may be missing from the file."""
        return self._state()[1]

    @property
    def ok(self) -> bool:
        failure, dropped = self._state()
        return failure is None and dropped == 0

    @property
    def health(self) -> str:
        """One line for a STATUSTEXT or a log: "recording ok", or what failed and what was lost."""
        if self.failure is not None:
            return f"recording failed ({self.failure}); {self.dropped} messages not recorded"
        if self.dropped:
            return f"recording: {self.dropped} messages not recorded"
        return "recording ok"

    def close(self, timeout_s: float = 60.0) -> None:
        """Hand over what waits, let the writer write the summary, wait until it has. Idempotent, and safe
        from a signal handler or after a second Ctrl-C: a close() interrupted while waiting is completed
        by the next call or at interpreter exit."""
        deadline = time.monotonic() + timeout_s
        if not self._closed:
            self._closed = True
            self._hand_over_unsent(deadline)
            os.close(self._pipe)   # the writer reads the end of its input, finishes the file and exits
            _open_recorders.discard(self)
        if self._finished:
            return
        status = 0
        while True:
            try:
                pid, status = os.waitpid(self._pid, os.WNOHANG)
            except ChildProcessError:   # reaped by someone else (SIGCHLD ignored): its code is unknown
                break
            if pid:
                break
            if time.monotonic() >= deadline:
                self._report(f"recording to {self.path}: not finished after {timeout_s:g} s (disk stalled?); "
                             f"the writer goes on in process {self._pid}; until it ends the file has no summary")
                return
            time.sleep(0.002)
        self._finished = True
        atexit.unregister(self.close)
        code = os.waitstatus_to_exitcode(status)
        if code != 0 and self.failure is None:
            self._failure_here = f"{self.path}: the writer process ended with {code}"
            self._report(f"recording to {self.path} failed: the writer process ended with {code}")

    def _hand_over_unsent(self, deadline: float) -> None:
        """Waits (up to the deadline) for the pipe to take what the memory holds."""
        while self._unsent and self._failure_here is None:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not select.select((), (self._pipe,), (), remaining)[1]:
                break
            try:
                del self._unsent[:os.write(self._pipe, self._unsent)]
            except BlockingIOError:
                continue
            except OSError as exc:
                self._writer_lost(exc)
        # What could not be handed over shows in `dropped` (sent, never recorded).
        self._unsent.clear()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def _report(self, text: str) -> None:
        print(text, file=sys.stderr, flush=True)
