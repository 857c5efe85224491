"""The SRN's training set, by robot supervision: arm-sweep frames with ``collect``'s arm labels (never ``gt/``).

Frames are read once and kept at the network's input size (a 640x480 sweep of 100 frames is
23 MB at 320x240). Each frame also carries the pixel where a held object would be (the grasp
point projected through FK), so foreground superposition occludes the gripper where a real
object would.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..contract import LABEL_ROBOT
from ..errors import InputError
from ..foreground import grasp_pixel
from ..imageio import read_label, read_rgb
from ..robot import RobotModel
from ..sweep import Sweep

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


@dataclass(frozen=True, eq=False)
class TrainingSet:
    """Arm frames at the network input size.

    images: (N, h, w, 3) uint8 RGB; robot: (N, h, w) bool arm labels; gripper_uv: (N, 2) float
    pixel of the grasp point at input size (NaN when off-image); keys: "<sweep>/<id>" per frame;
    image_size: (width, height) of the camera images they came from.
    """

    images: np.ndarray
    robot: np.ndarray
    gripper_uv: np.ndarray
    keys: tuple[str, ...]
    image_size: tuple[int, int]

    def __len__(self) -> int:
        return len(self.keys)

    def subset(self, index: np.ndarray) -> TrainingSet:
        return TrainingSet(self.images[index], self.robot[index], self.gripper_uv[index],
                           tuple(self.keys[i] for i in index), self.image_size)


def load_arm_frames(sweeps: Sequence[Sweep], labels_dir: Path, input_size: tuple[int, int], grasp_offset_m: float,
                    progress: Callable[[int], None] | None = None) -> TrainingSet:
    """Every labelled frame of the ``arm`` sweeps among ``sweeps``, with labels from ``labels_dir/<sweep>/<id>.png``.

    Frames without a label file (skipped by collect) are left out. Raises ``InputError`` when no
    arm frame is labelled, or when the sweeps' image sizes differ.
    """
    arm = [s for s in sweeps if s.kind == "arm"]
    images, robots, uvs, keys = [], [], [], []
    sizes = {s.camera.size for s in arm}
    if len(sizes) > 1:
        raise InputError(arm[0].json_path, "camera", "one image size across the arm sweeps",
                         ", ".join(f"{w}x{h}" for w, h in sizes))
    models: dict[Path, RobotModel] = {}
    for sweep in arm:
        robot = models.setdefault(sweep.robot.urdf, RobotModel(sweep.robot.urdf))
        for frame in sweep.frames:
            path = labels_dir / sweep.name / f"{frame.id}.png"
            if progress:
                progress(1)
            if not path.exists():
                continue
            try:
                rgb = read_rgb(sweep.rgb_path(frame.id))
            except InputError:
                continue
            try:
                label = read_label(path)
            except InputError:
                continue  # a label file damaged since collect wrote it: that frame is not training data
            images.append(cv2.resize(rgb, input_size, interpolation=cv2.INTER_AREA))
            robot_px = (label == LABEL_ROBOT).astype(np.uint8)
            robots.append(cv2.resize(robot_px, input_size, interpolation=cv2.INTER_NEAREST) > 0)
            scale = np.array([input_size[0] / sweep.camera.width, input_size[1] / sweep.camera.height])
            uvs.append(_grasp_pixel(robot, sweep, frame.joints, grasp_offset_m) * scale)
            keys.append(f"{sweep.name}/{frame.id}")
    if not keys:
        raise InputError(labels_dir, None, "labelled frames of at least one arm sweep (kind 'arm')",
                         f"none among {len(arm)} arm sweeps")
    return TrainingSet(np.stack(images), np.stack(robots), np.stack(uvs), tuple(keys), next(iter(sizes)))


def _grasp_pixel(robot: RobotModel, sweep: Sweep, joints, grasp_offset_m: float) -> np.ndarray:
    """(2,) grasp pixel of one frame (``foreground.grasp_pixel``); NaN when not in view."""
    T_base_link = robot.forward_kinematics(robot.joint_vector(joints))
    uv = grasp_pixel(T_base_link, robot.camera_pose(T_base_link, sweep.camera), sweep.robot.gripper_link,
                     sweep.camera, grasp_offset_m)
    return np.full(2, np.nan) if uv is None else uv


def load_backgrounds(sweeps: Sequence[Sweep], folders: Sequence[Path], input_size: tuple[int, int],
                     max_images: int = 400, seed: int = 0) -> list[np.ndarray]:
    """Background images at ``input_size``: every frame of the ``background`` sweeps, then images found in ``folders``.

    Folder images are centre-cropped to the input's aspect ratio before resizing; at most
    ``max_images`` folder images are used (picked by seed).
    """
    out = []
    for sweep in (s for s in sweeps if s.kind == "background"):
        for frame in sweep.frames:
            try:
                out.append(cv2.resize(read_rgb(sweep.rgb_path(frame.id)), input_size, interpolation=cv2.INTER_AREA))
            except InputError:
                continue
    files: list[Path] = []
    for folder in map(Path, folders):
        if not folder.is_dir():
            raise InputError(folder, None, "a folder of background images", "not a folder")
        found = sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
        if not found:
            raise InputError(folder, None, f"images ({', '.join(IMAGE_SUFFIXES)})", "none")
        files += found
    if len(files) > max_images:
        files = [files[i] for i in sorted(np.random.default_rng(seed).permutation(len(files))[:max_images])]
    width, height = input_size
    for path in files:
        image = read_rgb(path)
        h, w = image.shape[:2]
        if w * height > h * width:
            crop = h * width // height
            image = image[:, (w - crop) // 2:(w - crop) // 2 + crop]
        else:
            crop = w * height // width
            image = image[(h - crop) // 2:(h - crop) // 2 + crop]
        out.append(cv2.resize(image, input_size, interpolation=cv2.INTER_AREA))
    return out


def split_by_frame(count: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Train and validation frame indices: a seeded permutation, at least one frame in each when ``count`` ≥ 2."""
    order = np.random.default_rng(seed).permutation(count)
    n_val = int(round(count * val_fraction))
    n_val = min(max(n_val, 1 if count >= 2 and val_fraction > 0 else 0), count - 1)
    return np.sort(order[n_val:]), np.sort(order[:n_val])
