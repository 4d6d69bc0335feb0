"""Next-best-view planning: exact pose keys, the 9-neighbour candidate set, lazy greedy selection."""

from l2s_mj.planning.candidates import CandidateSet
from l2s_mj.planning.greedy import GreedySelector, SelectionStats
from l2s_mj.planning.lattice import NEIGHBOUR_NAMES, YAW_STEP_DEG, PoseLattice, within_bounds

__all__ = [
    "CandidateSet",
    "GreedySelector",
    "NEIGHBOUR_NAMES",
    "PoseLattice",
    "SelectionStats",
    "YAW_STEP_DEG",
    "within_bounds",
]
