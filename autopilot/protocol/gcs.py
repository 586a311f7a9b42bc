"""The ground-station protocol: parameters, commands (COMMAND_LONG and COMMAND_INT), stream requests,
the MAVFTP refusal and STATUSTEXT, over the state the core owns. docs/mavlink.md specifies the answers.

``GcsProtocol.handle(msg)`` dispatches on the message type through one table; the commands go through a
second, keyed by command id. Modes, arming, setpoints and the pilot's sticks are the core's: their
entries are the core's own methods, so this module only parses, checks and answers.
"""
from __future__ import annotations

import math
import struct
from typing import TYPE_CHECKING, Protocol

from pymavlink.dialects.v20 import common as mavlink

from autopilot.protocol import guided, telemetry
from autopilot.protocol.ardusub import MANUAL
from autopilot.protocol.telemetry import ONE_SHOT_IDS, STREAM_IDS

if TYPE_CHECKING:
    from autopilot.parameters.params import ParamTable
    from autopilot.protocol.mission_protocol import MissionProtocol


SIM, GCS = "sim", "gcs"          # the link of each (link, message) the core returns
SYSTEM_ID = 1
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1
STATUSTEXT_LEN = 50

# MAVFTP (https://mavlink.io/en/services/ftp.html): header layout and the codes we answer with.
FTP_NAK, FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 129, 7, 10
FTP_OPEN_OPCODES = (3, 4, 6, 11)  # ListDirectory, OpenFileRO, CreateFile, OpenFileWO

# Parameter values on the wire (https://mavlink.io/en/services/parameter.html#parameter-encoding). An
# integer parameter goes out as MAV_PARAM_TYPE_INT32 with its value C-cast into the float param_value
# (3 -> 3.0): ArduPilot's encoding, which the HEARTBEAT's MAV_AUTOPILOT_ARDUPILOTMEGA makes MAVSDK (its
# parameter client, mavlink_parameter_client.cpp, reads Cast for ArduPilot, Bitwise otherwise) and MAVProxy
# (bytewise only from a PX4) expect, and which AUTOPILOT_VERSION says (PARAM_ENCODE_C_CAST). A PARAM_SET
# of an integer type is taken in either encoding: a finite whole number is a C-cast; anything else (a
# denormal, NaN) is the integer's bytes in the float's low bytes, PX4's bytewise encoding. Every integer
# in the ranges of the table is a denormal bytewise, so the two never meet there; the first integer
# whose bytes read as a whole float is 0x3F800000 (1.0), far beyond every integer parameter's range.
INT_PARAM_FORMATS = {mavlink.MAV_PARAM_TYPE_UINT8: "<B", mavlink.MAV_PARAM_TYPE_INT8: "<b",
                     mavlink.MAV_PARAM_TYPE_UINT16: "<H", mavlink.MAV_PARAM_TYPE_INT16: "<h",
                     mavlink.MAV_PARAM_TYPE_UINT32: "<I", mavlink.MAV_PARAM_TYPE_INT32: "<i"}


def encode_param(value: float, integer: bool) -> tuple[float, int]:
    """(param_value, param_type) of a PARAM_VALUE: REAL32 as is, an integer parameter C-cast as INT32."""
    return (float(value), mavlink.MAV_PARAM_TYPE_INT32) if integer else (value, mavlink.MAV_PARAM_TYPE_REAL32)


def decode_param_set(value: float, param_type: int) -> float:
    """The number a PARAM_SET means: an integer type's value C-cast or bytewise (above); REAL32, no type
    (0, what pymavlink's param_set_send leaves) or an unknown one: the float itself."""
    fmt = INT_PARAM_FORMATS.get(param_type)
    if fmt is None or (math.isfinite(value) and value == int(value)):
        return value
    raw = struct.pack("<f", value)   # NaN payloads survive the float32 -> double -> float32 trip
    return float(struct.unpack(fmt, raw[:struct.calcsize(fmt)])[0])


