"""`swiftdiff-study`: one registry of commands, each a module with `register(subparsers)` that sets
an action returning an exit code. `main()` turns the project's errors into one line and exit 2."""

import argparse
import sys
from collections.abc import Sequence
from typing import NoReturn

from swiftdiff import __version__
from swiftdiff.cli import data, distill, evaluate, plot, predict, study, teacher
from swiftdiff.cli.common import check_paths
from swiftdiff.errors import SwiftDiffError
from swiftdiff.progress import close_bars

COMMANDS = (data, teacher, evaluate, distill, predict, study, plot)
PROG = "swiftdiff-study"


class OneLineParser(argparse.ArgumentParser):
    """argparse's parser (its subcommands' too) whose usage errors are one line like every other
    error here: what is wrong and where the command's help is, exit 2."""

    def error(self, message: str) -> NoReturn:
        raise SwiftDiffError(f"{message} (see {self.prog} --help)")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog=PROG,
        description="Bayesian-optimised one-step diffusion for human motion prediction: data, teachers, studies.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    subparsers = parser.add_subparsers(title="commands", metavar="COMMAND")
    for command in COMMANDS:
        command.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if not hasattr(args, "action"):
            parser.print_help()
            return 0
        check_paths(args)
        return args.action(args)
    except SwiftDiffError as error:
        close_bars()  # the error on its own line, not glued to an unfinished bar
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
