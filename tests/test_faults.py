"""Fault injection (taipan_sitl.sensing.faults) and what the autopilot does about it
(autopilot.estimation.sensor_health): the SITL's own loop (`Sitl`) and the autopilot's core on one lockstep
link, every message packed and parsed by pymavlink on the way, in the realistic world (default sensors, DVL,
20 ms, the surface), the smc_i law holding 2 m. The times are simulation time; nothing here waits on the wall
clock."""
from __future__ import annotations

import dataclasses
import io
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.estimation import estimators
from autopilot.core import ALT_HOLD, GCS, MANUAL, SIM, AutopilotCore
from autopilot.parameters.params import CONTROLLER_NAMES, make_param_table
from taipan_sitl.sensing.faults import FaultError, Faults, FaultySensors, parse_entry, parse_schedule
from taipan_sitl.dynamics.model import TaipanModel
from taipan_sitl.process import COMPONENT_ID, SYSTEM_ID, Sitl
from taipan_sitl.sensing.sensors import SensorSuite, load_sensors
from taipan_sitl.files.vehicle import load_vehicle
from taipan_sitl.files.world import delay_frames, load_world
from taipan_link.endpoint.links import MemoryLink

PRESSURE_BIT = mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE


def _roundtrip(msg, mav):
    """msg as the other side reads it: packed, then parsed."""
    return mav.parse_char(bytes(msg.pack(mav)))


class Pair:
    """An AutopilotCore behind Sitl's link (a MemoryLink: `send` gets each message the SITL sent, what the
    core answers waits in `inbox` for the SITL's next poll). Records per frame: the truth depth, the
    estimate, the mode, SYS_STATUS's pressure health, and every STATUSTEXT to the GCS with its frame time."""

    def __init__(self, world="realistic", faults=(), seed=0, controller="smc_i", depth=2.0, duration=60.0,
                 fit="default", start_depth=None, environment=None, params=None):
        w = load_world(world)
        if environment:   # the world's water with these Environment fields changed (trim, current ...)
            w = dataclasses.replace(w, environment=dataclasses.replace(w.environment, **environment))
        table = make_param_table()
        table.set("CTRL_TYPE", CONTROLLER_NAMES.index(controller))
        for name, value in (params or {}).items():
            table.set(name, value)
        self.core = AutopilotCore(depth_setpoint=depth, table=table, start_when_armed=True,
                                  estimator=estimators.build("sensors", table.values(), fit=fit,
                                                             start_depth=start_depth))
        self._to_core = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self._to_sitl = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self._gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.inbox, self.texts, self.rows = [], [], []
        self.t = 0.0
        self.gcs(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                      1, 0, 0, 0, 0, 0, 0))
        self.gcs(mavlink.MAVLink_set_mode_message(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ALT_HOLD))
        model = TaipanModel(load_vehicle("taipan2003"), environment=w.environment)
        self.link = MemoryLink(lambda msg: (self.send(msg), self._drain())[1], self._idle, SYSTEM_ID, COMPONENT_ID)
        self.sitl = Sitl(model, self.link, duration_s=duration, stderr=io.StringIO(), initial_depth=start_depth or 0.0,
                         sensors=SensorSuite(load_sensors(w.sensors), seed, w.environment.surface), dvl=w.dvl,
                         delay_frames=delay_frames(w.delay_ms, 50.0), faults=Faults(parse_schedule(faults)))

    def gcs(self, msg):
        self._take(self.core.handle_message(GCS, _roundtrip(msg, self._gcs)))

    def _take(self, out):
        for link, m in out:
            if link == SIM:
                self.inbox.append(_roundtrip(m, self._to_sitl))
            elif m.get_type() == "STATUSTEXT":
                self.texts.append((self.t, m.text))

    # the SITL's side of the link
    def send(self, msg):
        m = _roundtrip(msg, self._to_core)
        if m.get_type() == "ODOMETRY" and m.frame_id == mavlink.MAV_FRAME_LOCAL_NED:
            self._truth = m.z
        if m.get_type() == "HIL_SENSOR":
            self.t = m.time_usec / 1e6
        self._take(self.core.handle_message(SIM, m))
        if m.get_type() == "HIL_SENSOR":
            status = self.core.build("SYS_STATUS")[0]
            obs = self.core.estimator.observation
            self.rows.append((self.t, self._truth, obs.depth if obs else math.nan, self.core.mode,
                              bool(status.onboard_control_sensors_health & PRESSURE_BIT)))

    def _drain(self):
        out, self.inbox = self.inbox, []
        return out

    def _idle(self, timeout_s):
        return self._drain() or [_roundtrip(m, self._to_sitl) for link, m in self.core.idle() if link == SIM]

    def run(self):
        assert self.sitl.run() == 0
        return np.array([r[:3] for r in self.rows]), [r[3] for r in self.rows], [r[4] for r in self.rows]


