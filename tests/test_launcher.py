"""`taipan run` / `taipan up`: the whole system as real processes on loopback (ephemeral ports).

What this checks: a lockstep run reaches 2 m with each controller and matches the in-process run of
the same controller; two lockstep runs are identical; a parameter changed over MAVLink mid-run changes
the control; failures (a dead process, a refused configuration) end the run with an error and no
process left behind.
"""
import dataclasses
import io
import json
import math
import os
import pty
import re
import select
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from autopilot.laws.controllers import make_controller
from autopilot.parameters.params import CONTROLLER_NAMES
from groundstation.client import GroundStation
from sim_relay import AtFrames
from taipan.comparison.inprocess import make_plant, run_one
from taipan.metrics import SETTLE_BAND
from taipan.launch.processes import WRITER_NICENESS, LaunchError
from taipan.progress import Progress
from taipan.launch.run_logs import (LogError, read_autopilot_log, replay_fins, replay_fins_realtime,
                             trajectory_from_logs)
from taipan.launch.recorded_run import RECORDED_FIN_SOURCE
from taipan.launch.runs import KEPT_STREAMS, QUIET_STREAMS, RunConfig, run_sitl
from taipan.comparison.scenarios import get_scenario
from taipan_link import iter_records, read_metadata
from taipan_link.endpoint.identity import frame_identity
from taipan_sitl.run_record import SitlRunRecord
from taipan_sitl.files.vehicle import DEFAULT_VEHICLE, load_vehicle

# Simulated seconds per controller, enough to be inside the settling band of taipan.metrics (SETTLE_BAND,
# 2 % of the 2 m step) at the end: PD is the paper's slow, exponential one (1.970 m at 40 s in process);
# the sliding controllers are within 3 cm by 20 s.
DURATION_S = {"pd": 45.0, "smc": 25.0, "twisting": 25.0, "supertwisting": 25.0}
REACH_M = SETTLE_BAND * 2.0

# Process run against in-process run of the same model, controller and rate. The one difference is that
# the autopilot process observes the state through ODOMETRY's float32 (relative rounding 6e-8) where the
# in-process loop uses float64; the closed loop is stable, so the gap stays at that order. Measured over
# 60 s with saturated fins, worst of the four: z 1.3e-7 m, theta 1.3e-8 rad, q 4.1e-8 rad/s, w 1.1e-8 m/s,
# u 6.1e-8 m/s, fin angle 2.3e-7 rad (Super-Twisting 1.2e-6 rad: its |sigma|^0.5 term has an infinite
# slope at sigma = 0 and amplifies the rounding). The tolerances leave a factor of 20 to 100 on those.
STATE_TOL = {"z": 1e-5, "theta": 1e-6, "q": 2e-6, "w": 1e-6, "u": 5e-6}
FIN_TOL_RAD = {"pd": 1e-5, "smc": 1e-5, "twisting": 1e-5, "supertwisting": 1e-4}


def taipan(*args, timeout=180, **kw):
    return subprocess.run([sys.executable, "-m", "taipan", *args], capture_output=True, text=True,
                          timeout=timeout, **kw)


def alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is dead: the launcher reaped it unless it is still our direct child.
    with open(f"/proc/{pid}/stat") as stat:
        return stat.read().split()[2] != "Z"


@pytest.fixture(scope="module")
def in_process():
    vehicle, scenario = load_vehicle(DEFAULT_VEHICLE), get_scenario("paper")
    plant = make_plant(vehicle, scenario, "saturated")
    return lambda controller: run_one(plant, scenario, controller, "saturated")