# Who may command (docs/mavlink.md "Who may command"). Reading is open to any GCS, as on ArduPilot: these
# messages change nothing, and with signing on they are the only ids the link accepts unsigned.
READ_ONLY_MESSAGES = ("HEARTBEAT", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PING", "FILE_TRANSFER_PROTOCOL",
                      "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
UNSIGNED_IDS = frozenset(getattr(mavlink, f"MAVLINK_MSG_ID_{n}") for n in READ_ONLY_MESSAGES)
READ_ONLY_COMMANDS = (mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE,
                      mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mavlink.MAV_CMD_GET_HOME_POSITION)


class StatusText:
    """STATUSTEXT, chunked as MAVLink 2 says for a text over 50 characters (shared id, chunk_seq)."""

    def __init__(self):
        self._id = 0

    def messages(self, severity: int, text: str) -> list:
        data = text.encode("ascii", "replace")
        if len(data) <= STATUSTEXT_LEN:
            return [mavlink.MAVLink_statustext_message(severity, data, 0, 0)]
        self._id = self._id % 0xFFFF + 1
        chunks = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
        return [mavlink.MAVLink_statustext_message(severity, c, self._id, i) for i, c in enumerate(chunks)]

    def to_gcs(self, severity: int, text: str) -> list:
        return [(GCS, m) for m in self.messages(severity, text)]


class RefusalTexts:
    """Rate limit of the STATUSTEXTs that answer refused input (an unsupported or denied command, a bad
    setpoint, parameter or mode), so that a flood of bad messages cannot flood the GCS link with texts:
    one text is said at most once per REPEAT_US, and all of them together at most RATE_PER_S a second
    (a token bucket of BURST). Why 5 a second: a STATUSTEXT is 66 bytes in a MAVLink 2 frame, so 5 a
    second is 330 B/s, 6 % of a 57600-baud telemetry radio (SiK, 5.76 kB/s), and a person reads no faster.
    The answers the protocol owes (COMMAND_ACK, PARAM_VALUE) are never limited; what is not said is
    counted."""

    REPEAT_US = 1_000_000
    RATE_PER_S = 5.0
    BURST = 5.0

    def __init__(self):
        self._said: dict[str, int] = {}   # text -> when it was last said
        self._tokens = self.BURST
        self._at: int | None = None
        self.suppressed = 0

    def allow(self, text: str, now_us: int) -> bool:
        if self._at is not None and now_us > self._at:
            self._tokens = min(self.BURST, self._tokens + (now_us - self._at) * self.RATE_PER_S / 1e6)
        self._at = now_us if self._at is None else max(self._at, now_us)
        last = self._said.get(text)
        if (last is not None and 0 <= now_us - last < self.REPEAT_US) or self._tokens < 1.0:
            self.suppressed += 1
            return False
        self._tokens -= 1.0
        if len(self._said) > 64:   # at most RATE_PER_S new entries a second: keep only the recent ones
            self._said = {t: at for t, at in self._said.items() if 0 <= now_us - at < self.REPEAT_US}
        self._said[text] = now_us
        return True


def command_name(command: int) -> str:
    """NAME (number) of a MAV_CMD, without its MAV_CMD_ prefix, for a text; "command N" for a number
    common.xml does not define."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    if entry is None or entry.name.endswith("ENUM_END"):
        return f"command {command}"
    return f"{entry.name.removeprefix('MAV_CMD_')} ({command})"


class GcsHost(guided.GuidedHost, Protocol):
    """What the GCS protocol reads and calls of the autopilot it answers for (autopilot.core.AutopilotCore is
    one; not imported: the core imports this module): the parameters, ids and clocks, the stream schedule,
    the mission, the texts and messages it builds, and its handlers of what a ground station commands."""
    params: ParamTable
    system_id: int
    sim_started: bool
    wall_us: int | None
    clock_us: int
    schedule: telemetry.Schedule
    mission: MissionProtocol

    def text(self, severity: int, text: str) -> list: ...

    def build(self, name: str) -> list: ...

    def on_set_mode(self, msg) -> list: ...

    def on_manual_control(self, msg) -> list: ...

    def on_set_position_target_local_ned(self, msg) -> list: ...

    def on_set_position_target_global_int(self, msg) -> list: ...

    def command_arm(self, p) -> list: ...

    def command_set_mode(self, p) -> list: ...


class GcsProtocol:
    """The GCS link's handlers over one core: message type -> handler, command id -> handler."""

    def __init__(self, core: GcsHost):
        self.core = core
        self.refused = 0   # commanding messages from a system id that may not command (SYSID_ENFORCE)
        self.refusal_texts = RefusalTexts()
        self._rc_override_said = False
        self._home_said = ""   # the "no home position yet" reason said last (each said once)
        self.handlers = {
            "PARAM_REQUEST_LIST": self.param_request_list,
            "PARAM_REQUEST_READ": self.param_request_read,
            "PARAM_SET": self.param_set,
            "PING": self.ping,
            "REQUEST_DATA_STREAM": self.request_data_stream,
            "FILE_TRANSFER_PROTOCOL": self.file_transfer_protocol,
            "COMMAND_LONG": self.command,
            "COMMAND_INT": self.command,
            "SET_MODE": core.on_set_mode,
            "RC_CHANNELS_OVERRIDE": self.rc_channels_override,
            "MANUAL_CONTROL": core.on_manual_control,
            "SET_POSITION_TARGET_LOCAL_NED": core.on_set_position_target_local_ned,
            "SET_POSITION_TARGET_GLOBAL_INT": core.on_set_position_target_global_int,
            **core.mission.handlers,   # MISSION_* (autopilot.protocol.mission_protocol)
        }
        # command id -> handler(params 1-4) -> (MAV_RESULT, [(link, message)])
        self.commands = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: core.command_arm,
            mavlink.MAV_CMD_DO_SET_MODE: core.command_set_mode,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self.set_message_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self.get_message_interval,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self.request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self.capabilities,
            mavlink.MAV_CMD_GET_HOME_POSITION: self.home,
            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: core.mission.command_set_current,
        }

    @property
    def params(self):
        return self.core.params

    def refusal(self, text: str) -> list:
        """A WARNING STATUSTEXT saying why input was refused, unless RefusalTexts holds it back. Timed on
        the wall clock the process gives the core (a GCS lives in wall time), else on the core's clock."""
        now = self.core.wall_us if self.core.wall_us is not None else self.core.clock_us
        if not self.refusal_texts.allow(text, now):
            return []
        return self.core.text(mavlink.MAV_SEVERITY_WARNING, text)

    def handle(self, msg) -> list:
        """One message from the GCS link; messages for another system or component are ignored."""
        if getattr(msg, "target_system", 0) not in (0, self.core.system_id) \
                or getattr(msg, "target_component", 0) not in (0, COMPONENT_ID):
            return []
        handler = self.handlers.get(msg.get_type())
        if handler is None:
            return []
        if not self.may_command(msg) and not self.read_only(msg):
            return self._refuse_stranger(msg)
        return handler(msg)

    def _refuse_stranger(self, msg) -> list:
        """A commanding message from a system that is not one of the vehicle's ground stations: nothing
        changes, and it hears why at once (a command its COMMAND_ACK DENIED, a PARAM_SET the unchanged
        PARAM_VALUE, every one a STATUSTEXT, rate-limited as every refusal is)."""
        self.refused += 1
        kind = msg.get_type()
        why = f"system {msg.get_srcSystem()} may not command"
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            # The name without its number: the text fits one STATUSTEXT (50 characters).
            return self.refusal(f"{command_name(msg.command).split(' (')[0]}: {why}") + [
                (GCS, mavlink.MAVLink_command_ack_message(msg.command, mavlink.MAV_RESULT_DENIED, 0, 0,
                                                          msg.get_srcSystem(), msg.get_srcComponent()))]
        name = self.params.canonical(_param_name(msg.param_id)) if kind == "PARAM_SET" else None
        if name is not None:   # answered as a refused value: unchanged, and why
            return [(GCS, self._param_value(name))] + self.refusal(f"{name}: {why}")
        return self.refusal(f"{'setpoint' if kind.startswith('SET_POSITION_TARGET') else kind}: {why}")

    def owner_id(self, msg) -> bool:
        """The sender's system id is one of the vehicle's ground stations: SYSID_MYGCS or SYSID_MYGCS2
        (ArduPilot's SYSID_MYGCS, and MAVSDK's default identity beside it)."""
        sysid = msg.get_srcSystem()
        second = int(self.params.get("SYSID_MYGCS2"))
        return sysid == int(self.params.get("SYSID_MYGCS")) or (second != 0 and sysid == second)

    def may_command(self, msg) -> bool:
        """The sender may command: one of the ground stations' ids, or any id with SYSID_ENFORCE 0."""
        return self.owner_id(msg) or not self.params.get("SYSID_ENFORCE")

    @staticmethod
    def read_only(msg) -> bool:
        kind = msg.get_type()
        return kind in READ_ONLY_MESSAGES or (kind in ("COMMAND_LONG", "COMMAND_INT")
                                              and msg.command in READ_ONLY_COMMANDS)

    # --- parameters
    def param_request_list(self, msg):
        return [(GCS, self._param_value(n)) for n in self.params.names]

    def param_request_read(self, msg):
        if msg.param_index >= 0:
            if msg.param_index >= len(self.params):
                return self.refusal(f"no parameter index {msg.param_index}")
            return [(GCS, self._param_value(self.params.names[msg.param_index]))]
        given = _param_name(msg.param_id)
        name = self.params.canonical(given)
        if name is None:
            return self.refusal(f"unknown parameter {given}")
        return [(GCS, self._param_value(name))]

    def param_set(self, msg):
        """Names in any case (the answer has the table's); the value in either integer encoding."""
        given = _param_name(msg.param_id)
        name = self.params.canonical(given)
        if name is None:
            return self.refusal(f"unknown parameter {given}")
        try:
            self.params.set(name, decode_param_set(msg.param_value, msg.param_type))
        except ValueError as exc:
            return [(GCS, self._param_value(name))] + self.refusal(str(exc))
        return [(GCS, self._param_value(name))]

    def param_value(self, name: str):
        return self._param_value(name)

    def _param_value(self, name: str):
        value, param_type = encode_param(self.params.get(name), self.params.spec(name).integer)
        return mavlink.MAVLink_param_value_message(name.encode(), value, param_type, len(self.params),
                                                   self.params.index(name))

    # --- link services
    def ping(self, msg):
        if msg.target_system != 0:  # a reply to someone's ping, not a request
            return []
        return [(GCS, mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                   msg.get_srcComponent()))]

    def request_data_stream(self, msg):
        self.core.schedule.set_group(msg.req_stream_id, msg.req_message_rate, bool(msg.start_stop))
        return []

    def rc_channels_override(self, msg):
        """MAVProxy's `rc`: in MANUAL the pilot's sticks on ArduSub's channel map (autopilot.protocol.guided),
        the same input as MANUAL_CONTROL; in the other modes the holds own the actuators: ignored, said
        once a run (a GCS sends it at its RC rate)."""
        if self.core.mode == MANUAL:
            return self.core.on_manual_control(guided.rc_to_manual_control(msg, self.core.system_id))
        if self._rc_override_said:
            return []
        self._rc_override_said = True
        return self.core.text(mavlink.MAV_SEVERITY_WARNING, "RC_CHANNELS_OVERRIDE: only in MANUAL")

    def file_transfer_protocol(self, msg):
        """No file system: every open is FileNotFound and everything else UnknownCommand, at once, so
        MAVProxy falls back to PARAM_REQUEST_LIST without waiting for its FTP timeout (docs/mavlink.md)."""
        payload = bytes(msg.payload)
        seq = payload[0] | payload[1] << 8
        session, opcode = payload[2], payload[3]
        error = FTP_ERR_FILE_NOT_FOUND if opcode in FTP_OPEN_OPCODES else FTP_ERR_UNKNOWN_COMMAND
        reply = bytes([(seq + 1) & 0xFF, ((seq + 1) >> 8) & 0xFF, session, FTP_NAK, 1, opcode, 0, 0,
                       0, 0, 0, 0, error]).ljust(251, b"\0")
        return [(GCS, mavlink.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)))]

    # --- commands
    def command(self, msg):
        """COMMAND_LONG and COMMAND_INT alike: only DO_REPOSITION takes a position (x, y, z)."""
        handler = self.commands.get(msg.command)
        out: list = []
        if msg.command == mavlink.MAV_CMD_DO_REPOSITION:   # takes a position: the whole message
            result, out = guided.reposition(self.core, msg)
        elif handler is None:
            result = mavlink.MAV_RESULT_UNSUPPORTED
            out = self.refusal(f"{command_name(msg.command)} unsupported")
        else:
            result, out = handler((msg.param1, msg.param2, msg.param3, msg.param4))
        ack = mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                  msg.get_srcComponent())
        return out + [(GCS, ack)]

    def set_message_interval(self, p):
        name = STREAM_IDS.get(_message_id(p[0]))
        interval = p[1]
        # MESSAGE_INTERVAL reports it as int32 microseconds: longer ones (35 min) cannot be said back.
        if name is None:
            return mavlink.MAV_RESULT_DENIED, self.refusal(f"no stream of message {p[0]:g}")
        if not math.isfinite(interval) or not -1 <= interval <= 2**31 - 1:
            return mavlink.MAV_RESULT_DENIED, self.refusal(f"message interval {interval:g} us refused")
        if interval == 0:
            self.core.schedule.set_default(name)
        else:
            self.core.schedule.set_interval(name, None if interval == -1 else interval)
        return mavlink.MAV_RESULT_ACCEPTED, []

    def get_message_interval(self, p):
        name = STREAM_IDS.get(_message_id(p[0]))
        if name is None:
            return mavlink.MAV_RESULT_DENIED, self.refusal(f"no stream of message {p[0]:g}")
        interval = self.core.schedule.intervals[name]
        return mavlink.MAV_RESULT_ACCEPTED, [(GCS, mavlink.MAVLink_message_interval_message(
            int(p[0]), -1 if interval is None else interval))]

    def request_message(self, p):
        msg_id = _message_id(p[0])
        name = STREAM_IDS.get(msg_id) or ONE_SHOT_IDS.get(msg_id)
        messages = self.core.build(name) if name else []
        if not messages:
            why = "nothing to report yet" if name else "not a message this vehicle sends"
            return mavlink.MAV_RESULT_DENIED, self.refusal(f"message {p[0]:g} refused: {why}")
        return mavlink.MAV_RESULT_ACCEPTED, [(GCS, m) for m in messages]

    def capabilities(self, p):
        return mavlink.MAV_RESULT_ACCEPTED, [(GCS, m) for m in telemetry.autopilot_version()]

    def home(self, p):
        home = self.core.build("HOME_POSITION")
        if not home:  # no position fix yet: FAILED, as ArduPilot answers before its home is set
            # Each reason said once: MAVProxy and QGroundControl ask every few seconds until there is one.
            why = "no home position yet: " + ("no GNSS fix" if self.core.sim_started else "no frame")
            said, self._home_said = self._home_said == why, why
            return mavlink.MAV_RESULT_FAILED, [] if said else self.refusal(why)
        return mavlink.MAV_RESULT_ACCEPTED, [(GCS, m) for m in home]


def _message_id(param: float) -> int:
    """A message id carried in a float command parameter; -1 (no message) if it is not an integer."""
    return int(param) if math.isfinite(param) and param == int(param) else -1


def _param_name(param_id) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return param_id.rstrip("\0")
