"""The resync to the next chunk after a damaged chunk header, and the bounds of the salvage (issue 25):
golden logs with chunk headers zeroed keep every other chunk; crafted files that walked a reader byte by
byte (runs of 0x05 or 0x06, a chunk of plausible headers, message indexes by the million) are answered in
one line, in bounded time and memory (docs/recording.md "What is checked, what is salvaged")."""
from __future__ import annotations

import random
import struct
import sys
from pathlib import Path

import pytest
import zstandard

from taipan_link.reading.mcap_scan import MAX_CHUNK_BYTES
from taipan_link.recording.mcap_writer import CHUNK_SIZE
from taipan_link.reading.log_summary import summarize
from taipan_link.reading.reader import read_summary
from test_log_salvage import MAX_RSS_MB, MAX_SECONDS, _chunk, _header, _measured, _record

GOLDEN_DIR = Path(__file__).resolve().parent.parent / "logs" / "golden"
GOLDENS = ["smc-2m-20s-autopilot.mcap", "pd-2m-20s-sitl.mcap", "smc_i-2m-20s-realistic-autopilot.mcap"]
# Chunk record header fields (offsets from the record's start): opcode+length, start and end times,
# uncompressed size, CRC, compression name length, name, records length.
HEADER_FIELDS = {"opcode and length": (0, 9), "times": (9, 16), "uncompressed size": (25, 8), "crc": (33, 4),
                 "name length": (37, 4), "name": (41, 4), "records length": (45, 8)}


def chunk_messages(index) -> int:
    """Messages in a chunk, from its index: each MessageIndex record is 15 bytes plus 16 an entry."""
    return (index.message_index_length - 15 * len(index.message_index_offsets)) // 16


# Chunks damaged together in one file, this many apart: never neighbours, so a chunk lost beside a damaged
# one shows in the count. Every chunk is damaged in one of STRIDE files (a file per chunk cost 200 s of CPU
# over the three goldens; this, 11 s).
STRIDE = 8
# Fields whose zeroing leaves the chunk itself readable: its times (only an index reads them) and its CRC
# (0 is "not written", MCAP).
READABLE_WHEN_ZEROED = ("times", "crc")


@pytest.mark.slow
@pytest.mark.parametrize("field", HEADER_FIELDS)   # a case a field: the workers share the 21 cases
@pytest.mark.parametrize("golden", GOLDENS)
def test_zeroed_chunk_header_bytes_lose_that_chunk_only(golden, field, tmp_path):
    path = GOLDEN_DIR / golden
    data = path.read_bytes()
    summary = read_summary(path)
    total = summary.statistics.message_count
    offset, size = HEADER_FIELDS[field]
    damaged_chunks = already_zero = 0
    for residue in range(STRIDE):
        damaged, lost = bytearray(data), 0
        for index in summary.chunk_indexes[residue::STRIDE]:
            at = index.chunk_start_offset + offset
            if data[at:at + size] == bytes(size):
                already_zero += 1   # a lockstep file's first chunks start and end at simulation time 0: no damage
                continue
            damaged[at:at + size] = bytes(size)
            lost += chunk_messages(index)
            damaged_chunks += 1
        file = tmp_path / f"every{STRIDE}th-from-{residue}.mcap"
        file.write_bytes(damaged)
        info = summarize(file)
        assert not info.ok or field == "crc", (residue, field)   # a CRC of 0 is "not written" (MCAP)
        # Exactly the damaged chunks' messages lost, every other chunk's read (none where the chunk stays readable).
        kept = total if field in READABLE_WHEN_ZEROED else total - lost
        assert info.message_count == kept, (golden, field, residue, info.message_count, kept, info.lost)
    assert damaged_chunks + already_zero == len(summary.chunk_indexes) and already_zero < 0.05 * damaged_chunks
    print(f"{golden}, {field}: {damaged_chunks} chunks damaged, {STRIDE} apart, only their messages lost")