@pytest.mark.parametrize("controller", ["pd", "smc", "twisting", "supertwisting"])
@pytest.mark.process
def test_lockstep_run_reaches_2m_and_matches_the_in_process_run(controller, tmp_path, in_process, capsys):
    from taipan.cli import main  # the command's code in this process; SITL and autopilot are processes

    duration = DURATION_S[controller]
    # The truth estimator: the run is compared with the in-process runner, which observes the truth.
    code = main(["run", "--controller", controller, "--depth", "2", "--duration", f"{duration:g}",
                 "--world", "ideal", "--estimator", "truth", "--log-dir", str(tmp_path), "--json"])
    out = capsys.readouterr()
    assert code == 0, out.err
    report = json.loads(out.out)
    assert {"controller", "metrics", "final_depth", "sim_time_s", "wall_time_s", "processes",
            "logs", "estimator", "estimation_error"} <= set(report)
    assert report["estimator"] == "truth" and report["estimation_error"]["depth"]["max"] == 0.0
    assert report["controller"] == controller
    assert report["sim_time_s"] == duration
    assert abs(report["final_depth"] - 2.0) < REACH_M
    assert report["metrics"]["final_depth_m"] == report["final_depth"]
    pids = report["processes"]
    assert pids["sitl"] != pids["autopilot"] and not alive(pids["sitl"]) and not alive(pids["autopilot"])

    process_run = trajectory_from_logs(report["logs"]["autopilot"], report["logs"]["sitl"], controller,
                                       "paper")
    reference = in_process(controller)  # 60 s; the process run also has the frame at t = duration
    assert len(process_run.t) == round(duration * 50) + 1
    n = len(process_run.t) - 1
    np.testing.assert_array_equal(process_run.t[:n], reference.t[:n])
    for key, tol in STATE_TOL.items():
        a, b = getattr(process_run, key)[:n], getattr(reference, key)[:n]
        assert np.max(np.abs(a - b)) < tol, key
    assert np.max(np.abs(process_run.delta_s[:n] - reference.delta_s[:n])) < FIN_TOL_RAD[controller]
    assert process_run.meta["delta_s_source"] == RECORDED_FIN_SOURCE   # the SITL's own, not replayed


def _run(tmp_path, controller="smc", duration=12.0, world="ideal", **kw):
    # The ideal world and the truth estimator: the paper's, which the in-process reference runs in.
    cfg = RunConfig(controller=controller, duration_s=duration, log_dir=str(tmp_path), echo_stderr=False,
                    world=world, estimator="truth")
    return run_sitl(cfg, **kw)


def _run_at(tmp_path, actions, **kw):
    """_run with each of `actions` ({vehicle time in s: action(gcs, procs)}) made while the relay holds
    the frame of its time (tests/sim_relay.py): on that frame, on any machine."""
    at = AtFrames(actions)
    try:
        return _run(tmp_path, on_tick=at.on_tick, sim_relay=at.relay.ports, **kw)
    finally:
        at.relay.close()
        assert at.relay.errors == [] and at.made == sorted(actions)


def _sim_link_frames(log, topic):
    # Whole frames but their sequence number and CRC: the autopilot's idle heartbeats before the first
    # frame are wall-clock timed, so how many frames precede the run may differ.
    return [frame_identity(r.data["_raw"]) for r in iter_records(log, [topic])]


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("baseline"))


@pytest.mark.process
def test_two_lockstep_runs_are_identical(baseline, tmp_path):
    again = _run(tmp_path)
    for key in ("t", "z", "theta", "q", "w", "u", "delta_s_cmd", "delta_s", "sigma", "u_switch", "z_ref"):
        np.testing.assert_array_equal(getattr(again.trajectory, key), getattr(baseline.trajectory, key),
                                      err_msg=key)
    for topic, log in (("/sim/out/HIL_ACTUATOR_CONTROLS", "autopilot"), ("/sim/out/ODOMETRY", "sitl"),
                       ("/sim/out/HIL_SENSOR", "sitl")):
        first, second = _sim_link_frames(baseline.logs[log], topic), _sim_link_frames(again.logs[log], topic)
        assert len(first) == 601 and first == second, topic


