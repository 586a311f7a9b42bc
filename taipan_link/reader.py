"""Reading recordings: complete files and files cut short by a crash, through one set of functions.

Messages are read linearly, record by record (`_message_record_bytes`; mcap's `StreamReader` for the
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
import os
import struct
import zlib
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Iterable, Iterator, NamedTuple

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, DataEnd, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from taipan_link.recorder import FORMAT_VERSION, RECORDING_METADATA

MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])

import zstandard   # mcap's own zstd dependency (the recorder writes zstd chunks)
from fastcrc.crc32 import iso_hdlc as crc32   # zlib's CRC-32, ~25x faster here (SIMD): replay checks every chunk

# What a torn tail can raise inside mcap's readers and the decompressors.
_TORN_TAIL_ERRORS = (McapError, EOFError, struct.error, ValueError, zlib.error, MemoryError,
                     zstandard.ZstdError)


class LogRecord(NamedTuple):
    """One recorded frame. `data` is the JSON document with `_raw` turned back into bytes."""
    topic: str
    log_time: int
    publish_time: int
    data: dict

    @property
    def link(self) -> str:
        return self.topic.split("/")[1]

    @property
    def direction(self) -> str:
        return self.topic.split("/")[2]

    @property
    def msg_name(self) -> str:
        return self.topic.split("/")[3]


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
    except _TORN_TAIL_ERRORS:
        return None


@dataclass
class _LinearScan:
    """What a linear read found; `stopped` says why it ended early (None: it reached the footer)."""
    stopped: str | None = None


def _data_records(stream, scan: _LinearScan) -> Iterator:
    """The data section's records as mcap's objects in file order, up to the first torn one
    (`scan.stopped` says why); the summary after DataEnd only repeats schemas and channels."""
    records = StreamReader(stream).records
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except _TORN_TAIL_ERRORS as exc:
            scan.stopped = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            return
        if isinstance(record, DataEnd):
            return
        yield record


def _iter_mcap_records(stream, scan: _LinearScan) -> Iterator:
    """Schema, Channel, Message and Metadata records of the data section, as mcap's objects."""
    for record in _data_records(stream, scan):
        if isinstance(record, (Schema, Channel, Message, Metadata)):
            yield record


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


# MCAP record layouts (MCAP specification, "Records"): opcode uint8 + length uint64, then for a
# Message: channel_id uint16, sequence uint32, log_time uint64, publish_time uint64, data.
_RECORD_HEADER = struct.Struct("<BQ")
_MESSAGE_HEADER = struct.Struct("<HIQQ")
_MESSAGE_AFTER_CHANNEL = struct.Struct("<IQQ")   # the message header after its channel id
_RECORD_HEADER_SIZE, _MESSAGE_HEADER_SIZE = _RECORD_HEADER.size, _MESSAGE_HEADER.size


def _decompressed(compression: str, data: bytes, uncompressed_size: int, uncompressed_crc: int) -> bytes:
    """A chunk's records, decompressed and CRC-checked (a CRC of 0 means "not computed": MCAP spec)."""
    if compression == "zstd":
        data = zstandard.decompress(data, max_output_size=uncompressed_size)
    elif compression == "lz4":
        import lz4.frame
        data = lz4.frame.decompress(data)
    elif compression != "":
        raise McapError(f"unsupported chunk compression {compression!r}")
    if uncompressed_crc and crc32(data) != uncompressed_crc:
        raise McapError("chunk CRC mismatch")
    return data


# Chunk record: message_start_time uint64, message_end_time uint64, uncompressed_size uint64,
# uncompressed_crc uint32, then compression (string: uint32 length + bytes), records (uint64 length + bytes).
_CHUNK_HEADER = struct.Struct("<QQQII")
_UINT64 = struct.Struct("<Q")
_KEEP_WHOLE = (Opcode.CHANNEL, Opcode.MESSAGE)   # top-level records _chunk_messages parses as they are


def _message_record_bytes(stream, scan: _LinearScan) -> Iterator[bytes]:
    """The data section as byte strings of records in file order: each chunk's decompressed records, and
    each top-level Channel or Message record whole (the same layout, so one parser reads both).

    Replay's fast path: mcap's StreamReader parses every MessageIndex record into objects (a third of
    its reading time), which a linear read never uses; here every record but a chunk, a channel or a
    message is skipped by its length. Stops at DataEnd, or at the first record that is not whole
    (a crashed file's torn tail: `scan.stopped` says so), exactly where `_data_records` stops."""
    read = stream.read
    size = os.fstat(stream.fileno()).st_size
    if read(len(MAGIC)) != MAGIC:
        scan.stopped = "no MCAP magic"
        return
    position = len(MAGIC)
    while True:
        head = read(_RECORD_HEADER.size)
        if len(head) < _RECORD_HEADER.size:
            scan.stopped = "torn record header" if head else "end of file before the data end record"
            return
        opcode, length = _RECORD_HEADER.unpack(head)
        position += _RECORD_HEADER.size + length
        if position > size:
            scan.stopped = f"torn record (opcode 0x{opcode:02x}): {position - size} bytes missing"
            return
        if opcode == Opcode.DATA_END:
            return
        if opcode == Opcode.CHUNK:
            body = read(length)
            try:
                yield _chunk_records(body)
            except _TORN_TAIL_ERRORS as exc:
                scan.stopped = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                return
        elif opcode in _KEEP_WHOLE:
            yield head + read(length)
        else:
            stream.seek(length, io.SEEK_CUR)


