"""Stage: the Browatzki et al. pixel-model baseline the paper compares against.

A box around where the object is expected (the projected grasp point): one Gaussian is fitted
to the RGB of the ring between an inner and an outer box (270 and 300 px at 640x480, the
paper's), and every pixel inside the inner box whose likelihood under it is below 1e-15 is
object. It knows nothing of the arm, which is what the SRN is measured against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .contract import REFERENCE_WIDTH_PX
from .errors import check_number


@dataclass(frozen=True)
class BrowatzkiConfig:
    """The baseline's parameters (sizes at 640 px wide, scaled with the image width)."""

    inner_box_px: int = 270
    """Side of the inner box, px (paper: 270)."""
    outer_box_px: int = 300
    """Side of the outer box; the ring between the two is the background sample, px (paper: 300)."""
    likelihood_threshold: float = 1e-15
    """Pixels of the inner box less likely than this under the ring's Gaussian are object (paper: 1e-15; RGB in
    0..255)."""
    covariance_floor: float = 1.0
    """Added to the covariance's diagonal so a flat ring still gives a proper Gaussian, (8-bit units)^2."""

    def __post_init__(self) -> None:
        check_number(self, "inner_box_px", self.inner_box_px, 0, low_open=True, integer=True)
        # the ring
        check_number(self, "outer_box_px", self.outer_box_px, self.inner_box_px, low_open=True, integer=True)
        for name in ("likelihood_threshold", "covariance_floor"):
            check_number(self, name, getattr(self, name), 0, low_open=True)


def browatzki_mask(rgb: np.ndarray, center_uv: tuple[float, float],
                   config: BrowatzkiConfig = BrowatzkiConfig()) -> np.ndarray:
    """(H, W) bool object mask for (H, W, 3) uint8 RGB, boxes centred at pixel ``center_uv`` (u, v).

    Boxes are clipped to the image; an empty ring (boxes off-image) gives an empty mask.
    """
    height, width = rgb.shape[:2]
    scale = width / REFERENCE_WIDTH_PX
    cu, cv = center_uv

    def box(side_px: float) -> tuple[int, int, int, int]:
        half = side_px * scale / 2
        return (max(int(round(cu - half)), 0), max(int(round(cv - half)), 0),
                min(int(round(cu + half)), width), min(int(round(cv + half)), height))

    inner, outer = box(config.inner_box_px), box(config.outer_box_px)
    in_outer = np.zeros((height, width), bool)
    in_outer[outer[1]:outer[3], outer[0]:outer[2]] = True
    in_inner = np.zeros((height, width), bool)
    in_inner[inner[1]:inner[3], inner[0]:inner[2]] = True
    ring = rgb[in_outer & ~in_inner].astype(np.float64)
    mask = np.zeros((height, width), bool)
    if len(ring) < 4 or not in_inner.any():
        return mask
    mean = ring.mean(axis=0)
    covariance = np.cov(ring, rowvar=False) + config.covariance_floor * np.eye(3)
    inverse = np.linalg.inv(covariance)
    log_norm = -0.5 * (3 * np.log(2 * np.pi) + np.linalg.slogdet(covariance)[1])
    pixels = rgb[inner[1]:inner[3], inner[0]:inner[2]].reshape(-1, 3).astype(np.float64) - mean
    log_likelihood = log_norm - 0.5 * np.einsum("ni,ij,nj->n", pixels, inverse, pixels)
    object_pixels = log_likelihood < np.log(config.likelihood_threshold)
    mask[inner[1]:inner[3], inner[0]:inner[2]] = object_pixels.reshape(inner[3] - inner[1], inner[2] - inner[0])
    return mask
