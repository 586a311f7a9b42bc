"""The golden logs in logs/golden/: the paper's scenario, one lockstep run per controller, and the realistic
world with the sensor estimator for two of the integral laws.

`python -m taipan.golden` (or `taipan replay --regenerate-golden`) rewrites them: for each controller it
runs `taipan run`'s code (`taipan.launch.runs.run_sitl`: two real processes on loopback, configured over
MAVLink), checks that both fresh logs replay exactly, and only then puts them in place.
tests/test_replay.py replays every golden log and requires exact agreement, so a change of behaviour of
the autopilot or the simulator shows there; when the change is intended, regenerate and commit the logs.
logs/golden/README.md says what the files are.
"""
from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

from taipan.launch.processes import LaunchError
from taipan.replay.replay_autopilot import replay_autopilot
from taipan.replay.replay_sitl import replay_sitl
from taipan.launch.runs import RunConfig, run_sitl

REGENERATE_HINT = "python -m taipan.golden"
GOLDEN_DIR = Path(__file__).resolve().parent.parent / "logs" / "golden"
CONTROLLERS = ("pd", "smc", "twisting", "supertwisting")
# The realistic world (sensors, DVL, delay, trim, current, surface) through the sensor estimator: the
# path a vehicle's autopilot takes, replayed bit for bit like the paper's. Two laws keep the folder small.
REALISTIC_CONTROLLERS = ("smc_i", "supertwisting_i")
# The paper's scenario (§II.B) in the paper's (ideal) world: start at the surface at u0 = 1 m/s, reach
# 2 m. 20 s instead of the figures' span keeps the logs near 5 MB; every controller is past its transient.
DEPTH_M = 2.0
DURATION_S = 20.0
RATE_HZ = 50.0   # the autopilot's default control rate
# One real-time run too: its autopilot log replays on the recorded tick times (a real-time SITL log
# cannot replay exactly: which command a frame used depends on the wall clock). Short: it takes wall time.
REALTIME_CONTROLLER = "smc"
REALTIME_DURATION_S = 3.0


def golden_logs(controller: str, directory: Path = GOLDEN_DIR, world: str = "ideal") -> dict[str, Path]:
    """The golden autopilot and SITL log of one controller in one world."""
    stem = f"{controller}-{DEPTH_M:g}m-{DURATION_S:g}s" + ("" if world == "ideal" else f"-{world}")
    return {"autopilot": directory / f"{stem}-autopilot.mcap", "sitl": directory / f"{stem}-sitl.mcap"}


def realtime_golden_log(directory: Path = GOLDEN_DIR) -> Path:
    return directory / f"{REALTIME_CONTROLLER}-{DEPTH_M:g}m-{REALTIME_DURATION_S:g}s-realtime-autopilot.mcap"


def regenerate(directory: Path = GOLDEN_DIR, controllers=CONTROLLERS, realtime: bool = True,
               out=sys.stdout, realistic_controllers=REALISTIC_CONTROLLERS) -> int:
    """Rewrite the golden logs; 1 if any run fails or a fresh log does not replay (that one is kept)."""
    directory.mkdir(parents=True, exist_ok=True)
    jobs = [(RunConfig(controller=c, depth_m=DEPTH_M, duration_s=DURATION_S, rate_hz=RATE_HZ, world="ideal",
                       estimator="truth"), golden_logs(c, directory)) for c in controllers]
    jobs += [(RunConfig(controller=c, depth_m=DEPTH_M, duration_s=DURATION_S, rate_hz=RATE_HZ, world="realistic",
                        seed=0, estimator="sensors"), golden_logs(c, directory, "realistic"))
             for c in realistic_controllers]
    if realtime:
        jobs.append((RunConfig(controller=REALTIME_CONTROLLER, depth_m=DEPTH_M, duration_s=REALTIME_DURATION_S,
                               rate_hz=RATE_HZ, realtime=True, world="ideal", estimator="truth"),
                     {"autopilot": realtime_golden_log(directory)}))
    failed = 0
    for cfg, targets in jobs:
        failed += not _run_into(cfg, targets, out)
    return 1 if failed else 0


def _run_into(cfg, targets: dict[str, Path], out) -> bool:
    """One run in a scratch directory; its logs replace `targets` only if they replay exactly."""
    name = f"{cfg.controller} ({cfg.world}{', real time' if cfg.realtime else ''})"
    with tempfile.TemporaryDirectory(prefix="taipan-golden-") as tmp:
        # A relative log folder, from inside the scratch one: the recorded command lines then name no
        # folder of this machine (the golden logs are files of the project).
        cfg.log_dir, cfg.echo_stderr = "golden", False
        here = os.getcwd()
        os.chdir(tmp)
        try:
            result = run_sitl(cfg)
        except LaunchError as exc:
            print(f"{name}: run failed, golden logs kept: {exc}", file=out)
            return False
        finally:
            os.chdir(here)
        result.logs = {kind: os.path.join(tmp, path) for kind, path in result.logs.items()}
        replay = {"autopilot": replay_autopilot, "sitl": replay_sitl}
        checks = [replay[kind](result.logs[kind]) for kind in targets]
        bad = [c for c in checks if not c.ok]
        if bad:
            print(f"{name}: a fresh log does not replay, golden logs kept:\n"
                  + "\n".join(c.summary() for c in bad), file=out)
            return False
        for kind, target in targets.items():
            os.replace(result.logs[kind], target)
    assert result.trajectory is not None    # run_sitl returned: the run has its trajectory
    print(f"{name}: final depth {float(result.trajectory.z[-1]):.3f} m, {checks[0].control_steps} control "
          "steps: " + ", ".join(f"{p.name} ({p.stat().st_size / 1e6:.2f} MB)" for p in targets.values()),
          file=out)
    return True


if __name__ == "__main__":
    sys.exit(regenerate())
