"""Stereo sensor profiles' holes (issue 33): occlusion bands of known width on the right side, the registration share,
dark / shiny dropout, librealsense's hole filling, the composite's band, the hole statistics, the far placements; the
older ``stereo`` model unchanged to the byte.

The scenes are known depth images: a near strip at z1 before a far plane at z2, whose band is f b (1/z1 - 1/z2) px
wide left of the strip (the second imager sits at +x).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace

import numpy as np
import pytest

from rslos3d.camera import Camera
from rslos3d.contract import LABEL_OBJECT
from rslos3d.errors import ConfigError
from rslos3d.geometry import meters_to_depth_raw
from rslos3d.robot import RobotModel
from rslos3d.sweep import read_sweep
from rslos3d.synth.composite import CompositeConfig, FrameSensor, composite_frame
from rslos3d.synth.composite_dataset import make_composite
from rslos3d.synth.hole_stats import band_width_px, hole_stats
from rslos3d.synth.noise import (
    REALSENSE_D435,
    REALSENSE_D435_FILLED,
    SENSORS,
    ZED2I,
    StereoHolesConfig,
    apply_sensor_noise,
    apply_stereo_holes,
    fill_holes,
)
from rslos3d.synth.objects import load_object
from rslos3d.synth.render import projector_visibility

FOCAL_PX, Z_NEAR_M, Z_FAR_M = 300.0, 1.0, 2.0
STRIP = slice(100, 160)
"""The near strip's columns in the 40 x 240 step scenes."""
QUIET = dict(hole_fraction=0.0, dropout_probability=0.0, projector_contrast=0.0, subpixel_sigma_px=0.0)
"""A profile without its random holes and noise: only the geometry and the fattening are left."""


def _step(config: StereoHolesConfig, albedo: float = 0.5, seed: int = 0):
    """(depth out, exact depth): the near strip before the far plane, seen on a bright textureless background (the
    widest fattening)."""
    depth = np.full((40, 240), Z_FAR_M, np.float32)
    depth[:, STRIP] = Z_NEAR_M
    luma = np.full(depth.shape, 0.95, np.float32)
    out = apply_stereo_holes(depth, np.zeros_like(depth), np.full(depth.shape, albedo, np.float32), luma, FOCAL_PX,
                             np.random.default_rng(seed), config)
    return out, depth


