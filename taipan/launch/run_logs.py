"""A real-process run as a `Trajectory` record (what `taipan run` reports, `taipan compare --via-sitl`
compares), read back from its logs.

The rows come from the autopilot's MCAP log, one row per sim-link frame (full rate,
stamped with simulation time), holding what the autopilot saw and did:
- the vehicle's state: the simulator's truth ODOMETRY (frame_id MAV_FRAME_LOCAL_NED) as the autopilot
  received it, read by `autopilot.estimation.truth_estimator.GroundTruthEstimator`, so z, theta, q, w, u are
its float32
  values (with `--estimator truth` exactly what the control law observed);
- the command it answered with: HIL_ACTUATOR_CONTROLS `controls[0]` x FIN_MAX_DEG (as sent, so clipped
  at the fin limit when FIN_LIMIT is on, where the in-process record keeps the law's unclipped value);
- sigma, u and z_ref: its DEBUG_FLOAT_ARRAY telemetry (taipan_link.law_telemetry), which the launcher
  requests at every control tick, or the same values as NAMED_VALUE_FLOAT (a log from before the array,
  or one a ground station asked for them); a lower rate is held between samples, as the autopilot holds
  its command.

The fin angle the stern planes actually had is the simulator's: it reports it with every frame
(ACTUATOR_OUTPUT_STATUS), which the autopilot's log holds (`taipan.launch.recorded_run`). A log without
it (recording format 1) has it recovered by replaying the simulator (`taipan_sitl.core`, on the vehicle as
recorded in the SITL's log) on the commands it received: in lockstep the answer to each frame; in real
time the commands in the order the SITL's own log has them, the last good one before the next frame
being the one it integrated. The replay must reproduce the recorded depth to float32 precision, or the
lockstep log is refused; in real time delta_s then falls back to the commanded angle, and
meta["delta_s_source"] says which it is (`taipan run` prints it when it is not the fin's).

What the control law observed is the estimate of the estimator the autopilot's run record names: the
autopilot records it at every lockstep frame (its `estimate` array; with the truth estimator it is the
truth ODOMETRY), which `read_autopilot_log` compares with the truth in the same walk; for a log without
it, `estimation_error` replays the autopilot (`taipan.replay.replay_autopilot`, so the estimator is the recorded
one with its recorded parameters, fed exactly what the autopilot fed it) and compares the estimate with
the truth at every frame.
"""
from __future__ import annotations

import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.core import SIM
from autopilot.estimation.sim_samples import sample_of
from autopilot.estimation.truth_estimator import GroundTruthEstimator
from autopilot.run_record import AutopilotRunRecord
from taipan.closed_loop import RecordedAnswers, lockstep
from taipan.launch.recorded_run import RECORDED_FIN_SOURCE, FrameRecords
from taipan.replay.replay_autopilot import ANSWERS, INPUT_LINKS
from taipan.replay.replay_log import decoded, read_frames
from taipan.replay.replay_report import ReplayError
from taipan.replay.replay_restore import restore_autopilot
from taipan.trajectory import Trajectory
from taipan_link import iter_records, read_metadata
from taipan_link.reading.mcap_scan import LinearScan
from taipan_link.reading.reader import iter_mixed
from taipan_link.law_telemetry import law_array_values
from taipan_link.recording.schema import decode_frame
from taipan_sitl.dynamics import model as mdl
from taipan_sitl.core import SitlCore
from taipan_sitl.sensing.faults import Faults, parse_schedule
from taipan_sitl.process import home_args
from taipan_sitl.run_record import SitlRunRecord

# The replayed simulator must give the recorded depths to this: ODOMETRY carries float32, whose spacing
# near 2 m is 2.4e-7 m; 1e-5 m leaves room for that and nothing else (a wrong vehicle is off by cm).
REPLAY_TOLERANCE_M = 1e-5
MAV_FRAME_LOCAL_NED = 1   # the truth ODOMETRY's frame_id (the DVL's is MAV_FRAME_BODY_FRD)
RAW_TOPICS = ("/sim/in/ODOMETRY", "/sim/in/HIL_SENSOR", "/sim/in/ACTUATOR_OUTPUT_STATUS")   # read as frames
SIM_TOPICS = (*RAW_TOPICS, "/sim/out/HIL_ACTUATOR_CONTROLS",
              "/gcs/out/DEBUG_FLOAT_ARRAY", "/gcs/out/NAMED_VALUE_FLOAT", "/gcs/out/PARAM_VALUE")


