"""The one-vehicle step compiled (docs/model.md §7, "One vehicle compiled"): the RK4 substeps of a control
period and the derivative the accelerometer reads, as numba runs them (taipan_sitl.batch.batch_kernel's
`_period_one`, `_rates_one`: the same functions as the Python path, so the same bits), made ready off the
caller's path.

`CompiledStep(model)` starts a daemon thread and returns at once. The thread imports numba and loads the
machine code from the source-keyed cache; when that cache has no entry yet, a child Python process compiles
and writes it first, so the seconds of compilation run
beside the caller, not inside its interpreter. Until `ready`, `period` and `rates` return None and the
caller steps in Python: the results are the same either way, so when the switch happens changes nothing a
run records. Moving water (taipan_sitl.dynamics.sea) has no compiled form: `CompiledStep` is then never ready.
`compile_missing=False` loads only what the cache holds: with nothing there it gives up (the Python path
goes on) instead of spending the ~30 s of a compilation (taipan-sitl's `--compiled auto`).
"""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import numpy as np

from taipan_sitl.dynamics.equations import flatten_constants

# Where the compiled step pays, unasked (taipan-sitl --compiled auto, the in-process `taipan compare`): from
# this many periods in one process, and only when the cache holds it. Its load costs ~0.9 s of CPU (numba's
# import, the machine code read), which the periods save back at tens of microseconds each
# (benchmarks/README.md, "The compiled step in the SITL").
AUTO_MIN_PERIODS = 15000


class CompiledStep:
    """The compiled one-vehicle period and derivative of one model, loaded in the background."""

    def __init__(self, model, wait: bool = False, compile_here: bool = False, compile_missing: bool = True):
        self.model = model
        self.row = flatten_constants(model.constants)
        self.ideal_fins = model.ideal_fins
        self.error: str | None = None      # why it never became ready (no numba, compile failed)
        self.cache_warm: bool | None = None   # known once numba is imported: the cache had the machine code
        self.periods = 0                   # control periods stepped compiled
        self._period = self._rates = None
        self._known = threading.Event()    # cache_warm is set (or the load failed before)
        self._done = threading.Event()
        if model.water is not None:
            self.error = "moving water has no compiled step"
            self._known.set()
            self._done.set()
        else:
            threading.Thread(target=self._load, args=(compile_here, compile_missing), name="taipan-compiled-step",
                             daemon=True).start()
        if wait:
            self._done.wait()

    @property
    def ready(self) -> bool:
        return self._rates is not None

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the load has finished (or failed); True when ready."""
        self._done.wait(timeout)
        return self.ready

    def wait_if_warm(self, timeout: float) -> bool:
        """Block (at most `timeout` s in all) until loaded if the cache holds the machine code (about a
        second); with a compilation to do, return at once and let the switch come mid-run. True when ready."""
        deadline = time.monotonic() + timeout
        if self._known.wait(timeout) and self.cache_warm:
            self._done.wait(max(0.0, deadline - time.monotonic()))
        return self.ready

    def period(self, state: np.ndarray, targets: tuple, h: float, substeps: int) -> np.ndarray | None:
        """`substeps` RK4 steps of h from the (16,) state towards the actuator targets
        (TaipanModel.actuator_targets); None until ready."""
        kernel = self._period
        if kernel is None:
            return None
        self.periods += 1
        return kernel(np.ascontiguousarray(state, dtype=np.float64), targets[0], targets[1], targets[2],
                      self.row, float(h), int(substeps), self.ideal_fins)

    def rates(self, state: np.ndarray, targets: tuple) -> np.ndarray | None:
        """equations.rates of the (16,) state as an array; None until ready."""
        kernel = self._rates
        if kernel is None:
            return None
        return kernel(np.ascontiguousarray(state, dtype=np.float64), targets[0], targets[1], targets[2],
                      self.row, self.ideal_fins)

    def _load(self, compile_here: bool, compile_missing: bool) -> None:
        try:
            from taipan_sitl.batch import batch_kernel as bk     # imports numba: here, off the caller's thread
            period, rates = bk.compiled(bk._period_one), bk.compiled(bk._rates_one)
            self.cache_warm = compile_here or all(_cached(d) for d in (period, rates))
            self._known.set()
            if not self.cache_warm:
                if not compile_missing:
                    self.error = "no compiled step in the cache yet (taipan-sitl --compiled on compiles it)"
                    return
                # One process compiles while the others wait for its cache (batch_kernel.compile_lock).
                with bk.compile_lock(period):
                    if not all(_cached(d) for d in (period, rates)):
                        _compile_in_child()
            state = np.ascontiguousarray(self.model.trim_state())
            targets = tuple(self.model.actuator_targets(self.model.trim_command()))
            # The first calls load (or, if the child could not write the cache, compile) the machine code.
            period(state, *targets, self.row, 0.01, 1, self.ideal_fins)
            rates(state, *targets, self.row, self.ideal_fins)
            self._period = period
            self._rates = rates          # last: `ready` reads it
        except Exception as error:       # no numba, no compiler: the Python path goes on
            self.error = f"{type(error).__name__}: {error}"
        finally:
            self._known.set()
            self._done.set()


def _cached(dispatcher) -> bool:
    """Does the source-keyed cache hold an index for this kernel (its machine code for some CPU)?"""
    cache = getattr(dispatcher, "_cache", None)
    index = getattr(getattr(cache, "_cache_file", None), "_index_path", None)
    return index is not None and os.path.exists(index)


# The child compiles in its own interpreter (compile_here) and writes the cache; the fin mode is an argument,
# so one compilation serves both.
_CHILD = ("import sys\nfrom taipan_sitl.dynamics.model import TaipanModel\n"
          "sys.exit(TaipanModel().use_compiled(wait=True, compile_here=True).error)\n")


def _compile_in_child() -> None:
    subprocess.run([sys.executable, "-c", _CHILD], check=False, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
