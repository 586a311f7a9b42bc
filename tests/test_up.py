"""`taipan up` as a SITL user expects it: real time by default with telemetry from the first second,
`--speedup N` as a pacing factor, `--lockstep` paused (no frames, no CPU, no log growth) while disarmed,
and `--instance I` for several vehicles side by side (docs/usage.md "taipan up")."""
from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from groundstation.client import GroundStation
from taipan import cli
from taipan.processes import free_udp_port
from taipan_link.udp import MavlinkUdpLink
from taipan_sitl.model import TaipanModel
from taipan_sitl.process import SPEEDUP_MAX, SPEEDUP_MIN, Sitl, check_speedup

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED


class ScriptedAutopilot:
    """The autopilot's side of a lockstep link in memory: answers frame k armed or not (`armed_at(k)`);
    while the SITL waits paused, each poll gives one disarmed heartbeat until `resume_after` polls, then
    an armed one. `events` is what crossed the link, in order."""

    def __init__(self, armed_at, resume_after=3):
        self.armed_at, self.resume_after = armed_at, resume_after
        self.pending = [mavlink.MAVLink_heartbeat_message(12, 0, 0, 0, 3, 3)]
        self.events: list[tuple] = []
        self.frame = -1
        self.reply_to_sender = True

    def send(self, msg):
        self.events.append(("sent", msg.get_type()))
        if msg.get_type() == "HIL_SENSOR":
            self.frame += 1
            self.pending.append(mavlink.MAVLink_hil_actuator_controls_message(
                msg.time_usec, [0.2, 0.0, 0.5] + [0.0] * 13, ARMED if self.armed_at(self.frame) else 0, 1))

    def poll(self, timeout_s=0.0):
        if self.pending:
            out, self.pending = self.pending, []
            return out
        # Nothing pending: the SITL is waiting paused (lockstep answers are always pending).
        paused = sum(1 for e in self.events if e[0] == "paused poll")
        self.events.append(("paused poll",))
        return [mavlink.MAVLink_heartbeat_message(12, 0, ARMED if paused >= self.resume_after else 0, 0, 3, 3)]


def test_a_pausing_lockstep_sitl_sends_nothing_while_disarmed_and_resumes_on_arming_unchanged():
    """Frame 2's answer says disarmed: no message leaves the SITL until the autopilot's heartbeat says
    armed (after three disarmed ones), then frame 3 follows; the trajectory is the one of a SITL that
    never paused on the same answers (a pause holds the simulation, it changes nothing of it)."""
    model = TaipanModel()
    link = ScriptedAutopilot(lambda k: k != 2)
    paused = Sitl(model, link, duration_s=5 / 50, pause_disarmed=True, stderr=io.StringIO())
    assert paused.run() == 0
    frames = [i for i, e in enumerate(link.events) if e == ("sent", "HIL_SENSOR")]
    assert len(frames) == 6   # t = 0 .. 5 frames
    # After frame 2's answer: three disarmed heartbeats and the armed one, nothing sent, then frame 3.
    between = link.events[frames[2] + 1:frames[3] + 1]
    assert between[:4] == [("paused poll",)] * 4
    assert [e[1] for e in between[4:]] == ["HIL_STATE_QUATERNION", "ODOMETRY", "HIL_SENSOR"]
    plain = Sitl(model, ScriptedAutopilot(lambda k: k != 2), duration_s=5 / 50, stderr=io.StringIO())
    assert plain.run() == 0
    assert np.array_equal(paused.sim.state, plain.sim.state) and paused.time_usec == plain.time_usec


def test_a_pausing_sitl_counts_a_silent_autopilot_as_lost():
    class Silent(ScriptedAutopilot):
        def poll(self, timeout_s=0.0):
            if self.pending:
                out, self.pending = self.pending, []
                return out
            time.sleep(min(timeout_s, 0.05))
            return []
    said = io.StringIO()
    sitl = Sitl(TaipanModel(), Silent(lambda k: False), timeout_s=0.2, pause_disarmed=True, stderr=said)
    assert sitl.run() == 3 and "stopped answering" in said.getvalue()


def test_speedup_is_a_finite_factor_within_its_stated_range():
    assert check_speedup(1) == 1.0 and check_speedup(SPEEDUP_MAX) == SPEEDUP_MAX
    for bad in (0, -1, SPEEDUP_MIN / 2, SPEEDUP_MAX * 2, float("nan"), float("inf"), True, "2"):
        with pytest.raises(ValueError):
            check_speedup(bad)


