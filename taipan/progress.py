"""A one-line progress display for long runs: simulation time and depth, only on a terminal.

Redirected output (a pipe, a CI log, `--json`) gets nothing from here, so machine-readable output stays
clean; a terminal gets one line rewritten in place with a carriage return, at most ``max_hz`` times a
second so that drawing never slows the run it reports on.
"""
from __future__ import annotations

import sys
import threading
import time
from typing import TextIO

BAR_WIDTH = 24


def format_progress(sim_time_s: float, total_s: float, depth_m: float | None, extra: str = "") -> str:
    """The text of one progress line, e.g. ``[#####.....]  12.0/60.0 s sim  depth 1.84 m``."""
    fraction = 0.0 if total_s <= 0 else min(max(sim_time_s / total_s, 0.0), 1.0)
    filled = int(round(fraction * BAR_WIDTH))
    bar = "#" * filled + "." * (BAR_WIDTH - filled)
    depth = "  --  " if depth_m is None else f"{depth_m:6.2f}"
    line = f"[{bar}] {sim_time_s:7.1f}/{total_s:.1f} s sim  depth {depth} m"
    return f"{line}  {extra}" if extra else line


class Progress:
    """Draws `format_progress` lines on ``stream`` if it is a terminal; a no-op otherwise."""

    def __init__(self, total_s: float, stream: TextIO | None = None, enabled: bool | None = None,
                 max_hz: float = 10.0, clock=time.monotonic):
        self.total_s = float(total_s)
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = bool(isatty and isatty()) if enabled is None else enabled
        self._min_interval_s = 1.0 / max_hz
        self._clock = clock
        self._last_draw = -float("inf")
        self._width = 0
        self._lock = threading.Lock()  # `note` may come from another thread (a child's stderr reader)

    def update(self, sim_time_s: float, depth_m: float | None, extra: str = "", force: bool = False) -> None:
        if not self.enabled:
            return
        now = self._clock()
        if not force and now - self._last_draw < self._min_interval_s:
            return
        self._last_draw = now
        line = format_progress(sim_time_s, self.total_s, depth_m, extra)
        with self._lock:
            # Pad with spaces so a shorter line fully overwrites a longer previous one.
            self.stream.write("\r" + line.ljust(self._width))
            self.stream.flush()
            self._width = len(line)

    def note(self, text: str) -> None:
        """A message line (on the stream, terminal or not) that does not tangle with the progress line:
        the progress line is wiped, the message printed, and the next update draws it again below."""
        with self._lock:
            if self._width:
                self.stream.write("\r" + " " * self._width + "\r")
                self._width = 0
            self.stream.write(text + "\n")
            self.stream.flush()

    def close(self) -> None:
        """End the progress line so later output starts on a fresh line."""
        if self.enabled and self._width:
            self.stream.write("\n")
            self.stream.flush()
        self._width = 0

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
