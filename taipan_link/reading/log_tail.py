"""Following a recording while its writer process is still writing it: the new schemas, channels,
metadata and messages since the last look, for a live view (`taipan up --foxglove`).

The writer hands whole chunks to the operating system every flush interval (0.5 s,
docs/recording.md), so what a look finds is every record written whole up to there: a record still
being written (its header or its body past the end of the file) is left for the next look, which
starts at that record. Each chunk is decompressed and checked with the caps and the CRC of the full
readers (`taipan_link.reading.mcap_scan`); a record that can never become whole (a length over the caps, an
unknown compression, a bad CRC) ends the following, with the reason in `stopped`, rather than being
waited for. Imports `layout`, `mcap_scan`, mcap.
"""
from __future__ import annotations

import io
import os
import stat
from typing import NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Metadata, Schema

from taipan_link.recording import layout
# The chunk checks of the full readers (caps, compression, CRC), so that both read a chunk alike.
from taipan_link.reading.mcap_scan import (MAGIC, MAX_CHUNK_BYTES, MESSAGE_HEADER, RECORD_HEADER, RECORD_HEADER_SIZE,
                                   TORN_TAIL_ERRORS, _Chunk, _read_chunk)

_RECORDS: dict[int, type[Schema] | type[Channel] | type[Metadata]] = {
    int(Opcode.SCHEMA): Schema, int(Opcode.CHANNEL): Channel, int(Opcode.METADATA): Metadata}
_MESSAGE, _CHUNK, _DATA_END = int(Opcode.MESSAGE), int(Opcode.CHUNK), int(Opcode.DATA_END)


class TailMessage(NamedTuple):
    channel: Channel
    log_time: int
    publish_time: int
    data: bytes   # the recorded JSON document, `_raw` included


class LogTail:
    """`poll()` gives the messages written since the last call; `schemas`, `channels` (by id) and
    `metadata` (name -> key -> value) grow as the file does. `finished`: the writer closed the file
    (its data end record); `stopped`: why following ended early (a damaged record), else None."""

    def __init__(self, path):
        self.path = path
        self._file = open(path, "rb")   # noqa: SIM115 - held open across polls, closed by close()
        if not stat.S_ISREG(os.fstat(self._file.fileno()).st_mode):
            self._file.close()
            raise ValueError(f"{path}: not a regular file")
        self._offset = 0   # the next record to read (0: the magic is still to be checked)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.finished = False
        self.stopped: str | None = None

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "LogTail":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def sim_clock_in_log_time(self) -> bool:
        return layout.sim_clock_in_log_time(self.metadata)

    def poll(self) -> list[TailMessage]:
        out: list[TailMessage] = []
        if self.finished or self.stopped:
            return out
        size = os.fstat(self._file.fileno()).st_size
        if self._offset == 0:
            if size < len(MAGIC):
                return out
            self._file.seek(0)
            if self._file.read(len(MAGIC)) != MAGIC:
                self.stopped = "not an MCAP file"
                return out
            self._offset = len(MAGIC)
        while self._offset + RECORD_HEADER_SIZE <= size:
            self._file.seek(self._offset)
            opcode, length = RECORD_HEADER.unpack(self._file.read(RECORD_HEADER_SIZE))
            if length > MAX_CHUNK_BYTES:
                self.stopped = f"a record of {length} bytes at byte {self._offset} (over the cap)"
                break
            end = self._offset + RECORD_HEADER_SIZE + length
            if end > size:
                break   # still being written: read at the next look
            body = self._file.read(length)
            self._offset = end
            if opcode == _CHUNK:
                chunk = _Chunk(0)
                _read_chunk(body, chunk)
                if chunk.error:
                    self.stopped = f"a chunk cannot be read: {chunk.error}"
                    break
                records = chunk.records
            elif opcode == _DATA_END:
                self.finished = True
                break
            else:
                records = RECORD_HEADER.pack(opcode, length) + body
            try:
                self._records(records, out)
            except (*TORN_TAIL_ERRORS, UnicodeDecodeError) as exc:
                self.stopped = f"a record cannot be read ({type(exc).__name__}: {exc})"
                break
        return out

    def _records(self, data: bytes, out: list) -> None:
        """Schemas, channels, metadata and messages of a run of records (a chunk's, or one top-level)."""
        position, end = 0, len(data)
        while position + RECORD_HEADER_SIZE <= end:
            opcode, length = RECORD_HEADER.unpack_from(data, position)
            start = position + RECORD_HEADER_SIZE
            position = start + length
            if opcode == _MESSAGE:
                channel_id, _, log_time, publish_time = MESSAGE_HEADER.unpack_from(data, start)
                channel = self.channels.get(channel_id)
                if channel is not None:
                    out.append(TailMessage(channel, log_time, publish_time,
                                           data[start + MESSAGE_HEADER.size:position]))
            elif opcode in _RECORDS:
                record = _RECORDS[opcode].read(ReadDataStream(io.BytesIO(data[start:position])))
                if isinstance(record, Schema):
                    self.schemas[record.id] = record
                elif isinstance(record, Channel):
                    self.channels[record.id] = record
                else:
                    self.metadata[record.name] = dict(record.metadata)
