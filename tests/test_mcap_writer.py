"""taipan_link.recording.mcap_writer writes the same file, byte for byte, as the mcap library's Writer (whose chunks
are compressed here at the recorder's zstd level, ZSTD_LEVEL, rather than zstandard's default)."""
import io

import pytest
import zstandard
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from taipan_link.recording.mcap_writer import CHUNK_SIZE, ZSTD_LEVEL, McapWriter


def write_sample(writer, messages):
    """Metadata before and after, a second schema and channel mid-run, log times out of order,
    explicit flushes and (for many messages) chunks ended by size."""
    writer.start(profile="", library="test")
    writer.add_metadata("first", {"k": "v"})
    schema = writer.register_schema("one", "jsonschema", b'{"type": "object"}')
    first = writer.register_channel("/a", "json", schema, {"link": "sim"})
    second = None
    for i in range(messages):
        if i == 7:
            second = writer.register_channel("/b", "json", writer.register_schema("two", "jsonschema", b"{}"), {})
        channel = second if second is not None and i % 3 == 0 else first
        writer.add_message(channel, 1_000 + (i * 7919) % 500, b'{"i": %d}' % i * 20, i, i)
        if i % 300 == 299 and i < 1_000:
            writer.flush()
    writer.add_metadata("last", {"k": "w"})
    writer.finish()


@pytest.mark.slow
@pytest.mark.parametrize("messages", [0, 5, 1000, 60_000])
def test_same_bytes_as_the_mcap_library_writer(messages, monkeypatch):
    monkeypatch.setattr(zstandard, "compress", zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress)   # mcap's call
    ours, theirs = io.BytesIO(), io.BytesIO()
    write_sample(McapWriter(ours), messages)
    write_sample(Writer(theirs, compression=CompressionType.ZSTD, chunk_size=CHUNK_SIZE), messages)
    assert ours.getvalue() == theirs.getvalue()
    records = list(StreamReader(io.BytesIO(ours.getvalue()), validate_crcs=True).records)
    assert records   # every chunk and the footer pass their CRC checks
    summary = make_reader(io.BytesIO(ours.getvalue())).get_summary()
    assert summary.statistics.message_count == messages
    if messages == 60_000:
        # 3 chunks ended by flush; the other ~12 MB of records in chunks of CHUNK_SIZE
        assert summary.statistics.chunk_count >= 3 + 10
