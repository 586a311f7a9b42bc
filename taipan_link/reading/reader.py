"""Reading recordings: complete files, files cut short by a crash and damaged files, through one set of
functions.

Messages, metadata and schemas are read linearly, record by record (`message_record_bytes`), which for
a file without a footer (the process was killed) means every chunk that was written whole, stopping at
the torn tail; for a complete file it is the same walk, ending at the data section's end; a damaged
chunk is salvaged as far as it checks and the walk goes on (docs/recording.md "What is checked, what is
salvaged"). So every kind of file gives its records in file order, which is the order the process
recorded them in (log times from the wall clock may step backwards; the order never does). mcap's
indexed `make_reader` gives a complete file's whole summary (`read_summary`), and its channels and
metadata are read straight from the summary section (`taipan_link.reading.mcap_summary`), only once the
footer's offsets and the summary's CRC have been checked (`footer_problem`).
Every reader in the project goes through `iter_records` / `iter_frames`, `read_metadata` and `summarize`.
"""
from __future__ import annotations

import base64
import binascii
import io
import json
import os
import stat
import struct
from functools import partial
from pathlib import Path
from typing import Iterable, Iterator, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Metadata, Schema

from taipan_link.recording import layout
from taipan_link.reading.mcap_scan import (MAGIC, MESSAGE_AFTER_CHANNEL, MESSAGE_HEADER_SIZE, RECORD_HEADER,
                                   RECORD_HEADER_SIZE, TORN_TAIL_ERRORS, LinearScan, Records,
                                   message_record_bytes)
from taipan_link.reading.mcap_summary import footer_problem, summary_records
from taipan_link.recording.schema import frame_crc_ok, frame_to_json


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


class Clocks(NamedTuple):
    """Which MCAP time of a file holds which clock (its `taipan.recording` metadata says:
    `layout.sim_clock_in_log_time`), so that no reader guesses: `sim_ns` and `wall_ns` of any
    `LogRecord` or `Frame` of that file. A lockstep process's file (format 2) has the simulation time in
    log_time; every other file, and every file of format 1, in publish_time."""
    sim_log_time: bool

    def sim_ns(self, record) -> int:
        """The simulation time; in a file of a process without a simulation clock, the wall clock."""
        return record.log_time if self.sim_log_time else record.publish_time

    def wall_ns(self, record) -> int:
        """The wall clock when the frame was recorded, ns since the Unix epoch."""
        return record.publish_time if self.sim_log_time else record.log_time


def clocks(metadata: dict[str, dict[str, str]]) -> Clocks:
    """The `Clocks` of a file, from its metadata (`read_metadata`)."""
    return Clocks(layout.sim_clock_in_log_time(metadata))


class NotARecording(ValueError):
    """The file is not an MCAP file at all (no MCAP magic at its start)."""


