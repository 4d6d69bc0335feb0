"""Mapping benchmark: integration speed against OctoMap, state agreement, multi-scale input,
oracle scores and memory; prints one JSON object.

    python eval/bench_map.py [--scene default] [--scans 10] [--seed 0] [--no-octomap]

Scans are rendered by ``l2s_mj.sensor.DepthCamera`` (640x480, 90 deg) along a random walk of
the paper's moves in ``l2s_mj.scenes.load_scene(scene)``. OctoMap (``octomap-python``, a test
extra) inserts the same scans as point clouds (no-return pixels as points beyond the maximum
range). Times are wall-clock seconds on this machine, which other jobs share: each figure is
the median over the scans with the minimum beside it, and ``cpu_median_s`` the process CPU
seconds summed over threads (what an idle 2-core machine would spread over both cores).
OpenMP threads (numba's and OctoMap's) wait passively unless ``OMP_WAIT_POLICY`` is set: on a
shared, oversubscribed machine spinning threads only slow everyone down.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

os.environ.setdefault("OMP_WAIT_POLICY", "passive")

import numpy as np  # noqa: E402


def walk_poses(scene, count: int, rng) -> list:
    """A random walk of the paper's moves (2.5 m steps, 25 deg turns) through free space."""
    from l2s_mj.geometry import Pose

    occupied = scene.occupied
    lo = np.asarray(scene.bounds_min, float)
    hi = np.minimum(np.asarray(scene.bounds_max, float), lo + [1e9, 1e9, 10.0])
    centre = 0.5 * (lo + hi)
    inner_lo, inner_hi = centre - 0.25 * (hi - lo), centre + 0.25 * (hi - lo)

    def free(position):
        index = np.floor((position - scene.grid_origin) / scene.voxel_size).astype(int)
        box = tuple(slice(max(i - 3, 0), i + 4) for i in index)
        return np.all(position >= lo) and np.all(position <= hi) and not occupied[box].any()

    position = None
    while position is None or not free(position):
        position = rng.uniform(inner_lo, inner_hi)
        position[2] = rng.uniform(lo[2], lo[2] + 4.0)
    yaw = float(rng.uniform(0, 360))
    poses = [Pose(*position, yaw=yaw)]
    while len(poses) < count:
        pose = poses[-1]
        move = rng.integers(0, 4)
        if move == 0:
            yaw = (pose.yaw + rng.choice([-25.0, 25.0, 180.0])) % 360.0
            candidate = Pose(*pose.position, yaw=yaw)
        else:
            axis = pose.rotation()[:, [0, 1, 2][move - 1]]
            candidate = Pose(*(pose.position + rng.choice([-2.5, 2.5]) * axis), yaw=pose.yaw)
        if free(candidate.position):
            poses.append(candidate)
    return poses


def neighbours(pose) -> list:
    """The paper's 9 motion neighbours of a pose."""
    from l2s_mj.geometry import Pose

    rotation = pose.rotation()
    moved = [Pose(*(pose.position + sign * 2.5 * rotation[:, axis]), yaw=pose.yaw)
             for axis in range(3) for sign in (-1.0, 1.0)]
    turned = [Pose(*pose.position, yaw=(pose.yaw + turn) % 360.0) for turn in (-25.0, 25.0, 180.0)]
    return moved + turned


def stats(values, cpu=None) -> dict:
    """Median and minimum wall-clock seconds (and median CPU seconds over all threads)."""
    values = np.asarray(values, float)
    out = {"median_s": round(float(np.median(values)), 5), "min_s": round(float(values.min()), 5)}
    if cpu is not None:
        out["cpu_median_s"] = round(float(np.median(cpu)), 5)
    return out


class Timer:
    """Wall-clock and process CPU seconds of a block."""

    def __enter__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self.wall, time.process_time() - self.cpu


def octomap_points(rays, max_range: float):
    """Endpoints of returns within range, and points past the range for free-space rays."""
    valid = rays.no_return | (np.isfinite(rays.ranges) & (rays.ranges > 0))
    ranges = np.where(rays.no_return | (rays.ranges > max_range), max_range + 1.0, rays.ranges)
    points = rays.origin + rays.directions[valid].astype(np.float64) * ranges[valid, None]
    return np.ascontiguousarray(points, dtype=np.float64)


