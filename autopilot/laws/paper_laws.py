"""The paper's depth controllers: PD, SMC (tanh and sign), Twisting, Super-Twisting, and the
interface every depth law shares (DepthController, Param, ControlOutput).

One interface (docs/ARCHITECTURE.md "Controllers"): ``step(x, z_ref) -> ControlOutput`` once per control
period, x = [w, q, theta, z] (SI, rad), delta_s > 0 dives. No sockets, no MAVLink: the autopilot process
and the in-process comparison drive the same objects. The control laws, their sign decisions and the
sources of every default gain are in docs/controllers.md; the short version is beside each class.

Parameters are named as the autopilot exposes them over MAVLink (<= 16 characters). A bad value raises
ValueError and changes nothing. Integrators and the previous sigma are the controller's whole state:
``get_state``/``set_state`` restore it exactly, so a recorded run replays bit for bit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, NamedTuple, Sequence, cast

# Paper §IV, corrected as docs/controllers.md ("Decisions the paper left open", 2) says: the printed k is
# for delta = +k x; with delta = -K x the same numbers become K = -k = [4.905, 1.9838, 0.5528, 0]
# (including the theta entry, which (4.5) prints as +0.5528: a typo). S is the paper's, with its first
# element -1.
PAPER_K = (4.905, 1.9838, 0.5528, 0.0)
PAPER_S = (-1.0, -2.4572, -2.2206, 0.7364)

# Levant's |u| > 1 anti-windup branch (paper eqs. 5.2, 5.3): the high-order term is held within +-1 rad.
U_LIMIT = 1.0

MIN_RATE_HZ, MAX_RATE_HZ = 1.0, 1000.0


class ControlOutput(NamedTuple):   # not a frozen dataclass: one per step, and a tuple builds faster
    delta_s: float  # commanded stern-plane angle, rad, before the actuator saturates it
    sigma: float    # sliding variable S^T x_err (0 for PD, which has none)
    u: float        # switching / high-order term, rad (0 for PD)


@dataclass(frozen=True)
class Param:
    name: str
    default: float
    check: Callable[[float], bool]
    rule: str     # shown in the error when check fails
    source: str   # where the default comes from


def _any(v: float) -> bool:
    return True  # finiteness is already checked by _as_float


def _nonneg(v: float) -> bool:
    return v >= 0.0


def _positive(v: float) -> bool:
    return v > 0.0


def sgn(v: float) -> float:
    """Sign with sgn(0) = 0, as the sliding-mode literature uses it."""
    return (v > 0.0) - (v < 0.0)


class FloatOps:
    """The operations the laws' arithmetic needs that differ between one float and an array over runs.
    The switching functions below take an ``ops``: this one (the default) for one vehicle on floats,
    autopilot.laws.batch_laws.ARRAY for numpy arrays, so both paths run the same equations from one source."""
    sgn = staticmethod(sgn)
    tanh = staticmethod(math.tanh)
    abs = staticmethod(abs)
    minimum = staticmethod(min)
    maximum = staticmethod(max)

    @staticmethod
    def where(condition, if_true, if_false):
        return if_true if condition else if_false

    @staticmethod
    def power(base, exponent):
        # Levant's square root (the default rho) as IEEE sqrt, which every CPU rounds correctly, so the
        # result is the same on every machine; any other rho through libm's pow, the function the batched
        # path maps too (docs/testing.md).
        return math.sqrt(base) if exponent == 0.5 else math.pow(base, exponent)


FLOAT = FloatOps()


def surface_sigma(p: Mapping[str, float], w, q, theta, z_err):
    """sigma = S^T [w, q, theta, z - z_d] (paper eq. 4.2), floats or arrays."""
    return p["SMC_S1"] * w + p["SMC_S2"] * q + p["SMC_S3"] * theta + p["SMC_S4"] * z_err


def surface_nominal(p: Mapping[str, float], w, q, theta, z_err):
    """-K x (paper eq. 4.1), floats or arrays."""
    return -(p["SMC_K1"] * w + p["SMC_K2"] * q + p["SMC_K3"] * theta + p["SMC_K4"] * z_err)


def pd_command(g1: float, k_theta: float, k_q: float, q, theta, z_err):
    """-G1 (z - z_d) + k_theta theta + k_q q (paper eq. 3.4), floats or arrays."""
    return -g1 * z_err + k_theta * theta + k_q * q


def smc_tanh_switching(sigma, eta: float, phi: float, ops=FLOAT):
    """-eta tanh(sigma / phi) (paper eq. 4.5, sign corrected)."""
    return -eta * ops.tanh(sigma / phi)


def sigma_trend(sigma, prev, ops=FLOAT):
    """sgn(sigma_dot) from successive samples; ``prev`` None (no previous sample yet) counts as 0."""
    return 0.0 if prev is None else ops.sgn(sigma - prev)


class DepthController:
    """Shared machinery: validated parameters, explicit state, input checks. Subclasses add the law."""

    NAME = ""
    PARAMS: tuple[Param, ...] = ()

    def __init__(self, rate_hz: float = 50.0, **params: float):
        rate_hz = _as_float("rate_hz", rate_hz)
        if not MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ:
            raise ValueError(f"rate_hz must be within [{MIN_RATE_HZ}, {MAX_RATE_HZ}] Hz, got {rate_hz}")
        self.rate_hz = rate_hz
        self.dt = 1.0 / rate_hz
        self._specs = {p.name: p for p in self.PARAMS}
        self._params = {p.name: p.default for p in self.PARAMS}
        self.set_params(params)
        self.reset()

    # --- parameters -------------------------------------------------------------------------------
    @property
    def params(self) -> dict[str, float]:
        return dict(self._params)

    def set_param(self, name: str, value: float) -> None:
        self.set_params({name: value})

    def set_params(self, values: Mapping[str, float]) -> None:
        """Set several parameters at once, all or nothing (cross-parameter rules see the new set)."""
        candidate = dict(self._params)
        for name, value in values.items():
            spec = self._specs.get(name)
            if spec is None:
                raise ValueError(f"{self.NAME}: unknown parameter {name!r}; known: {sorted(self._specs)}")
            v = _as_float(name, value)
            if not spec.check(v):
                raise ValueError(f"{self.NAME}: {name} = {v} refused: must be {spec.rule}")
            candidate[name] = v
        self._check_together(candidate)
        self._params = candidate

    def _check_together(self, p: dict[str, float]) -> None:
        """Rules that involve more than one parameter; raise ValueError."""

    # --- state ------------------------------------------------------------------------------------
    STATE_KEYS: tuple[str, ...] = ()

    def reset(self) -> None:
        self._state: dict[str, float | None] = {k: None if k == "prev_sigma" else 0.0 for k in self.STATE_KEYS}

    def get_state(self) -> dict[str, float | None]:
        return dict(self._state)

    def set_state(self, state: Mapping[str, float | None]) -> None:
        if set(state) != set(self.STATE_KEYS):
            raise ValueError(f"{self.NAME}: state keys must be {sorted(self.STATE_KEYS)}, got {sorted(state)}")
        new: dict[str, float | None] = {}
        for k, v in state.items():
            new[k] = None if (k == "prev_sigma" and v is None) else _as_float(k, v)
        self._state = new

    # --- control ----------------------------------------------------------------------------------
    def step(self, x: Sequence[float], z_ref: float) -> ControlOutput:
        """One control period. Non-finite input raises ValueError before any state changes."""
        if len(x) != 4:
            raise ValueError(f"x must be [w, q, theta, z], got {len(x)} values")
        w, q, theta, z, z_ref = _as_floats(_STEP_INPUTS, (*x, z_ref))
        return self._law(w, q, theta, z - z_ref)

    def _law(self, w: float, q: float, theta: float, z_err: float) -> ControlOutput:
        raise NotImplementedError


_STEP_INPUTS = ("w", "q", "theta", "z", "z_ref")


def _as_float(name: str, value: object) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]  # any value on purpose: a non-number raises, said below
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


def _as_floats(names: Sequence[str], values: Sequence[Any]) -> tuple[float, ...]:
    """`_as_float` of each value, in one pass when all are good (the control step's inputs, every
    step); otherwise the first bad value's error, as `_as_float` words it."""
    try:
        floats = tuple(map(float, values))
    except (TypeError, ValueError):
        floats = ()
    if len(floats) == len(names) and all(map(math.isfinite, floats)):
        return floats
    return tuple(_as_float(n, v) for n, v in zip(names, values))


