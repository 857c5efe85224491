"""Stage: the static scene's colour behind a fixed camera, and the pixels of a frame that are not it.

A camera on a stand sees the same scene in every frame; only the robot and what it holds move. The arm sweeps show
that scene around the arm: per pixel, the median colour over the arm frames that do not show the robot there (its
label grown by ``robot_margin_px``) is the scene's colour (``SceneColour``, written to ``OUT/scene/`` as an image a
person can look at). In an object frame a pixel whose colour is not the scene's (``changed``), not a shadow of the
robot on it, and not the robot, is something the robot brought: the held object. That is positive evidence for the
pixels a stereo camera gives no reading on (a dark spoon, a black knife, a thin handle: ``no_reading``), and the
opposite for a hole that shows the scene's own colour (a shadow band beside a link: the scene, not the object).

A moving camera (a head on pan / tilt joints) sees another scene in every pose: no scene colour is made for it
(``camera_is_static``).

On composites (objects rendered into a recorded arm sweep, ``synth composite``) an object frame's scene pixels are
exactly those of one arm frame; in separately recorded sweeps they differ by the sensor's noise and the light's
drift, which is what ``noise_sigmas`` measures on the arm frames themselves (each against the median).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from .contract import REFERENCE_WIDTH_PX
from .errors import ConfigError, InputError, check_number
from .imageio import read_json, write_json_atomic, write_png
from .refine import distance_px, grown_mask_box

SCENE_FORMAT = "rslos3d.scene/1"


@dataclass(frozen=True)
class StaticSceneConfig:
    """How the static scene's colour is learned and a change from it told (pixel sizes at 640 px wide, scaled)."""

    enabled: bool = True
    """Learn the scene colour of every fixed camera from its arm sweeps and use it in both passes."""
    max_camera_motion_m: float = 0.002
    """A camera is fixed where its pose over the arm and object sweeps' frames moves less than this, m ..."""
    max_camera_motion_deg: float = 0.2
    """... and turns less than this, degrees."""
    min_frames: int = 3
    """A pixel's scene colour is the median of at least this many arm frames without the robot on it; fewer:
    unknown (no evidence either way)."""
    robot_margin_px: int = 4
    """The robot's label is grown by this before its pixels are left out of the median (its colour bleeds a few px
    past its outline; the stereo halo lies there), px at 640 wide."""
    change_min_level: float = 30.0
    """A pixel differs from the scene where one channel differs by more than this (8-bit levels) ..."""
    noise_sigmas: float = 4.0
    """... and by more than this many of the scene's own frame-to-frame spread (the arm frames' robust deviation
    from the median, one figure per camera): a scene pixel is called changed in well under 1 % of frames."""
    shadow_ratio: tuple[float, float] = (0.35, 0.95)
    """A pixel darker than the scene by a brightness ratio in this range ..."""
    shadow_chroma: float = 0.03
    """... with its chromaticity (r, g, b over their sum) within this of the scene's is the robot's shadow on the
    scene, not a change (real arms cast shadows that move with the pose; a dark object has another chromaticity than
    the surface it is seen against)."""

    def __post_init__(self) -> None:
        for name in ("max_camera_motion_m", "max_camera_motion_deg", "change_min_level", "noise_sigmas",
                     "shadow_chroma"):
            check_number(self, name, getattr(self, name), 0)
        check_number(self, "min_frames", self.min_frames, 1, integer=True)
        check_number(self, "robot_margin_px", self.robot_margin_px, 0, integer=True)
        ratio = self.shadow_ratio
        if not (isinstance(ratio, tuple) and len(ratio) == 2 and all(isinstance(v, (int, float)) for v in ratio)
                and 0 <= ratio[0] <= ratio[1] <= 1):
            raise ConfigError(self, "shadow_ratio", "two numbers (low, high) with 0 <= low <= high <= 1", ratio)


@dataclass(frozen=True, eq=False)
class SceneColour:
    """A fixed camera's static scene: ``rgb`` (H, W, 3) float32 median colour, NaN where fewer than ``min_frames``
    arm frames saw the pixel without the robot; ``noise_level`` its robust frame-to-frame spread (8-bit levels, the
    median absolute deviation scaled to a sigma); ``frames`` how many arm frames it came from."""

    rgb: np.ndarray
    noise_level: float
    frames: int

    @property
    def seen(self) -> np.ndarray:
        """(H, W) bool: pixels whose scene colour is known."""
        return np.isfinite(self.rgb[..., 0])


