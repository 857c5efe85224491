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

``stereo`` lets fattening cover the second camera's occlusions, so its frames show almost no occlusion band. The
named sensor profiles ``synth --sensor realsense-d435 | realsense-d435-filled | zed2i`` (``StereoHolesConfig``,
``apply_stereo_holes``) model where a real stereo camera has *no* reading, in the colour camera's frame the depth is
registered to (the frame the dataset's images and ground truth are in):

- **occlusion (shadow) bands**: background just beside a near surface, seen by the reference imager but not by the
  second one (``baseline_m`` along +x), has no reading; the band is f b (1/z_near - 1/z_far) px wide, on the side of
  the second imager (left of a near object for a second imager at +x), and fattening never fills it (the matcher's
  left-right check rejects it; the nearer surface spreads only onto the non-occluded side);
- **the registration share**: the colour camera sits ``registration_offset_m`` from the reference imager along +x
  (D435: about 15 mm), so after depth-to-colour registration f c (1/z_near - 1/z_far) px of the band appear on the
  other side of the near object (background the reference imager does not see past the near surface and its halo),
  and f (b - c) (1/z_near - 1/z_far) px stay on the second imager's side;
- dropout on dark surfaces (albedo luminance below ``dark_luma``: the IR pattern is absorbed), on shiny ones
  (``Material.shiny``: the pattern is mirrored away) and at grazing incidence; textureless holes where no projector
  pattern helps (``projector_*``; the ZED 2i is passive); min / max range;
- ``realsense-d435-filled``: librealsense's hole-filling filter (``hole_fill``, default ``farest_from_around``) run
  on the depth before it is registered: the bands and dropouts get readings that exist but are wrong (the
  farthest / left neighbour's depth spread into them); the registration share opened after it stays empty.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..contract import REFERENCE_WIDTH_PX
from ..errors import check_choice, check_number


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


HOLE_FILL_MODES = ("none", "fill_from_left", "farest_from_around", "nearest_from_around")
"""``StereoHolesConfig.hole_fill``: none, or librealsense's ``hole_filling_filter`` modes 0-2 (``rs2_option
RS2_OPTION_HOLES_FILL``; src/proc/hole-filling-filter.h): the left neighbour's value, the farthest of the up, up-left,
left, down-left and down neighbours, the nearest of them."""


@dataclass(frozen=True)
class StereoHolesConfig:
    """A stereo sensor and where it has no reading (module docstring); the defaults are the RealSense D435's.

    Lengths in metres along the colour camera's +x; pixel sizes at 640 px wide (scaled to the image) unless the name
    says otherwise; every value names its unit and source ("assumed" where nothing measured it).
    """

    name: str = "realsense-d435"
    """The ``synth --sensor`` name (written nowhere else; for messages and provenance)."""
    baseline_m: float = 0.050
    """Reference (left) imager to second (right) imager, m (D435 datasheet: 50 mm; ZED 2i 120 mm, the Med7 frames'
    ``HT_right_to_left``)."""
    registration_offset_m: float = 0.015
    """The colour camera's offset from the reference imager along +x, m: depth is registered to it (D435 datasheet /
    its factory depth-to-colour extrinsics: the RGB sensor about 15 mm beside the left imager; ZED 2i 0: depth is given
    in the left image itself)."""
    projector_offset_m: float | None = 0.025
    """The IR pattern projector's offset from the reference imager along +x, m, None for a passive sensor (D435
    datasheet: the projector sits between the imagers; its exact offset assumed at mid-baseline)."""
    band_fill_share: float = 0.0
    """Share of the second imager's band the matcher itself gives a reading, in blobs, with the background's depth
    (0-1; D435 raw depth: 0, the left-right check leaves it empty; ZED 2i: 0.7, its SDK's depth interpolates the far
    surface into the band: fitted on the Med7 frames, 19-32 % of the band missing, ``scripts/bench_holes.py``)."""
    edge_holes_px: float = 0.0
    """Pixels of a farther surface within this of a nearer one (a depth edge, either side) have no reading, px at 640
    wide (the matcher's confidence drops at edges; 0 for the D435, whose fattening covers its non-occluded side; ZED
    2i: 1.3, fitted on the Med7 frames: 46 % missing in the first 5 px on the non-occluded side, 9 % beyond)."""
    occlusion_tolerance_px: float = 0.1
    """A surface hides another from an imager only by more than this, px (the renderer's float rounding: a band is
    f b (1/z_near - 1/z_far) px wide to the pixel)."""
    projector_contrast: float = 0.10
    """Texture contrast (luminance std, 0-1) the projected dots add at ``projector_reference_m`` where the projector
    lights the surface, falling with z^2 (assumed: enough to match a textureless wall at 1 m, little at 3 m)."""
    projector_reference_m: float = 1.0
    """Distance the projector's contrast is given at, m."""
    min_range_m: float = 0.28
    """Nearest reading, m (D435 datasheet: min-Z about 0.28 m at 1280x720)."""
    max_range_m: float = 10.0
    """Farthest reading, m (D435 datasheet: about 10 m, varying with scene and lighting)."""
    subpixel_sigma_px: float = 0.08
    """Sub-pixel disparity error, px of the image (Grunnet-Jepsen et al. 2019: 0.05-0.1 typical for D4xx)."""
    fattening_min_px: float = 1.5
    """Foreground fattening onto a well-textured dark background, px at 640 wide (``StereoNoiseConfig``: 3 px at
    1280x720 on the real robot frames this project was given); only on the non-occluded side."""
    fattening_max_px: float = 10.0
    """... onto a textureless bright one, px at 640 wide (``StereoNoiseConfig``: 20 px at 1280x720)."""
    edge_jump_fraction: float = 0.04
    """A nearer surface spreads only onto one farther by this fraction of its depth (``StereoNoiseConfig``)."""
    texture_window_px: int = 9
    """Window of the local contrast that measures texture, px at 640 wide (``StereoNoiseConfig``)."""
    texture_full_contrast: float = 0.08
    """Local luminance std (0-1) at and above which a surface counts as fully textured (``StereoNoiseConfig``)."""
    hole_poverty: float = 0.75
    """Texture poverty (1 - contrast / full contrast) above which a surface may have no correlation peak
    (``StereoNoiseConfig``)."""
    hole_fraction: float = 0.35
    """Share of such textureless pixels left without a reading, in blobs (``StereoNoiseConfig``: real walls 15-20 %
    missing)."""
    hole_blob_px: int = 24
    """Size of those blobs and of the dark / shiny dropout blobs, px at 640 wide (``StereoNoiseConfig``)."""
    dark_luma: float = 0.08
    """Albedo luminance (0-1) below which a surface absorbs the IR pattern and is too dark to match (assumed: black
    plastic, anodised aluminium; Grunnet-Jepsen et al. 2019 on dark surfaces)."""
    dark_dropout_share: float = 0.7
    """Share of such dark pixels without a reading, in blobs (assumed: 'few readings' on black objects)."""
    shiny_dropout_share: float = 0.5
    """Share of shiny (``Material.shiny``) pixels without a reading, in blobs (assumed: the pattern is mirrored away,
    highlights saturate)."""
    shiny_max_incidence_deg: float = 45.0
    """Shiny surfaces seen more obliquely than this read nothing, degrees (assumed: no diffuse return)."""
    grazing_start_deg: float = 75.0
    """From this angle between ray and normal on, readings drop out (in blobs) with a share rising linearly to all at
    ``max_incidence_deg``, degrees (assumed: the structured-light model's ramp, ``DepthNoiseConfig``, Nguyen 2012,
    starts at 70; a stereo window copes a little longer)."""
    max_incidence_deg: float = 85.0
    """Beyond this angle no reading is returned, degrees (``StereoNoiseConfig``)."""
    dropout_probability: float = 0.001
    """Random isolated missing pixels, per pixel (``StereoNoiseConfig``)."""
    hole_fill: str = "none"
    """librealsense's hole filling (``HOLE_FILL_MODES``), run before registration; ``realsense-d435-filled``:
    ``farest_from_around`` (librealsense's default mode)."""

    def __post_init__(self) -> None:
        check_choice(self, "hole_fill", self.hole_fill, HOLE_FILL_MODES)
        check_number(self, "baseline_m", self.baseline_m, 0, low_open=True)
        check_number(self, "registration_offset_m", self.registration_offset_m, 0, self.baseline_m)
        if self.projector_offset_m is not None:
            check_number(self, "projector_offset_m", self.projector_offset_m)
        for name in ("edge_holes_px", "occlusion_tolerance_px", "projector_contrast", "subpixel_sigma_px",
                     "fattening_min_px", "edge_jump_fraction", "texture_full_contrast", "dark_luma", "min_range_m"):
            check_number(self, name, getattr(self, name), 0)
        check_number(self, "projector_reference_m", self.projector_reference_m, 0, low_open=True)
        check_number(self, "max_range_m", self.max_range_m, self.min_range_m)
        check_number(self, "fattening_max_px", self.fattening_max_px, self.fattening_min_px)
        for name in ("band_fill_share", "hole_poverty", "hole_fraction", "dark_dropout_share",
                     "shiny_dropout_share", "dropout_probability"):
            check_number(self, name, getattr(self, name), 0, 1)
        for name in ("texture_window_px", "hole_blob_px"):
            check_number(self, name, getattr(self, name), 1, integer=True)
        check_number(self, "shiny_max_incidence_deg", self.shiny_max_incidence_deg, 0, 90)
        check_number(self, "max_incidence_deg", self.max_incidence_deg, 0, 90, low_open=True)
        check_number(self, "grazing_start_deg", self.grazing_start_deg, 0, self.max_incidence_deg)


REALSENSE_D435 = StereoHolesConfig()
"""``synth --sensor realsense-d435``: active stereo, 50 mm baseline, the colour camera 15 mm beside the left imager."""
REALSENSE_D435_FILLED = replace(REALSENSE_D435, name="realsense-d435-filled", hole_fill="farest_from_around")
"""``synth --sensor realsense-d435-filled``: the same with librealsense's hole-filling filter in its default mode."""
ZED2I = StereoHolesConfig(
    name="zed2i", baseline_m=0.12, registration_offset_m=0.0, projector_offset_m=None, projector_contrast=0.0,
    min_range_m=0.3, max_range_m=4.0, subpixel_sigma_px=0.3, fattening_min_px=0.0, fattening_max_px=0.0,
    band_fill_share=0.7, edge_holes_px=1.3)
"""``synth --sensor zed2i``: passive stereo, 120 mm baseline (ZED 2i datasheet; the Med7 frames' ``HT_right_to_left``),
depth in the left image (no registration share). From the shared Med7 frames (../shared/assets/README.md,
docs/cli/synth.md's composite measurement): readings 0.69-3.999 m (max 4 m), noise 5.1 mm at 1.02 m at f 534.6 px, so
sigma_d = 0.0051 * 534.6 * 0.12 / 1.02^2 = 0.3 px, and no measurable halo past the robot (no fattening). Fitted on
those frames' holes around the robot (``scripts/bench_holes.py``): the SDK fills 70 % of the band (up to the edge) and
leaves the first 2 px beside a depth edge empty elsewhere (``band_fill_share``, ``edge_holes_px``)."""


def visible_from(depth_m: np.ndarray, focal_px: float, offset_m: float, tolerance_px: float = 0.1) -> np.ndarray:
    """(H, W) bool: a camera ``offset_m`` along this camera's x (either sign; 0: this camera) sees the surface at each
    pixel. ``depth_m``: (H, W) float32 z-depth, m, NaN = no surface (occludes nothing).

    ``render.projector_visibility``'s rule (rows are epipolar lines; a pixel at depth z appears in the other camera
    at u - f b / z; a surface on the other camera's side whose image there is not beyond the pixel's hides it),
    mirrored for a negative offset, with a surface hiding another only by more than ``tolerance_px`` (the renderer's
    float rounding; ``projector_visibility`` takes 0.5 px, which narrows a band by half a pixel).
    """
    if offset_m == 0:
        return np.isfinite(depth_m)
    if offset_m < 0:
        return visible_from(depth_m[:, ::-1], focal_px, -offset_m, tolerance_px)[:, ::-1]
    height, width = depth_m.shape
    u = np.arange(width, dtype=np.float32)[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        u_other = np.where(np.isfinite(depth_m), u - np.float32(focal_px * offset_m) / depth_m, np.inf)
    right_min = np.minimum.accumulate(u_other[:, ::-1], axis=1)[:, ::-1]
    right_min = np.concatenate([right_min[:, 1:], np.full((height, 1), np.inf, np.float32)], axis=1)
    return np.isfinite(depth_m) & (right_min > u_other - np.float32(tolerance_px))


def occlusion_bands(depth_m: np.ndarray, focal_px: float,
                    config: StereoHolesConfig = REALSENSE_D435) -> tuple[np.ndarray, np.ndarray]:
    """(second, reference): (H, W) bool pixels of ``depth_m`` (z-depth in the colour camera, m, NaN = no surface) that
    the second imager (``baseline_m - registration_offset_m`` along +x of the colour camera: the band beside the
    second imager's side of a near surface) and the reference imager (``-registration_offset_m``: the registration
    share, the other side) do not see."""
    finite = np.isfinite(depth_m)
    tolerance = config.occlusion_tolerance_px
    second = finite & ~visible_from(depth_m, focal_px, config.baseline_m - config.registration_offset_m, tolerance)
    reference = finite & ~visible_from(depth_m, focal_px, -config.registration_offset_m, tolerance)
    return second, reference


def _smooth_field(shape: tuple[int, int], blob_px: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float32 a smooth random field varying over about ``blob_px``."""
    height, width = shape
    cells = (max(2, int(width / blob_px)), max(2, int(height / blob_px)))
    return cv2.resize(rng.random((cells[1], cells[0])).astype(np.float32), (width, height),
                      interpolation=cv2.INTER_CUBIC)


def _blobs(shape: tuple[int, int], share: float, blob_px: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W) bool blobs of about ``blob_px`` covering ``share`` of the image (a smooth random field thresholded)."""
    if share <= 0:
        return np.zeros(shape, bool)
    field_ = _smooth_field(shape, blob_px, rng)
    return field_ < np.quantile(field_, share)


def material_dropout(albedo_luma: np.ndarray, shiny: np.ndarray | None, incidence_rad: np.ndarray,
                     rng: np.random.Generator, config: StereoHolesConfig = REALSENSE_D435) -> np.ndarray:
    """(H, W) bool readings lost to the surface itself: dark (``albedo_luma`` < ``dark_luma``, in blobs), shiny
    (``shiny`` (H, W) bool or None: in blobs, and all beyond ``shiny_max_incidence_deg``) and grazing (in blobs, their
    share rising from ``grazing_start_deg`` to all at ``max_incidence_deg``; ``incidence_rad`` (H, W) radians)."""
    shape = albedo_luma.shape
    blob_px = config.hole_blob_px * shape[1] / REFERENCE_WIDTH_PX
    lost = (albedo_luma < config.dark_luma) & _blobs(shape, config.dark_dropout_share, blob_px, rng)
    if shiny is not None and shiny.any():
        lost |= shiny & (_blobs(shape, config.shiny_dropout_share, blob_px, rng)
                         | (incidence_rad > np.deg2rad(config.shiny_max_incidence_deg)))
    start, stop = np.deg2rad(config.grazing_start_deg), np.deg2rad(config.max_incidence_deg)
    p_grazing = np.clip((incidence_rad - start) / max(stop - start, 1e-6), 0.0, 1.0)
    lost |= incidence_rad >= stop
    if np.any(p_grazing > 0):  # in blobs too: the matching window fails over an area of a foreshortened surface
        field_ = _smooth_field(shape, blob_px, rng)
        ranks = np.empty(field_.size, np.float32)
        ranks[np.argsort(field_, axis=None)] = np.linspace(0.0, 1.0, field_.size, dtype=np.float32)
        lost |= ranks.reshape(shape) < p_grazing
    return lost


def _half_disk(radius: int) -> np.ndarray:
    """A disk's structuring element with only its left half and centre column: an erosion with it takes the nearest
    reading to the left of a pixel or straight above / below it (the near surface spreads right, up and down)."""
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    kernel[:, radius + 1:] = 0
    return kernel


def apply_stereo_holes(
    depth_m: np.ndarray,
    incidence_rad: np.ndarray,
    albedo_luma: np.ndarray,
    luma: np.ndarray,
    focal_px: float,
    rng: np.random.Generator,
    config: StereoHolesConfig = REALSENSE_D435,
    shiny: np.ndarray | None = None,
) -> np.ndarray:
    """A stereo sensor's reading of an exact z-depth image, registered to the colour camera (module docstring).

    Args:
        depth_m: (H, W) float32 exact z-depth in the colour camera, metres; NaN where no surface was hit.
        incidence_rad: (H, W) angle between the camera ray and the surface normal, radians.
        albedo_luma: (H, W) float luminance of the surface albedo, 0-1 (dark surfaces).
        luma: (H, W) float luminance of the image the matcher sees, 0-1 (texture and brightness).
        focal_px: the colour camera's focal length fx, px.
        rng: the random generator (all noise is drawn from it: reproducible by seed).
        shiny: (H, W) bool specular surfaces (``render.Render.shiny``), or None.

    Returns:
        (H, W) float32 depth in metres, NaN = no reading.
    """
    height, width = depth_m.shape
    scale = width / REFERENCE_WIDTH_PX
    f32 = np.float32
    finite = np.isfinite(depth_m)
    exact = np.where(finite, depth_m, np.inf).astype(np.float32)
    second_band, _ = occlusion_bands(depth_m, focal_px, config)

    # Texture: the image's own, plus the projector's dots where it lights the surface (fading with z^2).
    luma = np.asarray(luma, np.float32)
    window = max(3, int(round(config.texture_window_px * scale)) | 1)
    mean = cv2.blur(luma, (window, window))
    contrast = np.sqrt(np.maximum(cv2.blur(luma * luma, (window, window)) - mean * mean, 0.0))
    if config.projector_offset_m is not None and config.projector_contrast > 0:
        lit = visible_from(depth_m, focal_px, config.projector_offset_m - config.registration_offset_m,
                           config.occlusion_tolerance_px)
        falloff = (f32(config.projector_reference_m) / np.maximum(exact, f32(1e-3))) ** 2
        pattern = f32(config.projector_contrast) * falloff
        contrast = contrast + np.where(lit, pattern, f32(0.0))
    poverty = 1.0 - np.clip(contrast / config.texture_full_contrast, 0.0, 1.0)

    # No reading: the second imager's band (but where the matcher fills it), the far side of depth edges, textureless
    # blobs, dark / shiny / grazing surfaces, random dropouts, out of range.
    blobs = _blobs((height, width), config.hole_fraction, config.hole_blob_px * scale, rng)
    band_filled = np.zeros((height, width), bool)
    if config.band_fill_share > 0:
        band_filled = second_band & _blobs((height, width), config.band_fill_share, config.hole_blob_px * scale, rng)
    valid = finite & ~(second_band & ~band_filled) & ~((poverty > config.hole_poverty) & blobs)
    edge_radius = int(round(config.edge_holes_px * scale))
    if edge_radius > 0:  # (where the matcher fills the band it fills up to the edge)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * edge_radius + 1, 2 * edge_radius + 1))
        valid &= ~(cv2.erode(exact, kernel) < exact * f32(1.0 - config.edge_jump_fraction)) | band_filled
    valid &= ~material_dropout(albedo_luma, shiny, incidence_rad, rng, config)
    valid &= rng.random((height, width)) >= config.dropout_probability
    valid &= (exact >= config.min_range_m) & (exact <= config.max_range_m)
    z = np.where(valid, exact, np.inf).astype(np.float32)

    # Foreground fattening on the non-occluded side only: a pixel takes a clearly nearer reading to its left (or above /
    # below) within its fattening width; the second imager's band is never filled.
    width_px = ((config.fattening_min_px + (config.fattening_max_px - config.fattening_min_px)
                 * poverty * np.clip(mean, 0.0, 1.0)) * scale).astype(np.float32)
    width_px = cv2.dilate(width_px, np.ones((window, window), np.uint8))
    fattened = z.copy()
    top = max(1, int(round(config.fattening_max_px * scale)))
    for radius in np.unique(np.clip(np.round(np.linspace(1, top, 8)), 1, None)).astype(int):
        nearer = cv2.erode(z, _half_disk(int(radius)))
        take = ((radius <= width_px + 0.5) & (nearer < fattened) & ~second_band
                & (nearer < exact * f32(1.0 - config.edge_jump_fraction)))
        fattened[take] = nearer[take]
    spread = fattened < z
    read = valid | spread

    # Axial noise sigma_z = z^2 sigma_d / (f b), one draw per pixel (a fattened pixel is noisy like its source).
    out = np.where(read, fattened, f32(1.0)).astype(np.float32)
    out = out + rng.standard_normal(out.shape, dtype=np.float32) * (
        out * out * f32(config.subpixel_sigma_px / (focal_px * config.baseline_m)))
    out[~read] = np.nan
    out[(out < config.min_range_m) | (out > config.max_range_m)] = np.nan
    if config.hole_fill != "none":
        out = fill_holes(out, config.hole_fill)

    # Registration to the colour camera: what the reference imager does not see past the near surface and its halo.
    occluder = np.where(spread, fattened, depth_m).astype(np.float32)
    _, reference_band = occlusion_bands(occluder, focal_px, config)
    out[reference_band] = np.nan
    return out


def fill_holes(depth_m: np.ndarray, mode: str) -> np.ndarray:
    """``depth_m`` (H, W) float32, m, NaN = no reading, with its holes filled as librealsense's ``hole_filling_filter``
    fills them (``HOLE_FILL_MODES``; one raster pass, so a fill propagates rightwards and downwards; the first column,
    and for the ``*_from_around`` modes the first and last rows, are left as they are)."""
    check_choice("fill_holes", "mode", mode, HOLE_FILL_MODES)
    if mode == "none":
        return depth_m.copy()
    d = np.where(np.isfinite(depth_m), depth_m, 0.0).astype(np.float64)  # 0 = empty, as in librealsense
    height, width = d.shape
    if mode == "fill_from_left":
        filled = _run_fill(d, np.zeros_like(d))  # the largest of 0 and the left neighbour: the left neighbour
    else:
        filled = d.copy()
        for j in range(1, height - 1):
            up, down = filled[j - 1], d[j + 1]
            around = np.zeros(width)
            neighbours = (up[1:], up[:-1], down[:-1], down[1:])
            if mode == "farest_from_around":
                around[1:] = np.maximum.reduce(neighbours)
                filled[j] = _run_fill(filled[j:j + 1], around[None])[0]
            else:
                # The up neighbour starts the comparison: an empty one (0) leaves the hole (librealsense's rule).
                big = np.inf
                others = [np.where(n > 0, n, big) for n in neighbours[1:]]
                near = np.minimum.reduce([np.where(up[1:] > 0, up[1:], big), *others])
                around[1:] = np.where(up[1:] > 0, near, -1.0)  # -1: the hole stays and stops the run
                filled[j] = _nearest_run_fill(filled[j], around)
    out = filled.astype(np.float32)
    out[out <= 0] = np.nan
    return out


def _run_fill(rows: np.ndarray, around: np.ndarray) -> np.ndarray:
    """(R, W) rows (0 = empty) with every empty pixel from column 1 on set to the largest of ``around`` (R, W) at it
    and the (already filled) pixel to its left: a running maximum over each run of empty pixels that starts at the
    reading before it."""
    out = rows.copy()
    empty = rows <= 0
    empty[:, 0] = False  # the first column is not processed
    values = np.where(empty, around, rows)
    segment = np.cumsum(~empty, axis=1).astype(np.float64)
    offset = segment * 1e6  # depths < 1e6 m: a running max never crosses a segment
    running = np.maximum.accumulate(values + offset, axis=1) - offset
    out[empty] = running[empty]
    return out


def _nearest_run_fill(row: np.ndarray, around: np.ndarray) -> np.ndarray:
    """One row of the ``nearest_from_around`` pass: an empty pixel takes the nearest of ``around`` (inf: none) and the
    filled pixel to its left (when that has a reading); ``around`` -1 leaves it empty."""
    out = row.copy()
    for i in np.flatnonzero(row[1:] <= 0) + 1:
        if around[i] < 0:
            continue
        left = out[i - 1] if out[i - 1] > 0 else np.inf
        value = min(around[i], left)
        out[i] = value if np.isfinite(value) else 0.0
    return out


SensorConfig = DepthNoiseConfig | StereoNoiseConfig | StereoHolesConfig
SENSORS: dict[str, Callable[[], SensorConfig]] = {
    "structured-light": DepthNoiseConfig, "stereo": StereoNoiseConfig,
    "realsense-d435": lambda: REALSENSE_D435, "realsense-d435-filled": lambda: REALSENSE_D435_FILLED,
    "zed2i": lambda: ZED2I,
}
"""``synth --sensor`` names and their configurations: ``stereo`` is kept as it was (the frozen bench_real sets were
rendered with it); the named profiles are ``StereoHolesConfig``s."""
SENSOR_PROFILES: dict[str, StereoHolesConfig] = {
    "realsense-d435": REALSENSE_D435, "realsense-d435-filled": REALSENSE_D435_FILLED, "zed2i": ZED2I}
"""The stereo hole profiles by name (``synth composite --sensor-holes``)."""


def apply_sensor_noise(depth_m: np.ndarray, incidence_rad: np.ndarray, second_view_visible: np.ndarray,
                       albedo_luma: np.ndarray, rgb: np.ndarray, focal_px: float, rng: np.random.Generator,
                       config: SensorConfig, shiny: np.ndarray | None = None) -> np.ndarray:
    """``config``'s sensor model applied to an exact render (arrays as in ``apply_depth_noise``; ``rgb`` (H, W, 3)
    uint8 is the image a stereo matcher sees; ``shiny`` (H, W) bool or None the specular surfaces, used by the
    ``StereoHolesConfig`` profiles, which find the imagers' occlusions from ``depth_m`` themselves)."""
    if isinstance(config, StereoHolesConfig):
        luma = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / np.float32(255.0)
        return apply_stereo_holes(depth_m, incidence_rad, albedo_luma, luma, focal_px, rng, config, shiny)
    if isinstance(config, StereoNoiseConfig):
        luma = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / np.float32(255.0)
        return apply_stereo_noise(depth_m, incidence_rad, second_view_visible, luma, focal_px, rng, config)
    return apply_depth_noise(depth_m, incidence_rad, second_view_visible, albedo_luma, focal_px, rng, config)
