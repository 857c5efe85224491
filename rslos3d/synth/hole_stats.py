"""Where a depth image has no reading around a robot: the share of missing readings in bands outside its outline.

A stereo camera's occlusion band lies on the second imager's side of a near surface (left of it for a second imager at
+x, ``noise.StereoHolesConfig``); foreground fattening covers the other side. ``hole_stats`` measures both around a
robot mask, so a sensor profile can be checked against real frames (``scripts/bench_holes.py``): per band of distance
outside the outline (0-5, 5-10, 10-20, 20-30 px), on the robot's left and right (the outline's outward normal pointing
along -u or +u), over all such pixels and over those beside a depth edge (the background there farther than the robot
by ``edge_jump_fraction``). Pure functions over arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..errors import check_number

SIDES = ("left", "right")
"""The robot's sides the bands are measured on (the outline's outward normal along -u / +u)."""


@dataclass(frozen=True)
class HoleStatsConfig:
    """How the bands are measured; pixel sizes in pixels of the image measured (not scaled: the bands are compared
    between images of similar size and distance)."""

    bands_px: tuple[tuple[int, int], ...] = ((0, 5), (5, 10), (10, 20), (20, 30))
    """Bands of distance outside the robot's outline, (from, to] px (issue 33: 0-5, 5-10, 10-20, 20-30)."""
    side_min_normal_u: float = 0.5
    """A pixel is on the robot's left / right where the u component of the unit vector from its nearest robot pixel
    is at most minus / at least this (unitless: within 60 degrees of the image's u axis); above and below are left
    out."""
    edge_sample_px: int = 40
    """The background beside the robot is read this far out along that vector, px (beyond the widest band, where the
    occlusion band of a link 1-2 m before a wall has ended); a pixel whose background there has no reading is not
    counted as beside a depth edge (a textureless wall without readings is not a band)."""
    edge_jump_fraction: float = 0.1
    """A pixel is beside a depth edge where that background is farther than the robot's nearest reading by this
    fraction of the robot's depth (unitless: a link before a wall, not a link against the table it touches)."""

    def __post_init__(self) -> None:
        for index, (low, high) in enumerate(self.bands_px):
            check_number(self, f"bands_px[{index}][0]", low, 0, integer=True)
            check_number(self, f"bands_px[{index}][1]", high, low + 1, integer=True)
        check_number(self, "side_min_normal_u", self.side_min_normal_u, 0, 1)
        check_number(self, "edge_sample_px", self.edge_sample_px, 1, integer=True)
        check_number(self, "edge_jump_fraction", self.edge_jump_fraction, 0)


@dataclass(frozen=True)
class HoleCounts:
    """Pixels of one band on one side: how many were measured, how many had no reading; the same beside depth edges."""

    pixels: int = 0
    missing: int = 0
    edge_pixels: int = 0
    edge_missing: int = 0

    def __add__(self, other: HoleCounts) -> HoleCounts:
        return HoleCounts(self.pixels + other.pixels, self.missing + other.missing,
                          self.edge_pixels + other.edge_pixels, self.edge_missing + other.edge_missing)

    @property
    def share(self) -> float:
        """Share of the band's pixels without a reading (NaN where none was measured)."""
        return self.missing / self.pixels if self.pixels else float("nan")

    @property
    def edge_share(self) -> float:
        """... of those beside a depth edge."""
        return self.edge_missing / self.edge_pixels if self.edge_pixels else float("nan")


@dataclass(frozen=True)
class HoleStats:
    """``bands[(low, high)][side]``: the counts of a band (px, ``HoleStatsConfig.bands_px``) on a side (``SIDES``);
    ``far``: the background beyond the widest band (the image's holes away from the robot)."""

    bands: dict[tuple[int, int], dict[str, HoleCounts]]
    far: HoleCounts

    def __add__(self, other: HoleStats) -> HoleStats:
        bands = {band: {side: sides[side] + other.bands[band][side] for side in SIDES}
                 for band, sides in self.bands.items()}
        return HoleStats(bands, self.far + other.far)

    def to_dict(self) -> dict:
        """JSON-ready: per band and side the pixels and shares (4 decimals)."""
        def counts(c: HoleCounts) -> dict:
            return {"pixels": c.pixels, "missing_share": round(c.share, 4), "edge_pixels": c.edge_pixels,
                    "edge_missing_share": round(c.edge_share, 4)}
        return {"bands": {f"{low}-{high}": {side: counts(c) for side, c in sides.items()}
                          for (low, high), sides in self.bands.items()}, "far": counts(self.far)}


