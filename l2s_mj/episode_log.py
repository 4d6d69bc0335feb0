"""Rerun recordings of exploration runs that explain why each view was chosen (``.rrd``, no viewer).

A ``Recording`` is one ``.rrd`` file (named after scene, utility, start and seed; it appears whole
on ``close()``) with a default blueprint; ``RunRecorder`` logs one ``Explorer``'s steps into it
under a prefix (``run_blueprint`` for one run, ``compare_blueprint`` for runs side by side).
Timeline ``step``. Entities under ``PREFIX``:

- ``world/scene`` (static: the visual meshes, grey) and ``world/ground`` (static: the ground
  plane or height field, green); ``world/map/tile_i_j_k``: the occupied voxels, logged whenever
  they change (``mapping.rerun_log.MapTileLogger``: only the tiles that changed);
- ``world/camera`` (Transform3D + Pinhole, RDF) and its ``depth`` image (turbo, 0 to the
  map's sensor range; only in the 2D view: as a point cloud it would swamp the 3D view);
- ``world/candidates``: arrows from each candidate position along its view direction (so poses
  that differ only in yaw fan out), coloured by score (viridis, min to max of this step, grey:
  never scored); hovering one shows its label: score, rank, yaw and the step it was scored at
  (lazy evaluation keeps scores from earlier steps), with ``--log-oracle`` also the oracle's
  score and rank; the same numbers as columns under ``world/candidates/values`` (``score``,
  ``rank``, ``yaw_deg``, ``scored_at_step``, ``oracle_score``, ``oracle_rank``);
  ``world/chosen`` (red, thick, labelled) and ``world/trajectory`` (orange);
- ``plots/obs_surf``, ``plots/coverage_percent``, ``plots/candidates``, ``plots/chosen_score``,
  with ``--log-oracle`` also ``plots/oracle/chosen``, ``plots/oracle/best`` and
  ``plots/oracle/spearman_rho``; ``legend`` (static) and ``step_info`` (text per step).
"""

from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path

import mujoco
import numpy as np
from scipy.stats import spearmanr

from l2s_mj.errors import L2SError
from l2s_mj.geometry import camera_rotation
from l2s_mj.io import publish_file
from l2s_mj.mapping.rerun_log import MapTileLogger
from l2s_mj.scenes.actors import ACTOR_COLOURS
from l2s_mj.utilities import make_utility
from l2s_mj.utilities.registry import ORACLE

DEPTH_LOG_WIDTH = 160
DEPTH_RANGE_M = 60.0  # the depth image's colour scale (the map integrates up to its sensor range, 20 m)
DEPTH_UNITS_PER_M = 1000.0  # depth is logged as uint16 millimetres; rerun's depth_range is in these units
MESH_FACE_LIMIT = 2_000_000
ARROW_LENGTH_M = 1.2
CANDIDATE_RADIUS_M = 0.05
CHOSEN_COLOUR = [255, 40, 40]
RUN_COLOURS = ([31, 119, 180], [214, 39, 40], [44, 160, 44], [148, 103, 189], [255, 127, 14])  # runs side by side
TRAJECTORY_COLOUR = [255, 140, 0]
GROUND_COLOUR = [110, 140, 95, 255]
SCENE_COLOUR = [200, 200, 200, 255]
INTEGER_VALUES = ("rank", "scored_at_step", "oracle_rank")  # hover values shown as integers
PLOTS = ("obs_surf", "coverage_percent", "candidates", "chosen_score")
ORACLE_PLOTS = ("oracle/chosen", "oracle/best", "oracle/spearman_rho")


def recording_name(config) -> str:
    """``SCENE-UTILITY-sSEED-iSTART``: what a viewer shows for the run."""
    return f"{Path(config.scene).name}-{config.utility}-s{config.seed}-i{config.start_index}"


def score_colours(scores: np.ndarray) -> np.ndarray:
    """uint8 RGB [K, 3]: viridis of scores normalised to their range; grey where unscored."""
    from matplotlib import colormaps  # matplotlib: only when a plot is drawn

    scores = np.asarray(scores, dtype=np.float64)
    finite = np.isfinite(scores)
    colours = np.full((len(scores), 3), 128, dtype=np.uint8)
    if finite.any():
        low, high = scores[finite].min(), scores[finite].max()
        scaled = (scores[finite] - low) / (high - low) if high > low else np.ones(finite.sum())
        colours[finite] = (colormaps["viridis"](scaled)[:, :3] * 255).astype(np.uint8)
    return colours


