"""Travel between views: the shortest collision-free path through space the map knows to be free.

Paths run on a lattice of points ``PATH_CELL_M`` apart, anchored at the path's start, with 26
neighbours per point. A move between two points is allowed when the axis-aligned box holding the
rig's box at both ends touches only voxels the map holds free (a conservative test of the box
swept along the segment; unknown space blocks like occupied space), and the goal, which need not
lie on the lattice, is reached by the same test from any lattice point within two cells of it. At
start and goal (candidate poses, accepted with the rig box ``box_m``) the box is the rig's; at the
lattice points in between it is widened by ``PATH_MARGIN_M`` on every side: a ray grazing a
surface can clear a voxel the surface still cuts (without the margin, a 2.5 m descent between two
collision-free poses in the ``beyond`` benchmark grazed a collision hull by 6 cm). A* with the straight-line heuristic finds the shortest such path, first in a window
around start and goal, then, when that fails, over the whole grid.

A path's cost in metres adds the yaw turn at the stated turn rate: a turn of ``d`` degrees costs
the distance flown at ``FLIGHT_SPEED_M_S`` in ``d / TURN_SPEED_DEG_S`` seconds (45 deg/s, 2 m/s:
a 25 deg turn costs 1.1 m, turning around 8 m).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from l2s_mj.errors import L2SError
from l2s_mj.mapping.kernels import FREE, box_collides

FLIGHT_SPEED_M_S = 2.0
TURN_SPEED_DEG_S = 45.0
PATH_CELL_M = 0.8
PATH_MARGIN_M = 0.4  # clearance beyond the rig box along a path: one voxel, what grazing rays may clear wrongly
WINDOW_MARGIN_M = 24.0
MAX_EXPANSIONS = 4_000_000


@dataclass(frozen=True)
class Travel:
    """One move: the path's points [P, 3] (empty when no path exists), its length and the yaw turn."""

    points: np.ndarray
    length_m: float
    turn_deg: float

    @property
    def reachable(self) -> bool:
        return bool(np.isfinite(self.length_m))

    @property
    def cost_m(self) -> float:
        """Length plus the turn costed as the distance flown while turning."""
        return self.length_m + turn_cost_m(self.turn_deg)

    @property
    def flight_s(self) -> float:
        return self.cost_m / FLIGHT_SPEED_M_S


def turn_cost_m(turn_deg) -> np.ndarray | float:
    return np.asarray(turn_deg, dtype=np.float64) / TURN_SPEED_DEG_S * FLIGHT_SPEED_M_S


def yaw_turn_deg(yaw_from, yaw_to) -> np.ndarray:
    """Smallest absolute yaw change (0-180 deg) between headings."""
    difference = np.mod(np.asarray(yaw_to, dtype=np.float64) - np.asarray(yaw_from, dtype=np.float64), 360.0)
    return np.minimum(difference, 360.0 - difference)


def lower_bound_cost_m(origin_pose, poses) -> np.ndarray:
    """A cost no path can beat: straight-line distance plus the exact turn cost."""
    poses = np.atleast_2d(poses)
    distance = np.linalg.norm(poses[:, :3] - np.asarray(origin_pose[:3], dtype=np.float64), axis=1)
    return distance + turn_cost_m(yaw_turn_deg(origin_pose[3], poses[:, 3]))


class PathFinder:
    """Shortest free paths on one map (``map_source()`` returns the current ``VoxelMap``)."""

    def __init__(self, map_source, box_m: float = 1.0, cell_m: float = PATH_CELL_M, margin_m: float = PATH_MARGIN_M):
        if not (np.isfinite(box_m) and box_m > 0 and np.isfinite(cell_m) and cell_m > 0):
            raise L2SError(f"path finder: box ({box_m}) and cell ({cell_m}) must be positive")
        if not (np.isfinite(margin_m) and margin_m >= 0):
            raise L2SError(f"path finder: margin ({margin_m}) must be >= 0")
        self.margin_m = float(margin_m)
        self.map_source = map_source
        self.box_m = float(box_m)
        self.cell_m = float(cell_m)

    def travel(self, start_pose, goal_pose) -> Travel:
        """The move from ``start_pose`` to ``goal_pose`` (poses [6]) through known-free space."""
        start = np.asarray(start_pose[:3], dtype=np.float64)
        goal = np.asarray(goal_pose[:3], dtype=np.float64)
        turn = float(yaw_turn_deg(start_pose[3], goal_pose[3]))
        if np.array_equal(start, goal):
            return Travel(start[None, :].copy(), 0.0, turn)
        voxel_map = self.map_source()
        grid = voxel_map.grid
        states = voxel_map.states()
        for window in (WINDOW_MARGIN_M, None):
            low, shape = self._region(grid, start, goal, window)
            length, nodes = _astar(states, grid.origin_array, grid.resolution, start, goal, self.cell_m, self.box_m,
                                   self.margin_m,
                                   low, shape, MAX_EXPANSIONS)
            if np.isfinite(length):
                offsets = np.stack(np.unravel_index(nodes, tuple(shape)), axis=-1) + low
                points = np.concatenate([start + offsets * self.cell_m, goal[None, :]])
                return Travel(points, float(length), turn)
        return Travel(np.zeros((0, 3)), math.inf, turn)

    def _region(self, grid, start, goal, window) -> tuple[np.ndarray, np.ndarray]:
        """Lattice index box (offsets from ``start`` in cells, and its shape) searched for a path."""
        if window is None:
            low_m, high_m = grid.origin_array, grid.bounds_max
        else:
            low_m = np.maximum(np.minimum(start, goal) - window, grid.origin_array)
            high_m = np.minimum(np.maximum(start, goal) + window, grid.bounds_max)
        low = np.floor((low_m - start) / self.cell_m).astype(np.int64)
        high = np.ceil((high_m - start) / self.cell_m).astype(np.int64)
        return low, high - low + 1


