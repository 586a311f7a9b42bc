"""The simulator process: the TAIPAN model behind PX4's simulator protocol on a UDP sim link.

Per frame at simulation time t it sends HIL_STATE_QUATERNION, the truth ODOMETRY, the DVL's ODOMETRY
when it sampled (if the world has one) and HIL_SENSOR (the sensor suite's measurements: the tick the
autopilot steps on), plus a HEARTBEAT once per simulated second, and applies the HIL_ACTUATOR_CONTROLS
that answers it, delay_frames frames later (the world's latency). Lockstep (default): wait for the
answer echoing t, then integrate one period: as fast as the two processes allow, and deterministic;
with `pause_disarmed`, an answer that says disarmed holds the simulation (no frames, blocked on the
socket) until the autopilot says it is armed. Real time: frames on a wall-clock deadline, `speedup`
simulated seconds per wall second, the latest good command applied. docs/mavlink.md "Sim link" is the
specification; this module knows nothing of the autopilot beyond those messages. The simulator itself
(frames, answers, the latency, the step, the clock) is `taipan_sitl.core.SitlCore`: this module only
waits, paces and moves its messages over the link.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, TextIO

from pymavlink.dialects.v20 import common as mavlink

from taipan_sitl.dynamics import model as m
from taipan_sitl.core import SitlCore, SitlStats  # noqa: F401 - SitlStats: the process's statistics
from taipan_sitl.sensing.faults import Faults
# The frames' names, importable from here as they always were.
from taipan_sitl.frames import (ATMOSPHERE_PA, COMPONENT_ID, CONTROL_CHANNELS, EARTH_RADIUS_M,  # noqa: F401
                                GRAVITY, MAG_NED_GAUSS, ORIGIN, ORIGIN_LAT_DEG, ORIGIN_LON_DEG,
                                PAPER_FIN_BOUND, SEAWATER_DENSITY, SENSOR_FIELDS, STATE_BOUND, SYSTEM_ID,
                                USEC, USED_CHANNELS, WATER_TEMPERATURE_C, command_from_controls,
                                frame_messages, frame_time_usec, local_to_global, pressure_hpa,
                                rotation_body_to_ned, rotation_rows)
from taipan_sitl.sensing.sensors import SensorSuite

if TYPE_CHECKING:
    from taipan_link.endpoint.links import Link


class SimClock(Protocol):
    """What the loop needs of its recorder (a taipan_link McapRecorder): the simulation's clock."""

    def set_sim_time_ns(self, t: int | None) -> None: ...

EXIT_OK, EXIT_USAGE, EXIT_PEER_LOST, EXIT_DIVERGED = 0, 2, 3, 4

# Real-time pacing factor (simulated seconds per wall second). Below a tenth a frame at the lowest rate
# (1 Hz) would take longer than the autopilot-lost timeout's default (5 s) to come. Above 100 the
# deadlines ask, at the default 50 Hz, for 5000 frames and control ticks a wall second, past what the
# two processes exchange flat out (benchmarks/bench_lockstep.py): frames would only be late; lockstep
# is the way to go as fast as the machine allows.
SPEEDUP_MIN, SPEEDUP_MAX = 0.1, 100.0
PAUSE_POLL_S = 0.25   # paused: how long one wait on the socket lasts (a stop signal is seen this late)
# The compiled step (taipan_sitl.batch.compiled_step), loading since the process started: frame 0 waits for
# it at most this long when the cache holds it (loaded in ~1 s, mostly while the autopilot starts), so a
# run is compiled from its first period; a compilation to do is never waited for (it switches in mid-run).
COMPILED_WAIT_S = 5.0


def check_speedup(speedup: float) -> float:
    """The pacing factor, or ValueError saying its range."""
    if isinstance(speedup, bool) or not isinstance(speedup, (int, float)) or not math.isfinite(speedup) \
            or not SPEEDUP_MIN <= speedup <= SPEEDUP_MAX:
        raise ValueError(f"{speedup!r} is not a number within [{SPEEDUP_MIN:g}, {SPEEDUP_MAX:g}]")
    return float(speedup)



def home_args(home: tuple | None) -> dict:
    """Sitl's origin and heading keywords from a --home (lat, lon[, heading in degrees]); {} for None."""
    if home is None:
        return {}
    return {"origin": (float(home[0]), float(home[1])),
            "heading": math.radians(home[2]) if len(home) > 2 else 0.0}


