"""Scene building: parts -> scene folder (scene.xml, assets/, surface_voxels.npz, scene.json, README.md).

Everything is written into a temporary folder, compiled and checked with MuJoCo there, and
replaces the target only when complete (the target must be absent or this scene's own output,
see ``folders.check_target``).
"""

from __future__ import annotations

import io
import json
import re
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from l2s_mj.errors import L2SError, check_bool, check_float, check_int
from l2s_mj.geometry import CameraSpec, Pose
from l2s_mj.io import atomic_dir
from l2s_mj.scenes import mjcf, voxels
from l2s_mj.scenes.folders import carry_start_manifest, check_target, folder_lock
from l2s_mj.scenes.hulls import MIN_HULL_THICKNESS, collision_hulls, hull_library_versions
from l2s_mj.scenes.mesh import Part, box_projection_uv, obj_text, validate_mesh
from l2s_mj.scenes.rig import GROUND_GROUP, RIG_BODY, RIG_GEOM
from l2s_mj.scenes.textures import png_bytes, sky_texture, texture_image, tile_metres

BUILDER_VERSION = 4
VOXEL_SIZE = 0.4
VOXEL_BUDGET = 150_000_000
MIN_SCENE_SIZE, MAX_SCENE_SIZE = 20.0, 5000.0  # m, the side of a scene's square area
TOP_MARGIN = 10.0
XY_MARGIN = 2.0
GROUND_LAYERS = 2
RIG_CLEARANCE = 1.0
HFIELD_CELL = 1.0
RESERVED_NAMES = frozenset({"ground", "terrain", "terrain_collision", RIG_BODY, RIG_GEOM})
MAX_PART_NAME = 80


@dataclass
class SceneRecipe:
    """What a generator or importer produces: parts plus ground and provenance."""

    name: str
    parts: list[Part]
    area_min: np.ndarray
    area_max: np.ndarray
    ground_z: float = 0.0
    terrain: Part | None = None
    seed: int = 0
    source: str = ""
    licence: str = ""
    description: str = ""
    options: dict = field(default_factory=dict)
    repairs: list[str] = field(default_factory=list)


@dataclass
class BuildOptions:
    voxel_size: float = VOXEL_SIZE
    voxel_budget: int = VOXEL_BUDGET
    top_margin: float = TOP_MARGIN
    max_height: float | None = None
    include_ground: bool = False
    camera: CameraSpec = field(default_factory=CameraSpec)
    hull_time_limit: float | None = None
    workers: int = 2

    def __post_init__(self):
        check_float(self.voxel_size, "--voxel-size", 0.0, open_low=True)
        check_int(self.voxel_budget, "--voxel-budget", 1)
        check_float(self.top_margin, "--top-margin", 0.0)
        if self.max_height is not None:
            check_float(self.max_height, "--max-height", 0.0, open_low=True)
        check_bool(self.include_ground, "--include-ground")
        if self.hull_time_limit is not None:
            check_float(self.hull_time_limit, "--hull-time-limit", 0.0, open_low=True)
        check_int(self.workers, "build workers", 1)

    def check_area(self, name: str, side_m: float) -> None:
        """Refuse (before anything is generated) a square area of ``side_m`` whose ground layer alone
        holds more voxels than the budget."""
        columns = (side_m / self.voxel_size) ** 2
        if columns > self.voxel_budget:
            raise L2SError(f"scene {name}: a {side_m:g} m square needs at least {_count(columns)} voxels at "
                           f"{self.voxel_size:g} m, which exceeds the voxel budget {self.voxel_budget:,}; lower "
                           "--size (or raise --voxel-size or --voxel-budget)")


