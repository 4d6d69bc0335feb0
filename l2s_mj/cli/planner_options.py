"""The planner options every episode-running command takes (defaults read from ``EpisodeConfig``)."""

from __future__ import annotations

from l2s_mj.cli.defaults import episode_defaults
from l2s_mj.episode.config import PLANNER_SETTINGS


def _defaults() -> dict:
    return {name: value for name, value in episode_defaults().items() if name in PLANNER_SETTINGS}


def add_planner_arguments(parser) -> None:
    """--planner, --motion, --travel-lambda, --lookahead-depth/-beam/-budget."""
    defaults = _defaults()
    parser.add_argument("--planner", default=defaults["planner"],
                        help=f"planner: greedy, lookahead or a plugin 'package.module:Class' (default {defaults['planner']})")
    parser.add_argument("--motion", default=defaults["motion"],
                        help=f"motion mode: teleport, local or cost_aware (default {defaults['motion']})")
    parser.add_argument("--travel-lambda", type=float, default=defaults["travel_lambda"],
                        help=f"cost_aware discount per metre of travel (default {defaults['travel_lambda']})")
    parser.add_argument("--lookahead-depth", type=int, default=defaults["lookahead_depth"],
                        help=f"lookahead: steps looked ahead (default {defaults['lookahead_depth']})")
    parser.add_argument("--lookahead-beam", type=int, default=defaults["lookahead_beam"],
                        help=f"lookahead: candidates followed per level (default {defaults['lookahead_beam']})")
    parser.add_argument("--lookahead-budget", type=int, default=defaults["lookahead_budget"],
                        help=f"lookahead: utility evaluations per step in simulated branches "
                             f"(default {defaults['lookahead_budget']})")


def planner_options(args) -> dict:
    """The EpisodeConfig keyword arguments of the parsed planner options."""
    return {name: getattr(args, name) for name in _defaults()}


def changed_planner_options(args) -> dict:
    """The parsed planner options that differ from ``EpisodeConfig``'s defaults."""
    defaults = _defaults()
    return {name: value for name, value in planner_options(args).items() if value != defaults[name]}
