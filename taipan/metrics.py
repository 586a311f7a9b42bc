"""Step-response metrics of one Trajectory (definitions in docs/controllers.md "Metrics").

Depth metrics refer to the final setpoint z_ref[-1] and the initial depth z[0]. A metric that does not
exist for a run (never rose, never settled, no sliding variable) is None, never a made-up number.
"""
from __future__ import annotations

import math

import numpy as np

from taipan.trajectory import Trajectory

SETTLE_BAND = 0.02       # settling band, fraction of the step (the usual 2 %)
TAIL_S = 10.0            # steady-state error and chattering are measured over the last 10 s of a run
THETA_BAND_DEG = 0.5     # pitch "settled" band: our choice, a small fraction of the ~10-40 deg dive pitch
Q_BAND_DEG_S = 0.5       # pitch-rate "settled" band, same reasoning
SIGMA_BAND = 0.01        # sliding band |sigma| (sigma ~ m/s); 1/150 of sigma(0) = -1.47 for the 2 m step
SLIDING_CONTROLLERS = ("smc", "smc_sign", "twisting", "supertwisting")
DEG = math.degrees(1.0)


def first_crossings(t: np.ndarray, progress: np.ndarray, level: float) -> np.ndarray:
    """Per row of progress (N, T): the first time it reaches level, linearly interpolated between
    samples; NaN where it never does."""
    reached = progress >= level
    k = reached.argmax(axis=1)
    after = np.maximum(k, 1)[:, None]
    p0 = np.take_along_axis(progress, after - 1, axis=1)[:, 0]
    p1 = np.take_along_axis(progress, after, axis=1)[:, 0]
    t0, t1 = t[after[:, 0] - 1], t[after[:, 0]]
    with np.errstate(divide="ignore", invalid="ignore"):   # rows crossed at k == 0 or never: not used
        between = t0 + (level - p0) / (p1 - p0) * (t1 - t0)
    return np.where(reached.any(axis=1), np.where(k == 0, t[0], between), math.nan)


def times_inside(t: np.ndarray, error: np.ndarray, band) -> np.ndarray:
    """Per row of error (N, T): the first time after which |error| <= band (a number or (N, 1)) until the
    end; NaN where the last sample is outside."""
    outside = ~(np.abs(error) <= band)  # NaN counts as outside
    last = error.shape[1] - 1 - outside[:, ::-1].argmax(axis=1)
    inside_from = np.where(outside.any(axis=1), t[np.minimum(last + 1, len(t) - 1)], t[0])
    return np.where(outside[:, -1], math.nan, inside_from)


def time_inside(t: np.ndarray, error: np.ndarray, band: float) -> float | None:
    """First time after which |error| <= band until the end; None if the last sample is outside."""
    inside_from = float(times_inside(t, error[None], band)[0])
    return None if math.isnan(inside_from) else inside_from


def step_metrics(tr: Trajectory) -> dict[str, float | bool | None]:
    theta_deg, q_deg = np.degrees(tr.theta), np.degrees(tr.q)
    tail = tr.t >= tr.t[-1] - TAIL_S
    theta_swings = swings(theta_deg, float(np.mean(theta_deg[tail])), THETA_BAND_DEG, THETA_NATURAL_SWINGS)
    q_swings = swings(q_deg, float(np.mean(q_deg[tail])), Q_BAND_DEG_S, Q_NATURAL_SWINGS)
    return {
        **response_metrics(tr),
        **limit_cycle(tr.t, np.degrees(tr.delta_s)),
        **estimation_rms(tr),
        "theta_swings": theta_swings[0],
        "theta_counter_swing_deg": theta_swings[1],
        "q_swings": q_swings[0],
        "q_counter_swing_deg_s": q_swings[1],
    }


def row_sums(x: np.ndarray) -> np.ndarray:
    """Each row's sum, added as numpy adds a 1-D array (pairwise): its sum over axis 1 of the 2-D array
    adds column by column, in another order, which moves the last bits of a run's metrics."""
    return np.array([row.sum() for row in x], dtype=float)


