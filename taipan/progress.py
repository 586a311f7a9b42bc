"""Progress of a long loop on stderr: done/total, rate and time left (`taipan run`, `compare`, campaigns).

    from taipan.progress import Progress

    with Progress(52, "compare", unit="runs") as progress:   # stream: sys.stderr unless given
        for case in cases:
            run(case)
            progress.advance()          # one more done; advance(n, detail) for n at once; thread-safe

    progress.update(done, detail="depth 1.84 m")   # or the amount done so far, with a note after it
    progress.note("a message")                     # a line of its own, above the progress line
    progress.begin()                               # the rate's clock starts now (after a start-up;
                                                   # with Progress(..., started=False), the first line too)

What the stream gets depends on what it is:
- a terminal: one line rewritten in place with a carriage return, at most ``max_hz`` times a second (so
  that drawing never slows what it reports on), ended with a newline by `close`;
- anything else (a pipe, a file, a CI log): a plain line at the start, then when more is done and either
  another ``plain_every`` of the total or ``plain_every_s`` seconds have passed since the last line, and
  at the end (the total reached, or `close`);
- ``quiet=True``: nothing (for `--quiet`; `--json` output goes to stdout, so stderr's lines never mix
  with it).

The rate is the mean since the start (done / wall time since creation or `begin`), the time left what
remains at that rate; ``rate_text`` formats the rate differently (`taipan run`: simulated seconds per
second as "12.3x real time"). A Progress is a context manager: leaving it calls `close`.
"""
from __future__ import annotations

import math
import sys
import threading
import time
from typing import Callable, TextIO

BAR_WIDTH = 24
PLAIN_EVERY = 0.1        # a plain line per 10 % done ...
PLAIN_EVERY_S = 5.0      # ... or per 5 s, whichever comes first: a CI log gets a dozen lines, not thousands


def _amount(value: float, integral: bool) -> str:
    return f"{int(round(value))}" if integral else f"{value:.1f}"


def _duration(seconds: float) -> str:
    """0:07, 3:25, 1:02:03."""
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    return (f"{hours}:{rest // 60:02d}:{rest % 60:02d}" if hours else f"{rest // 60}:{rest % 60:02d}")


def format_progress(done: float, total: float, elapsed_s: float, label: str = "", unit: str = "",
                    detail: str = "", bar: bool = True,
                    rate_text: Callable[[float], str] | None = None) -> str:
    """One progress line, e.g. ``compare [######..................] 12/52 runs  0.85 runs/s  0:47 left``.

    An int total (and count) is shown as whole numbers, a float one with a decimal; the rate and the
    time left are "--" until something is done."""
    fraction = 0.0 if total <= 0 else min(max(done / total, 0.0), 1.0)
    integral = isinstance(total, int) and isinstance(done, int)
    parts = [label] if label else []
    if bar:
        filled = int(round(fraction * BAR_WIDTH))
        parts.append("[" + "#" * filled + "." * (BAR_WIDTH - filled) + "]")
    count = f"{_amount(done, integral)}/{_amount(total, integral)}" + (f" {unit}" if unit else "")
    parts.append(count if bar else f"{count} ({fraction:.0%})")
    rate = done / elapsed_s if elapsed_s > 0 and done > 0 else None
    if rate is None:
        parts += ["--", "-- left"]
    else:
        parts.append(rate_text(rate) if rate_text else
                     f"{rate:.0f} {unit or 'done'}/s" if rate >= 100 else f"{rate:.3g} {unit or 'done'}/s")
        parts.append(f"{_duration(max(total - done, 0.0) / rate)} left")
    if detail:
        parts.append(detail)
    return "  ".join(parts)


