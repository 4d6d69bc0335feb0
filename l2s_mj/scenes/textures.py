"""Procedural textures (PNG): facades with windows and noise, ground, foliage, bark, metal, sky.

Every texture is a deterministic function of its name and the scene seed, so that stereo
matching finds texture on every surface and rebuilds are byte-identical. The sky (a skybox,
drawn only in the stereo pair's RGB images) has clouds and grain, as a real sky seen by a
photorealistic renderer does, so that matching finds it at zero disparity: beyond range.
"""

from __future__ import annotations

import zlib

import cv2
import numpy as np

FACADE_VARIANTS = 6
TEXTURE_SIZE = 512
# Metres covered by one repetition of each texture (used for texture coordinates).
TILE_METRES = {"facade": 12.8, "ground": 8.0, "foliage": 3.0, "bark": 2.0, "metal": 2.0, "rock": 4.0}
FACADE_COLOURS = [(196, 170, 140), (160, 150, 140), (205, 195, 175), (150, 95, 75), (185, 185, 190), (120, 110, 100)]


def tile_metres(material: str) -> float:
    return TILE_METRES[material.split("_")[0]]


def _rng(name: str, seed: int) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Band-limited noise in [-1, 1], periodic enough to tile softly."""
    coarse = rng.uniform(-1.0, 1.0, (cells, cells)).astype(np.float32)
    coarse = np.pad(coarse, 2, mode="wrap")
    big = cv2.resize(coarse, ((cells + 4) * size // cells, (cells + 4) * size // cells), interpolation=cv2.INTER_CUBIC)
    offset = 2 * size // cells
    return np.clip(big[offset : offset + size, offset : offset + size], -1.0, 1.0)


def _noisy(rng: np.random.Generator, base, fine: float, coarse: float, size: int = TEXTURE_SIZE) -> np.ndarray:
    base = np.asarray(base, dtype=np.float32)
    shade = coarse * (_smooth_noise(rng, size, 8) + 0.5 * _smooth_noise(rng, size, 32))
    grain = fine * (rng.standard_normal((size, size, 1)) + 0.3 * rng.standard_normal((size, size, 3))).astype(np.float32)
    return base[None, None, :] * (1.0 + shade[..., None] / 255.0 * 3.0) + grain + shade[..., None]


def facade_texture(variant: int, seed: int) -> np.ndarray:
    """Wall with a 4 x 4 window grid per tile (3.2 m floors), each window its own shade."""
    rng = _rng(f"facade_{variant}", seed)
    size = TEXTURE_SIZE
    image = _noisy(rng, FACADE_COLOURS[variant % len(FACADE_COLOURS)], fine=14.0, coarse=18.0)
    cell = size // 4
    win_w = int(cell * rng.uniform(0.35, 0.55))
    win_h = int(cell * rng.uniform(0.40, 0.60))
    for row in range(4):
        for col in range(4):
            x0 = col * cell + (cell - win_w) // 2
            y0 = row * cell + (cell - win_h) // 2
            glass = rng.uniform(20, 110, 3).astype(np.float32)
            gradient = np.linspace(0.0, rng.uniform(-40, 60), win_h, dtype=np.float32)[:, None, None]
            pane = glass[None, None, :] + gradient + 8.0 * rng.standard_normal((win_h, win_w, 3)).astype(np.float32)
            image[y0 : y0 + win_h, x0 : x0 + win_w] = pane
            image[y0 + win_h // 2 - 1 : y0 + win_h // 2 + 2, x0 : x0 + win_w] = 230.0
            image[y0 - 3 : y0, x0 - 3 : x0 + win_w + 3] = 60.0
            image[y0 + win_h : y0 + win_h + 4, x0 - 4 : x0 + win_w + 4] = 235.0
    return np.clip(image[::-1], 0, 255).astype(np.uint8)


def texture_image(material: str, seed: int) -> np.ndarray:
    """RGB uint8 image of a material."""
    if material.startswith("facade_"):
        return facade_texture(int(material.split("_")[1]), seed)
    rng = _rng(material, seed)
    base, fine, coarse = {
        "ground": ((105, 105, 100), 22.0, 25.0),
        "foliage": ((60, 110, 45), 30.0, 35.0),
        "bark": ((90, 65, 45), 25.0, 30.0),
        "metal": ((140, 140, 145), 15.0, 20.0),
        "rock": ((128, 116, 102), 28.0, 40.0),
    }[material]
    return np.clip(_noisy(rng, base, fine, coarse), 0, 255).astype(np.uint8)


def sky_texture(seed: int) -> np.ndarray:
    """Blue sky with soft clouds and fine grain (RGB uint8, one skybox face, used for all six)."""
    rng = _rng("sky", seed)
    size = TEXTURE_SIZE
    clouds = np.clip(0.5 * _smooth_noise(rng, size, 4) + 0.35 * _smooth_noise(rng, size, 16)
                     + 0.15 * _smooth_noise(rng, size, 64) + 0.2, 0.0, 1.0)[..., None]
    blue = np.array([110.0, 160.0, 225.0], dtype=np.float32)
    white = np.array([235.0, 238.0, 245.0], dtype=np.float32)
    image = blue * (1.0 - clouds) + white * clouds + 10.0 * rng.standard_normal((size, size, 1)).astype(np.float32)
    return np.clip(image, 0, 255).astype(np.uint8)


def png_bytes(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", np.ascontiguousarray(image[..., ::-1]))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return data.tobytes()