# ----------------------------------------------------------------------------------------------------
class PDController(DepthController):
    """Bjorn's NDRE law (paper eq. 3.4): delta_s = -G1 (z - zd) + G2 theta + G3 q.

    PD_SWAP_G23 = 1 (default) applies the printed G3 = 12.963 to theta and G2 = 5.209 to q: on the
    calibrated model that gives pitch poles -4.55 and -2.66, near the stated design -3 +- 2j; the printed
    order gives -13.5 and -0.40 (docs/controllers.md, guarded by tests/test_controllers.py).
    """

    NAME = "pd"
    PARAMS: tuple[Param, ...] = (
        Param("PD_G1", 2.0, _nonneg, ">= 0", "paper §III, G1"),
        Param("PD_G2", 5.209, _nonneg, ">= 0", "paper §III, G2 (printed on theta)"),
        Param("PD_G3", 12.963, _nonneg, ">= 0", "paper §III, G3 (printed on q)"),
        Param("PD_SWAP_G23", 1.0, lambda v: v in (0.0, 1.0), "0 (as printed) or 1 (G2 on q, G3 on theta)",
              "decision from the pitch poles, docs/controllers.md"),
    )

    def pitch_gains(self) -> tuple[float, float]:
        """(gain on theta, gain on q) as applied."""
        g2, g3 = self._params["PD_G2"], self._params["PD_G3"]
        return (g3, g2) if self._params["PD_SWAP_G23"] else (g2, g3)

    def _law(self, w, q, theta, z_err):
        k_theta, k_q = self.pitch_gains()
        return ControlOutput(pd_command(self._params["PD_G1"], k_theta, k_q, q, theta, z_err), 0.0, 0.0)


