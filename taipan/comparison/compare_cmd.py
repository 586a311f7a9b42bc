"""`taipan compare`: its command line (the comparison itself is taipan.comparison.compare)."""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from taipan.launch.laws import law_name
from taipan.launch.run_options import compiled_option
from taipan.comparison.inprocess import DEFAULT_RATE_HZ, run_in_process
from autopilot.parameters.param_file import read_parm
from autopilot.parameters.params import make_param_table
from taipan.comparison.compare_plants import DEFAULT_PLANTS, PLANTS, across_plants, parse_plants, summary_lines
from taipan.comparison.compare_plants import markdown as plants_markdown
from taipan.progress import Progress
from taipan.comparison.scenarios import SCENARIOS, get_scenario
from taipan.comparison.seeds import over_seeds, seeded
from taipan_link.cli_args import RATE_RANGE_HZ, int_in, number_in, rate_hz, writable_dir
from taipan_sitl.files.vehicle import VehicleError, load_vehicle
from taipan_sitl.files.world import environment_mapping
from taipan.comparison import compare
from taipan.comparison.compare import (DEFAULT_OUT, build_report, count_runs, delay_sweep, printed_pd_runs,
                                       sweep_scenarios, write_outputs)


def register(subparsers) -> None:
    p = subparsers.add_parser("compare", help="reproduce the paper's controller comparison (in process)",
                              description=compare.__doc__.split("\n\n")[0])
    p.add_argument("--vehicle", default=None,
                   help="one vehicle (name or TOML path) instead of the plants, with its own gains: the paper's "
                   "printed ones on taipan2003, its design elsewhere (taipan design --vehicle V)")
    p.add_argument("--plants", default=DEFAULT_PLANTS,
                   help="the plants whose verdicts are set side by side: paper (taipan2003, the paper's gains), "
                   "physical (taipan-physical, its designed gains) or vehicle names (default %(default)s; the "
                   "delay sweep runs on the first)")
    p.add_argument("--param-file", metavar="FILE", default=None,
                   help="fly these gains (a .parm file, taipan design --parm) instead of the vehicle's; one plant")
    p.add_argument("--out", type=lambda text: Path(writable_dir(text)), default=DEFAULT_OUT,
                   help="output folder (default %(default)s)")
    p.add_argument("--json", action="store_true", help="print the JSON report on stdout")
    p.add_argument("--scenario", default="paper", choices=[*SCENARIOS, "all"],
                   help="scenario to run, or all (default %(default)s)")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    p.add_argument("--no-delay-sweep", action="store_true",
                   help="skip the delay sweep (the paper's step at 0, 20, 60 ms sensor-to-fin delay)")
    # 11 s at least: the metrics need more than their 10 s tail.
    p.add_argument("--duration", type=number_in(11.0, 3600.0, "s"), default=None,
                   help="simulated seconds per run (default: the scenario's, 60 s as in the paper)")
    p.add_argument("--via-sitl", action="store_true",
                   help="run every case through the real taipan-sitl and taipan-autopilot processes "
                   "(lockstep, MAVLink over UDP) instead of in process; same table and figures")
    compiled_option(p)   # --via-sitl: the SITL's --compiled
    p.add_argument("--rate", type=rate_hz, default=DEFAULT_RATE_HZ,
                   help=f"control rate in Hz (default %(default)g; {RATE_RANGE_HZ[0]:g} to {RATE_RANGE_HZ[1]:g})")
    p.add_argument("--seed", type=int_in(0, 2**63 - 1), default=None,
                   help="the stochastic scenarios' seed (sensors, noise, moving water; default: each one's own)")
    p.add_argument("--seeds", type=int_in(1, 1000), default=None, metavar="N",
                   help="run each stochastic scenario on N seeds (from --seed, default 0) and add the "
                   "median and worst over them to the report")
    p.add_argument("--jobs", type=int_in(1, 1024), default=1,
                   help="worker processes for the runs (default 1; results do not depend on it)")
    p.add_argument("--controller", action="append", default=[], metavar="LAW",
                   help="also run your own law on every scenario (module:Class or path/to/file.py:Class or a "
                   "taipan.controllers entry point; repeatable; docs/controllers.md \"Your own controller\")")
    p.add_argument("--quiet", action="store_true",
                   help="no progress on stderr (runs done / total, rate, time left: one line updated in "
                   "place on a terminal, a line per 10 %% or 5 s otherwise)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    try:
        plants = parse_plants(args.plants) if args.vehicle is None else [(args.vehicle, args.vehicle)]
        if args.param_file is not None and len(plants) > 1:
            raise ValueError("--param-file gives one vehicle's gains: use it with --vehicle V or --plants V")
        vehicles = [load_vehicle(v) for _, v in plants]
        gains = None if args.param_file is None else read_parm(args.param_file)
        if gains is not None:   # the ranges and rules as the autopilot's table judges them, before any run
            try:
                make_param_table().set_many(gains)
            except ValueError as exc:
                raise ValueError(f"--param-file {args.param_file}: {exc}") from None
    except (VehicleError, ValueError) as exc:   # ParmError is a ValueError naming the file and line
        print(f"taipan compare: {exc}", file=sys.stderr)
        return 2
    names = list(SCENARIOS) if args.scenario == "all" else [args.scenario]
    scenarios = [get_scenario(n) for n in names]
    if args.duration is not None:
        scenarios = [dataclasses.replace(s, duration_s=args.duration) for s in scenarios]
    try:
        own = tuple(dict.fromkeys(law_name(c) for c in args.controller))
    except ValueError as exc:
        print(f"taipan compare: --controller: {exc}", file=sys.stderr)
        return 2
    scenarios = [dataclasses.replace(s, controllers=s.controllers + tuple(c for c in own if c not in s.controllers))
                 for s in scenarios]
    scenarios = seeded(scenarios, args.seed, args.seeds)
    if args.via_sitl:  # the same records from the real processes, lockstep (taipan.comparison.via_sitl)
        from taipan.comparison.via_sitl import run_config, run_via_sitl

        def runner(vehicle, cases, progress):
            return run_via_sitl(vehicle, cases, rate_hz=args.rate, jobs=args.jobs, progress=progress,
                                param_file=args.param_file, compiled=args.compiled)
        try:   # a scenario the processes cannot play is refused before anything starts or is shown
            for s in scenarios:
                run_config(vehicles[0], s, s.controllers[0], s.modes[0], args.rate)
        except RuntimeError as exc:
            print(f"taipan compare: {exc}", file=sys.stderr)
            return 1
    else:
        def runner(vehicle, cases, progress):
            return run_in_process(vehicle, cases, rate_hz=args.rate, jobs=args.jobs, progress=progress, gains=gains)
    paper = next((s for s in scenarios if s.name == "paper"), None)
    sweep = None
    if not args.no_delay_sweep:
        base = SCENARIOS["paper"]
        if args.duration is not None:
            base = dataclasses.replace(base, duration_s=args.duration)
        sweep = sweep_scenarios(base)
    # The printed-order PD only where the paper's gains fly; the delay sweep on the first plant only.
    printed = [gains is None and v.name == PLANTS["paper"] for v in vehicles]
    total = (len(plants) * count_runs(scenarios) + (len(paper.modes) * sum(printed) if paper else 0)
             + (count_runs(sweep) if sweep else 0))
    progress = Progress(total, "compare" + (" via SITL" if args.via_sitl else ""), unit="runs",
                        quiet=args.quiet)
    reports, records = [], []
    try:
        with progress:
            for i, vehicle in enumerate(vehicles):
                # Each scenario's own controllers and modes (the paper's five on `paper`, with the integral
                # variants elsewhere).
                trajectories = runner(vehicle, scenarios, progress)
                if paper is not None and printed[i]:  # the paper's claims, judged for PD's printed order too
                    trajectories += printed_pd_runs(vehicle, paper, paper.modes, args.rate, args.via_sitl, progress)
                report = build_report(trajectories)
                report["vehicle"] = {"name": vehicle.name, "sha256": vehicle.sha256}
                # The environment as the logs record it (the moving water's keys only when on: JSON has no
                # inf).
                report["scenarios"] = {s.name: {**dataclasses.asdict(s), "environment":
                                                environment_mapping(s.environment)} for s in scenarios}
                if args.seeds is not None:
                    report["over_seeds"] = over_seeds(trajectories)
                if sweep is not None and i == 0:
                    report["delay_sweep"] = delay_sweep(runner(vehicle, sweep, progress), sweep)
                reports.append(report)
                records.append(trajectories)
    except RuntimeError as exc:  # taipan.launch.processes.LaunchError: a process failed, or an in-process-only scenario
        print(f"taipan compare: {exc}", file=sys.stderr)
        return 1
    report, labels = reports[0], [label for label, _ in plants]
    written = []
    for i in range(1, len(plants)):   # each further plant's own report in a folder of its own
        written += write_outputs(reports[i], records[i], args.out / labels[i], with_figures=not args.no_figures,
                                 quiet=args.quiet)
    if len(plants) > 1:
        report["plants"] = {label: {"vehicle": r["vehicle"], "claims": r["claims"]}
                            for label, r in zip(labels, reports)}
        report["across_plants"] = across_plants({label: r["claims"] for label, r in zip(labels, reports)})
    written = write_outputs(report, records[0], args.out, with_figures=not args.no_figures,
                                 quiet=args.quiet) + written
    if len(plants) > 1:   # the table across plants closes the main report
        written[0].write_text(written[0].read_text(encoding="utf-8") + "\n".join(
            plants_markdown(report["across_plants"], plants)), encoding="utf-8")
    if args.json:
        print(json.dumps(report, indent=1, allow_nan=False))
    else:
        for c in report["claims"]:
            verdict = {"fails": "FAILS", "not evaluated": "n/a"}.get(c["verdict"], c["verdict"])
            gains_text = f"PD {c['pd_gains']}" if c["pd_gains"] else ""
            print(f"[{verdict:5s}] {c['mode']:9s} {gains_text:10s} {c['claim']}: {c['evidence']}")
        if len(plants) > 1:
            print(f"across plants ({', '.join(f'{label} = {v}' for label, v in plants)}):")
            print("\n".join(summary_lines(report["across_plants"], labels)))
        print(f"wrote {len(written)} files to {args.out} in {time.perf_counter() - started:.1f} s")
    return 0
