"""The simulator without sockets, the mirror of the autopilot's `AutopilotCore`: the next frame's messages,
the answer taken (the command it asks for, through the command latency's FIFO), the period integrated,
and the state and the simulation clock held.

Whatever drives it (the process's sim link in `taipan_sitl.process`, the in-memory loop of
`taipan.closed_loop`, a replay) calls, per lockstep frame: `frame()` (send it), `next_frame()` (while
the answer is out), `receive(msg)` for each message that comes until it says the answer came, then
`advance()`. What the core has to say (a STATUSTEXT: a refused command, a fault set, the divergence)
waits in `outbox` until the driver sends it (`flush()`), at the point the frame exchange has reached,
so every driver puts it in the same place of the stream. Real time calls `accept`, `neutral` and
`advance` on its own clock. docs/mavlink.md "Sim link" is the specification.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from taipan_sitl.dynamics import model as m
from taipan_sitl.sensing.faults import FaultError, Faults, FaultySensors
from taipan_sitl.frames import (ORIGIN, PAPER_FIN_BOUND, STATE_BOUND, USEC, command_from_controls,  # noqa: F401
                                frame_messages, frame_time_usec)
from taipan_sitl.sensing.sensors import SensorSuite, load_sensors
from taipan_sitl.dynamics.simulation import Simulation


class _Ahead(NamedTuple):
    """The next period integrated before the answer came (`SitlCore.next_frame`): the command it used,
    the state, and the next frame's messages (None if the state left the bounds)."""
    command: np.ndarray
    state: np.ndarray
    messages: list | None


@dataclass
class SitlStats:
    frames: int = 0
    rejected_commands: int = 0   # NaN, out of range, unused channel set
    stale_answers: int = 0       # lockstep: answers echoing another frame's time
    late_frames: int = 0         # real time: deadlines missed
    peer_lost: int = 0           # times the autopilot went quiet