def depth_response(t: np.ndarray, z: np.ndarray, zd: float, delta_s: np.ndarray,
                   theta: np.ndarray) -> dict[str, np.ndarray]:
    """The depth, fin and pitch metrics of response_metrics for N runs at once, one run a row of the
    (N, T) records z, delta_s and theta (rad) on the common times t, towards the final setpoint zd: what
    a Monte Carlo campaign computes for each of its runs. NaN where a metric does not exist (never rose,
    never settled); `rose`: whether the run reached 90 % of its step (a rise time)."""
    z0 = z[:, :1]
    step = zd - z0
    if np.any(step == 0.0):
        raise ValueError(f"no depth step (z[0] == z_ref[-1] = {zd})")
    progress = (z - z0) / step  # 0 at the start, 1 at the setpoint, whatever the step's direction
    tail = t >= t[-1] - TAIL_S
    delta_deg = np.degrees(delta_s)
    tail_span = t[tail][-1] - t[tail][0]
    tail_travel = row_sums(np.abs(np.diff(delta_deg[:, tail], axis=1)))
    overshoot = np.nanmax(progress, axis=1) - 1.0
    return {
        "rise_time_s": first_crossings(t, progress, 0.9) - first_crossings(t, progress, 0.1),
        "rose": (progress >= 0.9).any(axis=1),
        "settling_time_s": times_inside(t, z - zd, SETTLE_BAND * np.abs(step)),
        "overshoot_pct": np.where(overshoot > 0.0, overshoot, 0.0) * 100.0,   # NaN (never finite) as 0
        "steady_state_error_m": row_sums(np.abs(z[:, tail] - zd)) / np.count_nonzero(tail),   # np.mean's
        "final_depth_m": z[:, -1],
        "peak_delta_s_deg": np.max(np.abs(delta_deg), axis=1),
        "peak_theta_deg": np.max(np.abs(np.degrees(theta)), axis=1),
        "fin_travel_deg": row_sums(np.abs(np.diff(delta_deg, axis=1))),
        "chattering_deg_s": tail_travel / tail_span if tail_span > 0 else np.full(len(z), math.nan),
    }


def response_metrics(tr: Trajectory) -> dict[str, float | bool | None]:
    """The step response's metrics (the first part of step_metrics, without the oscillation counts, the
    limit cycle and the estimation error)."""
    try:
        m = {k: v[0] for k, v in depth_response(tr.t, tr.z[None], float(tr.z_ref[-1]), tr.delta_s[None],
                                                  tr.theta[None]).items()}
    except ValueError as error:
        raise ValueError(f"{tr.label}: {error}") from None
    t, tail = tr.t, tr.t >= tr.t[-1] - TAIL_S
    settle = None if math.isnan(m["settling_time_s"]) else float(m["settling_time_s"])
    delta_deg = np.degrees(tr.delta_s)
    sliding = tr.controller in SLIDING_CONTROLLERS
    return {
        "rise_time_s": float(m["rise_time_s"]) if m["rose"] else None,
        "settling_time_s": settle,
        "settled": settle is not None,
        **{k: float(m[k]) for k in ("overshoot_pct", "steady_state_error_m", "final_depth_m", "peak_delta_s_deg")},
        "peak_delta_s_cmd_deg": float(np.max(np.abs(np.degrees(tr.delta_s_cmd)))),
        "peak_theta_deg": float(m["peak_theta_deg"]),
        "peak_q_deg_s": float(np.max(np.abs(np.degrees(tr.q)))),
        "theta_settling_time_s": time_inside(t, np.degrees(tr.theta), THETA_BAND_DEG),
        "q_settling_time_s": time_inside(t, np.degrees(tr.q), Q_BAND_DEG_S),
        "fin_travel_deg": float(m["fin_travel_deg"]),
        "chattering_deg_s": float(m["chattering_deg_s"]),
        "sigma_reach_time_s": time_inside(t, tr.sigma, SIGMA_BAND) if sliding else None,
        "tail_max_abs_sigma": float(np.max(np.abs(tr.sigma[tail]))) if sliding else None,
        "fin_rms_deg": float(np.sqrt(np.mean(delta_deg ** 2))),
    }


LIMIT_CYCLE_FLOOR_DEG = 0.01   # below this half peak-to-peak the fin is still: no limit cycle to time


