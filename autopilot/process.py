"""The autopilot process: two UDP links around ``AutopilotCore`` and the loop that drives it.

Lockstep: the loop only moves messages; the core steps when a HIL_SENSOR arrives, on simulation time.
Real time: ``core.tick`` runs when a new HIL_SENSOR arrives, as ArduPilot's main loop runs on the arrival
of its IMU samples, so the answer leaves within the tick's own work of its frame; the SITL paces the
frames on the wall clock (rate x speedup). Without frames (before the first, a late one, a quiet SITL) a
deadline scheduler ticks on its own at its last deadline + k / (rate x speedup) (wall clock, monotonic),
its deadlines computed from k, never from the previous wake-up, so sleep error does not drift. The tick's
own clock is k / rate, simulated time. A tick that ends after its next deadline skips the ticks it missed
(counted) instead of bursting to catch up. Lateness (from the frame, or from the own deadline) and period
statistics are printed at exit and on SIGUSR1.

The GCS link (docs/mavlink.md "Who may command"): telemetry goes to the GCS that owns the vehicle, the
address of the last valid frame from system SYSID_MYGCS (signed, when signing is on); the answers to a
request go to the address it came from, so several GCSs each hear their own. A parameter listing is
paced: at most PARAM_VALUES_PER_PASS PARAM_VALUE per control tick (lockstep: per loop pass), at most
MAX_PARAM_LISTS listings at once (one kept for the owner), a PARAM_REQUEST_LIST from an address whose
listing runs or began under PARAM_LIST_HOLDOFF_S ago dropped: no GCS traffic multiplies into such work.
"""
from __future__ import annotations

import math
import select
import sys
import time
from typing import Callable
from collections import deque

from autopilot.core import GCS, SIM, USEC, AutopilotCore
from taipan_link.endpoint.links import GcsLink, Link
from taipan_link.endpoint.rx_budget import RxBudget, drops_metadata
from autopilot.scheduler_stats import SchedulerStats
from autopilot.protocol.stations import Stations

MAV_SEVERITY_ERROR = 3   # MAVLink MAV_SEVERITY_ERROR (common.xml)

IDLE_HEARTBEAT_S = 1.0   # wall-clock heartbeat while no frames flow (docs/mavlink.md)
FRAME_SILENCE_S = 1.0    # frames this far apart mean the SITL is not running
LOCKSTEP_POLL_S = 0.005  # how long the loop waits on the sim link before looking at the GCS link
# Lockstep, no frame for this long (a paused or stopped SITL): the loop sleeps on both sockets at once
# until a datagram or the next idle heartbeat, instead of waking every LOCKSTEP_POLL_S. Frames come
# every few milliseconds while the simulation runs, so this never delays one.
LOCKSTEP_IDLE_AFTER_S = 0.1
IDLE_WAIT_MAX_S = 0.25   # one such sleep at most: a stop signal is seen this late
# PARAM_REQUEST_LIST pacing: 10 per pass is 500 PARAM_VALUE/s at the 50 Hz default, a whole table in 0.1 s;
# the hold-off is MAVProxy's and QGroundControl's retry interval, so a GCS that retries is not starved.
PARAM_VALUES_PER_PASS = 10
PARAM_LIST_HOLDOFF_S = 1.0
MAX_PARAM_LISTS = 4
# Real time: the GCS link's share of each control period. A datagram costs the loop 50-100 us (decode,
# checks, answer: benchmarks/README.md "Hostile GCS traffic"), so a flood of 20 000/s would need the whole
# CPU and more; past its share the GCS link waits (the kernel drops what its socket buffer cannot hold)
# and the rest of the period is the sim link's and the control tick's. A quarter of 20 ms at 50 Hz is
# 50-100 datagrams a tick, 2 500-5 000/s: a hundred times what a GCS sends. It is read in batches of
# GCS_BATCH, the budget checked between them, so one batch bounds the overrun: two datagrams (a packed
# 64 KB one takes ~1.4 ms to read and count), batch after batch for GCS_SLICE_S while datagrams wait.
GCS_SHARE = 0.25
GCS_BATCH = 2
GCS_SLICE_S = 0.001
# The GCS link's frames and bytes decoded, (frames, bytes) a wall second and in a burst (token buckets,
# taipan_link.endpoint.rx_budget; a 64 KB datagram carries ~5,000 frames). A GCS sends tens of frames a second
# and bursts of a few tens: one address 500/s in bursts of 50, all but the owner's 2,000/s in bursts of 100,
# at 20-50 us a frame handled and recorded. Why, and the drops' record: docs/mavlink.md "Hostile input".
GCS_SOURCE_RATE, GCS_SOURCE_BURST = (500, 32_000), (50, 4_096)
GCS_TOTAL_RATE, GCS_TOTAL_BURST = (2_000, 128_000), (100, 16_384)
DROPS_EVERY_S = 1.0
# Real time, frames flowing at the control rate: a new HIL_SENSOR starts the tick at once (the latency from a
# frame to its answer is the tick's work, not the phase between two clocks), but never sooner than
# FRAME_TICK_MIN of a period after the last tick, so frames sent too fast cannot make the law run faster than
# twice its rate; the own clock takes over FRAME_SLACK of a period after a frame was due (a late frame, a
# quiet SITL).
FRAME_TICK_MIN = 0.5
FRAME_SLACK = 0.5
FRAME_STEP_TOLERANCE = 0.01   # of a period: frames' times are whole microseconds of k / rate