def first(texts, start, after):
    return next((t for t, x in texts if x.startswith(start) and t >= after), None)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_frozen_pressure_is_detected_and_the_vehicle_made_safe(seed):
    """The acceptance of issue 24: the pressure frozen at 50 s at 2 m: flagged stuck (STATUSTEXT and
    SYS_STATUS) within 2.5 s, the truth within 0.5 m of 2 m until the failsafe acts, then its action:
    MANUAL, fins neutral, propeller off; 0.5 % light, the vehicle rises."""
    pair = Pair(faults=("baro_freeze@50",), seed=seed, duration=70.0)
    rows, modes, healthy = pair.run()
    t, truth, est = rows.T
    said = first(pair.texts, "pressure sensor unhealthy: stuck", 50.0)
    acted = first(pair.texts, "failsafe: pressure stuck", 50.0)
    assert said is not None and said - 50.0 <= 2.5
    flagged = t[(t >= 50.0) & ~np.array(healthy)]
    assert flagged.size and flagged[0] - 50.0 <= 2.5
    assert all(healthy[k] for k in np.flatnonzero((t > 20.0) & (t < 50.0)))   # no false alarm before
    assert acted is not None and acted - 50.0 <= 2.5
    assert np.max(np.abs(truth[(t >= 50.0) & (t <= acted)] - 2.0)) < 0.5
    after = np.flatnonzero(t > acted + 0.1)
    assert all(modes[k] == MANUAL for k in after)
    assert np.all(pair.core.controls[:3] == np.zeros(3))
    assert truth[-1] < truth[after[0]] - 0.3          # rising on its buoyancy


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_nan_pressure_costs_no_imu_sample(seed):
    """10 s of NaN pressure at 2 m: every frame still gives an estimate (the IMU and DVL used), not one
    gyro or accelerometer reading dropped, the pressure said non-finite, and the depth estimate within
    6 cm of the truth through it: without pressure the heave is the DVL's velocity rotated by the pitch
    estimate, whose 0.1-0.3 deg error at 1 m/s is 2-5 mm/s (measured 0.4-5.3 cm after 10 s, seeds 0-3)."""
    pair = Pair(faults=("baro_nan@40+10",), duration=55.0, seed=seed)
    pair.core.params.set("FS_SENSOR_ENABLE", 1)     # warn only: the law goes on on the IMU and DVL
    rows, modes, healthy = pair.run()
    t, truth, est = rows.T
    health = pair.core.estimator.health
    assert health.dropped["gyro"] == 0 and health.dropped["accel"] == 0
    assert health.dropped["pressure"] == 100          # 10 s at 10 Hz
    assert not np.isnan(est).any() and len(rows) == 55 * 50 + 1     # an estimate at every frame
    assert first(pair.texts, "pressure sensor unhealthy: non-finite", 40.0) == pytest.approx(40.0, abs=0.11)
    window = (t >= 40.0) & (t <= 50.0)
    assert np.max(np.abs(est[window] - truth[window])) < 0.06
    back = (t > 51.0) & (t <= 55.0)
    assert np.max(np.abs(est[back] - truth[back])) < 0.005       # the pressure back, the error gone
    assert all(m == ALT_HOLD for m in modes)


@pytest.mark.slow
def test_runtime_set_is_deterministic():
    """A SIM_* parameter set on the autopilot's GCS link reaches the SITL as a PARAM_SET and acts from
    first frame the SITL samples after it: two runs with the set at the same frame give the same
    trajectory bit for bit, and it is the scheduled fault's. Set after frame 20.00 s is answered, it goes
    out with the next control step's answer (20.02 s); the SITL has computed frame 20.04 ahead by then
    (the 20 ms delay), so the fault acts from 20.06 s."""
    def run_with_set(at_s):
        pair = Pair(duration=30.0)
        original = pair.send

        def send(msg):
            original(msg)
            if msg.get_type() == "HIL_SENSOR" and msg.time_usec == round(at_s * 1e6):
                pair.gcs(mavlink.MAVLink_param_set_message(1, 1, b"SIM_FIN_STUCK", 1.0,
                                                           mavlink.MAV_PARAM_TYPE_INT32))
        pair.send = send
        return pair.run()[0], pair

    a, pair = run_with_set(20.0)
    b, _ = run_with_set(20.0)
    assert np.array_equal(a, b)
    assert any("SIM_FIN_STUCK = 1" in text for _, text in pair.texts)
    scheduled = Pair(faults=("fin_stuck@20.06",), duration=30.0).run()[0]
    assert np.array_equal(a, scheduled)


