"""Step-response metrics of one Trajectory (issue 3's list; definitions in docs/controllers.md).

Depth metrics refer to the final setpoint z_ref[-1] and the initial depth z[0]. A metric that does not
exist for a run (never rose, never settled, no sliding variable) is None, never a made-up number.
"""
from __future__ import annotations

import math

import numpy as np

from taipan.trajectory import Trajectory

SETTLE_BAND = 0.02       # settling band, fraction of the step (issue 3: 2 %)
TAIL_S = 10.0            # steady-state error and chattering are measured over the last 10 s (issue 3)
THETA_BAND_DEG = 0.5     # pitch "settled" band: our choice, a small fraction of the ~10-40 deg dive pitch
Q_BAND_DEG_S = 0.5       # pitch-rate "settled" band, same reasoning
SIGMA_BAND = 0.01        # sliding band |sigma| (sigma ~ m/s); 1/150 of sigma(0) = -1.47 for the 2 m step
SLIDING_CONTROLLERS = ("smc", "smc_sign", "twisting", "supertwisting")


def _first_crossing(t: np.ndarray, progress: np.ndarray, level: float) -> float | None:
    """First time progress reaches level, linearly interpolated between samples."""
    idx = np.nonzero(progress >= level)[0]
    if len(idx) == 0:
        return None
    k = idx[0]
    if k == 0:
        return float(t[0])
    p0, p1 = progress[k - 1], progress[k]
    return float(t[k - 1] + (level - p0) / (p1 - p0) * (t[k] - t[k - 1]))


def time_inside(t: np.ndarray, error: np.ndarray, band: float) -> float | None:
    """First time after which |error| <= band until the end; None if the last sample is outside."""
    outside = np.nonzero(~(np.abs(error) <= band))[0]  # NaN counts as outside
    if len(outside) == 0:
        return float(t[0])
    if outside[-1] == len(t) - 1:
        return None
    return float(t[outside[-1] + 1])


def step_metrics(tr: Trajectory) -> dict[str, float | bool | None]:
    t, z = tr.t, tr.z
    z0, zd = float(z[0]), float(tr.z_ref[-1])
    step = zd - z0
    if step == 0.0:
        raise ValueError(f"{tr.label}: no depth step (z[0] == z_ref[-1] = {zd})")
    progress = (z - z0) / step  # 0 at the start, 1 at the setpoint, whatever the step's direction
    t10, t90 = _first_crossing(t, progress, 0.1), _first_crossing(t, progress, 0.9)
    settle = time_inside(t, z - zd, SETTLE_BAND * abs(step))
    tail = t >= t[-1] - TAIL_S
    delta_deg = np.degrees(tr.delta_s)
    travel = np.abs(np.diff(delta_deg))
    tail_travel = np.abs(np.diff(delta_deg[tail])).sum()
    tail_span = t[tail][-1] - t[tail][0]
    sliding = tr.controller in SLIDING_CONTROLLERS
    return {
        "rise_time_s": None if t10 is None or t90 is None else t90 - t10,
        "settling_time_s": settle,
        "settled": settle is not None,
        "overshoot_pct": max(0.0, float(np.nanmax(progress)) - 1.0) * 100.0,
        "steady_state_error_m": float(np.mean(np.abs(z[tail] - zd))),
        "final_depth_m": float(z[-1]),
        "peak_delta_s_deg": float(np.max(np.abs(delta_deg))),
        "peak_delta_s_cmd_deg": float(np.max(np.abs(np.degrees(tr.delta_s_cmd)))),
        "peak_theta_deg": float(np.max(np.abs(np.degrees(tr.theta)))),
        "peak_q_deg_s": float(np.max(np.abs(np.degrees(tr.q)))),
        "theta_settling_time_s": time_inside(t, np.degrees(tr.theta), THETA_BAND_DEG),
        "q_settling_time_s": time_inside(t, np.degrees(tr.q), Q_BAND_DEG_S),
        "fin_travel_deg": float(travel.sum()),
        "chattering_deg_s": float(tail_travel / tail_span) if tail_span > 0 else math.nan,
        "sigma_reach_time_s": time_inside(t, tr.sigma, SIGMA_BAND) if sliding else None,
        "tail_max_abs_sigma": float(np.max(np.abs(tr.sigma[tail]))) if sliding else None,
    }


