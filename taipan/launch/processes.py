"""Supervision of the two child processes of a run: start them, read their announced ports and logs,
stop them (SIGINT -> SIGTERM -> SIGKILL), and make sure none outlives the launcher.

It knows nothing of what the processes are configured to do: the caller gives their command lines.
"""
from __future__ import annotations

import ctypes
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from typing import Callable

STARTUP_TIMEOUT_S = 30.0  # a process prints its ports after importing numpy/scipy: slow on a loaded machine
STOP_GRACE_S = 5.0        # SIGINT -> SIGTERM -> SIGKILL, each after this long


# The recording writers' niceness beside a placed pair: they are buffered (the pipe, then the recording
# process's memory) and the exchange is not, so they mostly take the CPU the pair leaves instead of
# stopping the pair while they encode a batch. 10 (about a tenth of a core against a busy process)
# keeps them nearly up with a 600 s run; at 19 they fell ~half behind and the run's end waited over a
# second for them (benchmarks/README.md).
WRITER_NICENESS = 10


def place_pair(sitl_pid: int, autopilot_pid: int) -> bool:
    """The SITL and the autopilot each on a CPU of its own (the first two this process may use), their
    recording writers (forked before this, so they keep every CPU) at WRITER_NICENESS; False if fewer
    than two CPUs or no affinity (not Linux). Without it, Linux wakes the autopilot on the SITL's CPU
    (the waker's, for its cache): in lockstep the two then take turns there while the SITL could
    already be computing the next frame (taipan_sitl.process `_next_frame`), and the step takes twice
    as long."""
    if not hasattr(os, "sched_setaffinity"):
        return False
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return False
    try:
        os.sched_setaffinity(sitl_pid, {cpus[0]})
        os.sched_setaffinity(autopilot_pid, {cpus[1]})
        for pid in (sitl_pid, autopilot_pid):
            with open(f"/proc/{pid}/task/{pid}/children") as f:
                for child in f.read().split():
                    os.setpriority(os.PRIO_PROCESS, int(child), WRITER_NICENESS)
    except OSError:   # gone already, or a CPU set that refuses it: unplaced is still correct
        return False
    return True


class LaunchError(RuntimeError):
    """A process failed to start, died, or a configuration command failed."""


try:  # looked up here, in the parent: the child between fork and exec must only make the call
    _PRCTL = ctypes.CDLL(None, use_errno=True).prctl if sys.platform == "linux" else None
except (OSError, AttributeError):
    _PRCTL = None
PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """Child side of Popen: get SIGTERM if the launcher itself dies, so no orphan keeps running."""
    if _PRCTL is not None:     # (Popen is given this only where it is not)
        _PRCTL(PR_SET_PDEATHSIG, signal.SIGTERM)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 free now, for a child to bind: the kernel's pick of an ephemeral port,
    released at once. Another process could take it before the child binds (the child then exits 2,
    port in use, and the launch fails with that message); ephemeral picks are spread over ~28000 ports."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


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


class Processes:
    """The SITL and the autopilot of one run; `stop` them in any case (a context manager)."""

    def __init__(self, sitl_argv: list[str], autopilot_argv: list[str], sim_port: int,
                 echo_stderr: bool | Callable[[str], None] = True, at_once: bool = False):
        """The SITL's command line binds it to `sim_port`, the autopilot's talks to it. `at_once`: the
        autopilot starts with the SITL (each spends a few tenths of a second importing and setting up,
        side by side then), not once the SITL has bound its port; only for an autopilot whose first
        words to the SITL may be lost at no cost: one that says nothing on the sim link before it is armed,
        or a real-time one, whose next tick repeats them a period later (a lockstep hello lost would be
        repeated only a second later)."""
        self.sitl = ManagedProcess("taipan-sitl", sitl_argv, echo_stderr)
        self.autopilot: ManagedProcess | None = None
        try:
            if at_once:
                self.autopilot = ManagedProcess("taipan-autopilot", autopilot_argv, echo_stderr)
            self.sim_port = self.sitl.read_port("SIM_PORT")
            if self.sim_port != sim_port:
                raise LaunchError(f"taipan-sitl: bound sim port {self.sim_port}, not {sim_port}")
            self.logs = {"sitl": self.sitl.read_tag("LOG")}
            if not at_once:
                self.autopilot = ManagedProcess("taipan-autopilot", autopilot_argv, echo_stderr)
            assert self.autopilot is not None     # started at once or now
            self.gcs_port = self.autopilot.read_port("GCS_PORT")
            self.logs["autopilot"] = self.autopilot.read_tag("LOG")
        except BaseException:
            self.stop()
            raise

    @property
    def pids(self) -> dict[str, int | None]:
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