def test_ideal_world_exact_sensors_never_unhealthy():
    """The perfect suite's exact readings repeat at a steady hold (float32 on the wire): with the exact
    sensor fit nothing is flagged stuck, ever (autopilot.estimation.sensor_health)."""
    w = load_world("ideal")
    pair = Pair(world="ideal", duration=60.0, controller="pd", fit="exact")
    rows, modes, healthy = pair.run()
    assert all(healthy) and not any("unhealthy" in x for _, x in pair.texts)
    assert w.sensors == "perfect" and abs(rows[-1, 1] - 2.0) < 0.01


def test_fault_entries_parse_and_refuse():
    assert parse_entry("baro_freeze@50").text() == "baro_freeze=1.0@50"
    assert parse_entry("SIM_FIN_DEG=-5@10+2.5").text() == "fin_deg=-5.0@10+2.5"
    for bad in ("baro@1", "baro_freeze=2@1", "baro_glitch@-1", "baro_glitch=nan@1", "fin_stuck@1+0",
                "baro_freeze", "gyr_bias_x=5000@1"):
        with pytest.raises(FaultError):
            parse_entry(bad)


def test_no_fault_changes_nothing_and_a_fault_changes_no_draw():
    """The wrapper returns the suite's own sample while no fault is set; a frozen pressure repeats the
    reading of the frame it froze at, and the other sensors' numbers are the fault-free run's."""
    def samples(faults):
        suite = FaultySensors(SensorSuite(load_sensors("default"), 3), Faults(parse_schedule(faults)))
        out = []
        for k in range(100):
            d = 1.0 + 0.01 * k
            out.append(suite.sample(k * 20_000, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, -9.8), d,
                                    (1.0, 0.0, 0.0)))
        return out
    clean, frozen = samples(()), samples(("baro_freeze@1",))
    assert clean[:50] == frozen[:50]
    assert all(s.pressure_pa == frozen[50].pressure_pa for s in frozen[50:])
    assert [s.gyro for s in clean] == [s.gyro for s in frozen]
    assert [s._replace(pressure_pa=0, pressure_depth=0) for s in clean] == \
        [s._replace(pressure_pa=0, pressure_depth=0) for s in frozen]


@pytest.mark.slow
def test_a_dive_from_rest_at_the_surface_takes_full_rpm_and_says_so():
    """Floating 100 s disarmed (the speed through the water lost), then ALT_HOLD 2 m: the propeller at
    RPM_MAX while at the surface (autopilot.surface_launch), 0.5 m reached within 25 s of arming (38.6 s
    at the speed hold's rpm after 200 s afloat), a STATUSTEXT saying why at once, and one when it left."""
    pair = Pair(duration=150.0)
    pair.core.start_when_armed = False
    pair.gcs(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                  0, 0, 0, 0, 0, 0, 0))
    send = pair.send

    def arm_at_100(msg):
        send(msg)
        if msg.get_type() == "HIL_SENSOR" and msg.time_usec == 100_000_000:
            pair.gcs(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                          1, 0, 0, 0, 0, 0, 0))
    pair.send = arm_at_100
    rows, modes, healthy = pair.run()
    t, truth, est = rows.T
    assert np.max(truth[(t > 80.0) & (t < 100.0)]) < 0.2     # afloat while disarmed (coasted from the trim at first)
    reached = t[(t >= 100.0) & (truth >= 0.5)][0]
    assert reached - 100.0 < 25.0
    said = first(pair.texts, "surface: full rpm to dive", 100.0)
    assert said is not None and said - 100.0 < 0.1
    assert first(pair.texts, "left the surface after", 100.0) < reached
    assert abs(truth[-1] - 2.0) < 0.05


