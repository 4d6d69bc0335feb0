"""The ``l2s`` command line: one module per room registers its subcommands.

Each module in ``COMMAND_MODULES`` defines ``register(subparsers)``, adding its parsers with
``set_defaults(func=...)``; ``func(args)`` returns an exit code. Heavy imports stay inside the
command functions so that ``l2s --help`` is fast. Bad input raises ``L2SError``: one line on
stderr, exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from l2s_mj.errors import L2SError

COMMAND_MODULES = (
    "l2s_mj.cli.scenes",
    "l2s_mj.cli.sensor",
    "l2s_mj.cli.explore",
    "l2s_mj.cli.compare",
    "l2s_mj.cli.learning",
    "l2s_mj.cli.bench",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="l2s", description=__import__("l2s_mj").__doc__)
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
        return int(args.func(args) or 0)
    except L2SError as error:
        print(f"l2s {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"l2s {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
