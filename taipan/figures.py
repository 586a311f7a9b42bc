"""Figures of `taipan compare`: one per controller laid out like the paper's Figs. 3-6 (z, theta, q,
delta_s against t), an overlay of the four controllers, and a close-up of the fins at the end of the run
where chattering shows. Degrees on every angle axis a person reads."""
from __future__ import annotations

import math
from pathlib import Path
from typing import cast

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib import ticker  # noqa: E402
import numpy as np  # noqa: E402

from autopilot.laws.controllers import INTEGRAL_OF  # noqa: E402
from taipan.metrics import step_metrics  # noqa: E402
from taipan.trajectory import Trajectory  # noqa: E402

TITLES = {"pd": "PD (Bjorn / NDRE)", "smc": "SMC, tanh boundary layer",
          "smc_sign": "SMC, sign (no boundary layer)",
          "twisting": "Twisting", "supertwisting": "Super-Twisting"}
MODE_LABELS = {"saturated": "vehicle fin limits", "paper": "paper mode (unsaturated)"}
# Saturated drawn over paper mode: the paper-mode fins swing far wider and would hide it.
MODE_STYLE = {"saturated": dict(color="tab:blue", lw=1.4, zorder=3),
              "paper": dict(color="tab:orange", lw=1.1, ls="--", zorder=2)}
CONTROLLER_COLOR = {"pd": "tab:gray", "smc": "tab:blue", "smc_sign": "tab:purple", "twisting": "tab:green",
                    "supertwisting": "tab:red"}
# An integral variant is drawn dashed in its law's colour, so each pair reads as one law with and without.
for _law, _variant in INTEGRAL_OF.items():
    TITLES[_variant] = f"{TITLES[_law]} + integral"
    CONTROLLER_COLOR[_variant] = CONTROLLER_COLOR[_law]
INTEGRAL_VARIANTS = frozenset(INTEGRAL_OF.values())
DEG = math.degrees(1.0)
PANELS = (("z", "depth z (m)", 1.0), ("theta", "pitch θ (deg)", DEG), ("q", "pitch rate q (deg/s)", DEG),
          ("delta_s", "stern planes δs (deg)", DEG))


def _depth_axis(ax, trs):
    ax.invert_yaxis()  # depth grows downward, as the vehicle goes (late in a run the upper right is empty)
    ax.plot(trs[0].t, trs[0].z_ref, color="k", lw=0.8, ls=":", label="setpoint")


def controller_figure(trs: list[Trajectory], path: Path, fin_max_deg: float | None) -> Path:
    """z, theta, q, delta_s of one controller in every mode given (paper Figs. 3-6)."""
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for ax, (series, ylabel, scale) in zip(axes, PANELS):
        for tr in trs:
            ax.plot(tr.t, getattr(tr, series) * scale, label=MODE_LABELS.get(tr.mode, tr.mode),
                    **MODE_STYLE.get(tr.mode, {}))
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    _depth_axis(axes[0], trs)
    if fin_max_deg is not None:
        for sign in (-1, 1):
            axes[3].axhline(sign * fin_max_deg, color="k", lw=0.7, ls=":")
        axes[3].text(trs[0].t[-1], fin_max_deg, f" ±{fin_max_deg:g}° fin limit", va="bottom", ha="right",
                     fontsize=8)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time t (s)")
    fig.suptitle(f"{TITLES.get(trs[0].controller, trs[0].controller)}: {trs[0].scenario} scenario")
    return _save(fig, path, left=0.1, right=0.97, top=0.95, bottom=0.06, hspace=0.1)


