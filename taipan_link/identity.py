"""Byte identity of MAVLink frames: a frame without its sequence number and CRC.

Two recordings of the same behaviour give frames that differ only there: the sequence also counts
messages timed by the wall clock (heartbeats), which are not inputs, and the CRC covers the sequence.
Replay compares what it produces with what was recorded by this identity.
"""
from __future__ import annotations

import operator
from functools import lru_cache

from taipan_link.schema import MAGIC_V2


def frame_identity(raw: bytes) -> bytes:
    """Everything of a frame but its sequence number and CRC (which covers the sequence)."""
    seq_at = 4 if raw[0] == MAGIC_V2 else 2
    return bytes(raw[:seq_at]) + bytes(raw[seq_at + 1:-2])


def identity_frame(identity: bytes) -> bytes:
    """A frame whose `frame_identity` is `identity` (sequence and CRC zero), to decode for a report."""
    seq_at = 4 if identity[0] == MAGIC_V2 else 2
    return identity[:seq_at] + b"\0" + identity[seq_at:] + b"\0\0"


def message_identity(msg, source_system: int, source_component: int) -> bytes:
    """`frame_identity` of the unsigned MAVLink 2 frame pymavlink's `msg.pack` would give, without
    packing it: the header, and the payload with its trailing zeros trimmed as MAVLink 2 does. One
    `struct` pack, where pymavlink's `pack` also builds the header object, the CRC and the signature."""
    cls = type(msg)
    payload = cls.unpacker.pack(*_wire_values(cls)(msg)).rstrip(b"\x00") or b"\x00"   # pymavlink keeps one byte
    return bytes((MAGIC_V2, len(payload), 0, 0, source_system, source_component, cls.id & 0xFF,
                  cls.id >> 8 & 0xFF, cls.id >> 16)) + payload


@lru_cache(maxsize=None)
def _wire_values(cls):
    """msg -> its field values in wire order, arrays spread, as `struct` packs them. Numbers only:
    pymavlink packs a text field from a raw copy kept by its constructor, not from the attribute (and
    replay compares no text message)."""
    if "char" in cls.fieldtypes:
        raise ValueError(f"{cls.msgname} has text fields: pack it with pymavlink")
    names = cls.ordered_fieldnames
    arrays = [i for i, length in enumerate(cls.array_lengths) if length]
    getter = operator.attrgetter(*names) if len(names) > 1 else (lambda m: (getattr(m, names[0]),))
    if not arrays:
        return getter

    def spread(msg):
        values = list(getter(msg))
        for i in reversed(arrays):   # from the end, so the earlier positions stay put
            values[i:i + 1] = values[i]
        return values
    return spread
