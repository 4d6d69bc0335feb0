"""The registry of catalogue scenes, by name: every room finds a catalogue scene through it.

A scene source is a function that returns a ``SceneRecipe`` (``build.py``), taking ``seed`` and
``size`` where it has them (its defaults are the catalogue scene's): the procedural cities
(``procedural.py``), natural terrain (``terrain.py``) and the OpenStreetMap crops (``osm.py``,
one function for its crops, given the name). A new source: a file with its recipe function and
one line in ``SOURCES``; ``l2s scenes build NAME`` then builds it.
"""

from __future__ import annotations

import functools
import inspect

import numpy as np

from l2s_mj.errors import L2SError, check_int
from l2s_mj.scenes import osm, procedural, terrain
from l2s_mj.scenes.build import MAX_SCENE_SIZE, MIN_SCENE_SIZE, SceneRecipe

SOURCES = {
    "default": procedural.default,
    "paris_small": procedural.paris_small,
    "washington2": procedural.washington2,
    "washington1": procedural.washington1,
    "paris": procedural.paris,
    "sanfrancisco": procedural.sanfrancisco,
    "neighborhood": procedural.neighborhood,
    "terrain_small": terrain.terrain_small,
    "terrain_medium": terrain.terrain_medium,
    "osm_munich": functools.partial(osm.osm_recipe, "osm_munich"),
    "osm_paris": functools.partial(osm.osm_recipe, "osm_paris"),
    "osm_sanfrancisco": functools.partial(osm.osm_recipe, "osm_sanfrancisco"),
}
MAX_GENERATOR_SEED = 2**32 - 1
SCENE_NAMES = tuple(SOURCES)  # the catalogue's names, for listings (rooms look names up in SOURCES)


def seeded(name: str) -> bool:
    """Whether a catalogue scene is generated from a seed (procedural), not cut from data (OSM)."""
    return "seed" in inspect.signature(SOURCES[name]).parameters


def source_defaults(name: str) -> dict:
    """The ``seed`` and ``size`` a seeded catalogue scene is generated with (its source's defaults)."""
    parameters = inspect.signature(SOURCES[name]).parameters
    return {key: parameters[key].default for key in ("seed", "size")}


def scene_recipe(name: str, seed: int | None = None, size: float | None = None) -> SceneRecipe:
    """The recipe of a catalogue scene (its source's defaults unless seed/size are given; a source
    without a seed ignores one)."""
    if name not in SOURCES:
        raise L2SError(f"unknown scene {name!r}; known scenes: {', '.join(SOURCES)}")
    if size is not None and not (np.isfinite(size) and MIN_SCENE_SIZE <= size <= MAX_SCENE_SIZE):
        raise L2SError(f"scene {name}: --size must be between {MIN_SCENE_SIZE:g} and {MAX_SCENE_SIZE:g} m, got {size}")
    if seed is not None:
        check_int(seed, f"scene {name}: --seed", 0, MAX_GENERATOR_SEED)
    accepted = inspect.signature(SOURCES[name]).parameters
    return SOURCES[name](**{key: value for key, value in (("seed", seed), ("size", size))
                            if value is not None and key in accepted})
