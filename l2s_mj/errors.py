"""The one error type that user-facing code raises for bad input."""


class L2SError(Exception):
    """Bad input or an unmet precondition; the CLI prints its message on one line and exits with 2."""
