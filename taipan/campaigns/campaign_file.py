"""Campaign files: a Monte Carlo study as TOML data, validated whole before any run, and its draws.

A campaign names the vehicle, the controllers (each with parameter overrides), the scenario (setpoint
profile, duration, control rate, fin mode), the nominal world, the sensors, and the distribution of every
uncertain input (docs/campaigns.md has the format and an example of each key). The first problem raises
`CampaignError` naming the key as ``section.key`` and the reason; nothing is run from a half-read file.

Each run's draw depends on (seed, run index) alone (`numpy.random.SeedSequence([seed, index])`), never on
how the runs are split into chunks or spread over workers. The uncertain inputs are drawn through a
Gaussian copula: one standard normal per input, correlated by the Cholesky factor of the file's
correlation matrix, then mapped to the input's distribution (normal: sigma z, clipped at 3 sigma so that a
draw stays physical; uniform on +-a: a (2 Phi(z) - 1); choice: the value at floor(Phi(z) len)).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import NoReturn

import numpy as np

import taipan
from autopilot.laws.batch_laws import BATCHED
from autopilot.laws.controllers import make_controller
from taipan.launch.laws import load_law_beside
from taipan_sitl.dynamics.environment import Environment
from taipan_sitl.files.toml_files import check_layout, read_toml
from taipan_sitl.files.vehicle import HYDRO_KEYS, SCHEMA, Vehicle, VehicleError, load_vehicle

CAMPAIGN_DIR = Path(taipan.__file__).resolve().parent.parent / "campaigns"   # the repository's
MODES = ("saturated", "paper")
NORMAL_CLIP = 3.0          # normal draws are clipped at 3 sigma (0.27 % of draws move)
NOISE_CHANNELS = ("w", "q", "theta", "z")   # the paper's x, as the `noise` scenario of taipan.comparison.scenarios
SIGN = {key: sign for keys in SCHEMA.values() for key, sign in keys.items()}

# Every uncertain input: group -> {key: (what it perturbs, whether a relative spread means anything)}.
# Hydrodynamic derivatives scale their nominal value (relative) or add to it (absolute); the world's
# inputs have a nominal of 0 and take absolute spreads only. Mwdot follows Zqdot (symmetric added mass).
HYDRO_INPUTS = tuple(k for k in HYDRO_KEYS if k != "Mwdot")
GROUPS: dict[str, tuple[str, ...]] = {
    "hydro": HYDRO_INPUTS,
    "trim": ("buoyancy", "zg"),            # buoyancy: fraction of the weight, > 0 light; zg: CG below CB, m
    "current": ("north", "east", "down"),  # m/s, NED, added to the world's current
    "force": ("x", "y", "z"),              # N, body axes, constant
    "moment": ("x", "y", "z"),             # N m, body axes, constant (y > 0 nose up)
    "initial": ("depth", "pitch", "w", "q"),   # m, rad, m/s, rad/s added to the trim start
    "sensors": ("delay_periods",),         # whole control periods between observation and command
}
SPREAD_KEYS = ("distribution", "relative", "absolute", "choice")


class CampaignError(ValueError):
    """A campaign file is missing, malformed or impossible; the message names the key and the reason."""


@dataclass(frozen=True)
class Input:
    name: str                 # "group.key"
    distribution: str         # "uniform", "normal", "choice"
    spread: float = 0.0       # half-width (uniform) or sigma (normal)
    relative: bool = False
    choices: tuple[int, ...] = ()


@dataclass(frozen=True)
class Campaign:
    name: str
    description: str
    path: Path
    vehicle: Vehicle
    controllers: dict[str, dict[str, float]]
    mode: str
    rate_hz: float
    duration_s: float
    depth_start: float
    setpoints: tuple[tuple[float, float], ...]   # (from time s, depth m), the first at t = 0
    environment: Environment
    noise_std: tuple[float, ...] | None   # one per NOISE_CHANNELS
    delay_periods: int
    inputs: tuple[Input, ...]
    correlation: np.ndarray = field(repr=False)  # (len(inputs),) * 2
    runs: int = 100
    seed: int = 0
    hold: dict[str, float] = field(default_factory=dict)   # depth-hold parameters (reference model) of every law
    laws: tuple[str, ...] = ()   # the sources of the user's laws among `controllers` (autopilot.laws.user_laws)

    @property
    def steps(self) -> int:
        return int(round(self.duration_s * self.rate_hz))

    def setpoint_series(self) -> np.ndarray:
        """The depth setpoint at each control step."""
        t = np.arange(self.steps) / self.rate_hz
        z = np.empty(self.steps)
        for start, depth in self.setpoints:
            z[t >= start] = depth
        return z


@dataclass(frozen=True)
class Draw:
    """One run's draw: the inputs' values (for the sensitivity ranking and the worst runs) and what they
    make of the plant, the start and the sensors."""
    index: int
    values: dict[str, float]
    vehicle: Vehicle
    environment: Environment
    delay_periods: int
    initial: dict[str, float]       # offsets from the trim start: depth, pitch, w, q
    noise: np.ndarray | None        # (steps, 4) measurement noise on (w, q, theta, z), or None


# --- reading -------------------------------------------------------------------------------------------
TOP = {"vehicle": ("name",), "controllers": None, "scenario": ("mode", "rate_hz", "duration_s", "depth_start",
                                                              "setpoints"),
       "runs": ("count", "seed")}
OPTIONAL = ("environment", "sensors", "uncertain", "correlation")


def load_campaign(name_or_path: str | Path, vehicle: str | None = None) -> Campaign:
    """``vehicle``: run the campaign on this vehicle (a name or path) instead of its file's; its
    uncertainties then spread around that vehicle's values."""
    path, data = read_toml(name_or_path, CAMPAIGN_DIR, "campaign", CampaignError)
    if vehicle is not None:
        data = {**data, "vehicle": {**data.get("vehicle", {}), "name": str(Path(vehicle).resolve())
                                    if vehicle.endswith(".toml") else vehicle}}
    return parse_campaign(data, path)


