"""Linear reading of an MCAP file's data section, the same walk for complete files and files cut short.

Records are read in file order up to the data end record or to the first record that is not whole (a
crashed process's torn tail), which `LinearScan.stopped` then names. `message_record_bytes` is the fast
path replay uses: chunks decompressed and CRC-checked, every record but a chunk, a channel or a message
skipped by its length; `mcap_records` gives mcap's own objects (for `recover`, which copies schemas
and metadata too). Knows the MCAP specification only, nothing of what a taipan recording holds.
"""
from __future__ import annotations

import io
import os
import struct
import zlib
from dataclasses import dataclass
from typing import Iterator

import zstandard   # mcap's own zstd dependency (the recorder writes zstd chunks)
from fastcrc.crc32 import iso_hdlc as crc32   # zlib's CRC-32 with SIMD: replay checks every chunk
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, DataEnd, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])

# What a torn tail can raise inside mcap's readers and the decompressors.
TORN_TAIL_ERRORS = (McapError, EOFError, struct.error, ValueError, zlib.error, MemoryError,
                    zstandard.ZstdError)


@dataclass
class LinearScan:
    """What a linear read found; `stopped` says why it ended early (None: it reached the footer)."""
    stopped: str | None = None


def data_records(stream, scan: LinearScan) -> Iterator:
    """The data section's records as mcap's objects in file order, up to the first torn one
    (`scan.stopped` says why); the summary after DataEnd only repeats schemas and channels."""
    records = StreamReader(stream).records
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except TORN_TAIL_ERRORS as exc:
            scan.stopped = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            return
        if isinstance(record, DataEnd):
            return
        yield record


def mcap_records(stream, scan: LinearScan) -> Iterator:
    """Schema, Channel, Message and Metadata records of the data section, as mcap's objects."""
    for record in data_records(stream, scan):
        if isinstance(record, (Schema, Channel, Message, Metadata)):
            yield record


# MCAP record layouts (MCAP specification, "Records"): opcode uint8 + length uint64, then for a
# Message: channel_id uint16, sequence uint32, log_time uint64, publish_time uint64, data.
RECORD_HEADER = struct.Struct("<BQ")
MESSAGE_HEADER = struct.Struct("<HIQQ")
MESSAGE_AFTER_CHANNEL = struct.Struct("<IQQ")   # the message header after its channel id
RECORD_HEADER_SIZE, MESSAGE_HEADER_SIZE = RECORD_HEADER.size, MESSAGE_HEADER.size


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


def message_record_bytes(stream, scan: LinearScan) -> Iterator[bytes]:
    """The data section as byte strings of records in file order: each chunk's decompressed records, and
    each top-level Channel or Message record whole (the same layout, so one parser reads both).

    Replay's fast path: mcap's StreamReader parses every MessageIndex record into objects (a third of
    its reading time), which a linear read never uses; here every record but a chunk, a channel or a
    message is skipped by its length. Stops at DataEnd, or at the first record that is not whole
    (a crashed file's torn tail: `scan.stopped` says so), exactly where `data_records` stops."""
    read = stream.read
    size = os.fstat(stream.fileno()).st_size
    if read(len(MAGIC)) != MAGIC:
        scan.stopped = "no MCAP magic"
        return
    position = len(MAGIC)
    while True:
        head = read(RECORD_HEADER.size)
        if len(head) < RECORD_HEADER.size:
            scan.stopped = "torn record header" if head else "end of file before the data end record"
            return
        opcode, length = RECORD_HEADER.unpack(head)
        position += RECORD_HEADER.size + length
        if position > size:
            scan.stopped = f"torn record (opcode 0x{opcode:02x}): {position - size} bytes missing"
            return
        if opcode == Opcode.DATA_END:
            return
        if opcode == Opcode.CHUNK:
            body = read(length)
            try:
                yield _chunk_records(body)
            except TORN_TAIL_ERRORS as exc:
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

