"""SE(3) / SO(3) helpers, the only ones: 4x4 transforms ``T_to_from`` (``p_to = T_to_from @ p_from``, float64, m).

Rotations are (3, 3) matrices; quaternions are (4,) in ROS order ``(x, y, z, w)``; rotation vectors
(3,) are axis times angle in radians; a 6-vector ``xi`` is ``[rotation vector (rad), translation (m)]``.
Rodrigues' formula is written once (``rotation_about_axis``); rpy and the rotation-vector exp build on it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .errors import InputError

#: Largest deviation of ``R.T @ R`` from identity accepted as a rotation (unitless).
#: Files store 6-8 significant digits; 1e-5 admits them and rejects scaled or sheared matrices.
ROTATION_TOLERANCE = 1e-5
#: Smallest quaternion norm accepted (unitless): below it the direction is float noise, not a rotation.
QUATERNION_MIN_NORM = 1e-12
#: Rotation vectors shorter than this (rad) are the identity: the axis is undefined (OpenCV's Rodrigues: DBL_EPSILON).
ROTVEC_MIN_ANGLE_RAD = float(np.finfo(np.float64).eps)
#: Below this sin(angle) the log map uses the series angle / sin(angle) = 1 + angle^2 / 6 (its error is ~angle^4).
LOG_SERIES_SIN = 1e-6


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


def rotation_angle_deg(R: np.ndarray) -> float:
    """The angle (degrees, 0..180) of the rotation ``R``: (3, 3), or the rotation part of a (4, 4) transform."""
    return float(np.degrees(rotation_angle_rad(R)))


def rotation_about_axis(axis: ArrayLike, angle_rad: float) -> np.ndarray:
    """Rotation matrix (3, 3) of ``angle_rad`` about the unit vector ``axis`` (3,) (Rodrigues)."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * K + (1 - np.cos(angle_rad)) * (K @ K)


def R_from_rotvec(rotvec_rad: np.ndarray) -> np.ndarray:
    """SO(3) exp: the rotation (3, 3) of a rotation vector ``rotvec_rad`` (3,) (unit axis times angle, rad)."""
    rotvec = np.asarray(rotvec_rad, dtype=np.float64).reshape(3)
    angle_rad = float(np.linalg.norm(rotvec))
    if angle_rad < ROTVEC_MIN_ANGLE_RAD:
        return np.eye(3)
    return rotation_about_axis(rotvec / angle_rad, angle_rad)


def rotvec_from_R(R: np.ndarray) -> np.ndarray:
    """SO(3) log: the rotation vector (3,) (rad, angle in 0..pi) of ``R`` (3, 3) or of a (4, 4) transform's rotation.

    At an angle of exactly pi both axis signs are the same rotation; the one returned is arbitrary.
    """
    R = np.asarray(R, dtype=np.float64)[:3, :3]
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # 2 sin(angle) axis
    sin_angle = float(np.linalg.norm(w)) / 2
    cos_angle = (float(np.trace(R)) - 1) / 2
    angle_rad = float(np.arctan2(sin_angle, cos_angle))
    if cos_angle >= 0:  # angle <= pi/2: the antisymmetric part is well conditioned
        scale = 1 + angle_rad ** 2 / 6 if sin_angle < LOG_SERIES_SIN else angle_rad / sin_angle
        return w / 2 * scale
    # Near pi the antisymmetric part vanishes; the symmetric part is (1 - cos) axis axis^T + cos I.
    outer = ((R + R.T) / 2 - cos_angle * np.eye(3)) / (1 - cos_angle)
    k = int(np.argmax(np.diag(outer)))
    axis = outer[:, k] / np.sqrt(outer[k, k])
    if axis @ w < 0:
        axis = -axis
    return angle_rad * axis / np.linalg.norm(axis)