@dataclass
class Sitl:
    """The simulation loop around a sim link (taipan_link.endpoint.links.Link: a MavlinkUdpLink, or a
    MemoryLink in process)."""

    model: m.TaipanModel
    link: Link
    rate_hz: float = 50.0
    realtime: bool = False
    duration_s: float | None = None
    timeout_s: float = 5.0
    initial_depth: float = 0.0
    stderr: TextIO = sys.stderr
    recorder: SimClock | None = None
    sensors: SensorSuite | None = None   # None: the perfect suite (the paper's exact measurements)
    dvl: bool = False                    # send the DVL's ODOMETRY when it samples
    delay_frames: int = 0                # the answer to frame k drives the integration from frame k + this
    speedup: float = 1.0                 # real time: simulated seconds per wall second
    pause_disarmed: bool = False         # lockstep: no frames while the autopilot is disarmed
    faults: Faults = field(default_factory=Faults)   # SIM_* fault injection (taipan_sitl.sensing.faults)
    origin: tuple = ORIGIN               # home: (lat, lon) in degrees of the local NED origin (--home)
    heading: float = 0.0                 # initial heading, rad from north (--home's third value)
    stats: SitlStats = field(default_factory=SitlStats)

    def __post_init__(self):
        check_speedup(self.speedup)   # the core checks delay_frames
        self.core = SitlCore(self.model, self.rate_hz, duration_s=self.duration_s,
                             initial_depth=self.initial_depth, heading=self.heading, sensors=self.sensors,
                             dvl=self.dvl, delay_frames=self.delay_frames, faults=self.faults,
                             origin=self.origin, stats=self.stats,
                             log=lambda line: print(line, file=self.stderr, flush=True))
        self.stopping = False          # set by a signal handler: finish the frame, then stop
        self._set_clock()  # sim time exists from the start: what arrives before frame 0 is at t = 0

    # ---------------------------------------------------------------- the core's state
    @property
    def sim(self):
        return self.core.sim

    @property
    def command(self):
        return self.core.command

    @property
    def latest(self):
        return self.core.latest

    @property
    def time_usec(self) -> int:
        return self.core.time_usec

    # ---------------------------------------------------------------- helpers
    def _finished(self) -> bool:
        return self.stopping or self.core.finished

    def _set_clock(self) -> None:
        if self.recorder is not None:
            self.recorder.set_sim_time_ns(self.time_usec * 1000)

    def _flush(self) -> None:
        """What the core said (STATUSTEXT), sent now."""
        for msg in self.core.flush():
            self.link.send(msg)

    def _send_frame(self, encoded: tuple | None = None) -> None:
        """This frame, one datagram where the link can; `encoded`: (messages, frames) the link encoded
        while the answer was out, sent as they are if they are this frame's."""
        messages = self.core.frame()
        self._flush()   # what building the frame said goes before it
        if encoded is not None and encoded[0] is messages:
            self.link.send_encoded(messages, encoded[1])
        else:
            self.link.send_all(messages)

    def _next_frame(self) -> tuple | None:
        """The next frame computed while the autopilot works on this one (`SitlCore.next_frame`), and
        encoded where the link can."""
        messages = None if self.stopping else self.core.next_frame()
        self._flush()
        return None if messages is None else (messages, self.link.encode_ahead(messages))

    def _advance(self) -> bool:
        ok = self.core.advance()
        self._flush()
        return ok

    def _warn(self, text: str, severity=mavlink.MAV_SEVERITY_WARNING) -> None:
        self.core.warn(text, severity)
        self._flush()

    def _receive(self, msg) -> bool:
        answered = self.core.receive(msg)
        self._flush()
        return answered

    def _peer_exited(self, watch) -> None:
        """The autopilot's process has exited: its port is anyone's now, and nothing from it is read."""
        self._warn(f"autopilot (pid {watch.pid}) exited: port {watch.port} no longer heard",
                   mavlink.MAV_SEVERITY_CRITICAL)

    def _peer_lost(self, waited_s: float) -> None:
        self.stats.peer_lost += 1
        self._warn(f"autopilot stopped answering ({waited_s:.1f} s); fins neutral",
                   mavlink.MAV_SEVERITY_CRITICAL)
        self.core.neutral()

    # ---------------------------------------------------------------- phases
    def wait_for_autopilot(self) -> bool:
        """No frames until the autopilot has said anything. False if told to stop meanwhile.

        A link given its peer (`--peer-port`) hears nobody else already; one that was not is tied here
        to the first address that talked: frames keep going to it, and nobody else's messages are read."""
        while not self.stopping:
            if self.link.poll(0.1):
                self.link.lock_peer()
                self.link.watch_peer(self._peer_exited)
                return True
        return False

    def run(self) -> int:
        if not self.wait_for_autopilot():
            return EXIT_OK
        if self.model.compiled is not None:
            self.model.compiled.wait_if_warm(COMPILED_WAIT_S)
        return self._run_realtime() if self.realtime else self._run_lockstep()

    def _run_lockstep(self) -> int:
        """Frames for t = 0, 1/rate, ... up to and including the duration (so the autopilot sees the
        final state), integrating one period after each answer, or while it is awaited when the
        command is delayed (`_next_frame`)."""
        ready = None   # this frame, encoded while the last answer was out
        while True:
            self._set_clock()
            self._send_frame(ready)
            ready = self._next_frame()
            if not self._await_answer():
                return EXIT_OK if self.stopping else EXIT_PEER_LOST
            if self._finished():
                return EXIT_OK
            if self.pause_disarmed and not self.core.answer_armed and not self._wait_armed():
                return EXIT_OK if self.stopping else EXIT_PEER_LOST
            if not self._advance():
                return EXIT_DIVERGED

    def _await_answer(self) -> bool:
        """Wait for the HIL_ACTUATOR_CONTROLS echoing this frame's time. A rejected answer still counts."""
        deadline = time.monotonic() + self.timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0 or self.stopping:
                if not self.stopping:
                    self._peer_lost(self.timeout_s)
                return False
            answered = False
            for msg in self.link.poll(min(remaining, 0.1)):  # the whole batch, so every message counts
                answered = self._receive(msg) or answered
            if answered:
                return True

    def _wait_armed(self) -> bool:
        """Lockstep, the last answer disarmed: no frame until the autopilot says it is armed (a HEARTBEAT
        or an answer with the armed flag), blocked on the socket meanwhile, so a paused simulation costs
        nothing and records only what the autopilot sends (its 1 Hz heartbeat). The autopilot counts as
        lost after `timeout_s` of silence, as in the exchange. False if stopped or lost."""
        heard = time.monotonic()
        while not self.stopping:
            messages = self.link.poll(PAUSE_POLL_S)
            now = time.monotonic()
            for msg in messages:
                heard = now
                kind = msg.get_type()
                if kind == "PARAM_SET":
                    self.core.param_set(msg)
                    self._flush()
                flags = {"HEARTBEAT": "base_mode", "HIL_ACTUATOR_CONTROLS": "mode"}.get(kind)
                if flags is not None and getattr(msg, flags) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                    self.core.answer_armed = True
                    return True
            if now - heard > self.timeout_s:
                self._peer_lost(now - heard)
                return False
        return False

    def _run_realtime(self) -> int:
        """Frame k at start + k / rate on the wall clock (computed from k: no drift), the latest good
        command applied; frames up to and including the duration, like lockstep."""
        period = 1.0 / (self.rate_hz * self.speedup)   # wall seconds per frame
        start = time.monotonic()
        last_answer = start
        lost = False
        while True:
            self._set_clock()
            self._send_frame()
            if self._finished():
                return EXIT_OK
            deadline = start + (self.sim.periods + 1) * period
            while True:
                for msg in self.link.poll(max(0.0, deadline - time.monotonic())):
                    kind = msg.get_type()
                    if kind == "PARAM_SET":
                        self.core.param_set(msg)
                    accepted = kind == "HIL_ACTUATOR_CONTROLS" and self.core.accept(msg)
                    self._flush()
                    if accepted:
                        last_answer = time.monotonic()
                        if lost:
                            lost = False
                            self._warn("autopilot answering again", mavlink.MAV_SEVERITY_NOTICE)
                if time.monotonic() >= deadline or self.stopping:
                    break
            now = time.monotonic()
            if not lost and now - last_answer > self.timeout_s:
                lost = True
                self._peer_lost(now - last_answer)
            if now > deadline + period:
                self.stats.late_frames += 1
            if not self._advance():
                return EXIT_DIVERGED
