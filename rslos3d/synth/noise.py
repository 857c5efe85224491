"""A structured-light depth sensor model (Kinect v1 / Xtion class, the HSR's head sensor type).

Applied to the exact z-depth of a render, it reproduces what such sensors get wrong:

- axial noise growing with distance squared and with incidence angle — Nguyen, Izadi, Lovell,
  "Modeling Kinect Sensor Noise for Improved 3D Reconstruction and Tracking", 3DIMPVT 2012:
  sigma_z(z, theta) = 0.0012 + 0.0019 (z - 0.4)^2 + 0.0001 / sqrt(z) * theta^2 / (pi/2 - theta)^2  [m];
- disparity quantisation in 1/8 pixel steps over a 75 mm baseline — Khoshelham & Elberink,
  "Accuracy and Resolution of Kinect Depth Data", Sensors 2012 — then millimetre quantisation
  (done by the depth PNG's unit);
- missing readings: projector shadows (surfaces the projector cannot see, found by ray casting
  from the projector, done by the renderer), depth discontinuities, grazing incidence, very
  dark surfaces that absorb the infrared pattern, outside the min/max range, and a few random
  dropouts and small holes.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class DepthNoiseConfig:
    """Sensor parameters; every value names its unit and source."""

    min_range_m: float = 0.45
    """Nearest reading, m. Kinect v1 near mode reads from 0.4 m; the noise model is fitted from 0.4 m (Nguyen 2012)."""
    max_range_m: float = 4.0
    """Farthest reading, m (Kinect v1 / Xtion specification: 0.8-4 m default mode)."""
    sigma_base_m: float = 0.0012
    """Axial noise at the reference distance, m (Nguyen 2012)."""
    sigma_quadratic_m_per_m2: float = 0.0019
    """Growth of axial noise with (z - reference)^2, m/m^2 (Nguyen 2012)."""
    sigma_reference_m: float = 0.4
    """Reference distance of the quadratic term, m (Nguyen 2012)."""
    sigma_angle_m: float = 0.0001
    """Scale of the incidence-angle term theta^2/(pi/2-theta)^2/sqrt(z), m (Nguyen 2012)."""
    baseline_m: float = 0.075
    """Projector-to-IR-camera baseline, m (Kinect v1; Khoshelham & Elberink 2012)."""
    disparity_step_px: float = 0.125
    """Disparity quantisation step, px (1/8 px sub-pixel disparity, Khoshelham & Elberink 2012)."""
    max_incidence_deg: float = 80.0
    """Beyond this angle between ray and surface normal no reading is returned, degrees (Nguyen 2012: model valid to ~70-80)."""
    grazing_start_deg: float = 70.0
    """From this angle on, readings drop out with a probability rising linearly to 1 at max_incidence_deg, degrees."""
    edge_jump_fraction: float = 0.04
    """A pixel whose 4-neighbour depth differs by more than this fraction of its depth loses its reading (unitless)."""
    edge_dilation_px: int = 1
    """Missing band around depth discontinuities, px at 640x480 (structured-light correlation window)."""
    dark_luma: float = 0.06
    """Albedo luminance (0-1) below which the surface absorbs the IR pattern."""
    dark_dropout_probability: float = 0.15
    """Probability that a pixel on such a dark surface has no reading."""
    dropout_probability: float = 0.002
    """Random isolated missing pixels, per pixel."""
    holes_per_frame: int = 4
    """Small random holes (specular spots, pattern failures) per frame."""
    hole_radius_px: tuple[int, int] = (2, 6)
    """Radius range of those holes, px at 640x480."""


def axial_sigma_m(depth_m: np.ndarray, incidence_rad: np.ndarray, config: DepthNoiseConfig = DepthNoiseConfig()) -> np.ndarray:
    """Nguyen et al.'s axial standard deviation (metres) at depth ``depth_m`` and incidence ``incidence_rad``."""
    f32 = np.float32
    theta = np.minimum(incidence_rad, f32(np.deg2rad(89.0)))
    angle_term = theta**2 / (f32(np.pi / 2) - theta) ** 2 / np.sqrt(np.maximum(depth_m, f32(1e-3)))
    return (f32(config.sigma_base_m) + f32(config.sigma_quadratic_m_per_m2) * (depth_m - f32(config.sigma_reference_m)) ** 2
            + f32(config.sigma_angle_m) * angle_term)


