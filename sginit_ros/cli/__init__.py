"""`sginit`: the batch tools. Each command group parses its flags in its own module and calls
into the library; errors in the user's input end as one line and exit code 2."""
from __future__ import annotations

import argparse
import sys

from sginit_ros import __version__
from sginit_ros.config import ConfigError
from sginit_ros.data.frame import DataError
from sginit_ros.openmp import limit_spinning

ENGINE_COMMANDS = ("run", "demo", "bench")  # where torch's OpenMP spin count matters


def build_parser() -> argparse.ArgumentParser:
    from sginit_ros.cli import data, priors, run

    parser = argparse.ArgumentParser(
        prog="sginit", description="SG-Init monocular visual odometry: batch tools (data, conversion, VO runs, "
                                   "evaluation, demo, priors training).")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    data.add_commands(sub)
    run.add_commands(sub)
    priors.add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command in ENGINE_COMMANDS:
        limit_spinning()
    try:
        return args.func(args)
    except (DataError, ConfigError, ValueError, FileNotFoundError) as exc:
        print(f"sginit {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"sginit {args.command}: interrupted", file=sys.stderr)
        return 130
