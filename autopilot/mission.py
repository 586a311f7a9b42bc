"""Missions without MAVLink: the legs a mission is made of, the upload's state machine and the navigator
that flies the legs in AUTO. The protocol messages are built and read in
``autopilot.protocol.mission_protocol``; docs/mavlink.md "Missions and AUTO" specifies the behaviour.

A mission is a list indexed by MAVLink's ``seq``. Item 0 is home, as on ArduPilot, and is never flown;
AUTO flies items 1.. in order. Each flown item is one leg:

- ``Waypoint``: go to a depth (and, when it has a position, towards a point), then hold ``hold_s``.
- ``Delay``: hold the depth and heading for ``seconds``.
- ``ChangeSpeed``: the speed held from now on (instantaneous).

Times are the autopilot's clock in microseconds (simulation time in lockstep), so a lockstep mission is
flown identically on every run.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from autopilot.estimation.observation import USEC

# ArduSub's WPNAV_RADIUS default (200 cm): the horizontal acceptance radius of a waypoint whose own
# acceptance radius (NAV_WAYPOINT param2) is 0.
DEFAULT_RADIUS_M = 2.0
# A waypoint's depth is reached within this band, at a vertical speed under SETTLED_SPEED: at the depth,
# not passing through it on the way. The band is a choice: 5 % of the paper's 2 m step, wider than the
# 2 % band settling is measured in (docs/controllers.md), so a law that settles reaches it before it has
# settled; a law that holds a depth short by more (the paper's laws in the realistic world) has not
# reached it, and the mission waits, as it should. The speed is a fifth of REF_W_MAX (0.1 m/s, the
# dive rate the depth reference model allows): on the reference's critically damped approach it falls
# below that within about 5 cm of the depth.
DEPTH_BAND_M = 0.1
SETTLED_SPEED = 0.02
# The flat-earth conversion the simulator uses for its geodetic position (WGS-84 equatorial radius), so
# a waypoint's lat/lon lands where GLOBAL_POSITION_INT says the vehicle is.
EARTH_RADIUS_M = 6378137.0
# ArduPilot's mission upload (libraries/GCS_MAVLink/MissionItemProtocol): a request is sent again after
# 1 s without the item, and the upload is cancelled after 8 s without one.
RESEND_US = USEC
UPLOAD_TIMEOUT_US = 8 * USEC
# The store is a list in memory: this bounds what a GCS can make the autopilot hold (ArduPilot's SITL
# keeps 700-odd items in its storage).
MAX_ITEMS = 1000


class Waypoint(NamedTuple):
    depth: float                      # m, positive down
    lat_e7: int | None = None         # None: no position (lat = lon = 0), the depth alone is flown
    lon_e7: int | None = None
    hold_s: float = 0.0               # held at the waypoint once reached
    radius_m: float = DEFAULT_RADIUS_M


class Delay(NamedTuple):
    seconds: float


class ChangeSpeed(NamedTuple):
    speed: float | None               # m/s; None: no change


class Upload:
    """One upload in progress: which seq is expected next, the items so far (staged: the stored
    mission changes only when the last item is in), and when to request again or give up."""

    def __init__(self, count: int, sender: tuple[int, int], now_us: int):
        self.count = count
        self.sender = sender          # (system, component) of the uploader: the only one answered
        self.items: list = []
        self.last_receive_us = now_us
        self.last_request_us = now_us
        # Requests as MISSION_REQUEST_INT (the protocol's) until one goes unanswered; each resend then
        # switches form, so a ground station that answers only the legacy MISSION_REQUEST (MAVProxy 1.8.71
        # and older) uploads too, a second late, and the form last sent stays for the rest.
        self.legacy_requests = False

    @property
    def next_seq(self) -> int:
        return len(self.items)

    @property
    def complete(self) -> bool:
        return len(self.items) == self.count

    def add(self, item, now_us: int) -> None:
        self.items.append(item)
        self.last_receive_us = self.last_request_us = now_us

    def timed_out(self, now_us: int) -> bool:
        return now_us - self.last_receive_us > UPLOAD_TIMEOUT_US

    def resend_due(self, now_us: int) -> bool:
        if now_us - self.last_request_us > RESEND_US:
            self.last_request_us = now_us
            self.legacy_requests = not self.legacy_requests
            return True
        return False


def local_offset(home: tuple, lat_e7: int, lon_e7: int) -> tuple[float, float]:
    """(north, east) in the local frame of a point, from home = (lat_e7, lon_e7, north, east)."""
    lat0, lon0, north0, east0 = home
    north = north0 + math.radians((lat_e7 - lat0) * 1e-7) * EARTH_RADIUS_M
    east = east0 + math.radians((lon_e7 - lon0) * 1e-7) * EARTH_RADIUS_M * math.cos(math.radians(lat0 * 1e-7))
    return north, east


class Target(NamedTuple):
    """What AUTO holds this control step."""
    depth: float
    heading: float
    speed: float | None


class Progress(NamedTuple):
    """What happened in a navigator step: items reached, the item now flown, notes for the GCS."""
    reached: tuple[int, ...] = ()
    current_changed: bool = False
    finished: bool = False
    notes: tuple[str, ...] = ()


class Navigator:
    """Flies the legs of a mission (index = seq; None at 0 or any item not flown) from ``current``."""

    def __init__(self, legs: list, current: int = 1):
        self.legs = legs
        self.current = current
        self.target: Target | None = None
        self.finished = False
        self._leg_start: tuple | None = None   # (clock, north, east) where the current leg began
        self._passed = False                   # the current waypoint's horizontal criterion met
        self._hold_until: int | None = None    # clock at which the current hold ends

    @property
    def flyable(self) -> bool:
        return any(leg is not None for leg in self.legs[1:])

    def start(self, current: int, depth: float, heading: float) -> None:
        """AUTO entered: fly from ``current``, holding ``depth`` and ``heading`` until a leg says more."""
        self.current = current if 1 <= current < len(self.legs) else 1
        self.target = Target(depth, heading, None)
        self.finished = False
        self._begin_leg()

    def _begin_leg(self) -> None:
        self._leg_start, self._passed, self._hold_until = None, False, None

    def step(self, now_us: int, north: float, east: float, depth: float, down_speed: float,
             home: tuple | None) -> Progress:
        """One control step at the vehicle's estimate (position, depth, its rate, m/s down): the target
        in ``self.target``, and what changed."""
        reached: list[int] = []
        notes: list[str] = []
        changed = False
        if self.target is None:
            raise RuntimeError("Navigator.step before Navigator.start")
        while not self.finished:
            if self.current >= len(self.legs):
                self.finished = True
                notes.append(f"mission complete: holding {self.target.depth:g} m")
                break
            leg = self.legs[self.current]
            if self._leg_start is None:
                self._leg_start = (now_us, north, east)
            done = True
            if isinstance(leg, Waypoint):
                done = self._fly_waypoint(leg, now_us, north, east, (depth, down_speed), home, reached, notes)
            elif isinstance(leg, Delay):
                if self._hold_until is None:
                    self._hold_until = now_us + round(leg.seconds * USEC)
                done = now_us >= self._hold_until
            elif isinstance(leg, ChangeSpeed) and leg.speed is not None:
                self.target = self.target._replace(speed=leg.speed)
            if not done:
                break
            self.current += 1
            changed = True
            self._begin_leg()
        return Progress(tuple(reached), changed, self.finished, tuple(notes))

    def _fly_waypoint(self, wp: Waypoint, now_us, north, east, vertical, home, reached, notes) -> bool:
        target, leg_start = self.target, self._leg_start
        assert target is not None and leg_start is not None     # step: started, the leg begun
        heading = target.heading
        if self._hold_until is None:   # going there
            if wp.lat_e7 is None or wp.lon_e7 is None or self._passed:
                horizontal = True
            elif home is None:
                notes.append(f"item {self.current}: no geodetic position, depth only")
                self._passed = horizontal = True
            else:
                wn, we = local_offset(home, wp.lat_e7, wp.lon_e7)
                _, sn, se = leg_start
                dn, de = wn - north, we - east
                # Reached within the radius, or past the line through the waypoint square to the leg (as
                # ArduPlane's finish line): a torpedo that misses the circle does not orbit it.
                passed = (north - wn) * (wn - sn) + (east - we) * (we - se) >= 0.0
                horizontal = math.hypot(dn, de) <= wp.radius_m or passed
                if not horizontal:
                    heading = math.atan2(de, dn)
                self._passed = horizontal
            self.target = Target(wp.depth, heading, target.speed)
            depth, down_speed = vertical
            if not (horizontal and abs(depth - wp.depth) <= DEPTH_BAND_M and abs(down_speed) < SETTLED_SPEED):
                return False
            reached.append(self.current)
            self._hold_until = now_us + round(wp.hold_s * USEC)
        return now_us >= self._hold_until
