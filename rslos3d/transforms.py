"""4x4 rigid transforms named ``T_to_from``: ``p_to = T_to_from @ p_from`` (float64, metres)."""

from __future__ import annotations

import numpy as np

from .errors import InputError

#: Largest deviation of ``R.T @ R`` from identity accepted as a rotation (unitless).
#: Files store 6-8 significant digits; 1e-5 admits them and rejects scaled or sheared matrices.
ROTATION_TOLERANCE = 1e-5


def make_T(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """Builds a 4x4 transform from a rotation ``R`` (3, 3) and a translation ``t`` (3,) in metres."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


def inv_T(T_a_b: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``T_a_b`` (..., 4, 4): returns ``T_b_a`` using R^T, not a general inverse."""
    R = T_a_b[..., :3, :3]
    t = T_a_b[..., :3, 3]
    T_b_a = np.zeros_like(T_a_b)
    R_t = np.swapaxes(R, -1, -2)
    T_b_a[..., :3, :3] = R_t
    T_b_a[..., :3, 3] = -np.einsum("...ij,...j->...i", R_t, t)
    T_b_a[..., 3, 3] = 1.0
    return T_b_a


def apply_T(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Maps points ``points_b`` (..., 3) from frame b to frame a with ``T_a_b`` (4, 4)."""
    return points_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def rotation_angle_rad(R: np.ndarray) -> float:
    """The angle (rad, 0..pi) of the rotation ``R``: (3, 3), or the rotation part of a (4, 4) transform."""
    R = np.asarray(R, dtype=float)[:3, :3]
    return float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))


def rotation_about_axis(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rotation matrix (3, 3) of ``angle_rad`` about the unit vector ``axis`` (3,) (Rodrigues)."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * K + (1 - np.cos(angle_rad)) * (K @ K)


def rpy_to_R(rpy_rad: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z) in radians to a rotation matrix (3, 3)."""
    r, p, y = rpy_rad
    Rx = rotation_about_axis([1, 0, 0], r)
    Ry = rotation_about_axis([0, 1, 0], p)
    Rz = rotation_about_axis([0, 0, 1], y)
    return Rz @ Ry @ Rx


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Pose ``T_world_camera`` of an OpenCV camera (x right, y down, z forward) at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))
    if np.linalg.norm(x) < 1e-9:  # looking straight along `up`: any perpendicular will do
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], axis=1), eye)


def as_rigid_T(value: object, source: str | None, field: str) -> np.ndarray:
    """Validates ``value`` as a 4x4 rigid transform (rotation + translation) and returns it as float64.

    Raises ``InputError`` naming ``source`` and ``field`` when it is not 4x4 numeric, has a
    non-finite entry, a bottom row other than [0, 0, 0, 1], or a non-orthonormal rotation.
    """
    try:
        T = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(source, field, "a 4x4 array of numbers", value) from None
    if T.shape != (4, 4):
        raise InputError(source, field, "a 4x4 array of numbers", f"shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise InputError(source, field, "finite numbers", T.tolist())
    if not np.allclose(T[3], [0, 0, 0, 1], atol=ROTATION_TOLERANCE):
        raise InputError(source, field, "bottom row [0, 0, 0, 1]", T[3].tolist())
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > ROTATION_TOLERANCE or np.linalg.det(R) < 0:
        raise InputError(source, field, "a rotation (orthonormal, det +1) in the upper-left 3x3", R.tolist())
    return T
