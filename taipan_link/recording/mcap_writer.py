"""An MCAP writer with mcap's `Writer` interface and file layout, and a cheaper path per message.

mcap 1.x's Python `Writer.add_message` builds a `Message` object and writes it field by field, which was
close to half of what the recorder's writer spent per frame (benchmarks/README.md). Here a message is
one `struct` pack into the open chunk. Everything else (header, schemas,
channels, chunks, message indexes, metadata, statistics, summary, footer) is serialized by mcap's own
record classes, in the order mcap's `Writer` writes them, so readers see the same kind of file: the
mcap library's readers and `taipan_link.reading.reader` read it (tests/test_recorder.py), and so does
Foxglove.

Only what the recorder uses is here: zstd chunks (level ZSTD_LEVEL) of about 16 KiB (or ended by
`flush`), chunk, message and metadata indexes, statistics and summary offsets; no attachments, no
data-section CRC (mcap's default: DataEnd's CRC is 0).
"""
from __future__ import annotations

import struct
import zlib
from typing import BinaryIO

import zstandard
from fastcrc.crc32 import iso_hdlc as crc32   # zlib's CRC-32, 3 times faster on a 16 KiB chunk
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Metadata,
                          MetadataIndex, Schema, Statistics, SummaryOffset)
from mcap.writer import MCAP0_MAGIC

# A chunk ends once its records pass this many bytes. Not mcap's default (1 MiB): damage inside a zstd
# chunk loses the rest of it (the chunk is one zstd frame, and a small one one zstd block, decoded whole or
# not at all), so the chunk is the unit of loss. 400 zeroed bytes at random in a 20 s golden run rewritten
# (benchmarks/bench_chunk_size.py, 20 trials, two logs): 1 MiB chunks lost 11-25 % of the messages
# (median; up to 44 %), 32 KiB 1.05 %, 24 KiB 0.78-1.06 %, 16 KiB 0.53-0.70 % (0.91 % at most), 8 KiB
# 0.27 %; the file grows by 6, 14, 19, 29 and 58 % (chunk and index headers, zstd's cold start). 16 KiB is
# the largest that keeps such damage under 1 %. mcap's and Foxglove's readers read any chunk size; a
# chunk of independent zstd frames would lose less, but mcap's reader decompresses only the first.
CHUNK_SIZE = 16 * 1024
# zstd's level 1, not mcap's (zstandard's default, 3): on the recorder's 16 KiB chunks of JSON it compresses
# as much (4.84 against 4.82 times, the 939 chunks of a 300 s realistic autopilot log) in half the time
# (30 against 64 us a chunk, 1.0 against 2.0 us a frame, in the writers that compete with the lockstep pair
# for the CPUs); levels below 1 lose a fifth of the ratio for 0.2 us more. Readers need no setting.
ZSTD_LEVEL = 1
# opcode, record length, channel id, sequence, log time, publish time; then the data
_MESSAGE = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS_SIZE = _MESSAGE.size - 9
_OPCODE_MESSAGE = int(Opcode.MESSAGE)   # the record length counts what follows opcode and length


def _message_index(channel_id: int, entries: list[int]) -> bytes:
    """A MessageIndex record, the bytes mcap's `MessageIndex.write` gives, in one pack (mcap writes two
    integers a message with a call each). `entries`: log_time, offset, log_time, offset, ..."""
    return struct.pack(f"<BQHI{len(entries)}Q", Opcode.MESSAGE_INDEX, 2 + 4 + 8 * len(entries), channel_id,
                       8 * len(entries), *entries)


def _serialized(record) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


