"""Pictures a person looks at: label overlays on RGB and colour-mapped depth (RGB uint8 in and out)."""

from __future__ import annotations

import cv2
import numpy as np

#: Overlay colours (RGB) of the labels: robot blue, object orange, ignore grey.
LABEL_COLORS = {1: (40, 110, 255), 2: (255, 140, 0), 255: (128, 128, 128)}


def colorize_depth(depth_m: np.ndarray, near_m: float = 0.4, far_m: float = 4.0) -> np.ndarray:
    """(H, W, 3) uint8 RGB turbo colour map of depth (H, W) in metres; no reading is black."""
    scaled = np.clip((np.nan_to_num(depth_m, nan=far_m) - near_m) / (far_m - near_m), 0, 1)
    colored = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[:, :, ::-1].copy()
    colored[~np.isfinite(depth_m)] = 0
    return colored


def overlay_labels(rgb: np.ndarray, labels: np.ndarray, alpha: float = 0.55) -> np.ndarray:
    """(H, W, 3) uint8: ``LABEL_COLORS`` blended over ``rgb`` (H, W, 3) where ``labels`` (H, W) has them, outlined."""
    out = rgb.astype(np.float32).copy()
    thickness = max(1, rgb.shape[1] // 320)
    for value, color in LABEL_COLORS.items():
        mask = labels == value
        out[mask] = (1 - alpha) * out[mask] + alpha * np.array(color, np.float32)
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, color, thickness)
    return np.clip(out, 0, 255).astype(np.uint8)
