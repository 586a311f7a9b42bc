"""The parameter protocol of a ground station (part of `groundstation.client.GroundStation`): read,
set and list a vehicle's parameters over a lossy link, with retries (`self` is the GroundStation)."""
from __future__ import annotations

from typing import Callable

from pymavlink.dialects.v20 import common as mavlink

from groundstation.gcs_types import (CommandDenied, LinkTimeout, StationPart, UnknownParameter, _finite, _float32,
                                     _param_name)


class ParamClient(StationPart):
    # Members of the GroundStation only this part uses (beside StationPart's).
    link_alive: Callable[[], bool]
    pump: Callable[[float], list]

    def get_param(self, name: str, timeout_s: float = 0.5, retries: int = 3) -> float:
        name = _param_name(name)
        system, component = self._target()
        request = mavlink.MAVLink_param_request_read_message(system, component, name.encode(), -1)
        return self._param_exchange(request, name, timeout_s, retries).param_value

    def set_param(self, name: str, value: float, timeout_s: float = 0.5, retries: int = 3) -> float:
        """Set a parameter; returns the value the vehicle now holds, or raises `CommandDenied`."""
        name = _param_name(name)
        value = _finite(name, value)
        system, component = self._target()
        request = mavlink.MAVLink_param_set_message(
            system, component, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
        before = self._arrivals.get("STATUSTEXT", 0)
        answer = self._param_exchange(request, name, timeout_s, retries)
        if answer.param_value != _float32(value):
            # The vehicle explains a refusal in a STATUSTEXT; give it a moment to arrive.
            try:
                self.wait_for(lambda m: m.get_type() == "STATUSTEXT", 0.2, "STATUSTEXT")
            except LinkTimeout:
                pass
            reason = self.telemetry.statustext if self._arrivals.get("STATUSTEXT", 0) > before else None
            raise CommandDenied(f"{name}: vehicle kept {answer.param_value:g}, refused {value:g}"
                                + (f" ({reason})" if reason else ""))
        return answer.param_value

    def _param_exchange(self, request, name: str, timeout_s: float, retries: int):
        """Send ``request`` until a PARAM_VALUE for ``name`` comes back.

        A vehicle answers an unknown name with silence (MAVLink's parameter protocol), ours also with a
        STATUSTEXT naming it: either way, silence on a live link means `UnknownParameter`.
        """
        def answer(msg) -> bool:   # names match in any case, as the vehicle matches them (MAVProxy's rule)
            if msg.get_type() == "STATUSTEXT" and name.upper() in msg.text.upper() and "unknown" in msg.text.lower():
                raise UnknownParameter(f"vehicle has no parameter {name!r}: {msg.text}")
            return msg.get_type() == "PARAM_VALUE" and msg.param_id.upper() == name.upper()

        for _ in range(retries + 1):
            self.link.send(request)
            try:
                return self.wait_for(answer, timeout_s, f"PARAM_VALUE {name}")
            except LinkTimeout:
                continue
        if self.link_alive():
            raise UnknownParameter(f"vehicle has no parameter {name!r} (link up, no answer)")
        raise LinkTimeout(f"no PARAM_VALUE for {name} after {retries + 1} tries, and no heartbeat")

    def list_params(self, gap_s: float = 1.0, retries: int = 3) -> dict[str, float]:
        """Every parameter, by PARAM_REQUEST_LIST; indices lost on the way are re-read one by one.

        The listing streams in; ``gap_s`` without a new PARAM_VALUE ends a round, after which what is
        missing is requested again. A round that brought nothing new counts against ``retries``; one
        that made progress does not, so a lossy link still completes while a dead one fails fast.
        """
        system, component = self._target()
        by_index: dict[int, tuple[str, float]] = {}
        count: int | None = None
        self.link.send(mavlink.MAVLink_param_request_list_message(system, component))
        last_news = self.clock()
        fruitless, known_at_round = 0, 0
        while count is None or len(by_index) < count:
            for msg in self.pump(0.05):
                if msg.get_type() == "PARAM_VALUE" and msg.param_index < msg.param_count:
                    count = msg.param_count
                    if msg.param_index not in by_index:
                        last_news = self.clock()
                    by_index[msg.param_index] = (msg.param_id, msg.param_value)
            if self.clock() - last_news < gap_s or (count is not None and len(by_index) >= count):
                continue
            fruitless = 0 if len(by_index) > known_at_round else fruitless + 1
            known_at_round = len(by_index)
            if fruitless > retries:
                got = f"{len(by_index)} of {count}" if count is not None else "no answer"
                raise LinkTimeout(f"parameter list incomplete, {retries + 1} rounds without progress: {got}")
            last_news = self.clock()
            if count is None:
                self.link.send(mavlink.MAVLink_param_request_list_message(system, component))
                continue
            for index in sorted(set(range(count)) - set(by_index)):
                self.link.send(mavlink.MAVLink_param_request_read_message(system, component, b"", index))
        return dict(by_index[i] for i in range(count))
