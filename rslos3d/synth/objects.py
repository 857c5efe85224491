"""Objects to hold: procedural YCB-like objects (mug, bowl, banana, ...) and any textured mesh file.

Every object is a ``Surface`` labelled object (2), in its own frame like the YCB scans:
z up, resting on z = 0, metres.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import trimesh

from ..contract import LABEL_OBJECT
from ..errors import InputError
from ..robot import load_mesh_file
from .surfaces import (
    Material,
    Surface,
    surface_from_parts,
    surface_from_trimesh,
)


def tube(path: np.ndarray, radii: np.ndarray, sections: int = 16) -> trimesh.Trimesh:
    """A closed tube of circular cross-section along a polyline ``path`` (N, 3) with ``radii`` (N,) metres."""
    path = np.asarray(path, dtype=float)
    tangents = np.gradient(path, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    helper = np.where(np.abs(tangents[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    normal = np.cross(tangents, helper)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    binormal = np.cross(tangents, normal)
    angles = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    ring = np.cos(angles)[None, :, None] * normal[:, None] + np.sin(angles)[None, :, None] * binormal[:, None]
    vertices = (path[:, None] + radii[:, None, None] * ring).reshape(-1, 3)
    n = len(path)
    faces = []
    for i in range(n - 1):
        for j in range(sections):
            a, b = i * sections + j, i * sections + (j + 1) % sections
            c, d = a + sections, b + sections
            faces += [[a, b, d], [a, d, c]]
    caps = np.array([path[0], path[-1]])
    start, end = len(vertices), len(vertices) + 1
    for j in range(sections):
        faces.append([start, (j + 1) % sections, j])
        faces.append([end, (n - 1) * sections + j, (n - 1) * sections + (j + 1) % sections])
    return trimesh.Trimesh(np.vstack([vertices, caps]), np.array(faces), process=False)


def _revolved(profile_rz: list[tuple[float, float]], sections: int = 48) -> trimesh.Trimesh:
    return trimesh.creation.revolve(np.asarray(profile_rz, dtype=float), sections=sections)


def mug() -> Surface:
    """Dark ceramic mug with a handle (dark like the robot's joints)."""
    body = _revolved([(0, 0), (0.04, 0), (0.041, 0.095), (0.037, 0.095), (0.036, 0.006), (0, 0.006)])
    t = np.linspace(-np.pi / 2, np.pi / 2, 20)
    handle = tube(np.stack([0.04 + 0.028 * np.cos(t), np.zeros_like(t), 0.05 + 0.03 * np.sin(t)], 1),
                  np.full(20, 0.007))
    material = Material((0.1, 0.11, 0.14), "speckle", 0.08, 0.3)
    return surface_from_parts("mug", LABEL_OBJECT, [(body, material), (handle, material)])


def bowl() -> Surface:
    """Saturated blue plastic bowl."""
    r = np.linspace(0.0, 1.0, 12)
    outer = [(0.075 * np.sin(a * np.pi / 2) + 0.005, 0.055 * (1 - np.cos(a * np.pi / 2))) for a in r]
    inner = [(0.072 * np.sin(a * np.pi / 2), 0.004 + 0.051 * (1 - np.cos(a * np.pi / 2))) for a in r[::-1]]
    body = _revolved([(0, 0)] + outer + inner)
    return surface_from_parts("bowl", LABEL_OBJECT, [(body, Material((0.1, 0.25, 0.8), "paint", 0.1, 0.5))])


def banana() -> Surface:
    """Yellow banana: a tapered tube along an arc, with brown tips."""
    t = np.linspace(-0.9, 0.9, 28)
    path = np.stack([0.11 * np.sin(t), 0.11 * (1 - np.cos(t)) - 0.04, np.full_like(t, 0.018)], 1)
    radii = 0.017 * np.sqrt(np.clip(1 - (t / 0.95) ** 2, 0.05, 1))
    body = tube(path, radii)
    return surface_from_parts("banana", LABEL_OBJECT, [(body, Material((0.92, 0.78, 0.12), "speckle", 0.05, 0.35))])


def apple() -> Surface:
    """Red apple: a revolved, slightly flattened sphere with a dimple."""
    a = np.linspace(0, np.pi, 24)
    profile = [(0.037 * np.sin(x) * (1 + 0.08 * np.sin(x)), 0.036 * (1 - np.cos(x)) + 0.004 * np.sin(2 * x)) for x in a]
    profile[0] = (0.0, 0.003)
    profile[-1] = (0.0, 0.068)
    body = _revolved(profile)
    stem = tube(np.array([[0, 0, 0.066], [0.002, 0, 0.072], [0.005, 0, 0.078]]), np.full(3, 0.002), 8)
    return surface_from_parts("apple", LABEL_OBJECT, [(body, Material((0.78, 0.08, 0.07), "grain", 0.04, 0.5)),
                                                       (stem, Material((0.3, 0.2, 0.08)))])


def brick() -> Surface:
    """Orange foam brick."""
    box = trimesh.creation.box(extents=(0.05, 0.075, 0.05))
    box.apply_translation((0, 0, 0.025))
    return surface_from_parts("brick", LABEL_OBJECT, [(box, Material((0.95, 0.42, 0.1), "speckle", 0.03, 0.6))])


def marker() -> Surface:
    """Whiteboard marker: off-white barrel (light like the robot's shell) and a black cap, lying along y."""
    barrel = trimesh.creation.cylinder(radius=0.009, height=0.09, sections=24)
    cap = trimesh.creation.cylinder(radius=0.0105, height=0.035, sections=24)
    cap.apply_translation((0, 0, 0.0625))
    for part in (barrel, cap):
        part.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
        part.apply_translation((0, 0, 0.0105))
    return surface_from_parts("marker", LABEL_OBJECT, [(barrel, Material((0.9, 0.9, 0.87), "label", 0.1, 0.3)),
                                                        (cap, Material((0.05, 0.05, 0.06)))])


def hammer() -> Surface:
    """Claw hammer: wooden handle, grey steel head."""
    handle = trimesh.creation.box(extents=(0.028, 0.27, 0.022))
    handle.apply_translation((0, -0.02, 0.016))
    head = trimesh.creation.box(extents=(0.11, 0.03, 0.032))
    head.apply_translation((0.01, 0.13, 0.016))
    return surface_from_parts("hammer", LABEL_OBJECT, [(handle, Material((0.62, 0.42, 0.22), "wood", 0.3, 1.0)),
                                                        (head, Material((0.42, 0.43, 0.45), "grain", 0.05, 0.3))])


def plate() -> Surface:
    """White ceramic plate (light like the robot's shell)."""
    body = _revolved([(0, 0), (0.06, 0), (0.1, 0.012), (0.105, 0.02), (0.098, 0.02), (0.06, 0.006), (0, 0.006)])
    return surface_from_parts("plate", LABEL_OBJECT, [(body, Material((0.93, 0.93, 0.9), "paint", 0.1, 0.4))])


def can() -> Surface:
    """Soup can: red and white printed label, metal lids."""
    label = trimesh.creation.cylinder(radius=0.033, height=0.09, sections=32)
    label.apply_translation((0, 0, 0.05))
    lid = trimesh.creation.cylinder(radius=0.031, height=0.1, sections=32)
    lid.apply_translation((0, 0, 0.05))
    return surface_from_parts("can", LABEL_OBJECT, [(label, Material((0.85, 0.12, 0.1), "label", 0.12, 1.0)),
                                                     (lid, Material((0.7, 0.7, 0.72)))])


def _box(extents: tuple[float, float, float], center: tuple[float, float, float]) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=extents)
    box.apply_translation(center)
    return box