def _runs(row: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) columns of each run of missing readings in ``row``."""
    missing = np.flatnonzero(~np.isfinite(row))
    if not len(missing):
        return []
    breaks = np.flatnonzero(np.diff(missing) > 1)
    starts = np.concatenate([[missing[0]], missing[breaks + 1]])
    ends = np.concatenate([missing[breaks], [missing[-1]]])
    return list(zip(starts.tolist(), ends.tolist()))


def test_a_step_casts_a_band_of_f_b_delta_on_the_second_imagers_side_and_fattening_does_not_fill_it():
    config = replace(REALSENSE_D435, registration_offset_m=0.0, **QUIET)
    out, _ = _step(config)
    width = band_width_px(FOCAL_PX, config.baseline_m, Z_NEAR_M, Z_FAR_M)  # 300 * 0.05 * 0.5 = 7.5 px
    for row in out[2:-2]:
        (first, last), = _runs(row)  # one band only: none on the right of the strip
        assert last == STRIP.start - 1 and abs((last - first + 1) - width) <= 1
    # The fattening is there, on the other side: the strip's reading spreads right onto the far plane.
    right = out[20, STRIP.stop:STRIP.stop + 20]
    assert np.sum(np.abs(right - Z_NEAR_M) < 1e-6) >= 3
    assert np.all(np.abs(out[20, :int(STRIP.start - width - 1)] - Z_FAR_M) < 1e-6)


def test_the_halo_stays_off_the_bands_side_where_the_band_is_narrower_than_it():
    depth = np.full((40, 240), 1.2, np.float32)  # a far plane 20 cm behind: a 2.5 px band, a 3.75 px halo
    depth[:, STRIP] = Z_NEAR_M
    out = apply_stereo_holes(depth, np.zeros_like(depth), np.full(depth.shape, 0.5, np.float32),
                             np.full(depth.shape, 0.95, np.float32), FOCAL_PX, np.random.default_rng(0),
                             replace(REALSENSE_D435, registration_offset_m=0.0, **QUIET))
    near = np.abs(out - Z_NEAR_M) < 1e-6
    assert near[20, STRIP.stop:STRIP.stop + 3].all()  # the halo on the right
    assert not near[:, :STRIP.start].any()  # none on the left, past the band either
    assert not np.isfinite(out[20, STRIP.start - 2:STRIP.start]).any()


def test_the_old_stereo_model_fills_that_band_by_fattening():
    """Why the profiles exist: ``stereo`` lets fattening overwrite the occluded pixels (the band is near empty)."""
    from rslos3d.synth.noise import StereoNoiseConfig, apply_stereo_noise

    depth = np.full((40, 240), Z_FAR_M, np.float32)
    depth[:, STRIP] = Z_NEAR_M
    visible = projector_visibility(depth, FOCAL_PX, 0.05)
    out = apply_stereo_noise(depth, np.zeros_like(depth), visible, np.full(depth.shape, 0.95, np.float32), FOCAL_PX,
                             np.random.default_rng(0), StereoNoiseConfig(hole_fraction=0.0, dropout_probability=0.0))
    assert np.isfinite(out[20, STRIP.start - 7:STRIP.start]).mean() > 0.5


def test_the_registration_share_puts_f_c_delta_of_the_band_past_the_halo_on_the_other_side():
    config = replace(REALSENSE_D435, **QUIET)  # the colour camera 15 mm beside the reference imager
    out, _ = _step(config)
    delta = 1 / Z_NEAR_M - 1 / Z_FAR_M
    left_px = FOCAL_PX * (config.baseline_m - config.registration_offset_m) * delta  # 5.25 px
    right_px = FOCAL_PX * config.registration_offset_m * delta  # 2.25 px
    for row in out[2:-2]:
        (l0, l1), (r0, r1) = _runs(row)
        assert l1 == STRIP.start - 1 and abs((l1 - l0 + 1) - left_px) <= 1
        assert r0 > STRIP.stop and abs((r1 - r0 + 1) - right_px) <= 1
        # Between the strip and that share: the halo (the strip's reading), not the far plane.
        assert np.all(np.abs(row[STRIP.stop:r0] - Z_NEAR_M) < 1e-6)


def test_the_filled_variant_reads_the_far_planes_wrong_depth_in_the_band():
    config = replace(REALSENSE_D435_FILLED, registration_offset_m=0.0, **QUIET)
    out, _ = _step(config)
    band = slice(int(STRIP.start - band_width_px(FOCAL_PX, config.baseline_m, Z_NEAR_M, Z_FAR_M)) + 1, STRIP.start)
    rows = slice(1, -1)  # librealsense's farest_from_around leaves the first and last rows
    assert np.isfinite(out[rows, band]).all()
    np.testing.assert_allclose(out[rows, band], Z_FAR_M, atol=1e-6)
    unfilled, _ = _step(replace(config, hole_fill="none"))
    assert not np.isfinite(unfilled[rows, band]).any()  # the same pixels had no reading before the fill


def test_the_filled_variant_leaves_the_registration_share_empty():
    out, _ = _step(replace(REALSENSE_D435_FILLED, **QUIET))
    row = out[20]
    (r0, r1), = _runs(row[STRIP.stop:])
    assert r1 - r0 + 1 == pytest.approx(FOCAL_PX * 0.015 * 0.5, abs=1)


def test_dark_surfaces_drop_out_and_others_do_not():
    depth = np.full((120, 160), 1.5, np.float32)
    albedo = np.full(depth.shape, 0.5, np.float32)
    albedo[30:90, 40:120] = 0.03  # black plastic
    config = replace(REALSENSE_D435, **QUIET)
    out = apply_stereo_holes(depth, np.zeros_like(depth), albedo, np.full(depth.shape, 0.5, np.float32), FOCAL_PX,
                             np.random.default_rng(1), config)
    dark = ~np.isfinite(out[30:90, 40:120])
    assert dark.mean() == pytest.approx(config.dark_dropout_share, abs=0.2)
    lit = np.ones(depth.shape, bool)
    lit[30:90, 40:120] = False
    assert np.isfinite(out[lit]).all()


def test_shiny_surfaces_drop_out_and_read_nothing_obliquely():
    depth = np.full((120, 160), 1.5, np.float32)
    shiny = np.zeros(depth.shape, bool)
    shiny[:, 80:] = True
    incidence = np.zeros_like(depth)
    incidence[60:] = np.deg2rad(60.0)  # beyond shiny_max_incidence_deg, below the grazing start
    config = replace(REALSENSE_D435, **QUIET)
    out = apply_stereo_holes(depth, incidence, np.full(depth.shape, 0.5, np.float32), np.full(depth.shape, 0.5,
                             np.float32), FOCAL_PX, np.random.default_rng(2), config, shiny)
    assert not np.isfinite(out[60:, 80:]).any()
    assert (~np.isfinite(out[:60, 80:])).mean() == pytest.approx(config.shiny_dropout_share, abs=0.2)
    assert np.isfinite(out[:, :80]).all()


def test_readings_stop_at_the_profiles_range():
    for z_m, seen in ((0.2, False), (1.0, True), (5.0, False)):
        depth = np.full((20, 20), z_m, np.float32)
        out = apply_stereo_holes(depth, np.zeros_like(depth), np.full(depth.shape, 0.5, np.float32),
                                 np.full(depth.shape, 0.5, np.float32), FOCAL_PX, np.random.default_rng(0),
                                 replace(ZED2I, **QUIET))
        assert np.isfinite(out).all() == seen


def test_librealsense_fill_modes_on_known_pixels():
    nan = np.nan
    row = np.array([[nan, 1.0, nan, nan, 3.0, nan]], np.float32)
    np.testing.assert_array_equal(fill_holes(row, "fill_from_left"), [[nan, 1, 1, 1, 3, 3]])
    grid = np.array([[1.0, 2.0, 3.0, 4.0],
                     [5.0, nan, nan, 8.0],
                     [9.0, 1.0, 2.0, 3.0]], np.float32)
    # (1, 1): max(up 2, up-left 1, left 5, down-left 9, down 1) = 9; (1, 2): max(3, 2, 9 (filled left), 1, 2) = 9.
    np.testing.assert_array_equal(fill_holes(grid, "farest_from_around")[1], [5, 9, 9, 8])
    # nearest: (1, 1) min(2, 1, 5, 9, 1) = 1; (1, 2) min(3, 2, 1, 1, 2) = 1.
    np.testing.assert_array_equal(fill_holes(grid, "nearest_from_around")[1], [5, 1, 1, 8])
    with pytest.raises(ConfigError, match="mode"):
        fill_holes(grid, "bilateral")


def test_a_profile_refuses_bad_fields():
    with pytest.raises(ConfigError, match="hole_fill"):
        StereoHolesConfig(hole_fill="left")
    with pytest.raises(ConfigError, match="registration_offset_m"):
        StereoHolesConfig(baseline_m=0.05, registration_offset_m=0.08)


def test_the_stereo_model_is_unchanged_to_the_byte():
    """Golden: the frozen bench_real sets were rendered with ``--sensor stereo``. The digest was made on ebe91ea (before
    the profiles) by this same snippet."""
    rng = np.random.default_rng(5)
    depth = np.full((60, 80), 2.0, np.float32)
    depth[15:45, 30:55] = 1.0
    depth[:, :6] = np.nan
    rgb = np.clip(128 + 40 * rng.standard_normal((60, 80, 3)), 0, 255).astype(np.uint8)
    rgb[:, 60:] = 230
    incidence = np.zeros_like(depth)
    incidence[52:] = np.deg2rad(86.0)
    albedo = np.full(depth.shape, 0.5, np.float32)
    config = SENSORS["stereo"]()
    visible = projector_visibility(depth, 100.0, config.baseline_m)
    with np.errstate(over="ignore"):
        out = apply_sensor_noise(depth, incidence, visible, albedo, rgb, 100.0, np.random.default_rng(3), config)
    digest = hashlib.sha256(meters_to_depth_raw(out, 0.001).tobytes()).hexdigest()
    assert int(np.isfinite(out).sum()) == 3387
    assert digest == "497972581ed221dd3ff48bed4fe19f9c44d6dd8167483b79137f2ed2db2d31aa"


def test_hole_stats_find_the_band_left_of_the_robot_not_right():
    depth = np.full((80, 200), 2.0, np.float32)
    robot = np.zeros(depth.shape, bool)
    robot[:, 90:110] = True
    depth[robot] = 1.0
    depth[:, 82:90] = np.nan  # an 8 px band left of the robot
    stats = hole_stats(depth, robot)
    assert stats.bands[(0, 5)]["left"].share == 1.0 and stats.bands[(0, 5)]["right"].share == 0.0
    assert stats.bands[(5, 10)]["left"].share == pytest.approx(3 / 5)
    assert stats.bands[(10, 20)]["left"].share == 0.0
    assert stats.bands[(0, 5)]["left"].edge_share == 1.0  # the wall 40 px out is 2 m, twice the robot's 1 m
    assert stats.far.share == 0.0


def test_the_real_zed2i_frames_have_their_band_left_of_the_robot(shared_assets, tmp_path):
    """The real Med7 / ZED 2i frames (second imager at +x): beside depth edges 5-30 px out, the left misses more than
    twice the right's share (docs/benchmarks/bench_holes.md: 19-27 % against 6-9 %)."""
    from rslos3d.contract import LABEL_ROBOT
    from rslos3d.testing import write_med7_sweep

    sweep = read_sweep(write_med7_sweep(shared_assets, tmp_path))
    stats = [hole_stats(sweep.load_depth_m(f), sweep.load_gt(f) == LABEL_ROBOT) for f in sweep.frames]
    total = stats[0]
    for more in stats[1:]:
        total = total + more
    for band in ((5, 10), (10, 20), (20, 30)):
        left, right = total.bands[band]["left"].edge_share, total.bands[band]["right"].edge_share
        assert left > 2 * right > 0, (band, left, right)


