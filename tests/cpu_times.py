"""The CPU time of every test (loaded by tests/conftest.py): `python -m pytest --cpu-times=30 ...` lists them,
and the tests that wait longest beyond their CPU (a peer, a timeout, real time).

`--durations` gives wall times, which other jobs on a shared machine stretch by their load; the CPU a test
costs (its process's, plus that of the child processes it waited for) hardly moves with it. Each worker
measures its own tests and sends the figure with the report (pytest-xdist carries `user_properties`); the
summary lists the N dearest and the tier's total (docs/testing.md "Where the time goes").
"""
from __future__ import annotations

import resource
import time

import pytest

KEY = "cpu_s"
WALL_KEY = "wall_s"


def pytest_addoption(parser):
    parser.addoption("--cpu-times", type=int, default=0, metavar="N",
                     help="list the N tests that cost the most CPU (their process's and their children's)")


def _cpu() -> float:
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Setup, call and teardown (a module fixture is charged to the first test that makes it)."""
    start = _cpu()
    item.user_properties.append((KEY, start))
    item.user_properties.append((WALL_KEY, time.perf_counter()))
    return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    report = yield
    if call.when == "teardown":
        props = dict(item.user_properties)
        start, wall_start = props.get(KEY), props.get(WALL_KEY)
        if start is not None and wall_start is not None:
            report.user_properties = [(k, v) for k, v in report.user_properties if k not in (KEY, WALL_KEY)]
            report.user_properties.append((KEY, _cpu() - start))
            report.user_properties.append((WALL_KEY, time.perf_counter() - wall_start))
    return report


_costs: dict[str, float] = {}
_walls: dict[str, float] = {}


def pytest_runtest_logreport(report):
    if report.when == "teardown":
        props = dict(report.user_properties)
        if props.get(KEY) is not None:
            _costs[report.nodeid] = props[KEY]
            _walls[report.nodeid] = props.get(WALL_KEY, 0.0)


def pytest_terminal_summary(terminalreporter, config):
    n = config.getoption("cpu_times")
    if not _costs or n <= 0:
        return
    terminalreporter.section(f"CPU time: {len(_costs)} tests, {sum(_costs.values()):.1f} s; the {n} dearest")
    for nodeid, cost in sorted(_costs.items(), key=lambda kv: -kv[1])[:n]:
        terminalreporter.write_line(f"{cost:8.2f} s  {nodeid}")
    # Wall time a test spends beyond its CPU: waiting (on a peer, a timeout, real time) or crowded out by
    # the machine's other work; what the workers cannot overlap with computing.
    waits = {nodeid: _walls[nodeid] - cost for nodeid, cost in _costs.items()}
    terminalreporter.section(f"Waiting (wall - CPU): {sum(waits.values()):.1f} s in all; the {n} longest")
    for nodeid, wait in sorted(waits.items(), key=lambda kv: -kv[1])[:n]:
        terminalreporter.write_line(f"{wait:8.2f} s  {nodeid} (wall {_walls[nodeid]:.2f} s)")