class LogError(ValueError):
    """A log that cannot give a trajectory (missing messages, replay mismatch)."""


def read_autopilot_log(path: str | Path) -> dict:
    """Per-frame arrays from an autopilot log: t (s), z, theta, q, w, u, controls (3 channels), sigma,
    u_switch, z_ref, delta_s_cmd, fin_status (the fin's angle the SITL reported with the frame, NaN
    where it did not: `taipan.launch.recorded_run`), plus the autopilot's parameters as they were at the
    end of the run, its control rate, its estimator and "estimation", the estimation error from what
    the autopilot recorded (`FrameRecords.estimation`: None if the log does not say, or is damaged).

    Row k is the frame received at t_k with the last command and internals sent before the next frame
    arrived: in lockstep exactly the answer to t_k (checked by its time_usec); in real time what the
    autopilot was doing during that frame. Leading frames before its first control tick are left out.
    """
    try:
        run = AutopilotRunRecord.from_metadata(read_metadata(path))
    except ValueError as exc:
        raise LogError(f"{path}: {exc}") from exc
    params = {name: float(value) for name, value in run.params.items()}
    lockstep = run.lockstep
    truth = GroundTruthEstimator()   # the LOCAL_NED ODOMETRY only: the DVL's is in BODY_FRD
    records = FrameRecords(run.estimator, lockstep)
    scan = LinearScan()
    rows: list[tuple] = []
    frame = None   # (t_us, z, theta, q, w, u, fin) of the frame being answered
    latest: dict = {}

    def close_frame() -> None:
        if frame is None or not {"controls", "sigma", "u", "z_ref"} <= latest.keys():
            return
        if lockstep and latest["answered"] != frame[0]:
            raise LogError(f"{path}: lockstep frame at {frame[0]} us answered for {latest['answered']} us")
        rows.append((*frame, *latest["controls"], latest["fin_max_deg"], latest["sigma"], latest["u"],
                     latest["z_ref"]))

    # The truth and the frames' times from the frames (decode_frame), without parsing their JSON (most
    # of the log's bytes); the values the trajectory keeps from their recorded documents, as before.
    for record in iter_mixed(path, SIM_TOPICS, RAW_TOPICS, scan):
        name = record.topic.rpartition("/")[2]
        if name == "ODOMETRY":
            truth.update(sample_of(decode_frame(record.raw)))
        elif name == "ACTUATOR_OUTPUT_STATUS":
            records.actuators(decode_frame(record.raw))
        elif name == "HIL_SENSOR":
            time_usec = decode_frame(record.raw).time_usec
            obs = truth.observation
            records.frame(time_usec, obs)
            if frame is not None and time_usec == frame[0]:
                continue  # the SITL re-sent a frame: the autopilot answered it again, identically
            close_frame()
            frame = None if obs is None else (time_usec, obs.depth, obs.pitch, obs.q, obs.w, obs.u,
                                              records.fin_at(time_usec))
        elif name == "HIL_ACTUATOR_CONTROLS":
            data = record.data
            latest.update(controls=data["controls"][:3], answered=data["time_usec"],
                          fin_max_deg=params["FIN_MAX_DEG"])
        elif name == "DEBUG_FLOAT_ARRAY":
            latest.update(law_array_values(record.data["name"], record.data["data"]))
            records.array(record.data)
        elif name == "NAMED_VALUE_FLOAT":
            latest[record.data["name"]] = record.data["value"]
        elif name == "PARAM_VALUE":
            params[record.data["param_id"]] = float(record.data["param_value"])
    close_frame()
    if len(rows) < 2:
        raise LogError(f"{path}: fewer than 2 answered sim-link frames")
    table = np.array(rows, dtype=float)
    columns: dict[str, Any] = {key: table[:, i] for i, key in enumerate(
        ("t", "z", "theta", "q", "w", "u", "fin_status", "stern", "rudder", "propeller", "fin_max_deg",
         "sigma", "u_switch", "z_ref"))}
    columns["t"] = columns["t"] / 1e6
    columns["delta_s_cmd"] = columns["stern"] * np.radians(columns.pop("fin_max_deg"))
    columns["params"] = params
    columns["rate_hz"] = run.rate_hz
    columns["estimator"] = run.estimator
    columns["estimation"] = None if scan.damaged else records.estimation()
    return columns


