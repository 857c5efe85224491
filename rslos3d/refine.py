"""Refinement of the kinematic foreground M0 into Mfg: morphology and GrabCut (the paper's), plus variants.

The paper's recipe at 640x480: fill holes, open with J8 -> M0; Mp = erode(M0, J10);
Mr = dilate(M0, J75); GrabCut (8 iterations) initialised with Mgc = Mr + M0 + Mp
(0 background, 1 probable background, 2 probable foreground, 3 foreground); Mfg = its
foreground. Kernel sizes scale with image width. Modes:

- ``grabcut``: the paper's, exactly.
- ``grabcut_depth``: as the paper's, but pixels with valid depth outside M0's 3D
  neighbourhood are definite background (a white robot before white walls otherwise leaks).
- ``depth_gated``: where depth is valid, 3D decides (M0 foreground, the rest background);
  GrabCut decides only the pixels without a reading near M0 (stereo holes, nearer than range).
- ``grabcut_fused``: the paper's GrabCut, then 3D overrides it wherever depth is valid.
- ``morphology``: hole filling and opening only (no colour model).

GrabCut runs on the crop around Mr, optionally downscaled (``grabcut_scale``), and is upsampled back.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .contract import REFERENCE_WIDTH_PX
from .errors import check_choice, check_number

REFINE_MODES = ("grabcut", "grabcut_depth", "depth_gated", "grabcut_fused", "morphology")
"""``RefineConfig.mode``: the refinements this module's docstring describes."""


@dataclass(frozen=True)
class RefineConfig:
    """Refinement parameters; pixel sizes are for 640 px wide images (the paper's) and scale with width."""

    mode: str = "depth_gated"
    """One of ``REFINE_MODES``. Default: the one that measured best on both the synthetic demo
    (structured-light noise: holes at edges) and the real Med7 frames (stereo: holes on
    textureless walls) — see docs/benchmarks/bench_foreground.md."""
    open_px: int = 8
    """Opening kernel J8 (paper)."""
    erode_px: int = 10
    """Erosion kernel J10 giving the definite foreground Mp (paper)."""
    dilate_px: int = 75
    """Dilation kernel J75 giving the GrabCut region Mr (paper)."""
    grabcut_iterations: int = 8
    """GrabCut iterations (paper: 8)."""
    grabcut_crop: bool = True
    """Run GrabCut on the bounding box of Mr only (outside it every pixel is definite background anyway)."""
    crop_margin_px: int = 20
    """Definite background kept around that box, px at 640 wide."""
    grabcut_scale: float = 0.5
    """Resample the crop by this factor for GrabCut (1 = full resolution); the mask is upsampled back."""
    grabcut_min_width_px: int = 48
    """Crops that would be narrower than this after resampling run at full resolution (they are cheap)."""
    grabcut_fit_width_px: int = 0
    """GrabCut's colour models may be fitted on the crop resampled (beyond ``grabcut_scale``) as if the frame were this
    wide, the cut then made once at ``grabcut_scale`` with them (``grabcut_resampled``): the iterations' cost stops
    growing with the frame (issue 34). 0 (the default): fitted at ``grabcut_scale``, as the paper's. Measured at 640:
    refine 92 -> 52 ms a 1280x720 frame and final labels within 0.005 on every set but the far D435 holdout's dark one
    (thin dark objects: pass 1 0.308 -> 0.296, final 0.6082 -> 0.5963; the dev dark set's pass 1 0.486 -> 0.450 showed
    it first): the default keeps the labels."""
    depth_background_margin_m: float = 0.05
    """``grabcut_depth``: a pixel whose depth differs from every M0 pixel's around it by more than this is background,
    m."""
    gate_band_px: int = 9
    """``depth_gated``: only pixels without a reading this close to M0 are left to GrabCut, px at 640 wide."""
    held_band_px: int = 41
    """``depth_gated``, object sweeps: inside the held-object region the band kernel is this wide (J41 reaches
    20 px from M0), px at 640 wide
    (thin or dark held objects, scissors or a marker, often have no reading at all)."""
    fill_holes: bool = True
    """Fill holes enclosed by the mask (the paper's first step)."""

    def __post_init__(self) -> None:
        check_choice(self, "mode", self.mode, REFINE_MODES)
        for name in ("open_px", "erode_px", "dilate_px", "crop_margin_px", "grabcut_min_width_px", "gate_band_px",
                     "held_band_px", "grabcut_fit_width_px"):
            check_number(self, name, getattr(self, name), 0, integer=True)
        check_number(self, "grabcut_iterations", self.grabcut_iterations, 1, integer=True)
        check_number(self, "grabcut_scale", self.grabcut_scale, 0, 1, low_open=True)
        check_number(self, "depth_background_margin_m", self.depth_background_margin_m, 0)


