"""``RobotModel``: any URDF on pytorch-kinematics; batched FK, the camera through its mount, posed visual meshes.

All transforms are float64 ``T_base_link`` (base = the URDF's root link). Joint values are
keyed by URDF joint name; joints not given keep the URDF zero, mimic joints follow their master.
"""

from __future__ import annotations

import contextlib
import io
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import torch
import trimesh

from .camera import Camera
from .errors import InputError
from .transforms import apply_T, inv_T
from .urdf import VisualSpec, clean_urdf, parse_mimics, parse_urdf, parse_visuals


@dataclass(frozen=True, eq=False)
class VisualMesh:
    """One link visual as a triangle mesh in its link's frame.

    ``mesh`` keeps trimesh's visuals (texture + UVs or colours) when the file has them;
    ``rgba`` is the URDF material colour (0-1) or None.
    """

    link: str
    mesh: trimesh.Trimesh
    rgba: np.ndarray | None


class RobotModel:
    """A robot from its URDF: joints, limits, forward kinematics and visual geometry."""

    def __init__(self, urdf_path: str | Path, package_paths: Sequence[str | Path] = ()):
        import pytorch_kinematics as pk

        self.urdf_path = Path(urdf_path).resolve()
        self.package_paths = tuple(Path(p) for p in package_paths)
        text, root = parse_urdf(self.urdf_path)
        self.name = root.get("name", self.urdf_path.stem)
        self._xml = root
        try:
            # pytorch-kinematics prints parser warnings for tags it does not know; they are not errors here.
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                chain = pk.build_chain_from_urdf(clean_urdf(text))
        except Exception as error:  # the parser raises many types; all mean "this URDF is unusable"
            raise InputError(self.urdf_path, None, "a URDF pytorch-kinematics can build a chain from",
                             f"{type(error).__name__}: {error}") from None
        self._chain = chain.to(dtype=torch.float64)
        self.joint_names: tuple[str, ...] = tuple(self._chain.get_joint_parameter_names())
        self._joint_index = {name: i for i, name in enumerate(self.joint_names)}
        lower, upper = self._chain.get_joint_limits()
        #: (n,) lower and upper joint limits (rad or m; -inf/inf for continuous joints).
        self.joint_lower = np.asarray(lower, dtype=float)
        self.joint_upper = np.asarray(upper, dtype=float)
        for name, low, high in zip(self.joint_names, self.joint_lower, self.joint_upper):
            if not low <= high:  # NaN compares false too
                raise InputError(self.urdf_path, f"joint '{name}' limit", "numbers with lower <= upper", (low, high))
        self.joint_types: dict[str, str] = {j.get("name"): j.get("type") for j in root.findall("joint")}
        self.mimics = tuple(m for m in parse_mimics(root) if m.name in self._joint_index)
        self._frame_names = [self._chain.idx_to_frame[i] for i in range(len(self._chain.idx_to_frame))]
        self.link_names: tuple[str, ...] = tuple(self._frame_names)
        self.root_link: str = self._chain._root.name
        self._parents = {j.find("child").get("link"): j.find("parent").get("link") for j in root.findall("joint")
                         if j.find("child") is not None and j.find("parent") is not None}
        at_zero = self.forward_kinematics(np.zeros(len(self.joint_names)))
        for link, T in at_zero.items():
            if not np.isfinite(T).all():
                raise InputError(self.urdf_path, f"link '{link}'", "finite joint origins and axes (xyz, rpy)",
                                 "a NaN or infinite pose")

    # ------------------------------------------------------------------ joints
    def joint_vector(self, joints: Mapping[str, float], source: str | Path | None = None,
                     field: str = "joints") -> np.ndarray:
        """(n,) joint vector in ``joint_names`` order from a name → value mapping.

        Unlisted joints keep the URDF zero; mimic joints not listed follow their master.
        A name the URDF lacks raises ``InputError`` naming ``source`` and ``field``.
        """
        q = np.zeros(len(self.joint_names))
        for name, value in joints.items():
            index = self._joint_index.get(name)
            if index is None:
                fixed = " (a fixed joint)" if name in self.joint_types else ""
                raise InputError(source, f"{field}.{name}", f"a movable joint of {self.urdf_path.name}{fixed}: "
                                 f"{', '.join(self.joint_names)}", name)
            q[index] = value
        for mimic in self.mimics:
            if mimic.name not in joints and mimic.joint in self._joint_index:
                q[self._joint_index[mimic.name]] = mimic.multiplier * q[self._joint_index[mimic.joint]] + mimic.offset
        return q

    def joints_outside_limits(self, q: np.ndarray, tolerance: float = 1e-6) -> list[str]:
        """Names of joints whose value in ``q`` (n,) lies outside the URDF limits (by more than ``tolerance``)."""
        outside = (q < self.joint_lower - tolerance) | (q > self.joint_upper + tolerance)
        return [self.joint_names[i] for i in np.flatnonzero(outside)]

    # ------------------------------------------------------------------ kinematics
    def forward_kinematics(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """``T_base_link`` of every link for joint vectors ``q`` (B, n) or (n,).

        Returns a dict link name → (B, 4, 4) float64 (or (4, 4) when ``q`` is (n,)).
        """
        q = np.asarray(q, dtype=np.float64)
        single = q.ndim == 1
        th = torch.from_numpy(np.atleast_2d(q))
        with torch.no_grad():
            T_all = self._chain.forward_kinematics_tensor(th).numpy()  # (links, B, 4, 4)
        return {name: (T_all[i, 0] if single else T_all[i]) for i, name in enumerate(self._frame_names)}

    def camera_pose(self, T_base_link: Mapping[str, np.ndarray], camera: Camera) -> np.ndarray:
        """``T_base_camera`` (..., 4, 4): the mount link's pose composed with ``camera.T_link_camera``."""
        if camera.mount_link not in T_base_link:
            raise InputError(camera.source, "mount.link", f"a link of {self.urdf_path.name}", camera.mount_link)
        return T_base_link[camera.mount_link] @ camera.T_link_camera

    def link_origins_camera(self, T_base_link: Mapping[str, np.ndarray], T_base_camera: np.ndarray,
                            links: Sequence[str] | None = None) -> np.ndarray:
        """Origins of ``links`` (default: all) in the camera frame, (L, 3) metres, for one configuration."""
        links = self.link_names if links is None else links
        origins_base = np.stack([T_base_link[name][:3, 3] for name in links])
        return apply_T(inv_T(T_base_camera), origins_base)

    def chain_to(self, link: str) -> list[str]:
        """Links from the root to ``link``, inclusive, in order."""
        if link not in self._parents and link != self.root_link:
            raise InputError(self.urdf_path, "link", f"a link of {self.urdf_path.name}", link)
        chain = [link]
        while chain[-1] in self._parents:
            chain.append(self._parents[chain[-1]])
        return chain[::-1]

    @cached_property
    def children(self) -> dict[str, tuple[str, ...]]:
        """Child links of every link (leaves map to an empty tuple)."""
        children: dict[str, list[str]] = {link: [] for link in self.link_names}
        for child, parent in self._parents.items():
            children.setdefault(parent, []).append(child)
        return {link: tuple(c) for link, c in children.items()}

    def descendants(self, link: str) -> list[str]:
        """``link`` and every link below it in the tree."""
        found, stack = [], [link]
        while stack:
            current = stack.pop()
            found.append(current)
            stack.extend(self.children.get(current, ()))
        return found

    def moving_joints_above(self, link: str) -> list[str]:
        """Movable joints between the root and ``link`` (for a camera: what moves it)."""
        child_to_joint = {j.find("child").get("link"): j.get("name") for j in self._xml.findall("joint")}
        return [child_to_joint[chain_link] for chain_link in self.chain_to(link)[1:]
                if child_to_joint[chain_link] in self._joint_index]

    def moving_joints_below(self, link: str) -> list[str]:
        """Movable joints whose parent is ``link`` or one of its descendants (for a gripper: its fingers)."""
        below = set(self.descendants(link))
        return [j.get("name") for j in self._xml.findall("joint")
                if j.find("parent").get("link") in below and j.get("name") in self._joint_index]

    def joint_child(self, joint: str) -> str:
        """The child link of ``joint``."""
        for element in self._xml.findall("joint"):
            if element.get("name") == joint:
                return element.find("child").get("link")
        raise InputError(self.urdf_path, "joint", f"a joint of {self.urdf_path.name}", joint)

    def joint_axis(self, joint: str) -> np.ndarray:
        """(3,) unit axis of ``joint`` in its child link's frame (URDF default x)."""
        for element in self._xml.findall("joint"):
            if element.get("name") == joint:
                axis = element.find("axis")
                vector = (np.array([float(v) for v in axis.get("xyz").split()]) if axis is not None
                          else np.array([1.0, 0, 0]))
                return vector / np.linalg.norm(vector)
        raise InputError(self.urdf_path, "joint", f"a joint of {self.urdf_path.name}", joint)

    # ------------------------------------------------------------------ geometry
    @cached_property
    def visual_specs(self) -> tuple[VisualSpec, ...]:
        """Every ``<visual>`` of the URDF, mesh paths resolved."""
        return parse_visuals(self._xml, self.urdf_path, self.package_paths)

    @cached_property
    def visual_meshes(self) -> tuple[VisualMesh, ...]:
        """Every visual as a trimesh in its link's frame (meshes loaded once, scale and origin applied)."""
        meshes = []
        for spec in self.visual_specs:
            for mesh in _spec_meshes(spec):
                meshes.append(VisualMesh(spec.link, mesh, spec.rgba))
        return tuple(meshes)

    def posed_visual_meshes(self, T_base_link: Mapping[str, np.ndarray]) -> list[tuple[str, trimesh.Trimesh]]:
        """(link, mesh in the base frame) for every visual at one configuration (``T_base_link`` of (4, 4))."""
        posed = []
        for visual in self.visual_meshes:
            mesh = visual.mesh.copy()
            mesh.apply_transform(T_base_link[visual.link])
            posed.append((visual.link, mesh))
        return posed


def _spec_meshes(spec: VisualSpec) -> list[trimesh.Trimesh]:
    if spec.kind == "box":
        meshes = [trimesh.creation.box(extents=spec.size)]
    elif spec.kind == "cylinder":
        meshes = [trimesh.creation.cylinder(radius=spec.size[0], height=spec.size[1], sections=32)]
    elif spec.kind == "sphere":
        meshes = [trimesh.creation.icosphere(subdivisions=3, radius=spec.size[0])]
    else:
        meshes = load_mesh_file(spec.mesh_path)
        for mesh in meshes:
            mesh.apply_scale(spec.size)
    for mesh in meshes:
        mesh.apply_transform(spec.T_link_visual)
    return meshes


def load_mesh_file(path: Path) -> list[trimesh.Trimesh]:
    """The triangle meshes of a mesh file (OBJ, STL, DAE, PLY, GLB...), each keeping its own texture or colours."""
    logging.getLogger("trimesh").setLevel(logging.ERROR)  # missing .mtl files of upstream meshes are not errors
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as error:  # trimesh raises many types for unreadable files
        raise InputError(path, None, "a mesh file trimesh can read", f"{type(error).__name__}: {error}") from None
    if isinstance(loaded, trimesh.Scene):
        meshes = [m for m in loaded.dump(concatenate=False) if isinstance(m, trimesh.Trimesh)]
    else:
        meshes = [loaded]
    meshes = [m for m in meshes if len(m.faces) > 0]
    if not meshes:
        raise InputError(path, None, "a mesh with at least one triangle", "no triangles")
    return meshes
