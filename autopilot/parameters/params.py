"""The autopilot's parameter table: every name a ground station can read and set.

One table, built from three places so each number keeps one home: the autopilot's own parameters (below),
every gain of every depth controller (``autopilot.laws.controllers``, which already names them as MAVLink does
and states their sources), and the depth-hold loops (``autopilot.laws.depth_hold``). A parameter shared by
several controllers (the sliding surface S and nominal gains K) is one entry.

Order is alphabetical and fixed for a run, so a PARAM_VALUE index means the same name throughout.
Values are held as floats; the enums, flags and ids named in INTEGER_PARAMS hold integers and go on the
wire as MAVLink INT32 (``autopilot.protocol.gcs`` encodes them). Names are matched without regard to case
(MAVProxy's and ArduPilot's rule); the table's own spelling, upper case, is the canonical one.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable, Iterable, Mapping

from autopilot.laws import controllers, depth_hold, paper_laws, user_laws
from autopilot import failsafe
from autopilot.estimation import sensor_health
from taipan_link.sim_faults import FAULTS, FLAGS, FaultError, check_value

NAME_MAX = 16  # MAVLink param_id is char[16]

# The parameters whose values are integers by their meaning, the one place that says so: an enum, a flag
# or an id has no value between two of its numbers. All INT32 on the wire: MAVSDK's get_param_int takes
# INT8/16/32 alike and INT32 holds every range here. Every other parameter is a gain, a limit or a time:
# REAL32.
INTEGER_PARAMS = (
    "CTRL_TYPE",      # enum: the depth controller (CONTROLLER_NAMES)
    "FIN_LIMIT",      # flag: fins clipped or paper mode
    "FS_GCS_ENABLE",  # enum: ArduSub's GCS failsafe action
    "FS_SENSOR_ENABLE",  # enum: the sensor failsafe's action (autopilot.estimation.sensor_health)
    "PD_SWAP_G23",    # flag: PD's gain order (autopilot.laws.paper_laws)
    "REF_MODE",       # enum: depth reference model off / on / integral variants (autopilot.laws.depth_hold)
    "SYSID_MYGCS",    # id: a MAVLink system id
    *FLAGS,           # the SIM_* faults' flags and enums (taipan_link.sim_faults)
    "SYSID_MYGCS2",   # id: a MAVLink system id (0: none)
    "SYSID_ENFORCE",  # flag: only the ground stations' ids may command
)

# CTRL_TYPE values. Order is part of the MAVLink interface (docs/mavlink.md): append only.
CONTROLLER_NAMES = ("pd", "smc", "smc_sign", "twisting", "supertwisting",
                    "pid", "smc_i", "twisting_i", "supertwisting_i")


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    check: Callable[[float], bool]
    rule: str          # what check accepts, in words (error messages, --list-params)
    description: str
    source: str        # where the default comes from
    integer: bool = False


def ranged(name, default, lo, hi, description, source) -> ParamSpec:
    """A parameter accepted on the closed interval [lo, hi]."""
    return ParamSpec(name, float(default), lambda v: lo <= v <= hi, f"in [{lo:g}, {hi:g}]",
                     description, source)


OWN_PARAMS = (
    ranged("CTRL_TYPE", CONTROLLER_NAMES.index("smc"), 0, len(CONTROLLER_NAMES) - 1,
           "depth controller: " + ", ".join(f"{i} {n}" for i, n in enumerate(CONTROLLER_NAMES)),
           "paper §III-V; default smc, the paper's reference design (§IV)"),
    ranged("DEPTH_MAX", 20.0, 0.5, 200.0, "deepest depth setpoint accepted (m)",
           "choice: a safety envelope for a very-shallow-water AUV (Vaganay et al. 1998, paper ref. 12), "
           "10x the paper's 2 m scenario"),
    # What the autopilot must be told about its vehicle, as any autopilot is configured for its airframe.
    # Defaults: the default vehicle, taipan_sitl/vehicles/taipan2003.toml (tests/test_autopilot_core.py
    # checks they agree with the file and the model); the launcher sets them for another vehicle.
    ranged("FIN_MAX_DEG", 20.0, 1.0, 60.0, "stern plane and rudder deflection limit (deg): controls = "
           "delta / FIN_MAX", "taipan2003 fins.max_deg (MSS remus100.m +-20 deg, an assumption)"),
    ranged("FIN_LIMIT", 1, 0, 1, "1: clip fin commands to +-FIN_MAX; 0: paper mode, unclipped (needs the "
           "SITL's --paper)", "taipan compare runs every law both saturated and unsaturated (docs/controllers.md)"),
    ranged("RPM_MAX", 1525.0, 1.0, 10000.0, "propeller speed at controls[2] = 1 (rpm)",
           "taipan2003 propeller.rpm_max (MSS remus100.m n_max)"),
    ranged("RPM_CRUISE", 1013.8912216159465, 1.0, 10000.0, "propeller speed giving SPD_CRUISE at trim (rpm), the "
           "speed hold's feed-forward", "taipan2003: TaipanModel.cruise_rpm"),
    ranged("SYSID_MYGCS", 255, 1, 255, "system id of the GCS that may command (arm, modes, setpoints, "
           "parameters, streams); other ids may only read", "ArduPilot's SYSID_MYGCS, default 255 (MAVProxy, "
           "QGroundControl)"),
    ranged("SYSID_MYGCS2", 245, 0, 255, "a second ground station's system id, commanding as SYSID_MYGCS "
           "does (0: none)", "choice: MAVSDK's ground-station default identity, 245, so its examples run "
           "as written (docs/mavlink.md \"Who may command\")"),
    ranged("SYSID_ENFORCE", 1, 0, 1, "1: only SYSID_MYGCS and SYSID_MYGCS2 may command; 0: any system "
           "id may (ArduPilot's default)", "ArduPilot's SYSID_ENFORCE; default 1, not ArduPilot's 0: the GCS "
           "port is open to every process on the machine (docs/mavlink.md \"Who may command\")"),
    ranged("SPD_CRUISE", 1.0, 0.1, 3.0, "cruise speed held by the propeller (m/s)",
           "paper §II.B: u0 = 1 m/s"),
    # Failsafes (autopilot.failsafe, docs/mavlink.md "Failsafes"). The GCS pair has ArduSub's names, values
    # and timeout default (ArduSub Parameters.cpp, failsafe.cpp).
    ranged("FS_GCS_ENABLE", failsafe.GCS_SURFACE, 0, len(failsafe.GCS_ACTION_NAMES) - 1,
           "GCS heartbeat lost: " + ", ".join(f"{i} {n}" for i, n in enumerate(failsafe.GCS_ACTION_NAMES)),
           "ArduSub FS_GCS_ENABLE values; default surface, not ArduSub's disarm (a tethered ROV's choice): an "
           "untethered AUV is found and heard again at the surface"),
    ranged("FS_GCS_TIMEOUT", 5.0, 0.5, 120.0, "GCS heartbeat lost after this long without one (s)",
           "ArduSub FS_GCS_TIMEOUT default 5 s; floor 0.5 s, for a GCS beating faster than 1 Hz (below 1 s a "
           "1 Hz GCS would time out between its own heartbeats)"),
    ranged("FS_SIM_TIMEOUT", 1.0, 0.1, 10.0, "real time: no frame from the SITL for this long (s): fins "
           "neutral, propeller off", "choice: 50 missed frames at 50 Hz, the 1 s after which the link "
           "counted as stopped before (and the pilot-input timeout)"),
    ranged("FS_DEPTH_MARGIN", 0.5, 0.0, 10.0, "the depth failsafe trips this far beyond DEPTH_MAX (m), so a "
           "setpoint at DEPTH_MAX may overshoot", "choice: a quarter of the paper's 2 m step, 250 times the "
           "largest overshoot of its laws (2 mm, logs/golden)"),
    ranged("FS_SENSOR_ENABLE", sensor_health.FS_NEUTRAL, 0, len(sensor_health.FS_ACTION_NAMES) - 1,
           "a depth sensor (pressure, gyro, accelerometer) unhealthy in a depth mode: " + ", ".join(
               f"{i} {n}" for i, n in enumerate(sensor_health.FS_ACTION_NAMES)),
           "ArduSub's sensor failsafe (failsafe_sensors_check: no depth sensor in a depth mode -> MANUAL); "
           "an AUV trimmed light rises with the fins neutral and the propeller off (docs/faults.md)"),
    ranged("PITCH_MAX_DEG", 45.0, 5.0, 90.0, "beyond this pitch (deg) the stern planes may not steepen it",
           "choice: half-way to vertical, four times the steepest pitch of the paper's 2 m dives "
           "(11 deg, logs/golden)"),
)


# Every gain without a finite range of its own gets |value| <= GAIN_MAX. Why 1000: the states are in SI
# (m, rad, m/s, rad/s), so a gain of 1000 already turns 1 mm or 1 mrad of error into 1 rad of fin, past the
# widest fin limit FIN_MAX_DEG allows (60 deg = 1.05 rad); a larger gain can only saturate the fins and
# amplify sensor noise. Every default is below 15, so the bound leaves the designs two orders of headroom.
GAIN_MAX = 1000.0


def _bounded(name: str, default: float, check, rule: str) -> tuple[Callable[[float], bool], str]:
    """(check, rule), with |v| <= GAIN_MAX added when `check` accepts values beyond it (an open range)."""
    if not (check(10 * GAIN_MAX) or check(-10 * GAIN_MAX)):
        return check, rule
    return (lambda v: check(v) and -GAIN_MAX <= v <= GAIN_MAX), f"{rule}, |v| <= {GAIN_MAX:g}"


def _controller_specs() -> list[ParamSpec]:
    """One entry per controller parameter not already an autopilot parameter (FIN_MAX_DEG, which the
    integral variants' anti-windup takes from the same table entry as the output scaling)."""
    own = {s.name: s for s in OWN_PARAMS}
    users: dict[str, list[str]] = {}
    first: dict[str, controllers.Param] = {}
    for cls in controllers.CONTROLLERS.values():
        for p in cls.PARAMS:
            if p.name in own:
                if p.default != own[p.name].default:   # a user's law (autopilot.laws.user_laws) naming one of ours
                    raise ValueError(f"controller {cls.NAME}: parameter {p.name} is the autopilot's, default "
                                     f"{own[p.name].default:g}, not {p.default:g}: take another name")
                continue
            users.setdefault(p.name, []).append(cls.NAME)
            first.setdefault(p.name, p)
    return [ParamSpec(n, p.default, *_bounded(n, p.default, p.check, p.rule), "gain of " + ", ".join(users[n]),
                      p.source) for n, p in first.items()]


def depth_hold_params():
    """The heading and speed hold gains of ``autopilot.laws.depth_hold`` (its Param records)."""
    return depth_hold.PARAMS


def build_depth_hold(values: Mapping[str, float], rate_hz: float) -> depth_hold.DepthHold:
    """The ALT_HOLD law the table describes: controller CTRL_TYPE with its gains, heading and speed hold."""
    name = controller_name(values)
    controller = controllers.make_controller(name, rate_hz, **controller_params(name, values))
    return depth_hold.DepthHold(controller, cruise_rpm=values["RPM_CRUISE"], cruise_speed=values["SPD_CRUISE"],
                                **{p.name: values[p.name] for p in depth_hold_params()})


def _depth_hold_specs() -> list[ParamSpec]:
    return [ParamSpec(p.name, p.default, *_bounded(p.name, p.default, p.check, p.rule),
                      "depth hold: heading / speed loop, depth reference", p.source) for p in depth_hold_params()]


def _accepts(name: str):
    def check(v: float) -> bool:
        try:
            check_value(name, v)
            return True
        except FaultError:
            return False
    return check


def _fault_specs() -> list[ParamSpec]:
    """The SIM_* fault parameters, relayed to the SITL (autopilot.parameters.sim_relay); 0 = no fault."""
    return [ParamSpec(n, 0.0, _accepts(n), "one of " + ", ".join(map(str, FLAGS[n])) if n in FLAGS else
                      f"finite ({f.unit})", f"fault injection: {f.what}", "taipan_link.sim_faults (docs/faults.md)")
            for n, f in FAULTS.items()]


def controller_names() -> tuple[str, ...]:
    """CTRL_TYPE's values: the built-in laws, then the user laws loaded in this process (the autopilot
    loads at most the one it was started with, so it is CTRL_TYPE 9: autopilot.laws.user_laws)."""
    return CONTROLLER_NAMES + user_laws.user_names()


def _ctrl_type_spec() -> ParamSpec:
    names = controller_names()
    base = next(s for s in OWN_PARAMS if s.name == "CTRL_TYPE")
    if len(names) == len(CONTROLLER_NAMES):
        return base
    rule = ranged("CTRL_TYPE", base.default, 0, len(names) - 1, "", "")
    return dataclasses.replace(base, check=rule.check, rule=rule.rule, description="depth controller: " + ", ".join(
        f"{i} {n}" for i, n in enumerate(names)))


def default_specs() -> list[ParamSpec]:
    specs = [_ctrl_type_spec() if s.name == "CTRL_TYPE" else s for s in OWN_PARAMS] + _controller_specs() \
        + _depth_hold_specs() + _fault_specs()
    unknown = set(INTEGER_PARAMS) - {s.name for s in specs}
    if unknown:
        raise ValueError(f"INTEGER_PARAMS names no parameter: {sorted(unknown)}")
    return [dataclasses.replace(s, integer=s.name in INTEGER_PARAMS) for s in specs]


class ParamTable:
    """Validated parameter values. ``set`` raises ValueError and changes nothing on a bad value.

    ``validators`` are whole-table checks (e.g. a controller's cross-parameter rule) run on the candidate
    values before a change is accepted.
    """

    def __init__(self, specs: Iterable[ParamSpec] | None = None,
                 validators: Iterable[Callable[[Mapping[str, float]], None]] = ()):
        specs = list(default_specs() if specs is None else specs)
        self._specs = {s.name: s for s in specs}
        if len(self._specs) != len(specs):
            raise ValueError("duplicate parameter names")
        for s in specs:
            if not 0 < len(s.name) <= NAME_MAX or not s.name.isascii():
                raise ValueError(f"parameter name {s.name!r} must be 1..{NAME_MAX} ASCII characters")
        self.version = 0   # counts accepted changes: users re-read the table when it moves
        self.names = sorted(self._specs)
        self._index = {n: i for i, n in enumerate(self.names)}
        self._by_upper = {n.upper(): n for n in self.names}
        if len(self._by_upper) != len(self.names):
            raise ValueError("parameter names differing only in case")
        self._validators = list(validators)
        self._listeners: list[Callable[["ParamTable"], None]] = []
        self._values = {s.name: s.default for s in specs}

    def __contains__(self, name: str) -> bool:
        return name in self._specs

    def canonical(self, name: str) -> str | None:
        """The table's spelling of `name`, matched without regard to case; None if it is not one."""
        return self._by_upper.get(name.upper())

    def __len__(self) -> int:
        return len(self.names)

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def index(self, name: str) -> int:
        return self._index[name]

    def get(self, name: str) -> float:
        return self._values[name]

    def values(self) -> dict[str, float]:
        return dict(self._values)

    def add_listener(self, listener: Callable[["ParamTable"], None]) -> None:
        """Called with the table after each accepted change (autopilot.parameters.param_store keeps it on
        disk)."""
        self._listeners.append(listener)

    def changed(self) -> dict[str, float]:
        """The values that differ from their defaults."""
        return {n: v for n, v in self._values.items() if v != self._specs[n].default}

    def set(self, name: str, value: float) -> float:
        """Set one parameter; return the stored value. Raises ValueError (nothing changed)."""
        return self.set_many({name: value})[name]

    def set_many(self, changes: Mapping[str, float]) -> dict[str, float]:
        candidate = dict(self._values)
        for given, value in changes.items():
            name = self.canonical(given)
            if name is None:
                raise ValueError(f"unknown parameter {given!r}")
            spec = self._specs[name]
            v = paper_laws._as_float(name, value)   # the one check of a number for the autopilot
            if spec.integer and v != round(v):
                raise ValueError(f"{name}: {v} must be an integer")
            if not spec.check(v):
                raise ValueError(f"{name}: {v:g} refused, must be {spec.rule}")
            candidate[name] = v
        for validate in self._validators:
            validate(candidate)
        self._values = candidate
        self.version += 1
        for listener in self._listeners:
            listener(self)
        return {n: candidate[self._by_upper[n.upper()]] for n in changes}   # each found above

    def describe(self) -> str:
        """The table as text (``taipan-autopilot --list-params``)."""
        lines = [f"{'NAME':<16} {'TYPE':<6} {'DEFAULT':>10}  {'RANGE':<28} DESCRIPTION [SOURCE]"]
        for n in self.names:
            s = self._specs[n]
            kind = "INT32" if s.integer else "REAL32"
            lines.append(f"{n:<16} {kind:<6} {s.default:>10.6g}  {s.rule:<28} {s.description} [{s.source}]")
        return "\n".join(lines)


def controller_validator(values: Mapping[str, float]) -> None:
    """Every controller must accept its parameters as a set (e.g. TW_VMAX > TW_VM)."""
    for cls in controllers.CONTROLLERS.values():
        names = [p.name for p in cls.PARAMS]
        cls(**{n: values[n] for n in names})


def make_param_table() -> ParamTable:
    return ParamTable(default_specs(), validators=[controller_validator])


def controller_name(values: Mapping[str, float]) -> str:
    return controller_names()[int(values["CTRL_TYPE"])]


def controller_params(name: str, values: Mapping[str, float]) -> dict[str, float]:
    """The subset of the table that controller ``name`` takes."""
    return {p.name: values[p.name] for p in controllers.CONTROLLERS[name].PARAMS}
