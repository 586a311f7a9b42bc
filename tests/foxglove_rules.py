"""What Foxglove (and Lichtblick, its open-source fork) accepts of an MCAP JSON channel, written out in
Python from their source, so that the tests can apply it to the recorder's files.

Read from foxglove/studio `packages/mcap-support/src/parseChannel.ts` and `parseJsonSchema.ts`, and
`packages/message-path/src/grammar.ne` (Lichtblick's files of the same names are the same rules; they differ
only in the datatype an "integer" becomes: uint32 in Foxglove, float64 in Lichtblick):

- a channel with message encoding `json` needs schema encoding `jsonschema`; a non-empty schema must
  JSON.parse to an object, which goes to `parseJsonSchema(schema, schema.name)`;
- `parseJsonSchema` requires `"type": "object"` at each object level and walks `properties`; for each
  property, a `oneOf` whose alternatives all have a numeric `const` is an enum, any other `oneOf` throws;
  otherwise `type` must be exactly one of the strings "boolean", "string", "number", "integer",
  "object" or "array" (a switch with `===`: a list such as ["number", "null"], "null" or no type at all
  throws "Unsupported type"); a string may only have no `contentEncoding` or "base64"; an array's
  `items.type` must be "boolean", "string" (without contentEncoding), "number", "integer" or "object"
  (an array of arrays throws); nested objects recurse;
- the documents are only JSON.parse'd and then base64 fields decoded: nothing validates a document
  against its schema, so a `null` where the schema says "number" loads (the Plot panel skips it).

Where Foxglove's code would fail with a TypeError on a malformed schema (no `properties`, an array
without `items`), these rules reject too.
"""
from __future__ import annotations

import json
import math
import re

import jsonschema


class Unsupported(ValueError):
    """A schema Foxglove's parser throws on."""


NUMERIC = ("float64", "uint32")


def parse_channel(message_encoding: str, schema_encoding: str, schema_name: str, schema_data: bytes) -> dict:
    """Foxglove's parseChannel for a JSON channel: the datatypes {type name: [field, ...]}."""
    if message_encoding != "json":
        raise Unsupported(f"message encoding {message_encoding!r}: these rules cover json channels only")
    if schema_encoding != "jsonschema":
        raise Unsupported(f"Message encoding json with schema encoding {schema_encoding!r} is not supported "
                          "(expected jsonschema)")
    if not schema_data:
        return {}
    schema = json.loads(schema_data)
    if not isinstance(schema, dict):
        raise Unsupported(f"Invalid schema, expected JSON object, got {type(schema).__name__}")
    return parse_json_schema(schema, schema_name)


def parse_json_schema(root: dict, root_type_name: str) -> dict[str, list[dict]]:
    """Foxglove's parseJsonSchema: {type name: [{"name", "type", "isArray", "isComplex"}, ...]};
    Unsupported where it throws."""
    datatypes: dict[str, list[dict]] = {}

    def add(schema, type_name: str, key_path: list[str]) -> None:
        if not isinstance(schema, dict) or schema.get("type") != "object":
            got = schema.get("type") if isinstance(schema, dict) else schema
            raise Unsupported(f'Expected "type": "object" for schema {type_name}, got {json.dumps(got)}')
        properties = schema.get("properties")
        if not isinstance(properties, dict):
            raise Unsupported(f"{type_name}: no properties object")
        fields = []
        for name, field in properties.items():
            where = ".".join(key_path + [name])
            if not isinstance(field, dict):
                raise Unsupported(f"Unsupported type for {where}: the schema is {json.dumps(field)}")
            if isinstance(field.get("oneOf"), list):
                alternatives = field["oneOf"]
                if all(isinstance(a, dict) and _is_number(a.get("const")) for a in alternatives):
                    fields += [{"name": a.get("title"), "type": "uint32", "isConstant": True} for a in alternatives]
                    fields.append({"name": name, "type": "uint32"})
                    continue
                raise Unsupported(f"Unsupported type for {where}: oneOf alternatives must have number values")
            kind = field.get("type")
            if kind == "boolean":
                fields.append({"name": name, "type": "bool"})
            elif kind == "string":
                if "contentEncoding" not in field:
                    fields.append({"name": name, "type": "string"})
                elif field["contentEncoding"] == "base64":
                    fields.append({"name": name, "type": "uint8", "isArray": True})
                else:
                    raise Unsupported(f"Unsupported contentEncoding {json.dumps(field['contentEncoding'])} in {where}")
            elif kind == "number":
                fields.append({"name": name, "type": "float64"})
            elif kind == "integer":
                fields.append({"name": name, "type": "uint32"})
            elif kind == "object":
                nested = f"{type_name}.{name}"
                add(field, nested, key_path + [name])
                fields.append({"name": name, "type": nested, "isComplex": True})
            elif kind == "array":
                items = field.get("items")
                if not isinstance(items, dict):
                    raise Unsupported(f"{where}: an array without an items schema")
                item_kind = items.get("type")
                if item_kind == "boolean":
                    fields.append({"name": name, "type": "bool", "isArray": True})
                elif item_kind == "string":
                    if items.get("contentEncoding") is not None:
                        raise Unsupported(f"Unsupported contentEncoding {json.dumps(items['contentEncoding'])} "
                                          f"for array item {where}")
                    fields.append({"name": name, "type": "string", "isArray": True})
                elif item_kind == "number":
                    fields.append({"name": name, "type": "float64", "isArray": True})
                elif item_kind == "integer":
                    fields.append({"name": name, "type": "uint32", "isArray": True})
                elif item_kind == "object":
                    nested = f"{type_name}.{name}"
                    add(items, nested, key_path + [name])
                    fields.append({"name": name, "type": nested, "isComplex": True, "isArray": True})
                else:
                    raise Unsupported(f"Unsupported type {json.dumps(item_kind)} for array item {where}")
            else:
                raise Unsupported(f"Unsupported type {json.dumps(kind)} for {where}")
        datatypes[type_name] = fields

    add(root, root_type_name, [])
    return datatypes


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


