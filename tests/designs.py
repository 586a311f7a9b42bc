"""Each vehicle's design once a test process: `taipan.design.gains.design_laws` takes ~2 s a vehicle, and a
dozen tests in three modules read the same three vehicles' designs."""
from __future__ import annotations

import copy

from autopilot.laws.depth_hold import PARAMS as HOLD_PARAMS
from taipan.design import gains
from taipan_sitl.files.vehicle import Vehicle, load_vehicle


# The heading hold's defaults (HDG_KP, HDG_KD): taipan2003's gains, which every vehicle flew before its own.
DEFAULT_HEADING = {p.name: p.default for p in HOLD_PARAMS if p.name.startswith("HDG_")}


def design_of(vehicle: Vehicle | str) -> dict:
    """gains.design_laws(vehicle), computed once a process (`gains.designed`, keyed by the file's content);
    a copy, which the caller may change."""
    if isinstance(vehicle, str):
        vehicle = load_vehicle(vehicle)
    return copy.deepcopy(gains.designed(vehicle))