def test_the_zed2i_profile_has_its_band_left_of_a_near_strip():
    config = replace(ZED2I, **QUIET, band_fill_share=0.0, edge_holes_px=0.0)
    out, depth = _step(config)
    robot = depth < 1.5
    stats = hole_stats(out, robot)
    width = band_width_px(FOCAL_PX, 0.12, Z_NEAR_M, Z_FAR_M)  # 18 px
    assert width > 10
    assert stats.bands[(0, 5)]["left"].share == 1.0 and stats.bands[(5, 10)]["left"].share == 1.0
    assert stats.bands[(0, 5)]["right"].share == 0.0


# ---------------------------------------------------------------------------------------------------------------------
# The composite: the object's band on the recording


def _composite_scene(profile: StereoHolesConfig | None, object_albedo: float = 0.5):
    """A 40 x 120 recording: a wall at 2 m; the object a square at 1 m in the middle (rows 10-29, columns 50-69)."""
    camera = Camera(120, 40, np.array([[FOCAL_PX, 0, 59.5], [0, FOCAL_PX, 19.5], [0, 0, 1]]), np.zeros(5), 0.001,
                    "base", np.eye(4))
    depth = np.full((40, 120), Z_FAR_M, np.float32)
    z = np.full((40, 120), np.nan, np.float32)
    z[10:30, 50:70] = Z_NEAR_M

    class View:
        depth_m = z
        rgb = np.full((40, 120, 3), 200, np.uint8)
        incidence_rad = np.zeros((40, 120), np.float32)
        albedo_luma = np.full((40, 120), object_albedo, np.float32)
        shiny = None

    sensor = FrameSensor(0.0, 0.0, 1.0, 0.0, 4.0, (1.0, 1.0, 1.0), 100)
    config = CompositeConfig(flying_share=0.0, blur_sigma_px=0.0, edge_alpha_sigma_px=0.0, sensor_holes=profile)
    return composite_frame(np.full((40, 120, 3), 120, np.uint8), depth, np.full((40, 120), np.nan, np.float32),
                           np.zeros((40, 120), np.uint8), View, sensor, camera, np.random.default_rng(0), config)


