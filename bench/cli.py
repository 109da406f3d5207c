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


def _verbosity_flags(p: argparse.ArgumentParser, default) -> None:
    p.add_argument("-q", "--quiet", action="count", default=default,
                   help="only warnings and errors on stderr")
    p.add_argument("-v", "--verbose", action="count", default=default,
                   help="more detail on stderr (repeatable)")


def _all_parsers(parser: argparse.ArgumentParser):
    """``parser`` and every sub-command parser below it."""
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _all_parsers(sub)


def build_parser() -> argparse.ArgumentParser:
    from bench.version import package_version

    parser = argparse.ArgumentParser(prog="python -m bench",
                                     description="HLC-Bench: satellite DSM reconstruction benchmark")
    parser.add_argument("--version", action="version",
                        version=f"hlc-bench {package_version() or '(not installed)'}")
    _verbosity_flags(parser, 0)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # that command group is not part of this build
                continue
            raise
        module.register(sub)
    for p in list(_all_parsers(parser))[1:]:  # -q / -v after the sub-command too
        _verbosity_flags(p, argparse.SUPPRESS)
    return parser


def main(argv=None) -> int:
    from bench import logs
    from metrics.cli import closed_stdout

    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:
        parser.print_help()
        return 2
    args = parser.parse_args(argv)
    logs.setup(args.verbose - args.quiet)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (UsageError, OutputError) as exc:  # OutputError: an output the user asked for
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `... | head`
        return closed_stdout()