def overlay_figure(trs: list[Trajectory], path: Path, modes: list[str]) -> Path:
    """The controllers on shared axes, one column per mode."""
    fig, axes = plt.subplots(4, len(modes), figsize=(6 * len(modes), 9), sharex=True, squeeze=False)
    for col, mode in enumerate(modes):
        runs = [tr for tr in trs if tr.mode == mode]
        for ax, (series, ylabel, scale) in zip(axes[:, col], PANELS):
            for tr in runs:
                ax.plot(tr.t, getattr(tr, series) * scale, lw=1.2, color=CONTROLLER_COLOR.get(tr.controller),
                        ls="--" if tr.controller in INTEGRAL_VARIANTS else "-",
                        label=TITLES.get(tr.controller, tr.controller))
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel(ylabel)
        if runs:
            _depth_axis(axes[0, col], runs)
        axes[0, col].set_title(MODE_LABELS.get(mode, mode))
        axes[-1, col].set_xlabel("time t (s)")
    axes[0, 0].legend(loc="upper right", fontsize=7, ncol=2 if len({tr.controller for tr in trs}) > 5 else 1)
    with_integral = any(tr.controller in INTEGRAL_VARIANTS for tr in trs)
    fig.suptitle(f"{trs[0].scenario} scenario: PD, SMC, Twisting, Super-Twisting"
                 + ("\n(dashed: with integral action)" if with_integral else ""))
    # One column needs a wider left margin than two for the same y labels to fit.
    return _save(fig, path, left=0.13 if len(modes) == 1 else 0.07, right=0.98, top=0.89 if with_integral else 0.92,
                 bottom=0.06,
                 hspace=0.1, wspace=0.15)


def chattering_figure(trs: list[Trajectory], path: Path, modes: list[str], window_s: float = 2.0) -> Path:
    """Top: stern planes over the last window_s seconds, offset removed. Bottom: the chattering index
    (fin travel per second over the last 10 s) on a log scale, where a sign law's 100x shows."""
    fig, axes = plt.subplots(2, len(modes), figsize=(6 * len(modes), 7), squeeze=False)
    for col, mode in enumerate(modes):
        runs = [tr for tr in trs if tr.mode == mode]
        ax = axes[0, col]
        for tr in runs:
            tail = tr.t >= tr.t[-1] - window_s
            d = np.degrees(tr.delta_s[tail])
            ax.plot(tr.t[tail], d - d.mean(), lw=1.0, drawstyle="steps-post",
                    color=CONTROLLER_COLOR.get(tr.controller), label=TITLES.get(tr.controller, tr.controller))
        amplitudes = [np.ptp(np.degrees(tr.delta_s[tr.t >= tr.t[-1] - window_s])) for tr in runs]
        if max(amplitudes) > 20 * max(sorted(amplitudes)[-2], 1e-3):  # one law dwarfs the rest
            ax.set_yscale("symlog", linthresh=0.1)
            _plain_log_labels(ax)
            ax.set_ylabel("δs minus its mean (deg, symlog)")
        else:
            ax.set_ylabel("δs minus its mean (deg)")
        ax.set_title(f"fins over the last {window_s:g} s, {MODE_LABELS.get(mode, mode)}")
        ax.set_xlabel("time t (s)")
        ax.grid(alpha=0.3)
        bars = axes[1, col]
        # cast: chattering_deg_s is always a float (step_metrics: None only for the settling metrics)
        values = [max(cast(float, step_metrics(tr)["chattering_deg_s"]), 1e-6) for tr in runs]
        bars.bar(range(len(runs)), values, color=[CONTROLLER_COLOR.get(tr.controller, "tab:brown") for tr in runs])
        for i, v in enumerate(values):
            bars.text(i, v, f"{v:.3g}", ha="center", va="bottom", fontsize=8)
        bars.set_xticks(range(len(runs)), [tr.controller for tr in runs])
        bars.set_yscale("log")
        _plain_log_labels(bars)
        bars.set_ylabel("chattering index (deg/s, log)")
        bars.grid(alpha=0.3, axis="y")
    axes[0, 0].legend(loc="upper left", fontsize=7, framealpha=0.9)
    fig.suptitle("Fin chattering after settling: close-up and index (fin travel per second, last 10 s)")
    return _save(fig, path, left=0.07, right=0.98, top=0.9, bottom=0.07, hspace=0.35, wspace=0.18)


def _plain_log_labels(ax) -> None:
    """Tick labels as plain numbers: matplotlib's default mathtext labels on log axes take seconds."""
    ax.yaxis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(ticker.NullFormatter())


def _save(fig, path: Path, **margins) -> Path:
    """Fixed margins per figure: an automatic layout pass costs a third of the drawing time."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.subplots_adjust(**margins)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
