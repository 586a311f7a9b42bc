"""The vehicle in Foxglove's 3D panel, built from a log's decoded messages: its pose as
`foxglove.FrameTransform`s and a `foxglove.SceneUpdate` (hull, stern planes and rudder at their actual
angles, the sea surface and the depth setpoint), JSON-encoded in Foxglove's schemas (field names and
nesting of https://docs.foxglove.dev/docs/visualization/message-schemas). docs/recording.md "Foxglove".

Frames: `world` is Foxglove's (z up); `ned` is the simulator's earth frame (north, east, down), turned
half a turn about north under `world`, so that depth points down on the screen; `body` is the vehicle
(forward, starboard, down) at the truth ODOMETRY's position and attitude. The fins are drawn at the
angles of the SITL's ACTUATOR_OUTPUT_STATUS (after the servo's lag, rate limit, stops and play), the
setpoint at the depth the autopilot's law holds (its DEBUG_FLOAT_ARRAY `depth_law` z_ref, or the
POSITION_TARGET_LOCAL_NED echo a ground station asked for). Plain dicts: no Foxglove package needed.
Imports `taipan_link.law_telemetry`.
"""
from __future__ import annotations

import json
import math
from typing import NamedTuple

from taipan_link.law_telemetry import law_array_values

TRANSFORM_TOPIC = "/vehicle/tf"
SCENE_TOPIC = "/vehicle/scene"
TRANSFORM_SCHEMA, SCENE_SCHEMA = "foxglove.FrameTransform", "foxglove.SceneUpdate"
WORLD, NED, BODY = "world", "ned", "body"
TRUTH_FRAME_ID = 1   # ODOMETRY.frame_id MAV_FRAME_LOCAL_NED: the simulator's truth (the DVL's is BODY_FRD)
SEA_SIZE_M = 40.0    # the surface and setpoint planes, centred under the vehicle
_LEVEL = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


class Hull(NamedTuple):
    """What is drawn; the default is taipan2003's [geometry] (taipan_sitl/vehicles/taipan2003.toml)."""
    length: float = 1.9
    diameter: float = 0.183
    fin_span: float = 0.25   # tip to tip across the hull
    fin_chord: float = 0.08  # not in the vehicle file: for the picture only


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _about(axis: str, angle: float) -> dict:
    s = math.sin(angle / 2)
    return {"x": s if axis == "x" else 0.0, "y": s if axis == "y" else 0.0, "z": s if axis == "z" else 0.0,
            "w": math.cos(angle / 2)}


def _vector(x: float, y: float, z: float) -> dict:
    return {"x": x, "y": y, "z": z}


def _colour(r: float, g: float, b: float, a: float) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


