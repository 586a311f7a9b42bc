"""A recording's counts, time spans, metadata, completeness and damage in one object (`summarize`), for
`taipan log info/check/plot` and the tests: the messages walked as every reader walks them
(`taipan_link.reading.reader`), and a complete file's summary checked against what the walk found.
"""
from __future__ import annotations

import os
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from taipan_link.recording import layout
from taipan_link.reading.mcap_scan import MAGIC, RECORD_HEADER_SIZE, LinearScan
from taipan_link.reading.mcap_summary import FOOTER, footer_problem
from taipan_link.reading.reader import _iter_messages, _open, read_head


@dataclass
class TopicSummary:
    count: int = 0
    first_log_time: int = 0
    last_log_time: int = 0


@dataclass
class LogSummary:
    path: str
    complete: bool
    message_count: int
    first_log_time: int | None
    last_log_time: int | None
    first_publish_time: int | None
    last_publish_time: int | None
    sim_time: bool               # the file has a simulation clock (`Clocks`: in publish_time or log_time)
    topics: dict[str, TopicSummary] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    stopped: str | None = None   # why the reading ended early (a crashed file's torn tail), None if it did not
    damage: list[str] = field(default_factory=list)   # what was found wrong (and skipped)
    lost: str = ""               # what was lost, in one phrase ("" if nothing)
    sim_log_time: bool = False   # log_time is the simulation clock, publish_time the wall (`Clocks`)

    @property
    def first_sim_time(self) -> int | None:
        return self.first_log_time if self.sim_log_time else self.first_publish_time

    @property
    def last_sim_time(self) -> int | None:
        return self.last_log_time if self.sim_log_time else self.last_publish_time

    @property
    def first_wall_time(self) -> int | None:
        return self.first_publish_time if self.sim_log_time else self.first_log_time

    @property
    def last_wall_time(self) -> int | None:
        return self.last_publish_time if self.sim_log_time else self.last_log_time

    @property
    def duration_s(self) -> float:
        """The wall-clock time the recording took."""
        first, last = self.first_wall_time, self.last_wall_time
        if first is None or last is None:       # (both None or neither: set together)
            return 0.0
        return (last - first) / 1e9

    @property
    def ok(self) -> bool:
        """Complete and undamaged: every check passed."""
        return self.complete and self.stopped is None and not self.damage


def _summary_damage(stream, summary, scan: LinearScan, count: int) -> list[str]:
    """What a complete file's summary says that the data section does not."""
    damage = []
    statistics = summary.statistics
    if statistics is not None:
        if statistics.message_count != count:
            damage.append(f"the summary counts {statistics.message_count} messages, {count} were read")
        if statistics.chunk_count != scan.chunks:
            damage.append(f"the summary counts {statistics.chunk_count} chunks, {scan.chunks} were found")
    indexed = sorted(index.chunk_start_offset for index in summary.chunk_indexes)
    if indexed != sorted(scan.chunk_offsets):
        damage.append("the chunk index does not point at the chunks found")
    if not scan.data_end:
        damage.append("no data end record before the summary")
    elif scan.data_section_crc:
        stream.seek(0)
        # The data section CRC covers every byte from the magic up to the data end record's CRC field.
        data_end = _data_end_offset(stream)
        if data_end is not None:
            stream.seek(0)
            crc, remaining = 0, data_end + RECORD_HEADER_SIZE
            while remaining:
                piece = stream.read(min(remaining, 1 << 20))
                if not piece:
                    break
                crc, remaining = zlib.crc32(piece, crc), remaining - len(piece)
            if crc != scan.data_section_crc:
                damage.append("data section CRC mismatch")
    return damage


def _data_end_offset(stream) -> int | None:
    """Offset of the data end record: it is the record just before the summary, 13 bytes long."""
    stream.seek(0)
    reader_stream = stream
    size = os.fstat(reader_stream.fileno()).st_size
    reader_stream.seek(size - FOOTER.size - len(MAGIC))
    _, _, summary_start, _, _ = FOOTER.unpack(reader_stream.read(FOOTER.size))
    at = (summary_start or size - FOOTER.size - len(MAGIC)) - (RECORD_HEADER_SIZE + 4)
    return at if at >= len(MAGIC) else None


def summarize(path: Path | str) -> LogSummary:
    """Counts, time spans, metadata, completeness and damage of one recording."""
    head, metadata = read_head(path)
    complete = head is not None
    topics: dict[str, TopicSummary] = {}
    first_log = last_log = first_pub = last_pub = None
    all_wall = True
    count = 0
    scan = LinearScan()
    for message in _iter_messages(path, scan=scan):
        count += 1
        topic, t = message.topic, message.log_time
        summary = topics.get(topic)
        if summary is None:
            summary = topics[topic] = TopicSummary(0, t, t)
        summary.count += 1
        summary.first_log_time = min(summary.first_log_time, t)
        summary.last_log_time = max(summary.last_log_time, t)
        first_log = t if first_log is None else min(first_log, t)
        last_log = t if last_log is None else max(last_log, t)
        p = message.publish_time
        first_pub = p if first_pub is None else min(first_pub, p)
        last_pub = p if last_pub is None else max(last_pub, p)
        all_wall = all_wall and p == t
    damage = list(scan.damage)
    with _open(path) as stream:
        if complete:
            damage += _summary_damage(stream, head, scan, count)
            stopped = scan.stopped
        else:
            problem = footer_problem(stream)
            stream.seek(-len(MAGIC), 2)
            if stream.read(len(MAGIC)) == MAGIC and problem is not None:
                damage.append(f"footer or summary damaged: {problem}")
            stopped = scan.stopped or "no footer"
    lost = scan.lost() if scan.bad_chunks or scan.skipped_bytes else ""
    sim_log_time = layout.sim_clock_in_log_time(metadata)
    return LogSummary(str(path), complete, count, first_log, last_log, first_pub, last_pub,
                      sim_time=count > 0 and (sim_log_time or not all_wall),
                      topics=dict(sorted(topics.items())), metadata=metadata, stopped=stopped,
                      damage=damage, lost=lost, sim_log_time=sim_log_time)

