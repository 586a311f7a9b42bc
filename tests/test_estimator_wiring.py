"""The estimator in the autopilot core: `--estimator sensors` closes the loop on HIL_SENSOR and the DVL
built by the simulator's own sensor models (taipan_sitl.sensing.sensors, the default suite), `--estimator
truth` is today's autopilot message for message, and the core refuses frames with absurd times.

The frames are what the SITL sends (docs/mavlink.md "Sim link"): HIL_STATE_QUATERNION, the truth ODOMETRY
(LOCAL_NED), the DVL's ODOMETRY (BODY_FRD) when it pinged, HIL_SENSOR last; every message packed and
decoded by pymavlink, as the link delivers it.
"""
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.estimation import estimators
from autopilot.core import ALT_HOLD, COMPONENT_ID, GCS, SIM, SYSTEM_ID, AutopilotCore
from autopilot.estimation.sim_samples import sample_of
from autopilot.estimation.truth_estimator import GroundTruthEstimator
from autopilot.parameters.params import make_param_table
from autopilot.run_record import AutopilotRunRecord
from taipan.replay.replay_autopilot import replay_autopilot
from taipan.launch.run_logs import estimation_error
from taipan.launch.runs import RunConfig, run_sitl
from taipan.launch.vehicle_setup import vehicle_params
from taipan_link import iter_records, read_metadata
from taipan_link.endpoint.identity import message_identity
from taipan_link.recording.schema import decode_frame
from taipan_sitl.dynamics import model as mdl
from taipan_sitl.process import command_from_controls, frame_messages, rotation_body_to_ned
from taipan_sitl.sensing.sensors import SensorSuite, load_sensors
from taipan_sitl.dynamics.simulation import Simulation
from observations import perfect_suite
from test_autopilot_core import gcs, sitl

RATE_HZ = 50.0
G = 9.80665
RHO_G = 1025.0 * G
NAN21 = [math.nan] * 21


class SensorFrames:
    """The frames of a SITL that carries the default sensor suite, for one model state at a time."""

    def __init__(self, model, seed=1):
        self.model = model
        self.suite = SensorSuite(load_sensors("default"), seed)

    def __call__(self, state, command, t_us):
        # HIL_STATE_QUATERNION, ODOMETRY
        truth = frame_messages(self.model, state, command, t_us, perfect_suite(self.model))[:2]
        quat = [float(c) for c in state[mdl.QUAT]]
        vel, rates = state[mdl.NU][:3], state[mdl.NU][3:]
        nu_dot = self.model.derivatives(state, command)[mdl.NU]
        force = nu_dot[:3] + np.cross(rates, vel) - rotation_body_to_ned(*quat).T @ np.array([0.0, 0.0, G])
        s = self.suite.sample(t_us, tuple(quat), tuple(map(float, rates)), tuple(map(float, force)),
                              float(state[mdl.POS_D]), tuple(map(float, vel)))
        out = list(truth)
        if s.dvl_updated:
            v, quality, var = (s.dvl_velocity, 100, s.dvl_sigma ** 2) if s.dvl_valid else ([math.nan] * 3, -1,
                                                                                            math.nan)
            out.append(mavlink.MAVLink_odometry_message(
                t_us, mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_BODY_FRD, math.nan, math.nan, math.nan,
                [math.nan, 0.0, 0.0, 0.0], *v, math.nan, math.nan, math.nan, [var] + NAN21[1:], NAN21, 0,
                mavlink.MAV_ESTIMATOR_TYPE_UNKNOWN, quality))
        out.append(mavlink.MAVLink_hil_sensor_message(
            t_us, *s.accel, *s.gyro, *s.mag, s.pressure_pa / 100.0, 0.0, -s.pressure_depth, s.temperature_c,
            s.updated, 0))
        return [sitl(m) for m in out]


def identity(msg):
    """The message as the link would send it, less sequence number and CRC (as replay compares)."""
    return message_identity(msg, SYSTEM_ID, COMPONENT_ID)


def configured_core(estimator_name):
    table = make_param_table()
    table.set_many(vehicle_params(None))
    core = AutopilotCore(rate_hz=RATE_HZ, table=table, estimator=estimators.build(estimator_name, table.values()))
    core.handle_message(GCS, gcs(mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, ALT_HOLD, 0, 0, 0, 0, 0)))
    core.handle_message(GCS, gcs(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x0FF8, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0, 0)))
    core.handle_message(GCS, gcs(mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)))
    assert core.armed and core.depth_ref == 2.0
    return core