def _chunk_records(body: bytes) -> bytes:
    _, _, uncompressed_size, uncompressed_crc, name_length = _CHUNK_HEADER.unpack_from(body, 0)
    at = _CHUNK_HEADER.size
    compression = body[at:at + name_length].decode()
    at += name_length
    (records_length,) = _UINT64.unpack_from(body, at)
    at += _UINT64.size
    if at + records_length > len(body):
        raise McapError("chunk records longer than the chunk")
    return _decompressed(compression, body[at:at + records_length], uncompressed_size, uncompressed_crc)


_RAW_KEY = b'"_raw": "'
_DOCUMENT_END = b'"}'
_RAW_KEY_SIZE, _DOCUMENT_END_SIZE = len(_RAW_KEY), len(_DOCUMENT_END)
_MESSAGE, _CHANNEL = int(Opcode.MESSAGE), int(Opcode.CHANNEL)   # plain ints: compared per record


def _iter_messages(path: Path | str, topics: Iterable[str] | None = None,
                   scan: _LinearScan | None = None, frames: bool = False) -> Iterator:
    """Messages in file order (`_Message`, or with `frames` the `Frame` alone), complete or crashed file
    alike; `scan` gets why a crashed file's reading stopped. The records are parsed here with one struct
    unpack each, several times faster than mcap's per-record objects (replay reads every message of a
    log), and a topic filter skips a message before copying it."""
    wanted = None if topics is None else set(topics)
    scan = scan or _LinearScan()
    channels: dict[int, str | None] = {}   # channel id -> topic, None if the topic is not wanted
    with _open(path) as stream:
        for records in _message_record_bytes(stream, scan):
            yield from _chunk_messages(records, channels, wanted, frames)


def _chunk_messages(data: bytes, channels: dict[int, str | None], wanted: set[str] | None,
                    frames: bool) -> list:
    """The wanted messages of one chunk's records, parsed in one go: a list, not a generator, because a
    tight loop over the chunk and then the consumer's over the list is measurably faster (replay: 9 %,
    alternating A/B runs) than switching between the two per message; a chunk is at most about a second of recording."""
    out = []
    append = out.append
    unpack_record, unpack_message = _RECORD_HEADER.unpack_from, _MESSAGE_AFTER_CHANNEL.unpack_from
    a2b_base64, new_frame = binascii.a2b_base64, partial(tuple.__new__, Frame)
    view, rfind, endswith, startswith = memoryview(data), data.rfind, data.endswith, data.startswith
    position, end = 0, len(data)
    while position < end:
        opcode, length = unpack_record(data, position)
        position += _RECORD_HEADER_SIZE
        if opcode == _MESSAGE:
            # The channel id alone first: most records of a log are skipped (another topic) after it.
            topic = channels.get(data[position] | data[position + 1] << 8)
            if topic is not None:
                sequence, log_time, publish_time = unpack_message(data, position + 2)
                start, stop = position + _MESSAGE_HEADER_SIZE, position + length
                if not frames:
                    append(_Message(topic, log_time, publish_time, sequence, data[start:stop]))
                else:
                    # `_raw` from the document's end, where the recorder always writes it, without
                    # parsing or copying the document: the last string value is `_raw`'s if the quote
                    # opening it follows the key (base64 has no quotes; one written otherwise is parsed).
                    quote = rfind(b'"', start, stop - _DOCUMENT_END_SIZE)
                    key = quote + 1 - _RAW_KEY_SIZE
                    if key >= start and startswith(_RAW_KEY, key) and endswith(_DOCUMENT_END, start, stop):
                        raw = a2b_base64(view[quote + 1:stop - _DOCUMENT_END_SIZE])
                    else:
                        raw = decode_data(data[start:stop])["_raw"]
                    append(new_frame((topic, log_time, publish_time, raw)))   # Frame(...) without its __new__
        elif opcode == _CHANNEL:
            channel = Channel.read(ReadDataStream(io.BytesIO(data[position:position + length])))
            channels[channel.id] = channel.topic if wanted is None or channel.topic in wanted else None
        position += length
    return out


def decode_data(data: bytes) -> dict:
    """A recorded JSON document as a dict, `_raw` as bytes."""
    document = json.loads(data)
    document["_raw"] = base64.b64decode(document["_raw"])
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
        return None, {r.name: dict(r.metadata) for r in _iter_mcap_records(stream, _LinearScan())
                      if isinstance(r, Metadata)}


def check_format(metadata: dict[str, dict[str, str]]) -> None:
    """ValueError saying what is incompatible if the file is not in this version's recording format."""
    recording = metadata.get(RECORDING_METADATA)
    if recording is None:
        raise ValueError(f"not a taipan recording: no {RECORDING_METADATA!r} metadata")
    found = recording.get("format_version")
    if found != FORMAT_VERSION:
        raise ValueError(f"recording format version {found!r}, this software reads version {FORMAT_VERSION!r}")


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
    scan = _LinearScan()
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
    scan = _LinearScan()
    count = 0
    with _open(path) as stream, open(output, "xb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="", library="taipan-sitl recover")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for record in _iter_mcap_records(stream, scan):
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
        writer.add_metadata("taipan.recovered", {
            "source": path.name, "source_complete": json.dumps(complete), "messages": str(count),
            "stopped": scan.stopped or ("footer reached" if complete else "end of file")})
        writer.finish()
    return RecoveryReport(str(path), str(output), complete, count, scan.stopped)