def octomap_states(tree, grid, model) -> np.ndarray:
    """int8 states over ``grid`` from OctoMap's leaves (-1 where OctoMap has no node)."""
    states = np.full(grid.shape, -1, np.int8)
    origin = grid.origin_array
    r = grid.resolution
    for leaf in tree.begin_leafs():
        size = leaf.getSize()
        centre = np.asarray(leaf.getCoordinate(), float)
        lo = np.floor((centre - size / 2 - origin) / r + 0.5).astype(int)
        n = max(int(round(size / r)), 1)
        hi = np.minimum(lo + n, grid.shape_array)
        lo = np.maximum(lo, 0)
        if np.any(hi <= lo):
            continue
        value = np.float32(leaf.getValue())
        state = 1 if value < model.log_free_below else 2 if value > model.log_occupied_above else 0
        states[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = state
    return states


def bench_integration(scene, frames, with_octomap: bool) -> dict:
    from l2s_mj.mapping import Grid, VoxelMap, reduce_rays, stride_rays

    grid = Grid.from_scene(scene)
    voxel_map = VoxelMap(grid)
    warm = VoxelMap(grid)
    warm.integrate(frames[0][1])
    warm.observed_voxels(frames[0][1])
    times, cpu, visits, rays_count, touched = [], [], [], [], []
    for _, rays in frames:
        with Timer() as timer:
            result = voxel_map.integrate(rays)
        times.append(timer.wall)
        cpu.append(timer.cpu)
        visits.append(result.visits)
        rays_count.append(result.valid_rays)
        touched.append(len(result.flat))
    median = float(np.median(times))
    report = {
        "image": "640x480", "rays_per_image": len(frames[0][1]), "scans": len(frames),
        "integrate": stats(times, cpu),
        "rays_per_s": round(float(np.median(rays_count)) / median),
        "voxel_visits_per_image": int(np.median(visits)),
        "voxel_visits_per_s": round(float(np.median(visits)) / median),
        "voxels_updated_per_image": int(np.median(touched)),
        "target_integrate_s": 0.1, "target_met": median <= 0.1,
    }
    reductions = {}
    for label, reduce in (("bin_1deg", lambda r: reduce_rays(r, 1.0)), ("bin_2deg", lambda r: reduce_rays(r, 2.0)),
                          ("stride_2", lambda r: stride_rays(r, (480, 640), 2)),
                          ("stride_4", lambda r: stride_rays(r, (480, 640), 4))):
        reduced_map = VoxelMap(grid)
        reduce_times, integrate_times, counts = [], [], []
        for _, rays in frames:
            start = time.perf_counter()
            reduced = reduce(rays)
            reduce_times.append(time.perf_counter() - start)
            start = time.perf_counter()
            reduced_map.integrate(reduced)
            integrate_times.append(time.perf_counter() - start)
            counts.append(len(reduced))
        agree = np.mean(reduced_map.states()[voxel_map.obs_count > 0] == voxel_map.states()[voxel_map.obs_count > 0])
        reductions[label] = {"rays": int(np.median(counts)), "reduce": stats(reduce_times),
                             "integrate": stats(integrate_times),
                             "state_agreement_with_full": round(float(agree), 4)}
    report["ray_reduction"] = reductions
    if with_octomap:
        report["octomap"] = bench_octomap(voxel_map, frames, median)
    return report, voxel_map


def bench_octomap(voxel_map, frames, our_median: float) -> dict:
    import octomap

    model = voxel_map.sensor_model
    tree = octomap.OcTree(voxel_map.grid.resolution)
    tree.setProbHit(model.p_hit)
    tree.setProbMiss(model.p_miss)
    tree.setClampingThresMin(model.clamp_min)
    tree.setClampingThresMax(model.clamp_max)
    times, cpu, points_count = [], [], []
    for _, rays in frames:
        points = octomap_points(rays, model.max_range)
        origin = np.asarray(rays.origin, np.float64)
        with Timer() as timer:
            tree.insertPointCloud(points, origin, maxrange=model.max_range)
        times.append(timer.wall)
        cpu.append(timer.cpu)
        points_count.append(len(points))
    median = float(np.median(times))
    theirs = octomap_states(tree, voxel_map.grid, model)
    ours = np.where(voxel_map.obs_count > 0, voxel_map.states(), -1)
    either = (ours >= 0) | (theirs >= 0)
    same = either & (ours == theirs)
    only_ours = either & (theirs < 0)
    only_theirs = either & (ours < 0)
    both_differ = either & (ours >= 0) & (theirs >= 0) & (ours != theirs)
    return {
        "insert": stats(times, cpu), "points_per_s": round(float(np.median(points_count)) / median),
        "speed_ratio": round(median / our_median, 2), "target_ratio": 3.0,
        "voxels_touched_by_either": int(either.sum()),
        "state_agreement": round(float(same.sum() / either.sum()), 5), "target_agreement": 0.99,
        "touched_only_by_ours": int(only_ours.sum()), "touched_only_by_octomap": int(only_theirs.sum()),
        "touched_by_both_state_differs": int(both_differ.sum()),
    }


def bench_multiscale(voxel_map, poses) -> dict:
    from l2s_mj.mapping import multiscale_input

    batch = np.array([pose.as_array() for pose in poses], float)
    batch = np.resize(batch, (64, 6))
    multiscale_input(voxel_map, batch)
    times, cpu = [], []
    for _ in range(10):
        with Timer() as timer:
            multiscale_input(voxel_map, batch)
        times.append(timer.wall)
        cpu.append(timer.cpu)
    return {"poses": 64, **stats(times, cpu), "target_s": 0.02, "target_met": float(np.median(times)) <= 0.02}


def bench_oracle(scene, camera, voxel_map, pose) -> dict:
    """Oracle scores of the 9 neighbours: rendering + rays, then gains, at full resolution and binned."""
    from l2s_mj.mapping import frame_rays, oracle_gains, surface_mask

    mask = surface_mask(voxel_map, scene.surface_flat)
    candidates = neighbours(pose)
    report = {"candidates": len(candidates), "target_s": 0.2}
    for label, bin_deg in (("full_resolution", None), ("bin_1deg", 1.0)):
        total, render, gains, gains_cpu = [], [], [], []
        for _ in range(3):
            with Timer() as render_timer:
                rays_list = [frame_rays(camera.render(candidate), bin_deg) for candidate in candidates]
            with Timer() as gain_timer:
                scores = oracle_gains(voxel_map, mask, rays_list)
            render.append(render_timer.wall)
            gains.append(gain_timer.wall)
            gains_cpu.append(gain_timer.cpu)
            total.append(render_timer.wall + gain_timer.wall)
        report[label] = {"total": stats(total), "render_and_rays": stats(render),
                         "gains": stats(gains, gains_cpu), "scores": [round(float(v), 3) for v in scores],
                         "target_met": float(np.median(total)) <= 0.2}
    return report


def bench_memory() -> dict:
    from l2s_mj.mapping import Grid, VoxelMap

    grid = Grid.from_bounds([0, 0, 0], [250, 250, 60], 0.4)
    voxel_map = VoxelMap(grid)
    return {"scene_m": [250, 250, 60], "resolution": 0.4, "grid_shape": [int(n) for n in grid.shape],
            "voxels": grid.size, "map_mib": round(voxel_map.nbytes / 2**20, 1),
            "bytes_per_voxel": round(voxel_map.nbytes / grid.size, 2), "target_mib": 1024,
            "target_met": voxel_map.nbytes < 2**30}


def main(argv=None) -> int:
    import l2s_mj.sensor  # noqa: F401  (picks the GL backend before mujoco is imported)

    # isort: split
    import mujoco

    from l2s_mj.errors import L2SError
    from l2s_mj.mapping import DEFAULT_RAY_BIN_DEG
    from l2s_mj.scenes import load_scene
    from l2s_mj.sensor import DepthCamera

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="default")
    parser.add_argument("--scans", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-octomap", action="store_true", help="skip the OctoMap comparison")
    args = parser.parse_args(argv)
    try:
        scene = load_scene(args.scene)
        model = mujoco.MjModel.from_xml_path(str(scene.xml_path))
        camera = DepthCamera(model)
        poses = walk_poses(scene, max(args.scans, 2), np.random.default_rng(args.seed))
        frames = [(pose, camera.render(pose).to_rays()) for pose in poses]
        integration, voxel_map = bench_integration(scene, frames, not args.no_octomap)
        output = {
            "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                        "load_average_1min": os.getloadavg()[0],
                        "omp_wait_policy": os.environ["OMP_WAIT_POLICY"]},
            "load_average_1min_end": os.getloadavg()[0],
            "scene": scene.name, "grid_shape": [int(n) for n in scene.grid_shape],
            "resolution": float(scene.voxel_size),
            "default_ray_bin_deg": DEFAULT_RAY_BIN_DEG,
            "integration": integration,
            "multiscale_input": bench_multiscale(voxel_map, poses),
            "oracle_9_candidates": bench_oracle(scene, camera, voxel_map, poses[-1]),
            "memory_250x250x60": bench_memory(),
        }
        camera.close()
    except L2SError as error:
        print(f"bench_map: error: {error}", file=sys.stderr)
        return 2
    print(json.dumps(output, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