def fork() -> Surface:
    """Steel table fork lying along y: a flat handle 4 mm thick, a neck and four tines 1.8 mm wide (a thin object)."""
    steel = Material((0.62, 0.63, 0.66), "grain", 0.02, 0.25, shiny=True)
    parts = [(_box((0.014, 0.11, 0.004), (0, -0.045, 0.002)), steel),
             (_box((0.008, 0.03, 0.003), (0, 0.025, 0.0015)), steel),
             (_box((0.024, 0.012, 0.003), (0, 0.046, 0.0015)), steel)]
    for x in (-0.0105, -0.0035, 0.0035, 0.0105):
        parts.append((_box((0.0018, 0.038, 0.0025), (x, 0.071, 0.00125)), steel))
    return surface_from_parts("fork", LABEL_OBJECT, parts)


def spoon() -> Surface:
    """Steel tea spoon lying along y: a thin handle and a shallow ellipsoidal bowl 1 cm deep."""
    return _spoon("spoon", Material((0.66, 0.67, 0.7), "grain", 0.02, 0.2, shiny=True))


def _spoon(name: str, material: Material) -> Surface:
    """A tea spoon of ``material`` lying along y: a handle 10 x 120 x 3 mm and a shallow bowl 38 x 56 x 10 mm."""
    bowl = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    bowl.apply_scale((0.019, 0.028, 0.005))
    bowl.apply_translation((0, 0.06, 0.005))
    return surface_from_parts(name, LABEL_OBJECT,
                              [(_box((0.01, 0.12, 0.003), (0, -0.028, 0.0015)), material), (bowl, material)])