def npz_bytes(arrays: dict) -> bytes:
    """An .npz archive with fixed timestamps, so equal arrays give equal bytes."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, array in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            payload = io.BytesIO()
            np.lib.format.write_array(payload, np.asarray(array), allow_pickle=False)
            archive.writestr(info, payload.getvalue())
    return buffer.getvalue()


def _safe_names(parts: list[Part], hull_counts: list[int]) -> list[str]:
    """MJCF names per part: letters, digits and '_', unique among the parts, their hulls
    (``NAME_hullK``) and the ground's and the rig's names."""
    names, used = [], set(RESERVED_NAMES)
    for part, count in zip(parts, hull_counts):
        base = re.sub(r"[^A-Za-z0-9_]+", "_", part.name).strip("_")[:MAX_PART_NAME] or "part"
        name, k = base, 1
        while name in used or any(f"{name}_hull{j}" in used for j in range(count)):
            name, k = f"{base}_{k}", k + 1
        used |= {name, *(f"{name}_hull{j}" for j in range(count))}
        names.append(name)
    return names


def _visual_mesh(part: Part) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """(vertices, faces, uv, split) of a part's visual OBJ: double-sided faces also wound the other
    way (with their own vertices), and at least the 4 vertices that MuJoCo needs (a lone triangle
    is split in four, and ``split`` says so)."""
    if part.uv is not None:
        vertices, faces, uv = part.vertices, part.faces, part.uv
    else:
        vertices, faces, uv = box_projection_uv(part.vertices, part.faces, tile_metres(part.material))
    if part.double_sided is not None and part.double_sided.any():
        back = faces[part.double_sided]
        used, inverse = np.unique(back.reshape(-1), return_inverse=True)
        faces = np.concatenate([faces, len(vertices) + inverse.reshape(-1, 3)[:, ::-1]])
        vertices, uv = np.concatenate([vertices, vertices[used]]), np.concatenate([uv, uv[used]])
    if len(vertices) < 4:
        tri = vertices[faces[0]]
        vertices = np.concatenate([tri, (tri + np.roll(tri, -1, axis=0)) / 2])
        uv = np.concatenate([uv[faces[0]], (uv[faces[0]] + np.roll(uv[faces[0]], -1, axis=0)) / 2])
        faces = np.array([[0, 3, 5], [3, 1, 4], [5, 4, 2], [3, 4, 5]])
        return vertices, faces, uv, True
    return vertices, faces, uv, False


@dataclass
class GridLayout:
    origin: np.ndarray
    shape: np.ndarray
    bounds_min: np.ndarray
    bounds_max: np.ndarray
    truncated: bool


def _count(value: float) -> str:
    return f"{value:,.0f}" if value < 1e12 else f"{value:.2e}"


def grid_layout(recipe: SceneRecipe, options: BuildOptions, ground_low: float, ground_high: float) -> GridLayout:
    r = options.voxel_size
    if not np.isfinite(r) or r <= 0:
        raise L2SError(f"scene {recipe.name}: voxel size must be positive, got {r}")
    if not np.isfinite(options.top_margin) or options.top_margin < 0:
        raise L2SError(f"scene {recipe.name}: top margin must be >= 0 m, got {options.top_margin}")
    if options.max_height is not None and not (np.isfinite(options.max_height) and options.max_height > 0):
        raise L2SError(f"scene {recipe.name}: max height must be positive, got {options.max_height}")
    tops = [p.vertices[:, 2].max() for p in recipe.parts]
    top = max(tops + [ground_high]) + options.top_margin
    truncated = options.max_height is not None and top > ground_low + options.max_height
    if truncated:
        top = ground_low + options.max_height
    low_xy = np.floor((np.asarray(recipe.area_min, float) - XY_MARGIN) / r) * r
    high_xy = np.ceil((np.asarray(recipe.area_max, float) + XY_MARGIN) / r) * r
    z0 = np.floor(ground_low / r) * r - GROUND_LAYERS * r
    origin = np.array([low_xy[0], low_xy[1], z0])
    sides = np.array([np.round((high_xy[0] - low_xy[0]) / r), np.round((high_xy[1] - low_xy[1]) / r),
                      np.ceil((top - z0) / r)])
    total = float(np.prod(sides))
    if not np.isfinite(total) or total > options.voxel_budget:
        raise L2SError(
            f"scene {recipe.name}: grid {' x '.join(map(_count, sides))} = {_count(total)} voxels exceeds "
            f"the voxel budget {options.voxel_budget:,} (use a smaller area, --crop, --max-height or a larger "
            "--voxel-budget)")
    shape = sides.astype(np.int64)
    grid_top = z0 + shape[2] * r
    bounds_min = np.array([recipe.area_min[0], recipe.area_min[1], ground_low + RIG_CLEARANCE + 0.5])
    bounds_max = np.array([recipe.area_max[0], recipe.area_max[1], grid_top - RIG_CLEARANCE])
    if bounds_max[2] <= bounds_min[2]:
        raise L2SError(f"scene {recipe.name}: grid too low for the camera (top {grid_top:.1f} m)")
    return GridLayout(origin, shape, bounds_min, bounds_max, bool(truncated))


def _voxelise(recipe: SceneRecipe, layout: GridLayout, r: float):
    """(part surface grid, ground surface grid without what parts enclose, solid occupancy grid)."""
    origin, shape = layout.origin, layout.shape
    if recipe.terrain is not None:
        heights = voxels.height_map(recipe.terrain.triangles, origin, shape[0], shape[1], r)
        ground_surface = voxels.surface_grid(recipe.terrain.triangles, origin, shape, r)
    else:
        heights = np.full((shape[0], shape[1]), recipe.ground_z)
        ground_surface = np.zeros(tuple(shape), dtype=bool)
        layer = int(np.floor((recipe.ground_z + voxels.NUDGE - origin[2]) / r))
        ground_surface[:, :, layer] = True
    below = voxels.below_ground(heights, origin, shape[2], r)
    solid = np.zeros(tuple(shape), dtype=bool)
    surface = np.zeros(tuple(shape), dtype=bool)
    for part in recipe.parts:
        lo = np.floor((part.vertices.min(axis=0) - origin) / r).astype(int) - 1
        hi = np.floor((part.vertices.max(axis=0) - origin) / r).astype(int) + 2
        lo = np.maximum(lo, 0)
        lo[2] = 0
        hi = np.minimum(hi, shape)
        if np.any(hi <= lo):
            continue
        window = tuple(slice(a, b) for a, b in zip(lo, hi))
        local = voxels.surface_grid(part.triangles, origin + lo * r, hi - lo, r)
        surface[window] |= local
        solid[window] |= voxels.solid_fill(local, below[window] | ground_surface[window])
    return surface, ground_surface & ~(solid & ~surface), below | ground_surface | solid


def _hfield(recipe: SceneRecipe):
    """Terrain height field (collision): binary file bytes and the ground dict for the MJCF."""
    lo = np.asarray(recipe.area_min, float) - XY_MARGIN
    ncol, nrow = (np.ceil((np.asarray(recipe.area_max, float) + XY_MARGIN - lo) / HFIELD_CELL).astype(int) + 1)
    hi = lo + (np.array([ncol, nrow]) - 1) * HFIELD_CELL
    heights = voxels.height_map(recipe.terrain.triangles, [*(lo - HFIELD_CELL / 2), 0.0], ncol, nrow, HFIELD_CELL)
    base, top = float(heights.min()), float(heights.max())
    elevation = max(top - base, 1e-3)
    normalised = ((heights.T - base) / elevation).astype(np.float32)
    data = np.array([nrow, ncol], dtype=np.int32).tobytes() + normalised.tobytes()
    ground = {"type": "hfield", "file": "terrain.hfield", "size": [(hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2, elevation, 1.0],
              "pos": [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, base]}
    return data, ground


def _repairs_section(recipe: SceneRecipe, counts: dict) -> str:
    """README lines on what the import or the build repaired or dropped (empty when nothing)."""
    lines = list(recipe.repairs)
    if counts["dropped_degenerate_faces"]:
        lines.append(f"{counts['dropped_degenerate_faces']:,} zero-area face(s) dropped")
    if counts["split_single_triangles"]:
        lines.append(f"{counts['split_single_triangles']:,} single-triangle visual mesh(es) split in four (MuJoCo needs 4 vertices)")
    if counts["thickened_hulls"]:
        lines.append(f"{counts['thickened_hulls']:,} flat collision hull(s) thickened to {MIN_HULL_THICKNESS * 100:g} cm")
    if counts["dropped_hulls"]:
        lines.append(f"{counts['dropped_hulls']:,} collision hull(s) smaller than {MIN_HULL_THICKNESS * 100:g} cm dropped")
    if not lines:
        return ""
    return "\n## Repairs\n" + "".join(f"- {line}\n" for line in lines)


def _readme(recipe: SceneRecipe, counts: dict, layout: GridLayout, options: BuildOptions) -> str:
    size = np.asarray(recipe.area_max) - np.asarray(recipe.area_min)
    ground = "terrain mesh (height field for collision)" if recipe.terrain is not None else f"plane at z = {recipe.ground_z:g} m"
    return f"""# {recipe.name}

