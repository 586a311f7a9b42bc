"""Where the GCS link's telemetry goes besides the owner: every ground station that heartbeats, and the
fixed outputs given at start (`--out`), as ArduPilot streams to each of its links (docs/mavlink.md
"Telemetry to every ground station").

The owner (the address of the last frame from a ground station's id, autopilot.process) always comes
first. After it: the `--out` addresses, then the addresses that sent a HEARTBEAT within
STATION_TIMEOUT_S, at most MAX_STATIONS of them, in the order they were first heard. A new address while
the slots are full takes the slot of the station silent longest if that one has missed a beat (silent
over STALE_S: a script that has ended); else it is not taken (counted), so a station that beats keeps
its telemetry whatever heartbeats come from other addresses. Answers to a request are not copied: they go
to the asker only (autopilot.process).
"""
from __future__ import annotations

# Four heard stations beside the owner: MAVProxy with two scripts beside it, and a spare; each costs one
# sendto per telemetry datagram, so the bound keeps a flood of heartbeats from many addresses from
# multiplying the loop's sends.
MAX_STATIONS = 4
MAX_OUTS = 8
# Five missed 1 Hz heartbeats, ArduSub's FS_GCS_TIMEOUT default: a station that stopped beating is gone.
STATION_TIMEOUT_S = 5.0
# A 1 Hz station silent for more than 1.5 s has missed a beat: its slot may go to a newcomer.
STALE_S = 1.5


class Stations:
    """The telemetry's destinations after the owner; times are the caller's monotonic seconds."""

    def __init__(self, outs=(), max_stations: int = MAX_STATIONS, timeout_s: float = STATION_TIMEOUT_S):
        if len(outs) > MAX_OUTS:
            raise ValueError(f"at most {MAX_OUTS} --out addresses, got {len(outs)}")
        self.outs = list(dict.fromkeys(outs))
        self.max_stations = max_stations
        self.timeout_s = timeout_s
        self.heard: dict[tuple, float] = {}   # address -> when it last beat
        self.refused = 0                      # heartbeats from a new address while the slots were full

    def heartbeat(self, address, now: float) -> None:
        """A HEARTBEAT from `address` (any system id: telemetry is what any GCS may read)."""
        if address in self.outs:
            return
        if address not in self.heard:
            self._expire(now)
            if len(self.heard) >= self.max_stations:
                stalest = min(self.heard, key=self.heard.__getitem__)
                if now - self.heard[stalest] <= STALE_S:
                    self.refused += 1
                    return
                del self.heard[stalest]
        self.heard[address] = now

    def copies(self, owner, now: float) -> list:
        """Where telemetry goes besides `owner` (None: no owner yet), owner excluded, no address twice."""
        if self.heard:
            self._expire(now)
        return [a for a in dict.fromkeys(self.outs + list(self.heard)) if a != owner]

    def _expire(self, now: float) -> None:
        for address, at in list(self.heard.items()):
            if now - at > self.timeout_s:
                del self.heard[address]