def fly(estimator_name, duration_s=60.0, seed=1, drop_dvl=False):
    """The 0 -> 2 m dive through a core in lockstep, the model stepped on its HIL_ACTUATOR_CONTROLS.
    Returns per-frame truth and estimate [depth, pitch, w, q], the answers, and the sensor suite."""
    model = mdl.TaipanModel()
    sim = Simulation(model, RATE_HZ, state=model.trim_state(depth=0.0))
    frames = SensorFrames(model, seed)
    core = configured_core(estimator_name)
    command = model.trim_command()
    n = int(round(duration_s * RATE_HZ))
    truth, estimate, answers = np.empty((n, 4)), np.empty((n, 4)), []
    for k in range(n):
        t = round(k * 1_000_000 / RATE_HZ)
        s = sim.state
        _, theta, _ = mdl.euler_angles(s)
        truth[k] = (s[mdl.POS_D], theta, s[mdl.VEL_W], s[mdl.RATE_Q])
        out = []
        for msg in frames(s, command, t):
            if drop_dvl and msg.get_type() == "ODOMETRY" and msg.frame_id == mavlink.MAV_FRAME_BODY_FRD:
                continue
            out += core.handle_message(SIM, msg)
        o = core.estimator.observation
        assert o is not None and o.time_usec == t    # the frame's HIL_SENSOR reached it before the step
        estimate[k] = (o.depth, o.pitch, o.w, o.q)
        (answer,) = [m for link, m in out if link == SIM and m.get_type() == "HIL_ACTUATOR_CONTROLS"]
        assert answer.time_usec == t
        answers.append(identity(answer))
        command = command_from_controls(answer.controls, model.fin_max_rad, model.rpm_max, False)
        sim.advance(command)
    assert core.tick_count == n and core.estimator.rejected == 0
    return truth, estimate, answers, frames.suite


def rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


@pytest.fixture(scope="module")
def sensor_dive():
    return fly("sensors")


@pytest.mark.slow
def test_sensor_estimator_closes_the_loop_on_the_default_suite(sensor_dive):
    truth, est, _, suite = sensor_dive
    err = est - truth
    after = slice(int(10 * RATE_HZ), None)   # aligned, and the port under water (at 0 m it is above it)
    # The pressure sensor's offset (bias_sigma 10 mbar) would be a depth no filter can tell from the real
    # one; zeroing at the surface takes it out. The accelerometer's offset (3 mg after calibration) tilts
    # the gravity direction by b_x / g: that stays in the pitch.
    offset = suite.biases["pressure"] / RHO_G
    tilt = suite.biases["accel"][0] / G
    assert abs(offset) > 0.05                      # a large offset was drawn (-8.4 cm at this seed) ...
    assert rms(err[after, 0]) < 0.01               # ... and is gone from the depth estimate
    assert rms(err[after, 1]) < math.radians(0.5)  # the acceptance bound on pitch
    assert rms(err[after, 1] - tilt) < math.radians(0.3)                   # pitch
    assert rms(err[after, 2]) < 0.02       # w, m/s: the paper's noisy scenario's level, which the laws take
    assert rms(err[after, 3]) < 0.003                                      # q, rad/s
    # The loop holds its estimate near 2 m: off by the SMC surface's own response to the pitch error
    # (its theta term balanced by a depth error), a few cm here; the truth is where the estimate says.
    assert est[-1, 0] == pytest.approx(2.0, abs=0.05)
    assert truth[-1, 0] == pytest.approx(est[-1, 0], abs=0.01)


@pytest.mark.slow
def test_a_sensor_run_is_deterministic_and_truth_ignores_the_dvl():
    """Same frames, same answers, byte for byte; the truth estimator answers a stream with DVL messages
    exactly as one without (it reads LOCAL_NED ODOMETRY only)."""
    a, b = fly("sensors", 4.0)[2], fly("sensors", 4.0)[2]
    assert a == b
    with_dvl, without = fly("truth", 4.0)[2], fly("truth", 4.0, drop_dvl=True)[2]
    assert with_dvl == without


def test_truth_is_todays_default_core():
    """`--estimator truth` builds what AutopilotCore() always had: the same answers on the same frames."""
    model = mdl.TaipanModel()
    state, command = model.trim_state(depth=1.0), model.trim_command()
    cores = [AutopilotCore(rate_hz=RATE_HZ), AutopilotCore(rate_hz=RATE_HZ, estimator=estimators.build("truth"))]
    for core in cores:
        core.handle_message(GCS, gcs(mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)))
    frames = SensorFrames(model)
    for k in range(50):
        msgs = frames(state, command, k * 20_000)
        outs = [[identity(m) for link, m in core.handle_message(SIM, msg) if link == SIM]
                for msg in msgs for core in cores]
        assert outs[0::2] == outs[1::2]
    assert type(cores[0].estimator) is type(cores[1].estimator)
    assert cores[0].estimator.observation == cores[1].estimator.observation


def sensor_msg(t, depth=1.0):
    return sitl(mavlink.MAVLink_hil_sensor_message(
        t, 0.0, 0.0, -G, 0.0, 0.0, 0.0, 0.239, 0.006, 0.399, 1013.25 + RHO_G * depth / 100.0, 0.0, -depth,
        15.0, 0x1BFF, 0))