# --- the paper's claims (DESIGN.md §4), judged from the metrics of one scenario and mode ---------------
FOUR = ("pd", "smc", "twisting", "supertwisting")
HOSMC = ("twisting", "supertwisting")
CHATTER_RATIO = 0.1  # "without chattering": at most a tenth of the sign-SMC's fin activity


def _s(value: float | None, unit: str = "s") -> str:
    return "never" if value is None else f"{value:.3g} {unit}"


def _late(value: float | None) -> float:
    """A time that never happened sorts after every time that did."""
    return math.inf if value is None else value


def paper_claims(metrics: dict[str, dict], scenario: str, mode: str) -> list[dict]:
    """One verdict per claim: holds True/False from the numbers (None if a needed run is missing)."""
    m = metrics
    claims = []

    def claim(cid, text, needs, judge):
        missing = [c for c in needs if c not in m]
        if missing:
            holds, evidence = None, f"not evaluated: no run of {', '.join(missing)}"
        else:
            holds, evidence = judge()
        claims.append({"id": cid, "claim": text, "scenario": scenario, "mode": mode,
                       "holds": holds, "evidence": evidence})

    def settle(c):
        return m[c]["settling_time_s"]

    def pd_slow():
        others = {c: settle(c) for c in FOUR[1:]}
        slowest = all(_late(settle("pd")) > _late(v) for v in others.values())
        exponential = m["pd"]["overshoot_pct"] < SETTLE_BAND * 100
        return slowest and exponential, (
            f"PD settles (2 %) in {_s(settle('pd'))} vs " + ", ".join(f"{c} {_s(v)}" for c, v in others.items())
            + f"; PD overshoot {m['pd']['overshoot_pct']:.2f} % (exponential if < {SETTLE_BAND * 100:g} %)")

    def smc_faster():
        return _late(settle("smc")) < _late(settle("pd")), (
            f"SMC settles in {_s(settle('smc'))}, PD in {_s(settle('pd'))}")

    def hosmc_faster():
        best = min(_late(settle("pd")), _late(settle("smc")))
        return all(_late(settle(c)) < best for c in HOSMC), (
            f"Twisting {_s(settle('twisting'))}, Super-Twisting {_s(settle('supertwisting'))} vs "
            f"PD {_s(settle('pd'))}, SMC {_s(settle('smc'))}")

    def hosmc_precise():
        sse = {c: m[c]["steady_state_error_m"] for c in FOUR}
        return all(sse[c] < min(sse["pd"], sse["smc"]) for c in HOSMC), (
            "mean |z - zd| over the last 10 s: " + ", ".join(f"{c} {sse[c]:.2e} m" for c in FOUR))

    def no_chattering():
        ref = m["smc_sign"]["chattering_deg_s"]
        chat = {c: m[c]["chattering_deg_s"] for c in HOSMC + ("smc",)}
        return all(chat[c] <= CHATTER_RATIO * ref for c in HOSMC), (
            f"fin travel over the last 10 s: sign-SMC {ref:.3g} deg/s; "
            + ", ".join(f"{c} {chat[c]:.3g} deg/s" for c in HOSMC + ("smc",))
            + f" (without chattering: <= {CHATTER_RATIO:g} x sign-SMC)")

    def clearest_in_pitch():
        def gain(key):  # fractional improvement of the slower HOSMC over the better of PD and SMC
            best_classic = min(_late(m[c][key]) for c in ("pd", "smc"))
            worst_hosmc = max(_late(m[c][key]) for c in HOSMC)
            if not math.isfinite(worst_hosmc):
                return -math.inf
            if not math.isfinite(best_classic):
                return 1.0
            return 1.0 - worst_hosmc / best_classic if best_classic > 0 else 0.0

        def pct(g):
            return "a HOSMC never settles" if g == -math.inf else f"{g:+.0%}"
        g = {k: gain(k) for k in ("settling_time_s", "theta_settling_time_s", "q_settling_time_s")}
        holds = min(g["theta_settling_time_s"], g["q_settling_time_s"]) > g["settling_time_s"]
        return holds, ("settling-time gain of the slower HOSMC over the better of PD and SMC: "
                       f"z {pct(g['settling_time_s'])}, theta {pct(g['theta_settling_time_s'])}, "
                       f"q {pct(g['q_settling_time_s'])} (bands 2 %, {THETA_BAND_DEG} deg, {Q_BAND_DEG_S} deg/s)")

    def st_faster():
        tw, st = m["twisting"]["sigma_reach_time_s"], m["supertwisting"]["sigma_reach_time_s"]
        return _late(st) < _late(tw), (
            f"|sigma| <= {SIGMA_BAND} for good from: Super-Twisting {_s(st)}, Twisting {_s(tw)}")

    def st_rougher():
        tw, st = m["twisting"]["chattering_deg_s"], m["supertwisting"]["chattering_deg_s"]
        return st > tw, f"chattering index: Super-Twisting {st:.3g} deg/s, Twisting {tw:.3g} deg/s"

    claim("pd_slow_exponential", "PD is slow and its depth response exponential", FOUR, pd_slow)
    claim("smc_faster_than_pd", "SMC is faster than PD", ("pd", "smc"), smc_faster)
    claim("hosmc_faster", "Twisting and Super-Twisting are faster than PD and SMC", FOUR, hosmc_faster)
    claim("hosmc_more_precise", "Twisting and Super-Twisting are more precise than PD and SMC", FOUR,
          hosmc_precise)
    claim("hosmc_no_chattering", "Twisting and Super-Twisting remove the chattering of sliding modes",
          HOSMC + ("smc", "smc_sign"), no_chattering)
    claim("improvement_clearest_in_pitch", "the improvement is clearest in theta and q", FOUR,
          clearest_in_pitch)
    claim("st_converges_faster", "Super-Twisting converges faster than Twisting", HOSMC, st_faster)
    claim("st_less_smooth", "Super-Twisting's control is less smooth than Twisting's", HOSMC, st_rougher)
    return claims


