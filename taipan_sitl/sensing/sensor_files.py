"""Sensor files (taipan_sitl/sensors/*.toml, docs/sensors.md): TOML data like vehicle files, every entry
``key = { value = ..., unit = "...", source = "..." }``. Loading is all-or-nothing: the whole document is
validated against SCHEMA before a SensorConfig is built, and the first problem raises `SensorError`
naming ``section.key``."""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from taipan_sitl.sensing.gnss import GNSS_SCHEMA
from taipan_sitl.files.toml_files import PACKAGE_DIR, check_layout, names_in, read_toml, resolve

SENSOR_DIR = PACKAGE_DIR / "sensors"
DEFAULT_SENSORS = "default"

# Entry kinds: "+" > 0, "0+" >= 0, "" any finite, "limit" any but NaN (inf switches a limit off),
# "prob" in [0, 1], "vec3" three finite numbers, "bool" true/false.
SCHEMA: dict[str, dict[str, str]] = {
    "environment": {
        "water_density": "+", "gravity": "+", "atmosphere_pa": "+", "mag_ned_gauss": "vec3",
        "water_temperature_c": "", "seabed_depth": "limit",
    },
    "pressure": {
        "rate_hz": "+", "port_lever_arm": "vec3", "noise_std": "0+", "bias": "", "bias_sigma": "0+",
        "quantum": "0+",
    },
    "gyro": {
        "rate_hz": "+", "noise_density": "0+", "bias": "vec3", "bias_sigma": "0+", "bias_random_walk": "0+",
    },
    "accel": {
        "rate_hz": "+", "noise_density": "0+", "bias": "vec3", "bias_sigma": "0+",
    },
    "mag": {
        "rate_hz": "+", "noise_std": "0+",
    },
    "temperature": {
        "enabled": "bool", "rate_hz": "+", "noise_std": "0+",
    },
    "dvl": {
        "rate_hz": "+", "noise_abs": "0+", "noise_prop": "0+", "min_altitude": "limit",
        "max_altitude": "limit", "min_depth": "limit", "dropout_probability": "prob",
    },
}
# [water_track] is optional: the DVL's velocity relative to the water around the vehicle, pinged with the
# bottom track (its rate, its minimum depth); a suite without it has a bottom-tracking DVL only.
WATER_TRACK_SCHEMA = {"noise_abs": "0+", "noise_prop": "0+", "dropout_probability": "prob"}
OPTIONAL = {"gnss": GNSS_SCHEMA, "water_track": WATER_TRACK_SCHEMA}


class SensorError(ValueError):
    """A sensor file is missing, malformed or impossible; the message names the key."""


@dataclass(frozen=True)
class SensorConfig:
    name: str
    description: str
    path: Path
    params: dict[str, dict]           # section -> key -> value (float, bool or 3-tuple of floats)
    units: dict[str, str] = field(repr=False)     # "section.key" -> unit
    sources: dict[str, str] = field(repr=False)   # "section.key" -> source
    sha256: str = ""                  # of the canonical (sorted JSON) content, for log metadata

    def __getitem__(self, section: str) -> dict:
        return self.params[section]


def list_sensor_files() -> list[str]:
    return names_in(SENSOR_DIR)


def sensors_path(name_or_path: str | Path) -> Path:
    return resolve(name_or_path, SENSOR_DIR)


def load_sensors(name_or_path: str | Path = DEFAULT_SENSORS) -> SensorConfig:
    path, data = read_toml(name_or_path, SENSOR_DIR, "sensor", SensorError)
    return parse_sensors(data, path)


def parse_sensors(data: dict, path: Path = Path("<memory>")) -> SensorConfig:
    """Validate a parsed sensor document completely, then build the SensorConfig."""
    check_layout(data, path, SCHEMA, SensorError, optional=tuple(OPTIONAL))
    # [gnss] and [water_track] are optional: a suite without one has no receiver, or a DVL without a water
    # track (and files written before them load as they were).
    sections = dict(SCHEMA)
    for name, schema in OPTIONAL.items():
        if name in data:
            check_layout({"name": "-", "description": "-", name: data[name]}, path, {name: schema}, SensorError)
            sections[name] = schema
    params: dict[str, dict] = {}
    units, sources = {}, {}
    for section, keys in sections.items():
        table = data[section]
        params[section] = {}
        for key, kind in keys.items():
            value, unit, source = _parse_entry(table, section, key, kind, path)
            params[section][key] = value
            units[f"{section}.{key}"], sources[f"{section}.{key}"] = unit, source
    dvl = params["dvl"]
    if not dvl["min_altitude"] < dvl["max_altitude"]:
        raise SensorError(f"{path}: 'dvl.max_altitude' must exceed dvl.min_altitude "
                          f"({dvl['max_altitude']} <= {dvl['min_altitude']})")
    canonical = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return SensorConfig(name=data["name"], description=data["description"], path=path, params=params,
                        units=units, sources=sources, sha256=hashlib.sha256(canonical.encode()).hexdigest())


def _number(value, where: str, allow_inf: bool = False) -> float:
    # bool is an int subclass in Python; a true/false here is a typo, not a number.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SensorError(f"{where}: value must be a number, got {type(value).__name__}")
    value = float(value)
    if math.isnan(value) or (math.isinf(value) and not allow_inf):
        raise SensorError(f"{where}: value must be finite, got {value}")
    return value


def _parse_entry(table: dict, section: str, key: str, kind: str, path: Path):
    where = f"{path}: '{section}.{key}'"
    if key not in table:
        raise SensorError(f"{where} is missing")
    entry = table[key]
    if not isinstance(entry, dict) or set(entry) - {"value", "unit", "source"}:
        raise SensorError(f"{where} must be a table {{ value = ..., unit = \"...\", source = \"...\" }}")
    if "value" not in entry:
        raise SensorError(f"{where}: 'value' is missing")
    raw = entry["value"]
    value: bool | float | tuple[float, ...]
    if kind == "bool":
        if not isinstance(raw, bool):
            raise SensorError(f"{where}: value must be true or false, got {type(raw).__name__}")
        value = raw
    elif kind == "vec3":
        if not isinstance(raw, list) or len(raw) != 3:
            raise SensorError(f"{where}: value must be a list of 3 numbers")
        value = tuple(_number(v, where) for v in raw)
    else:
        value = _number(raw, where, allow_inf=(kind == "limit"))
        if kind == "+" and value <= 0.0:
            raise SensorError(f"{where}: value must be positive, got {value}")
        if kind == "0+" and value < 0.0:
            raise SensorError(f"{where}: value must be >= 0, got {value}")
        if kind == "prob" and not 0.0 <= value <= 1.0:
            raise SensorError(f"{where}: value must be a probability in [0, 1], got {value}")
    for text_key in ("unit", "source"):
        if not isinstance(entry.get(text_key), str) or not entry[text_key].strip():
            raise SensorError(f"{where}: '{text_key}' must be a non-empty string")
    return value, entry["unit"], entry["source"]
