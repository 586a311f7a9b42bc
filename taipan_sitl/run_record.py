"""The simulator's run record: what its log's metadata says about the run, written and read back here.

`taipan-sitl` writes it at start (`to_metadata`); replay and the trajectory reader read it back
(`from_metadata`) from the strings a recording holds. The recorder stores a string value as it is and
any other value as JSON, so a field that is a string here is read as it is and every other is JSON.
The vehicle is recorded whole (its parameters), so a replay does not depend on today's vehicle file;
a vehicle shipped with the simulator is recorded by name, not by where this install put its file.
A log whose record lacks a field or holds a value of the wrong kind is refused with a ValueError
naming the field; nothing is guessed.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from taipan_sitl.vehicle import SCHEMA, VEHICLE_DIR, Vehicle

PROCESS = "taipan-sitl"
RUN, VEHICLE = "taipan.run", "taipan.vehicle"
MODES = ("lockstep", "realtime")
SEED_NOTE = "no random inputs: the simulation is deterministic"


@dataclass(frozen=True)
class SitlRunRecord:
    rate_hz: float
    lockstep: bool
    paper: bool                    # ideal fins
    duration_s: float | None       # None: runs until stopped
    timeout_s: float
    initial_depth: float
    vehicle: Vehicle

    @property
    def mode(self) -> str:
        return MODES[0] if self.lockstep else MODES[1]

    def to_metadata(self) -> dict[str, dict]:
        v = self.vehicle
        return {
            RUN: {"process": PROCESS, "rate_hz": self.rate_hz, "mode": self.mode, "paper": self.paper,
                  "duration_s": self.duration_s, "timeout_s": self.timeout_s,
                  "initial_depth": self.initial_depth, "seed": 0, "seed_note": SEED_NOTE},
            VEHICLE: {"name": v.name, "path": recorded_path(v.path), "sha256": v.sha256, "params": v.params},
        }

    @classmethod
    def from_metadata(cls, metadata: Mapping[str, Mapping[str, str]]) -> "SitlRunRecord":
        run = metadata.get(RUN)
        if run is None or run.get("process") != PROCESS:
            raise ValueError(f"no {RUN!r} metadata of {PROCESS}: not a simulator log")
        mode = run.get("mode")
        if mode not in MODES:
            raise ValueError(f"unknown run mode {mode!r} (expected lockstep or realtime)")
        duration = _json(run, "duration_s", (int, float, type(None)))
        return cls(rate_hz=_number(run, "rate_hz"), lockstep=mode == MODES[0], paper=_json(run, "paper", bool),
                   duration_s=None if duration is None else _number(run, "duration_s"),
                   timeout_s=_number(run, "timeout_s"), initial_depth=_number(run, "initial_depth"),
                   vehicle=recorded_vehicle(metadata))


def recorded_path(path: Path) -> str:
    """A shipped vehicle by its name (what `--vehicle` takes), any other file as it was given."""
    return path.stem if path.suffix == ".toml" and path.parent.resolve() == VEHICLE_DIR.resolve() else str(path)


def recorded_vehicle(metadata: Mapping[str, Mapping[str, str]]) -> Vehicle:
    """The recorded vehicle, rebuilt from the parameters in the log (so a later edit of the vehicle file
    does not change it); its parameters must be exactly this simulator's schema."""
    section = metadata.get(VEHICLE)
    if section is None:
        raise ValueError(f"no {VEHICLE!r} metadata: the simulated vehicle was not recorded")
    params = _json(section, "params", dict, VEHICLE)
    expected = {key for keys in SCHEMA.values() for key in keys}
    if set(params) != expected:
        raise ValueError("the recorded vehicle parameters do not match this simulator's vehicle schema: "
                         f"missing {sorted(expected - set(params))}, unknown {sorted(set(params) - expected)}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
               for v in params.values()):
        raise ValueError("the recorded vehicle parameters are not all finite numbers")
    name = section.get("name", "?")
    return Vehicle(name=name, description="restored from a log", path=Path(section.get("path", name)),
                   params={k: float(v) for k, v in params.items()}, units={}, sources={},
                   sha256=section.get("sha256", ""))


def _json(section: Mapping[str, str], key: str, kind, where: str = RUN):
    if key not in section:
        raise ValueError(f"{where} has no {key!r}: this log lacks what the run record needs")
    try:
        value = json.loads(section[key])
    except (TypeError, ValueError):
        value = ...   # not JSON: refused below, whatever `kind` is
    if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
        raise ValueError(f"{where} {key!r}: {section[key]!r} is not a {getattr(kind, '__name__', 'number')}")
    return value


def _number(section: Mapping[str, str], key: str, where: str = RUN) -> float:
    value = _json(section, key, (int, float), where)
    if not math.isfinite(value):
        raise ValueError(f"{where} {key!r}: {value!r} is not finite")
    return value
