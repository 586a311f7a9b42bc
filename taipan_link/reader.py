"""Reading recordings: complete files and files cut short by a crash, through one set of functions.

Messages are read linearly, record by record (`message_record_bytes`; mcap's `StreamReader` for the
metadata and schemas that `recover` copies), which for a file without a footer (the process was killed)
means every chunk that was written whole, stopping at the torn tail; for a complete file it is the
same walk, ending at the data section's end. So both kinds of file give the same records in the same
order, file order, which is the order the process recorded them in (log times from the wall clock may
step backwards; the order never does). mcap's indexed `make_reader` is used for the summary
(completeness) and metadata of complete files.
Every reader in the project goes through `iter_records` / `iter_frames`, `read_metadata` and `summarize`.
"""
from __future__ import annotations

import base64
import binascii
import io
import json
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Iterable, Iterator, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Metadata, Schema
from mcap.writer import CompressionType, Writer

from taipan_link import layout
from taipan_link.mcap_scan import (MAGIC, MESSAGE_AFTER_CHANNEL, MESSAGE_HEADER_SIZE, RECORD_HEADER,
                                   RECORD_HEADER_SIZE, TORN_TAIL_ERRORS, LinearScan, mcap_records,
                                   message_record_bytes)


class LogRecord(NamedTuple):
    """One recorded frame. `data` is the JSON document with `_raw` turned back into bytes."""
    topic: str
    log_time: int
    publish_time: int
    data: dict

    @property
    def link(self) -> str:
        return layout.topic_parts(self.topic)[0]

    @property
    def direction(self) -> str:
        return layout.topic_parts(self.topic)[1]

    @property
    def msg_name(self) -> str:
        return layout.topic_parts(self.topic)[2]


class NotARecording(ValueError):
    """The file is not an MCAP file at all (no MCAP magic at its start)."""


def _open(path: Path | str):
    """Open a recording for reading; NotARecording if it does not even start like an MCAP file."""
    stream = open(path, "rb")
    if stream.read(len(MAGIC)) != MAGIC:
        stream.close()
        raise NotARecording(f"{path}: not an MCAP file")
    stream.seek(0)
    return stream


def is_complete(path: Path | str) -> bool:
    """True if the file ends with a footer and a readable summary (it was closed properly)."""
    return read_summary(path) is not None


def read_summary(path: Path | str):
    """mcap's `Summary` of a complete file (channels, statistics), None for a file that is not complete."""
    with _open(path) as stream:
        reader = _complete_reader(stream)
        return None if reader is None else reader.get_summary()


def _complete_reader(stream):
    """mcap's seeking reader with the summary read (it keeps it), None if the file is not complete."""
    stream.seek(0, 2)
    if stream.tell() < 2 * len(MAGIC):
        return None
    stream.seek(-len(MAGIC), 2)
    if stream.read(len(MAGIC)) != MAGIC:
        return None
    stream.seek(0)
    reader = make_reader(stream)
    try:
        return reader if reader.get_summary() is not None else None
    except TORN_TAIL_ERRORS:
        return None


class _Message(NamedTuple):
    topic: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


class Frame(NamedTuple):
    """One recorded frame without its decoded fields (what replay needs, at a fraction of the cost)."""
    topic: str
    log_time: int
    publish_time: int
    raw: bytes


_RAW_OPENING, _DOCUMENT_END = layout.RAW_OPENING.encode(), layout.DOCUMENT_END.encode()
_RAW_OPENING_SIZE, _DOCUMENT_END_SIZE = len(_RAW_OPENING), len(_DOCUMENT_END)
_MESSAGE, _CHANNEL = int(Opcode.MESSAGE), int(Opcode.CHANNEL)   # plain ints: compared per record


def _iter_messages(path: Path | str, topics: Iterable[str] | None = None,
                   scan: LinearScan | None = None, frames: bool = False) -> Iterator:
    """Messages in file order (`_Message`, or with `frames` the `Frame` alone), complete or crashed file
    alike; `scan` gets why a crashed file's reading stopped. The records are parsed here with one struct
    unpack each, several times faster than mcap's per-record objects (replay reads every message of a
    log), and a topic filter skips a message before copying it."""
    wanted = None if topics is None else set(topics)
    scan = scan or LinearScan()
    channels: dict[int, str | None] = {}   # channel id -> topic, None if the topic is not wanted
    with _open(path) as stream:
        for records in message_record_bytes(stream, scan):
            yield from _chunk_messages(records, channels, wanted, frames)


