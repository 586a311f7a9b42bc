"""The simulator's time unit: its clock and the time of every frame, sample and fault are integers of
microseconds (MAVLink's time_usec). Defined once here for the simulator; the autopilot has its own
(autopilot.estimation.observation.USEC): the two processes share no module but taipan_link, which the
autopilot's estimation may not import (it knows no MAVLink, tests/test_import_graph.py)."""

USEC = 1_000_000   # microseconds a second
