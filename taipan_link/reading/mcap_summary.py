"""The footer and summary of a complete MCAP file, checked before anything in them is believed: the
footer's offsets must lie in the file and the summary's CRC (which covers them too) must match.
"""
from __future__ import annotations

import io
import os
import struct
import zlib

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, MetadataIndex

from taipan_link.reading.mcap_scan import MAGIC, RECORD_HEADER, RECORD_HEADER_SIZE, TORN_TAIL_ERRORS

# Footer record at the end of a complete file: opcode, length 20, summary_start uint64,
# summary_offset_start uint64, summary_crc uint32; then the magic.
FOOTER = struct.Struct("<BQQQI")


def footer_problem(stream) -> str | None:
    """Why the file's footer and summary cannot be trusted, None if they can (or the file has none:
    `_complete_reader` tells those apart). Checked before mcap's reader sees the summary: the footer's
    offsets must lie in the file and the summary's CRC (which covers those offsets too) must match."""
    size = os.fstat(stream.fileno()).st_size
    tail = FOOTER.size + len(MAGIC)
    if size < len(MAGIC) + tail:
        return "too short for a footer"
    stream.seek(size - tail)
    opcode, length, summary_start, offset_start, crc = FOOTER.unpack(stream.read(FOOTER.size))
    footer_at = size - tail
    if opcode != Opcode.FOOTER or length != 20:
        return "no footer record before the closing magic"
    if summary_start and not (len(MAGIC) <= summary_start <= footer_at):
        return f"footer's summary start {summary_start} lies outside the file"
    if offset_start and not (summary_start <= offset_start <= footer_at):
        return f"footer's summary offset start {offset_start} lies outside the summary"
    if crc and summary_start:
        stream.seek(summary_start)
        summary = stream.read(footer_at - summary_start)
        if zlib.crc32(struct.pack("<BQQQ", opcode, length, summary_start, offset_start),
                      zlib.crc32(summary)) != crc:
            return "summary CRC mismatch"
    return None



_CLASSES: dict[int, type[Channel] | type[MetadataIndex]] = {
    int(Opcode.CHANNEL): Channel, int(Opcode.METADATA_INDEX): MetadataIndex}


def summary_records(stream) -> dict[int, list] | None:
    """A complete file's Channel and MetadataIndex records, read from its summary section once the footer
    and the summary's CRC check (`footer_problem`); None if the file is not complete. mcap's reader
    parses every record of the summary into objects, the chunk index too (~1,200 entries in a 120 s
    autopilot log of 16 KiB chunks: about 0.1 s a call), where most readers need only the channels."""
    stream.seek(0, 2)
    size = stream.tell()
    if size < 2 * len(MAGIC) + FOOTER.size:
        return None
    stream.seek(-len(MAGIC), 2)
    if stream.read(len(MAGIC)) != MAGIC or footer_problem(stream) is not None:
        return None
    stream.seek(size - FOOTER.size - len(MAGIC))
    _, _, summary_start, offset_start, _ = FOOTER.unpack(stream.read(FOOTER.size))
    if not summary_start:
        return None
    stream.seek(summary_start)
    data = stream.read((offset_start or size - FOOTER.size - len(MAGIC)) - summary_start)
    found: dict[int, list] = {opcode: [] for opcode in _CLASSES}
    position = 0
    try:
        while position + RECORD_HEADER_SIZE <= len(data):
            opcode, length = RECORD_HEADER.unpack_from(data, position)
            position += RECORD_HEADER_SIZE
            record_class = _CLASSES.get(opcode)
            if record_class is not None:
                body = data[position:position + length]
                found[opcode].append(record_class.read(ReadDataStream(io.BytesIO(body))))
            position += length
    except (*TORN_TAIL_ERRORS, UnicodeDecodeError):
        return None
    return found
