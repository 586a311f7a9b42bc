"""The wave filter of the depth path (docs/controllers.md "Wave filter"): the estimate's wave-frequency part
kept out of the depth laws, as ship autopilots keep the first-order wave motion out of theirs (Fossen 2011,
Handbook of Marine Craft Hydrodynamics and Motion Control, ch. 11 "wave filtering": a notch at the
encounter frequency in cascade with the loop).

The autopilot is not told the sea state: the filter finds the waves in its own depth estimate and is on
only while it sees them, so a world without waves flies exactly as before (the outputs are passed through
untouched). It is off by default (DEFAULT_ENABLED): it does not reach what it was for (the docs say why).

- Detection: the depth through a second-order high-pass (DETECT_WN, damping 0.7: a dive's ramp gives 0, its
  accelerations a short transient), swings counted with a hysteresis of +-DETECT_M (a -> + crossing is one
  swing, as taipan.metrics.limit_cycle counts a cycle). On after ON_SWINGS swings each within MAX_PERIOD_S
  of the one before (a regular oscillation, not a dive's one or two overshoots); off after OFF_S without one.
- Frequency: the zero up-crossings' period of the same high-passed depth (the sea's mean zero-crossing
  period at encounter, near the peak's for a narrow JONSWAP spectrum whose high frequencies the depth
  attenuates), averaged until the switch-on and then kept: a moving notch is itself a disturbance.
- Notch: N(s) = (s^2 + wn^2) / (s^2 + 2 zeta wn s + wn^2) at that frequency on depth, heave, pitch and pitch
  rate, the signals the laws feed back, NOTCH_ZETA wide enough for the spectrum's spread. Realised as x -
  2 zeta wn BP(x), BP the band-pass s / (s^2 + 2 zeta wn s + wn^2), integrated semi-implicitly at each
  estimate's time step. The filters run whether on or off, so switching on starts from a settled state.
"""
from __future__ import annotations

import math

DETECT_WN = 0.6        # rad/s: the high-pass (10 s period) below the wave band (3-20 s), above a dive's
DETECT_ZETA = 0.7
CROSS_M = 0.003        # m: the zero-crossing hysteresis, a few times the depth estimate's noise
DETECT_M = 0.02        # m: the swing hysteresis; the realistic world's depth noise is millimetres
ON_SWINGS = 6
MAX_PERIOD_S = 20.0    # swell's longest periods; a slower swing is not a wave
MIN_PERIOD_S = 1.0
OFF_S = 30.0
PERIODS_KEPT = 8       # up-crossing periods averaged for the notch's frequency (~35 s of a 4.3 s sea)
DEFAULT_WN = 2.0 * math.pi / 5.0   # before any wave is seen (the filter is off then): a 5 s sea
NOTCH_ZETA = 0.5       # the notch's half-power width about +-50 % of wn: JONSWAP's peak and its encounter spread
N_SIGNALS = 4          # depth, heave w, pitch, pitch rate q
# Off unless asked for (SensorEstimator(wave_filter=True), or this flag for every estimator built after it
# is set, as benchmarks/bench_wave_filter.py does): measured, it takes 15-20 % off pid's fin activity in
# the waves scenario and costs smc_i depth on one seed of two (docs/controllers.md "Wave filter").
DEFAULT_ENABLED = False


def enabled_by_default() -> bool:
    return DEFAULT_ENABLED


def _oscillator_step(x1: float, x2: float, u: float, wn: float, zeta: float, dt: float) -> tuple[float, float]:
    """x1' = x2, x2' = u - wn^2 x1 - 2 zeta wn x2 (semi-implicit Euler): x2 is u through s / (s^2 + ...)."""
    x2 = (x2 + dt * (u - wn * wn * x1)) / (1.0 + 2.0 * zeta * wn * dt)
    return x1 + dt * x2, x2