def crafted(tmp_path: Path) -> dict[str, Path]:
    """The issue's hostile files, each under 10 MB on disk."""
    files: dict[str, bytes] = {}
    fill5 = b"\x05" * (64 << 20)
    packed = zstandard.ZstdCompressor(level=19).compress(fill5)
    files["64 MiB of 0x05, bad CRC"] = _header() + _chunk(fill5, packed, "zstd", len(fill5), crc=1)
    # Under the caps (size and ratio): really decompressed, then salvaged, 8 times. Random bytes after the
    # zstd frame keep the ratio under 100 and make the decompression fail there, after 4 MiB of 0x05.
    under_cap = b"\x05" * (MAX_CHUNK_BYTES - 4096)
    packed = zstandard.ZstdCompressor(level=1).compress(under_cap)
    packed += random.Random(5).randbytes(MAX_CHUNK_BYTES // 90 - len(packed))
    files["8 chunks of 4 MiB of 0x05, bad CRC"] = _header() + 8 * _chunk(under_cap, packed, "zstd", len(under_cap),
                                                                        crc=1)
    files["8 MB of 0x06 after a bad header"] = _header() + struct.pack("<BQ", 0x06, 2**40) + b"\x06" * (8 << 20)
    # Plausible chunk headers, every 53 bytes, none of them whole: each is looked at, none followed.
    fake = struct.pack("<BQQQQII", 0x06, 1000, 0, 0, 1000, 0, 4) + b"zstd" + struct.pack("<Q", 7)
    files["8 MB of plausible chunk headers"] = _header() + struct.pack("<BQ", 0x42, 1) + fake * ((8 << 20) // len(fake))
    # A chunk of 4 MiB of the shortest plausible message records, bad CRC: all of them kept and checked.
    message = _record(0x05, struct.pack("<HIQQ", 1, 0, 0, 0))
    records = message * ((MAX_CHUNK_BYTES - 4096) // len(message))
    files["4 MiB of tiny messages, bad CRC"] = _header() + _chunk(records, records, "", len(records), crc=1)
    # Whole chunks and then 9 MB of message index entries (they made 134 MB cost 751 MB before).
    golden = (GOLDEN_DIR / GOLDENS[0]).read_bytes()
    summary = read_summary(GOLDEN_DIR / GOLDENS[0])
    # The first chunks (16 of 16 KiB: a few seconds of control steps, so replay has answers to compare).
    first, last = summary.chunk_indexes[0], summary.chunk_indexes[min(15, len(summary.chunk_indexes) - 1)]
    chunk = golden[first.chunk_start_offset:last.chunk_start_offset + last.chunk_length]
    entries = (9 << 20) // 16
    index = _record(0x07, struct.pack("<HI", 1, 16 * entries) + bytes(16 * entries))
    files["9 MB of message index entries"] = golden[:first.chunk_start_offset] + chunk + index
    paths = {}
    for name, data in files.items():
        assert len(data) < 10 << 20, name
        p = tmp_path / (name.replace(" ", "_").replace(",", "") + ".mcap")
        p.write_bytes(data)
        paths[name] = p
    return paths


CRAFTED = ["64 MiB of 0x05, bad CRC", "8 chunks of 4 MiB of 0x05, bad CRC", "8 MB of 0x06 after a bad header",
           "8 MB of plausible chunk headers", "4 MiB of tiny messages, bad CRC", "9 MB of message index entries"]


def test_the_crafted_files_are_those_the_next_test_answers(tmp_path):
    assert list(crafted(tmp_path)) == CRAFTED


# One case a file (three commands, each in a process of its own: ~2 s), so pytest-xdist spreads them.
@pytest.mark.process
@pytest.mark.slow
@pytest.mark.parametrize("name", CRAFTED)
def test_crafted_files_are_answered_in_one_line_in_bounded_time_and_memory(tmp_path, name):
    worst = {}
    path = crafted(tmp_path)[name]
    out = tmp_path / f"recovered-{path.name}"
    for argv in (("log", "info", str(path)), ("log", "recover", str(path), "-o", str(out)),
                 ("replay", str(path))):
        run = _measured(*argv)
        what = f"{name}: taipan {' '.join(argv[:2])}"
        if name.startswith("9 MB of message index") and argv[0] == "replay":
            # A whole chunk and then no footer, as a crash leaves: replay compares what there is.
            assert run["rc"] == 0 and "AGREE" in run["out"] and "incomplete" in run["out"], run
        else:
            assert run["rc"] in (1, 2), f"{what}: exit {run['rc']}\n{run['out']}{run['err']}"
        assert "Traceback" not in run["err"] + run["out"], f"{what}:\n{run['err']}"
        assert run["s"] < MAX_SECONDS, f"{what}: {run['s']:.1f} s"
        assert run["rss_mb"] < MAX_RSS_MB, f"{what}: {run['rss_mb']:.0f} MB"
        worst[what] = (run["s"], run["rss_mb"])
    # What the salvage found in them (and, for the tiny messages, checked one by one: none is a frame).
    damage = summarize(path)
    if name == "8 chunks of 4 MiB of 0x05, bad CRC":
        assert "8 of 8 chunks damaged" in damage.lost
    if name == "4 MiB of tiny messages, bad CRC":
        assert "1 of 1 chunks damaged" in damage.lost
    for what, (s, mb) in sorted(worst.items(), key=lambda kv: -kv[1][0]):
        print(f"{s:5.2f} s {mb:4.0f} MB  {what}")


@pytest.mark.slow
def test_400_zeroed_bytes_lose_under_1_percent_of_a_recording_in_the_new_chunks(tmp_path):
    """A golden run's messages written again by the recorder's writer (16 KiB chunks), then 400 bytes
    zeroed at 12 random places: each time at most 1 % of the messages is lost, and nothing else."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import bench_chunk_size
    for golden in ("smc_i-2m-20s-realistic-autopilot.mcap", "pd-2m-20s-sitl.mcap"):
        out = tmp_path / golden
        bench_chunk_size.rewrite(GOLDEN_DIR / golden, out, CHUNK_SIZE)
        anywhere = bench_chunk_size.losses(out, trials=12, inside_chunks=False, seed=25)
        inside = bench_chunk_size.losses(out, trials=12, inside_chunks=True, seed=26)
        print(f"{golden}: 400 zeroed bytes lose {100 * min(anywhere):.2f}-{100 * max(anywhere):.2f} % "
              f"anywhere, {100 * min(inside):.2f}-{100 * max(inside):.2f} % inside chunks")
        assert max(anywhere) <= 0.01 and 0.0 < min(inside) and max(inside) <= 0.01


@pytest.mark.process
def test_logs_and_recovered_copies_are_readable_by_their_owner_only(tmp_path):
    """They hold every frame raw, signed ones included: what a replay needs (issue 25)."""
    import os
    import stat
    from taipan_link.reading.log_recover import recover
    from taipan_link.recording.recorder import McapRecorder
    old = os.umask(0o022)
    try:
        McapRecorder(tmp_path / "run.mcap").close()
        recover(GOLDEN_DIR / GOLDENS[0], tmp_path / "copy.mcap")
    finally:
        os.umask(old)
    for name in ("run.mcap", "copy.mcap"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o600, name


@pytest.mark.process
@pytest.mark.parametrize("damage", ["bit flip", "truncated"])
def test_log_plot_and_export_exit_1_on_a_damaged_file_after_writing_what_they_can(tmp_path, damage):
    """docs/recording.md "Tools": every verb exits 1 on an incomplete or damaged file (they exited 0)."""
    from test_log_salvage import _first_chunk, _flip
    golden = (GOLDEN_DIR / GOLDENS[0]).read_bytes()
    start, length = _first_chunk(golden)
    data = _flip(golden, 8 * (start + length // 2) + 3) if damage == "bit flip" else golden[:len(golden) // 2]
    path = tmp_path / "damaged.mcap"
    path.write_bytes(data)
    for argv in (("log", "plot", str(path), "-o", str(tmp_path / "p.png")),
                 ("log", "export", str(path), "--csv", "-o", str(tmp_path / "csv"))):
        run = _measured(*argv)
        assert run["rc"] == 1 and "Traceback" not in run["err"], run
        assert ("DAMAGED" if damage == "bit flip" else "INCOMPLETE") in run["err"]
    assert (tmp_path / "p.png").exists() and any((tmp_path / "csv").iterdir())