@pytest.mark.parametrize("argv, flag", [
    (["up", "--speedup", "0"], "--speedup"), (["run", "--speedup", "inf"], "--speedup"),
    (["up", "--speedup", "1e9"], "--speedup"), (["up", "--instance", "-1"], "--instance"),
    (["up", "--lockstep", "--speedup", "2"], "--speedup"),
])
def test_bad_pacing_or_instance_is_refused_naming_the_flag(argv, flag, capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(argv)
    assert stop.value.code == 2
    assert flag in capsys.readouterr().err.strip().splitlines()[-1]


# ---------------------------------------------------------------------------------- real processes
def _tree(root: int) -> list[int]:
    """`root` and every process below it (the recorders fork writer processes)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            children.setdefault(int(stat[stat.rindex(")") + 2:].split()[1]), []).append(int(entry))
    found, todo = [], [root]
    while todo:
        pid = todo.pop()
        found.append(pid)
        todo += children.get(pid, [])
    return found


def _cpu_s(pids) -> float:
    """utime + stime of these processes, seconds (/proc/<pid>/stat fields 14 and 15)."""
    ticks = 0
    for pid in pids:
        with contextlib.suppress(OSError):
            stat = Path(f"/proc/{pid}/stat").read_text()
            fields = stat[stat.rindex(")") + 2:].split()
            ticks += int(fields[11]) + int(fields[12])
    return ticks / os.sysconf("SC_CLK_TCK")


@contextlib.contextmanager
def taipan_up(tmp_path, *flags):
    proc = subprocess.Popen([sys.executable, "-m", "taipan", "up", "--log-dir", str(tmp_path), *flags],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        yield proc
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err


def _boot_ms_rate(link, span_s: float, timeout_s: float = 30.0):
    """(wall seconds from the first HEARTBEAT to the first GLOBAL_POSITION_INT, time_boot_ms advance per
    wall second over `span_s`), as a listening GCS receives them."""
    deadline = time.monotonic() + timeout_s
    first_heartbeat = None
    samples = []
    while time.monotonic() < deadline and not (samples and samples[-1][0] - samples[0][0] >= span_s):
        for msg in link.poll(0.05):
            now = time.monotonic()
            if msg.get_type() == "HEARTBEAT" and first_heartbeat is None:
                first_heartbeat = now
            elif msg.get_type() == "GLOBAL_POSITION_INT" and first_heartbeat is not None:
                samples.append((now, msg.time_boot_ms))
    assert samples, "no GLOBAL_POSITION_INT"
    (w0, b0), (w1, b1) = samples[0], samples[-1]
    return samples[0][0] - first_heartbeat, (b1 - b0) / 1000.0 / (w1 - w0)


@pytest.mark.process
@pytest.mark.parametrize("flags, rate", [((), 1.0), (("--speedup", "4"), 4.0)])
def test_up_is_real_time_by_default_with_position_from_the_first_second_and_speedup_paces_it(
        tmp_path, flags, rate):
    """No flags: GLOBAL_POSITION_INT (the sensor estimator's, lat = lon = 0: no fix under water) within
    2 s of the first heartbeat, disarmed, and the vehicle's clock advancing 1.00 +- 0.05 s per wall
    second; --speedup 4 the same at 4 x (+- 5 %)."""
    with MavlinkUdpLink("gcs", bind=("127.0.0.1", 0), reply_to_sender=True) as link, \
            taipan_up(tmp_path, "--gcs-port", str(link.port), *flags):
        latency, measured = _boot_ms_rate(link, 3.0 if rate == 1.0 else 2.0)
    assert latency < 2.0
    assert measured == pytest.approx(rate, rel=0.05)


def listen(gcss, seconds: float) -> None:
    """Be the ground stations for `seconds`: their 1 Hz heartbeat, and hear what comes."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for gcs in gcss:
            gcs.pump(0.02)


def _free_port_pair() -> int:
    """A port P with P + 10 free too (instances 0 and 1 of one --gcs-port)."""
    for _ in range(50):
        port = free_udp_port()
        if port + 10 <= 65535:
            with contextlib.suppress(OSError), MavlinkUdpLink("probe", bind=("127.0.0.1", port + 10)):
                return port
    raise RuntimeError("no free port pair")


@pytest.mark.process
def test_two_lockstep_instances_pause_while_disarmed_and_each_flies_to_its_setpoint(tmp_path):
    """Instances 0 and 1 of `up --lockstep`: telemetry to --gcs-port and --gcs-port + 10, system ids 1
    and 2. Disarmed, the two pairs and their recorders use under 10 % of one core and their logs grow
    by under 1 MB a minute (pro rata); armed, each dives to its own setpoint."""
    base = _free_port_pair()
    with contextlib.ExitStack() as stack:
        ups = [stack.enter_context(taipan_up(tmp_path / f"i{i}", "--lockstep", "--gcs-port", str(base),
                                             "--instance", str(i))) for i in (0, 1)]
        gcss = [stack.enter_context(GroundStation.connect(f"udp:127.0.0.1:{base + 10 * i}")) for i in (0, 1)]
        for i, gcs in enumerate(gcss):
            beat = gcs.wait_heartbeat(30.0)
            assert beat.get_srcSystem() == 1 + i
        logs = [tmp_path / f"i{i}" for i in (0, 1)]

        def size() -> int:
            return sum(f.stat().st_size for d in logs for f in d.glob("*.mcap"))

        listen(gcss, 1.5)   # up, disarmed: past the first frame and the autopilot's 1 s silence notice
        pids = [pid for up in ups for pid in _tree(up.pid)]
        cpu0, size0, wall0 = _cpu_s(pids), size(), time.monotonic()
        listen(gcss, 3.0)   # three seconds as a GCS spends them: heartbeats, listening
        wall = time.monotonic() - wall0
        cpu, grown = _cpu_s(pids) - cpu0, size() - size0
        assert cpu / wall < 0.10, f"{cpu:.2f} s CPU in {wall:.1f} s paused"
        assert grown < 1e6 * wall / 60.0, f"logs grew {grown} bytes in {wall:.1f} s paused"
        for i, gcs in enumerate(gcss):
            gcs.set_mode("ALT_HOLD")
            gcs.set_depth(0.3 + 0.2 * i)
            gcs.arm()
        for i, gcs in enumerate(gcss):
            gcs.wait_for(lambda m: m.get_type() == "LOCAL_POSITION_NED" and abs(m.z - (0.3 + 0.2 * i)) < 0.05,
                         30.0, f"instance {i} at its setpoint")
