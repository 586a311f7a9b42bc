"""The ground-station protocol: parameters, commands (COMMAND_LONG and COMMAND_INT), stream requests,
the MAVFTP refusal and STATUSTEXT, over the state the core owns. docs/mavlink.md specifies the answers.

``GcsProtocol.handle(msg)`` dispatches on the message type through one table; the commands go through a
second, keyed by command id. Modes, arming, setpoints and the pilot's sticks are the core's: their
entries are the core's own methods, so this module only parses, checks and answers.
"""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from autopilot import telemetry
from autopilot.telemetry import ONE_SHOT_IDS, STREAM_IDS


SIM, GCS = "sim", "gcs"          # the link of each (link, message) the core returns
SYSTEM_ID = 1
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1
STATUSTEXT_LEN = 50

# MAVFTP (https://mavlink.io/en/services/ftp.html): header layout and the codes we answer with.
FTP_NAK, FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 129, 7, 10
FTP_OPEN_OPCODES = (3, 4, 6, 11)  # ListDirectory, OpenFileRO, CreateFile, OpenFileWO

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


class GcsProtocol:
    """The GCS link's handlers over one core: message type -> handler, command id -> handler."""

    def __init__(self, core):
        # core: the AutopilotCore this protocol answers for (not imported: core imports this module).
        self.core = core
        self.refused = 0   # commanding messages from a system id other than SYSID_MYGCS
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
            "MANUAL_CONTROL": core.on_manual_control,
            "SET_POSITION_TARGET_LOCAL_NED": core.on_set_position_target_local_ned,
            "SET_POSITION_TARGET_GLOBAL_INT": core.on_set_position_target_global_int,
            **core.mission.handlers,   # MISSION_* (autopilot.mission_protocol)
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

    def handle(self, msg) -> list:
        """One message from the GCS link; messages for another system or component are ignored."""
        if getattr(msg, "target_system", 0) not in (0, SYSTEM_ID) \
                or getattr(msg, "target_component", 0) not in (0, COMPONENT_ID):
            return []
        handler = self.handlers.get(msg.get_type())
        if handler is None:
            return []
        if not self.may_command(msg) and not self.read_only(msg):
            self.refused += 1
            kind = msg.get_type()
            if kind in ("COMMAND_LONG", "COMMAND_INT"):
                return [(GCS, mavlink.MAVLink_command_ack_message(
                    msg.command, mavlink.MAV_RESULT_DENIED, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))]
            name = _param_name(msg.param_id) if kind == "PARAM_SET" else None
            if name in self.params:   # answered as a refused value: unchanged, and why
                return [(GCS, self._param_value(name))] + self.core.text(
                    mavlink.MAV_SEVERITY_WARNING, f"{name}: system {msg.get_srcSystem()} is not SYSID_MYGCS")
            return []   # setpoints and sticks stream: no answer to each
        return handler(msg)

    def may_command(self, msg) -> bool:
        """The sender is the GCS that owns the vehicle (SYSID_MYGCS, ArduPilot's parameter)."""
        return msg.get_srcSystem() == int(self.params.get("SYSID_MYGCS"))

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
                return self.core.text(mavlink.MAV_SEVERITY_WARNING, f"no parameter index {msg.param_index}")
            return [(GCS, self._param_value(self.params.names[msg.param_index]))]
        name = _param_name(msg.param_id)
        if name not in self.params:
            return self.core.text(mavlink.MAV_SEVERITY_WARNING, f"unknown parameter {name}")
        return [(GCS, self._param_value(name))]

    def param_set(self, msg):
        name = _param_name(msg.param_id)
        if name not in self.params:
            return self.core.text(mavlink.MAV_SEVERITY_WARNING, f"unknown parameter {name}")
        try:
            self.params.set(name, msg.param_value)
        except ValueError as exc:
            return [(GCS, self._param_value(name))] + self.core.text(mavlink.MAV_SEVERITY_WARNING, str(exc))
        return [(GCS, self._param_value(name))]

    def param_value(self, name: str):
        return self._param_value(name)

    def _param_value(self, name: str):
        return mavlink.MAVLink_param_value_message(
            name.encode(), self.params.get(name), mavlink.MAV_PARAM_TYPE_REAL32, len(self.params),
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
        """COMMAND_LONG and COMMAND_INT alike: none of our commands takes a position (x, y, z)."""
        handler = self.commands.get(msg.command)
        out: list = []
        if handler is None:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        else:
            result, out = handler((msg.param1, msg.param2, msg.param3, msg.param4))
        ack = mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                  msg.get_srcComponent())
        return out + [(GCS, ack)]

    def set_message_interval(self, p):
        name = STREAM_IDS.get(_message_id(p[0]))
        interval = p[1]
        # MESSAGE_INTERVAL reports it as int32 microseconds: longer ones (35 min) cannot be said back.
        if name is None or not math.isfinite(interval) or not -1 <= interval <= 2**31 - 1:
            return mavlink.MAV_RESULT_DENIED, []
        if interval == 0:
            self.core.schedule.set_default(name)
        else:
            self.core.schedule.set_interval(name, None if interval == -1 else interval)
        return mavlink.MAV_RESULT_ACCEPTED, []

    def get_message_interval(self, p):
        name = STREAM_IDS.get(_message_id(p[0]))
        if name is None:
            return mavlink.MAV_RESULT_DENIED, []
        interval = self.core.schedule.intervals[name]
        return mavlink.MAV_RESULT_ACCEPTED, [(GCS, mavlink.MAVLink_message_interval_message(
            int(p[0]), -1 if interval is None else interval))]

    def request_message(self, p):
        msg_id = _message_id(p[0])
        name = STREAM_IDS.get(msg_id) or ONE_SHOT_IDS.get(msg_id)
        messages = self.core.build(name) if name else []
        if not messages:
            return mavlink.MAV_RESULT_DENIED, []
        return mavlink.MAV_RESULT_ACCEPTED, [(GCS, m) for m in messages]

    def capabilities(self, p):
        return mavlink.MAV_RESULT_ACCEPTED, [(GCS, m) for m in telemetry.autopilot_version()]

    def home(self, p):
        home = self.core.build("HOME_POSITION")
        if not home:  # no frame yet: like ArduPilot without a position fix
            return mavlink.MAV_RESULT_FAILED, []
        return mavlink.MAV_RESULT_ACCEPTED, [(GCS, m) for m in home]


def _message_id(param: float) -> int:
    """A message id carried in a float command parameter; -1 (no message) if it is not an integer."""
    return int(param) if math.isfinite(param) and param == int(param) else -1


def _param_name(param_id) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return param_id.rstrip("\0")