def camera_is_static(T_base_camera: Sequence[np.ndarray], config: StaticSceneConfig = StaticSceneConfig()) -> bool:
    """Whether the camera poses (each (4, 4), base frame) of a camera's frames all lie within the motion bounds of
    the first."""
    if len(T_base_camera) == 0:
        return False
    first = T_base_camera[0]
    for T in T_base_camera[1:]:
        if np.linalg.norm(T[:3, 3] - first[:3, 3]) > config.max_camera_motion_m:
            return False
        cos = (np.trace(first[:3, :3].T @ T[:3, :3]) - 1.0) / 2.0
        if np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) > config.max_camera_motion_deg:
            return False
    return True


def scene_colour(frames: Iterable[tuple[np.ndarray, np.ndarray]],
                 config: StaticSceneConfig = StaticSceneConfig()) -> SceneColour | None:
    """The scene colour behind a fixed camera from its arm frames, each (rgb (H, W, 3) uint8, robot (H, W) bool: the
    frame's robot label); None with fewer than ``min_frames`` frames."""
    stack, kernel = [], None
    for rgb, robot in frames:
        if kernel is None:
            size = 2 * max(0, round(config.robot_margin_px * rgb.shape[1] / REFERENCE_WIDTH_PX)) + 1
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
        grown = cv2.dilate(robot.astype(np.uint8), kernel).astype(bool)
        colour = rgb.astype(np.float32)
        colour[grown] = np.nan
        stack.append(colour)
    if len(stack) < config.min_frames:
        return None
    frames_rgb = np.stack(stack)  # (N, H, W, 3), NaN where the robot was
    counts = np.isfinite(frames_rgb[..., 0]).sum(axis=0)  # (H, W) frames that saw the pixel
    seen = counts >= config.min_frames
    # The per-pixel median of the frames that saw it: NaN sorts last, so the valid values lead each column.
    ordered = np.sort(frames_rgb, axis=0)
    low = np.maximum(counts - 1, 0)[None, ..., None] // 2
    high = counts[None, ..., None] // 2
    median = 0.5 * (np.take_along_axis(ordered, low, axis=0) + np.take_along_axis(ordered, high, axis=0))[0]
    median[~seen] = np.nan
    # The scene's frame-to-frame spread, on a sparse grid of its pixels (every 4th row and column is plenty).
    grid = (slice(None), slice(None, None, 4), slice(None, None, 4))
    deviation = np.abs(frames_rgb[grid] - median[grid[1:]]).max(axis=-1)
    deviation = deviation[np.isfinite(deviation)]
    noise = float(1.4826 * np.median(deviation)) if deviation.size else 0.0
    return SceneColour(median, noise, len(stack))


class SceneChange(NamedTuple):
    """One frame against its camera's static scene: ``changed`` (H, W) bool where its colour is not the scene's (and
    not a shadow on it), ``known`` (H, W) bool where the scene's colour is known (elsewhere ``changed`` is False);
    ``robot_margin_px`` the config's (px at 640 wide: how far from the robot a change may be the object's)."""

    changed: np.ndarray
    known: np.ndarray
    robot_margin_px: int


def scene_change(rgb: np.ndarray, scene: SceneColour, config: StaticSceneConfig = StaticSceneConfig(),
                 within: np.ndarray | None = None) -> SceneChange:
    """``rgb`` (H, W, 3) uint8 against ``scene`` (``changed``; ``known``: the scene's ``seen``), only inside the box
    of ``within`` (H, W) bool where given (the held-object region: the only place the change is asked about; outside
    it nothing is changed or known)."""
    if within is None:
        return SceneChange(changed(rgb, scene, config), scene.seen, config.robot_margin_px)
    v0, v1, u0, u1 = grown_mask_box(within, 0)
    found, known = np.zeros(within.shape, bool), np.zeros(within.shape, bool)
    if v1 > v0:
        box = (slice(v0, v1), slice(u0, u1))
        found[box] = changed(rgb[box], SceneColour(scene.rgb[box], scene.noise_level, scene.frames), config)
        known[box] = scene.seen[box]
    return SceneChange(found, known, config.robot_margin_px)


