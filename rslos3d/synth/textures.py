"""Procedural grey-level texture atlas, tileable, mean 1: albedo = colour * (1 + strength * (t - 1)).

Textures are looked up by triplanar mapping of a surface's local coordinates, so they stick
to moving objects and robot links and need no UVs.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

#: Texture names in atlas order; a face's ``pattern`` is an index into this tuple (-1 = plain).
PATTERNS = ("paint", "wood", "fabric", "stripes", "checker", "dots", "speckle", "tiles", "grain", "label")
ATLAS_SIZE_PX = 256


def pattern_index(name: str) -> int:
    """Index of texture ``name`` in ``PATTERNS``."""
    return PATTERNS.index(name)


@lru_cache(maxsize=1)
def texture_atlas() -> np.ndarray:
    """(P, S, S) float32 textures, mean ~1, deterministic (fixed seed), S = ``ATLAS_SIZE_PX``."""
    rng = np.random.default_rng(1234)
    size = ATLAS_SIZE_PX
    y, x = np.mgrid[0:size, 0:size] / size
    layers = {
        "paint": 1 + 0.06 * _fractal_noise(rng, size, 5),
        "wood": _wood(rng, size, x, y),
        "fabric": 1 + 0.12 * np.sign(np.sin(2 * np.pi * 48 * x)) * np.sign(np.sin(2 * np.pi * 48 * y)) * 0.5
        + 0.08 * _fractal_noise(rng, size, 6),
        "stripes": np.where(np.sin(2 * np.pi * 6 * x) > 0, 1.25, 0.75),
        "checker": np.where((np.floor(x * 8) + np.floor(y * 8)) % 2 == 0, 1.3, 0.7),
        "dots": np.where(((x * 8) % 1 - 0.5) ** 2 + ((y * 8) % 1 - 0.5) ** 2 < 0.07, 0.45, 1.1),
        "speckle": 1 + 0.35 * np.clip(rng.standard_normal((size, size)), -2, 2) * 0.5,
        "tiles": np.where(((x * 4) % 1 < 0.03) | ((y * 4) % 1 < 0.03), 0.55,
                          1.03 + 0.05 * _fractal_noise(rng, size, 4)),
        "grain": 1 + 0.25 * _fractal_noise(rng, size, 7),
        "label": np.where((y > 0.3) & (y < 0.7), 0.35 + 0.4 * (np.sin(2 * np.pi * 12 * x) > 0.6), 1.15),
    }
    atlas = np.stack([layers[name] for name in PATTERNS]).astype(np.float32)
    atlas /= atlas.mean(axis=(1, 2), keepdims=True)
    return atlas


def _fractal_noise(rng: np.random.Generator, size: int, octaves: int) -> np.ndarray:
    """Tileable value noise in [-1, 1] summed over ``octaves`` doubling frequencies."""
    total = np.zeros((size, size))
    amplitude = 1.0
    for octave in range(octaves):
        cells = 2 ** (octave + 2)
        lattice = rng.uniform(-1, 1, (cells, cells))
        coords = np.arange(size) * cells / size
        i0 = np.floor(coords).astype(int)
        f = coords - i0
        f = f * f * (3 - 2 * f)
        i1 = (i0 + 1) % cells
        a = lattice[np.ix_(i0, i0)] * (1 - f)[None, :] + lattice[np.ix_(i0, i1)] * f[None, :]
        b = lattice[np.ix_(i1, i0)] * (1 - f)[None, :] + lattice[np.ix_(i1, i1)] * f[None, :]
        total += amplitude * (a * (1 - f)[:, None] + b * f[:, None])
        amplitude *= 0.5
    return total / np.abs(total).max()


def _wood(rng: np.random.Generator, size: int, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    warp = 0.04 * _fractal_noise(rng, size, 4)
    rings = np.sin(2 * np.pi * (12 * x + warp * 10)) * 0.5 + 0.5
    planks = np.floor(y * 4)
    plank_shade = 1 + 0.12 * np.sin(planks * 12.9898)
    seams = np.where((y * 4) % 1 < 0.02, 0.6, 1.0)
    return (0.85 + 0.25 * rings ** 3) * plank_shade * seams


def triplanar_lookup(points_local: np.ndarray, normals_local: np.ndarray, pattern: np.ndarray,
                     scale_m: np.ndarray) -> np.ndarray:
    """Texture values (N,) float32 at points (N, 3) with normals (N, 3), both in the surface frame.

    Each point is mapped onto the plane most facing its normal; ``scale_m`` (N,) is the size of
    one texture tile in metres; ``pattern`` (N,) indexes ``PATTERNS`` (>= 0).
    """
    atlas = texture_atlas()
    a = np.abs(normals_local)
    x, y, z = points_local[:, 0], points_local[:, 1], points_local[:, 2]
    along_x = (a[:, 0] >= a[:, 1]) & (a[:, 0] >= a[:, 2])
    along_z = ~along_x & (a[:, 2] >= a[:, 1])
    # The two coordinates of the plane orthogonal to the dominant normal axis.
    s = np.where(along_x, y, x)
    t = np.where(along_z, y, z)
    texels_per_m = np.float32(ATLAS_SIZE_PX) / scale_m
    mask = ATLAS_SIZE_PX - 1  # the atlas size is a power of two: wrap with a bit mask
    u = np.floor(s * texels_per_m).astype(np.int32) & mask
    v = np.floor(t * texels_per_m).astype(np.int32) & mask
    return atlas.ravel()[(pattern.astype(np.int32) * ATLAS_SIZE_PX + v) * ATLAS_SIZE_PX + u]