def ranks(scores: np.ndarray) -> np.ndarray:
    """int [K]: 1 for the best finite score, 2 for the next, ...; 0 where unscored."""
    scores = np.asarray(scores, dtype=np.float64)
    finite = np.flatnonzero(np.isfinite(scores))
    result = np.zeros(len(scores), dtype=np.int64)
    result[finite[np.argsort(-scores[finite], kind="stable")]] = np.arange(1, len(finite) + 1)
    return result


def hover_labels(values: dict) -> list[str]:
    """One short line per candidate, what rerun shows when it is hovered: ``SCORE #RANK YAW° tSTEP``
    (the step it was scored at), then ``oracle SCORE #RANK`` when the oracle is logged."""
    lines = []
    for i in range(len(values["score"])):
        score = values["score"][i]
        line = (f"{score:.3g} #{values['rank'][i]}" if np.isfinite(score) else "unscored") + \
            f" {values['yaw_deg'][i]:.0f}° t{values['scored_at_step'][i]}"
        if "oracle_score" in values:
            line += f" oracle {values['oracle_score'][i]:.3g} #{values['oracle_rank'][i]}"
        lines.append(line)
    return lines


def arrow_strips(poses: np.ndarray, length: float = ARROW_LENGTH_M) -> np.ndarray:
    """[K, 3, 3] line strips: from each pose's position along its view direction, with one barb
    at the tip (to its left), so poses that differ only in yaw fan out."""
    forward = view_directions(poses)
    left = np.stack([-forward[:, 1], forward[:, 0], np.zeros(len(poses))], axis=1)
    left /= np.maximum(np.linalg.norm(left, axis=1, keepdims=True), 1e-9)
    start = poses[:, :3]
    tip = start + forward * length
    barb = tip - forward * (0.3 * length) + left * (0.15 * length)
    return np.stack([start, tip, barb], axis=1)


def view_directions(poses: np.ndarray) -> np.ndarray:
    """Unit world view directions [K, 3] (the camera's forward axis) of poses [K, 6]."""
    yaw, pitch = np.radians(poses[:, 3]), np.radians(poses[:, 4])
    return np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], axis=1)


def _geom_mesh(model, data, geom: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Local-to-world vertices and faces of a mesh, plane or height-field geom (None otherwise)."""
    kind = model.geom_type[geom]
    if kind == mujoco.mjtGeom.mjGEOM_MESH and model.geom_dataid[geom] >= 0:
        mesh = int(model.geom_dataid[geom])
        first, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        local = model.mesh_vert[first:first + count].astype(np.float64)
        faces = model.mesh_face[model.mesh_faceadr[mesh]:model.mesh_faceadr[mesh] + model.mesh_facenum[mesh]]
    elif kind == mujoco.mjtGeom.mjGEOM_PLANE:
        hx, hy = model.geom_size[geom][:2]
        local = np.array([[-hx, -hy, 0.0], [hx, -hy, 0.0], [hx, hy, 0.0], [-hx, hy, 0.0]])
        faces = np.array([[0, 1, 2], [0, 2, 3]])
    elif kind == mujoco.mjtGeom.mjGEOM_HFIELD and model.geom_dataid[geom] >= 0:
        field = int(model.geom_dataid[geom])
        rows, cols = int(model.hfield_nrow[field]), int(model.hfield_ncol[field])
        sx, sy, sz, _ = model.hfield_size[field]
        heights = model.hfield_data[model.hfield_adr[field]:model.hfield_adr[field] + rows * cols].reshape(rows, cols)
        y, x = np.meshgrid(np.linspace(-sy, sy, rows), np.linspace(-sx, sx, cols), indexing="ij")
        local = np.stack([x.ravel(), y.ravel(), heights.ravel() * sz], axis=1)
        corner = (np.arange(rows - 1)[:, None] * cols + np.arange(cols - 1)[None, :]).ravel()
        faces = np.concatenate([np.stack([corner, corner + 1, corner + cols + 1], axis=1),
                                np.stack([corner, corner + cols + 1, corner + cols], axis=1)])
    else:
        return None
    rotation = data.geom_xmat[geom].reshape(3, 3)
    return local @ rotation.T + data.geom_xpos[geom], np.asarray(faces, dtype=np.int64)


def scene_mesh(model, group: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """World vertices [V, 3] and triangles [F, 3] of the model's geoms of ``group`` (1: the visual
    meshes; 0: the ground, a plane or height field)."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    vertices, faces, offset = [], [], 0
    for geom in range(model.ngeom):
        if model.geom_group[geom] != group:
            continue
        mesh = _geom_mesh(model, data, geom)
        if mesh is None:
            continue
        vertices.append(mesh[0])
        faces.append(mesh[1] + offset)
        offset += len(mesh[0])
    if not vertices:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(vertices), np.concatenate(faces)