def limit_cycle(t: np.ndarray, delta_deg: np.ndarray) -> dict[str, float | None]:
    """The fin's limit cycle over the last TAIL_S: its amplitude (half the peak-to-peak, deg) and its
    frequency (Hz: full swings from below to above the mean and back, counted with a hysteresis of half
    the amplitude so that ripple riding on a swing is not a cycle). None when the fin is still."""
    tail = t >= t[-1] - TAIL_S
    d, span = delta_deg[tail], t[tail][-1] - t[tail][0]
    amplitude = float(np.ptp(d)) / 2.0
    if amplitude < LIMIT_CYCLE_FLOOR_DEG or span <= 0:
        return {"limit_cycle_amplitude_deg": amplitude, "limit_cycle_frequency_hz": None}
    e, h = d - d.mean(), 0.5 * amplitude
    side = np.where(e > h, 1, np.where(e < -h, -1, 0))
    side = side[side != 0]
    rises = int(np.count_nonzero(np.diff(side) > 0))   # each -1 -> +1 is one cycle
    return {"limit_cycle_amplitude_deg": amplitude,
            "limit_cycle_frequency_hz": rises / span if rises else None}


def estimation_rms(tr: Trajectory) -> dict[str, float | None]:
    """RMS of estimate minus truth over the whole run (depth m, pitch deg, heave m/s, pitch rate deg/s);
    None when the run controlled on the exact state. Samples before the first estimate (NaN) are left out."""
    keys = {"depth_estimate_rms_m": ("z_est_error", 1.0), "pitch_estimate_rms_deg": ("theta_est_error", DEG),
            "w_estimate_rms_m_s": ("w_est_error", 1.0), "q_estimate_rms_deg_s": ("q_est_error", DEG)}
    err = tr.estimation_error
    if err is None:
        return dict.fromkeys(keys)
    return {k: float(np.sqrt(np.nanmean(err[series] ** 2))) * scale for k, (series, scale) in keys.items()}


# --- the paper's claims (its §III-V and conclusion), judged from the metrics of one scenario and mode ------
FOUR = ("pd", "smc", "twisting", "supertwisting")
HOSMC = ("twisting", "supertwisting")
CHATTER_RATIO = 0.1  # "without chattering": at most a tenth of the sign-SMC's fin activity
# Below this margin a claim is a tie: the model cannot decide it. The +-30 % derivative scenarios move
# the settling times by 1-3 s of 12-38 s, 5-15 %; a closer call says more about the model's unknown
# coefficients than about the controllers (docs/controllers.md, "Margins and ties").
TIE_MARGIN = 0.05


def _s(value: float | None, unit: str = "s") -> str:
    return "never" if value is None else f"{value:.3g} {unit}"


def _late(value: float | None) -> float:
    """A time that never happened sorts after every time that did."""
    return math.inf if value is None else value


def less_margin(a: float | None, b: float | None) -> float:
    """Signed margin of "a < b" for non-negative quantities: (b - a) / max(|a|, |b|), in [-1, 1];
    > 0 when a < b. None (never happened) is later than everything: "never < x" is -1, two nevers 0."""
    a, b = _late(a), _late(b)
    if a == b:
        return 0.0
    if math.isinf(a) or math.isinf(b):
        return 1.0 if math.isinf(b) else -1.0
    return (b - a) / max(abs(a), abs(b))


def verdict(margin: float | None) -> str:
    """holds / fails beyond TIE_MARGIN, tie inside it; "not evaluated" without a margin."""
    if margin is None:
        return "not evaluated"
    return "holds" if margin >= TIE_MARGIN else "fails" if margin <= -TIE_MARGIN else "tie"


def _pct(margin: float) -> str:
    return f"{margin:+.2%}"


