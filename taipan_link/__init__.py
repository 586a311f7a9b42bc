"""MAVLink-over-UDP endpoint and MCAP recording, shared by the simulator, the autopilot and the ground station."""