@pytest.mark.process
def test_the_run_keeps_only_the_telemetry_it_needs(baseline):
    """Every stream but KEPT_STREAMS is off before the first frame (NAMED_VALUE_FLOAT too), and the law's
    DEBUG_FLOAT_ARRAY still comes at every control tick (601 frames of 12 s at 50 Hz), one a tick, stamped
    with the tick's time, holding the trajectory's sigma, u, z_ref and the law's stern-plane command."""
    log = baseline.logs["autopilot"]
    assert "VFR_HUD" in QUIET_STREAMS and "NAMED_VALUE_FLOAT" in QUIET_STREAMS and "ATTITUDE" in KEPT_STREAMS
    assert not list(iter_records(log, [f"/gcs/out/{name}" for name in QUIET_STREAMS]))
    arrays = [r.data for r in iter_records(log, ["/gcs/out/DEBUG_FLOAT_ARRAY"])]
    ticks = [r.data["time_usec"] for r in iter_records(log, ["/sim/out/HIL_ACTUATOR_CONTROLS"])]
    assert len(arrays) == 601 and [a["time_usec"] for a in arrays] == ticks
    assert {a["name"] for a in arrays} == {"depth_law"} and {a["array_id"] for a in arrays} == {0}
    assert all(a["data"][2] == 2.0 for a in arrays) and not any(any(a["data"][4:]) for a in arrays)
    assert np.array_equal(baseline.trajectory.sigma, [a["data"][0] for a in arrays])   # the run's own sigma
    assert list(iter_records(log, ["/gcs/out/LOCAL_POSITION_NED"])) and list(iter_records(log, ["/gcs/out/ATTITUDE"]))


@pytest.mark.process
@pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="pinning needs two CPUs")
def test_a_lockstep_run_puts_the_sitl_and_the_autopilot_on_a_cpu_each(tmp_path):
    """taipan.launch.processes.place_pair: the two on different CPUs of the launcher's, their writers on
    all of them and niced (WRITER_NICENESS), the pair not."""
    seen = {}

    def look(gcs, procs):   # while the relay holds frame 0: on any machine before the run ends
        seen.update(sitl=os.sched_getaffinity(procs.sitl.pid), autopilot=os.sched_getaffinity(procs.autopilot.pid),
                    writers=[(os.sched_getaffinity(int(c)), os.getpriority(os.PRIO_PROCESS, int(c)))
                             for p in (procs.sitl, procs.autopilot)
                             for c in open(f"/proc/{p.pid}/task/{p.pid}/children").read().split()],
                    nice=[os.getpriority(os.PRIO_PROCESS, p.pid) for p in (procs.sitl, procs.autopilot)])

    _run_at(tmp_path, {0.0: look}, duration=2.0)
    mine = os.sched_getaffinity(0)
    assert len(seen["sitl"]) == len(seen["autopilot"]) == 1 and seen["sitl"] != seen["autopilot"]
    assert seen["sitl"] | seen["autopilot"] <= mine
    assert seen["writers"] == [(mine, WRITER_NICENESS)] * 2
    assert seen["nice"] == [os.getpriority(os.PRIO_PROCESS, 0)] * 2


@pytest.mark.process
def test_parameter_changed_mid_run_changes_the_control(baseline, tmp_path):
    """Switch CTRL_TYPE from smc to pd over MAVLink while the relay holds the frame of 5 s."""
    def switch(gcs, procs):
        gcs.set_param("CTRL_TYPE", CONTROLLER_NAMES.index("pd"))

    changed, base = _run_at(tmp_path, {5.0: switch}).trajectory, baseline.trajectory
    # Identical up to the held frame, whose step is the PD law's: delta = -G1 (z - z_ref) + G2 theta +
    # G3 q on the observed state, clipped at the fin limit (both laws saturate the fin for a while, so
    # the commands themselves part later).
    k = int(np.searchsorted(changed.t, 5.0 - 1e-9))
    assert changed.t[k] == pytest.approx(5.0, abs=1e-9)
    np.testing.assert_array_equal(changed.z[:k + 1], base.z[:k + 1])
    np.testing.assert_array_equal(changed.delta_s_cmd[:k], base.delta_s_cmd[:k])
    assert np.any(changed.sigma[k - 1:k] != 0.0)   # SMC's sliding variable until then
    pd = make_controller("pd", 50.0)
    fin_max = math.radians(changed.meta["params"]["FIN_MAX_DEG"])
    expected = [np.clip(pd.step((w, q, th, z), zr).delta_s, -fin_max, fin_max)
                for w, q, th, z, zr in zip(changed.w[k:], changed.q[k:], changed.theta[k:], changed.z[k:],
                                           changed.z_ref[k:])]
    np.testing.assert_allclose(changed.delta_s_cmd[k:], expected, atol=1e-6)  # float32 on the wire
    assert np.all(changed.sigma[k:] == 0.0)  # PD has no sliding variable
    assert np.max(np.abs(changed.delta_s_cmd[k:] - base.delta_s_cmd[k:])) > 0.01  # a real change