class McapWriter:
    """`start`, `register_schema`, `register_channel`, `add_message`, `add_metadata`, `flush`, `finish`,
    as mcap's `Writer` (zstd compression, every index); the stream is not closed by `finish`."""

    def __init__(self, stream: BinaryIO):
        self._stream = stream
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._message_counts: dict[int, int] = {}
        self._message_count = 0
        self._first_log_time = self._last_log_time = 0
        # One compressor for every chunk (a context set up once; `zstandard.compress` makes one a call).
        self._compressor = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
        self._new_chunk()

    def _new_chunk(self) -> None:
        self._records: list[bytes] = []
        self._size = 0
        self._indexes: dict[int, list[int]] = {}   # channel -> [log_time, offset in chunk, log_time, ...]
        self._chunk_messages = 0
        self._chunk_start = self._chunk_end = 0

    def start(self, profile: str = "", library: str = "") -> None:
        self._stream.write(MCAP0_MAGIC + _serialized(Header(profile=profile, library=library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas[schema.id] = schema
        self._add_to_chunk(_serialized(schema))
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=dict(metadata or {}))
        self._channels[channel.id] = channel
        self._add_to_chunk(_serialized(channel))
        return channel.id

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        index = self._indexes.get(channel_id)
        if index is None:
            index = self._indexes[channel_id] = []
        index += (log_time, self._size)
        if self._chunk_messages:
            if log_time < self._chunk_start:
                self._chunk_start = log_time
            if log_time > self._chunk_end:
                self._chunk_end = log_time
        else:
            self._chunk_start = self._chunk_end = log_time
        self._chunk_messages += 1
        self._message_counts[channel_id] = self._message_counts.get(channel_id, 0) + 1
        record = _MESSAGE.pack(_OPCODE_MESSAGE, _MESSAGE_FIELDS_SIZE + len(data), channel_id, sequence, log_time,
                               publish_time) + data
        self._records.append(record)   # `_add_to_chunk` inline: this runs for every frame
        self._size += len(record)
        if self._size > CHUNK_SIZE:
            self._end_chunk()

    def _add_to_chunk(self, record: bytes) -> None:
        self._records.append(record)
        self._size += len(record)
        if self._size > CHUNK_SIZE:
            self._end_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        offset = self._stream.tell()
        record = _serialized(Metadata(name=name, metadata=data))
        self._stream.write(record)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(record), name=name))

    def _end_chunk(self) -> None:
        """Write the open chunk and its message indexes, if it holds a message (as mcap: a chunk of
        schemas and channels alone waits for its first message)."""
        if not self._chunk_messages:
            return
        records = b"".join(self._records)
        compressed = self._compressor.compress(records)
        chunk = Chunk(message_start_time=self._chunk_start, message_end_time=self._chunk_end,
                      uncompressed_size=len(records), uncompressed_crc=crc32(records),
                      compression="zstd", data=compressed)
        chunk_start = self._stream.tell()
        chunk_record = _serialized(chunk)
        index_start = chunk_start + len(chunk_record)
        offsets, indexes, at = {}, [], index_start
        for channel_id, entries in self._indexes.items():
            offsets[channel_id] = at
            indexes.append(_message_index(channel_id, entries))
            at += len(indexes[-1])
        index_bytes = b"".join(indexes)
        self._stream.write(chunk_record + index_bytes)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
            chunk_start_offset=chunk_start, chunk_length=len(chunk_record),
            message_index_offsets=offsets, message_index_length=len(index_bytes), compression="zstd",
            compressed_size=len(compressed), uncompressed_size=len(records)))
        if self._message_count == 0:
            self._first_log_time = chunk.message_start_time
        self._first_log_time = min(self._first_log_time, chunk.message_start_time)
        self._last_log_time = max(self._last_log_time, chunk.message_end_time)
        self._message_count += self._chunk_messages
        self._new_chunk()

    def flush(self) -> None:
        """End the open chunk and hand everything to the operating system."""
        self._end_chunk()
        self._stream.flush()

    def finish(self) -> None:
        """The last chunk, DataEnd, the summary (schemas, channels, statistics, chunk and metadata
        indexes, each group's offset) and the footer."""
        self._end_chunk()
        self._stream.write(_serialized(DataEnd(data_section_crc=0)))
        summary_start = self._stream.tell()
        summary, offsets = b"", []
        groups: list[tuple[Opcode, list]] = [
            (Opcode.SCHEMA, list(self._schemas.values())), (Opcode.CHANNEL, list(self._channels.values())),
            (Opcode.STATISTICS, [self._statistics()]), (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.ATTACHMENT_INDEX, []), (Opcode.METADATA_INDEX, self._metadata_indexes)]
        for opcode, records in groups:
            group = b"".join(_serialized(record) for record in records)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + len(summary),
                                         group_length=len(group)))
            summary += group
        summary_offset_start = summary_start + len(summary)
        summary += b"".join(_serialized(offset) for offset in offsets)
        # The footer's CRC covers the summary and the footer's own fields before it.
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start),
                         zlib.crc32(summary))
        footer = Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc)
        self._stream.write(summary + _serialized(footer) + MCAP0_MAGIC)
        self._stream.flush()

    def _statistics(self) -> Statistics:
        return Statistics(attachment_count=0, channel_count=len(self._channels),
                          channel_message_counts=dict(self._message_counts), chunk_count=len(self._chunk_indexes),
                          message_count=self._message_count, message_end_time=self._last_log_time,
                          message_start_time=self._first_log_time, metadata_count=len(self._metadata_indexes),
                          schema_count=len(self._schemas))
