"""`taipan campaign FILE.toml`: a Monte Carlo campaign, thousands of uncertain runs per controller.

The runs go in chunks (taipan.campaigns.campaign_sim.run_chunk: every controller on a block of members,
batched) over local worker processes (`--workers`, default the core count) or, with `--scheduler
tcp://HOST:PORT`, over a Dask cluster (dask.distributed, imported only then). Every member's draw depends on
(seed, index) alone and the report is assembled in index order, so the JSON is the same whatever the chunking,
the workers or the cluster. `--only INDEX` re-runs one member alone on the scalar path; `--via-sitl` runs it
through taipan-sitl and taipan-autopilot with recording. File format and examples: docs/campaigns.md.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

from taipan.progress import Progress
from taipan_link.cli_args import int_in, writable_dir

CHUNK_MAX = 1000  # members per chunk: its records are 9 series x steps x members floats (216 MB at 60 s, 50 Hz)


def chunks(runs: int, workers: int, size: int | None = None) -> list[range]:
    """Blocks of member indices: a few per worker (to balance), at most CHUNK_MAX members each."""
    size = size or max(1, min(CHUNK_MAX, math.ceil(runs / (4 * max(1, workers)))))
    return [range(a, min(runs, a + size)) for a in range(0, runs, size)]


def execute(campaign, workers: int, scheduler: str | None = None, chunk_size: int | None = None,
            progress: Progress | None = None,
            depth: dict | None = None) -> tuple[dict[str, list[dict]], dict[str, list[float]]]:
    """({controller: [metrics of member 0, 1, ...]}, {input: [its value in member 0, 1, ...]}): every
    chunk, in index order whatever ran it. ``depth``, when given, gets {controller: [each member's depth
    at campaign_report.ENVELOPE_HZ]} (the trajectory envelope)."""
    from taipan.campaigns.campaign_sim import run_chunk

    blocks = chunks(campaign.runs, workers, chunk_size)
    per_run = len(campaign.controllers)
    results: list = [None] * len(blocks)
    done = 0

    def collect(position, value):
        nonlocal done
        results[position] = value
        done += len(blocks[position]) * per_run
        if progress is not None:
            progress.update(done)

    if scheduler is not None:   # a Dask cluster: the same chunk function, submitted to its scheduler
        from dask.distributed import Client, as_completed as cluster_completed

        with Client(scheduler) as client:
            futures = {client.submit(run_chunk, campaign, list(b), pure=False): i for i, b in enumerate(blocks)}
            for future in cluster_completed(futures):
                collect(futures[future], future.result())
    elif workers <= 1 or len(blocks) == 1:
        for i, b in enumerate(blocks):
            collect(i, run_chunk(campaign, b))
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=min(workers, len(blocks))) as pool:
            futures = {pool.submit(run_chunk, campaign, b): i for i, b in enumerate(blocks)}
            for future in as_completed(futures):
                collect(futures[future], future.result())
    metrics = {c: [m for r in results for m in r["metrics"][c]] for c in campaign.controllers}
    draws = {i.name: [d[i.name] for r in results for d in r["draws"]] for i in campaign.inputs}
    if depth is not None:
        depth.update({c: [row for r in results for row in r["depth"][c]] for c in campaign.controllers})
    return metrics, draws


# --- command line ------------------------------------------------------------------------------------
def register(subparsers) -> None:
    p = subparsers.add_parser("campaign", help="Monte Carlo campaign: many uncertain runs per controller",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("file", help="campaign TOML (a name in campaigns/ or a path)")
    p.add_argument("--runs", type=int_in(1, 10**9), default=None, help="members per controller (default: the file's)")
    p.add_argument("--seed", type=int_in(0, 2**63 - 1), default=None, help="seed of the draws (default: the file's)")
    p.add_argument("--workers", type=int_in(1, 1024), default=os.cpu_count() or 1,
                   help="local worker processes (default: the core count, %(default)s)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a dask.distributed scheduler, e.g. tcp://HOST:8786: run the chunks on its cluster")
    p.add_argument("--chunk", type=int_in(1, 10**9), default=None, help=f"members per chunk (default: a few "
                   f"per worker, at most {CHUNK_MAX}); the results do not depend on it")
    p.add_argument("--out", type=_folder, default=None, help="write campaign.json and the figures (PNG) there")
    p.add_argument("--json", action="store_true", help="print the JSON report on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress line on stderr")
    p.add_argument("--only", type=int_in(0, 10**9), default=None, metavar="INDEX",
                   help="re-run member INDEX alone, in process on the scalar path, and print its metrics")
    p.add_argument("--controller", default=None, help="with --only: this controller only (default: all)")
    p.add_argument("--via-sitl", action="store_true",
                   help="with --only: through taipan-sitl and taipan-autopilot, recorded (logs, the draw's "
                   "vehicle and world files in --log-dir)")
    p.add_argument("--log-dir", type=_folder, default=Path("logs"), help="with --via-sitl (default %(default)s)")
    p.add_argument("--vehicle", default=None,
                   help="run the campaign on this vehicle (name or .toml) instead of its file's; the "
                   "uncertainties spread around its values")
    p.add_argument("--param-file", metavar="FILE", default=None,
                   help="the laws' gains from this .parm file (taipan design --parm) instead of the vehicle's: "
                   "the paper's printed gains on taipan2003, its own design elsewhere; the file's overrides win")
    p.set_defaults(func=main)


def _folder(text: str) -> Path:
    """A folder to write into (refused in one line before anything runs: taipan_link.cli_args)."""
    return Path(writable_dir(text))


def main(args: argparse.Namespace) -> int:
    from autopilot.parameters.param_file import read_parm
    from autopilot.parameters.params import make_param_table
    from taipan.campaigns.campaign_file import load_campaign, with_gains
    from taipan.design.gains import designed_params

    try:
        campaign = load_campaign(args.file, vehicle=args.vehicle)
        gains = designed_params(campaign.vehicle) if args.param_file is None else read_parm(args.param_file)
        try:   # ranges and rules as the autopilot judges them
            make_param_table().set_many(gains)
        except ValueError as exc:
            raise ValueError(f"--param-file {args.param_file}: {exc}") from None
        campaign = with_gains(campaign, gains)
    except ValueError as exc:   # CampaignError, ParmError: the file and what is wrong in it
        print(f"taipan campaign: {exc}", file=sys.stderr)
        return 2
    campaign = dataclasses.replace(campaign, runs=args.runs or campaign.runs,
                                   seed=campaign.seed if args.seed is None else args.seed)
    if args.via_sitl and args.only is None:
        print("taipan campaign: --via-sitl needs --only INDEX", file=sys.stderr)
        return 2
    if args.controller is not None and args.controller not in campaign.controllers:
        print(f"taipan campaign: --controller {args.controller}: not in the campaign "
              f"({', '.join(campaign.controllers)})", file=sys.stderr)
        return 2
    if args.only is not None:
        return only(campaign, args)
    started = time.perf_counter()
    from taipan.campaigns.campaign_report import build_report, envelope, envelope_figure, figures, text_summary

    with Progress(campaign.runs * len(campaign.controllers), "campaign", unit="runs", quiet=args.quiet) as progress:
        depth: dict = {}
        results, draws = execute(campaign, args.workers, args.scheduler, args.chunk, progress, depth)
    report = build_report(campaign, results, draws)
    report["envelope"] = envelope(depth, campaign.rate_hz)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "campaign.json").write_text(json.dumps(report, indent=1, allow_nan=False), encoding="utf-8")
        figures(report, args.out)
        envelope_figure(report, campaign.setpoints, args.out)
    if args.json:
        print(json.dumps(report, indent=1, allow_nan=False))
    else:
        print(text_summary(report))
    print(f"taipan campaign: {campaign.runs} runs x {len(campaign.controllers)} controllers in "
          f"{time.perf_counter() - started:.1f} s" + (f"; wrote {args.out}" if args.out else ""), file=sys.stderr)
    return 0


def _cell(v) -> str:
    return "—" if v is None else ("yes" if v else "no") if isinstance(v, bool) else format(v, ".4g")


def only(campaign, args) -> int:
    """One member alone: the scalar path's metrics (and, with --via-sitl, the processes')."""
    from taipan.campaigns.campaign_draw import draw
    from taipan.campaigns.campaign_sim import SERIES, member_metrics, run_member

    if args.only >= campaign.runs:
        print(f"taipan campaign: --only {args.only}: the campaign has runs 0..{campaign.runs - 1}", file=sys.stderr)
        return 2
    d = draw(campaign, args.only)
    out = {"index": args.only, "draw": d.values, "controllers": {}}
    z_ref = campaign.setpoint_series()
    for controller in [args.controller] if args.controller else list(campaign.controllers):
        tr = run_member(campaign, args.only, controller)
        entry = {"metrics": member_metrics(campaign, controller, {k: getattr(tr, k) for k in SERIES}, z_ref)}
        if args.via_sitl:
            from taipan.campaigns.campaign_member import dropped, run_member_via_sitl
            from taipan.launch.processes import LaunchError

            try:
                left_out = dropped(campaign, d)
                if left_out:
                    print(f"taipan campaign: through the processes without {'; '.join(left_out)}", file=sys.stderr)
                via, files = run_member_via_sitl(campaign, d, controller, args.log_dir)
            except (ValueError, LaunchError) as exc:
                print(f"taipan campaign: {exc}", file=sys.stderr)
                return 1
            entry["via_sitl"] = {"metrics": member_metrics(campaign, controller, {k: getattr(via, k) for k in SERIES},
                                                           via.z_ref),
                                 "left_out": left_out, **files}
        out["controllers"][controller] = entry
    if args.json:
        print(json.dumps(out, indent=1, allow_nan=False))
    else:
        print(f"member {args.only}: " + ", ".join(f"{k} {v:+.4g}" for k, v in d.values.items()))
        for controller, entry in out["controllers"].items():
            for source in ("metrics", "via_sitl"):
                m = entry["metrics"] if source == "metrics" else entry.get("via_sitl", {}).get("metrics")
                if m is None:
                    continue
                label = controller + (" (via SITL)" if source == "via_sitl" else "")
                print(f"{label:28s} " + "  ".join(f"{k} {_cell(v)}" for k, v in m.items() if k != "diverged"))
            if "via_sitl" in entry:
                via = entry["via_sitl"]
                print(f"  logs: {', '.join(via['logs'].values())}; "
                      f"vehicle {via['vehicle']}, world {via['world']}")
    return 0
