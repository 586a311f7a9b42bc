"""Per-run vehicle parameters for the batch step: every number the equations read, one row per run, and the
stepper that advances N runs at once with one compilation per process, whatever their parameters
(docs/model.md §7).

A campaign draws a perturbed Vehicle and Environment per run (a replaced coefficient, a trim, a current, a
load) and converts each with `param_vector`; the derived numbers (the inverse mass-matrix blocks, the
calibrated lift, the buoyancy with its trim, the surface parts, the actuator limits and lags) are computed
here in Python by the very code the one-vehicle model runs, so row i of a batch steps exactly as
`TaipanModel(vehicle_i, ideal_fins, environment_i)` does. numba is imported by the first `BatchStepper`.
"""
from __future__ import annotations

import math

import numpy as np

from taipan_sitl.dynamics.environment import Environment
from taipan_sitl.dynamics.equations import N_PARAMS, PARAM_NAMES, flatten_constants  # noqa: F401 (re-exported)
from taipan_sitl.dynamics.model import N_COMMANDS, N_STATES, TaipanModel
from taipan_sitl.files.vehicle import Vehicle


def param_vector(vehicle: Vehicle, environment: Environment | None = None) -> np.ndarray:
    """The (N_PARAMS,) row of one run: what TaipanModel(vehicle, environment=environment) binds. The fin
    mode is not a parameter (BatchStepper's)."""
    if not isinstance(vehicle, Vehicle):
        raise ValueError(f"vehicle must be a Vehicle, got {type(vehicle).__name__}")
    if environment is not None and environment.has_sea:
        raise ValueError("the compiled batch has no waves or Gauss-Markov current (taipan_sitl.dynamics.sea runs "
                         "one vehicle at a time)")
    if environment is not None and environment.has_fin_play:
        raise ValueError("the compiled batch has no fin play (taipan_sitl.dynamics.actuators acts per period in "
                         "taipan_sitl.dynamics.simulation)")
    return flatten_constants(TaipanModel(vehicle, environment=environment).constants)


class PerRunParams:
    """N parameter rows split by what varies between them: `base`, the first row;
    `index`, the parameters whose bits differ in some row; `table` (len(index), N), their values per run
    (a row per parameter: the kernel copies each into a block of runs in one contiguous sweep).
    A campaign's draws perturb some of the N_PARAMS numbers (116 of 296 in campaigns/robustness.toml), so
    a run's step reads those and no more; N copies of one row have nothing in `table`. Split once and step
    many times."""

    def __init__(self, params):
        params = np.ascontiguousarray(_checked("params", params, N_PARAMS))
        bits = params.view(np.int64)            # bits, not values: -0.0 and 0.0 are different parameters
        self.n = params.shape[0]
        self.base = params[0].copy()
        self.index = np.flatnonzero((bits != bits[0]).any(axis=0)).astype(np.int64)
        self.table = np.ascontiguousarray(params[:, self.index].T)


class BatchStepper:
    """RK4 steps of N independent vehicles, each with its own parameter row (param_vector).

    The compiled code takes the parameters and the fin mode as arguments, so one compilation (or one load
    from the on-disk cache, taipan_sitl.batch.batch_kernel) serves every vehicle and both fin modes."""

    def __init__(self, ideal_fins: bool = False):
        from taipan_sitl.batch import batch_kernel      # imports numba: only the batch path pays it
        self.ideal_fins = bool(ideal_fins)
        self._kernel = batch_kernel.batch_step

    def step(self, states, commands, params, dt) -> np.ndarray:
        """One RK4 step of every vehicle with its command held: states (N, 16), commands (N, 3)
        [delta_s_cmd rad, delta_r_cmd rad, rpm_cmd], params (N, N_PARAMS) or their PerRunParams (split
        once: what a loop of steps should pass), dt in s. Rows are independent; returns the new (N, 16)
        states (quaternions renormalised, fins inside their stops), the transpose of step_columns'."""
        states = _checked("states", states, N_STATES)
        commands = _checked("commands", commands, N_COMMANDS, states.shape[0])
        return self._step(states.T, commands.T, params, dt, 1).T

    def step_columns(self, states, commands, params, dt, substeps: int = 1) -> np.ndarray:
        """`step` on the transposed arrays, one run a column: states (16, N), commands (3, N), returning the
        new (16, N) after `substeps` steps of dt with the commands held (a control period in one call).
        The compiled step's own layout: a loop of steps that keeps its states so transposes none."""
        states = _checked("states.T", np.asarray(states, dtype=np.float64).T, N_STATES).T
        commands = _checked("commands.T", np.asarray(commands, dtype=np.float64).T, N_COMMANDS, states.shape[1]).T
        return self._step(states, commands, params, dt, substeps)

    def _step(self, states: np.ndarray, commands: np.ndarray, params, dt, substeps) -> np.ndarray:
        """The kernel on (16, N) states and (3, N) commands whose shapes are checked (by step or
        step_columns, each naming the arrays as its caller passed them); the rest checked here."""
        n = states.shape[1]
        if not isinstance(params, PerRunParams):
            params = PerRunParams(_checked("params", params, N_PARAMS, n))
        elif params.n != n:
            raise ValueError(f"params are for {params.n} runs, states for {n}")
        if not np.isfinite(commands).all():
            raise ValueError("commands must be finite")
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not 0.0 < dt < math.inf:
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps must be a whole number >= 1, got {substeps!r}")
        return self._kernel(np.ascontiguousarray(states), np.ascontiguousarray(commands), params.base, params.index,
                            params.table, float(dt), self.ideal_fins, substeps)


def _checked(name: str, array, width: int, rows: int | None = None) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != width or (rows is not None and array.shape[0] != rows):
        want = f"({rows if rows is not None else 'N'}, {width})"
        raise ValueError(f"{name} must have shape {want}, got {array.shape}")
    return array
