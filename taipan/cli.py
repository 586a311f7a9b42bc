"""`taipan`: one command with subcommands.

Each subcommand lives in its own module, which exposes ``register(subparsers)``: it adds its parser(s)
and sets ``func`` (``func(args) -> int`` exit code). Keeping the registry to a table of names
means a new subcommand is one line here and nothing else.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from taipan_link.cli_args import OneLineParser

# Subcommand name -> the module that registers it (a module may register several).
SUBCOMMANDS = {
    "design": "taipan.design.design_cmd",
    "validate": "taipan.design.validate_cmd",
    "compare": "taipan.comparison.compare_cmd",
    "campaign": "taipan.campaigns.campaign",
    "run": "taipan.launch.run_cmd",
    "up": "taipan.launch.run_cmd",
    "replay": "taipan.replay.replay_cmd",
    "log": "taipan.logs.logtools",   # taipan log info|plot|export|recover
}


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; given the arguments, only the chosen subcommand's module is imported, so `taipan run`
    does not pay for scipy.signal or matplotlib (seconds on a loaded machine). Without a known
    subcommand (help, a typo) every module registers, so help lists them all."""
    parser = OneLineParser(   # every usage error one line naming the flag, exit 2 (taipan_link.cli_args)
        prog="taipan",
        description="TAIPAN SITL: simulate LIRMM's TAIPAN AUV and compare PD, SMC, Twisting and "
        "Super-Twisting depth controllers.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    chosen = argv[0] if argv else None
    modules = [SUBCOMMANDS[chosen]] if chosen in SUBCOMMANDS else list(dict.fromkeys(SUBCOMMANDS.values()))
    for name in modules:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser(argv).parse_args(argv)
    except SystemExit as exc:   # a usage error (its one line is out) or --help: the code, as a return
        return int(exc.code or 0)
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()   # here, inside the try: a reader that left shows now, not at exit
        return code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of our output went away (`taipan log info FILE | head`): not an error of ours, and
        # no traceback. stdout is pointed at devnull so that the interpreter's final flush stays quiet.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141   # 128 + SIGPIPE, what a shell reports for a command killed by it


if __name__ == "__main__":
    sys.exit(main())
