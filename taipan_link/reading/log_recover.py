"""`recover`: a complete, indexed copy of a crashed or damaged recording, with every message that can be
read from it (damaged chunks salvaged, each salvaged message checked), written under a temporary name
and renamed at the end."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Metadata, Schema
from mcap.writer import CompressionType, Writer

from taipan_link.recording import layout
from taipan_link.reading.mcap_scan import MAGIC, LinearScan
from taipan_link.recording.log_names import open_private
from taipan_link.recording.mcap_writer import CHUNK_SIZE
from taipan_link.reading.log_summary import _summary_damage
from taipan_link.reading.reader import _complete_reader, _open, _walk, footer_problem


@dataclass
class RecoveryReport:
    source: str
    output: str
    source_complete: bool
    messages: int
    stopped: str | None
    damage: list[str] = field(default_factory=list)
    lost: str = ""

    @property
    def source_ok(self) -> bool:
        return self.source_complete and self.stopped is None and not self.damage


def recover(path: Path | str, output: Path | str) -> RecoveryReport:
    """Write a complete, indexed copy of a recording with every message that can be read from it:
    damaged chunks salvaged, each salvaged message checked (`_salvaged_frame`). The copy is written to
    a temporary name and renamed at the end, so a failure leaves no partial output."""
    path, output = Path(path), Path(output)
    if output.resolve() == path.resolve():
        raise ValueError("the recovered copy must be a different file from the source")
    if output.exists() or output.is_symlink():
        raise FileExistsError(17, "File exists", str(output))
    scan = LinearScan()
    count = 0
    partial_output = output.with_name(output.name + ".partial")
    with _open(path) as stream, open_private(partial_output) as out:
        try:
            reader = _complete_reader(stream)
            summary = reader.get_summary() if reader is not None else None
            complete = summary is not None
            stream.seek(0)
            writer = Writer(out, compression=CompressionType.ZSTD, chunk_size=CHUNK_SIZE)
            writer.start(profile="", library="taipan-sitl recover")
            schemas: dict[int, Schema] = dict(summary.schemas) if summary is not None else {}
            channels: dict[int, Channel] = dict(summary.channels) if summary is not None else {}
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}

            def channel_id(source_id: int) -> int | None:
                if source_id not in channel_ids and source_id in channels:
                    channel = channels[source_id]
                    if channel.schema_id not in schema_ids and channel.schema_id in schemas:
                        schema = schemas[channel.schema_id]
                        schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                    channel_ids[source_id] = writer.register_channel(
                        channel.topic, channel.message_encoding, schema_ids.get(channel.schema_id, 0),
                        dict(channel.metadata))
                return channel_ids.get(source_id)

            for record in _walk(stream, scan):
                if isinstance(record, Schema):
                    schemas.setdefault(record.id, record)
                elif isinstance(record, Channel):
                    channels.setdefault(record.id, record)
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                else:
                    target = channel_id(record.topic)
                    if target is not None:
                        writer.add_message(target, record.log_time, record.data, record.publish_time,
                                           record.sequence)
                        count += 1
            if complete:
                damage = list(scan.damage) + _summary_damage(stream, summary, scan, count)
            else:
                damage = list(scan.damage)
                problem = footer_problem(stream)
                stream.seek(-len(MAGIC), 2)
                if stream.read(len(MAGIC)) == MAGIC and problem is not None:
                    damage.append(f"footer or summary damaged: {problem}")
            lost = scan.lost() if scan.bad_chunks or scan.skipped_bytes else ""
            if count == 0:   # nothing worth a copy: say why instead of writing an empty one
                why = "; ".join(([scan.stopped] if scan.stopped else []) + damage[:2]) or "no messages"
                raise ValueError(f"{path}: no message could be recovered ({why})")
            writer.add_metadata(layout.RECOVERED_METADATA, {
                "source": path.name, "source_complete": json.dumps(complete), "messages": str(count),
                "stopped": scan.stopped or ("footer reached" if complete else "end of file"),
                "damage": "; ".join(damage), "lost": lost})
            writer.finish()
        except BaseException:
            out.close()
            partial_output.unlink(missing_ok=True)
            raise
    os.replace(partial_output, output)
    return RecoveryReport(str(path), str(output), complete, count,
                          scan.stopped if complete or scan.stopped else "end of file", damage, lost)