def test_a_composited_object_casts_its_band_onto_the_wall_behind_it():
    profile = replace(REALSENSE_D435, registration_offset_m=0.0)
    result = _composite_scene(profile)
    width = band_width_px(FOCAL_PX, profile.baseline_m, Z_NEAR_M, Z_FAR_M)  # 7.5 px
    row = result.depth_m[20]
    (first, last), = _runs(row)
    assert last == 49 and abs((last - first + 1) - width) <= 1
    # The halo (4 px) spreads onto the other side only.
    np.testing.assert_allclose(row[70:74], Z_NEAR_M, atol=1e-6)
    assert np.all(row[:int(50 - width - 1)] == Z_FAR_M)
    assert (result.gt == LABEL_OBJECT).sum() == 400
    # Without a profile the object casts none: the band is the halo instead (as before).
    plain = _composite_scene(None).depth_m[20]
    assert np.isfinite(plain).all()


def test_a_composited_object_in_a_filled_recording_gets_wrong_readings_in_its_band():
    profile = replace(REALSENSE_D435_FILLED, registration_offset_m=0.0)
    row = _composite_scene(profile).depth_m[20]
    assert np.isfinite(row).all()
    np.testing.assert_allclose(row[44:50], Z_FAR_M, atol=1e-6)


def test_a_dark_composited_object_loses_its_readings():
    result = _composite_scene(replace(REALSENSE_D435, registration_offset_m=0.0), object_albedo=0.03)
    assert (~np.isfinite(result.depth_m[10:30, 50:70])).mean() > 0.3
    grey = _composite_scene(replace(REALSENSE_D435, registration_offset_m=0.0))
    assert np.isfinite(grey.depth_m[10:30, 50:70]).all()