class Progress:
    """A progress reporter for ``total`` units of work, on ``stream`` (default sys.stderr)."""

    def __init__(self, total: float, label: str = "", stream: TextIO | None = None, *, unit: str = "",
                 quiet: bool = False, tty: bool | None = None, max_hz: float = 10.0,
                 plain_every: float = PLAIN_EVERY, plain_every_s: float = PLAIN_EVERY_S,
                 rate_text: Callable[[float], str] | None = None, clock: Callable[[], float] = time.monotonic,
                 started: bool = True):
        if not (isinstance(total, (int, float)) and math.isfinite(total) and total >= 0):
            raise ValueError(f"progress total must be a finite number >= 0, got {total!r}")
        self.total = total
        self.label, self.unit, self.rate_text = label, unit, rate_text
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty()) if tty is None else tty
        self.quiet = quiet
        self.done: float = 0
        self.detail = ""
        self._clock = clock
        self._start = clock()
        self._min_interval_s = 1.0 / max_hz
        self._plain_every, self._plain_every_s = plain_every, plain_every_s
        self._last_draw = -math.inf
        self._last_plain_done = 0.0
        self._drawn_done: float | None = None
        self._width = 0
        self._closed = False
        self._lock = threading.RLock()  # advance/note may come from worker or stderr-reader threads
        self._started = started
        if started and not quiet:   # at once: the total, and that work has begun
            self._set(0, "", force=True)

    # -- what the caller reports ---------------------------------------------------------------------
    def advance(self, n: float = 1, detail: str | None = None) -> None:
        """``n`` more units done (and, if given, the note shown after the numbers)."""
        with self._lock:
            self._set(self.done + n, self.detail if detail is None else detail, force=False)

    def update(self, done: float, detail: str | None = None, force: bool = False) -> None:
        """The amount done so far (and, if given, the note shown after the numbers)."""
        with self._lock:
            self._set(done, self.detail if detail is None else detail, force)

    def begin(self) -> None:
        """The work itself starts now: the rate is measured from here (after a start-up that is not
        part of it, e.g. `taipan run` starting and configuring its processes); made with
        ``started=False``, nothing is shown before this (so a start-up that fails prints only its error)."""
        with self._lock:
            self._start = self._clock()
            if not self._started:
                self._started = True
                if not self.quiet:
                    self._set(self.done, self.detail, force=True)

    def note(self, text: str) -> None:
        """A message line, shown whatever the stream (quiet too: it is not progress), that does not tangle
        with the progress line: the line is wiped, the message printed, and the next update redraws."""
        with self._lock:
            self._wipe()
            self.stream.write(text + "\n")
            self.stream.flush()

    def close(self) -> None:
        """The last line (off a terminal: the final count), then a newline so later output starts clean."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self.quiet:
                return
            if self.tty:
                if self._width:
                    if self._drawn_done != self.done:
                        self._draw()
                    self.stream.write("\n")
                    self.stream.flush()
                    self._width = 0
            elif self._drawn_done is not None and self._drawn_done != self.done:
                self._plain()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- drawing -------------------------------------------------------------------------------------
    def line(self, bar: bool | None = None) -> str:
        return format_progress(self.done, self.total, self._clock() - self._start, self.label, self.unit,
                               self.detail, self.tty if bar is None else bar, self.rate_text)

    def _set(self, done: float, detail: str, force: bool) -> None:
        self.done, self.detail = done, detail
        if self.quiet or self._closed or not self._started:
            return
        now = self._clock()
        if self.tty:
            if done >= self.total and self._drawn_done == done and not force:
                return   # finished and shown: what follows (shutting down) is not the work's rate
            if force or now - self._last_draw >= self._min_interval_s or done >= self.total != self._drawn_done:
                self._last_draw = now
                self._draw()
            return
        step = self._plain_every * self.total
        if (force or self._drawn_done is None and done > 0 or done - self._last_plain_done >= step > 0
                or now - self._last_draw >= self._plain_every_s and done != self._drawn_done
                or done >= self.total > self._last_plain_done):
            self._last_draw, self._last_plain_done = now, done
            self._plain()

    def _draw(self) -> None:
        text = self.line()
        # Pad with spaces so a shorter line fully overwrites a longer previous one.
        self.stream.write("\r" + text.ljust(self._width))
        self.stream.flush()
        self._width = len(text)
        self._drawn_done = self.done

    def _plain(self) -> None:
        self.stream.write(self.line(bar=False) + "\n")
        self.stream.flush()
        self._drawn_done = self.done

    def _wipe(self) -> None:
        if self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self._width = 0
