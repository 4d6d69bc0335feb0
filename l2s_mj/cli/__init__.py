"""The ``l2s`` command line: one module per room registers its subcommands.

Each module in ``COMMAND_MODULES`` defines ``register(subparsers)``, adding its parsers with
``set_defaults(func=...)``; ``func(args)`` returns an exit code (torch loads only in the commands
that run a network). Bad input raises ``L2SError``: one line on stderr, exit code 2; so does a
full, read-only or forbidden file system; a malformed command line gets one line too. SIGTERM
unwinds like Ctrl-C, so
that temporary files are removed on the way out.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys

from l2s_mj.errors import L2SError
from l2s_mj.io import disk_error_line

COMMAND_MODULES = (
    "l2s_mj.cli.scenes",
    "l2s_mj.cli.sensor",
    "l2s_mj.cli.starts",
    "l2s_mj.cli.explore",
    "l2s_mj.cli.compare",
    "l2s_mj.cli.learning",
    "l2s_mj.cli.bench",
)


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr (exit code 2), like L2SError's."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the process is, so that cleanup code runs as for Ctrl-C."""


def _raise_terminated(signum, frame):
    raise Terminated()


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="l2s", description=__import__("l2s_mj").__doc__)
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    try:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:
        previous = None
    try:
        return int(args.func(args) or 0)
    except L2SError as error:
        print(f"l2s {args.command}: error: {' '.join(str(error).split())}", file=sys.stderr)
        return 2
    except OSError as error:
        line = disk_error_line(error)
        if line is None:
            raise
        print(f"l2s {args.command}: error: {line}", file=sys.stderr)
        return 2
    except Terminated:
        print(f"l2s {args.command}: terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print(f"l2s {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