def paper_claims(metrics: dict[str, dict], scenario: str, mode: str, pd_gains: str | None = None) -> list[dict]:
    """One verdict per claim from the numbers: a signed margin (> 0 for the claim), "holds" / "fails"
    beyond TIE_MARGIN, "tie" inside it, "not evaluated" if a needed run is missing. `holds` is True,
    False or None (tie or not evaluated). A claim about PD carries `pd_gains`, the gain order of the PD
    run in metrics["pd"] ("swapped", the default, or "printed")."""
    m = metrics
    claims = []

    def claim(cid, text, needs, judge):
        missing = [c for c in needs if c not in m]
        if missing:
            margin, evidence = None, f"not evaluated: no run of {', '.join(missing)}"
        else:
            margin, evidence = judge()
            evidence += f"; margin {_pct(margin)}"
        v = verdict(margin)
        claims.append({"id": cid, "claim": text, "scenario": scenario, "mode": mode,
                       "holds": {"holds": True, "fails": False}.get(v), "evidence": evidence,
                       "verdict": v, "margin": margin, "pd_gains": pd_gains if "pd" in needs else None})

    def settle(c):
        return m[c]["settling_time_s"]

    def pd_slow():
        others = {c: settle(c) for c in FOUR[1:]}
        slowest_other = max(others.values(), key=_late)
        overshoot = m["pd"]["overshoot_pct"]
        limit = SETTLE_BAND * 100
        # A conjunction: the weaker of its two margins decides.
        margin = min(less_margin(slowest_other, settle("pd")), less_margin(overshoot, limit))
        return margin, (
            f"PD settles (2 %) in {_s(settle('pd'))} vs " + ", ".join(f"{c} {_s(v)}" for c, v in others.items())
            + f"; PD overshoot {overshoot:.2f} % (exponential if < {limit:g} %)")

    def smc_faster():
        return less_margin(settle("smc"), settle("pd")), (
            f"SMC settles in {_s(settle('smc'))}, PD in {_s(settle('pd'))}")

    def hosmc_faster():
        best = min((settle("pd"), settle("smc")), key=_late)
        worst = max((settle(c) for c in HOSMC), key=_late)
        return less_margin(worst, best), (
            f"Twisting {_s(settle('twisting'))}, Super-Twisting {_s(settle('supertwisting'))} vs "
            f"PD {_s(settle('pd'))}, SMC {_s(settle('smc'))}")

    def hosmc_precise():
        sse = {c: m[c]["steady_state_error_m"] for c in FOUR}
        return less_margin(max(sse[c] for c in HOSMC), min(sse["pd"], sse["smc"])), (
            "mean |z - zd| over the last 10 s: " + ", ".join(f"{c} {sse[c]:.2e} m" for c in FOUR))

    def no_chattering():
        ref = m["smc_sign"]["chattering_deg_s"]
        chat = {c: m[c]["chattering_deg_s"] for c in HOSMC + ("smc",)}
        return less_margin(max(chat[c] for c in HOSMC), CHATTER_RATIO * ref), (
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
        # The gains are already fractions of a settling time: their difference is the margin.
        margin = min(g["theta_settling_time_s"], g["q_settling_time_s"]) - g["settling_time_s"]
        margin = 0.0 if math.isnan(margin) else min(1.0, max(-1.0, margin))
        return margin, ("settling-time gain of the slower HOSMC over the better of PD and SMC: "
                        f"z {pct(g['settling_time_s'])}, theta {pct(g['theta_settling_time_s'])}, "
                        f"q {pct(g['q_settling_time_s'])} (bands 2 %, {THETA_BAND_DEG} deg, {Q_BAND_DEG_S} deg/s)")

    def pd_oscillates():
        theta, q = m["pd"]["theta_counter_swing_deg"], m["pd"]["q_counter_swing_deg_s"]
        # Both must swing back beyond their band: "a < b" with a = the band, b = the counter-swing.
        parts = {"theta": less_margin(THETA_BAND_DEG, theta), "q": less_margin(Q_BAND_DEG_S, q)}
        return min(parts.values()), (
            f"PD swings back through the final value by theta {theta:.3g} deg "
            f"(margin {_pct(parts['theta'])}), q {q:.3g} deg/s (margin {_pct(parts['q'])}); oscillates if "
            f"beyond {THETA_BAND_DEG} deg and {Q_BAND_DEG_S} deg/s; swings beyond them: "
            f"theta {m['pd']['theta_swings']}, q {m['pd']['q_swings']} "
            f"(a non-oscillating dive has {THETA_NATURAL_SWINGS} and {Q_NATURAL_SWINGS})")

    def st_faster():
        tw, st = m["twisting"]["sigma_reach_time_s"], m["supertwisting"]["sigma_reach_time_s"]
        return less_margin(st, tw), (
            f"|sigma| <= {SIGMA_BAND} for good from: Super-Twisting {_s(st)}, Twisting {_s(tw)}")

    def st_rougher():
        tw, st = m["twisting"]["chattering_deg_s"], m["supertwisting"]["chattering_deg_s"]
        return less_margin(tw, st), f"chattering index: Super-Twisting {st:.3g} deg/s, Twisting {tw:.3g} deg/s"

    claim("pd_slow_exponential", "PD is slow and its depth response exponential", FOUR, pd_slow)
    claim("pd_oscillations", "PD: q and theta present oscillations", ("pd",), pd_oscillates)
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
# Shown when some row ran on an estimator.
ESTIMATION_COLUMNS = (
    ("fin_rms_deg", "fin rms (deg)", "{:.1f}"), ("depth_estimate_rms_m", "z est. rms (m)", "{:.1e}"),
    ("pitch_estimate_rms_deg", "θ est. rms (deg)", "{:.2f}"),
)


def metrics_table(rows: list[tuple[str, dict]]) -> str:
    """The Markdown metrics table, one (controller, metrics) row each: `taipan compare`'s and `taipan
    run`'s."""
    columns: tuple[tuple[str, str, str], ...] = TABLE_COLUMNS
    if any(m.get("depth_estimate_rms_m") is not None for _, m in rows):
        columns += ESTIMATION_COLUMNS
    lines = ["| controller | " + " | ".join(h for _, h, _ in columns) + " |",
             "|---" * (len(columns) + 1) + "|"]
    for controller, m in rows:
        lines.append(f"| {controller} | " + " | ".join(cell(m.get(k), fmt) for k, _, fmt in columns) + " |")
    return "\n".join(lines)


def cell(value, fmt: str) -> str:
    return "—" if value is None else fmt.format(value)  # never happened, or not applicable (PD's sigma)


# --- oscillation of theta and q (the PD claim "q and theta present oscillations") ----------------------
# Oscillation, measurably: a swing of theta (or q) back through its final value, beyond the same band
# that calls it settled (THETA_BAND_DEG, Q_BAND_DEG_S): smaller ripple is what the settling metrics
# already accept as settled (the band is five times the 2-sliding laws' discrete-time ripple in theta,
# so that ripple does not count as oscillation). A dive that does not oscillate has one swing of theta
# (nose down, then back to level) and two of q (pitching down, then up to level); any swing after those
# is the oscillation, and its peak against the band gives the claim a margin. The final value is the
# mean over the last TAIL_S, where steady-state error is measured. Swings are found with a hysteresis
# of a tenth of the band, so a counter-swing under the band is still measured (a continuous margin)
# while numerical ripple is not.
THETA_NATURAL_SWINGS = 1
Q_NATURAL_SWINGS = 2
SWING_HYSTERESIS = 0.1  # of the band


def swing_peaks(x: np.ndarray, final: float, hysteresis: float) -> list[float]:
    """Peak |x - final| of each swing: a swing is a maximal stretch on one side of the final value,
    beyond the hysteresis; samples within it belong to no swing and do not split one, so ripple
    smaller than the hysteresis never counts as a reversal."""
    e = np.asarray(x, dtype=float) - final
    side = np.where(e > hysteresis, 1, np.where(e < -hysteresis, -1, 0))
    keep = np.nonzero(side)[0]
    if len(keep) == 0:
        return []
    starts = np.nonzero(np.diff(side[keep]))[0] + 1
    return [float(np.max(np.abs(e[idx]))) for idx in np.split(keep, starts)]


def swings(x: np.ndarray, final: float, band: float, natural: int) -> tuple[int, float]:
    """(number of swings beyond the band, largest swing after the first `natural` swings beyond the
    band); the second is 0 when there are not that many (the response never got under way)."""
    peaks = swing_peaks(x, final, SWING_HYSTERESIS * band)
    big = [k for k, v in enumerate(peaks) if v > band]
    if len(big) < natural:
        return len(big), 0.0
    after = big[natural - 1] + 1 if natural else 0
    return len(big), max(peaks[after:], default=0.0)
