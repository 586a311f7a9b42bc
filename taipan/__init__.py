"""TAIPAN SITL: the user-facing `taipan` command (design, compare, run, up, replay, log)."""