# The metrics table of `taipan compare` and `taipan run`: (metric key, column header, format).
TABLE_COLUMNS = (
    ("rise_time_s", "rise 10-90 % (s)", "{:.2f}"), ("settling_time_s", "settling 2 % (s)", "{:.2f}"),
    ("overshoot_pct", "overshoot (%)", "{:.2f}"), ("steady_state_error_m", "ss error (m)", "{:.1e}"),
    ("peak_delta_s_deg", "max δs (deg)", "{:.1f}"), ("peak_theta_deg", "max θ (deg)", "{:.1f}"),
    ("fin_travel_deg", "fin travel (deg)", "{:.0f}"), ("chattering_deg_s", "chattering (deg/s)", "{:.3g}"),
    ("sigma_reach_time_s", "σ within ±0.01 from (s)", "{:.2f}"),
)


def metrics_table(rows: list[tuple[str, dict]]) -> str:
    """The Markdown metrics table, one (controller, metrics) row each: `taipan compare`'s and `taipan run`'s."""
    lines = ["| controller | " + " | ".join(h for _, h, _ in TABLE_COLUMNS) + " |",
             "|---" * (len(TABLE_COLUMNS) + 1) + "|"]
    for controller, m in rows:
        lines.append(f"| {controller} | " + " | ".join(cell(m.get(k), fmt) for k, _, fmt in TABLE_COLUMNS) + " |")
    return "\n".join(lines)


def cell(value, fmt: str) -> str:
    return "—" if value is None else fmt.format(value)  # never happened, or not applicable (PD's sigma)