class SitlCore:
    """One simulated vehicle on the sim link's messages, with no I/O (`log`, if given, gets each warning
    as a line for a terminal)."""

    def __init__(self, model: m.TaipanModel, rate_hz: float = 50.0, *, duration_s: float | None = None,
                 initial_depth: float = 0.0, heading: float = 0.0, state=None,
                 sensors: SensorSuite | None = None, dvl: bool = False, delay_frames: int = 0,
                 faults: Faults | None = None, origin: tuple = ORIGIN, stats: SitlStats | None = None,
                 log: Callable[[str], None] | None = None):
        if isinstance(delay_frames, bool) or not isinstance(delay_frames, int) or delay_frames < 0:
            raise ValueError(f"delay_frames must be a whole number of frames >= 0, got {delay_frames!r}")
        self.model = model
        self.rate_hz = rate_hz
        self.duration_s = duration_s
        self.dvl = dvl
        self.delay_frames = delay_frames
        self.faults = Faults() if faults is None else faults
        self.origin = origin
        self.stats = SitlStats() if stats is None else stats
        self.log = log
        self.outbox: list = []    # STATUSTEXTs not sent yet (`flush`)
        if sensors is None:       # the perfect suite: the paper's exact measurements
            sensors = SensorSuite(load_sensors("perfect"), 0, model.environment.surface)
        self.sensors = FaultySensors(sensors, self.faults, lambda text: self.warn(text, mavlink.MAV_SEVERITY_NOTICE))
        if state is None:
            state = model.trim_state(depth=initial_depth, heading=heading)
        self.sim = Simulation(model, rate_hz, state=state)
        self.command = model.trim_command()     # what the integration applies now
        self.latest = self.command              # the last good command received
        # The latency: commands wait here whole frames (so lockstep stays deterministic); the trim
        # command fills the pipe until the first answer comes out of it.
        self._pipe = deque([self.command] * delay_frames)
        self.paper = model.ideal_fins
        self.answer_armed = True       # the last answer's armed flag (lockstep)
        self._next_heartbeat_us = 0
        self._ahead: _Ahead | None = None   # the next period, computed while the answer is out
        self._ready: _Ahead | None = None   # this frame, computed ahead
        self._awaiting: int | None = None   # lockstep: the time the answer must echo, until it comes

    # ---------------------------------------------------------------- clock and what the core says
    @property
    def time_usec(self) -> int:
        return frame_time_usec(self.sim.periods, self.rate_hz)

    @property
    def finished(self) -> bool:
        """The duration is reached: this frame is the last (the autopilot sees the final state)."""
        return self.duration_s is not None and self.time_usec >= self.duration_s * USEC - 0.5

    def warn(self, text: str, severity=mavlink.MAV_SEVERITY_WARNING) -> None:
        if self.log is not None:
            self.log(f"taipan-sitl: t={self.time_usec / USEC:.3f} s: {text}")
        self.outbox.append(mavlink.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50], 0, 0))

    def flush(self) -> list:
        """What the core has said since the last flush, to send now."""
        out, self.outbox = self.outbox, []
        return out

    # ---------------------------------------------------------------- frames
    def _datagram(self, t: int, frame: list) -> list:
        """What frame t sends: the heartbeat (when due at t) first and HIL_SENSOR last. The autopilot acts
        on HIL_SENSOR, so nothing of frame t arrives after it and both sides record the same order on
        every run."""
        if t < self._next_heartbeat_us:
            return frame
        return [mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                  mavlink.MAV_STATE_ACTIVE, 3), *frame]

    def frame(self) -> list:
        """This frame's messages (built now, or computed ahead by `next_frame`); the answer awaited from
        here is the one echoing its time."""
        t = self.time_usec
        ready, self._ready = self._ready, None
        if ready is None or ready.messages is None:     # (None only for a state out of bounds: never ready)
            messages = self._datagram(t, frame_messages(self.model, self.sim.state, self.command, t,
                                                        self.sensors, self.dvl, self.origin))
        else:
            messages = ready.messages
        if t >= self._next_heartbeat_us:
            self._next_heartbeat_us = t + USEC
        self.stats.frames += 1
        self._awaiting = t
        return messages

    def next_frame(self) -> list | None:
        """Lockstep with a delayed command: the next period's command is already in the pipe, so the
        period and the next frame are computed (the messages returned, for a link to encode) while the
        autopilot works on this frame: the two processes then run side by side. The same operations in
        the same order as after the answer, the sensors' draws included: the log is the same. None when
        there is nothing to gain (no delay: the next period needs the answer) or no next frame."""
        self._ahead = None
        if not self._pipe or self.finished:
            return None
        command = self._pipe[0]
        acting = self._acting(command)
        state = self.sim.integrate(acting)
        if not (np.abs(state) < STATE_BOUND).all():   # diverged: said where the period is taken (advance)
            self._ahead = _Ahead(command, state, None)
            return None
        t = frame_time_usec(self.sim.periods + 1, self.rate_hz)
        self._ahead = _Ahead(command, state, self._datagram(t, frame_messages(
            self.model, state, acting, t, self.sensors, self.dvl, self.origin)))
        return self._ahead.messages

    # ---------------------------------------------------------------- what comes back
    def receive(self, msg) -> bool:
        """One message from the autopilot (lockstep); True if it is the answer awaited, the
        HIL_ACTUATOR_CONTROLS echoing this frame's time (a refused one still counts as the answer)."""
        kind = msg.get_type()
        if kind == "PARAM_SET":
            self.param_set(msg)
        if kind != "HIL_ACTUATOR_CONTROLS":
            return False
        if msg.time_usec != self._awaiting:
            self.stats.stale_answers += 1
            return False
        self._awaiting = None
        self.accept(msg)
        self.answer_armed = bool(msg.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        return True

    def accept(self, msg) -> bool:
        """Take one HIL_ACTUATOR_CONTROLS if valid; count it and hold the last command if not."""
        try:
            self.latest = command_from_controls(msg.controls, self.model.fin_max_rad, self.model.rpm_max,
                                                self.paper)
            return True
        except ValueError as exc:
            self.stats.rejected_commands += 1
            if self.stats.rejected_commands == 1:
                self.warn(f"actuator command rejected ({exc}); holding the last good one")
            return False

    def param_set(self, msg) -> None:
        """A SIM_* fault set at run time (PARAM_SET on the sim link, relayed by the autopilot): in force
        from the next frame sampled; a bad name or value is refused with a STATUSTEXT."""
        raw = msg.param_id
        name = (raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)).rstrip("\x00")
        try:
            self.faults.set(name, msg.param_value)
        except FaultError as exc:
            self.warn(str(exc)[:50])

    def neutral(self) -> None:
        """The vehicle's own failsafe: at once, not through the command latency (commands in flight lost)."""
        neutral = np.array([0.0, 0.0, 0.0])
        self.command = self.latest = neutral
        self._pipe = deque([neutral] * self.delay_frames)

    # ---------------------------------------------------------------- the period
    def _acting(self, command: np.ndarray) -> np.ndarray:
        """What the actuators do with `command` (a stuck fin, a lost propeller:
        taipan_sitl.sensing.faults)."""
        return self.faults.actuate(command, self.model.fin_max_rad)

    def advance(self) -> bool:
        """Integrate one period on the command delay_frames old (or take the one `next_frame` integrated
        on that same command); False (said) if the model left the finite numbers."""
        ahead, self._ahead = self._ahead, None
        pipe = self._pipe
        if pipe:
            pipe.append(self.latest)
            commanded = pipe.popleft()
        else:
            commanded = self.latest
        self.command = self._acting(commanded)
        if ahead is not None and ahead.command is commanded:
            state = self.sim.step_to(ahead.state)
        else:
            state = self.sim.advance(self.command)
        if (np.abs(state) < STATE_BOUND).all():  # False for NaN too
            self._ready = ahead if ahead is not None and ahead.command is self.command else None
            return True
        self.warn("simulation diverged (state out of bounds); stopping", mavlink.MAV_SEVERITY_EMERGENCY)
        return False
