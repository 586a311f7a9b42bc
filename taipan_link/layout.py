"""The layout of a recording: what the recorder writes and the readers rely on, in one place.

One MCAP file per process per run. Each MAVLink frame is one message on topic
`/<link>/<in|out>/<MSG_NAME>` (`topic`), message encoding `json`, with one `jsonschema` schema per
message type named `mavlink.<MSG_NAME>`; the channel's metadata repeats link, direction and message id.
The JSON document holds the decoded fields, then the reserved keys `_sysid`, `_compid`, `_seq` and
`_raw` (the whole frame, base64), `_raw` always last and written exactly as `"_raw": "<base64>"}`: a
reader can then cut the frame from the document's end without parsing it (`RAW_OPENING`,
`DOCUMENT_END`). log_time = wall clock (ns since the Unix epoch) when the frame was handed over;
publish_time = the process's simulation time in ns, or log_time for a process without a simulation
clock; the sequence number counts frames in recording order, which is also the order in the file.

The metadata record `RECORDING_METADATA` says which version of this layout a file follows; bump
`FORMAT_VERSION` when anything above changes, so that readers can say what is incompatible.

Imports nothing of the project: the recorder, its writer process and the readers all import it.
"""
from __future__ import annotations

FORMAT_VERSION = "1"
RECORDING_METADATA = "taipan.recording"     # reserved: written by the recorder, first in every file
RECOVERED_METADATA = "taipan.recovered"     # added by `recover` to the copy it writes

DIRECTIONS = ("in", "out")
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
DIALECT = "common"
MAVLINK_VERSION = "2"

RAW_KEY = "_raw"
RESERVED_KEYS = ("_sysid", "_compid", "_seq", RAW_KEY)   # MAVLink field names never start with "_"
RAW_OPENING = f'"{RAW_KEY}": "'   # how `_raw` starts; its base64 value has no quote
DOCUMENT_END = '"}'               # right after `_raw`'s value: the document's last two characters


def recording_metadata() -> dict[str, str]:
    """The `RECORDING_METADATA` record of a file in this layout."""
    return {"format_version": FORMAT_VERSION, "encoding": MESSAGE_ENCODING, "dialect": DIALECT,
            "mavlink_version": MAVLINK_VERSION}


def is_link_name(link) -> bool:
    """A link name can be a topic's first part: a non-empty string without '/'."""
    return isinstance(link, str) and bool(link) and "/" not in link


def topic(link: str, direction: str, msg_name: str) -> str:
    return f"/{link}/{direction}/{msg_name}"


def topic_parts(topic: str) -> tuple[str, str, str]:
    """(link, direction, msg_name) of a topic written by `topic`."""
    _, link, direction, msg_name = topic.split("/")
    return link, direction, msg_name


def schema_name(msg_name: str) -> str:
    return f"mavlink.{msg_name}"


def channel_metadata(link: str, direction: str, msgid: int) -> dict[str, str]:
    return {"link": link, "direction": direction, "msgid": str(msgid)}