def legend_markdown(max_range: float, oracle: bool) -> str:
    """The colour scales and what hovering shows, for the recording's legend view."""
    lines = [
        "# How to read this recording",
        "- **Candidates**: arrows from each candidate position along its view direction (yaw, pitch); "
        "colour = the utility's score, **viridis from this step's lowest (dark purple) to highest "
        "(yellow)** score; grey = never scored. Hover an arrow: `SCORE #RANK YAW° tSTEP`, its score, rank "
        "(1 = best), yaw and the step it was scored at (lazy evaluation reuses scores from earlier steps).",
        "- **Chosen view**: the thick red arrow; the orange line is the trajectory.",
        "- **Map**: occupied voxels, colour = uncertainty u = exp(-n/3) of n observations, "
        "**blue (u = 0, certain) to red (u = 1, unobserved)** in 8 steps.",
        f"- **Depth**: turbo colormap, **0 m (dark blue) to {DEPTH_RANGE_M:g} m (dark red)**, farther is clipped "
        f"to dark red; black = no return (sky). The map integrates depth up to {max_range:g} m.",
        "- **Scene**: grey building meshes; green ground.",
        "- **Plots**: ObsSurf (observed surface), coverage (% of the ground-truth surface voxels), "
        "candidate count, the chosen candidate's score.",
    ]
    if oracle:
        lines.append("- **Oracle** (ground truth, logged for analysis only, never used to choose): "
                     "`oracle SCORE #RANK` at the end of each arrow's hover text; plots of the oracle's score "
                     "of the chosen view, its best score among the candidates, and Spearman's rho between the "
                     "utility's and the oracle's scores of the scored candidates.")
    return "\n".join(lines) + "\n"


def _three_d_view(rrb, prefix: str, name: str, scene):
    """The 3D view of a run, looking down at the scene's explorable region from its south-west."""
    low, high = np.asarray(scene.bounds_min, float), np.asarray(scene.bounds_max, float)
    target = np.array([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, float(scene.grid_origin[2])])
    half = 0.5 * float(max(high[0] - low[0], high[1] - low[1]))
    eye = rrb.archetypes.EyeControls3D(position=target + half * np.array([-0.9, -1.3, 1.1]), look_target=target,
                                       eye_up=[0.0, 0.0, 1.0])
    return rrb.Spatial3DView(origin=f"{prefix}world", name=name, eye_controls=eye,
                             contents=["+ $origin/**", "- $origin/camera/depth"])


def _plot_views(rrb, prefixes: list[str], oracle: bool):
    names = PLOTS + (ORACLE_PLOTS if oracle else ())
    titles = {"obs_surf": "ObsSurf", "coverage_percent": "coverage (%)", "candidates": "candidates",
              "chosen_score": "chosen score", "oracle/chosen": "oracle score of the chosen view",
              "oracle/best": "oracle's best candidate score", "oracle/spearman_rho": "Spearman rho vs oracle"}
    return [rrb.TimeSeriesView(origin="/", name=titles[name],
                               contents=[f"+ /{prefix}plots/{name}" for prefix in prefixes]) for name in names]


