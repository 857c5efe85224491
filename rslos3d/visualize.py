"""Pictures a person looks at: label overlays on RGB and colour-mapped depth (RGB uint8 in and out)."""

from __future__ import annotations

import cv2
import numpy as np

from .contract import LABEL_IGNORE, LABEL_OBJECT, LABEL_ROBOT

#: Overlay colours (RGB) of the labels: robot blue, object orange, ignore grey.
LABEL_COLORS = {LABEL_ROBOT: (40, 110, 255), LABEL_OBJECT: (255, 140, 0), LABEL_IGNORE: (128, 128, 128)}


def colorize_depth(depth_m: np.ndarray, near_m: float = 0.4, far_m: float = 4.0) -> np.ndarray:
    """(H, W, 3) uint8 RGB turbo colour map of depth (H, W) in metres; no reading is black."""
    scaled = np.clip((np.nan_to_num(depth_m, nan=far_m) - near_m) / (far_m - near_m), 0, 1)
    colored = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[:, :, ::-1].copy()
    colored[~np.isfinite(depth_m)] = 0
    return colored


#: Share of a label's colour in its fill: low enough that the object's texture and edges stay readable beneath.
LABEL_FILL_ALPHA = 0.30
#: A dark rim under each coloured outline, so the outline reads on bright and dark backgrounds alike.
OUTLINE_RIM_COLOR = (0, 0, 0)


def overlay_labels(rgb: np.ndarray, labels: np.ndarray, alpha: float = LABEL_FILL_ALPHA) -> np.ndarray:
    """(H, W, 3) uint8: ``rgb`` (H, W, 3) with each label of ``labels`` (H, W) in ``LABEL_COLORS``, translucent
    (``alpha`` of the colour) and outlined crisply (a colour line on a dark rim, holes outlined too)."""
    out = rgb.astype(np.float32).copy()
    thickness = max(1, rgb.shape[1] // 320)
    outlines = []
    for value, color in LABEL_COLORS.items():
        mask = labels == value
        if not mask.any():
            continue
        out[mask] = (1 - alpha) * out[mask] + alpha * np.array(color, np.float32)
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
        outlines.append((contours, color))
    out = np.clip(out, 0, 255).astype(np.uint8)
    for contours, _ in outlines:  # every rim first: one label's rim never covers another's line
        cv2.drawContours(out, contours, -1, OUTLINE_RIM_COLOR, thickness + 2, cv2.LINE_8)
    for contours, color in outlines:
        cv2.drawContours(out, contours, -1, color, thickness, cv2.LINE_8)
    return out


#: Colours (RGB) of the calibration overlay: model outline, measured robot outline, link axes x, y, z.
MODEL_COLOR, MEASURED_COLOR = (255, 60, 60), (60, 255, 255)
AXIS_COLORS = ((255, 0, 0), (0, 220, 0), (40, 90, 255))


def draw_outline(image: np.ndarray, mask: np.ndarray, color: tuple[int, int, int], thickness: int) -> None:
    """Draws the outline of ``mask`` (H, W) bool onto ``image`` (H, W, 3) uint8 in place."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(image, contours, -1, color, thickness, cv2.LINE_8)


def draw_link_frames(image: np.ndarray, T_camera_link: dict[str, np.ndarray], camera, axis_m: float,
                     thickness: int) -> None:
    """Draws each link frame's x, y, z axes (``axis_m`` long, red, green, blue) projected into ``camera``, in place.

    T_camera_link: (4, 4) per link, link -> camera optical frame (m). Axes behind the camera are not drawn.
    """
    from .geometry import project

    T = np.stack(list(T_camera_link.values()))
    ends = np.concatenate([T[:, None, :3, 3], T[:, :3, 3][:, None] + axis_m * np.swapaxes(T[:, :3, :3], 1, 2)], axis=1)
    uv, z = project(ends.reshape(-1, 3), camera)
    uv, z = uv.reshape(len(T), 4, 2), z.reshape(len(T), 4)
    for points, depth in zip(uv, z):
        if np.any(depth <= 0.05) or not np.all(np.isfinite(points)):
            continue
        origin = tuple(int(round(c)) for c in points[0])
        for axis in range(3):
            end = tuple(int(round(c)) for c in points[axis + 1])
            cv2.line(image, origin, end, AXIS_COLORS[axis], thickness, cv2.LINE_AA)


def calibration_overlay(rgb: np.ndarray, camera, panels: list[tuple[str, np.ndarray, np.ndarray | None, dict]],
                        axis_m: float = 0.08) -> np.ndarray:
    """Panels side by side, (H, W x len(panels), 3) uint8: each ``(title, model mask, measured mask or None,
    T_camera_link)`` drawn over ``rgb``: the model's outline (red), the measured robot's outline (cyan), the
    link frames' axes (T_camera_link: (4, 4) per link, link -> camera)."""
    thickness = max(1, rgb.shape[1] // 480)
    out = []
    for title, model, measured, T_camera_link in panels:
        image = np.ascontiguousarray(rgb.copy())
        if measured is not None:
            draw_outline(image, measured, MEASURED_COLOR, thickness)
        draw_outline(image, model, MODEL_COLOR, thickness)
        draw_link_frames(image, T_camera_link, camera, axis_m, thickness + 1)
        out.append(corner_text(image, title))
    return np.hstack(out)


def corner_text(image: np.ndarray, text: str) -> np.ndarray:
    """``image`` (H, W, 3) uint8 RGB with ``text`` in white on black in its top-left corner (sized to the width)."""
    image = np.ascontiguousarray(image.copy())
    scale, weight = image.shape[1] / 640, max(1, int(image.shape[1] / 320))
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.7 * scale, weight)
    pad = int(6 * scale)
    cv2.rectangle(image, (0, 0), (w + 2 * pad, h + base + 2 * pad), (0, 0, 0), cv2.FILLED)
    cv2.putText(image, text, (pad, pad + h), cv2.FONT_HERSHEY_SIMPLEX, 0.7 * scale, (255, 255, 255), weight,
                cv2.LINE_AA)
    return image