def with_gains(campaign: Campaign, gains: dict[str, float]) -> Campaign:
    """The campaign with these autopilot parameters under each law's own overrides (a .parm file's, or the
    vehicle's design, taipan.design.gains): each law takes its own, the depth hold its reference model's."""
    from autopilot.laws.controllers import CONTROLLERS
    from autopilot.laws.depth_hold import PARAMS as HOLD_PARAMS

    hold_names = {p.name for p in HOLD_PARAMS}
    controllers = {}
    for name, overrides in campaign.controllers.items():
        own = {p.name for p in CONTROLLERS[name].PARAMS}
        controllers[name] = {**{k: float(v) for k, v in gains.items() if k in own}, **overrides}
        try:
            make_controller(name, campaign.rate_hz, **controllers[name])
        except ValueError as exc:
            raise CampaignError(f"{campaign.path}: controllers.{name} with the gains given: {exc}") from None
    hold = {k: float(v) for k, v in gains.items() if k in hold_names}
    return dataclasses.replace(campaign, controllers=controllers, hold={**campaign.hold, **hold})


def parse_campaign(data: dict, path: Path = Path("<memory>")) -> Campaign:
    def fail(key: str, reason: str) -> NoReturn:
        raise CampaignError(f"{path}: '{key}' {reason}")

    check_layout(data, path, {k: v for k, v in TOP.items() if v is not None}, CampaignError, optional=OPTIONAL
                 + ("controllers",))
    # vehicle: a shipped name, or a path relative to the campaign file
    vname = data["vehicle"].get("name")
    if not isinstance(vname, str) or not vname.strip():
        fail("vehicle.name", "must be a vehicle name or a .toml path")
    if vname.endswith(".toml") and not Path(vname).is_absolute():
        vname = str(path.parent / vname)
    try:
        vehicle = load_vehicle(vname)
    except VehicleError as exc:
        fail("vehicle.name", f"names no usable vehicle: {exc}")
    # scenario
    sc = data["scenario"]
    mode = sc.get("mode", "saturated")
    if mode not in MODES:
        fail("scenario.mode", f"must be one of {', '.join(MODES)}, got {mode!r}")
    rate = _number(sc.get("rate_hz", 50.0), "scenario.rate_hz", fail, 10.0, 500.0)
    duration = _number(sc.get("duration_s", 60.0), "scenario.duration_s", fail, 11.0, 3600.0)
    depth_start = _number(sc.get("depth_start", 0.0), "scenario.depth_start", fail, 0.0, 200.0)
    setpoints = _setpoints(sc.get("setpoints", [[0.0, 2.0]]), duration, depth_start, fail)
    # controllers: name -> overrides, each checked by the law itself and by the batched form
    ctrl = data.get("controllers")
    if not isinstance(ctrl, dict) or not ctrl:
        fail("controllers", f"must be a table of at least one controller ({', '.join(BATCHED)}) with its "
             "parameter overrides")
    controllers: dict[str, dict[str, float]] = {}
    sources: list[str] = []
    for key, overrides in ctrl.items():
        cname = key
        if key not in BATCHED:   # your own law: module:Class, file.py:Class (next to this file) or an entry point
            try:
                cname, source = load_law_beside(key, path.parent)
            except ValueError as exc:
                fail(f"controllers.{key}", f"is neither a built-in law ({', '.join(BATCHED)}) nor a law of "
                     f"yours that loads: {exc}")
            sources.append(source)
        if not isinstance(overrides, dict):
            fail(f"controllers.{cname}", "must be a table of parameter overrides, e.g. { SMC_ETA = 2.0 }")
        for k, v in overrides.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                fail(f"controllers.{cname}.{k}", f"must be a number, got {v!r}")
        try:   # the law's own checks (names, ranges, cross-parameter rules); the depth hold keeps its defaults
            make_controller(cname, rate, **overrides)
        except ValueError as exc:
            fail(f"controllers.{cname}", f"refused: {exc}")
        controllers[cname] = {k: float(v) for k, v in overrides.items()}
    laws = tuple(sources)
    # runs
    runs = data["runs"]
    count = _integer(runs.get("count", 100), "runs.count", fail, 1, 10_000_000)
    seed = _integer(runs.get("seed", 0), "runs.seed", fail, 0, 2 ** 63 - 1)
    # nominal world
    env_table = data.get("environment", {})
    if not isinstance(env_table, dict):
        fail("environment", "must be a table of Environment fields")
    try:
        environment = Environment.from_mapping({k: (tuple(v) if isinstance(v, list) else v)
                                                for k, v in env_table.items()})
    except ValueError as exc:
        fail("environment", f"refused: {exc}")
    if environment.surface:
        fail("environment.surface", "must be false: the batched model has no free surface")
    if environment.current_shear_ned != (0.0, 0.0, 0.0):
        fail("environment.current_shear_ned", "must be zero: a campaign's currents are uniform")
    # sensors
    sensors = data.get("sensors", {})
    if not isinstance(sensors, dict) or set(sensors) - {"noise_std", "delay_periods"}:
        fail("sensors", "takes noise_std = { w, q, theta, z } and delay_periods only")
    noise = None
    if "noise_std" in sensors:
        table = sensors["noise_std"]
        if not isinstance(table, dict) or set(table) - set(NOISE_CHANNELS):
            fail("sensors.noise_std", f"must be a table with keys among {', '.join(NOISE_CHANNELS)}")
        noise = tuple(_number(table.get(c, 0.0), f"sensors.noise_std.{c}", fail, 0.0, 10.0)
                      for c in NOISE_CHANNELS)
        noise = noise if any(noise) else None
    delay = _integer(sensors.get("delay_periods", 0), "sensors.delay_periods", fail, 0, 100)
    inputs = _inputs(data.get("uncertain", {}), vehicle, fail)
    correlation = _correlation(data.get("correlation", []), inputs, fail)
    return Campaign(name=data["name"], description=data["description"], path=path, vehicle=vehicle,
                    controllers=controllers, laws=laws, mode=mode, rate_hz=rate, duration_s=duration,
                    depth_start=depth_start, setpoints=setpoints, environment=environment, noise_std=noise,
                    delay_periods=delay, inputs=inputs, correlation=correlation, runs=count, seed=seed)


