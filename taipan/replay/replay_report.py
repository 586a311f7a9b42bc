"""A replay's report: recorded and replayed outputs paired in order, their differences, the verdict.

docs/replay.md has the report's fields.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from taipan_link.endpoint.identity import frame_identity, identity_frame
from taipan_link.recording.schema import codec_for, decode_frame, frame_header


class ReplayError(Exception):
    """The log cannot be replayed by this software; the message says what is missing or incompatible."""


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


class Comparator:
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
            worst = max(diffs, key=diffs.__getitem__, default=None)
            if worst is not None and diffs[worst] > r.max_difference:
                r.max_difference, r.max_difference_field = diffs[worst], worst
            if r.first_mismatch is None:
                r.first_mismatch = Mismatch(index, rec_name, rec_fields.get("time_usec"), differing)
        extra = r.replayed - r.recorded
        if 0 < extra <= excusable_tail:
            r.unrecorded_tail = extra
