"""The depth law's internals on the wire, a convention of this project's telemetry shared by the autopilot
that sends them and the ground station and log readers that read them (docs/mavlink.md "Telemetry").

NAMED_VALUE_FLOAT carries them one name a message (`LAW_VALUES` are the names); DEBUG_FLOAT_ARRAY
carries all of them in one message, named `LAW_ARRAY_NAME`, array_id 0, data[i] being LAW_VALUES[i].
A log of every control tick (the launcher's) asks for the array: one frame a tick where the named values
take four, for the autopilot, its recorder and the wire alike.

The same stream carries a second array, `ESTIMATE_ARRAY_NAME` (array_id 1): the estimate the law was given,
data[i] being ESTIMATE_VALUES[i] (SI units), so that a log's reader has the estimate at every frame
without replaying the estimator (taipan.launch.recorded_run). Not with the truth estimator, whose estimate
is the truth ODOMETRY the log holds already.
"""
from __future__ import annotations

LAW_VALUES = ("sigma", "u", "z_ref", "ds_cmd")
LAW_ARRAY_NAME = "depth_law"
ESTIMATE_VALUES = ("depth", "pitch", "w", "q")   # m, rad, m/s, rad/s: the depth law's state
ESTIMATE_ARRAY_NAME, ESTIMATE_ARRAY_ID = "estimate", 1


def law_array_values(name: str, data) -> dict[str, float]:
    """{value name: value} of a DEBUG_FLOAT_ARRAY (its `name` and `data`, from a message or its recorded
    document); {} if it is some other array."""
    if name != LAW_ARRAY_NAME:
        return {}
    return dict(zip(LAW_VALUES, data))


def estimate_array_values(name: str, data) -> tuple[float, ...] | None:
    """ESTIMATE_VALUES of a DEBUG_FLOAT_ARRAY (its `name` and `data`); None if it is some other array."""
    if name != ESTIMATE_ARRAY_NAME:
        return None
    return tuple(data[:len(ESTIMATE_VALUES)])
