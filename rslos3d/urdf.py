"""URDF text handling that pytorch-kinematics does not do: clean-up, every visual, materials, mimic joints, mesh paths.

pytorch-kinematics parses kinematics well but rejects some real URDFs (``<transmission>``
blocks with ``reduction`` tags) and keeps only the first ``<visual>`` of a link; this module
reads the XML itself for everything beyond the kinematic chain.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .transforms import make_T, rpy_to_R

#: Top-level elements that carry no kinematics or geometry and trip parsers (ros_control, Gazebo).
IGNORED_ELEMENTS = ("transmission", "gazebo", "ros2_control")


@dataclass(frozen=True, eq=False)
class VisualSpec:
    """One ``<visual>`` of a link, as written in the URDF.

    Attributes:
        link: the link it belongs to.
        T_link_visual: (4, 4) pose of the geometry in the link frame.
        kind: 'box', 'cylinder', 'sphere' or 'mesh'.
        size: box extents (3,) m; cylinder (radius, length) m; sphere (radius,) m; mesh scale (3,).
        mesh_path: the mesh file, resolved to an absolute path (kind 'mesh' only).
        rgba: (4,) material colour in 0-1, or None when the URDF gives none.
    """

    link: str
    T_link_visual: np.ndarray
    kind: str
    size: np.ndarray
    mesh_path: Path | None
    rgba: np.ndarray | None


@dataclass(frozen=True)
class MimicSpec:
    """Joint ``name`` follows ``joint``: q_name = multiplier * q_joint + offset."""

    name: str
    joint: str
    multiplier: float
    offset: float


def clean_urdf(text: str) -> bytes:
    """URDF bytes with the elements in ``IGNORED_ELEMENTS`` removed, ready for pytorch-kinematics."""
    for tag in IGNORED_ELEMENTS:
        text = re.sub(rf"<{tag}\b.*?</{tag}\s*>", "", text, flags=re.DOTALL)
        text = re.sub(rf"<{tag}\b[^>]*/>", "", text)
    return text.encode("utf-8")


def parse_urdf(path: Path) -> tuple[str, ET.Element]:
    """Reads and parses a URDF; returns (text, root element). Errors name the file and the problem."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(path, None, "an existing URDF file", "no such file") from None
    except UnicodeDecodeError:
        raise InputError(path, None, "a UTF-8 URDF (XML) file", "undecodable bytes") from None
    try:
        root = ET.fromstring(text)
    except ET.ParseError as error:
        raise InputError(path, None, "well-formed URDF XML", str(error)) from None
    if root.tag != "robot":
        raise InputError(path, None, "a <robot> root element", f"<{root.tag}>")
    if not root.findall("link"):
        raise InputError(path, None, "at least one <link>", "none")
    return text, root


def parse_mimics(root: ET.Element) -> tuple[MimicSpec, ...]:
    """Every ``<mimic>`` of the URDF's joints."""
    mimics = []
    for joint in root.findall("joint"):
        mimic = joint.find("mimic")
        if mimic is not None:
            mimics.append(
                MimicSpec(
                    joint.get("name"),
                    mimic.get("joint"),
                    float(mimic.get("multiplier", 1.0)),
                    float(mimic.get("offset", 0.0)),
                )
            )
    return tuple(mimics)