def frame_starts_tick(before_us: int | None, now_us: int | None, sim_period: float) -> bool:
    """Real time: a new frame came, one control period of simulated time after the one before, so the
    SITL runs at our rate and its frames may start the ticks. Frames at another rate (a SITL started with
    another --rate), a first one or one after a gap leave the ticks to the own clock, which keeps the rate."""
    if now_us is None or before_us is None or now_us == before_us:
        return False
    return abs((now_us - before_us) - sim_period * USEC) <= FRAME_STEP_TOLERANCE * sim_period * USEC


class AutopilotProcess:
    """Moves messages between the links and the core. Never lets one bad message stop the loop."""

    def __init__(self, core: AutopilotCore, sim_link: Link, gcs_link: GcsLink, recorder=None, stderr=sys.stderr,
                 speedup: float = 1.0, outs=()):
        if not (math.isfinite(speedup) and speedup > 0.0):
            raise ValueError(f"speedup must be a finite number > 0, got {speedup!r}")
        self.core = core
        self.speedup = float(speedup)   # real time: simulated seconds per wall second
        self.links = {SIM: sim_link, GCS: gcs_link}
        self.gcs_link = gcs_link     # the same, typed as what it is besides a Link (signing, poll_from)
        self.recorder = recorder
        self.stderr = stderr
        self.stopping = False
        self.internal_errors = 0
        self.recording_reported = False
        self.last_sim_send = -math.inf
        self.scheduler = SchedulerStats(1.0 / (core.rate_hz * self.speedup))   # wall periods
        self._started = time.monotonic()
        # address -> (started, PARAM_VALUEs to send, for the owner)
        self.param_lists: dict[tuple, tuple[float, deque, bool]] = {}
        self.param_lists_dropped = 0   # PARAM_REQUEST_LISTs dropped by the pacing
        self.gcs_budget_exhausted = 0  # real time: ticks whose GCS_SHARE ran out (GCS datagrams left waiting)
        # Refilled at each control period in real time, at each loop pass in lockstep (wall time both).
        self.rx_budget = RxBudget(GCS_SOURCE_RATE, GCS_SOURCE_BURST, GCS_TOTAL_RATE, GCS_TOTAL_BURST)
        gcs_link.rx_budget = self.rx_budget
        self._drops_due = self._started + DROPS_EVERY_S
        # called about once a second from the loop (the signing timestamps' save)
        self.on_second: Callable[[], None] | None = None
        self.stations = Stations(outs)   # telemetry's destinations besides the owner

    # ------------------------------------------------------------------ plumbing
    def _send(self, outgoing, gcs_to=None) -> None:
        """Send; GCS messages go to `gcs_to` (the asker of what they answer) or else to the owner GCS."""
        if not outgoing:   # most messages ask for no answer: nothing to send, nothing to check
            return
        if self.recorder is not None:
            self.recorder.set_sim_time_ns(self.core.clock_us * 1000)
        batches: list[tuple[str, list]] = []   # each link's run of messages in one datagram (send_all)
        for link, msg in outgoing:
            if batches and batches[-1][0] == link:
                batches[-1][1].append(msg)
            else:
                batches.append((link, [msg]))
        for link, messages in batches:
            if link == SIM:
                self.last_sim_send = time.monotonic()
            to = gcs_to if link == GCS else None
            # Telemetry (no asker) goes to the owner and to every other station (autopilot.protocol.stations).
            copies = self.stations.copies(self.links[GCS].remote, time.monotonic()) \
                if link == GCS and gcs_to is None else ()
            try:
                self.links[link].send_all(messages, to, copies)
            except ValueError:   # one cannot be encoded (our bug, not fatal): the others still go
                for msg in messages:
                    try:
                        self.links[link].send(msg, to)
                    except ValueError as exc:
                        self._internal_error(f"not sent: {exc}")
        if self.recorder is not None and not self.recording_reported and not self.recorder.ok:
            # Once, when the recording goes bad (disk full, I/O error): the GCS hears it, the loop goes on.
            self.recording_reported = True
            self._send(self.core.text(MAV_SEVERITY_ERROR, self.recorder.health))

    def _stamp_wall(self) -> None:
        """The wall clock the core times GCS heartbeats on (its GCS failsafe), in both modes."""
        self.core.wall_us = int((time.monotonic() - self._started) * USEC)

    def _handle(self, link: str, msg, sender=None, signed: bool = False) -> None:
        self._stamp_wall()
        authenticated = owner = True
        if link == GCS:
            gcs_link = self.gcs_link
            authenticated = signed or not gcs_link.signing
            owner = authenticated and self.core.gcs.owner_id(msg)
            if owner:
                gcs_link.remote = sender   # the owner: telemetry goes to it from now on
            if msg.get_type() == "HEARTBEAT" and authenticated:   # with a key, no unsigned beat takes a slot
                self.stations.heartbeat(sender, time.monotonic())
            if msg.get_type() == "PARAM_REQUEST_LIST" and not self._param_list_allowed(sender, owner):
                self.param_lists_dropped += 1
                return
        try:
            # The sim link's answer goes before the GCS streams are built: the SITL steps meanwhile.
            outgoing = self.core.handle_message(link, msg, telemetry=link != SIM, authenticated=authenticated)
        except Exception as exc:  # noqa: BLE001 - network input must never stop the vehicle
            self._internal_error(f"{msg.get_type()} on {link} dropped: {type(exc).__name__}: {exc}")
            return
        if link == GCS and msg.get_type() == "PARAM_REQUEST_LIST":
            self.param_lists[sender] = (time.monotonic(), deque(outgoing), owner)
            return
        self._send(outgoing, sender if link == GCS else None)
        if link == SIM:
            self._send(self.core.pending_telemetry())

    def _mission_service(self) -> None:
        """A mission upload's resend and timeout, on the wall clock (autopilot.protocol.mission_protocol)."""
        if self.core.mission.upload is not None:
            self._stamp_wall()
            self._send(self.core.mission.service())

    def _param_list_allowed(self, sender, owner: bool) -> bool:
        """One listing per address at a time; the owner's always has room (MAX_PARAM_LISTS - 1 for the
        others), so strangers filling the slots cannot keep it from its parameters."""
        running = self.param_lists.get(sender)
        if running is not None and (running[1] or time.monotonic() - running[0] < PARAM_LIST_HOLDOFF_S):
            return False
        if owner:
            return True
        busy = sum(1 for _, queue, for_owner in self.param_lists.values() if queue and not for_owner)
        return busy < MAX_PARAM_LISTS - 1

    def _pace_param_lists(self) -> None:
        """Up to PARAM_VALUES_PER_PASS of the listings in progress, shared out in turn."""
        budget = PARAM_VALUES_PER_PASS
        now = time.monotonic()
        for address, (started, queue, _) in list(self.param_lists.items()):
            n = min(len(queue), max(1, budget // max(1, len(self.param_lists))))
            if n and budget > 0:
                self._send([queue.popleft() for _ in range(n)], address)
                budget -= n
            if not queue and now - started >= PARAM_LIST_HOLDOFF_S:
                del self.param_lists[address]

    def _new_gcs_period(self) -> None:
        """A new period of the GCS link's frame budget; once a second, what it dropped goes to the log."""
        self.rx_budget.new_period(self.links[GCS].remote)
        if time.monotonic() >= self._drops_due:
            self._log_drops()
            if self.on_second is not None:
                self.on_second()

    def _log_drops(self) -> None:
        now = time.monotonic()
        self._drops_due = now + DROPS_EVERY_S
        drops = self.rx_budget.take_drops()
        if drops and self.recorder is not None:
            record = drops_metadata(drops, now - self._started, DROPS_EVERY_S)
            self.recorder.add_metadata("taipan.gcs_dropped", record)

    def _internal_error(self, text: str) -> None:
        self.internal_errors += 1
        if self.internal_errors <= 20:  # enough to diagnose, never a flood
            print(f"taipan-autopilot: {text}", file=self.stderr, flush=True)

    def _service(self, link: str, timeout_s: float, limit: int | None = None) -> bool:
        """Handle what is waiting on one link (GCS: at most `limit` datagrams); True if a HIL_SENSOR came
        in."""
        got_frame = False
        if link == GCS:
            polled = self.gcs_link.poll_from(timeout_s) if limit is None else \
                self.gcs_link.poll_from(timeout_s, limit)
            for msg, sender, signed in polled:
                self._handle(GCS, msg, sender, signed)
        else:
            for msg in self.links[link].poll(timeout_s):
                got_frame |= msg.get_type() == "HIL_SENSOR"
                self._handle(link, msg)
        self.core.link_errors = sum(link.stats.bad_datagrams for link in self.links.values())
        return got_frame

    def _service_gcs(self, until: float) -> None:
        """GCS batches one after the other while datagrams wait, until `until` (monotonic)."""
        stats = self.links[GCS].stats
        while True:
            before = stats.rx_datagrams + stats.rx_errors
            self._service(GCS, 0.0, GCS_BATCH)
            if stats.rx_datagrams + stats.rx_errors - before < GCS_BATCH or time.monotonic() >= until:
                return

    # ------------------------------------------------------------------ loops
    def run(self) -> int:
        if self.core.lockstep:
            self._run_lockstep()
        else:
            self._run_realtime()
        self._log_drops()   # the last second's
        return 0

    def _run_lockstep(self) -> None:
        last_frame = -math.inf
        next_idle = time.monotonic()
        while not self.stopping:
            gcs_waiting, sim_waiting = self._readable(LOCKSTEP_POLL_S)
            if gcs_waiting:
                self._new_gcs_period()
                self._service_gcs(time.monotonic() + GCS_SLICE_S)
            self._mission_service()
            if sim_waiting and self._service(SIM, 0.0):
                last_frame = time.monotonic()
            if self.param_lists:
                self._pace_param_lists()
            now = time.monotonic()
            if self.core.sim_started and now - last_frame > FRAME_SILENCE_S:
                # says so once per silence; disarmed, a lockstep SITL may be holding on purpose
                self._send(self.core.frames_stopped() if self.core.armed else
                           self.core.frames_stopped("no frames from the SITL while disarmed (paused)", paused=True))
            if now - last_frame > FRAME_SILENCE_S and now >= next_idle:
                # One hello a second at most, however it was triggered (arming sends one at once).
                self._send(self.core.idle(sim_hello=now - self.last_sim_send >= IDLE_HEARTBEAT_S))
                next_idle = now + IDLE_HEARTBEAT_S
            if now - last_frame > LOCKSTEP_IDLE_AFTER_S and not self.param_lists:
                self._wait_any(max(0.0, next_idle - now) if now - last_frame > FRAME_SILENCE_S
                               else last_frame + FRAME_SILENCE_S - now)

    def _readable(self, timeout_s: float) -> tuple[bool, bool]:
        """(GCS, sim link): which have a datagram waiting, after waiting up to `timeout_s` for one. One
        system call where reading each link in turn would take two that fail and raise."""
        try:
            ready = select.select(list(self.links.values()), (), (), timeout_s)[0]
        except (OSError, ValueError, TypeError):   # closed under us, or a link with no socket:
            time.sleep(min(timeout_s, LOCKSTEP_POLL_S))   # no busy loop; then read both
            return True, True
        return self.links[GCS] in ready, self.links[SIM] in ready

    def _wait_any(self, timeout_s: float) -> None:
        """Sleep until a datagram waits on either link or `timeout_s` (at most IDLE_WAIT_MAX_S) has passed."""
        self._readable(min(timeout_s, IDLE_WAIT_MAX_S))

    def _run_realtime(self) -> None:
        sim_period = 1.0 / self.core.rate_hz          # the tick's clock: simulated time
        period = sim_period / self.speedup            # the deadlines: wall time
        next_deadline = time.monotonic()
        k = 0
        previous_tick = None
        gcs_budget = GCS_SHARE * period
        while not self.stopping:
            deadline, frame_at, framed = next_deadline, None, False
            gcs_spent = 0.0
            self._new_gcs_period()
            while True:  # service both links until the deadline or a new frame, the GCS within its share
                if gcs_spent < gcs_budget:
                    began = time.monotonic()
                    self._service_gcs(began + min(GCS_SLICE_S, gcs_budget - gcs_spent))
                    gcs_spent += time.monotonic() - began
                    if gcs_spent >= gcs_budget:
                        self.gcs_budget_exhausted += 1
                remaining = deadline - time.monotonic()
                if remaining <= 0.0 or self.stopping:
                    break
                before = self.core.sensor_time_us
                self._service(SIM, min(remaining, 0.002))
                if frame_starts_tick(before, self.core.sensor_time_us, sim_period):   # act on it now, as
                    framed = True                                 # ArduPilot's loop on its IMU's samples
                    arrived = time.monotonic()
                    earliest = arrived if previous_tick is None else previous_tick + FRAME_TICK_MIN * period
                    if arrived >= earliest:
                        frame_at = arrived
                        break
                    # Too soon after the last tick (which the own clock made, just before the frame came):
                    # act on it at the earliest allowed moment, and the next frames then start ticks.
                    deadline = min(deadline, earliest)
            if self.stopping:
                break
            woke = time.monotonic()
            self.scheduler.add(woke - (deadline if frame_at is None else frame_at),
                               None if previous_tick is None else woke - previous_tick)
            previous_tick = woke
            self._stamp_wall()
            try:
                outgoing = self.core.tick(round(k * sim_period * USEC), telemetry=False)
            except Exception as exc:  # noqa: BLE001 - a control-law bug must not stop the loop
                self._internal_error(f"tick {k} failed: {type(exc).__name__}: {exc}")
                outgoing = []
            self._send(outgoing)   # the answer first: the streams are built after it has gone
            try:
                self._send(self.core.due_telemetry())
            except Exception as exc:  # noqa: BLE001 - as the tick's
                self._internal_error(f"telemetry of tick {k} failed: {type(exc).__name__}: {exc}")
            self._mission_service()
            if self.param_lists:
                self._pace_param_lists()
            done = time.monotonic()
            self.core.loop_load_permille = int(1000 * (done - woke) / period)  # SYS_STATUS.load
            # Frames flowing: the next is due a period after this one, and the own clock waits
            # FRAME_SLACK longer, so it fires only when a frame is late or the SITL has gone quiet.
            # Otherwise the own clock's deadlines, k periods from its last one (no drift).
            next_deadline = woke + period * (1.0 + FRAME_SLACK) if framed else deadline + period
            if done > next_deadline:
                self.scheduler.overruns += 1
            behind = math.floor((done - next_deadline) / period) + 1 if done > next_deadline else 0
            if behind > 0:   # deadlines already past when this tick ended: skipped, not burst through
                self.scheduler.missed += behind
                next_deadline += behind * period
            k += 1 + behind
