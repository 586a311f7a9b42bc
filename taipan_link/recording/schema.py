"""MAVLink frames as JSON documents with a JSON schema, generated from pymavlink's message definitions.

One `MessageCodec` per message type of the `common` dialect turns a raw MAVLink frame into the JSON
the recorder stores: the decoded fields at the top level under their MAVLink names (arrays stay arrays,
so Foxglove plots `controls[0]`), then the reserved keys `_sysid`, `_compid`, `_seq` and `_raw` (the frame,
base64). MAVLink field names never start with `_`, so the reserved keys cannot collide.

The fields are decoded from the frame bytes, never from the Python object that was sent: a sent float is
rounded to float32 on the wire and a string longer than its field is cut, and the JSON must say what the
frame says. NaN and infinity (MAVLink uses NaN for "not set") have no JSON form and are written as
`null`; the raw frame keeps the exact bits. The schema still types every float as the one type
`number`: Foxglove's JSON-schema parser accepts a single type string per field and no other, and it
never validates a document against its schema, so it loads such a null and plots it as no value
(docs/recording.md, "Foxglove").
"""
from __future__ import annotations

from binascii import b2a_base64
import json
import math
import operator
import struct

from pymavlink.dialects.v20 import common as mavlink

from taipan_link.recording.layout import DOCUMENT_END, RAW_KEY, RAW_OPENING

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
HEADER_LEN_V2 = 10
HEADER_LEN_V1 = 6
CHECKSUM_LEN = 2
SIGNATURE_LEN = 13
INCOMPAT_FLAG_SIGNED = 0x01

# C integer type -> (minimum, maximum), for the schema (the MAVLink wire types).
_INTEGER_RANGES = {
    "uint8_t": (0, 2**8 - 1), "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1), "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1),
}
_FLOAT_TYPES = ("float", "double")


class FrameError(ValueError):
    """A byte string that is not one whole MAVLink frame of a known message type."""


def frame_length(data: bytes, start: int = 0) -> int:
    """Length in bytes of the frame starting at `start`, from its header; FrameError if no frame starts
    there."""
    if len(data) - start < 2:
        raise FrameError("too short for a MAVLink header")
    magic = data[start]
    if magic == MAGIC_V2:
        if len(data) - start < 3:
            raise FrameError("too short for a MAVLink 2 header")
        signed = data[start + 2] & INCOMPAT_FLAG_SIGNED
        return HEADER_LEN_V2 + data[start + 1] + CHECKSUM_LEN + (SIGNATURE_LEN if signed else 0)
    if magic == MAGIC_V1:
        return HEADER_LEN_V1 + data[start + 1] + CHECKSUM_LEN
    raise FrameError(f"no MAVLink start marker (0x{magic:02x})")


def frame_header(raw: bytes) -> tuple[int, int, int, int]:
    """(msgid, sysid, compid, seq) of a frame."""
    if raw[0] == MAGIC_V2:
        return raw[7] | raw[8] << 8 | raw[9] << 16, raw[5], raw[6], raw[4]
    return raw[5], raw[3], raw[4], raw[2]


def _field_schema(ctype: str, array_length: int, units: str, enum: str, display: str) -> dict:
    notes = [f"{ctype}[{array_length}]" if array_length else ctype]
    if units:
        notes.append(f"[{units}]")
    if enum:
        notes.append(f"enum {enum}" + (" (bitmask)" if display == "bitmask" else ""))
    description = " ".join(notes)
    if ctype == "char":
        return {"type": "string", "description": description}
    if ctype in _FLOAT_TYPES:
        # One type string, as Foxglove requires; a non-finite value is written null (module docstring).
        item: dict[str, object] = {"type": "number"}
        description += ", null for NaN or infinity"
    else:
        low, high = _INTEGER_RANGES[ctype]
        item = {"type": "integer", "minimum": low, "maximum": high}
    if not array_length:
        return {**item, "description": description}
    return {"type": "array", "items": item, "minItems": array_length, "maxItems": array_length,
            "description": description}