def parse_visuals(root: ET.Element, urdf_path: Path, package_paths: tuple[Path, ...] = ()) -> tuple[VisualSpec, ...]:
    """Every ``<visual>`` of every link (not only the first), with materials and resolved mesh paths."""
    named_colors = {}
    for material in root.findall("material"):
        color = material.find("color")
        if color is not None and material.get("name"):
            named_colors[material.get("name")] = _floats(color.get("rgba"), urdf_path, "material.color.rgba")
    visuals = []
    for link in root.findall("link"):
        link_name = link.get("name")
        for index, visual in enumerate(link.findall("visual")):
            where = f"link '{link_name}' visual {index}"
            geometry = visual.find("geometry")
            if geometry is None or len(geometry) == 0:
                raise InputError(urdf_path, where, "a <geometry> with a box, cylinder, sphere or mesh", "none")
            shape = geometry[0]
            mesh_path = None
            if shape.tag == "box":
                size = _floats(shape.get("size"), urdf_path, f"{where} box.size", 3)
            elif shape.tag == "cylinder":
                size = np.array([float(shape.get("radius")), float(shape.get("length"))])
            elif shape.tag == "sphere":
                size = np.array([float(shape.get("radius"))])
            elif shape.tag == "mesh":
                scale = shape.get("scale")
                size = np.ones(3) if scale is None else _floats(scale, urdf_path, f"{where} mesh.scale", 3)
                mesh_path = resolve_mesh_path(shape.get("filename", ""), urdf_path, package_paths)
            else:
                raise InputError(urdf_path, where, "a box, cylinder, sphere or mesh geometry", f"<{shape.tag}>")
            visuals.append(
                VisualSpec(link_name, _origin(visual, urdf_path, where), shape.tag, size, mesh_path,
                           _material_rgba(visual, named_colors, urdf_path, where))
            )
    return tuple(visuals)


def resolve_mesh_path(filename: str, urdf_path: Path, package_paths: tuple[Path, ...] = ()) -> Path:
    """Absolute path of a URDF mesh reference.

    Relative paths are taken from the URDF's folder; ``file://`` prefixes are dropped;
    ``package://PKG/rest`` is looked up as ``P/PKG/rest`` and ``P/rest`` for each ``P`` in
    ``package_paths``, then in any ancestor folder of the URDF named ``PKG``.
    """
    if not filename:
        raise InputError(urdf_path, "mesh.filename", "a mesh file name", "an empty string")
    if filename.startswith("file://"):
        filename = filename[len("file://"):]
    if filename.startswith("package://"):
        package, _, rest = filename[len("package://"):].partition("/")
        candidates = []
        for base in package_paths:
            candidates += [Path(base) / package / rest, Path(base) / rest]
        candidates += [parent / rest for parent in urdf_path.resolve().parents if parent.name == package]
        candidates.append(urdf_path.parent / rest)
        for candidate in candidates:
            if candidate.is_file():
                return candidate.resolve()
        raise InputError(
            urdf_path, "mesh.filename", f"'{filename}' to resolve through the package search path "
            f"{[str(p) for p in package_paths]} or an ancestor folder named '{package}'", "no such file",
        )
    path = Path(filename)
    path = path if path.is_absolute() else urdf_path.parent / path
    if not path.is_file():
        raise InputError(urdf_path, "mesh.filename", f"an existing mesh file for '{filename}'",
                         f"{path} does not exist")
    return path.resolve()


def _origin(element: ET.Element, source: Path, where: str) -> np.ndarray:
    origin = element.find("origin")
    if origin is None:
        return np.eye(4)
    xyz = _floats(origin.get("xyz", "0 0 0"), source, f"{where} origin.xyz", 3)
    rpy = _floats(origin.get("rpy", "0 0 0"), source, f"{where} origin.rpy", 3)
    return make_T(rpy_to_R(rpy), xyz)


def _material_rgba(visual: ET.Element, named: dict, source: Path, where: str) -> np.ndarray | None:
    material = visual.find("material")
    if material is None:
        return None
    color = material.find("color")
    if color is not None:
        return _floats(color.get("rgba"), source, f"{where} material.color.rgba", 4)
    return named.get(material.get("name"))


def _floats(text: str | None, source: Path, field: str, count: int | None = None) -> np.ndarray:
    try:
        values = np.array([float(x) for x in (text or "").split()])
    except ValueError:
        raise InputError(source, field, "space-separated numbers", text) from None
    if count is not None and values.size != count:
        raise InputError(source, field, f"{count} numbers", text)
    return values
