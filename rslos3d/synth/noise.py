"""Depth sensor models applied to an exact render: structured light (the default) and active/passive stereo.

``synth --sensor structured-light`` (``DepthNoiseConfig``, the Kinect v1 / Xtion class, the HSR's head
sensor type) reproduces what such sensors get wrong:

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

``synth --sensor stereo`` (``StereoNoiseConfig``, the RealSense D4xx / ZED class) reproduces what
window-based stereo matching gets wrong instead:

- **foreground fattening** at depth discontinuities: the matching window straddles the edge and
  the nearer, better-textured surface wins, so its depth spreads into the background by about
  half the effective aggregation width (Scharstein & Szeliski, "A Taxonomy and Evaluation of Dense
  Two-Frame Stereo Correspondence Algorithms", IJCV 2002, section 5; Hirschmueller, "Stereo Processing
  by Semiglobal Matching and Mutual Information", PAMI 2008, on propagation into textureless areas).
  The width grows with how textureless and how bright (saturated) the background is: 3-20 px at
  1280x720 on the real robot frames this project was given, 1.5-10 px at 640 wide;
- holes on textureless surfaces (no correlation peak: blobs where local contrast is low) and where
  the second camera does not see the point (left-right check);
- axial noise growing with z^2: sigma_z = z^2 sigma_d / (f b) with a sub-pixel disparity error
  sigma_d of 0.08 px (Grunnet-Jepsen et al., "Tuning depth cameras for best performance", Intel
  RealSense white paper, 2019, RMS error formula; Ortiz et al., "Depth data error modeling of the ZED
  3D vision sensor from stereo camera pairs", ICIAR 2018, for the quadratic growth);
- a minimum range (D435 about 0.28 m at 1280x720, ZED 2i 0.3 m: datasheets) and a maximum one.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..contract import REFERENCE_WIDTH_PX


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
    """Beyond this angle between ray and surface normal no reading is returned, degrees (Nguyen 2012: model valid to
    ~70-80)."""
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


def axial_sigma_m(depth_m: np.ndarray, incidence_rad: np.ndarray,
                  config: DepthNoiseConfig = DepthNoiseConfig()) -> np.ndarray:
    """Nguyen et al.'s axial standard deviation (metres) at depth ``depth_m`` and incidence ``incidence_rad``."""
    f32 = np.float32
    theta = np.minimum(incidence_rad, f32(np.deg2rad(89.0)))
    angle_term = theta**2 / (f32(np.pi / 2) - theta) ** 2 / np.sqrt(np.maximum(depth_m, f32(1e-3)))
    return (f32(config.sigma_base_m)
            + f32(config.sigma_quadratic_m_per_m2) * (depth_m - f32(config.sigma_reference_m)) ** 2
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
    scale = width / REFERENCE_WIDTH_PX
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


@dataclass(frozen=True)
class StereoNoiseConfig:
    """Stereo sensor parameters (RealSense D4xx / ZED class); every value names its unit and source."""

    min_range_m: float = 0.3
    """Nearest reading, m (ZED 2i datasheet 0.3 m; RealSense D435 about 0.28 m at 1280x720)."""
    max_range_m: float = 6.0
    """Farthest reading kept, m (beyond it the z^2 error exceeds 5 cm at 640 px; both sensors report farther)."""
    baseline_m: float = 0.05
    """Stereo baseline, m (RealSense D435 50 mm; ZED 2i 120 mm): the second camera's occlusions and the noise."""
    subpixel_sigma_px: float = 0.08
    """Sub-pixel disparity error, px (Grunnet-Jepsen et al. 2019: 0.05-0.1 typical for D4xx)."""
    fattening_min_px: float = 1.5
    """Foreground fattening onto a well-textured dark background, px at 640 wide (3 px at 1280x720 on real frames)."""
    fattening_max_px: float = 10.0
    """... onto a textureless bright one, px at 640 wide (20 px at 1280x720 on real frames)."""
    edge_jump_fraction: float = 0.04
    """A nearer surface spreads only where it is nearer than the background by this fraction of its depth (unitless)."""
    texture_window_px: int = 9
    """Window of the local contrast that measures texture, px at 640 wide (about a 7-11 px matching window)."""
    texture_full_contrast: float = 0.08
    """Local luminance standard deviation (0-1) at and above which a surface counts as fully textured."""
    hole_poverty: float = 0.75
    """Texture poverty (1 - contrast / full contrast) above which a surface may have no correlation peak (0-1)."""
    hole_fraction: float = 0.35
    """Share of such textureless pixels left without a reading, in blobs (0-1; real walls: 15-20 % missing)."""
    hole_blob_px: int = 24
    """Size of those blobs, px at 640 wide (a smooth random field thresholded)."""
    max_incidence_deg: float = 85.0
    """Beyond this angle between ray and surface normal no reading is returned, degrees."""
    dropout_probability: float = 0.001
    """Random isolated missing pixels, per pixel."""


def apply_stereo_noise(
    depth_m: np.ndarray,
    incidence_rad: np.ndarray,
    second_camera_visible: np.ndarray,
    luma: np.ndarray,
    focal_px: float,
    rng: np.random.Generator,
    config: StereoNoiseConfig = StereoNoiseConfig(),
) -> np.ndarray:
    """A noisy stereo reading of an exact z-depth image.

    Args:
        depth_m: (H, W) float32 exact z-depth, metres; NaN where no surface was hit.
        incidence_rad: (H, W) angle between the camera ray and the surface normal, radians.
        second_camera_visible: (H, W) bool, the second camera (``baseline_m`` along +x) sees the surface point.
        luma: (H, W) float luminance of the image the matcher sees, 0-1 (texture and brightness).
        focal_px: the depth camera's focal length, px.
        rng: the random generator (all noise is drawn from it: reproducible by seed).

    Returns:
        (H, W) float32 noisy depth in metres, NaN = no reading.
    """
    height, width = depth_m.shape
    scale = width / REFERENCE_WIDTH_PX
    luma = np.asarray(luma, np.float32)
    window = max(3, int(round(config.texture_window_px * scale)) | 1)
    mean = cv2.blur(luma, (window, window))
    contrast = np.sqrt(np.maximum(cv2.blur(luma * luma, (window, window)) - mean * mean, 0.0))
    poverty = 1.0 - np.clip(contrast / config.texture_full_contrast, 0.0, 1.0)

    # Holes where matching has no peak: textureless blobs, the second camera's occlusions, grazing incidence.
    cells = (max(2, int(width / (config.hole_blob_px * scale))), max(2, int(height / (config.hole_blob_px * scale))))
    field_ = cv2.resize(rng.random((cells[1], cells[0])).astype(np.float32), (width, height),
                        interpolation=cv2.INTER_CUBIC)
    blobs = (field_ < np.quantile(field_, config.hole_fraction) if config.hole_fraction > 0
             else np.zeros_like(field_, bool))
    valid = np.isfinite(depth_m) & second_camera_visible
    valid &= ~((poverty > config.hole_poverty) & blobs)
    valid &= incidence_rad < np.deg2rad(config.max_incidence_deg)
    valid &= rng.random((height, width)) >= config.dropout_probability
    z = np.where(valid, depth_m, np.inf).astype(np.float32)

    # Foreground fattening: a pixel within its fattening width of a clearly nearer reading takes that reading.
    width_px = ((config.fattening_min_px + (config.fattening_max_px - config.fattening_min_px)
                 * poverty * np.clip(mean, 0.0, 1.0)) * scale).astype(np.float32)
    # The window next to an edge sees the near surface's texture too; the halo there is as wide as the background's.
    width_px = cv2.dilate(width_px, np.ones((window, window), np.uint8))
    exact = np.where(np.isfinite(depth_m), depth_m, np.inf).astype(np.float32)
    fattened = z.copy()
    levels = np.unique(np.clip(np.round(np.linspace(1, config.fattening_max_px * scale, 8)), 1, None)).astype(int)
    for radius in levels:  # growing radii: each pixel ends with the nearest reading within its own width
        nearer = cv2.erode(z, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1)))
        take = (radius <= width_px + 0.5) & (nearer < fattened) & (nearer < exact * (1.0 - config.edge_jump_fraction))
        fattened[take] = nearer[take]
    spread = fattened < z

    # Axial noise: sigma_z = z^2 sigma_d / (f b), one draw per pixel (a fattened pixel is noisy like its source).
    out = np.where(np.isfinite(fattened), fattened, np.float32(1.0)).astype(np.float32)
    sigma = out * out * np.float32(config.subpixel_sigma_px / (focal_px * config.baseline_m))
    out = out + rng.standard_normal(out.shape, dtype=np.float32) * sigma
    keep = (valid | spread) & np.isfinite(fattened)
    out[~keep] = np.nan
    out[(out < config.min_range_m) | (out > config.max_range_m)] = np.nan
    return out.astype(np.float32)


SensorConfig = DepthNoiseConfig | StereoNoiseConfig
SENSORS = {"structured-light": DepthNoiseConfig, "stereo": StereoNoiseConfig}
"""``synth --sensor`` names and their default configurations."""


def apply_sensor_noise(depth_m: np.ndarray, incidence_rad: np.ndarray, second_view_visible: np.ndarray,
                       albedo_luma: np.ndarray, rgb: np.ndarray, focal_px: float, rng: np.random.Generator,
                       config: SensorConfig) -> np.ndarray:
    """``config``'s sensor model applied to an exact render (arrays as in ``apply_depth_noise``; ``rgb`` (H, W, 3)
    uint8 is the image a stereo matcher sees)."""
    if isinstance(config, StereoNoiseConfig):
        luma = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / np.float32(255.0)
        return apply_stereo_noise(depth_m, incidence_rad, second_view_visible, luma, focal_px, rng, config)
    return apply_depth_noise(depth_m, incidence_rad, second_view_visible, albedo_luma, focal_px, rng, config)
