"""An example l2s-mj utility plugin (see docs/EXTENDING.md of l2s-mj)."""

from my_utility.utility import UnknownAheadUtility

__all__ = ["UnknownAheadUtility"]