def run_blueprint(scene, oracle: bool = False):
    """One run: 3D view left; depth, legend and the time series right."""
    import rerun.blueprint as rrb  # rerun: only when a recording is written

    return rrb.Blueprint(
        rrb.Horizontal(
            _three_d_view(rrb, "", "3D: scene, map, candidates, chosen", scene),
            rrb.Vertical(
                rrb.Horizontal(rrb.Spatial2DView(origin="world/camera", contents=["+ $origin/depth"], name="depth"),
                               rrb.TextDocumentView(origin="legend", name="legend"),
                               rrb.TextDocumentView(origin="step_info", name="this step")),
                rrb.Grid(*_plot_views(rrb, [""], oracle)),
                row_shares=[1, 2],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def compare_blueprint(scene, prefixes: list[str]):
    """Runs side by side: one 3D view and depth per run, shared time series (one line per run)."""
    import rerun.blueprint as rrb  # rerun: only when a recording is written

    columns = [rrb.Vertical(_three_d_view(rrb, prefix, f"3D: {prefix.rstrip('/')}", scene),
                            rrb.Spatial2DView(origin=f"{prefix}world/camera", contents=["+ $origin/depth"],
                                              name=f"depth: {prefix.rstrip('/')}"),
                            row_shares=[3, 1]) for prefix in prefixes]
    return rrb.Blueprint(
        rrb.Vertical(rrb.Horizontal(*columns),
                     rrb.Horizontal(*_plot_views(rrb, prefixes, False), rrb.TextDocumentView(origin="legend",
                                                                                           name="legend")),
                     row_shares=[3, 1]),
        collapse_panels=True,
    )


FLUSH_TIMEOUT_S = 20.0  # rerun waits forever for a file writer that died (a full disk); this long at most


class Recording:
    """One ``.rrd`` file with a default blueprint; written to a temp file, moved into place on ``close()``."""

    def __init__(self, path, name: str, blueprint, application: str = "l2s_mj"):
        import rerun as rr  # rerun: only when a recording is written

        self.rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self.stream = rr.RecordingStream(application, recording_id=name)
        self.stream.send_recording_name(name)
        self.stream.save(str(self._tmp), default_blueprint=blueprint)

    def abort(self) -> None:
        """Stop recording and delete the partial file (a failed run leaves nothing behind)."""
        self.stream.disconnect()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self._tmp)

    def close(self) -> None:
        """Flush and move the recording into place."""
        try:
            try:
                self.stream.flush(timeout_sec=FLUSH_TIMEOUT_S)
            except Exception as error:  # rerun's own error types; its file writer dies on a full disk
                free = shutil.disk_usage(self._tmp.parent).free
                raise L2SError(f"rerun log {self.path}: could not be written (rerun's {type(error).__name__} within "
                               f"{FLUSH_TIMEOUT_S:g} s; {free:,} bytes free on its disk); free space or choose another "
                               "--out, then run again") from None
            self.stream.disconnect()
            publish_file(self._tmp, self.path)
        except BaseException as error:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self._tmp)
            if isinstance(error, OSError):
                raise L2SError(f"rerun log {self.path}: cannot write ({error.strerror})") from None
            raise


class RunRecorder:
    """Logs each step of an ``Explorer`` into a ``Recording`` under ``prefix``.

    ``Explorer.step`` calls ``before_step(explorer)`` before it moves (the candidates, their
    cached scores and the steps they were scored at; with ``log_oracle`` the oracle's scores of
    the same candidates on the same map, which never reach the selector) and ``log_step(state)``
    after. ``every``: log the map at most every k steps (1: whenever it changes). ``owns``: the
    recorder closes or aborts the recording with itself. ``series_colour``: RGB of this run's
    lines in the time series (runs side by side need distinct ones).
    """

    def __init__(self, recording: Recording, explorer, prefix: str = "", every: int = 1, mesh: bool = True,
                 log_oracle: bool = False, owns: bool = False, series_colour=None):
        self.rr = recording.rr
        self.recording = recording
        self.stream = recording.stream
        self.prefix = prefix
        self.world = explorer.world
        self.every = max(1, int(every))
        self.owns = owns
        self.oracle = None
        if log_oracle:
            if explorer.config.utility == ORACLE:
                raise L2SError("--log-oracle: the utility is the oracle already")
            self.oracle = make_utility(ORACLE, **{k: v for k, v in explorer.context.items()
                                                    if k in ("surface_flat", "ray_source")})
        self.surface_count = max(1, len(self.world.surface_flat))
        self.trajectory: list[np.ndarray] = []
        self.map_logger = MapTileLogger(self.world.grid, f"{prefix}world/map")
        spec = self.world.config.camera
        self.factor = max(1, int(np.ceil(spec.width / DEPTH_LOG_WIDTH)))
        self.max_range = float(self.world.map.sensor_model.max_range)
        self._before: dict = {}
        self._log_static(mesh)
        if series_colour is not None:
            label = prefix.rstrip("/") or explorer.config.utility
            for name in PLOTS + (ORACLE_PLOTS if self.oracle is not None else ()):
                self.stream.log(f"{prefix}plots/{name}", self.rr.SeriesLines(colors=[series_colour], names=[label]),
                                static=True)

    def _log_static(self, mesh: bool) -> None:
        rr, log = self.rr, self.stream.log
        log(f"{self.prefix}world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        spec = self.world.config.camera
        width, height = spec.width // self.factor, spec.height // self.factor
        intrinsics = spec.intrinsics() / self.factor
        intrinsics[2, 2] = 1.0
        log(f"{self.prefix}world/camera", rr.Pinhole(image_from_camera=intrinsics, width=width, height=height,
                                                     camera_xyz=rr.ViewCoordinates.RDF,
                                                     image_plane_distance=1.0), static=True)
        log("legend", rr.TextDocument(legend_markdown(self.max_range, self.oracle is not None),
                                      media_type=rr.MediaType.MARKDOWN), static=True)
        if not mesh:
            return
        for entity, group, colour in (("scene", 1, SCENE_COLOUR), ("ground", 0, GROUND_COLOUR)):
            vertices, faces = scene_mesh(self.world.model, group)
            if 0 < len(faces) <= MESH_FACE_LIMIT:
                log(f"{self.prefix}world/{entity}", rr.Mesh3D(vertex_positions=vertices, triangle_indices=faces,
                                                             albedo_factor=colour), static=True)

    def _downsample(self, image: np.ndarray) -> np.ndarray:
        """Every ``factor``-th pixel from the middle of each block, cropped to the logged Pinhole."""
        spec, f = self.world.config.camera, self.factor
        return image[f // 2::f, f // 2::f][: spec.height // f, : spec.width // f]

    def before_step(self, explorer) -> None:
        """Remember the candidates as the selector saw them (and the oracle's view of them)."""
        active = explorer.candidate_set.active()
        poses = explorer.candidate_set.poses(active)
        self._before = {"poses": poses, "scores": explorer.candidate_scores(),
                        "scored_at": explorer.candidate_set.scored_at[active].copy()}
        if self.oracle is not None:
            self._before["oracle"] = self.oracle.score(explorer.map, poses)

    def log_step(self, state) -> None:
        rr, log = self.rr, self.stream.log
        p = self.prefix
        self.stream.set_time("step", sequence=int(state.t))
        pose = np.asarray(state.pose, dtype=np.float64)
        log(f"{p}world/camera", rr.Transform3D(translation=pose[:3], mat3x3=camera_rotation(*pose[3:6])))
        if state.frame is not None:
            depth = np.nan_to_num(self._downsample(state.frame.planar), nan=0.0)
            log(f"{p}world/camera/depth", rr.DepthImage(np.clip(depth * DEPTH_UNITS_PER_M, 0, 65535).astype(np.uint16),
                                                        meter=DEPTH_UNITS_PER_M, colormap="turbo",
                                                        depth_range=[0.0, DEPTH_RANGE_M * DEPTH_UNITS_PER_M]))
        if state.stereo_pair is not None:
            for side, image in zip(("left", "right"), state.stereo_pair):
                log(f"{p}world/camera/{side}_rgb", rr.Image(self._downsample(image)))
        chosen_score = self._log_candidates(state)
        log(f"{p}world/chosen", rr.Arrows3D(origins=pose[None, :3],
                                            vectors=view_directions(pose[None]) * ARROW_LENGTH_M * 1.5,
                                            colors=[CHOSEN_COLOUR], radii=0.12, labels=[f"chosen, step {state.t}"],
                                            show_labels=True))
        if self.world.dynamics is not None:
            self._log_actors(state.t)
        self.trajectory.append(pose[:3])
        if len(self.trajectory) > 1:
            log(f"{p}world/trajectory", rr.LineStrips3D([np.asarray(self.trajectory)], colors=[TRAJECTORY_COLOUR]))
        log(f"{p}plots/obs_surf", rr.Scalars(float(state.obs_surf)))
        log(f"{p}plots/coverage_percent", rr.Scalars(100.0 * float(state.obs_surf) / self.surface_count))
        log(f"{p}plots/candidates", rr.Scalars(float(len(state.candidates))))
        if np.isfinite(chosen_score):
            log(f"{p}plots/chosen_score", rr.Scalars(chosen_score))
        if state.t % self.every == 0:
            self.map_logger.log(self.stream, state.map)

    def _log_actors(self, step: int) -> None:
        """The moving actors as boxes where the step's measurement saw them (``world/actors``)."""
        actors = self.world.dynamics.actors
        positions, quats = actors.poses(actors.time_of_step(step))
        kinds = [actor.kind for actor in actors.actors]
        self.stream.log(f"{self.prefix}world/actors", self.rr.Boxes3D(
            centers=positions, half_sizes=actors.half_sizes(), quaternions=quats[:, [1, 2, 3, 0]],
            colors=[ACTOR_COLOURS[kind][:3] for kind in kinds], labels=kinds))

    def _log_candidates(self, state) -> float:
        """Log the candidates (with what hovering shows) and the step's text; returns the chosen score."""
        rr, log, p = self.rr, self.stream.log, self.prefix
        before = self._before
        poses, scores = before.get("poses", state.candidates), before.get("scores", state.scores)
        chosen = int(state.chosen)
        scored_at = before.get("scored_at", np.full(len(poses), -1))
        chosen_score = float(scores[chosen]) if len(scores) else float("nan")
        values = {"score": scores, "rank": ranks(scores), "yaw_deg": poses[:, 3], "scored_at_step": scored_at}
        info = [f"**step {state.t}**: {len(poses)} candidates, chosen #{chosen} "
                f"(score {chosen_score:.4g}, rank {values['rank'][chosen]}, yaw {poses[chosen, 3]:.0f} deg)"]
        finite = np.isfinite(scores)
        if finite.any():
            info.append(f"colour scale this step: {scores[finite].min():.4g} (dark purple) to "
                        f"{scores[finite].max():.4g} (yellow); {int((~finite).sum())} never scored (grey)")
        oracle = before.get("oracle")
        if oracle is not None:
            values |= {"oracle_score": oracle, "oracle_rank": ranks(oracle)}
            log(f"{p}plots/oracle/chosen", rr.Scalars(float(oracle[chosen])))
            log(f"{p}plots/oracle/best", rr.Scalars(float(oracle.max())))
            rho = spearman_rho(scores[finite], oracle[finite])
            if rho is not None:
                log(f"{p}plots/oracle/spearman_rho", rr.Scalars(rho))
            info.append(f"oracle: chosen {oracle[chosen]:.4g}, best {oracle.max():.4g}, rank of the chosen "
                        f"{values['oracle_rank'][chosen]}; Spearman rho "
                        f"{'undefined' if rho is None else f'{rho:.3f}'}")
        # line arrows, not Arrows3D: rerun's hover card lists an entity's per-candidate values only
        # when there are at most three of them (here strips, colours and the label)
        log(f"{p}world/candidates",
            rr.LineStrips3D(arrow_strips(poses), colors=score_colours(scores), labels=hover_labels(values),
                            radii=CANDIDATE_RADIUS_M, show_labels=False))
        log(f"{p}world/candidates/values",
            rr.AnyValues(**{key: np.asarray(value, dtype=np.int32 if key in INTEGER_VALUES else np.float32)
                            for key, value in values.items()}))
        log(f"{p}step_info", rr.TextDocument("\n\n".join(info), media_type=rr.MediaType.MARKDOWN))
        self._before = {}
        return chosen_score

    def abort(self) -> None:
        if self.owns:
            self.recording.abort()

    def close(self) -> None:
        if self.owns:
            self.recording.close()


def spearman_rho(a: np.ndarray, b: np.ndarray) -> float | None:
    """Spearman's rank correlation of two score vectors; None when undefined (< 2 or constant)."""
    if len(a) < 2 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    return float(spearmanr(a, b).statistic)


def record_run(path, explorer, every: int = 1, mesh: bool = True, log_oracle: bool = False) -> RunRecorder:
    """A recorder writing ``explorer``'s run alone to ``path`` with the one-run blueprint."""
    recording = Recording(path, recording_name(explorer.config), run_blueprint(explorer.scene, oracle=log_oracle))
    try:
        return RunRecorder(recording, explorer, every=every, mesh=mesh, log_oracle=log_oracle, owns=True)
    except BaseException:
        recording.abort()
        raise
