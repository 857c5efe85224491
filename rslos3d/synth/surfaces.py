"""``Surface``: a renderable triangle mesh in its own frame, with per-face albedo, texture and a label."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import trimesh

from ..contract import LABEL_ROBOT
from ..robot import RobotModel
from .textures import pattern_index


@dataclass(frozen=True)
class Material:
    """A Lambertian material: sRGB albedo (3,) in 0-1, optionally modulated by a procedural texture.

    ``pattern`` names a texture of ``textures.PATTERNS`` (None = plain), ``tile_m`` is one tile's
    size in metres and ``strength`` scales the modulation (0 = plain, 1 = full). ``shiny`` marks a
    specular surface (polished steel): the shading stays Lambertian, the stereo sensor profiles
    (``noise.StereoHolesConfig``) lose readings on it.
    """

    rgb: tuple[float, float, float]
    pattern: str | None = None
    tile_m: float = 0.2
    strength: float = 1.0
    shiny: bool = False


@dataclass(frozen=True, eq=False)
class Surface:
    """A mesh ready for the renderer, in its own frame (metres).

    Attributes:
        name: what it is ('floor', 'mug', 'wrist_roll_link'...).
        label: 0 background, 1 robot, 2 object.
        vertices: (V, 3) float64; faces: (F, 3) int32.
        face_rgb: (F, 3) float32 sRGB albedo in 0-1.
        face_pattern: (F,) int16 texture index (-1 plain); face_tile_m, face_strength: (F,) float32.
        texture: (H, W, 3) uint8 image texture or None; face_uv: (F, 3, 2) float32 UVs (OpenGL, v up) or None.
            Where given, the image texture replaces ``face_rgb`` for every face.
        face_shiny: (F,) bool specular faces, or None where no face is (``Material.shiny``).
    """

    name: str
    label: int
    vertices: np.ndarray
    faces: np.ndarray
    face_rgb: np.ndarray
    face_pattern: np.ndarray
    face_tile_m: np.ndarray
    face_strength: np.ndarray
    texture: np.ndarray | None = None
    face_uv: np.ndarray | None = None
    face_shiny: np.ndarray | None = None

    @property
    def n_faces(self) -> int:
        return len(self.faces)


def surface_from_parts(name: str, label: int, parts: Sequence[tuple[trimesh.Trimesh, Material]]) -> Surface:
    """One surface from meshes that each carry one material (e.g. a hammer's handle and head)."""
    vertices, faces, rgb, pattern, tile, strength, shiny = [], [], [], [], [], [], []
    offset = 0
    for mesh, material in parts:
        n = len(mesh.faces)
        vertices.append(np.asarray(mesh.vertices, dtype=np.float64))
        faces.append(np.asarray(mesh.faces, dtype=np.int64) + offset)
        offset += len(mesh.vertices)
        rgb.append(np.tile(np.asarray(material.rgb, dtype=np.float32), (n, 1)))
        pattern.append(np.full(n, -1 if material.pattern is None else pattern_index(material.pattern), np.int16))
        tile.append(np.full(n, material.tile_m, np.float32))
        strength.append(np.full(n, material.strength, np.float32))
        shiny.append(np.full(n, material.shiny, bool))
    face_shiny = np.concatenate(shiny)
    return Surface(name, label, np.concatenate(vertices), np.concatenate(faces).astype(np.int32),
                   np.concatenate(rgb), np.concatenate(pattern), np.concatenate(tile), np.concatenate(strength),
                   face_shiny=face_shiny if face_shiny.any() else None)


def surface_from_trimesh(name: str, label: int, mesh: trimesh.Trimesh, fallback_rgb: Sequence[float] | None = None,
                         pattern: str | None = None, tile_m: float = 0.2, strength: float = 0.0) -> Surface:
    """A surface from a trimesh, keeping its image texture or face/vertex colours when it has them.

    ``fallback_rgb`` (0-1) colours meshes without their own appearance (URDF material colour).
    """
    n = len(mesh.faces)
    rgb = np.tile(np.asarray(fallback_rgb if fallback_rgb is not None else (0.6, 0.6, 0.6), np.float32)[:3], (n, 1))
    texture, face_uv = None, None
    visual = mesh.visual
    if visual.kind == "texture" and getattr(visual, "uv", None) is not None and len(visual.uv) == len(mesh.vertices):
        image = _material_image(visual.material)
        if image is not None:
            texture = image
            face_uv = np.asarray(visual.uv, dtype=np.float32)[mesh.faces]
        else:
            rgb[:] = _material_color(visual.material, rgb[0])
    elif visual.kind == "texture":
        rgb[:] = _material_color(visual.material, rgb[0])
    elif visual.kind in ("face", "vertex") and fallback_rgb is None:
        rgb = (np.asarray(visual.face_colors, dtype=np.float32)[:, :3] / 255.0).astype(np.float32)
    return Surface(
        name, label, np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int32), rgb,
        np.full(n, -1 if pattern is None else pattern_index(pattern), np.int16),
        np.full(n, tile_m, np.float32), np.full(n, strength, np.float32), texture, face_uv,
    )


def robot_surfaces(robot: RobotModel) -> list[tuple[str, Surface]]:
    """(link, surface) for every visual of ``robot``, labelled robot, in the link frame."""
    surfaces = []
    for visual in robot.visual_meshes:
        fallback = None if visual.rgba is None else visual.rgba[:3]
        has_own_appearance = visual.mesh.visual.kind == "texture" or (
            visual.mesh.visual.kind in ("face", "vertex") and visual.rgba is None
        )
        surface = surface_from_trimesh(
            visual.link, LABEL_ROBOT, visual.mesh,
            fallback_rgb=None if has_own_appearance else (fallback if fallback is not None else (0.7, 0.7, 0.7)),
            # Painted plastic: a faint grain so GrabCut-like colour models see realistic variation.
            pattern="grain", tile_m=0.15, strength=0.25,
        )
        surfaces.append((visual.link, surface))
    return surfaces


def _material_image(material) -> np.ndarray | None:
    image = getattr(material, "image", None)
    if image is None:
        image = getattr(material, "baseColorTexture", None)
    if image is None:
        return None
    return np.asarray(image.convert("RGB"), dtype=np.uint8)


def _material_color(material, default: np.ndarray) -> np.ndarray:
    for attribute in ("diffuse", "main_color", "baseColorFactor"):
        color = getattr(material, attribute, None)
        if color is not None:
            color = np.asarray(color, dtype=np.float32).ravel()[:3]
            return color / 255.0 if color.max() > 1.0 else color
    return default
