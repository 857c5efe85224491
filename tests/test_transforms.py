"""SE(3) helpers: the group axioms and round trips as property tests, plus golden values and exceptions.

Property tests draw rotations from quaternions and rotation vectors and translations in metres
(seeded: the same examples on every machine, no example database); feature tests pin the
calibration's update against OpenCV's Rodrigues, which it replaced; exception tests check that
``as_rigid_T`` names the file and field of a non-rigid matrix.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rslos3d.errors import InputError
from rslos3d.transforms import (
    QUATERNION_MIN_NORM,
    R_from_quaternion_xyzw,
    R_from_rotvec,
    T_from_twist,
    apply_T,
    as_rigid_T,
    inv_T,
    make_T,
    quaternion_xyzw_from_R,
    rotation_about_axis,
    rotation_angle_deg,
    rotation_angle_rad,
    rotvec_from_R,
    rpy_to_R,
    twist_from_T,
)

PROPERTY = settings(max_examples=60, deadline=None, derandomize=True, database=None)
"""The same 60 examples per property on every machine (derandomized, no example database)."""

ATOL = 1e-12
#: Near 0 and pi, the angle from the trace (arccos) loses half the float digits: sqrt(2 * 2.2e-16) ~ 2e-8 rad.
ANGLE_ATOL_RAD = 1e-7

unit = st.floats(-1.0, 1.0, allow_nan=False)
quaternions = st.tuples(unit, unit, unit, unit).map(np.array).filter(lambda q: np.linalg.norm(q) > 0.1)
translations_m = st.tuples(*[st.floats(-10.0, 10.0, allow_nan=False)] * 3).map(np.array)
axes = st.tuples(unit, unit, unit).map(np.array).filter(lambda a: np.linalg.norm(a) > 0.1)
#: Angles below pi (at pi, axis and -axis are the same rotation, so the log map cannot be unique).
angles_rad = st.floats(0.0, np.pi - 1e-6, allow_nan=False)
rotvecs = st.builds(lambda axis, angle: axis / np.linalg.norm(axis) * angle, axes, angles_rad)
rotations = quaternions.map(R_from_quaternion_xyzw)
transforms = st.builds(make_T, rotations, translations_m)
points_m = st.tuples(*[st.floats(-10.0, 10.0, allow_nan=False)] * 3).map(np.array)


def assert_rotation(R: np.ndarray) -> None:
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=ATOL)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=ATOL)


# --------------------------------------------------------------------------- group axioms
@PROPERTY
@given(transforms)
def test_inverse_composes_to_identity_on_both_sides(T_a_b):
    np.testing.assert_allclose(T_a_b @ inv_T(T_a_b), np.eye(4), atol=1e-11)
    np.testing.assert_allclose(inv_T(T_a_b) @ T_a_b, np.eye(4), atol=1e-11)
    np.testing.assert_allclose(inv_T(inv_T(T_a_b)), T_a_b, atol=1e-11)


@PROPERTY
@given(st.lists(transforms, min_size=1, max_size=4))
def test_inverse_of_a_stack_is_the_stack_of_inverses(stack):
    batch = np.stack(stack)
    np.testing.assert_allclose(inv_T(batch), np.stack([inv_T(T) for T in stack]), atol=ATOL)


@PROPERTY
@given(transforms, transforms, transforms)
def test_composition_is_associative_and_stays_rigid(T_a_b, T_b_c, T_c_d):
    np.testing.assert_allclose((T_a_b @ T_b_c) @ T_c_d, T_a_b @ (T_b_c @ T_c_d), atol=1e-10)
    as_rigid_T(T_a_b @ T_b_c @ T_c_d, None, "T")  # no InputError
    np.testing.assert_allclose(inv_T(T_a_b @ T_b_c), inv_T(T_b_c) @ inv_T(T_a_b), atol=1e-10)


@PROPERTY
@given(transforms)
def test_identity_is_neutral(T_a_b):
    identity = make_T()
    np.testing.assert_array_equal(identity, np.eye(4))
    np.testing.assert_allclose(identity @ T_a_b, T_a_b, atol=0)
    np.testing.assert_allclose(T_a_b @ identity, T_a_b, atol=0)
    np.testing.assert_array_equal(inv_T(identity), identity)


@PROPERTY
@given(transforms, transforms, points_m)
def test_apply_T_is_the_matrix_product_on_homogeneous_points(T_a_b, T_b_c, p_c):
    p_b = apply_T(T_b_c, p_c)
    np.testing.assert_allclose(p_b, (T_b_c @ np.r_[p_c, 1.0])[:3], atol=1e-11)
    np.testing.assert_allclose(apply_T(T_a_b @ T_b_c, p_c), apply_T(T_a_b, p_b), atol=1e-10)
    np.testing.assert_allclose(apply_T(inv_T(T_b_c), p_b), p_c, atol=1e-10)
    # A batch of points maps point by point.
    batch = np.stack([p_c, 2 * p_c, -p_c])
    np.testing.assert_allclose(apply_T(T_b_c, batch), np.stack([apply_T(T_b_c, p) for p in batch]), atol=ATOL)


# --------------------------------------------------------------------------- quaternions
@PROPERTY
@given(quaternions)
def test_a_quaternion_and_its_negation_are_the_same_rotation(q_xyzw):
    R = R_from_quaternion_xyzw(q_xyzw)
    assert_rotation(R)
    np.testing.assert_allclose(R_from_quaternion_xyzw(-q_xyzw), R, atol=ATOL)
    np.testing.assert_allclose(R_from_quaternion_xyzw(3.5 * q_xyzw), R, atol=ATOL)  # normalised first


@PROPERTY
@given(quaternions)
def test_quaternion_to_rotation_to_quaternion_is_the_same_quaternion_up_to_sign(q_xyzw):
    q_unit = q_xyzw / np.linalg.norm(q_xyzw)
    back = quaternion_xyzw_from_R(R_from_quaternion_xyzw(q_xyzw))
    assert np.linalg.norm(back) == pytest.approx(1.0, abs=ATOL) and back[3] >= 0
    # Up to sign: with w ~ 0 either sign of the rest is w >= 0.
    assert min(np.abs(back - q_unit).max(), np.abs(back + q_unit).max()) < 1e-10


@PROPERTY
@given(rotations)
def test_rotation_to_quaternion_to_rotation_is_the_same_rotation(R):
    q_xyzw = quaternion_xyzw_from_R(R)
    np.testing.assert_allclose(R_from_quaternion_xyzw(q_xyzw), R, atol=1e-11)
    np.testing.assert_allclose(quaternion_xyzw_from_R(make_T(R, [1.0, 2.0, 3.0])), q_xyzw, atol=0)


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]])
def test_half_turns_give_their_axis_as_quaternion(axis):
    """At pi w is 0: the largest of x, y, z is found first, so the axis comes out exact."""
    unit_axis = np.asarray(axis, float) / np.linalg.norm(axis)
    q_xyzw = quaternion_xyzw_from_R(rotation_about_axis(unit_axis, np.pi))
    assert abs(q_xyzw[3]) < 1e-15
    np.testing.assert_allclose(np.abs(q_xyzw[:3]), np.abs(unit_axis), atol=1e-15)


@pytest.mark.parametrize("q_xyzw", [[0, 0, 0, 0], [QUATERNION_MIN_NORM / 2, 0, 0, 0], [np.nan, 0, 0, 1],
                                    [np.inf, 0, 0, 1]])
def test_a_quaternion_without_direction_is_refused(q_xyzw):
    with pytest.raises(ValueError, match="has no direction"):
        R_from_quaternion_xyzw(q_xyzw)


# --------------------------------------------------------------------------- exp / log
@PROPERTY
@given(rotvecs, translations_m)
def test_twist_exp_then_log_is_the_twist(rotvec_rad, t_m):
    xi = np.r_[rotvec_rad, t_m]
    T = T_from_twist(xi)
    assert_rotation(T[:3, :3])
    np.testing.assert_allclose(twist_from_T(T), xi, atol=1e-9)
    assert rotation_angle_rad(T) == pytest.approx(np.linalg.norm(rotvec_rad), abs=ANGLE_ATOL_RAD)


@PROPERTY
@given(transforms)
def test_twist_log_then_exp_is_the_transform(T_a_b):
    xi = twist_from_T(T_a_b)
    assert np.linalg.norm(xi[:3]) <= np.pi + ATOL
    np.testing.assert_allclose(T_from_twist(xi), T_a_b, atol=1e-10)


@pytest.mark.parametrize("angle_rad", [0.0, 1e-300, 1e-17, 1e-10, 1e-6, 1e-3, np.pi / 2, np.pi - 1e-9, np.pi])
def test_log_is_accurate_at_small_and_half_turn_angles(angle_rad):
    axis = np.array([2.0, -1.0, 0.5]) / np.linalg.norm([2.0, -1.0, 0.5])
    rotvec = rotvec_from_R(R_from_rotvec(axis * angle_rad))
    if angle_rad == np.pi:  # both signs are the same rotation
        rotvec = rotvec if rotvec @ axis > 0 else -rotvec
    np.testing.assert_allclose(rotvec, axis * angle_rad, atol=1e-9 if angle_rad > np.pi - 1e-6 else 1e-15)


def test_a_zero_twist_is_the_identity():
    np.testing.assert_array_equal(T_from_twist(np.zeros(6)), np.eye(4))
    np.testing.assert_array_equal(twist_from_T(np.eye(4)), np.zeros(6))


def test_twist_translation_is_not_rotated():
    """``T_from_twist`` is [exp(omega), t] (the calibration's update), not the coupled SE(3) exponential."""
    T = T_from_twist([0, 0, np.pi / 2, 1.0, 0, 0])
    np.testing.assert_allclose(T[:3, 3], [1.0, 0, 0], atol=0)
    np.testing.assert_allclose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)


