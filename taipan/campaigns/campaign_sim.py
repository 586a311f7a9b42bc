"""A campaign's runs, batched: N members at once per controller, and one member alone.

`run_chunk(campaign, indices)` draws each member (taipan.campaigns.campaign_draw.draw), steps all of them
together (the batched law autopilot.laws.batch_laws over numpy arrays, the vehicles through `_step_chunk`) and
returns each member's metrics, computed for all of them at once by taipan.metrics.depth_response, the code of
`taipan compare`'s response_metrics. `run_member` is one member through the real autopilot and simulator cores:
taipan.comparison.inprocess.run_one with the member's plant, start, noise and delay; the batched member equals
it to 1e-12 of each metric, the last bits apart (tests/test_campaign.py).

The closed loop per control period k, for every member i at once, is taipan.comparison.inprocess.run_one's:
the truth; what the law observes (the exact state, w over the ground, plus the member's white Gaussian
measurement noise on (w, q, theta, z) at frame k, when the campaign has noise); the command; the
command that acts (computed d_i periods earlier, the trim command before that: the SITL's delay FIFO,
on the command); the plant integrating one period in RK4 substeps with it held.
"""
from __future__ import annotations

import math
from typing import cast

import numpy as np

from autopilot.laws import user_laws
from autopilot.laws.user_batch import batch_hold
from autopilot.laws.controllers import make_controller
from autopilot.laws.depth_hold import DepthHold
from autopilot.parameters.params import OWN_PARAMS
from taipan.campaigns.campaign_draw import draw
from taipan.campaigns.campaign_file import Campaign, Draw
from taipan.comparison.inprocess import Plant, run_one, scales
from taipan.metrics import depth_response
from taipan.comparison.scenarios import Scenario
from taipan.trajectory import Trajectory
from taipan_sitl.dynamics import model as mdl
from taipan_sitl.dynamics.forces import rotation
from taipan_sitl.batch.batch_params import BatchStepper, PerRunParams, param_vector
from taipan_sitl.dynamics.model import TaipanModel, pitch_heading, quaternion_from_euler
from taipan_sitl.dynamics.simulation import DEFAULT_PHYSICS_DT, substeps_per_period
from taipan_sitl.files.vehicle import cruise_rpm

# The autopilot's deepest accepted setpoint: a run that goes deeper has failed whatever it settles on.
DEPTH_MAX = next(p.default for p in OWN_PARAMS if p.name == "DEPTH_MAX")
# What a campaign reports per run: taipan.metrics' definitions (docs/controllers.md "Metrics").
METRICS = ("settling_time_s", "overshoot_pct", "steady_state_error_m", "peak_delta_s_deg", "fin_travel_deg",
           "chattering_deg_s", "rise_time_s", "peak_theta_deg")
ENVELOPE_HZ = 2.0   # the depth each member keeps for the campaign's envelope: 120 samples of a 60 s run
SERIES = ("z", "theta", "delta_s")   # recorded per member: what its metrics and the envelope read


def initial_state(campaign: Campaign, d: Draw) -> np.ndarray:
    """The trim of the member's vehicle (level at u0, its own cruise rpm) at the start depth, plus the
    drawn offsets of depth, pitch, heave and pitch rate."""
    s = np.zeros(mdl.N_STATES)
    s[mdl.POS_D] = campaign.depth_start + d.initial["depth"]
    s[mdl.QUAT] = quaternion_from_euler(0.0, d.initial["pitch"], 0.0)
    s[mdl.VEL_U] = d.vehicle.params["u0"]
    s[mdl.VEL_W] = d.initial["w"]
    s[mdl.RATE_Q] = d.initial["q"]
    s[mdl.PROP_RPM] = cruise_rpm(d.vehicle.params)
    return s


def nominal_hold(campaign: Campaign, controller: str) -> DepthHold:
    """The law as the autopilot runs it: the campaign's overrides, the NOMINAL vehicle's cruise rpm and
    speed (the autopilot does not know the perturbed plant), as taipan.comparison.inprocess.make_plant has
    them."""
    p = campaign.vehicle.params
    return DepthHold(make_controller(controller, campaign.rate_hz, **campaign.controllers[controller]),
                     cruise_rpm(p), p["u0"], **campaign.hold)


