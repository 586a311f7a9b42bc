"""Keeps the `process` marker honest: a test without it that starts an OS process fails, saying so.

`python -m pytest -m "not process and not slow"` is the unit tier (docs/testing.md "Tiers"); it is only fast
and self-contained if every test that starts a process (subprocess, multiprocessing, a fork: the McapRecorder
forks its writer) carries the marker. While an unmarked test sets up, runs and tears down, every way Python has to make a process is
replaced by one that raises ProcessWithoutMarker; the test also fails if the code under test caught it.
"""
from __future__ import annotations

import _posixsubprocess
import os
import subprocess
import sys
from pathlib import Path

import pytest

MARKER = "process"
pytest_plugins = ["cpu_times"]   # `--cpu-times=N`: the N tests that cost the most CPU (tests/cpu_times.py)


def _bytecode_kept_outside_the_tree() -> None:
    """With PYTHONDONTWRITEBYTECODE set (as some machines' images do) every child process a test starts
    compiled the packages from source again (0.17 s of its ~0.5 s start, measured), and every worker
    rewrote every test module's asserts (2.5 s of its collection). So the suite keeps the bytecode, its
    own and its children's, in .pytest_cache/pycache (PYTHONPYCACHEPREFIX): still none beside the
    sources, which is what the setting keeps clean. A prefix the user chose is kept."""
    if not sys.dont_write_bytecode:
        return
    prefix = os.environ.get("PYTHONPYCACHEPREFIX") or str(Path(__file__).resolve().parents[1] / ".pytest_cache"
                                                          / "pycache")
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)   # for the workers and every child process
    os.environ["PYTHONPYCACHEPREFIX"] = prefix
    sys.pycache_prefix = prefix
    sys.dont_write_bytecode = False


_bytecode_kept_outside_the_tree()


class ProcessWithoutMarker(RuntimeError):
    pass


def _refusing(what: str, item: pytest.Item, seen: list[str]):
    def refuse(*_args, **_kwargs):
        message = (f"{item.nodeid} starts a process ({what}) but is not marked "
                   f"@pytest.mark.{MARKER} (see tests/conftest.py)")
        seen.append(message)
        raise ProcessWithoutMarker(message)
    return refuse


# Every path to a new process goes through one of these: subprocess (fork_exec or posix_spawn) through
# Popen._execute_child, multiprocessing's fork context through os.fork, its spawn and forkserver contexts
# through _posixsubprocess.fork_exec, pty through os.forkpty, os.system in C (so it is replaced itself).
_ENTRY_POINTS = [
    (subprocess.Popen, "_execute_child", "subprocess"),
    (_posixsubprocess, "fork_exec", "_posixsubprocess.fork_exec"),
    (os, "fork", "os.fork"),
    (os, "forkpty", "os.forkpty"),
    (os, "posix_spawn", "os.posix_spawn"),
    (os, "posix_spawnp", "os.posix_spawnp"),
    (os, "system", "os.system"),
]


def pytest_addoption(parser, pluginmanager):
    """pyproject's addopts ask pytest-xdist for a worker a core (`-n auto --dist loadgroup`). Without the
    plugin (`-p no:xdist`, or not installed) the two options are still accepted, and the run is one process."""
    if not pluginmanager.has_plugin("xdist"):
        group = parser.getgroup("xdist")
        group._addoption("-n", "--numprocesses", dest="numprocesses", default=None)   # pytest's own call
        group._addoption("--dist", dest="dist", default="no")


def pytest_xdist_auto_num_workers(config):
    """`-n auto`: a worker more than the CPUs. A fifth of the suite's wall time was tests waiting (a peer
    process, a timeout, real time: `--cpu-times` lists them); a third worker computes meanwhile (2 CPUs:
    6 min 3 s with two workers, 5 min 23 s with three, the same CPU time). Not on one CPU, where a
    real-time test would then share it; PYTEST_XDIST_AUTO_NUM_WORKERS, if set, decides (pytest-xdist's own)."""
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS"):
        return None
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return cpus + 1 if cpus >= 2 else cpus


def pytest_configure(config):
    """Under pytest-xdist, worker k may use CPUs 2k and 2k+1 (modulo those there are): a lockstep pair goes
    on the first two CPUs its launcher may use (taipan.launch.processes.place_pair), so without this every
    worker's pair would share CPUs 0 and 1 on a machine that has more. On 2 CPUs nothing changes."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if worker.startswith("gw") and hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
        k = 2 * int(worker[2:])
        if len(cpus) > 2:
            os.sched_setaffinity(0, {cpus[k % len(cpus)], cpus[(k + 1) % len(cpus)]})


def pytest_collection_modifyitems(config, items):
    """The tests of a module that use a fixture of module scope defined in it (a run through the processes,
    a long simulation, a table computed once) go to one pytest-xdist worker (`--dist loadgroup`), so the
    fixture is made once rather than once a worker. A test's own xdist_group marker wins."""
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        if info is None or item.get_closest_marker("xdist_group") is not None:
            continue
        module = item.nodeid.split("::")[0]
        for name in item.fixturenames:
            defs = info.name2fixturedefs.get(name) or ()
            if defs and defs[-1].scope != "function" and defs[-1].baseid == module:
                item.add_marker(pytest.mark.xdist_group(module))
                break


def pytest_sessionstart(session):
    """Caches a library builds by running a child process on first use, built here, before any test: on a
    fresh machine matplotlib's font list runs fc-list, which would fail the first pure test that plots."""
    import matplotlib.font_manager  # noqa: F401  (importing it loads or builds the font list)


def pytest_report_header(config):
    """The kernels the numerics run on: a bit-exact failure on one machine names the dispatch it had."""
    from cpu_dispatch import describe
    return describe()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item):
    return (yield from _guarded(item))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    return (yield from _guarded(item))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_teardown(item):
    return (yield from _guarded(item))


def _guarded(item: pytest.Item):
    """Around one phase of an unmarked test: no process may start (module fixtures included, as they are
    set up within the first test's setup phase)."""
    if item.get_closest_marker(MARKER) is not None:
        return (yield)
    seen: list[str] = []
    with pytest.MonkeyPatch.context() as patch:
        for owner, name, what in _ENTRY_POINTS:
            if hasattr(owner, name):
                patch.setattr(owner, name, _refusing(what, item, seen))
        result = yield
    if seen:   # raised inside the code under test, which may have caught it
        raise ProcessWithoutMarker(seen[0])
    return result