def scaled_kernel(size_px: int, width: int) -> np.ndarray:
    """An elliptical structuring element of ``size_px`` at 640 px, scaled to ``width``, made odd.

    Odd sizes keep the anchor at the centre, so opening and closing do not shift the mask.
    """
    size = max(1, round(size_px * width / REFERENCE_WIDTH_PX)) | 1
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """``mask`` (H, W) bool with every region not connected to the border through background filled."""
    padded = np.pad(mask.astype(np.uint8), 1)
    flood = padded.copy()
    cv2.floodFill(flood, None, (0, 0), 1)
    holes = flood == 0
    return (padded.astype(bool) | holes)[1:-1, 1:-1]


GRABCUT_SEED = 0
"""OpenCV's GrabCut seeds its colour models by k-means on the process-wide RNG: reseeded before every call, a
frame's mask does not depend on which frames ran before it in the process (a resumed run, a worker)."""


def dilate_mask(mask: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """(H, W) bool: ``mask`` (H, W) bool dilated by ``kernel`` (odd, centred), computed only in the mask's box grown
    by the kernel's half size: the same pixels as dilating the whole frame (nothing farther is reached), at the
    cost of the box (a hand's region is a few percent of a 1280x720 frame)."""
    out = np.zeros(mask.shape, bool)
    v0, v1, u0, u1 = grown_mask_box(mask, max(kernel.shape) // 2)
    if v1 > v0:
        out[v0:v1, u0:u1] = cv2.dilate(mask[v0:v1, u0:u1].astype(np.uint8), kernel).astype(bool)
    return out


def distance_px(mask: np.ndarray, reach_px: float) -> np.ndarray:
    """(H, W) float32 Euclidean distance (px) of every pixel centre to the nearest pixel of ``mask`` (H, W) bool (0 on
    it), computed only in the mask's box grown past ``reach_px``: exact up to ``reach_px``, beyond it possibly +inf
    (every caller asks "within reach?"). Without mask pixels, +inf everywhere."""
    out = np.full(mask.shape, np.inf, np.float32)
    v0, v1, u0, u1 = grown_mask_box(mask, int(np.ceil(reach_px)) + 1)
    if v1 > v0:
        out[v0:v1, u0:u1] = cv2.distanceTransform((~mask[v0:v1, u0:u1]).astype(np.uint8), cv2.DIST_L2,
                                                  cv2.DIST_MASK_PRECISE)
    return out


def inside_distance_px(mask: np.ndarray) -> np.ndarray:
    """(H, W) float32 Euclidean distance (px) of every pixel of ``mask`` (H, W) bool to the nearest pixel outside it
    (the image border is not outside: OpenCV's rule), 0 off it; computed in the mask's box grown by 1 px, whose rim
    is outside: the whole frame's values."""
    out = np.zeros(mask.shape, np.float32)
    v0, v1, u0, u1 = grown_mask_box(mask, 1)
    if v1 > v0:
        out[v0:v1, u0:u1] = cv2.distanceTransform(mask[v0:v1, u0:u1].astype(np.uint8), cv2.DIST_L2,
                                                  cv2.DIST_MASK_PRECISE)
    return out


def grown_mask_box(mask: np.ndarray, margin_px: int) -> tuple[int, int, int, int]:
    """(v0, v1, u0, u1): the box of ``mask``'s pixels grown by ``margin_px``, clipped to the image; empty: (0,0,0,0)."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return 0, 0, 0, 0
    return (max(rows[0] - margin_px, 0), min(rows[-1] + margin_px + 1, mask.shape[0]),
            max(cols[0] - margin_px, 0), min(cols[-1] + margin_px + 1, mask.shape[1]))


def refine(m0: np.ndarray, rgb: np.ndarray, depth_m: np.ndarray, config: RefineConfig = RefineConfig(),
           held_region: np.ndarray | None = None) -> np.ndarray:
    """Mfg (H, W) bool from M0 (H, W) bool, the RGB image (H, W, 3) uint8 and depth (H, W) metres.

    ``held_region`` (H, W) bool: where a held object can be (object sweeps); ``depth_gated`` lets
    GrabCut reach ``held_band_px`` into it instead of ``gate_band_px``.
    """
    width = m0.shape[1]
    mask = fill_holes(m0) if config.fill_holes else m0.copy()
    mask = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, scaled_kernel(config.open_px, width)).astype(bool)
    if config.mode == "morphology" or not mask.any():
        return mask
    valid = np.isfinite(depth_m)
    if config.mode == "depth_gated":
        # Where there is a reading, 3D has decided (M0 before opening: opening would delete thin valid
        # parts such as fingers); GrabCut decides the pixels without one in a band around the mask.
        band = dilate_mask(mask, scaled_kernel(config.gate_band_px, width))
        if held_region is not None:
            band |= held_region & dilate_mask(mask, scaled_kernel(config.held_band_px, width))
        codes = np.full(m0.shape, cv2.GC_BGD, np.uint8)
        codes[band & ~valid] = cv2.GC_PR_BGD
        codes[mask & ~valid] = cv2.GC_PR_FGD
        codes[valid & m0] = cv2.GC_FGD
        # Valid background pixels inside the band's box give the background model its samples: no margin needed.
        result = _grabcut(rgb, codes, band, config, margin_px=0)
        return np.where(valid, m0, result)
    mp = cv2.erode(mask.astype(np.uint8), scaled_kernel(config.erode_px, width)).astype(bool)
    mr = cv2.dilate(mask.astype(np.uint8), scaled_kernel(config.dilate_px, width)).astype(bool)
    # The paper's sum Mr + M0 + Mp: 0 bg, 1 probable bg, 2 probable fg, 3 fg, in OpenCV's codes.
    paper = mr.astype(np.uint8) + mask + mp
    codes = np.array([cv2.GC_BGD, cv2.GC_PR_BGD, cv2.GC_PR_FGD, cv2.GC_FGD], np.uint8)[paper]
    if config.mode == "grabcut_depth":
        codes[_depth_background(mask, depth_m, width, config) & (codes != cv2.GC_FGD)] = cv2.GC_BGD
    result = _grabcut(rgb, codes, mr, config)
    if config.mode == "grabcut_fused":
        result = np.where(valid, m0, result)  # 3D decides wherever there is a reading
    return result


def _depth_background(mask: np.ndarray, depth_m: np.ndarray, width: int, config: RefineConfig) -> np.ndarray:
    """Pixels with a valid reading outside the depth range M0 spans in their neighbourhood."""
    kernel = scaled_kernel(config.dilate_px, width)
    near = np.where(mask, np.nan_to_num(depth_m, nan=np.inf), np.inf).astype(np.float32)
    far = np.where(mask, np.nan_to_num(depth_m, nan=-np.inf), -np.inf).astype(np.float32)
    nearest = -cv2.dilate(-near, kernel)  # erosion of +inf-padded values = local minimum
    farthest = cv2.dilate(far, kernel)
    valid = np.isfinite(depth_m)
    margin = config.depth_background_margin_m
    return valid & ~mask & ((depth_m < nearest - margin) | (depth_m > farthest + margin))


def _grabcut(rgb: np.ndarray, codes: np.ndarray, region: np.ndarray, config: RefineConfig,
             margin_px: int | None = None) -> np.ndarray:
    """GrabCut initialised with ``codes`` on the box around ``region`` (plus ``margin_px``, default the config's)."""
    H, W = codes.shape
    if config.grabcut_crop:
        # The region's bounding box plus a margin of definite background, so the background model has samples.
        rows, cols = np.nonzero(region)
        margin = config.crop_margin_px if margin_px is None else margin_px
        pad = round(margin * W / REFERENCE_WIDTH_PX)
        v0, v1 = max(rows.min() - pad, 0), min(rows.max() + 1 + pad, H)
        u0, u1 = max(cols.min() - pad, 0), min(cols.max() + 1 + pad, W)
    else:
        v0, v1, u0, u1 = 0, H, 0, W
    image = np.ascontiguousarray(rgb[v0:v1, u0:u1, ::-1])  # OpenCV wants BGR
    crop = codes[v0:v1, u0:u1].copy()
    scale = config.grabcut_scale if (u1 - u0) * config.grabcut_scale >= config.grabcut_min_width_px else 1.0
    if scale != 1.0:
        size = (max(1, round((u1 - u0) * scale)), max(1, round((v1 - v0) * scale)))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        crop = cv2.resize(crop, size, interpolation=cv2.INTER_NEAREST)
    # The colour models are fitted as if the frame were grabcut_fit_width_px wide, the cut made at grabcut_scale.
    fit_scale = min(1.0, config.grabcut_fit_width_px / W) if config.grabcut_fit_width_px else 1.0
    if crop.shape[1] * fit_scale < config.grabcut_min_width_px:
        fit_scale = 1.0
    foreground = grabcut_resampled(image, crop, config.grabcut_iterations, fit_scale)[0]
    if scale != 1.0:
        foreground = cv2.resize(foreground.astype(np.uint8), (u1 - u0, v1 - v0),
                                interpolation=cv2.INTER_NEAREST).astype(bool)
    out = np.zeros((H, W), bool)
    out[v0:v1, u0:u1] = foreground
    return out


def grabcut_resampled(bgr: np.ndarray, codes: np.ndarray, iterations: int,
                      scale: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GrabCut of ``bgr`` (h, w, 3) uint8 initialised with ``codes`` (h, w) uint8 (OpenCV's GC_* codes) whose colour
    models are fitted at ``scale`` (0 < scale <= 1) of the resolution: (foreground (h, w) bool, object GMM (1, 65),
    background GMM (1, 65)).

    At ``scale`` < 1 the ``iterations`` that fit the colour models run on every 1/scale-th pixel (nearest neighbour:
    the colours themselves, not averages, so the models are those of the full image), then one graph cut at full
    resolution with the models frozen (``GC_EVAL_FREEZE_MODEL``) decides the outline, its smoothing at the pixels'
    own scale, so a thin part is kept as a full-resolution GrabCut keeps it. The fitting's cost follows the working
    pixels; the one cut at full resolution costs what one of the iterations there did. At ``scale`` 1: GrabCut as
    OpenCV runs it.
    """
    h, w = codes.shape
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    working = codes.copy()
    image = bgr
    if scale < 1.0:
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        image = cv2.resize(bgr, size, interpolation=cv2.INTER_NEAREST)
        working = cv2.resize(codes, size, interpolation=cv2.INTER_NEAREST)
    has_object = ((working == cv2.GC_FGD) | (working == cv2.GC_PR_FGD)).any()
    has_background = ((working == cv2.GC_BGD) | (working == cv2.GC_PR_BGD)).any()
    if scale < 1.0 and not (has_object and has_background):
        return grabcut_resampled(bgr, codes, iterations, 1.0)  # the working pixels lost one side: fit at full size
    if not (has_object and has_background):
        return (codes == cv2.GC_FGD) | (codes == cv2.GC_PR_FGD), fgd, bgd
    cv2.setRNGSeed(GRABCUT_SEED)
    cv2.grabCut(np.ascontiguousarray(image), working, None, bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
    if scale < 1.0:
        working = codes.copy()
        cv2.grabCut(np.ascontiguousarray(bgr), working, None, bgd, fgd, 1, cv2.GC_EVAL_FREEZE_MODEL)
    return (working == cv2.GC_FGD) | (working == cv2.GC_PR_FGD), fgd, bgd


def gmm_density(model: np.ndarray, bgr: np.ndarray) -> np.ndarray:
    """(N,) density of colours (N, 3) BGR 0-255 under an OpenCV GrabCut GMM ``model`` (1, 65): 5 weights, 5 means
    (3), 5 covariances (3x3), as ``cv2.grabCut`` leaves them."""
    model = model.reshape(-1)
    weights, means, covariances = model[:5], model[5:20].reshape(5, 3), model[20:65].reshape(5, 3, 3)
    density = np.zeros(len(bgr))
    for weight, mean, covariance in zip(weights, means, covariances):
        if weight <= 0:
            continue
        covariance = covariance + np.eye(3) * 0.01  # OpenCV's own regularisation of a flat component
        inverse = np.linalg.inv(covariance)
        offset = bgr - mean
        mahalanobis = np.einsum("ni,ij,nj->n", offset, inverse, offset)
        density += weight * np.exp(-0.5 * mahalanobis) / np.sqrt((2 * np.pi) ** 3 * np.linalg.det(covariance))
    return density
