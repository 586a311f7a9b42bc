"""MAVLink-over-UDP endpoint and MCAP recording, shared by the simulator, the autopilot and the ground station."""
from taipan_link.reader import LogRecord, iter_records, read_metadata, recover, summarize
from taipan_link.recorder import McapRecorder, RecordingError, log_path, software_metadata
from taipan_link.udp import LinkError, LinkStats, MavlinkUdpLink

__all__ = [
    "LinkError", "LinkStats", "LogRecord", "MavlinkUdpLink", "McapRecorder", "RecordingError",
    "iter_records", "log_path", "read_metadata", "recover", "software_metadata", "summarize",
]