def _number(value, key, fail, lo, hi) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        fail(key, f"must be a number, got {value!r}")
    if not lo <= value <= hi:
        fail(key, f"must be within [{lo:g}, {hi:g}], got {value!r}")
    return float(value)


def _integer(value, key, fail, lo, hi) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        fail(key, f"must be an integer within [{lo}, {hi}], got {value!r}")
    return value


def _setpoints(value, duration, depth_start, fail) -> tuple:
    """[[t, depth], ...]: the depth setpoint from each time on; the first at t = 0, times increasing."""
    if not isinstance(value, list) or not value:
        fail("scenario.setpoints", "must be a list of [time s, depth m] pairs, the first at time 0")
    out: list[tuple[float, float]] = []
    for i, pair in enumerate(value):
        if not (isinstance(pair, list) and len(pair) == 2):
            fail(f"scenario.setpoints[{i}]", f"must be [time s, depth m], got {pair!r}")
        t = _number(pair[0], f"scenario.setpoints[{i}][0]", fail, 0.0, duration)
        z = _number(pair[1], f"scenario.setpoints[{i}][1]", fail, 0.0, 200.0)
        if (i == 0 and t != 0.0) or (out and t <= out[-1][0]):
            fail(f"scenario.setpoints[{i}][0]", "times must start at 0 and increase")
        out.append((t, z))
    if out[-1][1] == depth_start:
        fail("scenario.setpoints", "the final setpoint must differ from depth_start (the metrics are those of a step)")
    return tuple(out)