def sample_path(points: np.ndarray, spacing: float) -> np.ndarray:
    """Positions along a polyline [P, 3] at most ``spacing`` apart, both ends included."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) < 2:
        return points.copy()
    samples = [points[:1]]
    for a, b in zip(points[:-1], points[1:]):
        count = max(1, int(math.ceil(np.linalg.norm(b - a) / spacing)))
        fractions = np.arange(1, count + 1, dtype=np.float64)[:, None] / count
        samples.append(a + (b - a) * fractions)
    return np.concatenate(samples)


@njit(cache=True)
def _box_free(states, origin, resolution, low, high):
    """Whether the open box [low, high] (world metres) lies in the grid and touches only free voxels
    (the map's index convention, ``Grid.box_ranges``)."""
    return not box_collides(int(math.floor((low[0] - origin[0]) / resolution)),
                            int(math.floor((low[1] - origin[1]) / resolution)),
                            int(math.floor((low[2] - origin[2]) / resolution)),
                            int(math.ceil((high[0] - origin[0]) / resolution)) - 1,
                            int(math.ceil((high[1] - origin[1]) / resolution)) - 1,
                            int(math.ceil((high[2] - origin[2]) / resolution)) - 1, states, FREE)


@njit(cache=True)
def _move_free(states, origin, resolution, a, half_a, b, half_b):
    """Whether the box holding a cube of half edge ``half_a`` at ``a`` and one of ``half_b`` at ``b`` is free."""
    low = np.minimum(a - half_a, b - half_b)
    high = np.maximum(a + half_a, b + half_b)
    return _box_free(states, origin, resolution, low, high)


@njit(cache=True)
def _astar(states, origin, resolution, start, goal, cell, box, margin, low, shape, max_expansions):
    """A* over the lattice box ``low`` + [0, shape) (cell offsets from ``start``); returns the path's
    length (inf when none) and the flat indices of its lattice points from the start on. The rig's
    box has half edge ``box / 2`` at start and goal and ``box / 2 + margin`` at lattice points."""
    half_end = 0.5 * box
    half_path = half_end + margin
    total = shape[0] * shape[1] * shape[2]
    g = np.full(total, np.inf)
    parent = np.full(total, -1, np.int64)
    closed = np.zeros(total, np.bool_)
    goal_node = total
    goal_parent = -1
    goal_g = np.inf
    start_flat = ((-low[0]) * shape[1] + (-low[1])) * shape[2] + (-low[2])
    g[start_flat] = 0.0
    heap = [(float(np.linalg.norm(goal - start)), 0, start_flat)]
    counter = 1
    expansions = 0
    while len(heap) > 0 and expansions < max_expansions:
        f, _, node = heapq.heappop(heap)
        if node == goal_node:
            break
        if closed[node]:
            continue
        closed[node] = True
        expansions += 1
        ci = node // (shape[1] * shape[2])
        cj = (node // shape[2]) % shape[1]
        ck = node % shape[2]
        here = start + (np.array([ci, cj, ck]) + low) * cell
        half_here = half_end if node == start_flat else half_path
        if np.max(np.abs(here - goal)) <= 2.0 * cell and \
                _move_free(states, origin, resolution, here, half_here, goal, half_end):
            candidate = g[node] + float(np.linalg.norm(goal - here))
            if candidate < goal_g:
                goal_g = candidate
                goal_parent = node
                heapq.heappush(heap, (candidate, counter, goal_node))
                counter += 1
        for di in range(-1, 2):
            for dj in range(-1, 2):
                for dk in range(-1, 2):
                    if di == 0 and dj == 0 and dk == 0:
                        continue
                    ni, nj, nk = ci + di, cj + dj, ck + dk
                    if ni < 0 or nj < 0 or nk < 0 or ni >= shape[0] or nj >= shape[1] or nk >= shape[2]:
                        continue
                    neighbour = (ni * shape[1] + nj) * shape[2] + nk
                    if closed[neighbour]:
                        continue
                    step = cell * math.sqrt(di * di + dj * dj + dk * dk)
                    candidate = g[node] + step
                    if candidate >= g[neighbour]:
                        continue
                    there = here + np.array([di, dj, dk]) * cell
                    if not _move_free(states, origin, resolution, here, half_here, there, half_path):
                        continue
                    g[neighbour] = candidate
                    parent[neighbour] = node
                    heapq.heappush(heap, (candidate + float(np.linalg.norm(goal - there)), counter, neighbour))
                    counter += 1
    if goal_parent < 0 or not np.isfinite(goal_g):
        return np.inf, np.zeros(0, np.int64)
    chain = []
    node = goal_parent
    while node >= 0:
        chain.append(node)
        node = parent[node]
    nodes = np.empty(len(chain), np.int64)
    for i in range(len(chain)):
        nodes[i] = chain[len(chain) - 1 - i]
    return goal_g, nodes
