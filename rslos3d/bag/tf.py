"""tf: TFMessage transforms as edges over the whole bag, and the camera mount walked up from them (pure)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..transforms import R_from_quaternion_xyzw, rotation_angle_rad
from .topics import SyncConfig


def T_from_transform(transform: object) -> np.ndarray:
    """(4, 4) ``T_parent_child`` of a geometry_msgs/Transform (translation in metres).

    Raises ``ValueError`` for a quaternion without direction (``R_from_quaternion_xyzw``).
    """
    t, r = transform.translation, transform.rotation
    T = np.eye(4)
    T[:3, :3] = R_from_quaternion_xyzw([r.x, r.y, r.z, r.w])
    T[:3, 3] = [t.x, t.y, t.z]
    return T


@dataclass(frozen=True, eq=False)
class TfEdge:
    """One tf edge over the whole bag.

    Attributes:
        parent, child: frame names (leading '/' removed).
        T_parent_child: (4, 4) float64, maps child-frame points into the parent frame (metres):
            the last sample for /tf_static, the first for /tf.
        static: from /tf_static.
        samples: how many messages carried the edge.
        max_translation_m, max_rotation_rad: how far any sample strayed from ``T_parent_child``.
    """

    parent: str
    child: str
    T_parent_child: np.ndarray
    static: bool
    samples: int = 1
    max_translation_m: float = 0.0
    max_rotation_rad: float = 0.0

    def with_sample(self, parent: str, T_parent_child: np.ndarray, static: bool) -> TfEdge:
        """This edge after one more message: a static one replaces it, a dynamic one widens the spread."""
        if static or parent != self.parent:
            return TfEdge(parent, self.child, T_parent_child, static)
        translation = float(np.linalg.norm(T_parent_child[:3, 3] - self.T_parent_child[:3, 3]))
        rotation = rotation_angle_rad(self.T_parent_child[:3, :3].T @ T_parent_child[:3, :3])
        return TfEdge(self.parent, self.child, self.T_parent_child, False, self.samples + 1,
                      max(self.max_translation_m, translation), max(self.max_rotation_rad, rotation))


def add_tf_message(edges: dict[str, TfEdge], message: object, static: bool) -> None:
    """Adds a TFMessage's transforms to ``edges`` (child frame to edge); /tf_static wins over /tf."""
    for stamped in message.transforms:
        child = str(stamped.child_frame_id).lstrip("/")
        parent = str(stamped.header.frame_id).lstrip("/")
        T = T_from_transform(stamped.transform)
        known = edges.get(child)
        if known is None:
            edges[child] = TfEdge(parent, child, T, static)
        elif static or not known.static:
            edges[child] = known.with_sample(parent, T, static)


@dataclass(frozen=True, eq=False)
class Mount:
    """The camera's mount: ``T_link_camera`` (4, 4) maps optical-frame points into ``link``; ``chain`` the tf frames
    crossed."""

    link: str
    T_link_camera: np.ndarray
    chain: tuple[str, ...]


def mount_from_tf(
    camera_frame: str,
    edges: Mapping[str, TfEdge],
    urdf_links: frozenset[str] | set[str],
    sync: SyncConfig,
    mount_link: str | None = None,
    source: str | None = None,
) -> Mount:
    """Walks tf from ``camera_frame`` up to ``mount_link`` (default: the first URDF link reached).

    The default stops at the nearest URDF link, the one the camera is rigid on; a link further up
    would bake the joint angles of one instant into the mount. Every edge crossed must be rigid:
    /tf_static, or a /tf edge that did not move (``sync.moving_tf_tolerance_*``).
    """
    target = mount_link
    frame, chain, T_frame_camera = camera_frame, [camera_frame], np.eye(4)
    while not (frame == target if target is not None else frame in urdf_links):
        edge = edges.get(frame)
        if edge is None:
            goal = f"--mount-link '{target}'" if target is not None else "a link of the URDF"
            known = ", ".join(sorted(set(edges) | {e.parent for e in edges.values()})) or "none"
            raise InputError(source, "tf", f"a tf chain (/tf_static, /tf) from the camera frame '{camera_frame}' "
                             f"(CameraInfo header.frame_id) up to {goal}, or --camera FILE",
                             f"the chain {' -> '.join(chain)} ends there; tf frames: {known}")
        if not edge.static and (edge.max_translation_m > sync.moving_tf_tolerance_m
                                or edge.max_rotation_rad > sync.moving_tf_tolerance_rad):
            raise InputError(source, "tf",
                             f"rigid edges between the camera frame and the mount link (moving_tf_tolerance "
                             f"{sync.moving_tf_tolerance_m} m / {sync.moving_tf_tolerance_rad} rad); pass a "
                             f"--mount-link below '{edge.parent}'",
                             f"/tf edge {edge.parent} -> {edge.child} moved by {edge.max_translation_m:.4g} m / "
                             f"{edge.max_rotation_rad:.4g} rad")
        T_frame_camera = edge.T_parent_child @ T_frame_camera
        frame = edge.parent
        if frame in chain:
            raise InputError(source, "tf", "a tree of frames", f"a cycle: {' -> '.join(chain + [frame])}")
        chain.append(frame)
    return Mount(frame, T_frame_camera, tuple(chain))