def _nearest_reading(depth_m: np.ndarray, where: np.ndarray) -> np.ndarray:
    """(H, W) float32: at every pixel the nearest (in the image) finite reading of ``depth_m`` among ``where`` pixels;
    NaN everywhere where there is none."""
    source = where & np.isfinite(depth_m)
    if not source.any():
        return np.full(depth_m.shape, np.nan, np.float32)
    _, (rows, cols) = ndimage.distance_transform_edt(~source, return_indices=True)
    return depth_m[rows, cols].astype(np.float32)


def hole_stats(depth_m: np.ndarray, robot_mask: np.ndarray, config: HoleStatsConfig = HoleStatsConfig()) -> HoleStats:
    """The missing readings around ``robot_mask`` (module docstring).

    Args:
        depth_m: (H, W) float32 z-depth, m, NaN = no reading (0 readings must be NaN already).
        robot_mask: (H, W) bool the robot's pixels (ground truth: a recorded mask or the render's label).
    """
    robot = np.asarray(robot_mask, bool)
    if not robot.any():
        empty = {band: {side: HoleCounts() for side in SIDES} for band in config.bands_px}
        return HoleStats(empty, HoleCounts())
    height, width = robot.shape
    distance, (rows, cols) = ndimage.distance_transform_edt(~robot, return_indices=True)
    v, u = np.mgrid[0:height, 0:width]
    with np.errstate(invalid="ignore", divide="ignore"):
        normal_u = (u - cols) / distance
        normal_v = (v - rows) / distance
    missing = ~np.isfinite(depth_m)
    # The robot's depth at the nearest robot pixel, the background's a little farther out along the same direction.
    robot_depth = _nearest_reading(depth_m, robot)[rows, cols]
    background = np.where(robot, np.nan, depth_m)  # a reading there: the background is seen, the band can be told
    outside = np.isfinite(normal_u)
    sample_u, sample_v = u.copy(), v.copy()
    sample_u[outside] = np.clip(np.round(cols[outside] + normal_u[outside] * config.edge_sample_px), 0, width - 1)
    sample_v[outside] = np.clip(np.round(rows[outside] + normal_v[outside] * config.edge_sample_px), 0, height - 1)
    edge = background[sample_v, sample_u] > robot_depth * np.float32(1 + config.edge_jump_fraction)  # NaN: False
    sides = {"left": normal_u <= -config.side_min_normal_u, "right": normal_u >= config.side_min_normal_u}
    bands: dict[tuple[int, int], dict[str, HoleCounts]] = {}
    for low, high in config.bands_px:
        ring = ~robot & (distance > low) & (distance <= high)
        bands[(low, high)] = {side: _counts(ring & on_side, missing, edge) for side, on_side in sides.items()}
    widest = max(high for _, high in config.bands_px)
    return HoleStats(bands, _counts(~robot & (distance > widest), missing, edge))


def _counts(pixels: np.ndarray, missing: np.ndarray, edge: np.ndarray) -> HoleCounts:
    return HoleCounts(int(pixels.sum()), int((pixels & missing).sum()), int((pixels & edge).sum()),
                      int((pixels & edge & missing).sum()))


def band_width_px(focal_px: float, baseline_m: float, z_near_m: float, z_far_m: float) -> float:
    """The occlusion band's width beside a surface at ``z_near_m`` before one at ``z_far_m``: f b (1/z_near - 1/z_far),
    px (``focal_px`` fx, px; ``baseline_m``, m)."""
    return focal_px * baseline_m * (1.0 / z_near_m - 1.0 / z_far_m)