@pytest.mark.process
def test_the_fin_replay_refuses_a_log_it_does_not_reproduce(baseline):
    """The recorded commands replayed on another fin model (ideal fins instead of the saturated ones the
    run had) miss the recorded depths: the trajectory builder refuses instead of inventing fin angles."""
    cols = read_autopilot_log(baseline.logs["autopilot"])
    controls = np.column_stack([cols["stern"], cols["rudder"], cols["propeller"]])
    run = SitlRunRecord.from_metadata(read_metadata(baseline.logs["sitl"]))
    fins, error = replay_fins(baseline.logs["sitl"], run, controls, cols["z"])
    assert error < 1e-6 and np.max(np.abs(fins)) == pytest.approx(math.radians(20.0))
    run = dataclasses.replace(run, paper=True)
    with pytest.raises(LogError, match="replaying the simulator misses the recorded depth"):
        replay_fins(baseline.logs["sitl"], run, controls, cols["z"])


@pytest.mark.process
def test_a_dead_autopilot_fails_the_run_and_leaves_no_process(tmp_path):
    seen = {}

    def kill_autopilot(gcs, procs):   # while the relay holds the frame of 1 s
        seen.update(procs.pids)
        os.kill(procs.autopilot.pid, signal.SIGKILL)

    with pytest.raises(LaunchError, match="taipan-autopilot exited with code -9"):
        _run_at(tmp_path, {1.0: kill_autopilot}, duration=30.0)
    assert seen and not alive(seen["sitl"]) and not alive(seen["autopilot"])


def test_a_refused_configuration_is_a_usage_error_before_any_process(tmp_path, capsys):
    """The `taipan` command's own code, in this process: a parameter or vehicle the run would refuse is
    exit 2 and one line naming it, before any process starts (unmarked: a process would fail the test;
    every flag's own range: tests/test_cli_errors.py)."""
    from taipan.cli import main

    def run(*args):
        code = main(["run", "--log-dir", str(tmp_path), *args])
        return code, capsys.readouterr()

    code, out = run("--duration", "5", "--param", "NO_SUCH_PARAM=1")
    assert code == 2 and "--param" in out.err and "NO_SUCH_PARAM" in out.err
    code, out = run("--duration", "5", "--param", "SMC_ETA=abc")
    assert code == 2 and "NAME=NUMBER" in out.err
    code, out = run("--duration", "5", "--vehicle", "no-such-vehicle")
    assert code == 2 and "--vehicle" in out.err and "no-such-vehicle" in out.err and out.out == ""
    assert not list(tmp_path.iterdir())


@pytest.mark.process
def test_progress_shows_on_a_terminal_and_the_table_follows(tmp_path):
    """`taipan run` on a real pseudo-terminal: a progress line is drawn in place, then the table."""
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "taipan", "run", "--duration", "10", "--log-dir",
                             str(tmp_path)], stdout=slave, stderr=slave, close_fds=True)
    os.close(slave)
    output = b""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.5)
        if ready:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # the terminal closed: the process is gone
                break
            if not chunk:
                break
            output += chunk
        elif proc.poll() is not None:
            break
    os.close(master)
    assert proc.wait(10) == 0
    text = output.decode(errors="replace")
    assert "\rrun  [" in text and "s sim  " in text and "x real time" in text and "  depth " in text
    assert "| smc_i |" in text and "log autopilot:" in text   # the realistic world's default law


