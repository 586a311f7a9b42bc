"""`taipan run`'s read-back from what the processes recorded (taipan.launch.recorded_run) against the
replays it replaces: the fin's angle from the SITL's ACTUATOR_OUTPUT_STATUS is the float32 of the fin
replay's, the estimation error from the autopilot's `estimate` array is the replayed autopilot's to
float32 (the realistic golden logs and a fresh run), the truth estimator's exactly; a log without them is
still replayed, to the same result."""
from __future__ import annotations

import numpy as np
import pytest

from taipan.golden import CONTROLLERS, REALISTIC_CONTROLLERS, golden_logs, realtime_golden_log
from taipan.launch.recorded_run import RECORDED_FIN_SOURCE, FrameRecords
from taipan.launch.run_logs import (estimation_error, estimation_series, estimation_summary, read_autopilot_log,
                                    replay_fins, trajectory_from_logs)
from taipan.launch.runs import RunConfig, run_sitl
from taipan_link import iter_records, read_metadata
from taipan_link.law_telemetry import ESTIMATE_VALUES
from taipan_sitl.run_record import SitlRunRecord

FLOAT32_HALF_ULP = 2.0 ** -24   # |float32(x) - x| <= this x |x|
REPLAY_SLACK_RAD = 1e-10
GOLDEN = [(c, "ideal") for c in CONTROLLERS] + [(c, "realistic") for c in REALISTIC_CONTROLLERS]


def _replayed_fins(logs: dict, cols: dict) -> np.ndarray:
    run = SitlRunRecord.from_metadata(read_metadata(logs["sitl"]))
    controls = np.column_stack([cols["stern"], cols["rudder"], cols["propeller"]])
    fins, error = replay_fins(logs["sitl"], run, controls, cols["z"])
    assert error < 1e-5
    return fins


def _check_fins(recorded: np.ndarray, replayed: np.ndarray) -> None:
    """The SITL's own angle, float32 on the wire, against the replay's float64 recomputation of it: within
    one float32 step, plus what the replay itself is off the SITL's float64 state (up to 4e-11 rad on the
    golden logs: REPLAY_SLACK_RAD), so that they round to different float32 only near a rounding midpoint."""
    assert not np.isnan(recorded).any()
    assert np.array_equal(recorded.astype(np.float32).astype(float), recorded)   # float32 values
    step = np.spacing(np.abs(replayed).astype(np.float32)).astype(float)
    assert np.all(np.abs(recorded - replayed) <= step + REPLAY_SLACK_RAD)
    assert np.mean(recorded == replayed.astype(np.float32).astype(float)) > 0.95
    assert np.ptp(recorded) > 0.01   # the fins moved: a comparison of something


@pytest.mark.parametrize("controller, world", GOLDEN)
def test_a_golden_logs_fins_and_estimate_from_its_records_are_the_replays(controller, world):
    logs = {kind: str(path) for kind, path in golden_logs(controller, world=world).items()}
    cols = read_autopilot_log(logs["autopilot"])
    _check_fins(cols["fin_status"], _replayed_fins(logs, cols))
    estimator, errors, missing = estimation_series(logs["autopilot"])
    if world == "ideal":   # the truth estimator: its estimate is the truth the log has, exactly
        assert estimator == "truth" and cols["estimation"] == (errors, missing)
        assert errors and all(e == (0.0, 0.0, 0.0, 0.0) for e in errors.values())
        _check_trajectory(logs, controller, cols)
    else:   # the sensor estimator: its `estimate` array, the replayed autopilot's to float32
        assert estimator == "sensors"
        _check_recorded_estimate(logs["autopilot"], cols)


def _check_recorded_estimate(log: str, cols: dict) -> dict:
    """The recorded estimation error (from the `estimate` array at every frame) against the replayed
    autopilot's, frame by frame, within float32's half step of the estimate; the bound per value."""
    arrays = [r.data for r in iter_records(log, ["/gcs/out/DEBUG_FLOAT_ARRAY"])]
    law = [a["time_usec"] for a in arrays if a["name"] == "depth_law"]
    estimates = {a["time_usec"]: np.float32(a["data"][:len(ESTIMATE_VALUES)]) for a in arrays
                 if a["name"] == "estimate"}
    assert law and sorted(estimates) == law   # every frame, both arrays
    estimator, replayed, missing = estimation_series(log)
    recorded, recorded_missing = cols["estimation"]
    assert estimator == "sensors" and recorded_missing == missing == 0 and list(recorded) == list(replayed)
    rec, rep = np.array(list(recorded.values())), np.array(list(replayed.values()))
    bound = FLOAT32_HALF_ULP * np.abs(np.array([estimates[t] for t in recorded])) * (1 + 1e-6) + 1e-15
    assert np.all(np.abs(rec - rep) <= bound)
    assert np.any(rec != rep) and np.all(np.abs(rep).max(axis=0) > 1e-4)   # float32 vs float64; real errors
    return {"recorded": recorded, "bound": bound}


