"""The golden logs in logs/golden/: the paper's scenario, one lockstep run per controller.

`python -m taipan.golden` (or `taipan replay --regenerate-golden`) rewrites them: for each controller it
runs the two real processes on loopback as `taipan run` does (`taipan.launcher.Processes`, configured
over MAVLink by `taipan.launcher.configure`, lockstep), checks that both fresh logs replay exactly, and
only then puts them in place.
tests/test_replay.py replays every golden log and requires exact agreement, so a change of behaviour of
the autopilot or the simulator shows there; when the change is intended, regenerate and commit the logs.
logs/golden/README.md says what the files are.
"""
from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

GOLDEN_DIR = Path(__file__).resolve().parent.parent / "logs" / "golden"
CONTROLLERS = ("pd", "smc", "twisting", "supertwisting")
# The paper's scenario (§II.B): start at the surface at u0 = 1 m/s, reach 2 m. 20 s instead of the
# figures' span keeps the four pairs of logs near 4 MB; every controller is past its transient by then.
DEPTH_M = 2.0
DURATION_S = 20.0
RATE_HZ = 50.0   # the default control rate (DESIGN.md §1)
# One real-time run too: its autopilot log replays on the recorded tick times (a real-time SITL log
# cannot replay exactly: which command a frame used depends on the wall clock). Short: it takes wall time.
REALTIME_CONTROLLER = "smc"
REALTIME_DURATION_S = 3.0


def golden_logs(controller: str, directory: Path = GOLDEN_DIR) -> dict[str, Path]:
    """The golden autopilot and SITL log of one controller."""
    stem = f"{controller}-{DEPTH_M:g}m-{DURATION_S:g}s"
    return {"autopilot": directory / f"{stem}-autopilot.mcap", "sitl": directory / f"{stem}-sitl.mcap"}


def realtime_golden_log(directory: Path = GOLDEN_DIR) -> Path:
    return directory / f"{REALTIME_CONTROLLER}-{DEPTH_M:g}m-{REALTIME_DURATION_S:g}s-realtime-autopilot.mcap"


def final_depth(autopilot_log: Path) -> float:
    """Depth in the last ODOMETRY the autopilot received (m)."""
    from taipan_link.reader import iter_records

    depth = float("nan")
    for record in iter_records(autopilot_log, ["/sim/in/ODOMETRY"]):
        depth = record.data["z"]
    return depth


def regenerate(directory: Path = GOLDEN_DIR, controllers=CONTROLLERS, realtime: bool = True,
               out=sys.stdout) -> int:
    """Rewrite the golden logs; 1 if any run fails or a fresh log does not replay (that one is kept)."""
    from taipan.launcher import RunConfig

    directory.mkdir(parents=True, exist_ok=True)
    jobs = [(RunConfig(controller=c, depth_m=DEPTH_M, duration_s=DURATION_S, rate_hz=RATE_HZ), golden_logs(c, directory))
            for c in controllers]
    if realtime:
        jobs.append((RunConfig(controller=REALTIME_CONTROLLER, depth_m=DEPTH_M, duration_s=REALTIME_DURATION_S,
                               rate_hz=RATE_HZ, realtime=True), {"autopilot": realtime_golden_log(directory)}))
    failed = 0
    for cfg, targets in jobs:
        failed += not _run_into(cfg, targets, out)
    return 1 if failed else 0


def record_run(cfg) -> dict[str, str]:
    """The logs of one run of the two processes, started and configured as `taipan run` does; the run
    ends when the SITL stops itself at the duration. Only the logs are wanted here, so unlike
    `taipan.launcher.run_sitl` no trajectory is read back. Raises `LaunchError`."""
    from groundstation.client import GroundStation
    from taipan.launcher import LaunchError, Processes, configure

    deadline = time.monotonic() + cfg.wall_timeout_s()
    with Processes(cfg) as procs, GroundStation.connect(f"udpout:127.0.0.1:{procs.gcs_port}") as gcs:
        configure(gcs, cfg)
        while procs.sitl.poll() is None:
            gcs.pump(0.05)
            if procs.autopilot.poll() is not None:
                raise LaunchError(procs.autopilot.describe_exit() + " during the run")
            if time.monotonic() > deadline:
                raise LaunchError(f"run not finished after {cfg.wall_timeout_s():g} s wall time")
        if procs.sitl.proc.returncode != 0:
            raise LaunchError(procs.sitl.describe_exit())
        codes = procs.stop()
    if codes.get("autopilot") != 0:
        raise LaunchError(procs.autopilot.describe_exit() + " on SIGINT")
    return procs.logs


def _run_into(cfg, targets: dict[str, Path], out) -> bool:
    """One run in a scratch directory; its logs replace `targets` only if they replay exactly."""
    from taipan.launcher import LaunchError
    from taipan.replay import replay_autopilot, replay_sitl

    name = f"{cfg.controller}{' real time' if cfg.realtime else ''}"
    with tempfile.TemporaryDirectory(prefix="taipan-golden-") as tmp:
        cfg.log_dir, cfg.echo_stderr = tmp, False
        try:
            logs = record_run(cfg)
        except LaunchError as exc:
            print(f"{name}: run failed, golden logs kept: {exc}", file=out)
            return False
        replay = {"autopilot": replay_autopilot, "sitl": replay_sitl}
        checks = [replay[kind](logs[kind]) for kind in targets]
        bad = [c for c in checks if not c.ok]
        if bad:
            print(f"{name}: a fresh log does not replay, golden logs kept:\n"
                  + "\n".join(c.summary() for c in bad), file=out)
            return False
        for kind, target in targets.items():
            os.replace(logs[kind], target)
    print(f"{name}: final depth {final_depth(targets['autopilot']):.3f} m, {checks[0].control_steps} control "
          "steps: " + ", ".join(f"{p.name} ({p.stat().st_size / 1e6:.2f} MB)" for p in targets.values()),
          file=out)
    return True


if __name__ == "__main__":
    sys.exit(regenerate())
