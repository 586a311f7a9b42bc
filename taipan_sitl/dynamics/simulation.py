"""Fixed-rate simulation: an integer number of RK4 substeps per control period, the command held."""
from __future__ import annotations

import math

import numpy as np

from taipan_sitl.dynamics import actuators
from taipan_sitl.dynamics.model import FIN_R, FIN_S, TaipanModel

# 10 ms: tests/test_model.py::test_default_step_converged shows the paper's 0 -> 2 m dive at this step
# stays within 1 mm of depth of a 10x finer step (measured figures in docs/model.md §5).
DEFAULT_PHYSICS_DT = 0.01


def substeps_per_period(control_rate_hz: float, physics_dt: float) -> int:
    """Smallest integer n with period / n <= physics_dt (the step is never coarser than asked)."""
    period = 1.0 / control_rate_hz
    return max(1, math.ceil(period / physics_dt - 1e-9))


class Simulation:
    """One vehicle (or a batch: state (N, N_STATES)) advanced one control period at a time.

    Time is kept as an integer count of periods, so it does not drift over long runs."""

    def __init__(self, model: TaipanModel, control_rate_hz: float,
                 physics_dt: float = DEFAULT_PHYSICS_DT, state=None):
        if not (math.isfinite(control_rate_hz) and control_rate_hz > 0.0):
            raise ValueError(f"control_rate_hz must be a positive number, got {control_rate_hz}")
        if not (math.isfinite(physics_dt) and physics_dt > 0.0):
            raise ValueError(f"physics_dt must be a positive number, got {physics_dt}")
        self.model = model
        self.control_rate_hz = float(control_rate_hz)
        self.period = 1.0 / self.control_rate_hz
        self.substeps = substeps_per_period(self.control_rate_hz, physics_dt)
        self.dt = self.period / self.substeps
        self.state = model.trim_state() if state is None else np.array(state, dtype=float)
        self.periods = 0
        # The fins' play (taipan_sitl.dynamics.actuators), none in paper mode: its memory moves with the
        # state, so a period integrated and not taken (`integrate` without `step_to`) leaves it as it was.
        env = model.environment
        self.fin_play = None if model.ideal_fins else actuators.FinPlay.from_degrees(
            env.fin_quantum_deg, env.fin_deadband_deg, env.fin_backlash_deg)
        if self.fin_play is not None:
            if self.state.ndim != 1:
                raise ValueError("the fins' play runs one vehicle at a time (state (16,))")
            self.play_memory = ((float(self.state[FIN_S]),) * 2, (float(self.state[FIN_R]),) * 2)
            self._pending: tuple | None = None

    def use_compiled(self, wait: bool = False):
        """One vehicle's periods through the compiled step once loaded (TaipanModel.use_compiled)."""
        return self.model.use_compiled(wait)

    @property
    def time_s(self) -> float:
        return self.periods * self.period

    def advance(self, command) -> np.ndarray:
        """Integrate one control period with `command` held; returns the new state."""
        return self.step_to(self.integrate(command))

    def step_to(self, state: np.ndarray) -> np.ndarray:
        """Move to the state `integrate` gave, one period on."""
        if self.fin_play is not None and self._pending is not None and self._pending[0] is state:
            self.play_memory = self._pending[1]
        self.state = state
        self.periods += 1
        return state

    def integrate(self, command) -> np.ndarray:
        """The state one control period from now with `command` held, without moving there (`step_to`):
        a lockstep simulator whose command is delayed computes the next frame while its answer is out."""
        command = np.asarray(command, dtype=float)
        if not np.isfinite(command).all():
            raise ValueError(f"command must be finite, got {command}")
        state = self.state
        if self.fin_play is not None:
            # The servo is commanded within its travel (as the wire's +-1 has it), then the plays act.
            fin_max = self.model.fin_max_rad
            clipped = [min(fin_max, max(-fin_max, x)) for x in command.tolist()[:2]] + command.tolist()[2:]
            values, memory = actuators.apply(self.fin_play, self.play_memory, clipped)
            command = np.array(values)
        compiled = self.model.compiled
        new = None
        if state.ndim == 1 and compiled is not None:
            new = compiled.period(state, self.model.actuator_targets(command), self.dt, self.substeps)
        if new is not None:
            state = new
        elif state.ndim == 1:
            # Stay on Python floats across the substeps (the fast single-vehicle path); the command is
            # held, so its actuator targets are the same for every substep.
            floats: list | tuple = state.tolist()
            targets = self.model.actuator_targets(command)
            if self.model.water is None:
                for _ in range(self.substeps):
                    floats = self.model.step_floats(floats, targets, self.dt)
            else:             # moving water: each substep at its own time (as the integer periods give it)
                start = self.time_s
                for i in range(self.substeps):
                    floats = self.model.step_floats(floats, targets, self.dt, start + i * self.dt)
            state = np.array(floats)
        else:
            for _ in range(self.substeps):
                state = self.model.rk4_step(state, command, self.dt)
        if self.fin_play is not None:
            self._pending = (state, memory)
        return state