@PROPERTY
@given(st.tuples(*[st.floats(-3.5, 3.5, allow_nan=False)] * 3).map(np.array))
def test_exp_matches_opencv_rodrigues(rotvec_rad):
    """The calibration's twist update used ``cv2.Rodrigues`` before: the one Rodrigues here agrees to float precision.
    """
    R_cv, _ = cv2.Rodrigues(rotvec_rad)
    np.testing.assert_allclose(R_from_rotvec(rotvec_rad), R_cv, atol=1e-14)


# --------------------------------------------------------------------------- angles and rpy
@PROPERTY
@given(axes, st.floats(0.0, np.pi, allow_nan=False))
def test_the_angle_of_a_rotation_about_an_axis_is_that_angle(axis, angle_rad):
    R = rotation_about_axis(axis, angle_rad)
    assert_rotation(R)
    assert rotation_angle_rad(R) == pytest.approx(angle_rad, abs=ANGLE_ATOL_RAD)
    assert rotation_angle_rad(make_T(R)) == rotation_angle_rad(R)
    assert rotation_angle_deg(make_T(R)) == pytest.approx(np.degrees(angle_rad), abs=np.degrees(ANGLE_ATOL_RAD))
    # About the opposite axis, the same angle the other way: the same rotation.
    np.testing.assert_allclose(rotation_about_axis(-axis, -angle_rad), R, atol=ATOL)


