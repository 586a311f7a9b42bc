"""`taipan compare`: the paper's comparison of PD, SMC, Twisting and Super-Twisting, reproduced.

Three separate steps, so a run's source does not matter downstream:
1. a runner makes Trajectory records (default: taipan.comparison.inprocess, the model and the control law in
this
   process; a real-process runner can hand over its own records);
2. ``build_report(trajectories)`` computes every metric and every claim verdict from those records;
3. ``write_outputs`` writes the Markdown and JSON tables and the figures.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Callable

from autopilot.laws import user_laws
from autopilot.laws.controllers import INTEGRAL_OF, PDController
from taipan.comparison.inprocess import make_plant, run_one
from taipan.metrics import FOUR, TIE_MARGIN, cell, metrics_table, paper_claims, step_metrics
from taipan.progress import Progress
from taipan.comparison.scenarios import PAPER_CONTROLLERS, SCENARIOS
from taipan.comparison.seeds import SEP, base_name, seeds_markdown
from taipan.trajectory import Trajectory

MODE_TEXT = {"saturated": "the vehicle's fin limits", "paper": "paper mode, fins unsaturated and ideal"}
CONTROLLERS = PAPER_CONTROLLERS
DEFAULT_OUT = Path("out/compare")
# The delay sweep: the paper's saturated step with 0, 20 (one 50 Hz period: the realistic world's) and
# 60 ms from sensors to fins, every law; the fin's limit cycle is what a delay makes of a sliding law.
SWEEP_DELAYS_MS = (0.0, 20.0, 60.0)
SWEEP_CONTROLLERS = PAPER_CONTROLLERS + tuple(INTEGRAL_OF.values())
SWEEP_MODE = "saturated"


# --- report ------------------------------------------------------------------------------------------
# The paper's PD gains in the order it prints them (G2 on theta, G3 on q); the default swaps them
# (docs/controllers.md, decision 4). Both are judged: the claims about PD hold or fail with the order.
PRINTED_PD = {"PD_SWAP_G23": 0.0}
PRINTED_PD_KEY = "pd_printed"  # the printed-order PD run's key among a case's metrics
_PD_DEFAULTS = {p.name: p.default for p in PDController.PARAMS}


def pd_gain_order(tr: Trajectory) -> str | None:
    """"printed" or "swapped" for a PD run with the paper's G2, G3, from the parameters it ran with (the
    controller's defaults when the record does not list them); "designed" for a PD flying a vehicle's own
    pitch gains (taipan.design.gains); None for the other controllers."""
    if tr.controller != "pd":
        return None
    p = {**_PD_DEFAULTS, **tr.meta.get("params", {})}
    if (p["PD_G2"], p["PD_G3"]) != (_PD_DEFAULTS["PD_G2"], _PD_DEFAULTS["PD_G3"]):
        return "designed"
    return "swapped" if p["PD_SWAP_G23"] else "printed"


def build_report(trajectories: list[Trajectory]) -> dict:
    """{"runs": [...], "claims": [...], "robustness": [...]} computed from the records alone.

    A printed-order PD run (pd_gain_order) sits beside the default one: the claims about PD are judged
    once with each present, the others once."""
    runs, default_order = [], None
    by_case: dict[tuple, dict] = {}
    for tr in trajectories:
        m = step_metrics(tr)
        run = {"controller": tr.controller, "mode": tr.mode, "scenario": tr.scenario,
               "source": tr.source, "metrics": m}
        order = pd_gain_order(tr)
        if order:
            run["pd_gains"] = order
            default_order = default_order if order == "printed" else order
        if "estimation_error" in tr.meta:   # a real-process run: what its estimator got wrong
            run["estimation_error"] = tr.meta["estimation_error"]
        runs.append(run)
        by_case.setdefault((tr.scenario, tr.mode), {})[PRINTED_PD_KEY if order == "printed" else tr.controller] = m
    claims = []
    for (scenario, mode), metrics in by_case.items():
        if scenario != "paper":
            continue
        default = {c: v for c, v in metrics.items() if c != PRINTED_PD_KEY}
        claims += paper_claims(default, scenario, mode, pd_gains=default_order if "pd" in default else None)
        if PRINTED_PD_KEY in metrics:
            printed = {**default, "pd": metrics[PRINTED_PD_KEY]}
            claims += [c for c in paper_claims(printed, scenario, mode, pd_gains="printed") if c["pd_gains"]]
    return {"runs": runs, "claims": claims, "robustness": _robustness(by_case)}


# --- delay sweep ---------------------------------------------------------------------------------------
def sweep_scenarios(base=None, delays_ms=SWEEP_DELAYS_MS) -> list:
    """The paper scenario with each delay, labelled by it (the sweep's records are not comparison runs)."""
    base = SCENARIOS["paper"] if base is None else base
    return [dataclasses.replace(base, name=f"{base.name}+{d:g}ms", delay_ms=d, controllers=SWEEP_CONTROLLERS,
                                modes=(SWEEP_MODE,)) for d in delays_ms]


def delay_sweep(trajectories: list[Trajectory], scenarios: list) -> dict:
    """{"scenario", "mode", "delays_ms", "controllers": {law: [{delay_ms, amplitude_deg, frequency_hz}]}}
    from the sweep's records (each labelled with its sweep scenario's name)."""
    delay_of = {s.name: s.delay_ms for s in scenarios}
    out: dict[str, Any] = {"scenario": "paper", "mode": SWEEP_MODE, "delays_ms": [s.delay_ms for s in scenarios],
           "controllers": {}}
    for tr in trajectories:
        m = step_metrics(tr)
        out["controllers"].setdefault(tr.controller, []).append(
            {"delay_ms": delay_of[tr.scenario], "amplitude_deg": m["limit_cycle_amplitude_deg"],
             "frequency_hz": m["limit_cycle_frequency_hz"]})
    for cells in out["controllers"].values():
        cells.sort(key=lambda x: x["delay_ms"])
    return out


def sweep_markdown(sweep: dict) -> list[str]:
    delays = sweep["delays_ms"]
    lines = ["## Delay sweep: the fin's limit cycle against the sensor-to-fin delay", "",
             f"The paper's step, {MODE_TEXT[sweep['mode']]}; amplitude = half the peak-to-peak of δs over "
             "the last 10 s, frequency of its full swings (— : the fin is still).", "",
             "| controller | " + " | ".join(f"{d:g} ms (deg @ Hz)" for d in delays) + " |",
             "|---" * (len(delays) + 1) + "|"]
    for c, cells in sweep["controllers"].items():
        lines.append(f"| {c} | " + " | ".join(
            f"{x['amplitude_deg']:.2f}" + ("" if x["frequency_hz"] is None else f" @ {x['frequency_hz']:.2g}")
            for x in cells) + " |")
    return lines + [""]


def _robustness(by_case: dict) -> list[dict]:
    """Per perturbed scenario and mode: how much each of the four loses against the paper scenario."""
    rows = []
    for (scenario, mode), metrics in by_case.items():
        base = by_case.get(("paper", mode))
        if scenario == "paper" or base is None:
            continue
        entry = {"scenario": scenario, "mode": mode, "controllers": {}}
        for c in FOUR:
            if c in metrics and c in base:
                entry["controllers"][c] = {
                    "steady_state_error_m": metrics[c]["steady_state_error_m"],
                    "settling_time_s": metrics[c]["settling_time_s"],
                    "extra_steady_state_error_m":
                        metrics[c]["steady_state_error_m"] - base[c]["steady_state_error_m"],
                }
        if entry["controllers"]:
            entry["least_degraded"] = min(entry["controllers"],
                                          key=lambda c: entry["controllers"][c]["extra_steady_state_error_m"])
            rows.append(entry)
    return rows


def markdown(report: dict, header: str = "") -> str:
    lines = [f"# TAIPAN controller comparison{header}", "",
             "Computed by `taipan compare` from the trajectories; nothing here is written by hand.", ""]
    cases = []
    for r in report["runs"]:
        if (r["scenario"], r["mode"]) not in cases:
            cases.append((r["scenario"], r["mode"]))
    for scenario, mode in cases:
        base = base_name(scenario)
        about = SCENARIOS[base].description if base in SCENARIOS else "external records"
        if base != scenario:
            about += f", seed {scenario.split(SEP)[1]}"
        rows = [(_run_label(r), r["metrics"]) for r in report["runs"]
                if (r["scenario"], r["mode"]) == (scenario, mode)]
        lines += [f"## {scenario} scenario, {mode} mode", "", f"{about}; {MODE_TEXT.get(mode, mode)}.", "",
                  metrics_table(rows), ""]
    if report["claims"]:
        lines += ["## The paper's claims", "",
                  f"Margin: the signed relative difference of the compared numbers (> 0 for the claim); "
                  f"within ±{TIE_MARGIN:.0%} the claim is a tie. PD's claims are judged with its gains as "
                  "printed and swapped (the default; docs/controllers.md).", "",
                  "| claim | mode | PD gains | verdict | margin |", "|---|---|---|---|---|"]
        for c in report["claims"]:
            margin = "—" if c["margin"] is None else f"{c['margin']:+.2%}"
            lines.append(f"| {c['id']} | {c['mode']} | {c['pd_gains'] or '—'} | {c['verdict'].upper()} "
                         f"| {margin} |")
        lines.append("")
        for c in report["claims"]:
            gains = f", PD gains {c['pd_gains']}" if c["pd_gains"] else ""
            lines.append(f"- **{c['verdict'].upper()}** ({c['mode']}{gains}): {c['claim']}. {c['evidence']}.")
        lines.append("")
    if report["robustness"]:
        lines += ["## Robustness: steady-state error in each scenario", "",
                  "Least degraded: the smallest increase over the same controller's paper-scenario error.", "",
                  "| scenario | mode | " + " | ".join(FOUR) + " | least degraded |",
                  "|---" * (len(FOUR) + 3) + "|"]
        for row in report["robustness"]:
            cells = [cell(row["controllers"].get(c, {}).get("steady_state_error_m"), "{:.1e} m") for c in FOUR]
            lines.append(f"| {row['scenario']} | {row['mode']} | " + " | ".join(cells)
                         + f" | {row['least_degraded']} |")
        lines.append("")
    if report.get("delay_sweep"):
        lines += sweep_markdown(report["delay_sweep"])
    lines += seeds_markdown(report.get("over_seeds", []))
    lines += ["Absolute values: max δs and max θ are peaks of |δs| and |θ|; — means never reached, or not "
              "applicable (PD has no σ). Definitions: docs/controllers.md.", ""]
    return "\n".join(lines)


def _run_label(run: dict) -> str:
    return "pd (printed gains)" if run.get("pd_gains") == "printed" else run["controller"]


# --- outputs -----------------------------------------------------------------------------------------
def write_outputs(report: dict, trajectories: list[Trajectory], out_dir: Path,
                  with_figures: bool = True, quiet: bool = True) -> list[Path]:
    """The tables and figures; unless ``quiet``, a progress line over the figures (seconds each)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [out_dir / "compare.md", out_dir / "compare.json"]
    written[0].write_text(markdown(report), encoding="utf-8")
    written[1].write_text(json.dumps(report, indent=1, allow_nan=False), encoding="utf-8")
    if not with_figures:
        return written
    from taipan import figures   # matplotlib: here, so that `taipan --help` and --no-figures do not pay for it

    # The figures show the default controllers; the printed-order PD is in the tables and verdicts.
    trajectories = [tr for tr in trajectories if pd_gain_order(tr) != "printed"]
    # The paper's four and, off the paper, their variants; and any law of the user's.
    shown = FOUR + tuple(INTEGRAL_OF[c] for c in FOUR) + user_laws.user_names()
    jobs: list[tuple[Callable[..., Path], Path]] = []   # (draw, its file): counted first, for the progress line
    for scenario in dict.fromkeys(tr.scenario for tr in trajectories):
        runs = [tr for tr in trajectories if tr.scenario == scenario]
        modes = list(dict.fromkeys(tr.mode for tr in runs))
        fin_max = next((tr.meta.get("fin_max_deg") for tr in runs if tr.meta.get("fin_max_deg")), None)
        folder = out_dir if scenario == "paper" else out_dir / scenario
        if scenario == "paper":  # the paper's Figs. 3-6, one per controller
            for c in dict.fromkeys(tr.controller for tr in runs):
                jobs.append((lambda path, c=c, runs=runs, fin_max=fin_max: figures.controller_figure(
                    [tr for tr in runs if tr.controller == c], path, fin_max), folder / f"{c}.png"))
            jobs.append((lambda path, runs=runs, modes=modes: figures.chattering_figure(runs, path, modes),
                         folder / "chattering.png"))
        jobs.append((lambda path, runs=runs, modes=modes: figures.overlay_figure(
            [tr for tr in runs if tr.controller in shown], path, modes), folder / "overlay.png"))
    with Progress(len(jobs), "compare: figures", unit="figures", quiet=quiet) as progress:
        for draw, path in jobs:
            written.append(draw(path))
            progress.advance(detail=str(path))
    return written


def printed_pd_runs(vehicle, scenario, modes, rate_hz: float, via_sitl: bool = False,
                    progress=None) -> list[Trajectory]:
    """PD with its gains in the printed order, one run per mode, from the same runner as the rest."""
    if via_sitl:
        from taipan.comparison.via_sitl import run_config, run_via_config

        return [run_via_config(run_config(vehicle, scenario, "pd", m, rate_hz, params=dict(PRINTED_PD)),
                               progress) for m in modes]
    runs = []
    for m in modes:
        runs.append(run_one(make_plant(vehicle, scenario, m), scenario, "pd", m, rate_hz, params=PRINTED_PD))
        if progress is not None:
            progress.advance(detail=f"pd (printed gains)/{m}/{scenario.name}")
    return runs


def count_runs(scenarios) -> int:
    """How many runs a runner makes of these scenarios (each its own modes x controllers)."""
    return sum(len(s.modes) * len(s.controllers) for s in scenarios)


# --- command line ------------------------------------------------------------------------------------