{recipe.description}

## Overview
| | |
| --- | --- |
| area | {size[0]:.0f} m x {size[1]:.0f} m |
| parts | {counts["parts"]} |
| collision hulls | {counts["hulls"]} |
| surface voxels ({options.voxel_size:g} m) | {counts["surface_voxels"]:,} |
| grid | {layout.shape[0]} x {layout.shape[1]} x {layout.shape[2]} |
| ground | {ground} |
| seed | {recipe.seed} |

## Source
{recipe.source}
{_repairs_section(recipe, counts)}
## Files
- `scene.xml`: MJCF (MuJoCo): ground (group 0), visual meshes (group 1, the original triangles),
  collision hulls (group 3), and the free-floating camera rig `rig` (depth camera and 0.5 m stereo pair).
- `assets/`: visual meshes (OBJ with texture coordinates) and procedural textures (PNG).
- `surface_voxels.npz`: ground-truth surface voxels and the solid occupancy grid.
- `scene.json`: grid, explorable bounds, counts, provenance, build time.

The files above are generated by `l2s scenes build` (or `l2s scenes import`) and git-ignored;
this README and `recipe.json` are committed.

## License
{recipe.licence}
"""


def build_recipe(recipe: SceneRecipe, out_dir, options: BuildOptions | None = None, cache_dir=None,
                 force: bool = False, replace_same: bool = True, progress=None) -> Path:
    """Write the scene folder for ``recipe`` at ``out_dir`` (atomically, after a MuJoCo check) and
    return it. ``out_dir`` must be absent, empty or this scene's own earlier output (with
    ``replace_same``), else ``force`` is needed; ``progress(text)`` reports the steps."""
    options = options or BuildOptions()
    out_dir = Path(out_dir)
    cache_dir = Path(cache_dir) if cache_dir is not None else out_dir.parent / ".cache" / "hulls"
    generator = recipe.options.get("generator", recipe.name)
    check_target(out_dir, recipe.name, generator, force, replace_same)
    with folder_lock(out_dir, wait=False):
        check_target(out_dir, recipe.name, generator, force, replace_same)
        try:
            return _build(recipe, out_dir, options, cache_dir, progress or (lambda text: None))
        except OSError as error:
            raise L2SError(f"scene {recipe.name}: cannot write {error.filename or out_dir} ({error.strerror})") from None


def _build(recipe: SceneRecipe, out_dir: Path, options: BuildOptions, cache_dir: Path, progress) -> Path:
    started = time.perf_counter()
    if not recipe.parts:
        raise L2SError(f"scene {recipe.name}: no parts to build")
    dropped = 0
    for part in recipe.parts + ([recipe.terrain] if recipe.terrain is not None else []):
        part.vertices, part.faces, keep = validate_mesh(f"scene {recipe.name}: part {part.name}", part.vertices, part.faces)
        if part.double_sided is not None:
            part.double_sided = part.double_sided[keep]
        dropped += int((~keep).sum())
    r = options.voxel_size
    if recipe.terrain is not None:
        ground_low, ground_high = recipe.terrain.vertices[:, 2].min(), recipe.terrain.vertices[:, 2].max()
    else:
        ground_low = ground_high = recipe.ground_z
    layout = grid_layout(recipe, options, float(ground_low), float(ground_high))
    triangles = sum(len(p.faces) for p in recipe.parts)
    progress(f"scene {recipe.name}: {len(recipe.parts):,} parts, {triangles:,} triangles; collision hulls")
    report = collision_hulls(recipe.parts, cache_dir, options.workers, options.hull_time_limit, progress)
    progress(f"scene {recipe.name}: {sum(map(len, report.hulls)):,} hulls; voxelising a "
             f"{layout.shape[0]} x {layout.shape[1]} x {layout.shape[2]} grid")
    surface, ground_surface, occupied = _voxelise(recipe, layout, r)
    surface_all = surface | ground_surface if options.include_ground else surface
    surface_voxels = np.argwhere(surface_all).astype(np.int32)
    ground_voxels = np.argwhere(ground_surface).astype(np.int32)
    names = _safe_names(recipe.parts, [len(h) for h in report.hulls])
    materials = sorted({p.material for p in recipe.parts} | {"ground"})
    visuals, hull_entries, part_rows, owner = [], [], [], {}
    progress(f"scene {recipe.name}: writing {out_dir}")
    with atomic_dir(out_dir) as tmp:
        assets = tmp / "assets"
        assets.mkdir()
        for material in materials:
            (assets / f"{material}.png").write_bytes(png_bytes(texture_image(material, recipe.seed)))
        (assets / f"{mjcf.SKY_TEXTURE}.png").write_bytes(png_bytes(sky_texture(recipe.seed)))
        split_triangles = 0
        for name, part, hulls in zip(names, recipe.parts, report.hulls):
            vertices, faces, uv, split = _visual_mesh(part)
            split_triangles += split
            (assets / f"{name}.obj").write_text(obj_text(vertices, faces, uv))
            visuals.append(mjcf.VisualGeom(name, f"{name}.obj", part.material))
            hull_entries += [(f"{name}_hull{k}", h) for k, h in enumerate(hulls)]
            owner.update({name: part.name, **{f"{name}_hull{k}": part.name for k in range(len(hulls))}})
            part_rows.append({"name": name, "kind": part.kind, "mesh": f"assets/{name}.obj", "hulls": len(hulls),
                              "triangles": len(part.faces)})
        if recipe.terrain is not None:
            vertices, faces, uv = box_projection_uv(recipe.terrain.vertices, recipe.terrain.faces, tile_metres("ground"))
            (assets / "terrain.obj").write_text(obj_text(vertices, faces, uv))
            visuals.append(mjcf.VisualGeom("terrain", "terrain.obj", "ground", group=GROUND_GROUP))
            hfield_bytes, ground = _hfield(recipe)
            (assets / "terrain.hfield").write_bytes(hfield_bytes)
        else:
            centre = (layout.origin[:2] + (layout.origin[:2] + layout.shape[:2] * r)) / 2
            ground = {"type": "plane", "z": recipe.ground_z, "centre": centre,
                      "half_size": layout.shape[:2] * r / 2 + 50.0}
        grid_size = layout.shape * r
        extent = float(np.linalg.norm(grid_size))
        centre = layout.origin + grid_size / 2
        rig_pose = Pose(*((layout.bounds_min[:2] + layout.bounds_max[:2]) / 2), float(layout.bounds_max[2]))
        xml = mjcf.scene_xml(recipe.name, materials, visuals, hull_entries, ground, extent, centre, rig_pose, options.camera)
        (tmp / "scene.xml").write_text(xml)
        (tmp / "surface_voxels.npz").write_bytes(npz_bytes({
            "surface_voxels": surface_voxels, "ground_voxels": ground_voxels,
            "occupied_bits": np.packbits(occupied.reshape(-1)), "grid_shape": layout.shape.astype(np.int64),
            "grid_origin": layout.origin, "voxel_size": np.float64(r),
        }))
        counts = {"parts": len(recipe.parts), "hulls": len(hull_entries), "triangles": int(triangles),
                  "surface_voxels": int(len(surface_voxels)), "ground_voxels": int(len(ground_voxels)),
                  "occupied_voxels": int(occupied.sum()), "coacd_parts": report.coacd_parts, "prism_parts": report.prism_parts,
                  "cached_hull_parts": report.cached_parts, "fallback_hull_parts": report.fallback_parts,
                  "thickened_hulls": report.thickened_hulls, "dropped_hulls": report.dropped_hulls,
                  "dropped_degenerate_faces": dropped, "split_single_triangles": int(split_triangles)}
        meta = {
            "name": recipe.name, "builder_version": BUILDER_VERSION, "seed": recipe.seed, "source": recipe.source, "licence": recipe.licence,
            "voxel_size": r, "grid_origin": layout.origin.tolist(), "grid_shape": layout.shape.tolist(),
            "bounds_min": layout.bounds_min.tolist(), "bounds_max": layout.bounds_max.tolist(),
            "area_min": list(map(float, recipe.area_min)), "area_max": list(map(float, recipe.area_max)),
            "ground": "terrain" if recipe.terrain is not None else "plane", "ground_z": float(recipe.ground_z),
            "surface_includes_ground": options.include_ground, "grid_truncated": layout.truncated,
            "camera": {"width": options.camera.width, "height": options.camera.height, "hfov_deg": options.camera.hfov_deg},
            "counts": counts, "hull_libraries": hull_library_versions(), "options": recipe.options, "repairs": recipe.repairs,
            "parts": part_rows,
            "build_time_s": round(time.perf_counter() - started, 3),
        }
        (tmp / "scene.json").write_text(json.dumps(meta, indent=1) + "\n")
        (tmp / "README.md").write_text(_readme(recipe, counts, layout, options))
        (tmp / "recipe.json").write_text(json.dumps({"name": recipe.name, "seed": recipe.seed, **recipe.options}, indent=1, sort_keys=True) + "\n")
        progress(f"scene {recipe.name}: checking it with MuJoCo (compile, collision query, one frame)")
        _check_loads(recipe.name, tmp / "scene.xml", options.camera, owner)
        carry_start_manifest(out_dir, tmp)
    return out_dir


def _check_loads(scene: str, xml_path: Path, camera: CameraSpec, owner: dict) -> None:
    """``mjcf.check_model`` with MuJoCo's error as one line naming the part it is about."""
    try:
        mjcf.check_model(xml_path, camera)
    except ValueError as error:
        text = str(error)
        element = re.search(r"Element name '([^']*)'", text)
        reason = text.splitlines()[0].removeprefix("Error: ") if text else type(error).__name__
        where = f"part {owner[element.group(1)]!r}" if element and element.group(1) in owner else "scene.xml"
        raise L2SError(f"scene {scene}: MuJoCo cannot load {where}: {reason}") from None