PROGRESS_EVERY = 5000   # messages between progress updates of a log read (a 25 MB log holds ~200000)
ESTIMATED = ("depth", "pitch", "w", "q")   # the controllers' state (docs/estimator.md), SI units


def estimation_series(autopilot_log: str | Path, progress=None) -> tuple[str, dict[int, tuple], int]:
    """The autopilot's estimate minus the simulator's truth at each frame it acted on: (estimator name,
    {frame time_usec: (depth, pitch, w, q) errors in m, rad, m/s, rad/s}, frames without an estimate).

    The estimate is the autopilot's own, replayed from its log: its core rebuilt from the run record and
    fed every recorded input in order (parameter changes included, ticked at the recorded ticks in real
    time), as `taipan replay` does; the truth is its truth ODOMETRY of the same frame. ``progress`` (a
    taipan.progress.Progress over the messages read) is updated every PROGRESS_EVERY of them."""
    path = Path(autopilot_log)
    try:
        record = AutopilotRunRecord.from_metadata(read_metadata(path))
        core = restore_autopilot(record)
    except (ValueError, ReplayError) as exc:
        raise LogError(f"{path}: {exc}") from exc
    core.gcs_telemetry = False
    truth = GroundTruthEstimator()
    errors, missing, last_t = {}, 0, None
    try:
        for count, (topic, _, publish_time, raw) in enumerate(read_frames(path, frozenset(INPUT_LINKS) | {ANSWERS})):
            if progress is not None and count % PROGRESS_EVERY == 0:
                progress.update(count)
            if topic == ANSWERS:
                if not core.lockstep:
                    core.tick(publish_time // 1000)
                continue
            msg = decoded(raw)
            if topic == f"/{SIM}/in/ODOMETRY":
                truth.update(sample_of(msg))
            try:
                core.handle_message(INPUT_LINKS[topic], msg)
            except Exception:  # noqa: BLE001 - as the process: a message that raises is dropped
                continue
            if topic != f"/{SIM}/in/HIL_SENSOR" or msg.time_usec == last_t:
                continue
            last_t = msg.time_usec
            est, tru = core.estimator.observation, truth.observation
            if est is None or tru is None or tru.time_usec != msg.time_usec:
                missing += 1
                continue
            errors[int(msg.time_usec)] = (est.depth - tru.depth, est.pitch - tru.pitch, est.w - tru.w,
                                          est.q - tru.q)
    except ReplayError as exc:
        raise LogError(str(exc)) from exc
    return record.estimator, errors, missing


def estimation_error(autopilot_log: str | Path, progress=None) -> dict:
    """`estimation_series` summed up: {"estimator": name, "frames": n, "frames_without_estimate": m,
    "depth" | "pitch" | "w" | "q": {"rms", "max" (largest |error|), "mean"}}."""
    return estimation_summary(*estimation_series(autopilot_log, progress))


def estimation_summary(estimator: str, errors: dict[int, tuple], missing: int) -> dict:
    """`estimation_error`'s dict of a series, replayed or recorded (`read_autopilot_log`'s "estimation")."""
    out = {"estimator": estimator, "frames": len(errors), "frames_without_estimate": missing}
    if errors:
        table = np.array(list(errors.values()))
        for i, name in enumerate(ESTIMATED):
            e = table[:, i]
            out[name] = {"rms": float(np.sqrt(np.mean(e * e))), "max": float(np.max(np.abs(e))),
                         "mean": float(np.mean(e))}
    return out


def estimation_table(err: dict) -> str:
    """`estimation_error`'s result as a few lines for a terminal (depth in cm, angles in degrees)."""
    lines = [f"estimation error ({err['estimator']} estimator, estimate - truth over {err['frames']} frames):"]
    for name, scale, unit in (("depth", 100.0, "cm"), ("pitch", 180.0 / np.pi, "deg"), ("w", 1000.0, "mm/s"),
                              ("q", 180.0 / np.pi, "deg/s")):
        if name in err:
            e = err[name]
            lines.append(f"  {name:<5} rms {e['rms'] * scale:8.3f}  max {e['max'] * scale:8.3f}  "
                         f"mean {e['mean'] * scale:8.3f} {unit}")
    return "\n".join(lines)


def replay_fins(sitl_log: str | Path, run: SitlRunRecord, controls_by_frame: np.ndarray,
                recorded_z: np.ndarray) -> tuple[np.ndarray, float]:
    """The stern-plane angle at each frame, by replaying the simulator's core on the commands it received
    (on the vehicle, in the environment, with the delay and faults as recorded, whatever the files say
    today; the run-time SIM_* sets where they came), in the lockstep loop of `taipan.closed_loop`;
    also the largest depth difference between the replay and the recording."""
    sitl = _replay_core(run)
    n = len(recorded_z)
    fins, replayed_z = np.empty(n), np.empty(n)
    answers = RecordedAnswers(controls_by_frame, fault_sets(sitl_log))
    k = 0
    for _ in lockstep(sitl, answers, frames=n):
        fins[k], replayed_z[k] = sitl.sim.state[mdl.FIN_S], sitl.sim.state[mdl.POS_D]
        k += 1
    error = float(np.max(np.abs(replayed_z[:k] - recorded_z[:k]))) if k == n else math.inf
    if error > REPLAY_TOLERANCE_M:
        raise LogError(f"{sitl_log}: replaying the simulator misses the recorded depth by {error:.3g} m "
                       f"(> {REPLAY_TOLERANCE_M:g} m): not a lockstep run of this vehicle")
    return fins, error


def _replay_core(run: SitlRunRecord) -> SitlCore:
    """The simulator's core as the run record has it (its sensors play no part in the fins: perfect)."""
    world = run.resolved_world
    model = mdl.TaipanModel(run.vehicle, ideal_fins=run.paper, environment=world.environment)
    return SitlCore(model, float(run.rate_hz), initial_depth=float(run.initial_depth),
                    delay_frames=world.delay_frames, faults=Faults(parse_schedule(world.faults)),
                    **home_args(run.home))


def fault_sets(sitl_log: str | Path) -> dict[int, list]:
    """The run-time SIM_* sets a lockstep SITL received, by the answer they came before (the core puts
    each in force from the next frame it samples, taipan_sitl.sensing.faults)."""
    sets: dict[int, list] = {}
    answers = 0
    answers_topic = "/sim/in/HIL_ACTUATOR_CONTROLS"   # only counted: read unparsed
    for record in iter_mixed(sitl_log, ("/sim/in/PARAM_SET", answers_topic), (answers_topic,)):
        if record.topic == answers_topic:
            answers += 1
        else:
            sets.setdefault(answers, []).append((record.data["param_id"], record.data["param_value"]))
    return sets


SITL_REALTIME_TOPICS = ("/sim/in/HIL_ACTUATOR_CONTROLS", "/sim/out/HEARTBEAT", "/sim/out/HIL_STATE_QUATERNION",
                        "/sim/out/ODOMETRY", "/sim/out/HIL_SENSOR", "/sim/out/STATUSTEXT")
PEER_LOST_TEXT = "autopilot stopped answering"   # taipan_sitl.process: the fins go neutral at once


def replay_fins_realtime(sitl_log: str | Path, run: SitlRunRecord) -> tuple[dict[int, float], float]:
    """The stern-plane angle at each frame of a real-time run ({frame time_usec: rad}), by replaying the
    simulator on the commands in the order its own log has them, as its real-time loop applied them:
    after sending frame k it takes every command that arrives until frame k + 1 is due and integrates
    on the last good one (through the delay's FIFO; a "stopped answering" warning sets the fins neutral
    at once). Also the largest difference between the replayed and the recorded depth; more than
    REPLAY_TOLERANCE_M is a LogError (the log does not say what the simulator applied)."""
    sitl = _replay_core(run)
    fins: dict[int, float] = {}
    error, sent_frame = 0.0, False   # sent_frame: frame k is out, its period is running
    for record in iter_records(sitl_log, SITL_REALTIME_TOPICS):
        data, name = record.data, record.msg_name
        if name == "HIL_ACTUATOR_CONTROLS":
            if None in data["controls"]:   # NaN: refused, as the SITL does
                continue
            sitl.accept(mavlink.MAVLink_hil_actuator_controls_message(0, data["controls"], 0, 0))
            continue
        if name == "STATUSTEXT":
            if (data["text"] or "").startswith(PEER_LOST_TEXT):
                sitl.neutral()
            continue
        if sent_frame:   # the first message of the next frame: the period ended, integrate it
            sitl.advance()
            sent_frame = False
        state = sitl.sim.state
        if name == "ODOMETRY" and data["frame_id"] == MAV_FRAME_LOCAL_NED:
            error = max(error, abs(float(state[mdl.POS_D]) - data["z"]))
        elif name == "HIL_SENSOR":
            fins[int(data["time_usec"])] = float(state[mdl.FIN_S])
            sent_frame = True
    if not fins:
        raise LogError(f"{sitl_log}: no frames to replay")
    if not error <= REPLAY_TOLERANCE_M:
        raise LogError(f"{sitl_log}: replaying the simulator on its received commands misses the recorded "
                       f"depth by {error:.3g} m (> {REPLAY_TOLERANCE_M:g} m)")
    return fins, error


def trajectory_from_logs(autopilot_log: str | Path, sitl_log: str | Path, controller: str,
                         scenario: str) -> Trajectory:
    """The Trajectory of one run from its two logs (the SITL's gives the vehicle, mode and clock). The fin's
    angle and the estimation error are what the processes recorded (`taipan.launch.recorded_run`), read
    in the one walk through the autopilot's log that gives the rows; a log without them is replayed."""
    cols = read_autopilot_log(autopilot_log)
    estimator, recorded = cols["estimator"], cols.pop("estimation")
    if recorded is not None:
        trajectory = _trajectory(cols, autopilot_log, sitl_log, controller, scenario)
        trajectory.meta["estimation_error"] = estimation_summary(estimator, *recorded)
        return trajectory
    # The estimation error replays the whole autopilot: in a process of its own (forked, so nothing is
    # imported again), on the other core, while this one gets the fin's angle (replayed, in an old log).
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork")) as pool:
        estimation = pool.submit(estimation_error, autopilot_log)
        try:
            trajectory = _trajectory(cols, autopilot_log, sitl_log, controller, scenario)
        except BaseException:
            estimation.cancel()
            raise
        trajectory.meta["estimation_error"] = estimation.result()
    return trajectory


def _trajectory(cols: dict, autopilot_log: str | Path, sitl_log: str | Path, controller: str,
                scenario: str) -> Trajectory:
    params = cols.pop("params")
    controls = np.column_stack([cols.pop(key) for key in ("stern", "rudder", "propeller")])
    fin_status = cols.pop("fin_status")
    try:
        sitl_run = SitlRunRecord.from_metadata(read_metadata(sitl_log))
    except ValueError as exc:
        raise LogError(f"{sitl_log}: {exc}") from exc
    paper = sitl_run.paper
    meta = {"rate_hz": float(cols.pop("rate_hz")), "params": params, "estimator": cols.pop("estimator"),
            "estimation_error": None,   # trajectory_from_logs's
            "fin_max_deg": None if paper else params["FIN_MAX_DEG"],
            "logs": {"autopilot": str(autopilot_log), "sitl": str(sitl_log)}}
    if not np.isnan(fin_status).any():   # every frame came with the SITL's report of its fins
        cols["delta_s"] = fin_status
        meta["delta_s_source"] = RECORDED_FIN_SOURCE
    elif not sitl_run.lockstep:
        try:
            fins, meta["replay_max_depth_error_m"] = replay_fins_realtime(sitl_log, sitl_run)
            missing = [t for t in cols["t"] if int(round(t * 1e6)) not in fins]
            if missing:
                raise LogError(f"{sitl_log}: no frame at {missing[0]:g} s, which the autopilot answered")
            cols["delta_s"] = np.array([fins[int(round(t * 1e6))] for t in cols["t"]])
            meta["delta_s_source"] = ("simulator replay on the commands as its log received them "
                                      "(real time)")
        except LogError as exc:   # the actual angle cannot be had: say so, wherever the metrics go
            cols["delta_s"] = cols["delta_s_cmd"].copy()
            meta["delta_s_source"] = f"commanded angle, not the fin's (the real-time replay failed: {exc})"
    else:
        cols["delta_s"], meta["replay_max_depth_error_m"] = replay_fins(
            sitl_log, sitl_run, controls, cols["z"])
        meta["delta_s_source"] = "simulator replay on the recorded commands"
    return Trajectory(controller=controller, mode="paper" if paper else "saturated", scenario=scenario,
                      source="sitl", meta=meta, **cols)
