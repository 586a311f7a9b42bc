"""The mission protocol of a ground station (part of `groundstation.client.GroundStation`): upload,
download and clear a vehicle's mission (MAVLink's mission protocol, MISSION_ITEM_INT), with retries
(`self` is the GroundStation)."""
from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from groundstation.gcs_types import GCS_SYSTEM_ID, CommandDenied, LinkTimeout, MissionItem, StationPart


class MissionClient(StationPart):
    def _mission_wait(self, kinds: tuple[str, ...], timeout_s: float, what: str):
        """The next mission message of ``kinds`` for us (a MISSION_ACK always ends the wait)."""
        def accept(msg) -> bool:
            kind = msg.get_type()
            if kind not in kinds and kind != "MISSION_ACK":
                return False
            return getattr(msg, "mission_type", 0) == mavlink.MAV_MISSION_TYPE_MISSION and \
                getattr(msg, "target_system", GCS_SYSTEM_ID) in (0, self.link.mav.srcSystem)
        return self.wait_for(accept, timeout_s, what)

    def _mission_refused(self, what: str, ack, before: int) -> CommandDenied:
        result = mavlink.enums["MAV_MISSION_RESULT"].get(ack.type)
        reason = self.telemetry.statustext if self._arrivals.get("STATUSTEXT", 0) > before else None
        return CommandDenied(f"{what}: vehicle answered {result.name if result else ack.type}"
                             + (f" ({reason})" if reason else ""))

    def upload_mission(self, items: list, timeout_s: float = 1.0, retries: int = 3) -> None:
        """MISSION_COUNT, then each MISSION_ITEM_INT the vehicle requests (MISSION_REQUEST_INT or the legacy
        MISSION_REQUEST), until its MISSION_ACK: ACCEPTED returns, anything else is `CommandDenied` with
        the vehicle's STATUSTEXT reason. What we sent last is sent again after ``timeout_s`` of silence."""
        system, component = self._target()
        before = self._arrivals.get("STATUSTEXT", 0)
        last = mavlink.MAVLink_mission_count_message(system, component, len(items), mavlink.MAV_MISSION_TYPE_MISSION)
        silent = 0
        while True:
            self.link.send(last)
            try:
                msg = self._mission_wait(("MISSION_REQUEST_INT", "MISSION_REQUEST"), timeout_s, "a mission request")
            except LinkTimeout:
                silent += 1
                if silent > retries:
                    raise LinkTimeout(f"mission upload: no answer after {retries + 1} tries of {timeout_s:g} s") \
                        from None
                continue
            silent = 0
            if msg.get_type() == "MISSION_ACK":
                if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                    return
                self._pace_for_text()
                raise self._mission_refused("mission upload", msg, before)
            if not 0 <= msg.seq < len(items):
                raise CommandDenied(f"mission upload: vehicle asked for item {msg.seq} of {len(items)}")
            it = items[msg.seq]
            last = mavlink.MAVLink_mission_item_int_message(
                system, component, it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1,
                it.param2, it.param3, it.param4, it.x, it.y, it.z, mavlink.MAV_MISSION_TYPE_MISSION)

    def _pace_for_text(self) -> None:
        """A refusal's STATUSTEXT may follow its ack: give it a moment."""
        try:
            self.wait_for(lambda m: m.get_type() == "STATUSTEXT", 0.2, "STATUSTEXT")
        except LinkTimeout:
            pass

    def download_mission(self, timeout_s: float = 1.0, retries: int = 3) -> list:
        """MISSION_REQUEST_LIST, MISSION_COUNT, then MISSION_REQUEST_INT for each item; the items."""
        system, component = self._target()
        before = self._arrivals.get("STATUSTEXT", 0)
        count = self._mission_exchange(mavlink.MAVLink_mission_request_list_message(
            system, component, mavlink.MAV_MISSION_TYPE_MISSION), "MISSION_COUNT", timeout_s, retries, before)
        items = []
        for seq in range(count.count):
            msg = self._mission_exchange(mavlink.MAVLink_mission_request_int_message(
                system, component, seq, mavlink.MAV_MISSION_TYPE_MISSION), "MISSION_ITEM_INT", timeout_s,
                retries, before, lambda m, seq=seq: m.seq == seq)
            items.append(MissionItem(msg.seq, msg.frame, msg.command, msg.param1, msg.param2, msg.param3,
                                     msg.param4, msg.x, msg.y, msg.z, msg.current, msg.autocontinue))
        self.link.send(mavlink.MAVLink_mission_ack_message(system, component, mavlink.MAV_MISSION_ACCEPTED,
                                                           mavlink.MAV_MISSION_TYPE_MISSION))
        return items

    def clear_mission(self, timeout_s: float = 1.0, retries: int = 3) -> None:
        system, component = self._target()
        before = self._arrivals.get("STATUSTEXT", 0)
        self._mission_exchange(mavlink.MAVLink_mission_clear_all_message(
            system, component, mavlink.MAV_MISSION_TYPE_MISSION), "MISSION_ACK", timeout_s, retries, before)

    def _mission_exchange(self, request, kind: str, timeout_s: float, retries: int, before: int,
                          match=lambda m: True):
        """Send ``request`` until a ``kind`` answer that ``match``es; a MISSION_ACK other than
        ACCEPTED is a refusal."""
        what = request.get_type()
        for _ in range(retries + 1):
            self.link.send(request)
            deadline = self.clock() + timeout_s
            while (remaining := deadline - self.clock()) > 0:
                try:
                    msg = self._mission_wait((kind,), remaining, kind)
                except LinkTimeout:
                    break
                if msg.get_type() == "MISSION_ACK" and msg.type != mavlink.MAV_MISSION_ACCEPTED:
                    self._pace_for_text()
                    raise self._mission_refused(what, msg, before)
                if msg.get_type() == kind and match(msg):
                    return msg
        raise LinkTimeout(f"{what}: no {kind} after {retries + 1} tries of {timeout_s:g} s")