def apply_depth_noise(
    depth_m: np.ndarray,
    incidence_rad: np.ndarray,
    projector_visible: np.ndarray,
    albedo_luma: np.ndarray,
    focal_px: float,
    rng: np.random.Generator,
    config: DepthNoiseConfig = DepthNoiseConfig(),
) -> np.ndarray:
    """A noisy sensor reading of an exact z-depth image.

    Args:
        depth_m: (H, W) float32 exact z-depth, metres; NaN where no surface was hit.
        incidence_rad: (H, W) angle between the camera ray and the surface normal, radians.
        projector_visible: (H, W) bool, the surface point is lit by the projector (not in its shadow).
        albedo_luma: (H, W) float luminance of the surface albedo, 0-1.
        focal_px: the depth camera's focal length, px (for disparity quantisation).
        rng: the random generator (all noise is drawn from it: reproducible by seed).

    Returns:
        (H, W) float32 noisy depth in metres, NaN = no reading (quantised to the disparity step;
        millimetre rounding happens when it is written as a 16-bit PNG).
    """
    height, width = depth_m.shape
    scale = width / 640.0
    valid = np.isfinite(depth_m) & projector_visible
    valid &= (depth_m >= config.min_range_m) & (depth_m <= config.max_range_m)

    # Grazing incidence: no reading beyond the max angle, a rising dropout probability before it.
    start, stop = np.deg2rad(config.grazing_start_deg), np.deg2rad(config.max_incidence_deg)
    p_grazing = np.clip((incidence_rad - start) / (stop - start), 0.0, 1.0)
    valid &= rng.random((height, width)) >= p_grazing

    # Depth discontinuities: the correlation window straddles two surfaces and fails.
    filled = np.nan_to_num(depth_m, nan=100.0).astype(np.float32)
    jump = np.zeros_like(filled)
    jump[:, 1:] = np.maximum(jump[:, 1:], np.abs(np.diff(filled, axis=1)))
    jump[:, :-1] = np.maximum(jump[:, :-1], np.abs(np.diff(filled, axis=1)))
    jump[1:] = np.maximum(jump[1:], np.abs(np.diff(filled, axis=0)))
    jump[:-1] = np.maximum(jump[:-1], np.abs(np.diff(filled, axis=0)))
    edges = (jump > config.edge_jump_fraction * filled).astype(np.uint8)
    radius = max(int(round(config.edge_dilation_px * scale)), 0)
    if radius > 0:
        edges = cv2.dilate(edges, np.ones((2 * radius + 1, 2 * radius + 1), np.uint8))
    valid &= edges == 0

    # Dark surfaces absorb the infrared pattern; random dropouts and small holes.
    valid &= ~((albedo_luma < config.dark_luma) & (rng.random((height, width)) < config.dark_dropout_probability))
    valid &= rng.random((height, width)) >= config.dropout_probability
    holes = np.zeros((height, width), np.uint8)
    for _ in range(config.holes_per_frame):
        r = int(rng.integers(config.hole_radius_px[0], config.hole_radius_px[1] + 1) * scale) or 1
        cv2.circle(holes, (int(rng.integers(0, width)), int(rng.integers(0, height))), r, 1, -1)
    valid &= holes == 0

    # Axial noise, then disparity quantisation: z = f b / d with d in steps of disparity_step_px.
    z = np.where(valid, depth_m, np.float32(1.0)).astype(np.float32)
    noisy = z + rng.standard_normal(z.shape, dtype=np.float32) * axial_sigma_m(z, incidence_rad, config)
    disparity_px = focal_px * config.baseline_m / np.maximum(noisy, 1e-3)
    disparity_px = np.maximum(np.round(disparity_px / config.disparity_step_px), 1) * config.disparity_step_px
    out = (focal_px * config.baseline_m / disparity_px).astype(np.float32)
    out[~valid] = np.nan
    out[(out < config.min_range_m) | (out > config.max_range_m)] = np.nan
    return out