def screwdriver() -> Surface:
    """Screwdriver lying along y: a red plastic handle 26 mm across and a 6 mm steel shaft with a flat tip."""
    handle = trimesh.creation.cylinder(radius=0.013, height=0.1, sections=24)
    shaft = trimesh.creation.cylinder(radius=0.003, height=0.1, sections=12)
    tip = _box((0.007, 0.012, 0.0015), (0, 0, 0))
    for part, offset in ((handle, -0.05), (shaft, 0.05)):
        part.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, (1, 0, 0)))
        part.apply_translation((0, offset, 0.013))
    tip.apply_translation((0, 0.106, 0.013))
    return surface_from_parts("screwdriver", LABEL_OBJECT, [(handle, Material((0.8, 0.1, 0.08), "stripes", 0.02, 0.3)),
                                                             (shaft, Material((0.55, 0.56, 0.6))),
                                                             (tip, Material((0.55, 0.56, 0.6)))])


def dice() -> Surface:
    """A white 16 mm die with black pips (mostly hidden by the fingers that hold it)."""
    return surface_from_parts("dice", LABEL_OBJECT, [(_box((0.016, 0.016, 0.016), (0, 0, 0.008)),
                                                      Material((0.92, 0.92, 0.9), "dots", 0.008, 0.8))])


def small_cube() -> Surface:
    """A 17 mm grey-blue plastic cube (a small part: a few pixels at 2 m)."""
    return surface_from_parts("small_cube", LABEL_OBJECT, [(_box((0.017, 0.017, 0.017), (0, 0, 0.0085)),
                                                            Material((0.35, 0.45, 0.6), "speckle", 0.004, 0.3))])


def tiny_cube() -> Surface:
    """A 15 mm orange plastic cube."""
    return surface_from_parts("tiny_cube", LABEL_OBJECT, [(_box((0.015, 0.015, 0.015), (0, 0, 0.0075)),
                                                           Material((0.9, 0.45, 0.1), "speckle", 0.004, 0.3))])


def small_ball() -> Surface:
    """A 20 mm green rubber ball."""
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.01)
    ball.apply_translation((0, 0, 0.01))
    return surface_from_parts("small_ball", LABEL_OBJECT, [(ball, Material((0.2, 0.6, 0.25), "speckle", 0.004, 0.3))])


def bottle_cap() -> Surface:
    """A red plastic bottle cap, 25 mm across and 12 mm tall, open side down."""
    body = _revolved([(0, 0.012), (0.0125, 0.012), (0.0125, 0.0), (0.0112, 0.0), (0.0112, 0.0105), (0, 0.0105)], 32)
    return surface_from_parts("bottle_cap", LABEL_OBJECT, [(body, Material((0.8, 0.1, 0.1), "stripes", 0.002, 0.2))])


def eraser() -> Surface:
    """A pink rubber eraser, 25 x 15 x 8 mm."""
    return surface_from_parts("eraser", LABEL_OBJECT, [(_box((0.025, 0.015, 0.008), (0, 0, 0.004)),
                                                        Material((0.93, 0.6, 0.62), "speckle", 0.003, 0.25))])


def nut() -> Surface:
    """An M12 steel hex nut: 19 mm across the flats, 10 mm thick, a 12 mm hole (shiny)."""
    corner_m = 0.0095 / np.cos(np.pi / 6)
    body = _revolved([(0.006, 0.0), (corner_m, 0.0), (corner_m, 0.01), (0.006, 0.01)], sections=6)
    return surface_from_parts("nut", LABEL_OBJECT, [(body, Material((0.6, 0.6, 0.63), "grain", 0.01, 0.2,
                                                                     shiny=True))])


def dark_spoon() -> Surface:
    """A black plastic tea spoon (albedo 0.04: the IR pattern is absorbed, few readings)."""
    return _spoon("dark_spoon", Material((0.04, 0.04, 0.045), "grain", 0.02, 0.2))


