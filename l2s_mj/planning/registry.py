"""The registry of planners and ``make_planner(spec, score, ...)``.

``PLANNERS`` maps each built-in name to ``"module:Class"``; ``spec`` may also name a plugin, an
entry point of group ``l2s_mj.planners`` or a ``package.module:Class`` path (a subclass of
``GreedySelector``; see ``l2s_mj.plugin_classes``). Every planner takes the same arguments: the
utility's score function, the lazy settings, the plateau tie-break, the motion mode and a
``PlannerContext`` with what planners that look ahead need.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from l2s_mj.errors import L2SError
from l2s_mj.planning.greedy import GreedySelector
from l2s_mj.planning.motion import MOTION_MODES
from l2s_mj.plugin_classes import ClassRegistry, known_names, resolve_class

PLANNERS: dict[str, str] = {
    "greedy": "l2s_mj.planning.greedy:GreedySelector",
    "lookahead": "l2s_mj.planning.lookahead:LookaheadSelector",
}
ENTRY_POINT_GROUP = "l2s_mj.planners"
DEFAULT_LOOKAHEAD_DEPTH = 2
DEFAULT_LOOKAHEAD_BEAM = 3
DEFAULT_LOOKAHEAD_BUDGET = 2000  # utility evaluations per step in simulated branches
LOOKAHEAD_SETTINGS = ("lookahead_depth", "lookahead_beam", "lookahead_budget")


def settings_read(planner: str, motion: str) -> tuple[str, ...]:
    """The episode settings a planner and motion mode read (the motion class's ``settings_read``):
    greedy none, the lookahead and any plugin planner (its context carries them) the lookahead's."""
    return (() if planner == "greedy" else LOOKAHEAD_SETTINGS) + MOTION_MODES[motion].settings_read


def variant_settings() -> tuple[str, ...]:
    """Every setting some motion mode or planner reads: a results folder records them when variants run."""
    motion = dict.fromkeys(name for mode in MOTION_MODES.values() for name in mode.settings_read)
    return (*motion, *LOOKAHEAD_SETTINGS)


PLANNER_REGISTRY = ClassRegistry("planner", PLANNERS, ENTRY_POINT_GROUP, GreedySelector,
                                 "l2s_mj.planning.GreedySelector", "implement select")


@dataclass(frozen=True)
class PlannerContext:
    """What a planner may use beyond scores: the map, simulated measurements and the free-space test.

    ``map_source()`` -> the current ``VoxelMap``; ``simulate(pose)`` -> the rays a measurement at
    ``pose`` is expected to give; ``collides(positions)`` -> bool per position (the candidate
    set's test); ``depth``, ``beam``, ``budget``: the lookahead's settings.
    """

    map_source: Callable | None = None
    simulate: Callable | None = None
    collides: Callable | None = None
    depth: int = DEFAULT_LOOKAHEAD_DEPTH
    beam: int = DEFAULT_LOOKAHEAD_BEAM
    budget: int = DEFAULT_LOOKAHEAD_BUDGET


def planner_names() -> list[str]:
    return known_names(PLANNER_REGISTRY)


def planner_class(spec: str) -> type:
    """The class ``spec`` names; an unknown name -> L2SError listing the known ones."""
    return resolve_class(spec, PLANNER_REGISTRY).cls


def make_planner(spec: str, score, *, lazy: bool = True, rescore_batch: int = 1, tie_break=None,
                 score_floor=None, motion=None, context: PlannerContext | None = None) -> GreedySelector:
    """Build planner ``spec`` (a plugin's constructor errors become one L2SError line)."""
    cls = planner_class(spec)
    try:
        return cls(score, lazy=lazy, rescore_batch=rescore_batch, tie_break=tie_break, score_floor=score_floor,
                   motion=motion, context=context or PlannerContext())
    except L2SError:
        raise
    except Exception as error:  # a plugin's constructor may fail in any way; one line naming it
        raise L2SError(f"planner {spec!r}: cannot be built ({type(error).__name__}: {error})") from None
