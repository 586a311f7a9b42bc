"""Shared by the tests that exchange MAVLink over real loopback sockets."""
from __future__ import annotations

import time


def wait_for(link, count, timeout_s=2.0):
    """Poll `link` until `count` messages arrived or `timeout_s` passed; whatever arrived, in order."""
    got = []
    deadline = time.monotonic() + timeout_s
    while len(got) < count and time.monotonic() < deadline:
        got += link.poll(0.05)
    return got