@pytest.mark.slow
def test_a_pressure_glitch_is_refused_by_the_gate_then_called_inconsistent():
    """A 1 m step of the pressure at 50 s: the innovation gate refuses every reading (the estimate and the
    truth stay at 2 m), and after 1 s of it the pressure is inconsistent and the failsafe acts."""
    pair = Pair(faults=("baro_glitch=1@50",), duration=53.0)
    rows, modes, healthy = pair.run()
    t, truth, est = rows.T
    acted = first(pair.texts, "failsafe: pressure inconsistent", 50.0)
    assert acted is not None and 50.9 <= acted <= 51.2
    before = (t >= 50.0) & (t < acted)
    assert np.max(np.abs(est[before] - 2.0)) < 0.01 and np.max(np.abs(truth[before] - 2.0)) < 0.01
    assert pair.core.estimator.health.dropped["pressure"] >= 10


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_start_under_water_zeroes_on_a_known_depth_or_says_what_it_keeps(seed):
    """Started at 2 m: with the start depth known (taipan-autopilot --start-depth) the pressure offset is
    zeroed there and the estimate is within 1 cm of the truth; without it a STATUSTEXT gives the depth the
    reading says, offset included, which the estimate then carries."""
    known = Pair(seed=seed, duration=20.0, start_depth=2.0)
    rows, _, _ = known.run()
    t, truth, est = rows.T
    assert np.max(np.abs(est[t > 5.0] - truth[t > 5.0])) < 0.01
    assert any(x.startswith("depth zeroed on the start depth 2 m") for _, x in known.texts)
    blind = Pair(seed=seed, duration=20.0)
    blind.sitl = Sitl(blind.sitl.model, blind.link, duration_s=20.0, stderr=io.StringIO(), initial_depth=2.0,
                      sensors=SensorSuite(load_sensors("default"), seed), dvl=True, delay_frames=1)
    rows, _, _ = blind.run()
    t, truth, est = rows.T
    said = [x for _, x in blind.texts if "offset not zeroed" in x]
    assert len(said) == 1
    kept = float(np.mean(est[t > 5.0] - truth[t > 5.0]))
    stated = float(said[0].split("(")[1].split(" m")[0])
    assert abs(stated - 2.0 - kept) < 0.02         # what it says is the offset the estimate keeps


@pytest.mark.process
def test_a_fault_set_from_the_ground_station_through_the_processes(tmp_path):
    """Through the real processes: SIM_BARO_FREEZE set on the autopilot's GCS link (taipan run's --param
    path, a PARAM_SET from the owning ground station) reaches the SITL as a PARAM_SET on the sim link,
    which says so; the autopilot flags the pressure stuck and acts; the SITL's log replays bit for bit,
    and so does one with a scheduled fault (taipan-sitl --fault)."""
    from taipan.replay.replay_log import decoded, read_frames
    from taipan.replay.replay_sitl import replay_sitl
    from taipan.launch.runs import RunConfig, run_sitl

    def texts(path):
        return [decoded(raw).text for topic, _, _, raw in read_frames(path)
                if topic.endswith("/STATUSTEXT") and "/out/" in topic]

    cfg = RunConfig(controller="smc_i", depth_m=2.0, duration_s=8.0, log_dir=str(tmp_path), world="realistic",
                    params={"SIM_BARO_FREEZE": 1}, echo_stderr=False)
    result = run_sitl(cfg)
    assert result.exit_codes == {"sitl": 0, "autopilot": 0}
    said = texts(result.logs["autopilot"])
    assert any(x.startswith("SITL: fault SIM_BARO_FREEZE = 1") for x in said)
    assert "pressure sensor unhealthy: stuck" in said and "failsafe: pressure stuck: MANUAL, neutral" in said
    sim_inputs = [decoded(raw).get_type() for topic, _, _, raw in read_frames(result.logs["sitl"])
                  if topic.startswith("/sim/in/")]
    assert "PARAM_SET" in sim_inputs
    assert replay_sitl(result.logs["sitl"]).ok
    scheduled = run_sitl(RunConfig(controller="smc_i", depth_m=2.0, duration_s=8.0, log_dir=str(tmp_path),
                                   world="realistic", faults=("fin_stuck=3@2+3", "fin_deg=-10@2"),
                                   echo_stderr=False))
    assert any("SIM_FIN_STUCK = 3" in x for x in texts(scheduled.logs["sitl"]))
    assert replay_sitl(scheduled.logs["sitl"]).ok


@pytest.mark.process
@pytest.mark.parametrize("argv", [["-m", "taipan_sitl", "--fault", "bogus@1", "--no-log"],
                                  ["-m", "taipan", "run", "--fault", "baro_freeze=2@1"]])
def test_a_bad_fault_on_the_command_line_is_a_one_line_usage_error(argv):
    import subprocess
    import sys
    done = subprocess.run([sys.executable, *argv], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert "fault" in lines[-1] and ("unknown fault 'bogus'" in lines[-1] or "SIM_BARO_FREEZE: 2 refused" in lines[-1])
