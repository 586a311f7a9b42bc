"""Waiting in the tests that talk to real sockets and processes: poll for what is awaited, never sleep a
fixed time (the machines are shared and loaded: a fixed sleep is either too short or wasted)."""
from __future__ import annotations

import time


def wait_for(link, count, timeout_s=2.0):
    """Poll `link` until `count` messages arrived or `timeout_s` passed; whatever arrived, in order."""
    got = []
    deadline = time.monotonic() + timeout_s
    while len(got) < count and time.monotonic() < deadline:
        got += link.poll(0.05)
    return got


def drain(link, quiet_s=0.2):
    """Whatever `link` still receives until `quiet_s` passes without a message (what was in flight)."""
    got = []
    while batch := link.poll(quiet_s):
        got += batch
    return got


def wait_until(condition, timeout_s=5.0, every_s=0.01) -> bool:
    """Call `condition` every `every_s` until it is true (True) or `timeout_s` passed (False)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() >= deadline:
            return False
        time.sleep(every_s)
    return True
