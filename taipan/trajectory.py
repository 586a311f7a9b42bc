"""A closed-loop run as plain arrays: what the metrics, tables and figures read.

Row k holds the state the controller observed at t[k], the command it answered with, and the fin angle
the actuator actually had at t[k]. The in-process runner (taipan.comparison.inprocess) and a real-process run
(built from the recorded sim-link messages) fill the same record, so everything downstream is source-blind.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

SERIES = ("t", "z", "z_ref", "theta", "q", "w", "u", "delta_s_cmd", "delta_s", "sigma", "u_switch")
# Estimate minus truth of what the controller uses, when it ran on an estimator (absent on the exact state).
ESTIMATION_SERIES = ("z_est_error", "theta_est_error", "w_est_error", "q_est_error")
UNITS = {"t": "s", "z": "m", "z_ref": "m", "theta": "rad", "q": "rad/s", "w": "m/s", "u": "m/s",
         "delta_s_cmd": "rad", "delta_s": "rad", "sigma": "-", "u_switch": "rad",
         "z_est_error": "m", "theta_est_error": "rad", "w_est_error": "m/s", "q_est_error": "rad/s"}


@dataclass
class Trajectory:
    controller: str
    mode: str       # "saturated" (vehicle fin limits) or "paper" (unsaturated)
    scenario: str
    t: np.ndarray
    z: np.ndarray
    z_ref: np.ndarray
    theta: np.ndarray
    q: np.ndarray
    w: np.ndarray
    u: np.ndarray            # surge speed
    delta_s_cmd: np.ndarray  # stern planes as commanded
    delta_s: np.ndarray      # stern planes as deflected (after saturation and rate limit)
    sigma: np.ndarray
    u_switch: np.ndarray     # the controller's switching / high-order term
    source: str = "in-process"
    meta: dict = field(default_factory=dict)
    estimation_error: dict | None = None   # ESTIMATION_SERIES -> arrays like t; None: ran on the truth

    def __post_init__(self):
        n: int | None = None
        for name in SERIES:
            a = np.asarray(getattr(self, name), dtype=float)
            if a.ndim != 1:
                raise ValueError(f"trajectory series {name} must be 1-D, got shape {a.shape}")
            if n is None:
                n = len(a)
            elif len(a) != n:
                raise ValueError(f"trajectory series {name} has {len(a)} samples, t has {n}")
            setattr(self, name, a)
        assert n is not None     # SERIES is not empty
        if self.estimation_error is not None:
            if set(self.estimation_error) != set(ESTIMATION_SERIES):
                raise ValueError(f"estimation_error needs exactly {ESTIMATION_SERIES}")
            err = {k: np.asarray(v, dtype=float) for k, v in self.estimation_error.items()}
            if any(a.shape != (n,) for a in err.values()):
                raise ValueError(f"estimation_error series must have t's {n} samples")
            self.estimation_error = err
        if n < 2 or not np.all(np.diff(self.t) > 0):
            raise ValueError("trajectory needs at least 2 samples with strictly increasing t")

    @property
    def label(self) -> str:
        return f"{self.controller}/{self.mode}/{self.scenario}"

    def to_dict(self) -> dict:
        """JSON-ready: series as lists (NaN becomes None, which JSON has)."""
        d = {"controller": self.controller, "mode": self.mode, "scenario": self.scenario,
             "source": self.source, "meta": dict(self.meta)}
        for name in SERIES:
            d[name] = _listed(getattr(self, name))
        if self.estimation_error is not None:
            d["estimation_error"] = {k: _listed(v) for k, v in self.estimation_error.items()}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Trajectory":
        series = {name: np.array([np.nan if v is None else v for v in d[name]], dtype=float) for name in SERIES}
        err = d.get("estimation_error")
        if err is not None:
            err = {k: np.array([np.nan if v is None else v for v in err[k]], dtype=float) for k in err}
        return cls(controller=d["controller"], mode=d["mode"], scenario=d["scenario"],
                   source=d.get("source", "in-process"), meta=dict(d.get("meta", {})), estimation_error=err,
                   **series)


def _listed(a: np.ndarray) -> list:
    return [None if not math.isfinite(v) else v for v in a.tolist()]
