"""The batch step's on-disk cache across processes: Python processes share one cache folder, with different
vehicles and environments, both fin modes, and an edit to a compiled helper's source in between; each
checks batch == single step, and the cache is reused exactly when nothing that the machine code depends
on changed (numba's own hit and miss counters, the cache files untouched). Two processes that start
together on an empty folder compile once: one compiles, the other waits for it and loads
(batch_kernel.compile_lock)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "taipan_sitl"

RUN = """
import json, sys
import numpy as np
import taipan_sitl
from taipan_sitl.batch import batch_kernel
from taipan_sitl.batch.batch_params import BatchStepper, param_vector
from taipan_sitl.dynamics.environment import Environment
from taipan_sitl.dynamics.model import TaipanModel, quaternion_from_euler
from taipan_sitl.files.vehicle import load_vehicle
vehicle = load_vehicle(sys.argv[1])
envs = [Environment(), Environment(buoyancy_trim=0.01, current_ned=(0.2, 0.1, 0.0),
                                   external_moment_body=(0.0, 0.3, 0.0))]
equal, out = [], []
for ideal in (False, True):
    models = [TaipanModel(vehicle, ideal_fins=ideal, environment=e) for e in envs]
    states = np.array([m.trim_state(depth=2.0) for m in models])
    states[:, 3:7] = quaternion_from_euler(0.1, 0.2, 0.3)
    commands = np.array([[0.3, -0.2, 900.0], [-0.5, 0.1, 1200.0]])
    params = np.stack([param_vector(vehicle, e) for e in envs])
    batch, single = states, [s.tolist() for s in states]
    for _ in range(20):
        batch = BatchStepper(ideal).step(batch, commands, params, 0.01)
        single = [m._rk4_single(s, c, 0.01) for m, s, c in zip(models, single, commands)]
    equal.append(bool(np.array_equal(batch, np.array(single))))
    out.append(batch.tolist())
stats = batch_kernel.kernel().stats
print(json.dumps({"package": taipan_sitl.__file__, "equal": equal, "out": out,
                  "hits": sum(stats.cache_hits.values()), "misses": sum(stats.cache_misses.values())}))
"""


def cache_files(folder: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.bitexact
@pytest.mark.process
def test_processes_sharing_a_cache_folder_step_batch_equal_single_through_vehicles_modes_and_edits(tmp_path):
    source = tmp_path / "src"
    shutil.copytree(PACKAGE, source / "taipan_sitl", ignore=shutil.ignore_patterns("__pycache__"))
    cache = tmp_path / "numba-cache"
    env = dict(os.environ, PYTHONPATH=str(source), NUMBA_CACHE_DIR=str(cache))

    def start(vehicle: str) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-c", RUN, vehicle], env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, cwd=tmp_path)

    def result(process: subprocess.Popen, vehicle: str) -> dict:
        out, err = process.communicate(timeout=300)
        assert process.returncode == 0, err
        result = json.loads(out)
        assert Path(result["package"]).is_relative_to(source)           # the copy runs, not the checkout
        assert result["equal"] == [True, True], f"batch != single with {vehicle}"
        return result

    def run(vehicle: str) -> dict:
        return result(start(vehicle), vehicle)

    # An empty cache and two processes at once (two vehicles, the same sources): one compiles, the other
    # waits for it and loads what it wrote.
    together = {vehicle: start(vehicle) for vehicle in ("taipan2003", "taipan-physical")}
    try:
        counts = sorted((r["hits"], r["misses"]) for r in [result(p, v) for v, p in together.items()])
    finally:   # a failed check leaves no process behind
        for process in together.values():
            if process.poll() is None:
                process.kill()
                process.wait()
    assert counts == [(0, 1), (1, 0)]
    first = run("taipan2003")                                   # compiled by one of them: loads
    assert (first["hits"], first["misses"]) == (1, 0)
    files = cache_files(cache)
    assert any(name.endswith(".nbc") for name in files)
    second = run("taipan-physical")                             # other vehicle, same sources: loads
    assert (second["hits"], second["misses"]) == (1, 0)
    assert cache_files(cache) == files                          # nothing written
    # A numeric constant of a compiled helper in another file than the kernel's (what numba's own key
    # misses): the cache must not serve the old machine code.
    forces = source / "taipan_sitl/dynamics/forces.py"
    text = forces.read_text()
    old = "    return (1.0 - yy - zz, xy - wz, xz + wy,"
    assert text.count(old) == 1
    forces.write_text(text.replace(old, "    return (1.0 - yy - zz - 1e-3, xy - wz, xz + wy,"))
    edited = run("taipan2003")
    assert (edited["hits"], edited["misses"]) == (0, 1)
    assert edited["out"] != first["out"]                        # the edit is in the machine code
