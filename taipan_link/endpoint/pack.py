"""MAVLink 2 frames of pymavlink messages, byte for byte what pymavlink's `msg.pack(mav)` gives an
unsigned link, without its per-frame objects (a header object and a CRC object per call, the payload's
trailing zeros stripped one byte at a time in Python): the send path of every unsigned link
(`taipan_link.endpoint.udp`) and the identity replay compares (`taipan_link.endpoint.identity`).
tests/test_pack.py compares the two on every message type of the dialect.

Signed frames stay pymavlink's: signing needs its state.
"""
from __future__ import annotations

import operator
import struct

from fastcrc.crc16 import mcrf4xx   # CRC-16/MCRF4XX, the MAVLink checksum (the one pymavlink uses)

MAGIC_V2 = 0xFD
_HEADER = struct.Struct("<BBBBBBBHB")   # magic, length, incompat, compat, seq, system, component, id


class _Plan:
    """One message type's payload: its fields in wire order, arrays spread, text from its raw bytes."""

    __slots__ = ("pack", "getter", "lengths", "extra", "id_low", "id_high")

    def __init__(self, cls):
        types = dict(zip(cls.fieldnames, cls.fieldtypes))
        names, lengths = [], []
        for name, n in zip(cls.ordered_fieldnames, cls.array_lengths):
            if types[name] == "char":   # pymavlink packs text from the bytes its constructor kept
                names.append(f"_{name}_raw")
                lengths.append(0)
            else:
                names.append(name)
                lengths.append(n)
        self.pack = cls.unpacker.pack
        get = operator.attrgetter(*names)
        self.getter = get if len(names) > 1 else (lambda msg: (get(msg),))
        self.lengths = tuple(lengths) if any(lengths) else None
        self.extra = bytes((cls.crc_extra,))
        self.id_low, self.id_high = cls.id & 0xFFFF, cls.id >> 16


_PLANS: dict[type, _Plan] = {}


def _plan(cls) -> _Plan:
    plan = _PLANS.get(cls)
    if plan is None:
        plan = _PLANS[cls] = _Plan(cls)
    return plan


def _payload(plan: _Plan, msg) -> bytes:
    values: tuple | list = plan.getter(msg)
    if plan.lengths is not None:
        spread = []
        for value, n in zip(values, plan.lengths):
            if not n:
                spread.append(value)
            elif len(value) >= n:   # pymavlink packs value[0] .. value[n - 1]
                spread.extend(value[:n])
            else:
                raise IndexError(f"{len(value)} values where the field has {n}")
        values = spread
    payload = plan.pack(*values)
    return payload.rstrip(b"\x00") or payload[:1]   # MAVLink 2 trims trailing zeros, keeping one byte


def wire_payload(msg) -> bytes:
    """The MAVLink 2 payload of `msg` as pymavlink packs it (trailing zeros trimmed)."""
    return _payload(_plan(type(msg)), msg)


def checksum(data: bytes, crc_extra: bytes) -> int:
    """The MAVLink checksum of a frame's bytes after the magic byte up to the CRC, with the type's
    CRC_EXTRA (one byte)."""
    return mcrf4xx(crc_extra, mcrf4xx(data, 0xFFFF))


def pack_frame(msg, seq: int, system: int, component: int) -> bytes:
    """The unsigned MAVLink 2 frame of `msg` with this sequence number and source. A field value that
    does not fit raises what pymavlink's pack raises (struct.error, TypeError, IndexError)."""
    plan = _plan(type(msg))
    payload = _payload(plan, msg)
    frame = _HEADER.pack(MAGIC_V2, len(payload), 0, 0, seq, system, component, plan.id_low,
                         plan.id_high) + payload
    crc = checksum(frame[1:], plan.extra)
    return frame + bytes((crc & 0xFF, crc >> 8))
