"""Worlds: the files, the command line, the latency, and realistic runs through the real processes
(replayed bit for bit, deterministic for a seed)."""
import math
import subprocess
import sys

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from taipan.replay.replay_log import is_input, read_frames
from taipan.replay.replay_sitl import replay_sitl
from taipan.launch.run_logs import read_autopilot_log, replay_fins
from taipan.launch.runs import RunConfig, run_sitl, sitl_argv
from taipan_link import read_metadata
from taipan_link.endpoint.identity import frame_identity
from taipan_link.endpoint.links import MemoryLink
from taipan_link.recording.recorder import open_process_log
from taipan_link.recording.schema import frame_header
from taipan_sitl.dynamics.environment import Environment
from taipan_sitl.dynamics.model import TaipanModel
from taipan_sitl.process import Sitl
from taipan_sitl.run_record import SitlRunRecord, WorldRecord
from taipan_sitl.sensing.sensors import SensorSuite, load_sensors
from taipan_sitl.dynamics.simulation import Simulation
from taipan_sitl.files.vehicle import HYDRO_KEYS, load_vehicle, scale_hydrodynamics
from taipan_sitl.files.world import WorldError, delay_frames, load_world

G = 9.80665


def test_the_shipped_worlds():
    ideal, real = load_world("ideal"), load_world("realistic")
    assert ideal.environment == Environment() and ideal.sensors == "perfect"
    assert not ideal.dvl and ideal.delay_ms == 0.0
    env = real.environment
    assert env.buoyancy_trim == 0.005 and env.surface
    assert math.hypot(*env.current_ned[:2]) == pytest.approx(0.05, rel=2e-4)      # 5 cm/s at 45 deg (4 digits)
    assert env.current_ned[0] == env.current_ned[1] and env.current_ned[2] == 0.0
    assert real.sensors == "default" and real.dvl and real.delay_ms == 20.0
    assert load_world() == real                                                    # the default


def world_text(**changes):
    text = (load_world("ideal").path).read_text()
    for old, new in changes.items():
        assert old in text
        text = text.replace(old, new)
    return text


@pytest.mark.parametrize("old, new, key", [
    ("buoyancy_trim = { value = 0.0", "buoyancy_trim = { value = -2.0", "environment.buoyancy_trim"),
    ("current_ned = { value = [0.0, 0.0, 0.0]", "current_ned = { value = [0.0, 0.0]", "environment.current_ned"),
    ("delay_ms = { value = 0.0", "delay_ms = { value = -5.0", "latency.delay_ms"),
    ("dvl = { value = false", "dvl = { value = 3", "sensors.dvl"),
    ('surface = { value = false, unit = "-", source = "paper: the model is always fully submerged" }', "",
     "environment.surface"),
    ('unit = "ms", source = "paper: the command acts at once (a continuous-time design)"', 'unit = "ms", source = ""',
     "latency.delay_ms"),
    ("[latency]", "bogus = { value = 1, unit = \"-\", source = \"x\" }\n[latency]", "sensors.bogus"),
])
def test_a_bad_world_file_is_refused_naming_the_key(tmp_path, old, new, key):
    path = tmp_path / "bad.toml"
    path.write_text(world_text(**{old: new}))
    with pytest.raises(WorldError, match=key.replace(".", r"\.")):
        load_world(path)


def test_delay_is_rounded_to_whole_frames():
    assert delay_frames(20.0, 50.0) == 1 and delay_frames(20.0, 100.0) == 2 and delay_frames(0.0, 50.0) == 0
    assert delay_frames(29.0, 50.0) == 1 and delay_frames(31.0, 50.0) == 2


def test_hydrodynamic_scale_is_the_comparisons_perturbation():
    v = load_vehicle()
    scaled = scale_hydrodynamics(v, 1.3)
    assert all(scaled[k] == v[k] * 1.3 for k in HYDRO_KEYS)
    assert all(scaled[k] == v[k] for k in v.params if k not in HYDRO_KEYS)


