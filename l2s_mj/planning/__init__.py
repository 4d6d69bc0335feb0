"""Next-best-view planning: exact pose keys, the 9-neighbour candidate set, lazy greedy selection,
motion modes with free-space travel paths, a lookahead planner and the planner registry."""

from l2s_mj.planning.candidates import CandidateSet
from l2s_mj.planning.greedy import GreedySelector, SelectionStats
from l2s_mj.planning.lattice import NEIGHBOUR_NAMES, YAW_STEP_DEG, PoseLattice, within_bounds
from l2s_mj.planning.lookahead import check_lookahead, map_rays
from l2s_mj.planning.motion import DEFAULT_TRAVEL_LAMBDA, MOTION_MODES, make_motion
from l2s_mj.planning.registry import PLANNERS, PlannerContext, make_planner, planner_class, planner_names
from l2s_mj.planning.travel import PathFinder, Travel, sample_path

__all__ = [
    "CandidateSet",
    "DEFAULT_TRAVEL_LAMBDA",
    "GreedySelector",
    "MOTION_MODES",
    "NEIGHBOUR_NAMES",
    "PLANNERS",
    "PathFinder",
    "PlannerContext",
    "PoseLattice",
    "SelectionStats",
    "Travel",
    "YAW_STEP_DEG",
    "check_lookahead",
    "make_motion",
    "make_planner",
    "map_rays",
    "planner_class",
    "planner_names",
    "sample_path",
    "within_bounds",
]
