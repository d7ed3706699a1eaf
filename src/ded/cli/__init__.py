"""The `ded` command line (DESIGN, "The command line"): one module per command group.

Each group adds its subcommands to the parser and imports what a command needs only when that
command runs (always downward: ``cli`` is the top layer), so `ded --help` is quick and `ded evaluate`
never loads the training layer.
"""

from __future__ import annotations

import argparse
import os
import sys

from ded.cli import bench, data, demo, inference, plot, train
from ded.errors import DedError
from ded.version import __version__

GROUPS = (data, inference, plot, train, bench, demo)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="ded", description="Multi-agent highway trajectory prediction (Denoised Endpoint Distribution)."
    )
    parser.add_argument("--version", action="version", version=f"ded {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for group in GROUPS:
        group.add_parsers(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `ded` console script; user errors exit with status 2 and no traceback."""
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except DedError as error:
        print(f"ded {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ded {args.command}: interrupted", file=sys.stderr)
        return 130
    except OSError as error:
        if isinstance(error, BrokenPipeError):  # `ded ... | head`: the reader left; not an error of ours
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 0
        where = f"{error.filename}: " if error.filename else ""
        print(f"ded {args.command}: error: {where}{error.strerror or error}", file=sys.stderr)
        return 2