def black_knife() -> Surface:
    """A black-coated table knife lying along y: a blade 20 mm wide and 2 mm thick, a black handle 12 mm thick."""
    black = Material((0.035, 0.035, 0.04), "grain", 0.02, 0.2)
    return surface_from_parts("black_knife", LABEL_OBJECT, [(_box((0.02, 0.11, 0.002), (0, 0.055, 0.005)), black),
                                                            (_box((0.018, 0.1, 0.012), (0, -0.05, 0.006)), black)])


def black_pen() -> Surface:
    """A black pen lying along y: 9 mm across, 140 mm long, albedo 0.05."""
    pen = trimesh.creation.cylinder(radius=0.0045, height=0.14, sections=16)
    pen.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
    pen.apply_translation((0, 0, 0.0045))
    return surface_from_parts("black_pen", LABEL_OBJECT, [(pen, Material((0.05, 0.05, 0.055), "grain", 0.02, 0.2))])


def steel_knife() -> Surface:
    """A polished steel table knife lying along y: blade 20 x 110 x 2 mm, handle 14 x 100 x 8 mm (shiny)."""
    steel = Material((0.7, 0.71, 0.74), "grain", 0.02, 0.15, shiny=True)
    return surface_from_parts("steel_knife", LABEL_OBJECT, [(_box((0.02, 0.11, 0.002), (0, 0.055, 0.004)), steel),
                                                            (_box((0.014, 0.1, 0.008), (0, -0.05, 0.004)), steel)])


def dark_fork() -> Surface:
    """A black plastic fork lying along y: a handle 14 x 110 x 4 mm, four tines 2.5 mm wide (albedo 0.04)."""
    black = Material((0.04, 0.04, 0.045), "grain", 0.02, 0.2)
    parts = [(_box((0.014, 0.11, 0.004), (0, -0.045, 0.002)), black),
             (_box((0.024, 0.012, 0.003), (0, 0.016, 0.0015)), black)]
    for x in (-0.0105, -0.0035, 0.0035, 0.0105):
        parts.append((_box((0.0025, 0.04, 0.003), (x, 0.042, 0.0015)), black))
    return surface_from_parts("dark_fork", LABEL_OBJECT, parts)


def steel_ruler() -> Surface:
    """A 150 mm steel ruler, 20 mm wide and 1 mm thick (thin and shiny: few readings edge-on or at all)."""
    return surface_from_parts("steel_ruler", LABEL_OBJECT, [(_box((0.02, 0.15, 0.001), (0, 0, 0.0005)),
                                                             Material((0.72, 0.72, 0.74), "stripes", 0.001, 0.3,
                                                                      shiny=True))])


#: The built-in objects by name.
PROCEDURAL_OBJECTS: dict[str, Callable[[], Surface]] = {
    "mug": mug, "bowl": bowl, "banana": banana, "apple": apple, "brick": brick,
    "marker": marker, "hammer": hammer, "plate": plate, "can": can,
    "fork": fork, "spoon": spoon, "screwdriver": screwdriver, "dice": dice,
    "small_cube": small_cube, "tiny_cube": tiny_cube, "small_ball": small_ball, "bottle_cap": bottle_cap,
    "eraser": eraser, "nut": nut,
    "dark_spoon": dark_spoon, "black_knife": black_knife, "black_pen": black_pen, "steel_knife": steel_knife,
    "dark_fork": dark_fork, "steel_ruler": steel_ruler,
}


def object_name(name_or_path: str) -> str:
    """The object's name: the built-in name, or the mesh file's folder for ``textured.obj`` style files, or its stem."""
    if name_or_path in PROCEDURAL_OBJECTS:
        return name_or_path
    path = Path(name_or_path)
    return path.parent.name if path.stem in ("textured", "model", "mesh", "google_16k") else path.stem


def load_object(name_or_path: str) -> Surface:
    """A built-in object by name, or any mesh file (with its texture) as an object surface."""
    if name_or_path in PROCEDURAL_OBJECTS:
        return PROCEDURAL_OBJECTS[name_or_path]()
    path = Path(name_or_path)
    if not path.is_file():
        raise InputError(path, "--objects", f"a built-in object ({', '.join(PROCEDURAL_OBJECTS)}) or a mesh file",
                         "no such object or file")
    meshes = load_mesh_file(path)
    mesh = meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)
    return surface_from_trimesh(object_name(name_or_path), LABEL_OBJECT, mesh)