def _without_estimate_arrays(log: str, out) -> str:
    """A copy of an autopilot log without its `estimate` arrays: a log from before them."""
    from mcap.reader import make_reader

    from taipan_link.recording.mcap_writer import McapWriter

    with open(log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        metadata = list(reader.iter_metadata())
        messages = [(c, m) for _, c, m in reader.iter_messages(log_time_order=False)
                    if not (c.topic == "/gcs/out/DEBUG_FLOAT_ARRAY" and b'"name": "estimate"' in m.data)]
    with open(out, "wb") as f:
        writer = McapWriter(f)
        writer.start(profile="", library="test_recorded_run")
        for m in metadata:
            writer.add_metadata(m.name, dict(m.metadata))
        schemas = {k: writer.register_schema(v.name, v.encoding, v.data) for k, v in summary.schemas.items()}
        channels = {k: writer.register_channel(v.topic, v.message_encoding, schemas[v.schema_id], dict(v.metadata))
                    for k, v in summary.channels.items()}
        for c, m in messages:
            writer.add_message(channels[c.id], m.log_time, m.data, m.publish_time, m.sequence)
        writer.finish()
    return str(out)


def _check_trajectory(logs: dict, controller: str, cols: dict) -> None:
    trajectory = trajectory_from_logs(logs["autopilot"], logs["sitl"], controller, "golden")
    assert trajectory.meta["estimation_error"] == estimation_error(logs["autopilot"])
    assert trajectory.meta["delta_s_source"] == RECORDED_FIN_SOURCE
    assert np.array_equal(trajectory.delta_s, cols["fin_status"])


@pytest.mark.process
@pytest.mark.parametrize("controller", REALISTIC_CONTROLLERS)
def test_a_log_without_the_estimate_array_has_its_estimate_replayed(controller, tmp_path):
    """A realistic golden log without its `estimate` arrays (as logs from before them are): the estimation
    replayed in its forked process, as before, to the same dict as `estimation_error`; the fins still from
    the records."""
    logs = {kind: str(path) for kind, path in golden_logs(controller, world="realistic").items()}
    logs["autopilot"] = _without_estimate_arrays(logs["autopilot"], tmp_path / "autopilot.mcap")
    cols = read_autopilot_log(logs["autopilot"])
    assert cols["estimation"] is None
    _check_trajectory(logs, controller, cols)


def test_a_real_time_log_has_its_fins_but_its_estimate_is_replayed():
    """Real time: the autopilot's arrays follow its ticks, not the frames (its estimate at a frame is what
    it had after the frame's HIL_SENSOR, which a tick's array need not be)."""
    cols = read_autopilot_log(realtime_golden_log())
    assert not np.isnan(cols["fin_status"]).any() and np.ptp(cols["fin_status"]) > 0.01
    assert cols["estimation"] is None


def test_an_estimate_is_read_only_where_every_frame_had_its_telemetry():
    """A frame without its law array (the streams not asked for at every frame) might have had an
    estimate the log does not show: the log does not say, so it is replayed (None)."""
    class Truth:   # what a GroundTruthEstimator's observation gives FrameRecords
        def __init__(self, t):
            self.time_usec, self.depth, self.pitch, self.w, self.q = t, 1.0, 0.125, 0.25, 0.375

    def records(law_at, estimate_at):
        r = FrameRecords("sensors", lockstep=True)
        for t in (0, 20_000, 40_000):
            r.frame(t, Truth(t))
            r.frame(t, Truth(t))   # a re-sent frame counts once
            if t in law_at:
                r.array({"name": "depth_law", "time_usec": t, "data": [0.0] * 58})
            if t in estimate_at:
                r.array({"name": "estimate", "time_usec": t, "data": [1.5, 0.125, 0.25, 0.3125] + [0.0] * 54})
        return r

    assert records({0, 40_000}, {0, 20_000, 40_000}).estimation() is None
    assert records({0, 20_000, 40_000}, set()).estimation() is None   # a log from before the array
    errors, missing = records({0, 20_000, 40_000}, {20_000, 40_000}).estimation()
    assert missing == 1 and list(errors) == [20_000, 40_000]   # no estimate yet at t = 0
    assert errors[20_000] == errors[40_000] == (0.5, 0.0, 0.0, -0.0625)   # values exact in float32


@pytest.mark.process
def test_a_sensor_estimator_run_reads_back_its_recorded_estimate(tmp_path):
    """A fresh lockstep run in the realistic world (sensor estimator): the trajectory's fins and estimation
    error come from the records, and match the replays to float32 frame by frame."""
    result = run_sitl(RunConfig(controller="smc_i", duration_s=6.0, log_dir=str(tmp_path), echo_stderr=False))
    log = result.logs["autopilot"]
    cols = read_autopilot_log(log)
    _check_fins(cols["fin_status"], _replayed_fins(result.logs, cols))
    checked = _check_recorded_estimate(log, cols)
    recorded, bound = checked["recorded"], checked["bound"]
    assert len(recorded) == 301
    err = result.trajectory.meta["estimation_error"]
    assert err == estimation_summary("sensors", recorded, 0)
    summary_bound = bound.max(axis=0)   # rms, max |e| and mean move by at most the frames' largest change
    for i, name in enumerate(ESTIMATE_VALUES):
        for stat in ("rms", "max", "mean"):
            assert abs(err[name][stat] - estimation_error(log)[name][stat]) <= summary_bound[i], (name, stat)
    assert result.trajectory.meta["delta_s_source"] == RECORDED_FIN_SOURCE