# ----------------------------------------------------------------------------------------------------
SURFACE_PARAMS = tuple(
    Param(f"SMC_K{i + 1}", PAPER_K[i], _any, "finite", "paper §IV k, sign per delta = -K x")
    for i in range(4)
) + tuple(
    Param(f"SMC_S{i + 1}", PAPER_S[i], _any, "finite", "paper §IV S (first element -1)")
    for i in range(4)
)


class SlidingController(DepthController):
    """delta_s = -K x + u with sigma = S^T [w, q, theta, z - zd] (paper eqs. 4.1, 4.2, 5.4).

    K places the closed-loop poles at [0, -0.5, -0.6, -0.7] and S is the left eigenvector of A - B K for
    the pole at 0, so on the linear model sigma_dot = (S^T B) u exactly: the switching term u alone drives
    sigma. S^T B = +2.35 > 0 on taipan2003, hence every u below opposes sgn(sigma).
    """

    def sigma(self, w: float, q: float, theta: float, z_err: float) -> float:
        return surface_sigma(self._params, w, q, theta, z_err)

    def nominal(self, w: float, q: float, theta: float, z_err: float) -> float:
        return surface_nominal(self._params, w, q, theta, z_err)

    def _law(self, w, q, theta, z_err):
        sigma = self.sigma(w, q, theta, z_err)
        u = self._switching(sigma)
        return ControlOutput(self.nominal(w, q, theta, z_err) + u, sigma, u)

    def _switching(self, sigma: float) -> float:
        raise NotImplementedError


class SMCTanh(SlidingController):
    """Paper eq. (4.5) corrected: u = -eta tanh(sigma / phi), eta = 2.5 rad, phi = 0.4."""

    NAME = "smc"
    PARAMS = SURFACE_PARAMS + (
        Param("SMC_ETA", 2.5, _nonneg, ">= 0", "paper eq. 4.5"),
        Param("SMC_PHI", 0.4, _positive, "> 0 (boundary-layer width)", "paper eq. 4.5"),
    )

    def _switching(self, sigma):
        return smc_tanh_switching(sigma, self._params["SMC_ETA"], self._params["SMC_PHI"])


class SMCSign(SlidingController):
    """u = -eta sgn(sigma): the discontinuous law the paper replaces by tanh, kept to show chattering."""

    NAME = "smc_sign"
    PARAMS = SURFACE_PARAMS + (Param("SMC_ETA", 2.5, _nonneg, ">= 0", "paper eq. 4.5"),)

    def _switching(self, sigma):
        return -self._params["SMC_ETA"] * sgn(sigma)


