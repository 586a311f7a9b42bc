"""What the two processes recorded at run time of the fins and the estimate, read back from the autopilot's
log where `taipan.launch.run_logs` would otherwise replay them (the simulator for the fin's angle, the
autopilot for its estimate: 2-3 s of CPU for a 120 s run, benchmarks/README.md "Reading a run back"):

- the fin's angle at each frame: the SITL's ACTUATOR_OUTPUT_STATUS `actuator[0]` of that frame, which
  travels in the frame's datagram and so is in the autopilot's log beside its HIL_SENSOR (docs/mavlink.md
  "Sim link" 2a). It is the state the simulator integrated from, the one the fin replay recomputes:
  the float32 of the replay's angle, bit for bit (tests/test_recorded_run.py);
- the estimate the law was given at each lockstep frame: the autopilot's `estimate` DEBUG_FLOAT_ARRAY
  (`taipan_link.law_telemetry`), built right after it answered the frame from the same observation the
  law read, float32 on the wire; with the truth estimator the estimate is the truth ODOMETRY itself, so
  its error is 0 wherever the truth is.

Where a log does not have them (one written before the estimate array; a real-time run, whose arrays
follow the ticks and not the frames; a frame without its law array; a damaged file), the answer is None
and the caller replays, as it did before.
"""
from __future__ import annotations

import math

import numpy as np

from autopilot.estimation.estimators import TRUTH
from autopilot.estimation.observation import Observation
from taipan_link.law_telemetry import LAW_ARRAY_NAME, estimate_array_values

# Trajectory.meta["delta_s_source"] of a fin's angle read from the frames (`taipan run` prints the source
# only when it is the command).
RECORDED_FIN_SOURCE = "the simulator's ACTUATOR_OUTPUT_STATUS of each frame (float32)"
Errors = dict[int, tuple[float, ...]]   # frame time_usec -> (depth, pitch, w, q) estimate - truth


class FrameRecords:
    """Collects, during `run_logs.read_autopilot_log`'s one walk through an autopilot log, each frame's
    truth and fin angle and the autopilot's arrays; then gives the estimation error without a replay."""

    def __init__(self, estimator: str, lockstep: bool):
        self.estimator, self.lockstep = estimator, lockstep
        self.frames: list[tuple[int, tuple[float, ...] | None]] = []   # (time_usec, truth at it or None)
        self.estimates: dict[int, tuple[float, ...]] = {}   # time_usec -> the `estimate` array's values
        self.answered: set[int] = set()   # time_usec of each depth_law array: the frames whose telemetry was built
        self._status: tuple[int, float] | None = None   # the last ACTUATOR_OUTPUT_STATUS: (time_usec, actuator[0])

    def actuators(self, msg) -> None:
        """An ACTUATOR_OUTPUT_STATUS (decoded frame)."""
        self._status = (msg.time_usec, msg.actuator[0])

    def fin_at(self, time_usec: int) -> float:
        """The stern planes' angle (rad) the SITL reported with the frame at time_usec; NaN if it did not."""
        status = self._status
        return status[1] if status is not None and status[0] == time_usec else math.nan

    def frame(self, time_usec: int, truth: Observation | None) -> None:
        """A HIL_SENSOR at time_usec, with the truth observation as it stands then (a re-sent frame once)."""
        if self.frames and self.frames[-1][0] == time_usec:
            return
        if truth is None or truth.time_usec != time_usec:   # no truth of this frame
            self.frames.append((time_usec, None))
        else:
            self.frames.append((time_usec, (truth.depth, truth.pitch, truth.w, truth.q)))

    def array(self, document: dict) -> None:
        """A recorded /gcs/out/DEBUG_FLOAT_ARRAY document."""
        name, t = document["name"], document["time_usec"]
        if name == LAW_ARRAY_NAME:
            self.answered.add(t)
        else:
            values = estimate_array_values(name, document["data"])
            if values is not None:   # the float32 sent (its 9 digits identify it), null a non-finite one
                self.estimates[t] = tuple(math.nan if v is None else float(np.float32(v)) for v in values)

    def estimation(self) -> tuple[Errors, int] | None:
        """({frame time_usec: estimate - truth}, frames without an estimate), as
        `run_logs.estimation_series` has them; None if the log does not say (replay it)."""
        truth = self.estimator == TRUTH
        # Every frame's telemetry built (its law array), so that a frame without an estimate array had
        # none; and, from the sensor estimator, at least one: a log from before the array has none.
        if not self.lockstep or not self.frames or not (truth or self.estimates) \
                or any(t not in self.answered for t, _ in self.frames):
            return None
        errors: Errors = {}
        missing = 0
        for t, real in self.frames:
            estimate = real if truth else self.estimates.get(t)
            if estimate is None or real is None:
                missing += 1
                continue
            errors[t] = tuple(e - r for e, r in zip(estimate, real))
        return errors, missing
