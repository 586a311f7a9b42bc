"""One campaign member through the real processes (`taipan campaign FILE --only INDEX --via-sitl`).

The member's vehicle and world are written as ordinary vehicle and world files beside the logs, so the
run can be repeated by hand (`taipan-sitl --vehicle V --world W`) and its logs replayed and plotted like
any other. What the processes cannot take from a draw is left out, and said: measurement noise on the
observed state (through the processes noise comes from a sensor suite, not from the campaign's model)
and an initial state off the trim (the SITL starts level at trim). Controller overrides and the nominal
cruise rpm reach the autopilot as MAVLink parameters, float32 on the wire.
"""
from __future__ import annotations

import json
import tomllib
from pathlib import Path

from taipan.campaigns.campaign_file import Campaign, Draw
from autopilot.parameters.param_file import write_parm
from taipan.launch.runs import RunConfig, run_sitl
from taipan.launch.vehicle_setup import vehicle_params
from taipan.comparison.via_sitl import without_final_frame
from taipan.trajectory import Trajectory
from taipan_sitl.files.vehicle import cruise_rpm


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(float(v))


def _toml(name: str, description: str, sections: dict[str, dict[str, dict]]) -> str:
    lines = [f"name = {json.dumps(name)}", f"description = {json.dumps(description)}"]
    for section, entries in sections.items():
        lines += ["", f"[{section}]"]
        lines += [f"{key} = {{ " + ", ".join(f"{k} = {_value(v)}" for k, v in entry.items()) + " }"
                  for key, entry in entries.items()]
    return "\n".join(lines) + "\n"


def vehicle_toml(campaign: Campaign, d: Draw) -> str:
    """The base vehicle file with the draw's values, each changed entry's source saying from what."""
    base = tomllib.loads(Path(campaign.vehicle.path).read_text(encoding="utf-8"))
    sections: dict[str, dict[str, dict]] = {}
    for section, entries in base.items():
        if not isinstance(entries, dict):
            continue
        sections[section] = {}
        for key, entry in entries.items():
            entry = dict(entry)
            new = d.vehicle.params.get(key, entry["value"])
            if new != entry["value"]:
                entry["source"] = (f"campaign {campaign.name} run {d.index}: drawn from {entry['value']!r} "
                                   f"({campaign.path})")
                entry["value"] = new
            sections[section][key] = entry
    return _toml(f"{campaign.vehicle.name}-{campaign.name}-{d.index}",
                 f"{campaign.vehicle.name} as drawn by campaign {campaign.name}, run {d.index}", sections)


def world_toml(campaign: Campaign, d: Draw) -> str:
    """The ideal world (perfect sensors, no DVL) with the draw's environment and delay."""
    why = f"campaign {campaign.name} run {d.index}"
    env = d.environment
    units = {"buoyancy_trim": "-", "current_ned": "m/s", "current_shear_ned": "1/s", "external_force_body": "N",
             "external_moment_body": "N m", "surface": "-"}
    sections: dict[str, dict[str, dict]] = {
        "environment": {k: {"value": getattr(env, k), "unit": u, "source": why} for k, u in units.items()},
        "sensors": {"suite": {"value": "perfect", "unit": "-", "source": f"{why}: the exact state, as the batch"},
                    "dvl": {"value": False, "unit": "-", "source": f"{why}: no DVL"}},
        "latency": {"delay_ms": {"value": d.delay_periods * 1000.0 / campaign.rate_hz, "unit": "ms",
                                 "source": f"{why}: {d.delay_periods} control periods"}},
    }
    return _toml(f"{campaign.name}-{d.index}", f"the world of campaign {campaign.name}, run {d.index}", sections)


def dropped(campaign: Campaign, d: Draw) -> list[str]:
    """What of the draw the processes cannot reproduce (left out of the run)."""
    out = []
    if d.noise is not None:
        out.append("the measurement noise on (w, q, theta, z)")
    if any(d.initial.values()):
        out.append("the initial offsets " + ", ".join(f"{k} {v:+.4g}" for k, v in d.initial.items() if v))
    if len(campaign.setpoints) > 1 or campaign.depth_start != 0.0:
        raise ValueError("--via-sitl runs one step from 0 m (the SITL starts at the surface): this campaign has "
                         "a setpoint profile or another start depth")
    return out


def run_member_via_sitl(campaign: Campaign, d: Draw, controller: str, log_dir: Path) -> tuple[Trajectory, dict]:
    """(the member's record from the processes' logs, {vehicle, world, logs}); the draw's files in log_dir."""
    log_dir.mkdir(parents=True, exist_ok=True)
    vehicle_file = log_dir / f"{campaign.name}-{d.index}-vehicle.toml"
    world_file = log_dir / f"{campaign.name}-{d.index}-world.toml"
    vehicle_file.write_text(vehicle_toml(campaign, d), encoding="utf-8")
    world_file.write_text(world_toml(campaign, d), encoding="utf-8")
    # The law's gains as the batch flies them (the nominal vehicle's: not a design for the drawn one)
    param_file = write_parm(log_dir / f"{campaign.name}-{d.index}-{controller}.parm",
                            {**campaign.hold, **campaign.controllers[controller]},
                            [f"campaign {campaign.name}, run {d.index}, {controller}: the nominal "
                             f"{campaign.vehicle.name}'s gains"])
    params = {}
    nominal_rpm = cruise_rpm(campaign.vehicle.params)
    if vehicle_params(str(vehicle_file))["RPM_CRUISE"] != nominal_rpm:
        params["RPM_CRUISE"] = nominal_rpm    # the autopilot knows the nominal vehicle, as in the batch
    cfg = RunConfig(controller=controller, depth_m=campaign.setpoints[-1][1], duration_s=campaign.duration_s,
                    rate_hz=campaign.rate_hz, vehicle=str(vehicle_file), log_dir=str(log_dir),
                    paper=campaign.mode == "paper", params=params, scenario=campaign.name, echo_stderr=False,
                    world=str(world_file), estimator="truth", param_file=str(param_file))
    result = run_sitl(cfg)
    assert result.trajectory is not None    # run_sitl returned: the run has its trajectory
    return without_final_frame(result.trajectory), {"vehicle": str(vehicle_file), "world": str(world_file),
                                                    "logs": result.logs}