@pytest.mark.parametrize("flags, message", [
    (["--delay-ms", "-1"], "--delay-ms"), (["--delay-ms", "1001"], "--delay-ms"),
    (["--current", "1,2"], "--current"), (["--force", "a,0,0"], "--force"), (["--trim", "-1"], "--trim"),
    (["--hydro-scale", "0"], "--hydro-scale"), (["--seed", "-3"], "--seed"), (["--world", "nowhere"], "nowhere"),
    (["--sensors", "nothing"], "nothing"),
])
@pytest.mark.process
def test_bad_world_flags_exit_2_naming_the_flag(tmp_path, flags, message):
    done = subprocess.run([sys.executable, "-m", "taipan_sitl", "--sim-port", "0", "--no-log", *flags],
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 2
    assert message in done.stderr and done.stderr.strip().count("\n") <= 1   # usage line + the error


def scripted_autopilot(commands) -> MemoryLink:
    """The autopilot's side of the link in memory: answers every HIL_SENSOR with the next command."""
    commands = list(commands)

    def answer(msg):
        if msg.get_type() != "HIL_SENSOR":
            return []
        controls = commands.pop(0) if commands else (0.0, 0.0, 0.5)
        return [mavlink.MAVLink_hil_actuator_controls_message(msg.time_usec, [*controls] + [0.0] * 13, 0, 1)]

    link = MemoryLink(answer)
    link.push(mavlink.MAVLink_heartbeat_message(12, 0, 0, 0, 3, 3))
    return link


@pytest.mark.parametrize("delay", [0, 3])
def test_the_answer_to_frame_k_drives_the_integration_from_frame_k_plus_the_delay(delay):
    rng = np.random.default_rng(1)
    commands = [(float(s), 0.0, 0.5) for s in rng.uniform(-0.5, 0.5, 12)]
    model = TaipanModel(ideal_fins=True)
    sitl = Sitl(model, scripted_autopilot(commands), duration_s=12 / 50, delay_frames=delay)
    sitl.run()
    # The same integration by hand: trim for the first `delay` periods, then the commands in order.
    sim = Simulation(model, 50.0, state=model.trim_state())
    applied = [model.trim_command()] * delay + [
        np.array([c[0] * model.fin_max_rad, 0.0, c[2] * model.rpm_max]) for c in commands]
    for command in applied[:12]:
        sim.advance(command)
    np.testing.assert_array_equal(sitl.sim.state, sim.state)


def test_ideal_world_sends_no_dvl_and_realistic_sends_it_before_the_tick():
    def kinds(world):
        w = load_world(world)
        model = TaipanModel(environment=w.environment)
        link = scripted_autopilot([])
        Sitl(model, link, duration_s=0.4, sensors=SensorSuite(load_sensors(w.sensors), 0, w.environment.surface),
             dvl=w.dvl, initial_depth=3.0).run()
        # The GNSS receiver's HIL_GPS (realistic world: every 10th frame) sits before the tick too.
        return [m for m in link.messages if m.get_type() not in ("HEARTBEAT", "HIL_GPS")]

    ideal = kinds("ideal")
    assert [m.get_type() for m in ideal[:4]] == ["HIL_STATE_QUATERNION", "ODOMETRY", "ACTUATOR_OUTPUT_STATUS",
                                                 "HIL_SENSOR"]
    assert all(m.frame_id == mavlink.MAV_FRAME_LOCAL_NED for m in ideal if m.get_type() == "ODOMETRY")
    real = kinds("realistic")
    dvl = [i for i, m in enumerate(real) if m.get_type() == "ODOMETRY" and m.frame_id == mavlink.MAV_FRAME_BODY_FRD
           and m.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_UNKNOWN]
    assert len(dvl) == 3                                     # 5 Hz over 0.4 s + the frame at t = 0
    # The bottom track, then the same ping's water track (estimator_type NAIVE), then the tick.
    assert all(real[i + 2].get_type() == "HIL_SENSOR" and real[i - 1].get_type() == "ACTUATOR_OUTPUT_STATUS"
               and real[i - 2].frame_id == mavlink.MAV_FRAME_LOCAL_NED for i in dvl)
    water = [real[i + 1] for i in dvl]
    assert all(m.get_type() == "ODOMETRY" and m.frame_id == m.child_frame_id == mavlink.MAV_FRAME_BODY_FRD
               and m.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_NAIVE and m.quality == 100 for m in water)
    # Over the ground the 3.5 cm/s of current along the track is in the bottom track; through the water
    # (the water track) it is not: 1 m/s, within 4 sigma of the ping's 1.4 cm/s noise.
    assert np.mean([real[i].vx for i in dvl]) == pytest.approx(1.0354, abs=0.03)
    assert all(abs(m.vx - 1.0) < 0.056 and abs(m.vy) < 0.056 for m in water)
    truth = [m for m in real if m.get_type() == "ODOMETRY" and m.frame_id == mavlink.MAV_FRAME_LOCAL_NED]
    assert all(t.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_MOCAP and t.quality == 100 for t in truth)
    # Truth velocity over the ground: the 5 cm/s current is in it (the state's u is through the water).
    assert truth[0].vy == pytest.approx(0.03536, abs=1e-6) and truth[0].vx == pytest.approx(1.0 + 0.03536, abs=1e-6)


@pytest.mark.process
def test_a_realistic_world_record_round_trips(tmp_path):
    world = load_world("realistic")
    record = SitlRunRecord(rate_hz=50.0, lockstep=True, paper=False, duration_s=2.0, timeout_s=5.0,
                           initial_depth=0.0, vehicle=load_vehicle(), seed=7,
                           world=WorldRecord("realistic", world.environment, load_sensors("default"), True,
                                             20.0, 1, 1.0))
    log = open_process_log("sitl", str(tmp_path), record.to_metadata())
    log.close()
    back = SitlRunRecord.from_metadata(read_metadata(log.path))
    assert back.seed == 7 and back.world.environment == world.environment and back.world.delay_frames == 1
    assert back.world.sensors.params == load_sensors("default").params and back.vehicle.geometry
    assert back.to_metadata() == record.to_metadata()


def realistic_run(tmp_path, seed=0):
    cfg = RunConfig(controller="smc", duration_s=2.0, log_dir=str(tmp_path), echo_stderr=False, seed=seed)
    assert "--world" in sitl_argv(cfg) and cfg.world == "realistic"
    return run_sitl(cfg)


def sitl_stream(path):
    """The SITL's frames: what it sent whole, what it received without sequence numbers (the autopilot's
    idle heartbeats before the start are wall-clock timed) and without heartbeats."""
    out = []
    for topic, _, _, raw in read_frames(path):
        if not is_input(topic):
            out.append(("out", raw))
        elif frame_header(raw)[0] != mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            out.append(("in", frame_identity(raw)))
    return out


@pytest.fixture(scope="module")
def realistic(tmp_path_factory):
    return realistic_run(tmp_path_factory.mktemp("realistic"))


@pytest.mark.process
def test_a_realistic_run_replays_bit_for_bit(realistic):
    sitl_log = realistic.logs["sitl"]
    record = SitlRunRecord.from_metadata(read_metadata(sitl_log))
    assert record.world.name == "realistic" and record.world.delay_frames == 1 and record.world.dvl
    report = replay_sitl(sitl_log)
    assert report.ok and report.mismatches == 0, report.summary()
    assert report.compared > 300
    # replay_fins runs the same plant with the delay: it meets the recorded depth, and the fins the SITL
    # reported (the trajectory's) to float32.
    cols = read_autopilot_log(realistic.logs["autopilot"])
    controls = np.column_stack([cols["stern"], cols["rudder"], cols["propeller"]])
    fins, depth_error = replay_fins(sitl_log, record, controls, cols["z"])
    assert depth_error < 1e-5 and np.array_equal(realistic.trajectory.delta_s, cols["fin_status"])
    assert np.all(np.abs(cols["fin_status"] - fins) <= np.spacing(np.abs(fins).astype(np.float32)) + 1e-10)
    kinds = [mavlink.MAVLink_odometry_message if frame_header(r)[0] == mavlink.MAVLINK_MSG_ID_ODOMETRY else None
             for d, r in sitl_stream(sitl_log) if d == "out"]
    # truth every frame, the DVL's bottom track and its water track at 5 Hz
    assert kinds.count(mavlink.MAVLink_odometry_message) == 101 + 11 + 11


@pytest.mark.process
def test_taipan_replay_of_a_realistic_sitl_log_agrees(realistic, capsys):
    from taipan.cli import main
    assert main(["replay", "--sitl", str(realistic.logs["sitl"])]) == 0
    assert "AGREE" in capsys.readouterr().out


@pytest.mark.process
def test_realistic_runs_are_deterministic_for_a_seed(realistic, tmp_path):
    same = realistic_run(tmp_path / "same")
    assert sitl_stream(same.logs["sitl"]) == sitl_stream(realistic.logs["sitl"])
    other = realistic_run(tmp_path / "other", seed=1)
    a, b = sitl_stream(other.logs["sitl"]), sitl_stream(realistic.logs["sitl"])
    assert len(a) == len(b) and a != b
    # The truth of the first frame is the same (the seed is the sensors'), its measurements are not.
    first_truth = [r for d, r in a if d == "out" and frame_header(r)[0] == mavlink.MAVLINK_MSG_ID_ODOMETRY][0]
    assert first_truth in [r for d, r in b]


def test_runconfig_world_fields_reach_the_simulator_as_flags():
    from taipan_sitl.__main__ import parse_args, resolve_world
    cfg = RunConfig(world="ideal", sensors="default", seed=5, delay_ms=40.0, hydro_scale=0.7,
                    environment={"buoyancy_trim": 0.01, "current_ned": (0.1, 0.0, 0.0), "surface": True})
    args = parse_args(sitl_argv(cfg)[3:])          # past the interpreter, "-m" and the module
    world, vehicle = resolve_world(args, load_vehicle())
    assert world.name == "ideal" and world.sensors.name == "default" and args.seed == 5
    assert world.delay_frames == 2 and world.hydro_scale == 0.7 and vehicle["Zw"] == load_vehicle()["Zw"] * 0.7
    assert world.environment == Environment(buoyancy_trim=0.01, current_ned=(0.1, 0.0, 0.0), surface=True)


def test_a_world_file_may_schedule_faults(tmp_path):
    """`[faults] schedule` (taipan_sitl.sensing.faults): entries checked at load, the first bad one named."""
    from taipan_sitl.files.world import WorldError, load_world
    text = load_world("realistic").path.read_text(encoding="utf-8")
    good = tmp_path / "faulty.toml"
    good.write_text(text + '\n[faults]\nschedule = { value = ["baro_freeze@50", "fin_stuck=1@30+5"], unit = "-", '
                    'source = "a test" }\n', encoding="utf-8")
    assert load_world(good).faults == ("baro_freeze@50", "fin_stuck=1@30+5")
    assert load_world("realistic").faults == ()
    bad = tmp_path / "bad.toml"
    bad.write_text(text + '\n[faults]\nschedule = { value = ["baro_freeze=3@50"], unit = "-", source = "x" }\n',
                   encoding="utf-8")
    with pytest.raises(WorldError, match="faults.schedule.*SIM_BARO_FREEZE: 3 refused"):
        load_world(bad)
