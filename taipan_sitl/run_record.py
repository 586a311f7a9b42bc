"""The simulator's run record: what its log's metadata says about the run, written and read back here.

`taipan-sitl` writes it at start (`to_metadata`); replay and the trajectory reader read it back
(`from_metadata`) from the strings a recording holds. The recorder stores a string value as it is and
any other value as JSON, so a field that is a string here is read as it is and every other is JSON.
The vehicle is recorded whole (its parameters), so a replay does not depend on today's vehicle file;
a vehicle shipped with the simulator is recorded by name, not by where this install put its file.
The world (`taipan.world`: environment, the sensor suite's full resolved configuration, the seed's use,
the DVL, the delay, the hydrodynamic scale) is recorded whole too, so a replay rebuilds the same plant,
the same sensor noise and the same latency. A log without that section was written before worlds
existed, in what is now the ideal world, and reads as such (its record is rewritten without it).
A log whose record lacks a field or holds a value of the wrong kind is refused with a ValueError
naming the field; nothing is guessed.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from taipan_sitl.dynamics.environment import Environment
from taipan_sitl.sensing.faults import FaultError, parse_schedule
from taipan_sitl.sensing.sensor_files import OPTIONAL as OPTIONAL_SENSORS, SCHEMA as SENSOR_SCHEMA
from taipan_sitl.sensing.sensors import SensorConfig, SensorError, load_sensors, parse_sensors
from taipan_sitl.files.vehicle import GEOMETRY, OPTIONAL, SCHEMA, VEHICLE_DIR, Vehicle
from taipan_sitl.files.world import environment_mapping
from taipan_link.reading.metadata import RUN_MODES as MODES, finite_number, json_value, run_section

PROCESS = "taipan-sitl"
RUN, VEHICLE, WORLD = "taipan.run", "taipan.vehicle", "taipan.world"
SEED_NOTE = "no random inputs: the simulation is deterministic"   # logs from before worlds
SEED_USE = "every random draw (the sensors' noise and biases) comes from this seed"


@dataclass(frozen=True)
class WorldRecord:
    """The world as the simulator resolved it (world file plus command-line overrides)."""
    name: str
    environment: Environment
    sensors: SensorConfig
    dvl: bool
    delay_ms: float
    delay_frames: int
    hydro_scale: float
    faults: tuple = ()      # the fault schedule, canonical texts (taipan_sitl.sensing.faults.Entry.text)

    def to_metadata(self) -> dict:
        c = self.sensors
        # Written only when there is one, so a run without faults records what it did before them.
        faults = {"faults": list(self.faults)} if self.faults else {}
        return {"name": self.name, "environment": environment_mapping(self.environment),
                "sensors": c.name, "sensors_sha256": c.sha256,
                "sensors_config": {"description": c.description, "params": {
                    sec: {k: _json_safe(v) for k, v in table.items()} for sec, table in c.params.items()}},
                "dvl": self.dvl, "delay_ms": self.delay_ms, "delay_frames": self.delay_frames,
                "hydro_scale": self.hydro_scale, **faults}

    @classmethod
    def from_metadata(cls, section: Mapping[str, str]) -> "WorldRecord":
        try:
            environment = Environment.from_mapping(_json(section, "environment", dict, WORLD))
        except ValueError as exc:
            raise ValueError(f"{WORLD} 'environment': {exc}") from None
        config = _json(section, "sensors_config", dict, WORLD)
        params = config.get("params")
        if not isinstance(params, dict):
            raise ValueError(f"{WORLD} 'sensors_config' has no parameter table")
        name = section.get("sensors", "")
        document = {"name": name or "?", "description": config.get("description") or "restored from a log"}
        for sec, table in params.items():
            if (sec not in SENSOR_SCHEMA and sec not in OPTIONAL_SENSORS) or not isinstance(table, dict):
                raise ValueError(f"{WORLD} 'sensors_config': unknown sensor section {sec!r}")
            document[sec] = {k: {"value": _from_json_safe(v), "unit": "-", "source": "the log"}
                             for k, v in table.items()}
        try:
            sensors = parse_sensors(document, Path(name or "<log>"))
        except SensorError as exc:
            raise ValueError(f"{WORLD} 'sensors_config': {exc}") from None
        sensors = dataclasses.replace(sensors, sha256=section.get("sensors_sha256", ""))
        frames = _json(section, "delay_frames", int, WORLD)
        if frames < 0:
            raise ValueError(f"{WORLD} 'delay_frames': {frames} is negative")
        scale = _number(section, "hydro_scale", WORLD)
        faults = tuple(_json(section, "faults", list, WORLD)) if "faults" in section else ()
        try:
            parse_schedule(faults)
        except FaultError as exc:
            raise ValueError(f"{WORLD} 'faults': {exc}") from None
        return cls(name=section.get("name", "?"), environment=environment, sensors=sensors,
                   dvl=_json(section, "dvl", bool, WORLD), delay_ms=_number(section, "delay_ms", WORLD),
                   delay_frames=frames, hydro_scale=scale, faults=faults)


# Strict JSON has no infinity, and a sensor limit may be one (switched off): written as a string.
_INFINITIES = {"inf": math.inf, "-inf": -math.inf}


def _json_safe(value):
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value


def _from_json_safe(value):
    return _INFINITIES.get(value, value) if isinstance(value, str) else value


def ideal_world() -> WorldRecord:
    """The world of a log from before worlds: still water, perfect sensors, no DVL, no delay."""
    return WorldRecord(name="ideal", environment=Environment(), sensors=load_sensors("perfect"), dvl=False,
                       delay_ms=0.0, delay_frames=0, hydro_scale=1.0)


@dataclass(frozen=True)
class SitlRunRecord:
    rate_hz: float
    lockstep: bool
    paper: bool                    # ideal fins
    duration_s: float | None       # None: runs until stopped
    timeout_s: float
    initial_depth: float
    vehicle: Vehicle                  # as simulated (after any hydrodynamic scale)
    world: WorldRecord | None = None  # None: a log from before worlds (the ideal world, not written)
    seed: int = 0
    speedup: float = 1.0              # real time: simulated seconds per wall second (written when not 1)
    home: tuple | None = None         # (lat, lon, heading in degrees) given by --home; None: the default

    @property
    def resolved_world(self) -> WorldRecord:
        return ideal_world() if self.world is None else self.world

    @property
    def mode(self) -> str:
        return MODES[0] if self.lockstep else MODES[1]

    def to_metadata(self) -> dict[str, dict]:
        v = self.vehicle
        metadata: dict[str, dict] = {
            RUN: {"process": PROCESS, "rate_hz": self.rate_hz, "mode": self.mode, "paper": self.paper,
                  "duration_s": self.duration_s, "timeout_s": self.timeout_s,
                  "initial_depth": self.initial_depth, "seed": self.seed,
                  "seed_note": SEED_NOTE if self.world is None else SEED_USE,
                  **({} if self.speedup == 1.0 else {"speedup": self.speedup}),
                  **({} if self.home is None else {"home": list(self.home)})},
            VEHICLE: {"name": v.name, "path": recorded_path(v.path), "sha256": v.sha256, "params": v.params},
        }
        if self.world is not None:
            # The hull's geometry (the free surface needs it) joined the record with the world: a record
            # from before worlds has neither and is rewritten as it was.
            metadata[VEHICLE]["geometry"] = v.geometry
            metadata[WORLD] = self.world.to_metadata()
        return metadata

    @classmethod
    def from_metadata(cls, metadata: Mapping[str, Mapping[str, str]]) -> "SitlRunRecord":
        run, lockstep = run_section(metadata, RUN, PROCESS, "a simulator")
        duration = _json(run, "duration_s", (int, float, type(None)))
        world = None if WORLD not in metadata else WorldRecord.from_metadata(metadata[WORLD])
        seed = _json(run, "seed", int) if world is not None else 0
        return cls(rate_hz=_number(run, "rate_hz"), lockstep=lockstep, paper=_json(run, "paper", bool),
                   duration_s=None if duration is None else _number(run, "duration_s"),
                   timeout_s=_number(run, "timeout_s"), initial_depth=_number(run, "initial_depth"),
                   vehicle=recorded_vehicle(metadata), world=world, seed=seed,
                   speedup=_number(run, "speedup") if "speedup" in run else 1.0,
                   home=tuple(_json(run, "home", list)) if "home" in run else None)


def recorded_path(path: Path) -> str:
    """A shipped vehicle by its name (what `--vehicle` takes), any other file as it was given."""
    return path.stem if path.suffix == ".toml" and path.parent.resolve() == VEHICLE_DIR.resolve() else str(path)


def recorded_vehicle(metadata: Mapping[str, Mapping[str, str]]) -> Vehicle:
    """The recorded vehicle, rebuilt from the parameters in the log (so a later edit of the vehicle file
    does not change it); its parameters must be exactly this simulator's schema, with any of its optional
    keys."""
    section = metadata.get(VEHICLE)
    if section is None:
        raise ValueError(f"no {VEHICLE!r} metadata: the simulated vehicle was not recorded")
    params = _json(section, "params", dict, VEHICLE)
    expected = {key for keys in SCHEMA.values() for key in keys}
    allowed = expected | {key for keys in OPTIONAL.values() for key in keys}
    if not expected <= set(params) <= allowed:
        raise ValueError("the recorded vehicle parameters do not match this simulator's vehicle schema: "
                         f"missing {sorted(expected - set(params))}, unknown {sorted(set(params) - allowed)}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
               for v in params.values()):
        raise ValueError("the recorded vehicle parameters are not all finite numbers")
    geometry = _json(section, "geometry", dict, VEHICLE) if "geometry" in section else {}
    if not (set(geometry) <= set(GEOMETRY) and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and 0.0 < v < math.inf
            for v in geometry.values())):
        raise ValueError(f"the recorded vehicle geometry is not positive lengths of {', '.join(GEOMETRY)}")
    name = section.get("name", "?")
    return Vehicle(name=name, description="restored from a log", path=Path(section.get("path", name)),
                   params={k: float(v) for k, v in params.items()}, units={}, sources={},
                   sha256=section.get("sha256", ""), geometry={k: float(v) for k, v in geometry.items()})


def _json(section: Mapping[str, str], key: str, kind, where: str = RUN):
    return json_value(section, key, kind, where)


def _number(section: Mapping[str, str], key: str, where: str = RUN) -> float:
    return finite_number(section, key, where)