def _chunk_messages(data: bytes, channels: dict[int, str | None], wanted: set[str] | None,
                    frames: bool) -> list:
    """The wanted messages of one chunk's records, parsed in one go: a list, not a generator, because a
    tight loop over the chunk and then the consumer's over the list is measurably faster than switching
    between the two per message (benchmarks/README.md); a chunk is at most about a second of recording."""
    out = []
    append = out.append
    unpack_record, unpack_message = RECORD_HEADER.unpack_from, MESSAGE_AFTER_CHANNEL.unpack_from
    a2b_base64, new_frame = binascii.a2b_base64, partial(tuple.__new__, Frame)
    view, rfind, endswith, startswith = memoryview(data), data.rfind, data.endswith, data.startswith
    position, end = 0, len(data)
    while position < end:
        opcode, length = unpack_record(data, position)
        position += RECORD_HEADER_SIZE
        if opcode == _MESSAGE:
            # The channel id alone first: most records of a log are skipped (another topic) after it.
            topic = channels.get(data[position] | data[position + 1] << 8)
            if topic is not None:
                sequence, log_time, publish_time = unpack_message(data, position + 2)
                start, stop = position + MESSAGE_HEADER_SIZE, position + length
                if not frames:
                    append(_Message(topic, log_time, publish_time, sequence, data[start:stop]))
                else:
                    # `_raw` from the document's end, where the recorder always writes it, without
                    # parsing or copying the document: the last string value is `_raw`'s if the quote
                    # opening it follows the key (base64 has no quotes; one written otherwise is parsed).
                    quote = rfind(b'"', start, stop - _DOCUMENT_END_SIZE)
                    key = quote + 1 - _RAW_OPENING_SIZE
                    if key >= start and startswith(_RAW_OPENING, key) and endswith(_DOCUMENT_END, start, stop):
                        raw = a2b_base64(view[quote + 1:stop - _DOCUMENT_END_SIZE])
                    else:
                        raw = decode_data(data[start:stop])[layout.RAW_KEY]
                    append(new_frame((topic, log_time, publish_time, raw)))   # Frame(...) without its __new__
        elif opcode == _CHANNEL:
            channel = Channel.read(ReadDataStream(io.BytesIO(data[position:position + length])))
            channels[channel.id] = channel.topic if wanted is None or channel.topic in wanted else None
        position += length
    return out


def decode_data(data: bytes) -> dict:
    """A recorded JSON document as a dict, `_raw` as bytes."""
    document = json.loads(data)
    document[layout.RAW_KEY] = base64.b64decode(document[layout.RAW_KEY])
    return document


def iter_records(path: Path | str, topics: Iterable[str] | None = None) -> Iterator[LogRecord]:
    """Every recorded frame (optionally only some topics) in recording order, complete or crashed file."""
    for message in _iter_messages(path, topics):
        yield LogRecord(message.topic, message.log_time, message.publish_time, decode_data(message.data))


def iter_frames(path: Path | str, topics: Iterable[str] | None = None) -> Iterator[Frame]:
    """Like `iter_records`, but only the raw frame (what replay needs), without parsing the JSON."""
    return _iter_messages(path, topics, frames=True)


def read_metadata(path: Path | str) -> dict[str, dict[str, str]]:
    """The file's metadata records, name -> key -> value (complete or crashed file)."""
    return read_head(path)[1]


def read_head(path: Path | str):
    """(`read_summary`, `read_metadata`) with one reading of the summary (replay needs both)."""
    with _open(path) as stream:
        reader = _complete_reader(stream)
        if reader is not None:
            return reader.get_summary(), {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        stream.seek(0)
        return None, {r.name: dict(r.metadata) for r in mcap_records(stream, LinearScan())
                      if isinstance(r, Metadata)}


def check_format(metadata: dict[str, dict[str, str]]) -> None:
    """ValueError saying what is incompatible if the file is not in this version's recording format."""
    recording = metadata.get(layout.RECORDING_METADATA)
    if recording is None:
        raise ValueError(f"not a taipan recording: no {layout.RECORDING_METADATA!r} metadata")
    found = recording.get("format_version")
    if found != layout.FORMAT_VERSION:
        raise ValueError(f"recording format version {found!r}, this software reads version "
                         f"{layout.FORMAT_VERSION!r}")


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
    sim_time: bool               # publish times are simulation time (else they repeat the wall clock)
    topics: dict[str, TopicSummary] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    stopped: str | None = None   # why the reading ended early (a crashed file's torn tail, a damaged chunk)

    @property
    def duration_s(self) -> float:
        if self.first_log_time is None:
            return 0.0
        return (self.last_log_time - self.first_log_time) / 1e9


def summarize(path: Path | str) -> LogSummary:
    """Counts, time spans, metadata and completeness of one recording."""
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
    # A complete file whose walk still ended early is damaged (a chunk that fails its CRC, say): say so.
    stopped = scan.stopped if scan.stopped or complete else "no footer"
    return LogSummary(str(path), complete, count, first_log, last_log, first_pub, last_pub,
                      sim_time=count > 0 and not all_wall, topics=dict(sorted(topics.items())),
                      metadata=metadata, stopped=stopped)


@dataclass
class RecoveryReport:
    source: str
    output: str
    source_complete: bool
    messages: int
    stopped: str | None


def recover(path: Path | str, output: Path | str) -> RecoveryReport:
    """Write a complete, indexed copy of a recording with every message that can be read from it."""
    path, output = Path(path), Path(output)
    if output.resolve() == path.resolve():
        raise ValueError("the recovered copy must be a different file from the source")
    complete = is_complete(path)
    scan = LinearScan()
    count = 0
    with _open(path) as stream, open(output, "xb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="", library="taipan-sitl recover")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for record in mcap_records(stream, scan):
            if isinstance(record, Schema):
                schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel):
                channel_ids[record.id] = writer.register_channel(
                    record.topic, record.message_encoding, schema_ids.get(record.schema_id, 0),
                    dict(record.metadata))
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
            elif record.channel_id in channel_ids:
                writer.add_message(channel_ids[record.channel_id], record.log_time, record.data,
                                   record.publish_time, record.sequence)
                count += 1
        writer.add_metadata(layout.RECOVERED_METADATA, {
            "source": path.name, "source_complete": json.dumps(complete), "messages": str(count),
            "stopped": scan.stopped or ("footer reached" if complete else "end of file")})
        writer.finish()
    return RecoveryReport(str(path), str(output), complete, count, scan.stopped)
