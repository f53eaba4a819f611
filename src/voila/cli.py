"""The ``voila`` command: one subcommand per module in ``voila.commands``."""

from __future__ import annotations

import argparse
import sys

from voila.commands import COMMANDS


class UserError(Exception):
    """An error caused by the command's input; printed without a traceback."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="voila", description="VOiLA: online POMDP planning with learned diffusion models."
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for register in COMMANDS:
        register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (KeyError, ValueError, TypeError, FileNotFoundError, UserError) as error:
        message = error.args[0] if isinstance(error, KeyError) and error.args else str(error)
        print(f"voila {args.command}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
