"""The paper's SRN augmentation, reproducible by seed: background substitution and foreground superposition.

- **Background substitution** (``bg``): the arm's pixels are pasted onto another image of the
  robot's surroundings (its own ``background`` sweep, or any folder of images the user gives).
- **Foreground superposition** (``fg``): an alpha-matted object crop, randomly scaled and
  rotated, is laid over the gripper as a held object would be; its pixels become background.
  Crops come from a COCO-format dataset (image + instance masks) or, by default, from
  procedural shapes with random textures.
- **Photometric** jitter (brightness, contrast, saturation, hue, noise) and horizontal **flip**.

``mode`` picks the paper's ablation: ``orig`` (neither), ``fg``, ``bg``, ``fgbg`` (both on
every sample) and ``all`` (each sample drawn from orig / fg / bg / fgbg with equal odds, the
union of the four training sets). All arrays here are at the network's input size.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError, check_choice
from ..imageio import read_rgb

AUGMENT_MODES = ("orig", "fg", "bg", "fgbg", "all")


@dataclass(frozen=True)
class AugmentConfig:
    """Which augmentations run and how strongly."""

    mode: str = "all"
    """One of ``AUGMENT_MODES`` (the paper's ablation rows: Orig, FG, BG, FGBG, all)."""
    photometric: bool = True
    """Brightness / contrast / saturation / hue jitter and sensor noise."""
    flip: bool = True
    """Horizontal flip with probability 1/2."""
    crop_size_range: tuple[float, float] = (0.06, 0.45)
    """Longest side of a superposed crop, as a fraction of the image height, drawn log-uniformly
    (held objects span this range; most are small)."""
    crop_jitter: float = 0.06
    """Crop centre offset from the gripper pixel, standard deviation as a fraction of the image width."""
    crops_per_sample: tuple[int, int] = (1, 2)
    """Crops superposed per ``fg`` sample (inclusive range)."""
    behind_probability: float = 0.5
    """Share of crops laid behind the arm instead of over it: a held object sits between the
    fingers, and the fingers in front of it must stay arm."""
    brightness: float = 0.3
    """Brightness gain drawn from 1 ± this."""
    contrast: float = 0.3
    """Contrast gain drawn from 1 ± this."""
    saturation: float = 0.3
    """Saturation gain drawn from 1 ± this."""
    hue_deg: float = 8.0
    """Hue shift drawn from ± this, degrees."""
    noise_sigma: float = 4.0
    """Largest Gaussian pixel noise standard deviation, 8-bit units."""

    def __post_init__(self) -> None:
        check_choice(self, "mode", self.mode, AUGMENT_MODES)


@dataclass(frozen=True, eq=False)
class Crop:
    """An object crop: (h, w, 3) uint8 RGB and (h, w) float32 alpha in [0, 1]."""

    rgb: np.ndarray
    alpha: np.ndarray


def procedural_crops(count: int, rng: np.random.Generator, size_px: int = 128) -> list[Crop]:
    """``count`` random shapes (ellipses, polygons, rounded boxes, blob unions) with random textures.

    Shapes are drawn at 4x and area-downsampled so their alpha edges are anti-aliased; textures
    mix a base colour (anywhere from grey to saturated), stripes, checks or smooth noise, and a
    shading gradient as a lit 3D object would show.
    """
    crops = []
    big = size_px * 4
    for _ in range(count):
        mask = np.zeros((big, big), np.uint8)
        for _ in range(rng.integers(1, 4)):
            _draw_shape(mask, rng, big)
        alpha = cv2.resize(mask, (size_px, size_px), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
        rgb = _texture(rng, size_px)
        crop = _trimmed(rgb, alpha)
        if crop is not None:
            crops.append(crop)
    return crops


def _trimmed(rgb: np.ndarray, alpha: np.ndarray, threshold: float = 0.01, min_px: int = 16) -> Crop | None:
    """The crop of ``rgb`` (h, w, 3) and ``alpha`` (h, w) to the box of alpha > ``threshold``; None below ``min_px``
    pixels."""
    ys, xs = np.nonzero(alpha > threshold)
    if len(ys) < min_px:
        return None
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    return Crop(rgb[y0:y1, x0:x1].copy(), alpha[y0:y1, x0:x1].copy())


#: ``rendered_crops``: the virtual camera's distance from the shape (m) and the fraction of the image
#: width the shape's bounding sphere spans (its scale in the crop comes later, from ``crop_size_range``).
RENDER_DISTANCE_M, RENDER_FILL = 0.6, 0.96
#: Primitive size ranges (m): box edges, cylinder and capsule radii and lengths, ellipsoid
#: semi-axes — the range of graspable household objects.
BOX_EDGE_M, ELLIPSOID_AXIS_M = (0.02, 0.2), (0.02, 0.09)
CYLINDER_RADIUS_M, CYLINDER_LENGTH_M = (0.01, 0.06), (0.03, 0.25)
CAPSULE_RADIUS_M, CAPSULE_LENGTH_M = (0.01, 0.05), (0.02, 0.2)


def rendered_crops(count: int, rng: np.random.Generator, size_px: int = 96) -> list[Crop]:
    """``count`` crops of 3D shapes ray cast with shading and shadows (the synth renderer), random textures.

    Shapes: the synth's procedural objects (mug, bowl, banana, hammer...) and boxes, cylinders,
    capsules and ellipsoids of random size, each recoloured (colour drawn as in ``procedural_crops``,
    one of the renderer's textures) and seen from a random direction under random lighting.
    Rendered at twice ``size_px`` and area-downsampled, so alpha edges are anti-aliased.
    """
    import trimesh

    from ..camera import Camera
    from ..contract import LABEL_OBJECT
    from ..synth.objects import PROCEDURAL_OBJECTS
    from ..synth.render import LightingConfig, Placed, render
    from ..synth.surfaces import Material, surface_from_parts
    from ..synth.textures import PATTERNS
    from ..transforms import make_T

    crops: list[Crop] = []
    big = 2 * size_px
    distance_m = RENDER_DISTANCE_M
    for _ in range(count):
        kind = int(rng.integers(0, len(PROCEDURAL_OBJECTS) + 4))
        names = list(PROCEDURAL_OBJECTS)
        if kind < len(names):
            base = PROCEDURAL_OBJECTS[names[kind]]()
            mesh = trimesh.Trimesh(base.vertices, base.faces, process=False)
        elif kind == len(names):
            mesh = trimesh.creation.box(extents=rng.uniform(*BOX_EDGE_M, 3))
        elif kind == len(names) + 1:
            mesh = trimesh.creation.cylinder(radius=rng.uniform(*CYLINDER_RADIUS_M),
                                             height=rng.uniform(*CYLINDER_LENGTH_M), sections=24)
        elif kind == len(names) + 2:
            mesh = trimesh.creation.capsule(radius=rng.uniform(*CAPSULE_RADIUS_M),
                                            height=rng.uniform(*CAPSULE_LENGTH_M))
        else:
            mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
            mesh.apply_scale(rng.uniform(*ELLIPSOID_AXIS_M, 3))
        mesh.apply_translation(-mesh.bounding_box.centroid)
        rgb = _texture(rng, 1)[0, 0].astype(np.float32) / 255.0
        pattern = PATTERNS[int(rng.integers(0, len(PATTERNS)))] if rng.random() < 0.6 else None
        material = Material(tuple(float(c) for c in rgb), pattern, float(rng.uniform(0.03, 0.2)),
                            float(rng.uniform(0.2, 1.0)))
        surface = surface_from_parts("crop", LABEL_OBJECT, [(mesh, material)])
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        radius = float(np.max(np.linalg.norm(mesh.vertices, axis=1)))
        focal = RENDER_FILL / 2 * big * distance_m / max(radius, 1e-3)
        camera = Camera(big, big, np.array([[focal, 0, (big - 1) / 2], [0, focal, (big - 1) / 2], [0, 0, 1]]),
                        np.zeros(5), 0.001, "crop", np.eye(4))
        direction = rng.normal(size=3)
        lighting = LightingConfig(ambient=float(rng.uniform(0.15, 0.45)), key_intensity=float(rng.uniform(0.4, 1.0)),
                                  key_direction_world=tuple(float(v) for v in direction / np.linalg.norm(direction)),
                                  fill_intensity=float(rng.uniform(0.0, 0.6)), fill_position_world_m=(0.5, -0.5, -1.0))
        view = render([Placed(surface, make_T(R, None))], camera, make_T(None, np.array([0, 0, -distance_m])), rng,
                      lighting)
        alpha = cv2.resize((view.label == LABEL_OBJECT).astype(np.float32), (size_px, size_px),
                           interpolation=cv2.INTER_AREA)
        image = cv2.resize(view.rgb, (size_px, size_px), interpolation=cv2.INTER_AREA)
        crop = _trimmed(image, alpha)
        if crop is not None:
            crops.append(crop)
    return crops


def _draw_shape(mask: np.ndarray, rng: np.random.Generator, big: int) -> None:
    c = (int(rng.uniform(0.3, 0.7) * big), int(rng.uniform(0.3, 0.7) * big))
    kind = rng.integers(0, 4)
    if kind == 3:  # a bar: handles, tools, markers
        length, thickness = rng.uniform(0.5, 0.95) * big, rng.uniform(0.03, 0.12) * big
        bar = cv2.boxPoints(((big / 2, big / 2), (length, thickness), float(rng.uniform(0, 180)))).astype(np.int32)
        cv2.fillPoly(mask, [bar], 255)
        return
    if kind == 0:
        axes = (int(rng.uniform(0.1, 0.4) * big), int(rng.uniform(0.05, 0.35) * big))
        cv2.ellipse(mask, c, axes, float(rng.uniform(0, 180)), 0, 360, 255, -1)
    elif kind == 1:
        n = int(rng.integers(3, 9))
        angles = np.sort(rng.uniform(0, 2 * np.pi, n))
        radii = rng.uniform(0.1, 0.4, n) * big
        points = np.stack([c[0] + radii * np.cos(angles), c[1] + radii * np.sin(angles)], 1).astype(np.int32)
        cv2.fillPoly(mask, [points], 255)
    else:
        w, h = rng.uniform(0.1, 0.35, 2) * big
        box = cv2.boxPoints(((c[0], c[1]), (2 * w, 2 * h), float(rng.uniform(0, 180)))).astype(np.int32)
        cv2.fillPoly(mask, [box], 255)
        cv2.polylines(mask, [box], True, 255, int(rng.uniform(0.02, 0.08) * big), cv2.LINE_AA)


def _texture(rng: np.random.Generator, size: int) -> np.ndarray:
    # A quarter dark and a quarter grey or white: the colours of most robots, hence the hardest negatives.
    tone = rng.random()
    if tone < 0.25:
        hsv = np.array([[[rng.uniform(0, 180), rng.uniform(0, 255), rng.uniform(5, 60)]]], np.float32)
    elif tone < 0.5:
        hsv = np.array([[[rng.uniform(0, 180), rng.uniform(0, 40), rng.uniform(120, 255)]]], np.float32)
    else:
        hsv = np.array([[[rng.uniform(0, 180), rng.uniform(0, 255), rng.uniform(40, 255)]]], np.float32)
    base = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32)[0, 0]
    image = np.broadcast_to(base, (size, size, 3)).copy()
    kind = rng.integers(0, 4)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    if kind == 1:  # stripes
        angle = rng.uniform(0, np.pi)
        period = rng.uniform(0.05, 0.3)
        stripes = (np.sin(2 * np.pi * (xx * np.cos(angle) + yy * np.sin(angle)) / period) > 0)[..., None]
        other = rng.uniform(0, 255, 3).astype(np.float32)
        image = np.where(stripes, image, other)
    elif kind == 2:  # checks
        period = rng.uniform(0.08, 0.3)
        checks = ((np.floor(xx / period) + np.floor(yy / period)) % 2 == 0)[..., None]
        image = np.where(checks, image, rng.uniform(0, 255, 3).astype(np.float32))
    elif kind == 3:  # smooth noise
        cells = int(rng.integers(3, 12))
        noise = cv2.resize(rng.uniform(-1, 1, (cells, cells, 3)).astype(np.float32), (size, size),
                           interpolation=cv2.INTER_CUBIC)
        image = image + noise * rng.uniform(20, 80)
    direction = rng.normal(size=2)
    shading = 1.0 + rng.uniform(0.1, 0.5) * ((xx - 0.5) * direction[0] + (yy - 0.5) * direction[1])
    image = image * shading[..., None]
    return np.clip(image, 0, 255).astype(np.uint8)


def coco_crops(annotation_file: Path, image_root: Path | None = None, max_crops: int = 500,
               min_area_px: int = 400, seed: int = 0) -> list[Crop]:
    """Alpha-matted crops of the instances of a COCO-format dataset (up to ``max_crops``, picked by seed).

    ``image_root``: the folder ``file_name`` paths are relative to (default: the annotation file's).
    """
    import contextlib
    import io

    from pycocotools.coco import COCO

    from ..coco_masks import annotation_mask

    annotation_file = Path(annotation_file)
    try:
        data = json.loads(annotation_file.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise InputError(annotation_file, None, "a COCO annotation JSON file", f"unreadable ({error})") from None
    for key in ("images", "annotations"):
        if not isinstance(data, dict) or not isinstance(data.get(key), list):
            raise InputError(annotation_file, key, "a list (COCO instances format)", "missing")
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints progress
        coco = COCO()
        coco.dataset = data
        coco.createIndex()
    root = Path(image_root) if image_root else annotation_file.parent
    annotations = [a for a in data["annotations"] if a.get("area", 0) >= min_area_px and not a.get("iscrowd", 0)]
    order = np.random.default_rng(seed).permutation(len(annotations))[:max_crops]
    crops, images = [], {}
    for index in order:
        annotation = annotations[index]
        info = coco.imgs[annotation["image_id"]]
        if info["id"] not in images:
            images[info["id"]] = read_rgb(root / info["file_name"])
        rgb = images[info["id"]]
        # Not coco.annToMask: pycocotools' decoder emits a NumPy 2 DeprecationWarning on every call.
        mask = annotation_mask(annotation, info["height"], info["width"]).astype(np.float32)
        if mask.shape != rgb.shape[:2]:
            raise InputError(annotation_file, f"annotations[id={annotation.get('id')}]",
                             f"a mask of the image's size {rgb.shape[1]}x{rgb.shape[0]}",
                             f"{mask.shape[1]}x{mask.shape[0]}")
        crop = _trimmed(rgb, mask, threshold=0.0, min_px=1)
        if crop is not None:
            crops.append(Crop(crop.rgb, cv2.GaussianBlur(crop.alpha, (3, 3), 0)))
    return crops


def substitute_background(rgb: np.ndarray, robot: np.ndarray, background: np.ndarray) -> np.ndarray:
    """The robot's pixels of ``rgb`` over ``background`` (both (H, W, 3) uint8), edges feathered by 1 px."""
    alpha = cv2.GaussianBlur(robot.astype(np.float32), (3, 3), 0)[..., None]
    return (alpha * rgb + (1 - alpha) * background).astype(np.uint8)


def superpose(rgb: np.ndarray, robot: np.ndarray, crop: Crop, center_uv: tuple[float, float], size_px: float,
              angle_deg: float, behind: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``crop`` scaled to ``size_px`` (longest side), rotated, laid over ``rgb`` at ``center_uv``.

    Returns the new image and the robot mask with the crop's pixels (alpha > 0.5) removed. With
    ``behind`` the crop is hidden wherever the robot is (the arm in front of it keeps its label).
    """
    h, w = crop.alpha.shape
    scale = size_px / max(h, w)
    matrix = cv2.getRotationMatrix2D((w / 2, h / 2), angle_deg, scale)
    matrix[:, 2] += np.array(center_uv) - np.array([w / 2, h / 2])
    height, width = rgb.shape[:2]
    warped_rgb = cv2.warpAffine(crop.rgb, matrix, (width, height), flags=cv2.INTER_LINEAR)
    alpha = cv2.warpAffine(crop.alpha, matrix, (width, height), flags=cv2.INTER_LINEAR)[..., None]
    if behind:
        alpha = alpha * (1 - cv2.GaussianBlur(robot.astype(np.float32), (3, 3), 0))[..., None]
    out = (alpha * warped_rgb + (1 - alpha) * rgb).astype(np.uint8)
    return out, robot & (alpha[..., 0] <= 0.5)


def photometric(rgb: np.ndarray, rng: np.random.Generator, config: AugmentConfig) -> np.ndarray:
    """Brightness, contrast, saturation and hue jitter, then Gaussian noise; (H, W, 3) uint8 in and out."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV).astype(np.float32)
    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-config.hue_deg, config.hue_deg) / 2) % 180  # OpenCV hue: 2 deg per unit
    hsv[..., 1] *= rng.uniform(1 - config.saturation, 1 + config.saturation)
    image = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32)
    mean = image.mean()
    image = (image - mean) * rng.uniform(1 - config.contrast, 1 + config.contrast) + mean
    image *= rng.uniform(1 - config.brightness, 1 + config.brightness)
    image += rng.normal(0, rng.uniform(0, config.noise_sigma), image.shape).astype(np.float32)
    return np.clip(image, 0, 255).astype(np.uint8)


