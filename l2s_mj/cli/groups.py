"""A command with subcommands (``l2s scenes build``, ``l2s sensor check``, ``l2s starts make``)."""


def command_group(subparsers, name: str, help: str):
    """Add command ``name`` whose subcommand is required; returns the subcommands' subparsers."""
    parser = subparsers.add_parser(name, help=help)
    return parser.add_subparsers(dest=f"{name}_command", metavar="SUBCOMMAND", required=True)