def _open(path: Path | str):
    """Open a recording for reading; NotARecording if it is not a regular file (a FIFO would block the
    open, /dev/zero never ends: refused before anything is read) or does not start like an MCAP file."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except IsADirectoryError:
        raise NotARecording(f"{path}: a directory, not a recording") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise NotARecording(f"{path}: not a regular file")
        os.set_blocking(fd, True)
        stream = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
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


def footer_damage(path: Path | str) -> str | None:
    """Why a file that ends with the MCAP magic has a footer or summary that cannot be trusted; None if
    it has a good one, or none at all (a crashed file)."""
    with _open(path) as stream:
        stream.seek(0, 2)
        if stream.tell() < 2 * len(MAGIC):
            return None
        stream.seek(-len(MAGIC), 2)
        return footer_problem(stream) if stream.read(len(MAGIC)) == MAGIC else None


def _complete_reader(stream):
    """mcap's seeking reader with the summary read (it keeps it), None if the file is not complete or
    its summary is damaged (`footer_problem`)."""
    stream.seek(0, 2)
    if stream.tell() < 2 * len(MAGIC):
        return None
    stream.seek(-len(MAGIC), 2)
    if stream.read(len(MAGIC)) != MAGIC or footer_problem(stream) is not None:
        return None
    stream.seek(0)
    reader = make_reader(stream)
    try:
        return reader if reader.get_summary() is not None else None
    except (*TORN_TAIL_ERRORS, TypeError, AttributeError):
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
                   scan: LinearScan | None = None, frames: bool | frozenset = False) -> Iterator:
    """Messages in file order (`_Message`, or with `frames` the `Frame` alone; `frames` a set of topics:
    the `Frame` of those, the `_Message` of the others), complete or crashed file
    alike; `scan` gets why the reading stopped and what was damaged and lost. The records are parsed here
    with one struct unpack each, several times faster than mcap's per-record objects (replay reads every
    message of a log), and a topic filter skips a message before copying it. A complete file's channels
    come from its (CRC-checked) summary too, so that a lost chunk does not take the channels it
    defined, and every later message on them, with it."""
    wanted = None if topics is None else set(topics)
    scan = scan or LinearScan()
    channels: dict[int, str | None] = {}   # channel id -> topic, None if the topic is not wanted
    with _open(path) as stream:
        summary = summary_records(stream)
        for channel in summary[Opcode.CHANNEL] if summary is not None else ():
            channels[channel.id] = channel.topic if wanted is None or channel.topic in wanted else None
        stream.seek(0)
        for records in message_record_bytes(stream, scan):
            try:
                messages = _chunk_messages(records, channels, wanted, frames, scan)
            except (*TORN_TAIL_ERRORS, UnicodeDecodeError) as exc:
                scan.bad_chunks += records.trusted
                scan.unknown_losses += records.trusted
                scan.note(f"records unreadable ({type(exc).__name__}: {exc}); their messages are lost")
                continue
            yield from messages


def _salvaged_frame(data: bytes) -> bytes | None:
    """The raw frame of a message salvaged from a damaged chunk, None unless the document is exactly
    what the recorder writes for a frame that passes its own MAVLink checksum (so neither the frame nor
    its decoded fields carry the damage)."""
    if not data.endswith(_DOCUMENT_END) or _RAW_OPENING not in data:   # not a recorder's document: no parse
        return None
    try:
        raw = decode_data(data)[layout.RAW_KEY]
        return raw if frame_crc_ok(raw) and frame_to_json(raw)[1] == data else None
    except (ValueError, KeyError, TypeError, binascii.Error):
        return None


def _chunk_messages(records: Records, channels: dict[int, str | None], wanted: set[str] | None,
                    frames: bool | frozenset, scan: LinearScan | None = None) -> list:
    """The wanted messages of one chunk's records, parsed in one go: a list, not a generator, because a
    tight loop over the chunk and then the consumer's over the list is measurably faster than switching
    between the two per message (benchmarks/README.md); a chunk is at most about a second of recording.
    Records salvaged from a damaged chunk (`records.trusted` False) keep only messages that check."""
    data, trusted = records
    out: list = []
    append = out.append
    unpack_record, unpack_message = RECORD_HEADER.unpack_from, MESSAGE_AFTER_CHANNEL.unpack_from
    a2b_base64, new_frame = binascii.a2b_base64, partial(tuple.__new__, Frame)
    view, rfind, endswith, startswith = memoryview(data), data.rfind, data.endswith, data.startswith
    position, end = 0, len(data)
    some = frames if frames.__class__ is frozenset else None   # the topics read as frames, if not all
    while position < end:
        opcode, length = unpack_record(data, position)
        position += RECORD_HEADER_SIZE
        if position + length > end:
            raise ValueError("a record runs past the end of its chunk")
        if opcode == _MESSAGE:
            if length < MESSAGE_HEADER_SIZE:
                raise ValueError("a message record shorter than its header")
            # The channel id alone first: most records of a log are skipped (another topic) after it.
            topic = channels.get(data[position] | data[position + 1] << 8)
            if not trusted:   # every salvaged message is checked, so that the loss is counted right
                start, stop = position + MESSAGE_HEADER_SIZE, position + length
                raw = _salvaged_frame(data[start:stop])
                if raw is None and scan is not None:
                    scan.lost_messages += 1
                elif raw is not None and topic is not None:
                    sequence, log_time, publish_time = unpack_message(data, position + 2)
                    append(new_frame((topic, log_time, publish_time, raw))
                           if frames and (some is None or topic in some)
                           else _Message(topic, log_time, publish_time, sequence, data[start:stop]))
            elif topic is not None:
                sequence, log_time, publish_time = unpack_message(data, position + 2)
                start, stop = position + MESSAGE_HEADER_SIZE, position + length
                if not frames or (some is not None and topic not in some):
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
            try:
                channel = Channel.read(ReadDataStream(io.BytesIO(data[position:position + length])))
            except (*TORN_TAIL_ERRORS, UnicodeDecodeError):
                if trusted:
                    raise
                channel = None
            if channel is not None and channel.id not in channels:
                channels[channel.id] = channel.topic if wanted is None or channel.topic in wanted else None
        position += length
    return out


def decode_data(data: bytes) -> dict:
    """A recorded JSON document as a dict, `_raw` as bytes."""
    try:
        document = json.loads(data)
    except RecursionError:   # nested past the parser's depth: no recorder's document
        raise ValueError("a message document nested too deeply") from None
    document[layout.RAW_KEY] = base64.b64decode(document[layout.RAW_KEY])
    return document


def iter_records(path: Path | str, topics: Iterable[str] | None = None) -> Iterator[LogRecord]:
    """Every recorded frame (optionally only some topics) in recording order, complete or crashed file."""
    for message in _iter_messages(path, topics):
        yield LogRecord(message.topic, message.log_time, message.publish_time, decode_data(message.data))


def iter_mixed(path: Path | str, topics: Iterable[str] | None, raw_topics: Iterable[str],
               scan: LinearScan | None = None) -> Iterator:
    """One walk in recording order: the `Frame` (unparsed) of a message on one of `raw_topics`, the
    `LogRecord` (its JSON parsed) of the others; `scan` gets what was damaged and lost."""
    for message in _iter_messages(path, topics, scan=scan, frames=frozenset(raw_topics)):
        yield message if message.__class__ is Frame else LogRecord(
            message.topic, message.log_time, message.publish_time, decode_data(message.data))


def iter_frames(path: Path | str, topics: Iterable[str] | None = None,
                scan: LinearScan | None = None) -> Iterator[Frame]:
    """Like `iter_records`, but only the raw frame (what replay needs), without parsing the JSON;
    `scan` gets what was damaged and lost."""
    return _iter_messages(path, topics, scan=scan, frames=True)


def read_metadata(path: Path | str) -> dict[str, dict[str, str]]:
    """The file's metadata records, name -> key -> value (complete or crashed file)."""
    with _open(path) as stream:
        summary = summary_records(stream)
        if summary is None:
            stream.seek(0)
            return {r.name: dict(r.metadata) for r in _walk(stream, LinearScan()) if isinstance(r, Metadata)}
        metadata = {}
        for index in summary[Opcode.METADATA_INDEX]:
            stream.seek(index.offset)
            record = stream.read(index.length)
            opcode, length = RECORD_HEADER.unpack_from(record)
            if opcode != Opcode.METADATA or length + RECORD_HEADER_SIZE != len(record):
                raise ValueError(f"{path}: the metadata index does not point at a metadata record")
            found = Metadata.read(ReadDataStream(io.BytesIO(record[RECORD_HEADER_SIZE:])))
            metadata[found.name] = dict(found.metadata)
        return metadata


