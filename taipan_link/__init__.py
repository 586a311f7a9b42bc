"""MAVLink-over-UDP endpoint and MCAP recording, shared by the simulator, the autopilot and the ground station."""
from taipan_link.reader import Frame, LogRecord, iter_frames, iter_records, read_metadata, recover, summarize
from taipan_link.recorder import McapRecorder, RecordingError, log_path, software_metadata
from taipan_link.udp import LinkError, LinkStats, MavlinkUdpLink

__all__ = [
    "Frame", "LinkError", "LinkStats", "LogRecord", "MavlinkUdpLink", "McapRecorder", "RecordingError",
    "iter_frames", "iter_records", "log_path", "read_metadata", "recover", "software_metadata", "summarize",
]
