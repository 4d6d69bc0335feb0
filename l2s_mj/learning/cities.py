"""Training cities and the declared evaluation split: datagen over many cities (issue 16).

``EVALUATION_SCENES`` never enter training data: one OSM city more than the required one and the
three 200 m procedural cities of the ``medium`` benchmark. ``train`` refuses a dataset whose scene
is one of them, by name, by generator settings (style, seed, size: a procedural city rebuilt under
another name) or by content (``starts.scene_fingerprint`` against the built evaluation scenes).

A cities run (``l2s datagen-cities``, a TOML file such as ``eval/configs/cities_1m.toml``) draws
``per_style`` new layouts of every procedural style from randomised generator seeds (31-bit,
from the run's seed), adds the listed catalogue and OSM training scenes, builds the new layouts
into ``OUT/scenes/NAME`` and generates each city's share of the samples into ``OUT/data/NAME``
(one ordinary dataset folder per city, through ``run_datagen``: the same pool or Ray cluster,
the same resume and per-seed determinism; a rerun with more samples grows every city's folder). ``l2s train --data OUT/data/*`` trains on the mix.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from l2s_mj.episode import MAX_SEED, MAX_STEPS
from l2s_mj.errors import L2SError, check_float, check_int
from l2s_mj.geometry import CameraSpec
from l2s_mj.io import atomic_write_text, output_dir, read_toml, relative_path
from l2s_mj.learning.datagen import DatagenConfig, run_datagen, scene_identity
from l2s_mj.scenes import SCENES_ROOT, load_scene, read_scene
from l2s_mj.scenes.build import MIN_SCENE_SIZE, build_recipe
from l2s_mj.scenes.catalogue import SOURCES, scene_recipe, seeded, source_defaults
from l2s_mj.scenes.osm import OSM_SCENES
from l2s_mj.starts import scene_fingerprint

EVALUATION_SCENES = ("osm_munich", "osm_sanfrancisco", "washington1", "paris", "neighborhood")
HELDOUT_SEED = 100  # the held-out sets' datagen seed: training data is generated from other seeds
TRAINING_CITY = "washington2"  # the training city, of which a held-out set gives fresh episodes
TRAINING_STYLES = ("washington2", "washington1", "paris", "sanfrancisco", "neighborhood")  # default and
# paris_small are the washington2 and paris generators at 80 m and 90 m
STYLES = (*TRAINING_STYLES, "terrain_medium")  # what new layouts may be drawn of: the city styles (the
# default) and natural terrain, whose rolling ground is not surface (as a hilly city's streets are not)
SCENES_DIR = "scenes"
DATA_DIR = "data"
CITIES_FILE = "cities.json"
MAX_CITIES = 1000
PROCEDURAL_NAMES = tuple(name for name in SOURCES if seeded(name))  # the catalogue's seeded scenes


def heldout_scenes() -> tuple[str, ...]:
    """The scenes with a held-out set: a fresh set of the training city, then every evaluation scene."""
    return (TRAINING_CITY, *EVALUATION_SCENES)


def heldout_sets(out: Path, episodes: int, steps: int, camera: CameraSpec, workers: int = 1,
                 scenes: tuple[str, ...] | None = None, forward_shift: float = 0.0) -> dict[str, Path]:
    """Each scene's held-out set (default ``heldout_scenes()``), generated or finished into a folder of
    ``out`` named by what decides its samples: ``episodes`` oracle episodes of ``steps`` steps at
    ``HELDOUT_SEED``; same arguments, same samples."""
    folders = {}
    for scene in scenes or heldout_scenes():
        name = f"{scene}-s{HELDOUT_SEED}-e{episodes}-t{steps}-{camera.width}x{camera.height}"
        folder = Path(out) / (name + (f"-shift{forward_shift:g}" if forward_shift else ""))
        config = DatagenConfig(scene=scene, samples=10**9, steps=steps, seed=HELDOUT_SEED, max_episodes=episodes,
                               camera=camera, forward_shift=forward_shift)
        run_datagen(config, folder, workers=workers, progress=False)
        folders[scene] = folder
    return folders


def city_seed(base_seed: int, style: str, index: int) -> int:
    """The generator seed of the ``index``-th new layout of ``style`` in a run seeded ``base_seed``
    (a style's salt is its place in ``STYLES``: styles are only ever appended)."""
    salt = STYLES.index(style)
    return int(np.random.SeedSequence([int(base_seed), salt, int(index), 0x43495459]).generate_state(1)[0] >> 1)


def _generator_defaults(name: str) -> tuple[int, float]:
    """(seed, size) of a catalogue procedural scene: its generator's defaults."""
    defaults = source_defaults(name)
    return int(defaults["seed"]), float(defaults["size"])


def _evaluation_fingerprints() -> dict[str, str]:
    """Fingerprints of the evaluation scenes that are built (none is built for this check)."""
    found = {}
    for name in EVALUATION_SCENES:
        if (SCENES_ROOT / name / "scene.json").is_file():
            found[scene_fingerprint(read_scene(SCENES_ROOT / name))] = name
    return found


def check_training_scene(identity: dict, what: str, fingerprints: dict | None = None) -> None:
    """Refuse (one L2SError line) a training scene that is an evaluation scene: by name, by
    generator settings or by content (``fingerprints``: fingerprint -> evaluation scene)."""
    name = identity.get("name")
    match = (name, "is") if name in EVALUATION_SCENES else None
    for held_out in EVALUATION_SCENES:
        if match is None and held_out in SOURCES and seeded(held_out) and identity.get("generator") == held_out and \
                (identity.get("seed"), identity.get("size")) == _generator_defaults(held_out):
            match = (held_out, "has the generator, seed and size of")
    if match is None and identity.get("fingerprint") in (fingerprints or {}):
        match = (fingerprints[identity["fingerprint"]], "has the contents of")
    if match is not None:
        raise L2SError(f"{what}: scene {name!r} {match[1]} the evaluation scene {match[0]!r}; evaluation scenes "
                       f"({', '.join(EVALUATION_SCENES)}) never enter training data")


def check_training_datasets(manifests) -> None:
    """Refuse training datasets generated on an evaluation scene (their manifests' scene identity)."""
    fingerprints = _evaluation_fingerprints()
    for manifest in manifests:
        identity = manifest.scene or {"name": manifest.generator.get("scene")}
        check_training_scene(identity, f"train: dataset {manifest.root}", fingerprints)


@dataclass
class CitiesConfig:
    """A many-city datagen run: which cities, and the datagen settings every city shares."""

    samples: int
    styles: tuple = TRAINING_STYLES
    per_style: int = 3
    size: float = 200.0
    seed: int = 0
    catalogue: tuple = ("washington2", "sanfrancisco")
    osm: tuple = ("osm_paris",)
    steps: int = 200
    width: int = CameraSpec.width  # the camera's fields flat, as the TOML's [datagen] table spells them
    height: int = CameraSpec.height
    hfov: float = CameraSpec.hfov_deg
    datagen_seed: int = 0
    forward_shift: float = 0.0
    camera: CameraSpec = field(init=False)

    def __post_init__(self):
        self.samples = check_int(self.samples, "cities: samples", 1)
        self.per_style = check_int(self.per_style, "cities: per_style", 0, MAX_CITIES)
        self.size = check_float(self.size, "cities: size", MIN_SCENE_SIZE, 2000.0)
        self.seed = check_int(self.seed, "cities: seed", 0, MAX_SEED)
        self.datagen_seed = check_int(self.datagen_seed, "cities: datagen_seed", 0, MAX_SEED)
        self.steps = check_int(self.steps, "cities: steps", 0, MAX_STEPS)
        self.styles, self.catalogue, self.osm = tuple(self.styles), tuple(self.catalogue), tuple(self.osm)
        for key, values, known in (("styles", self.styles, STYLES), ("catalogue", self.catalogue,
                                   PROCEDURAL_NAMES), ("osm", self.osm, tuple(OSM_SCENES))):
            for value in values:
                if value not in known:
                    raise L2SError(f"cities: {key} {value!r} is not one of {', '.join(known)}")
        self.camera = CameraSpec(self.width, self.height, self.hfov)
        if not self.cities():
            raise L2SError("cities: no city (per_style 0 and no catalogue or osm scene)")

    @classmethod
    def from_toml(cls, path, **overrides) -> "CitiesConfig":
        path = Path(path)
        raw = read_toml(path, f"cities config {path}", "a cities config is TOML, see eval/configs/cities_small.toml")
        if not isinstance(raw.get("cities"), dict):
            raise L2SError(f"cities config {path}: no [cities] table (is it a bench config? datagen-cities reads "
                           "files like eval/configs/cities_small.toml)")
        known = {f.name for f in fields(cls) if f.init}
        values = {**raw.get("cities", {}), **raw.get("datagen", {})}
        unknown = sorted(set(values) - known)
        if unknown:
            raise L2SError(f"cities config {path}: unknown key(s) {', '.join(unknown)}")
        if "samples" not in values and "samples" not in overrides:
            raise L2SError(f"cities config {path}: no samples")
        return cls(**{**values, **{k: v for k, v in overrides.items() if v is not None}})

    def cities(self) -> list[dict]:
        """The training cities: new layouts (name STYLE_sSEED) first, then catalogue and OSM scenes."""
        new = [{"name": f"{style}_s{city_seed(self.seed, style, i)}", "style": style,
                "seed": city_seed(self.seed, style, i)} for style in self.styles for i in range(self.per_style)]
        return new + [{"name": name} for name in self.catalogue + self.osm]

    def samples_per_city(self) -> int:
        return -(-self.samples // len(self.cities()))

    def to_dict(self) -> dict:
        data = asdict(self)
        data.pop("camera")
        return data


def cities_run(dataset_root) -> Path | None:
    """The cities run folder that holds the dataset folder ``dataset_root`` (OUT/data/NAME), if any."""
    run = Path(dataset_root).parent.parent
    return run if Path(dataset_root).parent.name == DATA_DIR and (run / CITIES_FILE).is_file() else None


def cities_command(run: Path) -> str:
    """The cities TOML of a run (from its ``cities.json``) and the command that regenerates it."""
    settings = json.loads((Path(run) / CITIES_FILE).read_text())["config"]
    lines = ["cat > cities.toml <<'EOF'", "[cities]"]
    lines += [f"{key} = {json.dumps(value)}" for key, value in settings.items()]
    return "\n".join(lines + ["EOF", f"l2s datagen-cities --config cities.toml --out {relative_path(run)}"])


def build_city(city: dict, size: float, scenes_dir: Path) -> Path:
    """The folder of a new layout, built once into ``scenes_dir`` (a catalogue scene: its own folder)."""
    if "style" not in city:
        return Path(load_scene(city["name"]).dir)
    folder = scenes_dir / city["name"]
    if not (folder / "scene.json").is_file():
        recipe = scene_recipe(city["style"], seed=city["seed"], size=size)
        recipe.name = city["name"]
        build_recipe(recipe, folder)
    return folder


def run_cities(config: CitiesConfig, out, workers: int | None = None, ray_address: str | None = None,
               progress: bool = True, scenes_dir=None) -> dict:
    """Build the new layouts (into ``scenes_dir``, default ``out/scenes``; runs may share one) and
    generate every city's share into ``out/data/NAME`` (resumable)."""
    out = Path(out)
    cities = config.cities()
    with output_dir(out, "datagen-cities", files=(CITIES_FILE,), folders=(SCENES_DIR, DATA_DIR),
                    forceable=False) as claim:
        for name in (DATA_DIR, *(() if scenes_dir else (SCENES_DIR,))):
            claim.own_folder(name)
        recorded = out / CITIES_FILE
        settings = json.loads(json.dumps(config.to_dict()))
        if recorded.is_file():
            before = json.loads(recorded.read_text())["config"]
            if {**before, "samples": 0} != {**settings, "samples": 0}:
                raise L2SError(f"datagen-cities {out}: made with other cities settings (see {recorded}; only "
                               "samples may grow); use a new --out")
        atomic_write_text(recorded, json.dumps({"config": settings, "cities": cities}, indent=1) + "\n")
        fingerprints = _evaluation_fingerprints()
        rows = []
        for city in cities:
            folder = build_city(city, config.size, Path(scenes_dir) if scenes_dir else out / SCENES_DIR)
            scene = load_scene(folder if "style" in city else city["name"])
            check_training_scene(scene_identity(scene), f"datagen-cities: city {city['name']}", fingerprints)
            datagen = DatagenConfig(scene=str(folder) if "style" in city else city["name"],
                                    samples=config.samples_per_city(), steps=config.steps, seed=config.datagen_seed,
                                    camera=config.camera, forward_shift=config.forward_shift)
            result = run_datagen(datagen, out / DATA_DIR / city["name"], workers=workers, ray_address=ray_address,
                                 progress=progress)
            rows.append({"city": city["name"], "samples": result.samples, "episodes": result.episodes,
                         "seconds": result.seconds, "samples_per_second_per_core": result.samples_per_second_per_core})
            if progress:
                print(f"datagen-cities: {city['name']}: {result.samples} samples", file=sys.stderr)
    return {"out": str(out), "cities": rows, "samples": sum(row["samples"] for row in rows)}
