"""`python -m bench` command line: one sub-command module per job.

Each module in ``COMMAND_MODULES`` exposes ``register(subparsers)``, which adds its sub-commands
and sets ``func`` (taking the parsed args, returning an exit code) on each.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from bench.errors import UsageError
from metrics.raster_io import OutputError

COMMAND_MODULES = ("bench.cli_data", "bench.cli_run", "bench.cli_report", "bench.cli_check")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m bench",
                                     description="HLC-Bench: satellite DSM reconstruction benchmark")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # that command group is not part of this build
                continue
            raise
        module.register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:
        argv = ["run"]  # the embedded default job
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (UsageError, OutputError) as exc:  # OutputError: an output the user asked for
        print(f"error: {exc}", file=sys.stderr)
        return 2