def extend_through_change(obj: np.ndarray, change: SceneChange, held: np.ndarray, robot: np.ndarray,
                          seeds: np.ndarray | None = None) -> np.ndarray:
    """``obj`` (H, W) bool with the changed pixels of ``seeds`` (H, W) bool (pass 1's object, for pass 2) and every
    8-connected piece of changed pixels that touches either, within ``held`` (H, W) bool (where a held object can be)
    and farther than ``change.robot_margin_px`` from ``robot`` (H, W) bool (its colour bleeds past its outline): the
    rest of an object whose readings were too few to grow through (a dark handle, a black blade), found by its colour
    against the scene."""
    guard_px = change.robot_margin_px * obj.shape[1] / REFERENCE_WIDTH_PX
    # Nothing is added outside the changes' box; grown by the guard, it holds every robot pixel that guards them.
    v0, v1, u0, u1 = grown_mask_box(held & change.changed, int(np.ceil(guard_px)) + 1)
    if v1 <= v0:
        return obj
    box = (slice(v0, v1), slice(u0, u1))
    allowed = change.changed[box] & held[box] & (distance_px(robot[box], guard_px) > guard_px)
    start = obj[box] | (seeds[box] & allowed) if seeds is not None else obj[box]
    candidates = allowed & ~start
    out = obj.copy()
    if not start.any() or not candidates.any():
        out[box] |= start
        return out
    count, pieces = cv2.connectedComponents((candidates | start).astype(np.uint8), connectivity=8)
    touching = np.unique(pieces[start])
    out[box] |= start | (np.isin(pieces, touching[touching > 0]) & candidates)
    return out


def changed(rgb: np.ndarray, scene: SceneColour, config: StaticSceneConfig = StaticSceneConfig()) -> np.ndarray:
    """(H, W) bool: pixels of ``rgb`` (H, W, 3) uint8 whose colour is not the scene's (``SceneColour``, same size)
    and is not a shadow on it; False where the scene is unknown."""
    if rgb.shape != scene.rgb.shape:
        raise InputError(None, "rgb", f"an image of the scene's size {scene.rgb.shape[1]}x{scene.rgb.shape[0]}",
                         f"{rgb.shape[1]}x{rgb.shape[0]}")
    colour = rgb.astype(np.float32)
    with np.errstate(invalid="ignore"):
        level = max(config.change_min_level, config.noise_sigmas * scene.noise_level)
        differs = np.abs(colour - scene.rgb).max(axis=-1) > level
        brightness, scene_brightness = colour.sum(axis=-1), scene.rgb.sum(axis=-1)
        ratio = brightness / np.maximum(scene_brightness, 1.0)
        chroma = colour / np.maximum(brightness, 1.0)[..., None]
        scene_chroma = scene.rgb / np.maximum(scene_brightness, 1.0)[..., None]
        low, high = config.shadow_ratio
        shadow = (ratio >= low) & (ratio <= high) & \
            (np.abs(chroma - scene_chroma).max(axis=-1) <= config.shadow_chroma)
    return differs & ~shadow & scene.seen


def write_scene(folder: Path, name: str, scene: SceneColour, camera_source: str) -> Path:
    """``folder/<name>.png`` (RGBA: the scene colour, alpha 0 where unknown) and its ``.json`` (format, camera,
    frames, noise level), each written atomically; returns the PNG's path."""
    seen = scene.seen
    rgba = np.zeros((*seen.shape, 4), np.uint8)
    rgba[seen, :3] = np.clip(np.round(scene.rgb[seen]), 0, 255).astype(np.uint8)
    rgba[seen, 3] = 255
    path = folder / f"{name}.png"
    write_png(path, rgba)
    write_json_atomic(folder / f"{name}.json", {"format": SCENE_FORMAT, "camera": camera_source,
                                                 "frames": scene.frames, "noise_level": round(scene.noise_level, 3)})
    return path


def read_scene(path: Path) -> SceneColour:
    """The scene ``write_scene`` wrote at ``path`` (the PNG; its JSON beside it)."""
    meta = read_json(path.with_suffix(".json"))
    if not isinstance(meta, dict) or meta.get("format") != SCENE_FORMAT:
        raise InputError(path.with_suffix(".json"), "format", SCENE_FORMAT, json.dumps(meta)[:80])
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None or image.ndim != 3 or image.shape[2] != 4:
        raise InputError(path, None, "an RGBA PNG of the scene colour", "unreadable or not RGBA")
    rgba = cv2.cvtColor(image, cv2.COLOR_BGRA2RGBA)
    rgb = rgba[..., :3].astype(np.float32)
    rgb[rgba[..., 3] == 0] = np.nan
    return SceneColour(rgb, float(meta["noise_level"]), int(meta["frames"]))