def transforms(odometry: dict, ns: int) -> list[dict]:
    """world -> ned and ned -> body for a truth ODOMETRY document (q is MAVLink's w, x, y, z)."""
    w, x, y, z = (0.0 if v is None else v for v in odometry["q"])
    return [{"timestamp": _stamp(ns), "parent_frame_id": WORLD, "child_frame_id": NED,
             "translation": _vector(0.0, 0.0, 0.0), "rotation": {"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0}},
            {"timestamp": _stamp(ns), "parent_frame_id": NED, "child_frame_id": BODY,
             "translation": _vector(odometry["x"], odometry["y"], odometry["z"]),
             "rotation": {"x": x, "y": y, "z": z, "w": w}}]


def _cube(position: tuple, orientation: dict, size: tuple, colour: dict) -> dict:
    return {"pose": {"position": _vector(*position), "orientation": orientation}, "size": _vector(*size),
            "color": colour}


def _entity(ns: int, frame: str, name: str, locked: bool, cubes=(), cylinders=(), texts=()) -> dict:
    return {"timestamp": _stamp(ns), "frame_id": frame, "id": name, "lifetime": _stamp(0), "frame_locked": locked,
            "metadata": [], "arrows": [], "cubes": list(cubes), "spheres": [], "cylinders": list(cylinders),
            "lines": [], "triangles": [], "texts": list(texts), "models": []}


def scene(hull: Hull, fins: tuple[float, float], north: float, east: float, setpoint: float | None,
          ns: int) -> dict:
    """The vehicle (in `body`, following it) with its stern planes turned by fins[0] about body y
    (> 0: trailing edge down, the dive) and its rudder by fins[1] about body z; the surface and the
    setpoint depth (in `ned`, under the vehicle)."""
    stern, rudder = fins
    reach = (hull.fin_span - hull.diameter) / 2        # a fin's length out of the hull
    at = -hull.length / 2 + hull.fin_chord             # the fins' centre, near the tail
    out = hull.diameter / 2 + reach / 2
    orange, thin = _colour(1.0, 0.55, 0.0, 1.0), 0.006
    fins_drawn = [_cube((at, side * out, 0.0), _about("y", stern), (hull.fin_chord, reach, thin), orange)
                  for side in (-1, 1)]
    fins_drawn += [_cube((at, 0.0, side * out), _about("z", rudder), (hull.fin_chord, thin, reach), orange)
                   for side in (-1, 1)]
    body = {"pose": {"position": _vector(0.0, 0.0, 0.0), "orientation": _about("y", math.pi / 2)},  # axis along x
            "size": _vector(hull.diameter, hull.diameter, hull.length), "bottom_scale": 1.0, "top_scale": 1.0,
            "color": _colour(0.9, 0.9, 0.2, 1.0)}
    entities = [_entity(ns, BODY, "vehicle", True, cubes=fins_drawn, cylinders=[body]),
                _entity(ns, NED, "surface", False, cubes=[
                    _cube((north, east, 0.0), _LEVEL, (SEA_SIZE_M, SEA_SIZE_M, 0.002), _colour(0.1, 0.4, 0.9, 0.3))])]
    if setpoint is not None:
        green = _colour(0.1, 0.9, 0.3, 0.25)
        label = {"pose": {"position": _vector(north, east + 2.0, setpoint), "orientation": _LEVEL}, "billboard": True,
                 "font_size": 14.0, "scale_invariant": True, "color": _colour(0.1, 0.9, 0.3, 1.0),
                 "text": f"setpoint {setpoint:.2f} m"}
        entities.append(_entity(ns, NED, "setpoint", False, texts=[label], cubes=[
            _cube((north, east, setpoint), _LEVEL, (SEA_SIZE_M, SEA_SIZE_M, 0.002), green)]))
    return {"deletions": [], "entities": entities}


def json_schema(example: dict, name: str) -> str:
    """The JSON schema of a message shaped like `example` (every property typed, as Foxglove's parser
    wants: docs/recording.md "Foxglove"); an empty list's items are objects."""
    def of(value) -> dict:
        if isinstance(value, bool):
            return {"type": "boolean"}
        if isinstance(value, int):
            return {"type": "integer"}
        if isinstance(value, float):
            return {"type": "number"}
        if isinstance(value, str):
            return {"type": "string"}
        if isinstance(value, list):
            return {"type": "array", "items": of(value[0]) if value else {"type": "object"}}
        return {"type": "object", "properties": {k: of(v) for k, v in value.items()}}
    return json.dumps({"title": name, **of(example)})


SCHEMAS = {
    TRANSFORM_TOPIC: (TRANSFORM_SCHEMA, json_schema(transforms({"q": [1.0, 0.0, 0.0, 0.0], "x": 0.0, "y": 0.0,
                                                               "z": 0.0}, 0)[0], TRANSFORM_SCHEMA)),
    SCENE_TOPIC: (SCENE_SCHEMA, json_schema(scene(Hull(), (0.0, 0.0), 0.0, 0.0, 0.0, 0), SCENE_SCHEMA)),
}


class SceneState:
    """The latest truth, fins and setpoint of a stream of decoded documents; `update(msg_name, doc, ns)`
    returns the messages for the 3D panel they call for: (topic, document) pairs."""

    def __init__(self, hull: Hull | None = None):
        self.hull = Hull() if hull is None else hull
        self.fins = (0.0, 0.0)
        self.position = (0.0, 0.0)
        self.setpoint: float | None = None

    def update(self, msg_name: str, document: dict, ns: int) -> list[tuple[str, dict]]:
        if msg_name == "ODOMETRY" and document.get("frame_id") == TRUTH_FRAME_ID:
            self.position = (document["x"], document["y"])
            return [(TRANSFORM_TOPIC, t) for t in transforms(document, ns)]
        if msg_name == "ACTUATOR_OUTPUT_STATUS":
            stern, rudder = document["actuator"][:2]
            self.fins = (stern or 0.0, rudder or 0.0)   # null: a non-finite float (docs/recording.md)
            return [(SCENE_TOPIC, scene(self.hull, self.fins, *self.position, self.setpoint, ns))]
        if msg_name == "DEBUG_FLOAT_ARRAY":
            z_ref = law_array_values(document.get("name", ""), document.get("data") or ()).get("z_ref")
            if z_ref is not None:
                self.setpoint = z_ref
        elif msg_name == "POSITION_TARGET_LOCAL_NED" and document.get("z") is not None:
            self.setpoint = document["z"]
        return []
