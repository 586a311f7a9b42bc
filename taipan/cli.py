"""`taipan`: one command with subcommands.

Each subcommand lives in its own module, which exposes ``register(subparsers)``: it adds its parser(s)
and sets ``func`` (``func(args) -> int`` exit code). Keeping the registry to a list of module names
means a new subcommand is one line here and nothing else.
"""
from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMAND_MODULES = [
    "taipan.design_cmd",   # taipan design
    "taipan.compare",      # taipan compare
    "taipan.logtools",     # taipan log info|plot|export|recover
    "taipan.launcher",     # taipan run, taipan up
    "taipan.replay",       # taipan replay
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="taipan",
        description="TAIPAN SITL: simulate LIRMM's TAIPAN AUV and compare PD, SMC, Twisting and "
        "Super-Twisting depth controllers.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