# The recording's one addition to JSON Schema (docs/recording.md): a float that is NaN or infinite is
# written null where its schema says "number". Everything else is validated as Draft 2020-12 says.
_NUMBER_OR_NON_FINITE = jsonschema.Draft202012Validator.TYPE_CHECKER.redefine(
    "number", lambda checker, value: value is None or _is_number(value))
RecordingValidator = jsonschema.validators.extend(jsonschema.Draft202012Validator, type_checker=_NUMBER_OR_NON_FINITE)


# Message paths (grammar.ne), the part a layout of plain plots uses: a topic, then `.name`, `[index]` and
# `{field==value}` filters; no slices, variables or `.@` modifiers (their names differ between Foxglove and
# Lichtblick).
_TOPIC = re.compile(r"(?:/[A-Za-z0-9_-]+)+")
_PART = re.compile(r"\.(?P<name>[A-Za-z0-9_-]+)|\[(?P<index>-?[0-9]+)\]"
                   r"|\{(?P<filter>[A-Za-z0-9_-]+(?:\.[A-Za-z0-9_-]+)*)==(?P<value>-?[0-9]+|\"[^\"]*\"|'[^']*'|true|false)\}")


def parse_message_path(text: str) -> tuple[str, list[tuple]]:
    """(topic, [("name", n) | ("index", i) | ("filter", [path...], value), ...]); ValueError if the text is
    not such a path."""
    topic = _TOPIC.match(text)
    if topic is None:
        raise ValueError(f"{text!r}: no topic name")
    parts, at = [], topic.end()
    while at < len(text):
        match = _PART.match(text, at)
        if match is None:
            raise ValueError(f"{text!r}: cannot read {text[at:]!r}")
        if match["name"] is not None:
            parts.append(("name", match["name"]))
        elif match["index"] is not None:
            parts.append(("index", int(match["index"])))
        else:
            raw = match["value"]
            value = (raw[1:-1] if raw[0] in "\"'" else raw == "true" if raw in ("true", "false") else int(raw))
            parts.append(("filter", match["filter"].split("."), value))
        at = match.end()
    return topic.group(), parts


def path_values(parts: list[tuple], message) -> list:
    """The values a message path gives on one decoded message ([] where a filter does not match or a
    field is missing); filters compare with JavaScript's loose `==` as Foxglove does (a number and an
    integer literal alike)."""
    values = [message]
    for part in parts:
        kept = []
        for value in values:
            if part[0] == "name":
                if isinstance(value, dict) and part[1] in value:
                    kept.append(value[part[1]])
            elif part[0] == "index":
                if isinstance(value, list) and -len(value) <= part[1] < len(value):
                    kept.append(value[part[1]])
            else:
                probe = value
                for name in part[1]:
                    probe = probe.get(name) if isinstance(probe, dict) else None
                if probe is not None and probe == part[2]:
                    kept.append(value)
        values = kept
    return values


def path_datatype(datatypes: dict[str, list[dict]], root: str, parts: list[tuple]) -> str:
    """The datatype a message path ends on, walked through the parsed schema as Foxglove's path input
    checks it; ValueError naming the part that does not exist."""
    fields = {f["name"]: f for f in datatypes[root] if not f.get("isConstant")}
    current = None
    for part in parts:
        if part[0] == "name":
            if fields is None or part[1] not in fields:
                raise ValueError(f"no field {part[1]!r} in {root}")
            current = fields[part[1]]
            fields = ({f["name"]: f for f in datatypes[current["type"]]} if current.get("isComplex")
                      and not current.get("isArray") else None)
        elif part[0] == "index":
            if current is None or not current.get("isArray"):
                raise ValueError(f"[{part[1]}] on {current and current['name']!r}, which is not an array")
            current = {**current, "isArray": False}
            fields = {f["name"]: f for f in datatypes[current["type"]]} if current.get("isComplex") else None
        else:
            if fields is None or part[1][0] not in fields:
                raise ValueError(f"filter on {part[1]!r}, not a field here")
    if current is None:
        raise ValueError("the path names no field")
    return current["type"] + ("[]" if current.get("isArray") else "")


def is_plottable(value) -> bool:
    """A value the Plot panel draws as a point."""
    return _is_number(value) and math.isfinite(value)
