"""A campaign's results: per controller the success rate, percentiles of each metric, the worst runs with
their draws, a sensitivity ranking (Spearman rank correlation of each uncertain input with each metric),
and figures (box plots and histograms). Computed from the members' metrics alone, in run-index order, so
the report does not depend on how the runs were chunked or where they ran."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from taipan.campaigns.campaign_file import Campaign
from taipan.campaigns.campaign_sim import DEPTH_MAX, ENVELOPE_HZ, METRICS

PERCENTILES = (5, 25, 50, 75, 95)
WORST = 5                      # worst runs listed per controller
SHOWN = ("settling_time_s", "overshoot_pct", "steady_state_error_m", "peak_delta_s_deg", "fin_travel_deg",
         "chattering_deg_s")   # the figures' metrics
LABELS = {"settling_time_s": "settling time 2 % (s)", "overshoot_pct": "overshoot (%)",
          "steady_state_error_m": "steady-state error (m)", "peak_delta_s_deg": "peak fin (deg)",
          "fin_travel_deg": "fin travel (deg)", "chattering_deg_s": "chattering index (deg/s)",
          "rise_time_s": "rise time 10-90 % (s)", "peak_theta_deg": "peak pitch (deg)"}


def _column(runs: list[dict], key: str) -> np.ndarray:
    """A metric over the runs; None (never happened) as NaN."""
    return np.array([np.nan if r[key] is None else r[key] for r in runs], dtype=float)


def _late(runs: list[dict], key: str) -> np.ndarray:
    """A time over the runs, a run that never got there as +inf (it ranks after every one that did)."""
    return np.array([math.inf if r[key] is None else r[key] for r in runs], dtype=float)


def summary(values: np.ndarray) -> dict:
    """Percentiles, mean, extremes of the finite values, and how many there are."""
    v = values[np.isfinite(values)]
    if not len(v):
        return {"count": 0}
    out = {"count": int(len(v)), "mean": float(v.mean()), "min": float(v.min()), "max": float(v.max())}
    out.update({f"p{p}": float(x) for p, x in zip(PERCENTILES, np.percentile(v, PERCENTILES))})
    return out


def sensitivity(draws: dict[str, list[float]], runs: list[dict]) -> dict[str, list[dict]]:
    """Per metric, the uncertain inputs ranked by |Spearman rho| with it (settling time ranks a run that
    never settles last); an input or metric that does not vary gives no rho and is left out."""
    from scipy.stats import spearmanr

    out = {}
    for key in METRICS:
        m = _late(runs, key) if key.endswith("_time_s") else _column(runs, key)
        ok = ~np.isnan(m)
        rows: list[dict[str, Any]] = []
        for name, values in draws.items():
            x = np.asarray(values)[ok]
            if ok.sum() < 3 or np.ptp(x) == 0.0 or np.unique(m[ok]).size < 2:
                continue
            rho, p = spearmanr(x, m[ok])
            if np.isfinite(rho):
                rows.append({"input": name, "rho": float(rho), "p_value": float(p)})
        out[key] = sorted(rows, key=lambda r: (-abs(r["rho"]), r["input"]))
    return out


def worst_runs(runs: list[dict], draws: dict[str, list[float]], count: int = WORST) -> list[dict]:
    """The failed runs first, then the latest to settle, then the largest steady-state error."""
    def badness(i):
        r = runs[i]
        return (r["success"], -(_late([r], "settling_time_s")[0]), -(r["steady_state_error_m"] or math.inf))
    order = sorted(range(len(runs)), key=lambda i: (badness(i), i))[:count]
    return [{"index": i, "metrics": runs[i], "draw": {k: v[i] for k, v in draws.items()}} for i in order]


def build_report(campaign: Campaign, results: dict[str, list[dict]], draws: dict[str, list[float]]) -> dict:
    controllers: dict[str, dict[str, Any]] = {}
    for name, runs in results.items():
        n = len(runs)
        controllers[name] = {
            "success_rate": sum(r["success"] for r in runs) / n,
            "settled_rate": sum(bool(r["settled"]) for r in runs) / n,
            "deeper_than_depth_max": sum(r["max_depth_m"] is None or r["max_depth_m"] > DEPTH_MAX for r in runs),
            "diverged": sum(r["diverged"] for r in runs),
            "metrics": {k: summary(_column(runs, k)) for k in METRICS + ("max_depth_m",)},
            "worst_runs": worst_runs(runs, draws),
            "sensitivity": sensitivity(draws, runs),
        }
    ranking = sorted(controllers, key=lambda c: (-controllers[c]["success_rate"],
                                                 controllers[c]["metrics"]["settling_time_s"].get("p95", math.inf), c))
    return {
        "campaign": {"name": campaign.name, "description": campaign.description, "file": str(campaign.path),
                     "vehicle": {"name": campaign.vehicle.name, "sha256": campaign.vehicle.sha256},
                     "runs": campaign.runs, "seed": campaign.seed, "mode": campaign.mode,
                     "rate_hz": campaign.rate_hz, "duration_s": campaign.duration_s,
                     "depth_start": campaign.depth_start, "setpoints": [list(s) for s in campaign.setpoints],
                     "controllers": campaign.controllers, "noise_std": campaign.noise_std,
                     "delay_periods": campaign.delay_periods, "depth_max_m": DEPTH_MAX,
                     "inputs": [{"name": i.name, "distribution": i.distribution, "spread": i.spread,
                                 "relative": i.relative, "choices": list(i.choices)} for i in campaign.inputs]},
        "controllers": controllers,
        "ranking": ranking,     # most successful first, then the smaller 95th-percentile settling time
        "runs": {name: {k: [r[k] for r in runs] for k in runs[0]} for name, runs in results.items()},
        "draws": draws,
    }


def text_summary(report: dict) -> str:
    lines = [f"campaign {report['campaign']['name']}: {report['campaign']['runs']} runs per controller, "
             f"seed {report['campaign']['seed']}",
             f"{'controller':14s} {'success':>8s} {'settle p50':>10s} {'settle p95':>10s} {'sse p95 (m)':>11s} "
             f"{'fin travel p50':>14s} {'chatter p50':>11s}"]
    for name in report["ranking"]:
        c = report["controllers"][name]
        m = c["metrics"]

        def f(key, p, fmt, m=m):
            v = m[key].get(p)
            return "never" if v is None else fmt.format(v)
        lines.append(f"{name:14s} {c['success_rate']:8.1%} {f('settling_time_s', 'p50', '{:.2f}'):>10s} "
                     f"{f('settling_time_s', 'p95', '{:.2f}'):>10s} {f('steady_state_error_m', 'p95', '{:.2e}'):>11s} "
                     f"{f('fin_travel_deg', 'p50', '{:.0f}'):>14s} {f('chattering_deg_s', 'p50', '{:.3g}'):>11s}")
        sens = c["sensitivity"]["steady_state_error_m"][:1] + c["sensitivity"]["settling_time_s"][:1]
        if sens:
            lines.append("    most sensitive: " + "; ".join(
                f"{k} to {s['input']} (rho {s['rho']:+.2f})"
                for k, s in zip(("steady-state error", "settling time"), sens)))
    return "\n".join(lines)


def figures(report: dict, out_dir: Path) -> list[Path]:
    """Box plots and histograms of SHOWN per controller (settling time over the runs that settled)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    names = list(report["runs"])
    written = []
    title = f"campaign {report['campaign']['name']}: {report['campaign']['runs']} runs per controller"
    for kind in ("box", "hist"):
        if kind == "box":
            fig, axes = plt.subplots(2, 3, figsize=(max(13.0, 2.0 * len(names)), 8.0), constrained_layout=True)
        else:   # one row per controller, one column per metric: no histogram hides another
            fig, grid = plt.subplots(len(names), len(SHOWN), figsize=(2.7 * len(SHOWN), 1.25 * len(names) + 1.6),
                                     constrained_layout=True, sharex="col", squeeze=False)
            axes = grid.T   # axes[metric] is a column
        for ax, key in zip(axes.flat if kind == "box" else axes, SHOWN):
            data = [np.array([v for v in report["runs"][c][key] if v is not None], dtype=float) for c in names]
            never = [sum(v is None for v in report["runs"][c][key]) for c in names]
            note = " (settled runs)" if key == "settling_time_s" and any(never) else ""
            if kind == "box":
                ax.boxplot([d if len(d) else [np.nan] for d in data], whis=(5, 95), showfliers=True)
                ax.set_xticks(range(1, len(names) + 1), names, rotation=35, ha="right", fontsize=9)
                ax.set_title(LABELS[key] + note, fontsize=10)
                ax.grid(alpha=0.3)
                continue
            finite = np.concatenate([d for d in data if len(d)]) if any(len(d) for d in data) else np.zeros(1)
            lo, hi = float(finite.min()), float(finite.max())
            if hi - lo <= 1e-9 * max(1.0, abs(hi)):   # every run the same: one bin around it
                lo, hi = lo - 0.5, hi + 0.5
            bins = np.linspace(lo, hi, 31)
            for row, (c, d, missing) in enumerate(zip(names, data, never)):
                cell = ax[row]
                cell.hist(d, bins=bins, color=f"C{row % 10}", alpha=0.8)
                cell.yaxis.set_major_locator(MaxNLocator(integer=True))
                cell.grid(alpha=0.3)
                cell.tick_params(labelsize=8)
                if missing and key == "settling_time_s":
                    cell.text(0.98, 0.9, f"{missing} never", transform=cell.transAxes, ha="right", va="top",
                              fontsize=8, color="gray")
                if key == SHOWN[0]:
                    cell.set_ylabel(f"{c}\nruns", fontsize=9)
            ax[0].set_title(LABELS[key] + note, fontsize=10)
        success = ", ".join(f"{c} {report['controllers'][c]['success_rate']:.0%}" for c in names)
        fig.suptitle(f"{title}" + ("; whiskers 5-95 %" if kind == "box" else "; each row a controller, "
                                   "each column a metric on one scale")
                     + f"\nsuccess (settled, never beyond DEPTH_MAX): {success}", fontsize=11)
        path = out_dir / f"metrics_{kind}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)
    return written