class WaveFilter:
    """step(t_usec, values) -> values: the notch's output while waves are seen, the values otherwise."""

    def __init__(self, enabled: bool = True):
        self.enabled = bool(enabled)
        self.reset()

    def reset(self) -> None:
        self.on = False
        self._t: int | None = None
        self._hp = (0.0, 0.0)            # the detector's high-pass states
        self._side = 0                   # -1 / +1: the last side of the hysteresis the depth swung to
        self._swings: list[int] = []     # time_usec of the last swings
        self._bp = [(0.0, 0.0)] * N_SIGNALS
        self._mean: list[float] | None = None   # each signal's value at the first step (the band-pass starts there)
        self._wn = DEFAULT_WN            # rad/s, the notch's frequency
        self._cross = 0                  # the zero-crossing side
        self._up: int | None = None      # the last up-crossing's time_usec
        self._periods: list[float] = []  # s, the last up-crossing periods

    def get_state(self) -> dict:
        return {"on": self.on, "_t": self._t, "_hp": self._hp, "_side": self._side, "_swings": list(self._swings),
                "_bp": list(self._bp), "_mean": None if self._mean is None else list(self._mean), "_wn": self._wn,
                "_cross": self._cross, "_up": self._up, "_periods": list(self._periods)}

    def set_state(self, state) -> None:
        self.on, self._t, self._side, self._wn = bool(state["on"]), state["_t"], int(state["_side"]), state["_wn"]
        self._hp = tuple(state["_hp"])
        self._cross, self._up = int(state["_cross"]), state["_up"]
        self._periods = list(state["_periods"])
        self._swings = list(state["_swings"])
        self._bp = [tuple(x) for x in state["_bp"]]
        self._mean = None if state["_mean"] is None else list(state["_mean"])

    def step(self, t: int, values: tuple) -> tuple:
        if not self.enabled:
            return values
        dt = 0.0 if self._t is None else (t - self._t) / 1e6
        self._t = t
        if self._mean is None:
            self._mean = list(values)
        if not 0.0 < dt <= 1.0:
            return values
        self._detect(t, values[0], dt)
        wn, zeta = self._wn, NOTCH_ZETA
        out = []
        for i, v in enumerate(values):
            x1, x2 = _oscillator_step(*self._bp[i], v - self._mean[i], wn, zeta, dt)
            self._bp[i] = (x1, x2)
            out.append(v - 2.0 * zeta * wn * x2)
        return tuple(out) if self.on else values

    def _detect(self, t: int, depth: float, dt: float) -> None:
        assert self._mean is not None     # step sets it first
        x1, x2 = self._hp
        x1, x2 = _oscillator_step(x1, x2, depth - self._mean[0], DETECT_WN, DETECT_ZETA, dt)
        self._hp = (x1, x2)
        # the high-pass: u - 2 zeta wn x2 - wn^2 x1 = x2' (s^2 / (s^2 + 2 zeta wn s + wn^2))
        hp = depth - self._mean[0] - 2.0 * DETECT_ZETA * DETECT_WN * x2 - DETECT_WN ** 2 * x1
        # The frequency from the zero up-crossings (the mean zero-crossing period of a sea; a hysteresis
        # of CROSS_M against the depth noise), the switch from the swings beyond +-DETECT_M.
        cross = 1 if hp > CROSS_M else -1 if hp < -CROSS_M else 0
        if cross and cross != self._cross:
            if cross > 0 and self._cross < 0:
                if (not self.on and self._up is not None and len(self._swings) >= 2
                        and MIN_PERIOD_S * 1e6 <= t - self._up <= MAX_PERIOD_S * 1e6):
                    # the mean of the last PERIODS_KEPT periods of an oscillation under way (two swings
                    # seen: not a dive's transient); once on, kept: a notch that moves is a disturbance
                    self._periods = (self._periods + [(t - self._up) / 1e6])[-PERIODS_KEPT:]
                    self._wn = 2.0 * math.pi * len(self._periods) / sum(self._periods)
                self._up = t
            self._cross = cross
        side = 1 if hp > DETECT_M else -1 if hp < -DETECT_M else 0
        if side and side != self._side:
            if side > 0 and self._side < 0:
                if self._swings and not MIN_PERIOD_S * 1e6 <= t - self._swings[-1] <= MAX_PERIOD_S * 1e6:
                    self._swings = []
                self._swings = (self._swings + [t])[-ON_SWINGS:]
                if len(self._swings) >= ON_SWINGS:
                    self.on = True
            self._side = side
        if self.on and self._swings and t - self._swings[-1] > OFF_S * 1e6:
            self.on, self._swings = False, []
