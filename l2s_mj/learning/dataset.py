"""Sharded oracle datasets on disk (HDF5): one shard per episode, plus a JSON manifest.

A dataset folder holds ``manifest.json`` and ``shards/*.h5``. A shard stores one episode's
samples: ``inputs`` [N, C, D, H, W] float16 (chunked, gzip + shuffle), ``targets`` [N] float32
(the oracle score), and per sample ``scene``, ``episode``, ``step``, ``pose`` [N, 6], ``obs_surf``.
Shards are written to a temporary name and renamed when complete; the manifest (rewritten
atomically) lists finished shards and the map configuration, and records a shard's name under
``writing`` before it is written. A shard that was renamed but not yet listed (a kill between the
two) is adopted on the next open, so no episode is lost or duplicated. Files in ``shards/`` that the
manifest never recorded are left alone.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import shutil
import sys
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.io import atomic_write_text, file_sha256

MANIFEST = "manifest.json"
SHARD_DIR = "shards"
DATASET_FORMAT = "l2s-dataset"
DATASET_VERSION = 1
CHUNK_SAMPLES = 64
SAMPLE_FIELDS = ("inputs", "targets", "scene", "episode", "step", "pose", "obs_surf")


@dataclass
class EpisodeSamples:
    """All samples of one datagen episode, in memory (one shard's worth)."""

    scene: str
    episode: int
    inputs: np.ndarray  # [N, C, D, H, W] float16
    targets: np.ndarray  # [N] float32
    step: np.ndarray  # [N] int32
    pose: np.ndarray  # [N, 6] float32
    obs_surf: np.ndarray  # [N] float32
    seconds: float = 0.0

    def __len__(self) -> int:
        return len(self.targets)


def episode_key(scene: str, episode: int) -> str:
    return f"{scene}-{int(episode):06d}"


def shard_name(scene: str, episode: int) -> str:
    return f"{episode_key(scene, episode)}.h5"


SHARD_TEMP = re.compile(r"^\..+-\d{6}\.h5\..+\.tmp$")  # write_shard's temporary names


SHARD_OVERHEAD_BYTES = 1 << 20  # HDF5's headers, B-trees and chunk index, with room to spare


def shard_bytes_bound(samples: EpisodeSamples) -> int:
    """An upper bound of a shard's size: its arrays uncompressed (inputs as float16) plus HDF5's overhead."""
    count = len(samples)
    return int(samples.inputs.size * 2 + count * (4 + 64 + 8 + 4) + samples.pose.size * 4 + samples.obs_surf.size * 4
               + SHARD_OVERHEAD_BYTES)


def write_shard(out_dir, samples: EpisodeSamples) -> dict:
    """Write ``samples`` to ``out_dir/shards/`` atomically; returns the shard's manifest entry."""
    import h5py  # h5py: only where dataset shards are read or written

    shard_dir = Path(out_dir) / SHARD_DIR
    shard_dir.mkdir(parents=True, exist_ok=True)
    name = shard_name(samples.scene, samples.episode)
    count = len(samples)
    needed = shard_bytes_bound(samples)
    free = shutil.disk_usage(shard_dir).free
    if free < needed:  # HDF5 on a full disk fails inside its C library (and may crash the process): refuse first
        raise OSError(errno.ENOSPC, f"No space left on device ({free:,} bytes free, a shard needs up to {needed:,})",
                      str(shard_dir / name))
    fd, tmp = tempfile.mkstemp(dir=shard_dir, prefix=f".{name}.", suffix=".tmp")
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as handle:
            shape = samples.inputs.shape[1:]
            handle.create_dataset(
                "inputs",
                data=samples.inputs.astype(np.float16, copy=False),
                chunks=(max(1, min(CHUNK_SAMPLES, count)), *shape) if count else None,
                compression="gzip",
                compression_opts=4,
                shuffle=True,
            )
            handle.create_dataset("targets", data=samples.targets.astype(np.float32), compression="gzip")
            handle.create_dataset("scene", data=np.full(count, samples.scene.encode(), dtype="S64"), compression="gzip")
            handle.create_dataset("episode", data=np.full(count, samples.episode, dtype=np.int64), compression="gzip")
            handle.create_dataset("step", data=samples.step.astype(np.int32), compression="gzip")
            handle.create_dataset("pose", data=samples.pose.astype(np.float32), compression="gzip")
            handle.create_dataset("obs_surf", data=samples.obs_surf.astype(np.float32), compression="gzip")
            handle.attrs["scene"] = samples.scene
            handle.attrs["episode"] = int(samples.episode)
            handle.attrs["samples"] = count
            handle.attrs["complete"] = True
        os.chmod(tmp, 0o644)
        digest = file_sha256(tmp)
        os.replace(tmp, shard_dir / name)
    except BaseException as error:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(error, RuntimeError) and "errno = 28" in str(error):  # HDF5's word for a full disk
            raise OSError(errno.ENOSPC, "No space left on device", str(shard_dir / name)) from None
        raise
    return {
        "file": name,
        "scene": samples.scene,
        "episode": int(samples.episode),
        "samples": count,
        "bytes": (shard_dir / name).stat().st_size,
        "sha256": digest,
        "seconds": float(samples.seconds),
    }


def shard_damage(path: Path, entry: dict) -> str | None:
    """Why the shard file at ``path`` is not the one the manifest ``entry`` lists (None: it is)."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return "missing"
    except OSError as error:
        return f"unreadable ({error.strerror})"
    if size != int(entry["bytes"]):
        return f"{size} bytes where the manifest lists {entry['bytes']} (truncated or replaced)"
    if "sha256" in entry and file_sha256(path) != entry["sha256"]:
        return "changed after it was written (its SHA-256 is not the manifest's)"
    return None


def read_shard_header(path) -> dict:
    """Check a shard's structure; returns its manifest-style entry or raises ValueError/OSError."""
    import h5py  # h5py: only where dataset shards are read or written

    path = Path(path)
    with h5py.File(path, "r") as handle:
        if not handle.attrs.get("complete", False):
            raise ValueError("not marked complete")
        count = int(handle.attrs["samples"])
        for name in SAMPLE_FIELDS:
            if name not in handle or len(handle[name]) != count:
                raise ValueError(f"field '{name}' missing or of the wrong length")
        scene, episode = str(handle.attrs["scene"]), int(handle.attrs["episode"])
    return {"file": path.name, "scene": scene, "episode": episode, "samples": count, "bytes": path.stat().st_size}


def read_shard(path, with_inputs: bool = True) -> dict:
    """All arrays of a shard (inputs as float16)."""
    import h5py  # h5py: only where dataset shards are read or written

    with h5py.File(path, "r") as handle:
        names = SAMPLE_FIELDS if with_inputs else tuple(n for n in SAMPLE_FIELDS if n != "inputs")
        return {name: handle[name][...] for name in names}


class DatasetManifest:
    """The manifest of one dataset folder: map configuration and finished shards (one per episode)."""

    def __init__(self, root, map_config: dict, shards: dict[str, dict] | None = None, input_shape=None,
                 generator: dict | None = None, writing=(), scene: dict | None = None):
        self.root = Path(root)
        self.scene = scene
        self.writing: set[str] = set(writing)
        self.map_config = map_config
        self.generator = dict(generator or {})
        self.input_shape = list(input_shape) if input_shape is not None else None
        self.shards: dict[str, dict] = dict(shards or {})

    @property
    def path(self) -> Path:
        return self.root / MANIFEST

    @classmethod
    def load(cls, root) -> "DatasetManifest":
        root = Path(root)
        path = root / MANIFEST
        if not root.is_dir():
            raise L2SError(f"dataset {root}: no such folder")
        if not path.is_file():
            raise L2SError(f"dataset {root}: empty (no {MANIFEST})")
        way_out = (f"without it the shards cannot be checked: move the folder away and generate it again with "
                   f"`l2s datagen --scene SCENE --samples N --out {root}`")
        try:
            data = json.loads(path.read_text())
        except OSError as error:
            raise L2SError(f"dataset {root}: cannot read {MANIFEST} ({error.strerror})") from None
        except ValueError as error:
            detail = error.msg if isinstance(error, json.JSONDecodeError) else "not text"
            raise L2SError(f"dataset {root}: {MANIFEST} is truncated or not JSON ({detail}); {way_out}") from None
        if not isinstance(data, dict) or data.get("format") != DATASET_FORMAT:
            raise L2SError(f"dataset {root}: {MANIFEST} is not an l2s dataset manifest (a user's file?); choose "
                           "the folder l2s datagen wrote")
        if data.get("version") != DATASET_VERSION:
            raise L2SError(f"dataset {root}: {MANIFEST} is of dataset version {data.get('version')}, this l2s reads "
                           f"version {DATASET_VERSION}; generate it again with `l2s datagen ... --out NEW_FOLDER`")
        try:
            return cls(root, data["map_config"], {s["file"]: s for s in data["shards"]}, data.get("input_shape"),
                       data.get("generator"), data.get("writing", ()), data.get("scene"))
        except (KeyError, TypeError) as error:
            raise L2SError(f"dataset {root}: {MANIFEST} lacks {error} (damaged); {way_out}") from None

    @classmethod
    def open_or_create(cls, root, map_config: dict, generator: dict | None = None,
                       scene: dict | None = None) -> "DatasetManifest":
        """Open for appending (adopting renamed but unlisted shards, removing temp files) or create.

        ``generator``: the settings that produced the samples (scene, steps, camera, ...); appending
        with other settings or another map configuration is refused. ``scene``: the scene's identity
        (``learning.cities.scene_identity``) for the evaluation split; appending on another build of
        the scene is refused too.
        """
        root = Path(root)
        if (root / MANIFEST).is_file():
            manifest = cls.load(root)
            check_map_config(manifest.map_config, map_config, f"dataset {root}")
            if generator is not None:
                _check_same(manifest.generator, generator, f"dataset {root}: generated with other settings")
            if scene is not None and manifest.scene is not None:
                _check_same(manifest.scene, scene, f"dataset {root}: generated on another build of its scene")
        else:
            manifest = cls(root, map_config, generator=generator)
        shard_dir = root / SHARD_DIR
        if shard_dir.is_dir():
            for stale in shard_dir.iterdir():
                if SHARD_TEMP.match(stale.name) and stale.is_file():
                    stale.unlink()
            for name in sorted(manifest.writing - set(manifest.shards)):
                path = shard_dir / name
                if not path.is_file():
                    continue
                try:
                    manifest.shards[name] = read_shard_header(path) | {"sha256": file_sha256(path)}
                except (OSError, ValueError, KeyError) as error:
                    print(f"dataset {root}: removing incomplete shard {name} ({error})", file=sys.stderr)
                    path.unlink()
        for name in sorted(manifest.shards):
            damage = shard_damage(shard_dir / name, manifest.shards[name])
            if damage is not None:
                print(f"dataset {root}: shard {name} is {damage}; its episode is generated again", file=sys.stderr)
                del manifest.shards[name]
                (shard_dir / name).unlink(missing_ok=True)
        manifest.writing.clear()
        manifest.scene = scene if scene is not None else manifest.scene
        manifest.save()
        return manifest

    def begin(self, name: str) -> None:
        """Record that shard ``name`` is about to be written (refused when another file has its name)."""
        if (self.root / SHARD_DIR / name).exists() and name not in self.shards:
            raise L2SError(f"dataset {self.root}: {SHARD_DIR}/{name} exists but was not written by this dataset; "
                           "move it away")
        self.writing.add(name)
        self.save()

    def add(self, entry: dict, input_shape=None) -> None:
        self.shards[entry["file"]] = entry
        self.writing.discard(entry["file"])
        if input_shape is not None:
            self.input_shape = list(input_shape)
        self.save()

    def save(self) -> None:
        data = {
            "format": DATASET_FORMAT,
            "version": DATASET_VERSION,
            "map_config": self.map_config,
            "generator": self.generator,
            "scene": self.scene,
            "input_shape": self.input_shape,
            "samples": self.samples,
            "episodes": len(self.shards),
            "bytes": sum(s["bytes"] for s in self.shards.values()),
            "shards": [self.shards[name] for name in sorted(self.shards)],
            "writing": sorted(self.writing),
        }
        atomic_write_text(self.path, json.dumps(data, indent=1, sort_keys=True) + "\n")

    @property
    def samples(self) -> int:
        return int(sum(s["samples"] for s in self.shards.values()))

    def finished_episodes(self, scene: str) -> set[int]:
        return {int(s["episode"]) for s in self.shards.values() if s["scene"] == scene}

    def bytes_per_sample(self) -> float:
        total = self.samples
        return sum(s["bytes"] for s in self.shards.values()) / total if total else 0.0

    def content_hash(self) -> str:
        """SHA-256 of the map configuration and the list of shards (name, sample count)."""
        listing = [[name, int(self.shards[name]["samples"])] for name in sorted(self.shards)]
        text = json.dumps({"map_config": self.map_config, "shards": listing}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()


def check_map_config(have: dict, want: dict, what: str) -> None:
    """Raise L2SError naming the first field where two map configurations differ."""
    _check_same(have, want, f"{what}: map configuration differs")


def _check_same(have: dict, want: dict, what: str) -> None:
    have_json = json.loads(json.dumps(have, sort_keys=True))
    want_json = json.loads(json.dumps(want, sort_keys=True))
    if have_json == want_json:
        return
    for key in sorted(set(have_json) | set(want_json)):
        if have_json.get(key) != want_json.get(key):
            raise L2SError(f"{what} in '{key}' ({have_json.get(key)} vs {want_json.get(key)})")


@dataclass
class ShardRef:
    """One usable shard of an opened dataset."""

    path: Path
    scene: str
    episode: int
    samples: int
    dataset: str


class ShardedDataset:
    """Read-only view of one or more dataset folders with the same map configuration.

    A shard that is missing, truncated or changed since the manifest listed it is refused with one
    ``L2SError`` line naming it (``l2s datagen`` on that folder regenerates it); one that becomes
    unreadable while batches stream is skipped with a warning. ``split(...)`` divides by episode.
    """

    def __init__(self, roots, expected_map_config: dict | None = None):
        roots = [Path(r) for r in ([roots] if isinstance(roots, (str, Path)) else roots)]
        if not roots:
            raise L2SError("dataset: no folder given")
        self.roots = roots
        self.manifests = [DatasetManifest.load(root) for root in roots]
        reference = expected_map_config if expected_map_config is not None else self.manifests[0].map_config
        for manifest in self.manifests:
            check_map_config(manifest.map_config, reference, f"dataset {manifest.root}")
        self.map_config = reference
        self.shards: list[ShardRef] = []
        for manifest in self.manifests:
            for name in sorted(manifest.shards):
                path = manifest.root / SHARD_DIR / name
                damage = shard_damage(path, manifest.shards[name])
                if damage is None:
                    try:
                        header = read_shard_header(path)
                    except (OSError, ValueError, KeyError) as error:
                        damage = f"unreadable ({error})"
                if damage is not None:
                    raise L2SError(f"dataset {manifest.root}: shard {name} is {damage}; run the folder's "
                                   "`l2s datagen` command again to regenerate it")
                if header["samples"]:
                    self.shards.append(
                        ShardRef(path, header["scene"], header["episode"], header["samples"], str(manifest.root))
                    )
        if not self.shards:
            raise L2SError(f"dataset {', '.join(map(str, roots))}: no usable samples")
        shapes = {tuple(m.input_shape) for m in self.manifests if m.input_shape}
        if len(shapes) > 1:
            raise L2SError(f"dataset: input shapes differ between folders ({sorted(shapes)})")
        self.input_shape = next(iter(shapes)) if shapes else None

    def __len__(self) -> int:
        return sum(s.samples for s in self.shards)

    def content_hash(self) -> str:
        if len(self.manifests) == 1:
            return self.manifests[0].content_hash()
        joined = "".join(m.content_hash() for m in self.manifests)
        return hashlib.sha256(joined.encode()).hexdigest()

    def split(self, validation_fraction: float = 0.2, seed: int = 0) -> tuple["ShardSubset", "ShardSubset"]:
        """(train, validation) split BY EPISODE: each episode's samples all go to one side.

        Each dataset folder is split on its own, so a folder's validation episodes stay the same
        when other folders join it (a fine-tuned model is validated on the episodes its start
        checkpoint never trained on).
        """
        groups: dict[str, list[int]] = {}
        for index, shard in enumerate(self.shards):
            groups.setdefault(shard.dataset, []).append(index)
        train, val = [], []
        for members in groups.values():
            order = np.asarray(members)[np.random.default_rng(seed).permutation(len(members))]
            n_val = int(round(validation_fraction * len(members)))
            if len(members) >= 2:
                n_val = min(max(n_val, 1), len(members) - 1)
            val += order[:n_val].tolist()
            train += order[n_val:].tolist()
        return ShardSubset(self, sorted(train)), ShardSubset(self, sorted(val))

    def all(self) -> "ShardSubset":
        return ShardSubset(self, list(range(len(self.shards))))


class ShardSubset:
    """A set of shards of a ``ShardedDataset`` that streams batches from disk."""

    def __init__(self, dataset: ShardedDataset, indices: list[int]):
        self.dataset = dataset
        self.indices = list(indices)

    @property
    def shards(self) -> list[ShardRef]:
        return [self.dataset.shards[i] for i in self.indices]

    def __len__(self) -> int:
        return sum(s.samples for s in self.shards)

    def episodes(self) -> set[tuple[str, int]]:
        return {(s.scene, s.episode) for s in self.shards}

    def _load(self, shard: ShardRef, with_inputs: bool = True) -> dict | None:
        try:
            return read_shard(shard.path, with_inputs)
        except (OSError, ValueError, KeyError) as error:
            warnings.warn(f"dataset {shard.dataset}: skipping corrupt shard {shard.path.name} ({error})", stacklevel=3)
            return None

    def targets(self) -> np.ndarray:
        """All targets of the subset (no inputs read), in shard order."""
        parts = [data["targets"] for s in self.shards if (data := self._load(s, with_inputs=False)) is not None]
        return np.concatenate(parts) if parts else np.zeros(0, np.float32)

    def batches(self, batch_size: int = 128, shuffle: bool = True, seed: int = 0, buffer_samples: int = 8192):
        """Yield dicts of numpy arrays (``inputs`` float32, ``targets``, ``step``, ...) per batch.

        Memory stays bounded: shards are read in (shuffled) order into a buffer of about
        ``buffer_samples`` samples, which is shuffled and emitted; the last batch may be short.
        """
        rng = np.random.default_rng(seed)
        order = rng.permutation(len(self.indices)) if shuffle else np.arange(len(self.indices))
        buffer: list[dict] = []
        buffered = 0
        carry: dict | None = None
        for position in order:
            data = self._load(self.shards[position])
            if data is None:
                continue
            buffer.append(data)
            buffered += len(data["targets"])
            if buffered >= buffer_samples:
                carry = yield from _emit(buffer, carry, batch_size, rng if shuffle else None, final=False)
                buffer, buffered = [], 0
        yield from _emit(buffer, carry, batch_size, rng if shuffle else None, final=True)


def _emit(buffer: list[dict], carry: dict | None, batch_size: int, rng, final: bool):
    """Yield full batches from ``carry`` + ``buffer``; returns the remainder (or yields it if final)."""
    parts = ([carry] if carry is not None else []) + buffer
    if not parts:
        return None
    merged = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    count = len(merged["targets"])
    order = rng.permutation(count) if rng is not None else np.arange(count)
    full = count - count % batch_size
    for start in range(0, full, batch_size):
        yield _batch(merged, order[start : start + batch_size])
    rest = order[full:]
    if final:
        if len(rest):
            yield _batch(merged, rest)
        return None
    return {key: value[rest] for key, value in merged.items()} if len(rest) else None


def _batch(data: dict, index: np.ndarray) -> dict:
    batch = {key: value[index] for key, value in data.items()}
    batch["inputs"] = batch["inputs"].astype(np.float32)
    return batch