class _Plants:
    """The vehicles of one chunk: one parameter row per member (taipan_sitl.batch.batch_params), stepped
    together by the compiled batch step, which compiles once per process whatever the rows."""

    def __init__(self, campaign: Campaign, draws: list[Draw]):
        self.stepper = BatchStepper(ideal_fins=campaign.mode == "paper")
        nominal = param_vector(campaign.vehicle, campaign.environment)
        self.params = PerRunParams([nominal if d.vehicle is campaign.vehicle and d.environment is campaign.environment
                                    else param_vector(d.vehicle, d.environment) for d in draws])
        self.substeps = substeps_per_period(campaign.rate_hz, DEFAULT_PHYSICS_DT)
        self.dt = 1.0 / campaign.rate_hz / self.substeps      # as taipan_sitl.dynamics.simulation.Simulation has it
        currents = [d.environment.current_ned for d in draws]
        self.current = np.array(currents).T            # (3, N) NED, m/s (no shear in a campaign world)
        self.has_current = np.array([c != (0.0, 0.0, 0.0) for c in currents])
        self.any_current = bool(self.has_current.any())
        for d in draws:
            if d.environment.current_shear_ned != (0.0, 0.0, 0.0):
                raise ValueError("campaign worlds have no current shear")

    def advance(self, columns: np.ndarray, commands: np.ndarray) -> np.ndarray:
        """One control period of the states' (16, N) columns: the RK4 substeps with the (3, N) commands
        held."""
        return self.stepper.step_columns(columns, commands, self.params, self.dt, self.substeps)

    def over_ground(self, columns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TaipanModel.velocity_over_ground's surge and heave, per member, from the states' (16, N) columns:
        (u, w) + R^T v_c, the same operations (what the simulator's truth ODOMETRY sends and the autopilot
        holds speed on)."""
        u, w = columns[mdl.VEL_U], columns[mdl.VEL_W]
        if not self.any_current:
            return u, w
        r = rotation(*columns[mdl.QUAT_W:mdl.QUAT_Z + 1])
        cn, ce, cd = self.current
        return (np.where(self.has_current, u + (r[0] * cn + r[3] * ce + r[6] * cd), u),
                np.where(self.has_current, w + (r[2] * cn + r[5] * ce + r[8] * cd), w))


def run_chunk(campaign: Campaign, indices) -> dict:
    """{"metrics": {controller: [metrics of each member]}, "draws": [each member's input values]} for the
    members ``indices``, in their order."""
    indices = list(indices)
    for source in campaign.laws:   # the user's laws, in whichever process runs the chunk
        user_laws.load(source)
    draws = [draw(campaign, i) for i in indices]
    chunk = chunk_inputs(campaign, draws)
    z_ref = campaign.setpoint_series()
    out, depth = {}, {}
    stride = max(1, int(round(campaign.rate_hz / ENVELOPE_HZ)))
    for controller in campaign.controllers:
        series = simulate(campaign, controller, *chunk, z_ref)
        out[controller] = members_metrics(campaign, series, z_ref)
        depth[controller] = series["z"][:, ::stride].tolist()   # each member's depth at ENVELOPE_HZ
    return {"metrics": out, "draws": [d.values for d in draws], "depth": depth}


def chunk_inputs(campaign: Campaign, draws: list[Draw]
                 ) -> tuple["_Plants", np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """What `simulate` takes of a chunk's draws, the same under every controller: (plants, start states
    (N, 16), trim commands (3, N), delays in periods (N,), noise (steps, 4, N) or None)."""
    plants = _Plants(campaign, draws)
    start = np.array([initial_state(campaign, d) for d in draws])
    trim = np.array([np.zeros(len(draws)), np.zeros(len(draws)), start[:, mdl.PROP_RPM]])
    delays = np.array([d.delay_periods for d in draws])
    noise = None
    if campaign.noise_std is not None:
        # cast: a campaign with noise gives each draw its noise (campaign_draw)
        noise = np.stack([cast(np.ndarray, d.noise) for d in draws], axis=2)
    return plants, start, trim, delays, noise


def simulate(campaign, controller, plants, start, trim, delays, noise, z_ref) -> dict[str, np.ndarray]:
    """The recorded SERIES of every member under one controller, (N, steps) each: a member's a contiguous
    row, which the metrics reduce as they reduce one member's record alone (numpy sums a row pairwise)."""
    n, steps = start.shape[0], campaign.steps
    batch = batch_hold(nominal_hold(campaign, controller), n)
    rec = {k: np.empty((steps, n)) for k in SERIES}
    commands = np.empty((3, steps, n))
    members = np.arange(n)
    columns = start.T.copy()      # the states (16, N), the compiled step's layout: each state contiguous
    for k in range(steps):
        theta, psi = pitch_heading(*columns[mdl.QUAT_W:mdl.QUAT_Z + 1])
        (u, w), q, z = plants.over_ground(columns), columns[mdl.RATE_Q], columns[mdl.POS_D]
        seen = (w, q, theta, z)
        if noise is not None:
            nk = noise[k]
            seen = (w + nk[0], q + nk[1], theta + nk[2], z + nk[3])
        delta_s, delta_r, rpm, _, _ = batch.step(*seen, psi, columns[mdl.RATE_R], u, z_ref[k], 0.0)
        rec["z"][k], rec["theta"][k], rec["delta_s"][k] = z, theta, columns[mdl.FIN_S]
        commands[0, k], commands[1, k], commands[2, k] = delta_s, delta_r, rpm
        past = k - delays
        applied = np.where(past >= 0, commands[:, np.maximum(past, 0), members], trim)
        # A member whose state blew up (not seen in the shipped campaigns) gives non-finite commands: it
        # goes on with the trim command, its record non-finite, and is reported diverged; the others run on.
        applied = np.where(np.isfinite(applied), applied, trim)
        columns = plants.advance(columns, applied)
    return {key: np.ascontiguousarray(v.T) for key, v in rec.items()}


def member_metrics(campaign: Campaign, controller: str, series: dict, z_ref: np.ndarray) -> dict:
    """members_metrics of one member, its SERIES 1-D (the controller is the record's, not a metric's)."""
    return members_metrics(campaign, {k: np.asarray(series[k], dtype=float)[None] for k in SERIES}, z_ref)[0]


def members_metrics(campaign: Campaign, series: dict, z_ref: np.ndarray) -> list[dict]:
    """Each member's METRICS (taipan.metrics.depth_response, on SERIES (N, steps)), its deepest depth and
    whether it succeeded: settled within the 2 % band and never deeper than DEPTH_MAX. A member whose
    depth is not finite diverged and has none."""
    finite = np.isfinite(series["z"]).all(axis=1)
    rows = series if finite.all() else {k: series[k][finite] for k in SERIES}
    m = depth_response(np.arange(campaign.steps) / campaign.rate_hz, rows["z"], float(z_ref[-1]),
                       rows["delta_s"], rows["theta"])
    values = {k: m[k].tolist() for k in METRICS}
    max_depth = np.max(rows["z"], axis=1).tolist()
    out = []
    for i in range(int(finite.sum())):
        member = {k: values[k][i] for k in METRICS}
        settled = math.isfinite(member["settling_time_s"])
        member.update(max_depth_m=max_depth[i], settled=settled, success=settled and max_depth[i] <= DEPTH_MAX,
                      diverged=False)
        out.append({k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in member.items()})
    results = iter(out)
    diverged = {**dict.fromkeys(METRICS), "max_depth_m": None, "settled": False, "success": False, "diverged": True}
    return [next(results) if ok else dict(diverged) for ok in finite.tolist()]


def member_scenario(campaign: Campaign, d: Draw) -> Scenario:
    """The member as a taipan.comparison.scenarios Scenario: its world, delay and step (noise and start come
    apart)."""
    return Scenario(name=campaign.name, description=f"{campaign.name} run {d.index}", environment=d.environment,
                    delay_ms=d.delay_periods * 1000.0 / campaign.rate_hz, controllers=tuple(campaign.controllers),
                    modes=(campaign.mode,), depth_step=(campaign.depth_start, campaign.setpoints[-1][1]),
                    duration_s=campaign.duration_s)


def run_member(campaign: Campaign, index: int, controller: str) -> Trajectory:
    """One member alone, through the real autopilot and simulator cores (taipan.comparison.inprocess.run_one:
    the closed loop of taipan.closed_loop, the autopilot flying the nominal vehicle's scales and the
    campaign's gains)."""
    d = draw(campaign, index)
    nominal = campaign.vehicle.params
    plant = Plant(TaipanModel(d.vehicle, campaign.mode == "paper", d.environment), cruise_rpm(nominal),
                  nominal["u0"], {**scales(campaign.vehicle), **campaign.hold})
    return run_one(plant, member_scenario(campaign, d), controller, campaign.mode, campaign.rate_hz,
                   params=campaign.controllers[controller], initial_state=initial_state(campaign, d),
                   noise=d.noise, z_ref=campaign.setpoint_series())
