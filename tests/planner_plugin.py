"""A planner plugin for tests/test_beyond.py: always the earliest active candidate."""

from l2s_mj.planning import GreedySelector


class FirstCandidatePlanner(GreedySelector):
    def select(self, candidates, step, origin=None):
        self.motion.begin(origin)
        return int(candidates.active()[0])