@pytest.mark.process
def test_up_serves_a_listening_ground_station_until_interrupted(tmp_path):
    with GroundStation.connect("udp:127.0.0.1:0") as gcs:  # listen, as MAVProxy and QGroundControl do
        port = gcs.link.port
        # Started as a shell starts a background job, with SIGINT ignored: `kill -INT` must still stop it.
        proc = subprocess.Popen([sys.executable, "-m", "taipan", "up", "--realtime", "--gcs-port", str(port),
                                 "--log-dir", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
        try:
            gcs.wait_heartbeat(30.0)
            gcs.set_mode("ALT_HOLD")
            gcs.set_depth(1.0)
            gcs.arm()
            start = gcs.telemetry.vehicle_time_s
            gcs.wait_for(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z > 0.05, 20.0,
                         "the vehicle diving below 5 cm")
            assert gcs.telemetry.vehicle_time_s > (start or 0.0)
        finally:
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "mavproxy.py --master=udp:127.0.0.1:" in out
    match = re.search(r"taipan-sitl pid (\d+).*taipan-autopilot pid (\d+)", out)
    assert match and not alive(int(match[1])) and not alive(int(match[2]))


@pytest.mark.process
def test_compare_via_sitl_gives_the_in_process_metrics(tmp_path):
    """The real-process runner fills the same records, so the comparison's metrics agree. Tolerances: one
    control period (0.02 s) on times; 1e-3 deg/s on the chattering index, whose floor in a process run is
    the float32 rounding of the transported fin command (measured 4e-5 deg/s for SMC over 60 s, against
    60 deg/s for sign-SMC); 0.2 % otherwise, since Super-Twisting's amplified rounding (see FIN_TOL_RAD)
    moves its summed fin travel. Saturated fins: in paper mode Super-Twisting's discrete chattering
    settles into a different pattern once rounding differs (docs/usage.md), which moves its chattering
    metrics though the depths stay within 0.4 mm. The claims' verdicts are the same."""
    import dataclasses

    from taipan.comparison.compare import build_report
    from taipan.comparison.inprocess import run_in_process
    from taipan.comparison.via_sitl import run_via_sitl

    vehicle = load_vehicle(DEFAULT_VEHICLE)
    scenario = dataclasses.replace(get_scenario("paper"), duration_s=15.0)
    controllers, modes = ("smc", "supertwisting"), ("saturated",)
    log = io.StringIO()   # not a terminal: plain lines, the first at once, the last at 2/2
    with Progress(2, "compare via SITL", log, unit="runs") as progress:
        via_sitl = run_via_sitl(vehicle, [scenario], controllers, modes, jobs=2, log_dir=str(tmp_path),
                                progress=progress)
    lines = log.getvalue().splitlines()
    assert lines[0].startswith("compare via SITL  0/2 runs (0%)") and "\r" not in log.getvalue()
    assert lines[-1].startswith("compare via SITL  2/2 runs (100%)") and " 0:00 left  " in lines[-1]
    assert re.search(r"(smc|supertwisting)/saturated/paper 15 s in [\d.]+ s$", lines[-1])
    in_process = run_in_process(vehicle, [scenario], controllers, modes)
    assert [tr.source for tr in via_sitl] == ["sitl", "sitl"]
    assert [len(tr.t) for tr in via_sitl] == [len(tr.t) for tr in in_process] == [750, 750]
    floors = {"chattering_deg_s": 1e-3}
    report_sitl, report_in_process = build_report(via_sitl), build_report(in_process)
    assert [c["holds"] for c in report_sitl["claims"]] == [c["holds"] for c in report_in_process["claims"]]
    for a, b in zip(report_sitl["runs"], report_in_process["runs"]):
        assert (a["controller"], a["mode"]) == (b["controller"], b["mode"])
        # The one metric that differs by design: the process records the command as sent, clipped at
        # the fin limit (HIL_ACTUATOR_CONTROLS is +-1), the in-process record the law's unclipped value.
        assert a["metrics"].pop("peak_delta_s_cmd_deg") == pytest.approx(20.0)
        b["metrics"].pop("peak_delta_s_cmd_deg")
        for key, value in b["metrics"].items():
            other = a["metrics"][key]
            if isinstance(value, float):
                floor = floors.get(key, 0.02 if key.endswith("_time_s") else 1e-6)
                assert other == pytest.approx(value, rel=2e-3, abs=floor), key
            else:
                assert other == value, key


def test_compare_via_sitl_refuses_scenarios_the_processes_cannot_play(tmp_path, capsys):
    from taipan.cli import main

    assert main(["compare", "--via-sitl", "--scenario", "noise", "--no-figures",
                 "--out", str(tmp_path)]) == 1
    assert "only the in-process loop" in capsys.readouterr().err
    assert not (tmp_path / "compare.json").exists()


@pytest.mark.process
def test_realtime_run_is_paced_by_the_wall_clock(tmp_path):
    result = taipan("run", "--realtime", "--duration", "3", "--controller", "smc", "--log-dir", str(tmp_path),
                    "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["wall_time_s"] >= 3.0  # 3 simulated seconds cannot take less in real time
    assert "ticks at 50 Hz" in report["reports"]["autopilot"]  # the deadline scheduler's statistics
    tr = trajectory_from_logs(report["logs"]["autopilot"], report["logs"]["sitl"], "smc", "paper")
    assert tr.t[-1] == 3.0 and np.all(np.diff(tr.t) > 0)
    assert tr.z[-1] > 0.05  # diving towards 2 m
    # The fin metrics come from the fin's angle, as the SITL reported it with each frame, as in lockstep
    # (same units, degrees): it moves at most 60 deg/s (the servo's limit, docs/model.md), where the
    # command jumps. Replaying the simulator on the commands in its log's order gives the same angles
    # (to float32: the report's) and the recorded depths to float32 precision.
    assert report["delta_s_source"] == tr.meta["delta_s_source"] == RECORDED_FIN_SOURCE
    sitl_run = SitlRunRecord.from_metadata(read_metadata(report["logs"]["sitl"]))
    replayed, depth_error = replay_fins_realtime(report["logs"]["sitl"], sitl_run)
    assert depth_error < 1e-5
    replayed_fins = np.array([replayed[int(round(t * 1e6))] for t in tr.t])
    assert np.all(np.abs(tr.delta_s - replayed_fins) <= np.spacing(np.abs(replayed_fins).astype(np.float32)) + 1e-10)
    rate = np.abs(np.diff(np.degrees(tr.delta_s))) / np.diff(tr.t)
    assert rate.max() <= 60.0 * (1 + 1e-6)
    fin, command = np.degrees(tr.delta_s), np.degrees(tr.delta_s_cmd)
    # The dive's first command is the fin limit while the fin starts at trim: it lags the command by more
    # than one frame's travel (1.2 deg at 60 deg/s), and reaches 20 deg no sooner than the servo allows.
    assert command.max() == pytest.approx(20.0) and fin[0] < 1.0 and np.abs(command - fin).max() > 1.2
    assert tr.t[np.argmax(fin > 19.9)] >= (19.9 - fin[0]) / 60.0 - 0.02
    assert report["metrics"]["fin_travel_deg"] == pytest.approx(np.abs(np.diff(np.degrees(tr.delta_s))).sum())
    with pytest.raises(LogError, match="misses the recorded depth"):   # not this run's start: refused
        replay_fins_realtime(report["logs"]["sitl"], dataclasses.replace(sitl_run, initial_depth=0.5))