def augment(rgb: np.ndarray, robot: np.ndarray, gripper_uv: tuple[float, float] | None, rng: np.random.Generator,
            backgrounds: list[np.ndarray], crops: list[Crop], config: AugmentConfig) -> tuple[np.ndarray, np.ndarray]:
    """One augmented training sample.

    Args:
        rgb: (H, W, 3) uint8 frame at the network input size; robot: (H, W) bool arm label.
        gripper_uv: where a held object would be (px, same size), None to use the image centre.
        backgrounds: (H, W, 3) uint8 images for ``bg``; crops: object crops for ``fg``.
    Returns:
        The augmented image and label.
    """
    mode = config.mode if config.mode != "all" else ("orig", "fg", "bg", "fgbg")[rng.integers(0, 4)]
    height, width = rgb.shape[:2]
    if "bg" in mode and backgrounds:
        rgb = substitute_background(rgb, robot, backgrounds[rng.integers(0, len(backgrounds))])
    if "fg" in mode and crops:
        cu, cv = gripper_uv if gripper_uv is not None else (width / 2, height / 2)
        for _ in range(rng.integers(config.crops_per_sample[0], config.crops_per_sample[1] + 1)):
            center = (cu + rng.normal(0, config.crop_jitter * width), cv + rng.normal(0, config.crop_jitter * width))
            size = np.exp(rng.uniform(*np.log(config.crop_size_range))) * height
            behind = bool(rng.random() < config.behind_probability)
            rgb, robot = superpose(rgb, robot, crops[rng.integers(0, len(crops))], center, size, rng.uniform(0, 360),
                                   behind)
    if config.photometric:
        rgb = photometric(rgb, rng, config)
    if config.flip and rng.random() < 0.5:
        rgb, robot = rgb[:, ::-1], robot[:, ::-1]
    return np.ascontiguousarray(rgb), np.ascontiguousarray(robot)


def preview(images: np.ndarray, robot: np.ndarray, gripper_uv: np.ndarray, backgrounds: list[np.ndarray],
            crops: list[Crop], config: AugmentConfig, seed: int, count: int = 12, columns: int = 4) -> np.ndarray:
    """A contact sheet of ``count`` augmented samples, the robot label tinted blue: (rows*h, columns*w, 3) uint8."""
    rng = np.random.default_rng([seed, 424242])
    tiles = []
    for _ in range(count):
        i = int(rng.integers(0, len(images)))
        uv = None if not np.all(np.isfinite(gripper_uv[i])) else tuple(gripper_uv[i])
        rgb, label = augment(images[i], robot[i], uv, rng, backgrounds, crops, config)
        tile = rgb.astype(np.float32)
        tile[label] = 0.6 * tile[label] + 0.4 * np.array([40, 110, 255], np.float32)
        tiles.append(tile.astype(np.uint8))
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    return np.vstack([np.hstack(tiles[r:r + columns]) for r in range(0, len(tiles), columns)])