def twisting_rate(u, sigma, sigma_trend, v_m: float, v_big: float, u_limit: float = U_LIMIT, ops=FLOAT):
    """Levant's twisting u_dot (paper eq. 5.2 with the VM its extracted third line lost); u, sigma and
    sigma_trend floats, or arrays over runs with ops (autopilot.laws.batch_laws).

    sigma_trend is sgn(sigma_dot). Moving away from the surface (sigma * sigma_dot > 0) pushes back with
    the large VM, approaching with the small Vm: each half-turn of the (sigma, sigma_dot) spiral shrinks.
    u_limit is the band of the |u| > 1 branch (the paper's 1 rad; the fin limit in the integral variants).
    """
    if ops is FLOAT:   # one vehicle: branches, so only the taken one is computed
        if abs(u) > u_limit:
            return -u
        if sigma * sigma_trend <= 0.0:
            return -v_m * sgn(sigma)
        return -v_big * sgn(sigma)
    s = ops.sgn(sigma)
    return ops.where(ops.abs(u) > u_limit, -u, ops.where(sigma * sigma_trend <= 0.0, -v_m * s, -v_big * s))


class Twisting(SlidingController):
    """delta_s = -K x + u, u integrated from twisting_rate; sgn(sigma_dot) from successive samples."""

    NAME = "twisting"
    STATE_KEYS: tuple[str, ...] = ("u", "prev_sigma")
    PARAMS = SURFACE_PARAMS + (
        Param("TW_VM", 0.25, _positive, "> 0", "paper §V.A, Vm"),
        Param("TW_VMAX", 0.8, _positive, "> 0", "paper §V.A, VM"),
    )

    def _check_together(self, p):
        if not p["TW_VMAX"] > p["TW_VM"]:
            raise ValueError(f"twisting: TW_VMAX ({p['TW_VMAX']}) must exceed TW_VM ({p['TW_VM']}) "
                             "(Levant's convergence condition VM > Vm)")

    def _switching(self, sigma):
        trend = sigma_trend(sigma, self._state["prev_sigma"])  # first sample: no slope yet, treated as 0
        u = cast(float, self._state["u"])   # a float: only prev_sigma is ever None
        u += self.dt * twisting_rate(u, sigma, trend, self._params["TW_VM"], self._params["TW_VMAX"])
        self._state = {"u": u, "prev_sigma": sigma}
        return u


def super_twisting_terms(u1, sigma, w: float, lam: float, rho: float, sigma0: float,
                         u_limit: float = U_LIMIT, ops=FLOAT):
    """(u1_dot, u2) of Levant's super-twisting (paper eq. 5.3, sigma0 saturating the root term); u_limit
    as in twisting_rate; u1 and sigma floats, or arrays over runs with ops."""
    s = ops.sgn(sigma)
    u2 = -lam * ops.power(ops.minimum(ops.abs(sigma), sigma0), rho) * s
    u = u1 + u2
    u1_dot = ops.where(ops.abs(u) > u_limit, -u, -w * s)
    return u1_dot, u2


class SuperTwisting(SlidingController):
    """delta_s = -K x + u1 + u2; u1 integrates -W sgn(sigma), u2 = -lambda |sigma|^rho sgn(sigma)."""

    NAME = "supertwisting"
    STATE_KEYS: tuple[str, ...] = ("u1",)
    PARAMS = SURFACE_PARAMS + (
        Param("ST_W", 0.4, _positive, "> 0", "paper §V.A, W"),
        Param("ST_LAMBDA", 1.0, _nonneg, ">= 0", "paper §V.A, lambda"),
        Param("ST_RHO", 0.5, lambda v: 0.0 < v <= 0.5, "in (0, 0.5] (Levant's condition)", "paper §V.A"),
        Param("ST_SIGMA0", 0.05, _positive, "> 0", "paper §V.A, sigma0"),
    )

    def _switching(self, sigma):
        p = self._params
        u1 = cast(float, self._state["u1"])   # a float: only prev_sigma is ever None
        u1_dot, u2 = super_twisting_terms(u1, sigma, p["ST_W"], p["ST_LAMBDA"], p["ST_RHO"], p["ST_SIGMA0"])
        u1 += self.dt * u1_dot
        self._state = {"u1": u1}
        return u1 + u2