# ---------------------------------------------------------------------------------------------------------------------
# Placements: held clear of the hand, in front of it; a D435 recording end to end


def _hand_middle_and_object(dataset, name):
    """Per frame: (camera-to-object distance, camera-to-hand-middle distance), m (the object's centre: its bounding
    box's)."""
    sweep = read_sweep(dataset / "sweeps" / f"object_{name}")
    robot = RobotModel(sweep.robot.urdf)
    provenance = json.loads((dataset / "composite.json").read_text())
    T_gripper_object = np.array(sweep.extra["synth"]["T_gripper_object"])
    vertices = load_object(name).vertices
    center = np.append((vertices.min(axis=0) + vertices.max(axis=0)) / 2, 1.0)
    hand_z = provenance["hand_reach_mm"] / 1000
    out = []
    for frame in sweep.frames:
        T_base_link = robot.forward_kinematics(robot.joint_vector(frame.joints))
        T_base_camera = robot.camera_pose(T_base_link, sweep.camera)
        T_base_gripper = T_base_link[sweep.robot.gripper_link]
        camera_m = T_base_camera[:3, 3]
        obj = (T_base_gripper @ T_gripper_object @ center)[:3]
        middle = (T_base_gripper @ np.array([0, 0, hand_z / 2, 1.0]))[:3]
        out.append((np.linalg.norm(obj - camera_m), np.linalg.norm(middle - camera_m)))
    return out


def test_front_placements_lie_between_the_hand_and_the_camera_and_clear_ones_touch_nothing(tiny_dataset, tmp_path):
    arm = tiny_dataset(3) / "sweeps" / "arm_00"
    front = make_composite(arm, ["brick"], tmp_path / "front", seed=3, config=CompositeConfig(placement="front"))
    placement = front.placements["brick"]
    assert placement.min_link_distance_m >= CompositeConfig().clearance_m
    # The tiny sweep turns its wrist (the camera on three sides of the hand): in front in most frames, not all.
    distances = _hand_middle_and_object(tmp_path / "front", "brick")
    assert sum(object_m < hand_m for object_m, hand_m in distances) >= 2
    make_composite(arm, ["brick"], tmp_path / "beyond", seed=3)
    assert sum(o < h for o, h in _hand_middle_and_object(tmp_path / "beyond", "brick")) < 2  # the test can tell
    assert json.loads((tmp_path / "front" / "composite.json").read_text())["placement"] == "front"
    clear = make_composite(arm, ["brick"], tmp_path / "clear", seed=3,
                           config=CompositeConfig(touching_share=0.0, gap_clear_m=(0.02, 0.06)))
    assert not clear.placements["brick"].touching
    assert 0.02 <= clear.placements["brick"].gap_m <= 0.06
    assert clear.placements["brick"].min_link_distance_m >= 0.015


def test_synth_renders_with_each_new_profile_and_composites_with_its_holes(tmp_path):
    from rslos3d.synth.__main__ import main as synth_main

    for sensor in ("realsense-d435", "realsense-d435-filled", "zed2i"):
        out = tmp_path / sensor
        assert synth_main(["--out", str(out), "--frames", "2", "--size", "160x120", "--objects", "dark_spoon",
                           "--arm-sweeps", "1", "--background-frames", "1", "--sensor", sensor]) == 0
        depth = read_sweep(out / "sweeps" / "arm_00")
        assert any(np.isfinite(depth.load_depth_m(f)).mean() > 0.3 for f in depth.frames)
    assert synth_main(["composite", str(tmp_path / "realsense-d435" / "sweeps" / "arm_00"), "--objects", "small_cube",
                       "--out", str(tmp_path / "c"), "--sensor-holes", "realsense-d435", "--touching-share",
                       "0"]) == 0
    provenance = json.loads((tmp_path / "c" / "composite.json").read_text())
    assert provenance["sensor_holes"] == "realsense-d435" and provenance["touching_share"] == 0.0