def T_from_twist(xi: np.ndarray) -> np.ndarray:
    """(4, 4) transform of a 6-vector ``xi`` = [rotation vector (rad), translation (m)]: ``make_T(exp(omega), t)``.

    The translation is taken as it is (the rotation and the translation are uncoupled, as in the
    calibration's Gauss-Newton updates), not the SE(3) exponential's ``V(omega) t``. ``twist_from_T`` inverts it.
    """
    xi = np.asarray(xi, dtype=np.float64).reshape(6)
    return make_T(R_from_rotvec(xi[:3]), xi[3:])


def twist_from_T(T: np.ndarray) -> np.ndarray:
    """The 6-vector (6,) [rotation vector (rad), translation (m)] of rigid ``T`` (4, 4): ``T_from_twist``'s inverse."""
    T = np.asarray(T, dtype=np.float64)
    return np.concatenate([rotvec_from_R(T[:3, :3]), T[:3, 3]])


def R_from_quaternion_xyzw(q_xyzw: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of a quaternion ``q_xyzw`` (4,) in ROS order (x, y, z, w); normalised first.

    Raises ``ValueError`` (the caller names the file and field) for a non-finite quaternion or one
    shorter than ``QUATERNION_MIN_NORM``.
    """
    q = np.array(q_xyzw, dtype=float).reshape(4)
    norm = np.linalg.norm(q)
    if not np.isfinite(norm) or norm < QUATERNION_MIN_NORM:
        raise ValueError(f"quaternion {q.tolist()} has no direction")
    x, y, z, w = q / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quaternion_xyzw_from_R(R: np.ndarray) -> np.ndarray:
    """The unit quaternion (4,) (x, y, z, w), w >= 0, of ``R`` (3, 3) or of a (4, 4) transform's rotation.

    ``q`` and ``-q`` are the same rotation; the one with w >= 0 is returned (Shepperd's method:
    the largest of w, x, y, z is found first, so no division by a small number).
    """
    R = np.asarray(R, dtype=np.float64)[:3, :3]
    trace = float(np.trace(R))
    k = int(np.argmax([trace, R[0, 0], R[1, 1], R[2, 2]]))
    if k == 0:
        w = np.sqrt(1 + trace) / 2
        q = np.array([(R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w), w])
    elif k == 1:
        x = np.sqrt(1 + R[0, 0] - R[1, 1] - R[2, 2]) / 2
        q = np.array([x, (R[0, 1] + R[1, 0]) / (4 * x), (R[0, 2] + R[2, 0]) / (4 * x), (R[2, 1] - R[1, 2]) / (4 * x)])
    elif k == 2:
        y = np.sqrt(1 - R[0, 0] + R[1, 1] - R[2, 2]) / 2
        q = np.array([(R[0, 1] + R[1, 0]) / (4 * y), y, (R[1, 2] + R[2, 1]) / (4 * y), (R[0, 2] - R[2, 0]) / (4 * y)])
    else:
        z = np.sqrt(1 - R[0, 0] - R[1, 1] + R[2, 2]) / 2
        q = np.array([(R[0, 2] + R[2, 0]) / (4 * z), (R[1, 2] + R[2, 1]) / (4 * z), z, (R[1, 0] - R[0, 1]) / (4 * z)])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def rpy_to_R(rpy_rad: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z) in radians to a rotation matrix (3, 3)."""
    r, p, y = rpy_rad
    Rx = rotation_about_axis([1, 0, 0], r)
    Ry = rotation_about_axis([0, 1, 0], p)
    Rz = rotation_about_axis([0, 0, 1], y)
    return Rz @ Ry @ Rx


def look_at(eye: np.ndarray, target: np.ndarray, up: ArrayLike = (0.0, 0.0, 1.0)) -> np.ndarray:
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
    with np.errstate(over="ignore", invalid="ignore"):  # entries near 1e308 overflow R.T @ R: not a rotation either
        rigid = np.abs(R.T @ R - np.eye(3)).max() <= ROTATION_TOLERANCE and np.linalg.det(R) > 0
    if not rigid:
        raise InputError(source, field, "a rotation (orthonormal, det +1) in the upper-left 3x3", R.tolist())
    return T