_STRUCT_CODES = {"uint8_t": "B", "int8_t": "b", "uint16_t": "H", "int16_t": "h", "uint32_t": "I",
                 "int32_t": "i", "uint64_t": "Q", "int64_t": "q", "float": "f", "double": "d", "char": "c"}
# Float arrays at least this long are formatted once per distinct content and reused while their bytes
# repeat (covariances are often constant, or all NaN for "unknown"): formatting floats is most of the
# cost of a frame's JSON.
CACHED_ARRAY_MIN = 8


class MessageCodec:
    """Frame -> JSON for one message type, with the JSON schema that describes the result.

    The JSON is produced by one %-format per type (the field names are constant; only the values
    change), which is several times faster than `json.dumps` and keeps recording cheap. `float` fields
    are written with 9 significant digits, which identify a float32 exactly (IEEE 754: 9 digits
    round-trip any binary32); `double` fields with `repr` (shortest round-trip).
    """

    def __init__(self, msg_class: type[mavlink.MAVLink_message]):
        self.msgid = msg_class.id
        self.name = msg_class.msgname
        self._unpacker = msg_class.unpacker
        # array_lengths follows the wire order; fieldnames/fieldtypes follow the XML order.
        array_length = dict(zip(msg_class.ordered_fieldnames, msg_class.array_lengths))
        ctypes = dict(zip(msg_class.fieldnames, msg_class.fieldtypes))
        # Where each field sits in the unpacked tuple (same arithmetic as pymavlink's decode) and in the
        # payload bytes (fields are packed in wire order without padding).
        starts = [sum(msg_class.lengths[:order]) for order in range(len(msg_class.lengths))]
        byte_offsets, offset = {}, 0
        for name in msg_class.ordered_fieldnames:
            size = struct.calcsize("<" + _STRUCT_CODES[ctypes[name]]) * max(1, array_length[name])
            byte_offsets[name] = (offset, offset + size)
            offset += size
        assert offset == self._unpacker.size, f"{self.name}: payload layout"
        slots: list[int] = []       # index into the unpacked tuple, in JSON order (one per %-slot of the template)
        formats = []     # %-format of each slot
        pieces = []      # the JSON text around the slots
        self._char_slots = []
        self._cached_arrays = []   # (slot, payload byte range, tuple range, %-format of the array)
        properties = {}
        for name, ctype, order in zip(msg_class.fieldnames, msg_class.fieldtypes, msg_class.orders):
            start, length = starts[order], msg_class.lengths[order]
            fmt = {"char": "%s", "float": "%.9g", "double": "%r"}.get(ctype, "%d")
            array_text = "[" + ", ".join([fmt] * length) + "]"
            if ctype == "char":
                self._char_slots.append(len(slots))
            if ctype in _FLOAT_TYPES and length >= CACHED_ARRAY_MIN:
                # One template per count of values before the trailing zeros (those are constant text).
                zero = fmt % 0.0
                templates = ["[" + ", ".join([fmt] * used + [zero] * (length - used)) + "]"
                             for used in range(length + 1)]
                size = struct.calcsize("<" + _STRUCT_CODES[ctype])
                self._cached_arrays.append((len(slots), byte_offsets[name], start, size, templates))
                pieces.append(f'"{name}": %s')
                slots.append(start)          # a placeholder, replaced by the array's text
                formats.append("%s")
            else:
                is_array = ctype != "char" and array_length[name] > 0
                pieces.append(f'"{name}": ' + (array_text if is_array else fmt))
                slots.extend(range(start, start + length))
                formats.extend([fmt] * length)
            properties[name] = _field_schema(
                ctype, array_length[name], msg_class.fieldunits_by_name.get(name, ""),
                msg_class.fieldenums_by_name.get(name, ""), msg_class.fielddisplays_by_name.get(name, ""))
        # (payload bytes, text) of the last
        self._array_cache: list[tuple[bytes | None, str]] = [(None, "")] * len(self._cached_arrays)
        self._pick = operator.itemgetter(*slots) if len(slots) > 1 else (lambda values: (values[slots[0]],))
        self._float_slots = [i for i, fmt in enumerate(formats) if fmt != "%d" and fmt != "%s"]
        self._formats = formats
        self._template = "{" + ", ".join(pieces) + ", "
        self._text_template = self._template.replace("%.9g", "%s").replace("%r", "%s")
        properties["_sysid"] = {"type": "integer", "minimum": 0, "maximum": 255,
                                "description": "MAVLink system id of the sender"}
        properties["_compid"] = {"type": "integer", "minimum": 0, "maximum": 255,
                                 "description": "MAVLink component id of the sender"}
        properties["_seq"] = {"type": "integer", "minimum": 0, "maximum": 255,
                              "description": "MAVLink packet sequence number"}
        properties[RAW_KEY] = {"type": "string", "contentEncoding": "base64",
                              "description": "the whole MAVLink frame as sent or received"}
        self.schema = {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": self.name,
            "description": f"MAVLink 2 common message {self.name} (id {self.msgid})",
            "type": "object",
            "properties": properties,
            "required": list(properties),
        }

    @property
    def schema_bytes(self) -> bytes:
        return json.dumps(self.schema, indent=1).encode()

    def to_json(self, raw: bytes, header_len: int, sysid: int, compid: int, seq: int) -> bytes:
        """The JSON document for one frame of this type, given what its header says (`frame_to_json`
        reads it; the frame is trusted to be whole)."""
        size = self._unpacker.size
        if raw[1] >= size:
            values = self._unpacker.unpack_from(raw, header_len)
            payload = raw
        else:   # MAVLink 2 trims trailing zero bytes
            payload = raw[header_len:header_len + raw[1]] + bytes(size - raw[1])
            values = self._unpacker.unpack(payload)
            header_len = 0
        if self._char_slots or self._cached_arrays:
            slot_values = list(self._pick(values))
            for i in self._char_slots:
                # The same text pymavlink's message classes give (cut at the first NUL, ASCII).
                slot_values[i] = json.dumps(slot_values[i].split(b"\x00", 1)[0].decode("ascii", errors="replace"))
            for k, (slot, (first, last), start, item_size, templates) in enumerate(self._cached_arrays):
                content = payload[header_len + first:header_len + last]
                cached_content, text = self._array_cache[k]
                if content != cached_content:
                    # Only the values up to the last one that is not +0.0 (all of its bytes zero) are formatted.
                    used = -(-len(content.rstrip(b"\x00")) // item_size)
                    text = _nulls_for_non_finite(templates[used] % values[start:start + used])
                    self._array_cache[k] = (content, text)   # one assignment: threads see a consistent pair
                slot_values[slot] = text
            text = self._template % tuple(slot_values)
        else:   # most messages: the template filled straight from the unpacked values
            text = self._template % self._pick(values)
        if self._float_slots and ("nan" in text or "inf" in text):
            # Without strings in the text only numbers can spell nan/inf; with strings, value by value.
            if self._char_slots:
                for i in self._float_slots:
                    value = slot_values[i]
                    slot_values[i] = self._formats[i] % value if math.isfinite(value) else "null"
                text = self._text_template % tuple(slot_values)
            else:
                text = _nulls_for_non_finite(text)
        return (f'{text}"_sysid": {sysid}, "_compid": {compid}, "_seq": {seq}, '
                f'{RAW_OPENING}{b2a_base64(raw, newline=False).decode()}{DOCUMENT_END}').encode()


def _nulls_for_non_finite(text: str) -> str:
    """NaN and infinities as %-formatting writes them -> JSON null, in text holding no strings."""
    if "nan" in text:
        for token, null in _NON_FINITE_NAN:
            text = text.replace(token, null)
    if "inf" in text:
        for token, null in _NON_FINITE_INF:
            text = text.replace(token, null)
    return text


# A non-finite number as %-formatting writes it, where a JSON value stands: after "[" or " " (from
# ", " or ": "), before "," or "]". Keys are quoted and contain neither spaces nor brackets, so only
# values match.
_NON_FINITE_NAN = [(f"{before}nan{after}", f"{before}null{after}") for before in " [" for after in ",]"]
_NON_FINITE_INF = [(f"{before}{word}{after}", f"{before}null{after}")
                   for word in ("-inf", "inf") for before in " [" for after in ",]"]


_CODECS: dict[int, MessageCodec] = {}


def codec_for(msgid: int) -> MessageCodec:
    """The codec of a `common` message id (built once per id); FrameError for an id the dialect does
    not define."""
    codec = _CODECS.get(msgid)
    if codec is None:
        msg_class = mavlink.mavlink_map.get(msgid)
        if msg_class is None:
            raise FrameError(f"message id {msgid} is not in the MAVLink common dialect")
        codec = _CODECS[msgid] = MessageCodec(msg_class)
    return codec


def frame_to_json(raw: bytes) -> tuple[MessageCodec, bytes]:
    """(codec, JSON) for one whole frame; FrameError if it is not one. The header is read once, here
    (this runs for every recorded frame: `frame_length` and `frame_header` inline)."""
    try:
        v2 = raw[0] == MAGIC_V2
        if v2:
            whole = len(raw) == HEADER_LEN_V2 + raw[1] + CHECKSUM_LEN + (
                SIGNATURE_LEN if raw[2] & INCOMPAT_FLAG_SIGNED else 0)
            msgid = raw[7] | raw[8] << 8 | raw[9] << 16
        else:
            whole = raw[0] == MAGIC_V1 and len(raw) == HEADER_LEN_V1 + raw[1] + CHECKSUM_LEN
            msgid = raw[5]
    except IndexError:
        whole = False
    if not whole:
        length = frame_length(raw)   # raises what is wrong with a header that is not one
        raise FrameError(f"frame length {len(raw)} does not match its header ({length})")
    codec = _CODECS.get(msgid) or codec_for(msgid)
    try:
        if v2:
            return codec, codec.to_json(raw, HEADER_LEN_V2, raw[5], raw[6], raw[4])
        return codec, codec.to_json(raw, HEADER_LEN_V1, raw[3], raw[4], raw[2])
    except struct.error as exc:  # pragma: no cover - unpack of a padded payload cannot fail
        raise FrameError(str(exc)) from exc


def frame_crc_ok(raw: bytes) -> bool:
    """True if `raw` is one whole frame of the dialect whose MAVLink checksum (X.25 with the message's
    CRC_EXTRA) matches: how a message salvaged from a damaged chunk is told from garbage."""
    try:
        length = frame_length(raw)
        msgid = frame_header(raw)[0]
        crc_extra = mavlink.mavlink_map[msgid].crc_extra
    except (FrameError, KeyError, IndexError):
        return False
    if length != len(raw):
        return False
    header_len = HEADER_LEN_V2 if raw[0] == MAGIC_V2 else HEADER_LEN_V1
    crc_at = header_len + raw[1]
    crc = mavlink.x25crc(raw[1:crc_at])
    crc.accumulate(bytes((crc_extra,)))
    return crc.crc == (raw[crc_at] | raw[crc_at + 1] << 8)


class _MessageBuilder:
    """Frame -> pymavlink message for one type, planned once: where each field sits in the unpacked
    payload (as pymavlink's decode places them), and the attributes pymavlink's constructor sets besides
    the fields (copied from one instance instead of re-running the constructor per frame)."""

    def __init__(self, msgid: int):
        cls = self.cls = mavlink.mavlink_map[msgid]
        self.size = cls.unpacker.size
        self.unpack_from = cls.unpacker.unpack_from
        self.zeros = bytes(self.size)
        starts = [sum(cls.lengths[:order]) for order in range(len(cls.lengths))]
        ctypes = dict(zip(cls.fieldnames, cls.fieldtypes))
        # name, first value, value count, kind: 0 number, 1 array (a list, as pymavlink gives), 2 text
        plan = [(name, starts[order], cls.lengths[order],
                 2 if ctypes[name] == "char" else int(cls.lengths[order] > 1))
                for name, order in zip(cls.fieldnames, cls.orders)]
        self.plan = plan
        numbers = [(name, start) for name, start, _, kind in plan if kind == 0]
        self.number_names = [name for name, _ in numbers]
        slots = [start for _, start in numbers]
        self.pick_numbers = (operator.itemgetter(*slots) if len(slots) > 1 else
                             (lambda v: (v[slots[0]],)) if slots else (lambda v: ()))
        self.arrays = [(name, start, start + n) for name, start, n, kind in plan if kind == 1]
        # A constructor that only stores its arguments can be skipped; one with a text field converts it
        # (and keeps the raw bytes), so those types, rare on the links, are constructed.
        self.construct = "char" in cls.fieldtypes
        sample = cls(*self.args(cls.unpacker.unpack(self.zeros)))
        self.template = {k: v for k, v in vars(sample).items() if k.startswith("_")}

    def args(self, v: tuple) -> list:
        """The constructor's arguments, in its order."""
        return [v[s] if k == 0 else list(v[s:s + n]) if k == 1 else v[s].rstrip(b"\x00")
                for _, s, n, k in self.plan]


_BUILDERS: dict[int, _MessageBuilder] = {}


def decode_frame(raw: bytes) -> mavlink.MAVLink_message:
    """The pymavlink message of one whole recorded frame; FrameError if it is not one of a known type.

    The one decoder of recorded frames (replay, the logs' trajectories, the tests). Equal to pymavlink's
    `MAVLink.decode` field for field, header and buffer (tests/test_replay.py checks it on every golden
    frame), but the CRC is not recomputed (the link only records frames whose CRC it checked, and the
    file's integrity is MCAP's concern: chunk CRCs) and pymavlink's constructor is not run, which
    halves the cost of a decode (benchmarks/README.md).
    """
    try:   # frame_length's check, inline (one call per recorded frame is a measurable share of replay)
        v2 = raw[0] == MAGIC_V2
        header_len = HEADER_LEN_V2 if v2 else HEADER_LEN_V1
        payload_len = raw[1]
        incompat = raw[2] if v2 else 0
        crc_at = header_len + payload_len
        whole = (v2 or raw[0] == MAGIC_V1) and len(raw) == crc_at + CHECKSUM_LEN + (
            SIGNATURE_LEN if incompat & INCOMPAT_FLAG_SIGNED else 0)
        msgid = raw[7] | raw[8] << 8 | raw[9] << 16 if v2 else raw[5]
    except IndexError:
        whole = False
    if not whole:
        length = frame_length(raw)   # raises what is wrong with a header that is not one
        raise FrameError(f"frame length {len(raw)} does not match its header ({length})")
    builder = _BUILDERS.get(msgid)
    if builder is None:
        if msgid not in mavlink.mavlink_map:
            raise FrameError(f"message id {msgid} is not in the MAVLink common dialect")
        builder = _BUILDERS[msgid] = _MessageBuilder(msgid)
    if payload_len >= builder.size:
        values = builder.unpack_from(raw, header_len)
    else:   # MAVLink 2 trims a payload's trailing zeros: put them back
        values = builder.unpack_from(raw[header_len:crc_at] + builder.zeros[payload_len:])
    if builder.construct:
        msg = builder.cls(*builder.args(values))
        fields = msg.__dict__
    else:
        msg = object.__new__(builder.cls)
        fields = builder.template.copy()
        fields.update(zip(builder.number_names, builder.pick_numbers(values)))
        for name, first, stop in builder.arrays:
            fields[name] = list(values[first:stop])
    # What pymavlink's decode sets after construction (a signature stays unchecked, _signed False, as
    # pymavlink leaves it without a signing key).
    fields["_msgbuf"] = bytearray(raw)
    fields["_payload"] = bytearray(raw[6:crc_at])
    fields["_crc"] = raw[crc_at] | raw[crc_at + 1] << 8
    if v2:
        fields["_header"] = mavlink.MAVLink_header(msgid, incompat, raw[3], payload_len, raw[4], raw[5], raw[6])
    else:
        fields["_header"] = mavlink.MAVLink_header(msgid, 0, 0, payload_len, raw[2], raw[3], raw[4])
    msg.__dict__ = fields
    return msg