def _inputs(table, vehicle: Vehicle, fail) -> tuple[Input, ...]:
    if not isinstance(table, dict):
        fail("uncertain", "must be a table of groups: " + ", ".join(GROUPS))
    inputs = []
    for group, entries in table.items():
        if group not in GROUPS:
            fail(f"uncertain.{group}", f"is not an uncertain group; known: {', '.join(GROUPS)}")
        if not isinstance(entries, dict):
            fail(f"uncertain.{group}", "must be a table of inputs")
        keys = dict(entries)
        each = keys.pop("each", None) if group == "hydro" else None
        for key in keys:
            if key not in GROUPS[group]:
                why = " (it follows hydro.Zqdot: symmetric added mass)" if key == "Mwdot" else ""
                fail(f"uncertain.{group}.{key}", f"is not an input of {group}{why}; known: "
                     + ", ".join(GROUPS[group] + (("each",) if group == "hydro" else ())))
        for key in GROUPS[group]:
            spec = keys.get(key, each)
            if spec is not None:
                where = f"uncertain.{group}.{key if key in keys else 'each'}"
                inputs.append(_input(f"{group}.{key}", spec, where, vehicle, fail))
    return tuple(inputs)


def _input(name, spec, where, vehicle, fail) -> Input:
    if not isinstance(spec, dict) or set(spec) - set(SPREAD_KEYS):
        fail(where, "must be a table { distribution = \"uniform\" | \"normal\", relative = X | absolute = X } "
             "or { choice = [...] }")
    group, key = name.split(".")
    if "choice" in spec:
        if name != "sensors.delay_periods":
            fail(where, "choice is for sensors.delay_periods only")
        choices = spec["choice"]
        if set(spec) != {"choice"} or not isinstance(choices, list) or not choices or not all(
                isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 100 for c in choices):
            fail(where, "choice must be a non-empty list of whole periods in [0, 100], alone")
        return Input(name, "choice", choices=tuple(choices))
    if name == "sensors.delay_periods":
        fail(where, "takes { choice = [periods, ...] } (a delay is a whole number of periods)")
    distribution = spec.get("distribution", "uniform")
    if distribution not in ("uniform", "normal"):
        fail(f"{where}.distribution", f"must be uniform or normal, got {distribution!r}")
    if ("relative" in spec) == ("absolute" in spec):
        fail(where, "needs exactly one of relative (a fraction of the nominal value) or absolute")
    relative = "relative" in spec
    if relative and group != "hydro":
        fail(f"{where}.relative", f"means nothing for {group} (nominal 0): use absolute")
    spread = _number(spec["relative" if relative else "absolute"], f"{where}.{'relative' if relative else 'absolute'}",
                     fail, 0.0, 1e6)
    reach = spread * (NORMAL_CLIP if distribution == "normal" else 1.0)    # the largest draw
    if group == "hydro" or name == "trim.zg":
        param = key if group == "hydro" else "zg"
        nominal = vehicle.params[param]
        for value in ((nominal * (1 - reach), nominal * (1 + reach)) if relative else
                      (nominal - reach, nominal + reach)):
            if (SIGN[param] == "+" and value <= 0.0) or (SIGN[param] == "-" and value > 0.0) or (
                    relative and reach >= 1.0):
                rule = {"+": "positive", "-": "<= 0 (it removes energy)"}.get(SIGN[param], "of the nominal's sign")
                fail(where, f"lets {param} reach {value:.6g} (nominal {nominal:.6g}); it must stay {rule}")
    if name == "trim.buoyancy" and reach >= 0.5:
        fail(where, "lets the buoyancy trim reach +-50 % of the weight: not a trim")
    return Input(name, distribution, spread, relative)


def _correlation(items, inputs, fail) -> np.ndarray:
    """[[correlation]] inputs = ["a", "b"], rho = r: pairs of the Gaussian copula's correlation matrix."""
    names = [i.name for i in inputs]
    c = np.eye(len(names))
    if not isinstance(items, list):
        fail("correlation", "must be an array of tables [[correlation]] inputs = [a, b], rho = r")
    for n, item in enumerate(items):
        where = f"correlation[{n}]"
        if not isinstance(item, dict) or set(item) != {"inputs", "rho"}:
            fail(where, "must have exactly inputs = [\"group.key\", \"group.key\"] and rho")
        pair = item["inputs"]
        if not (isinstance(pair, list) and len(pair) == 2 and all(p in names for p in pair) and pair[0] != pair[1]):
            fail(f"{where}.inputs", f"must name two different uncertain inputs of this file, got {pair!r}")
        rho = _number(item["rho"], f"{where}.rho", fail, -1.0, 1.0)
        a, b = names.index(pair[0]), names.index(pair[1])
        c[a, b] = c[b, a] = rho
    if len(names) and np.linalg.eigvalsh(c).min() <= 1e-9:
        fail("correlation", "the correlation matrix is not positive definite (the pairs contradict each other)")
    return c
