"""The options `taipan run` and `taipan up` share: the pacing (lockstep or paced by the wall clock) and
the vehicle, world, rate, estimator, logs and faults of a run (taipan.launch.run_cmd)."""
from __future__ import annotations

import argparse

from taipan_link.cli_args import RATE_RANGE_HZ, int_in, number_in, rate_hz, writable_dir
from taipan_sitl.process import SPEEDUP_MAX, SPEEDUP_MIN
from taipan_sitl.files.vehicle import DEFAULT_VEHICLE
from taipan_sitl.sensing.faults import FaultError, parse_entry
from taipan_sitl.files.world import DEFAULT_WORLD, MAX_DELAY_MS


def fault_entry(text: str) -> str:
    """One --fault, checked as the SITL checks it (argparse prints the one-line reason)."""
    try:
        parse_entry(text)
    except FaultError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def pacing_options(parser, lockstep_default: bool) -> None:
    """--lockstep | --realtime | --speedup N; `args.speedup` is None for lockstep, else the factor."""
    pacing = parser.add_mutually_exclusive_group()
    default = "(the default) " if lockstep_default else ""
    pacing.add_argument("--lockstep", dest="speedup", action="store_const", const=None,
                        help=f"{default}each frame waits for the autopilot's answer: as fast as the machine "
                        "allows, deterministic" + ("" if lockstep_default else "; paused while disarmed"))
    pacing.add_argument("--speedup", type=number_in(SPEEDUP_MIN, SPEEDUP_MAX, "x"), metavar="N",
                        help=f"paced by the wall clock, N simulated seconds per wall second "
                        f"({SPEEDUP_MIN:g}..{SPEEDUP_MAX:g}" + ("" if lockstep_default else "; default 1") + ")")
    pacing.add_argument("--realtime", dest="speedup", action="store_const", const=1.0,
                        help="the same as --speedup 1")
    parser.set_defaults(speedup=None if lockstep_default else 1.0)


def compiled_option(parser) -> None:
    """taipan-sitl's --compiled, passed through (the same frames whichever is chosen)."""
    parser.add_argument("--compiled", choices=("auto", "on", "off"), default="auto",
                        help="the SITL steps the vehicle with numba's compiled step, the same bits: on, off, "
                        "or auto (the default: on for lockstep runs of 300 s at 50 Hz or more once compiled "
                        "once; docs/model.md §7)")


def common_options(parser) -> None:
    compiled_option(parser)
    parser.add_argument("--estimator", choices=("sensors", "truth"), default="sensors",
                        help="the autopilot's --estimator (default sensors; truth = the paper's observation, "
                        "and the only one with a geodetic position for a GCS map)")
    parser.add_argument("--rate", type=rate_hz, default=50.0,
                        help=f"control rate, Hz (default 50; {RATE_RANGE_HZ[0]:g} to {RATE_RANGE_HZ[1]:g})")
    parser.add_argument("--vehicle", default=None,
                        help=f"vehicle file name or path (default: {DEFAULT_VEHICLE}, the paper-calibrated one)")
    parser.add_argument("--log-dir", type=writable_dir, default="logs", help="where the MCAP logs go (default logs/)")
    parser.add_argument("--world", default=DEFAULT_WORLD,
                        help="the simulator's world: ideal (the paper's), realistic or a .toml path "
                        "(default %(default)s; docs/mavlink.md \"Worlds\")")
    parser.add_argument("--seed", type=int_in(0, 2**63 - 1), default=0, help="the simulator's random seed (default 0)")
    parser.add_argument("--delay-ms", type=number_in(0.0, MAX_DELAY_MS, "ms"), default=None, metavar="MS",
                        help="sensor-to-actuator delay, whole frames (default: the world's)")
    parser.add_argument("--fault", type=fault_entry, action="append", default=[],
                        metavar="NAME[=VALUE]@T[+DURATION]",
                        help="the SITL's --fault: SIM_NAME = VALUE from T s (for DURATION s), repeatable "
                        "(docs/faults.md), e.g. baro_freeze@50")