def read_head(path: Path | str):
    """(`read_summary`, `read_metadata`): what replay checks before it reads the messages."""
    return read_summary(path), read_metadata(path)


_RECORD_CLASSES: dict[int, type[Schema] | type[Channel] | type[Metadata]] = {
    int(Opcode.SCHEMA): Schema, int(Opcode.CHANNEL): Channel, int(Opcode.METADATA): Metadata}


def _walk(stream, scan: LinearScan, summary=None) -> Iterator:
    """Schema, Channel and Metadata records as mcap's objects and messages as `_Message` (topic = the
    channel id, as text), in file order, damaged chunks salvaged (their messages checked one by one).
    For `recover` and the metadata of a file without a summary."""
    for blob in message_record_bytes(stream, scan):
        data, position, end = blob.data, 0, len(blob.data)
        while position + RECORD_HEADER_SIZE <= end:
            opcode, length = RECORD_HEADER.unpack_from(data, position)
            body = data[position + RECORD_HEADER_SIZE:position + RECORD_HEADER_SIZE + length]
            position += RECORD_HEADER_SIZE + length
            if len(body) < length:
                break
            if opcode == _MESSAGE and length >= MESSAGE_HEADER_SIZE:
                channel, sequence, log_time, publish_time = _MESSAGE_FIELDS.unpack_from(body)
                document = body[MESSAGE_HEADER_SIZE:]
                if blob.trusted or _salvaged_frame(document) is not None:
                    yield _Message(channel, log_time, publish_time, sequence, document)
                else:
                    scan.lost_messages += 1
            elif opcode in _RECORD_CLASSES:
                try:
                    yield _RECORD_CLASSES[opcode].read(ReadDataStream(io.BytesIO(body)))
                except (*TORN_TAIL_ERRORS, UnicodeDecodeError) as exc:
                    scan.note(f"a {_RECORD_CLASSES[opcode].__name__} record is unreadable ({type(exc).__name__})")


_MESSAGE_FIELDS = struct.Struct("<HIQQ")


def check_format(metadata: dict[str, dict[str, str]]) -> None:
    """ValueError saying what is incompatible if the file is not in this version's recording format."""
    recording = metadata.get(layout.RECORDING_METADATA)
    if recording is None:
        raise ValueError(f"not a taipan recording: no {layout.RECORDING_METADATA!r} metadata")
    found = recording.get("format_version")
    if found not in layout.READABLE_VERSIONS:
        raise ValueError(f"recording format version {found!r}, this software reads versions "
                         f"{', '.join(map(repr, layout.READABLE_VERSIONS))}")