def envelope(depths: dict[str, list[list[float]]], rate_hz: float) -> dict:
    """{"t": [...], controller: {"p5", "p50", "p95", "min", "max"}} of the members' depth at ENVELOPE_HZ."""
    out = {}
    for c, rows in depths.items():
        z = np.array(rows, dtype=float)   # (members, samples)
        z[~np.isfinite(z)] = np.nan
        with np.errstate(all="ignore"):   # a diverged member (non-finite) is left out of the numbers
            out[c] = {name: np.nanpercentile(z, q, axis=0).tolist() for name, q in
                      (("p5", 5), ("p50", 50), ("p95", 95), ("min", 0), ("max", 100))}
        out["t"] = (np.arange(z.shape[1]) / ENVELOPE_HZ).tolist()
    return out


def envelope_figure(report: dict, setpoints, out_dir: Path) -> Path:
    """trajectory_envelope.png: per controller, the median depth, the 5-95 % band and the extremes of the
    members, the setpoint and its +-2 % band, one panel each on one scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env = report["envelope"]
    names = [c for c in env if c != "t"]
    t = np.array(env["t"])
    cols = min(4, len(names))
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.9 * rows + 0.8), sharex=True, sharey=True,
                             squeeze=False, constrained_layout=True)
    z_ref = np.zeros_like(t)
    for start, depth in setpoints:
        z_ref[t >= start] = depth
    step = np.abs(z_ref - np.concatenate([[0.0], z_ref[:-1]]))
    band = 0.02 * np.maximum.accumulate(np.where(step > 0, np.abs(z_ref), 0.0))
    for ax, c in zip(axes.flat, names):
        e = {k: np.array(v) for k, v in env[c].items()}
        ax.fill_between(t, e["min"], e["max"], color="C0", alpha=0.15, linewidth=0, label="min-max")
        ax.fill_between(t, e["p5"], e["p95"], color="C0", alpha=0.35, linewidth=0, label="5-95 %")
        ax.plot(t, e["p50"], color="C0", lw=1.3, label="median")
        ax.step(t, z_ref, where="post", color="black", ls="--", lw=0.9, label="setpoint")
        ax.fill_between(t, z_ref - band, z_ref + band, step="post", color="black", alpha=0.2, linewidth=0,
                        label="±2 % band")
        ax.set_title(c, fontsize=10)
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(names):]:
        ax.set_visible(False)
    axes[0][0].invert_yaxis()   # depth grows downwards (shared y)
    for ax in axes[:, 0]:
        ax.set_ylabel("depth (m, truth)")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=9)
    fig.suptitle(f"campaign {report['campaign']['name']}: depth of {report['campaign']['runs']} runs per "
                 "controller", fontsize=11)
    path = out_dir / "trajectory_envelope.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