@PROPERTY
@given(st.tuples(*[st.floats(-2 * np.pi, 2 * np.pi, allow_nan=False)] * 3).map(np.array))
def test_rpy_is_a_proper_rotation_composed_about_fixed_axes(rpy_rad):
    R = rpy_to_R(rpy_rad)
    assert_rotation(R)
    roll, pitch, yaw = rpy_rad
    np.testing.assert_allclose(R, rotation_about_axis([0, 0, 1], yaw) @ rotation_about_axis([0, 1, 0], pitch)
                               @ rotation_about_axis([1, 0, 0], roll), atol=0)


def test_rpy_golden_value():
    """A quarter turn of yaw maps x to y (URDF: fixed axes, yaw last)."""
    np.testing.assert_allclose(rpy_to_R([0, 0, np.pi / 2]) @ [1, 0, 0], [0, 1, 0], atol=1e-15)


# --------------------------------------------------------------------------- as_rigid_T
@PROPERTY
@given(transforms)
def test_as_rigid_T_accepts_rigid_transforms_as_float64(T_a_b):
    checked = as_rigid_T(T_a_b.tolist(), "calib/head.json", "mount.T_link_camera")
    assert checked.dtype == np.float64
    np.testing.assert_array_equal(checked, T_a_b)


def _scaled(T):
    return make_T(1.01 * T[:3, :3], T[:3, 3])


def _sheared(T):
    return make_T(T[:3, :3] @ np.array([[1, 0.01, 0], [0, 1, 0], [0, 0, 1]]), T[:3, 3])


def _mirrored(T):
    return make_T(T[:3, :3] @ np.diag([1.0, 1.0, -1.0]), T[:3, 3])


def _projective(T):
    out = T.copy()
    out[3, 0] = 0.5
    return out


def _non_finite(T):
    out = T.copy()
    out[0, 3] = np.nan
    return out


@PROPERTY
@given(transforms, st.sampled_from([(_scaled, "a rotation"), (_sheared, "a rotation"), (_mirrored, "a rotation"),
                                    (_projective, "bottom row"), (_non_finite, "finite numbers")]))
def test_as_rigid_T_rejects_non_rigid_input_naming_file_and_field(T_a_b, spoil):
    make_bad, expected = spoil
    with pytest.raises(InputError, match=expected) as error:
        as_rigid_T(make_bad(T_a_b), "calib/head.json", "mount.T_link_camera")
    assert error.value.source == "calib/head.json" and error.value.field == "mount.T_link_camera"
    assert str(error.value).startswith("calib/head.json: field 'mount.T_link_camera': expected")


@pytest.mark.parametrize("value, expected", [
    (np.eye(3), "a 4x4 array of numbers"),
    ([[1, 2], [3]], "a 4x4 array of numbers"),
    ("identity", "a 4x4 array of numbers"),
    (None, "a 4x4 array of numbers"),
])
def test_as_rigid_T_rejects_what_is_no_4x4_matrix(value, expected):
    with pytest.raises(InputError, match=expected):
        as_rigid_T(value, "calib/head.json", "mount.T_link_camera")