@pytest.mark.parametrize("lockstep", [True, False])
def test_absurd_times_are_refused_counted_and_change_nothing(lockstep):
    core = AutopilotCore(lockstep=lockstep, estimator=estimators.build("sensors"))
    for k in range(3):
        core.handle_message(SIM, sensor_msg(k * 20_000))
    before = (core.clock_us, core.sensor_time_us, core.tick_count, core.estimator.get_state())
    bad = [20_000 * 2 + 10_000_001, 1 << 50, 1 << 53, 1 << 63, (1 << 64) - 1]
    out = []
    for t in bad:
        out += core.handle_message(SIM, sensor_msg(t))
    odometry = mavlink.MAVLink_odometry_message(
        1 << 60, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, 0, 0, 1, [1, 0, 0, 0], 1, 0, 0, 0, 0,
        0, NAN21, NAN21, 0, mavlink.MAV_ESTIMATOR_TYPE_MOCAP, 100)
    out += core.handle_message(SIM, sitl(odometry))
    assert core.frames_refused == len(bad) + 1
    assert (core.clock_us, core.sensor_time_us, core.tick_count, core.estimator.get_state()) == before
    texts = [m.text for link, m in out if link == GCS and m.get_type() == "STATUSTEXT"]
    assert texts == ["sim HIL_SENSOR refused: time_usec 10040001"]   # once, not a flood
    # 10 s ahead exactly is a frame; a restart at 0 always is.
    core.handle_message(SIM, sensor_msg(40_000 + 10_000_000))
    assert core.sensor_time_us == 10_040_000
    core.handle_message(SIM, sensor_msg(0))
    assert core.sensor_time_us == 0 and core.frames_refused == len(bad) + 1


def test_a_restart_at_zero_restarts_the_sensor_estimator():
    """A new SITL run: the estimate starts again from its first frame, as a fresh autopilot's would."""
    core, fresh = (AutopilotCore(estimator=estimators.build("sensors")) for _ in range(2))
    for k in range(100):
        core.handle_message(SIM, sensor_msg(k * 20_000, depth=3.0))
    for k in range(5):
        core.handle_message(SIM, sensor_msg(k * 20_000, depth=1.0))
        fresh.handle_message(SIM, sensor_msg(k * 20_000, depth=1.0))
    assert core.estimator.observation == fresh.estimator.observation
    assert core.estimator.observation.depth == pytest.approx(1.0 + 0.0915, abs=1e-3)


@pytest.fixture(scope="module")
def process_runs(tmp_path_factory):
    """Two short lockstep runs through the real processes, one per estimator."""
    logs = str(tmp_path_factory.mktemp("logs"))
    return {name: run_sitl(RunConfig(duration_s=3.0, log_dir=logs, estimator=name, echo_stderr=False))
            for name in ("sensors", "truth")}


@pytest.mark.process
def test_a_process_run_records_its_estimator_replays_bit_exact_and_reports_its_error(process_runs):
    for name, result in process_runs.items():
        log = result.logs["autopilot"]
        record = AutopilotRunRecord.from_metadata(read_metadata(log))
        assert record.estimator == name and bool(record.estimator_params) == (name == "sensors")
        report = replay_autopilot(log)
        assert report.ok and report.compared == 151, report.summary()
        # The trajectory's error is what the autopilot recorded of its estimate (taipan.launch.recorded_run);
        # the replay's (estimation_error) is checked here against the estimator fed by hand, and the
        # recorded one against the replay: exactly (the truth), or to the float32 of the estimate.
        recorded, err = result.trajectory.meta["estimation_error"], estimation_error(log)
        assert result.trajectory.meta["estimator"] == name and err["estimator"] == name
        assert err["frames"] == 151 and err["frames_without_estimate"] == 0
        if name == "truth":   # it observes the truth: no error at all
            assert all(err[k] == {"rms": 0.0, "max": 0.0, "mean": 0.0} for k in ("depth", "pitch", "w", "q"))
            assert recorded == err
            continue
        # The replayed core's estimate is the recorded estimator's, fed the recorded sim inputs in order.
        est = estimators.build(name, params=record.estimator_params)
        truth = GroundTruthEstimator()
        depth_errors = []
        for r in iter_records(log, ["/sim/in/ODOMETRY", "/sim/in/HIL_SENSOR"]):
            msg = decode_frame(r.data["_raw"])
            truth.update(sample_of(msg))
            if est.update(sample_of(msg)):
                depth_errors.append(est.observation.depth - truth.observation.depth)
        depth_errors = np.array(depth_errors)
        assert err["depth"]["rms"] == pytest.approx(rms(depth_errors), rel=1e-12)
        assert err["depth"]["max"] == pytest.approx(np.max(np.abs(depth_errors)), rel=1e-12)
        assert 0.0 < err["depth"]["rms"] <= err["depth"]["max"] < 0.2
        estimates = np.array([r.data["data"][:4] for r in iter_records(log, ["/gcs/out/DEBUG_FLOAT_ARRAY"])
                              if r.data["name"] == "estimate"])
        assert len(estimates) == 151
        # Each frame's error moves by at most float32's half step of its estimate; so do rms, max and mean.
        bound = 2.0 ** -24 * np.abs(estimates).max(axis=0) * (1 + 1e-6) + 1e-15
        assert recorded["frames"] == err["frames"] and recorded["frames_without_estimate"] == 0
        for i, key in enumerate(("depth", "pitch", "w", "q")):
            for stat in ("rms", "max", "mean"):
                assert abs(recorded[key][stat] - err[key][stat]) <= bound[i], (key, stat)
