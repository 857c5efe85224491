"""The static scene behind a fixed camera (``rslos3d.static_scene``): its colour learned from arm frames with the robot
left out, a frame's changes against it (not the robot's shadow), the object grown through them, and the no-reading
rule taking the scene's word where it is known. Drawn frames with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from rslos3d.no_reading import supported_without_reading
from rslos3d.static_scene import (
    SceneColour,
    StaticSceneConfig,
    camera_is_static,
    changed,
    extend_through_change,
    read_scene,
    scene_change,
    scene_colour,
    write_scene,
)
from rslos3d.transforms import T_from_twist

H, W = 120, 160
BROWN = (120, 80, 50)
"""The wooden floor every frame shows."""


def floor(rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) uint8: the floor with a few levels of sensor noise."""
    return np.clip(np.array(BROWN, np.float32) + rng.normal(0, 2, (H, W, 3)), 0, 255).astype(np.uint8)


def arm_frames(count: int = 6) -> list[tuple[np.ndarray, np.ndarray]]:
    """Arm frames: a white arm (robot label) in another column each frame, the floor elsewhere."""
    rng = np.random.default_rng(0)
    frames = []
    for i in range(count):
        rgb, robot = floor(rng), np.zeros((H, W), bool)
        robot[:, 20 * i:20 * i + 30] = True
        rgb[robot] = (235, 235, 230)
        frames.append((rgb, robot))
    return frames


def test_a_fixed_camera_is_told_from_a_moving_one():
    pose = T_from_twist(np.array([0.1, 0.2, 0.0, 1.0, 0.5, 1.2]))
    assert camera_is_static([pose, pose @ T_from_twist(np.array([0, 0, 0, 0.001, 0, 0]))])
    assert not camera_is_static([pose, pose @ T_from_twist(np.array([0, 0, 0, 0.005, 0, 0]))])  # 5 mm
    assert not camera_is_static([pose, pose @ T_from_twist(np.array([0, np.deg2rad(1.0), 0, 0, 0, 0]))])  # 1 deg
    assert not camera_is_static([])


def test_the_scene_colour_leaves_the_robot_out_and_knows_where_it_saw_too_little():
    frames = arm_frames()
    scene = scene_colour(frames)
    assert scene is not None and scene.frames == 6
    assert np.abs(scene.rgb[scene.seen] - BROWN).max() < 10  # the arm's white (235) never enters the median
    assert np.allclose(scene.rgb[scene.seen].mean(axis=0), BROWN, atol=1.0)  # (uint8 truncation: half a level low)
    # Columns 30..140 are under the arm in 1 or 2 of 6 frames (grown by the margin): seen; none is robot in all.
    assert scene.seen[:, 50:110].all()
    assert 1.0 < scene.noise_level < 4.0  # the floor's own noise, sigma 2 per channel (max of three: a bit more)
    assert scene_colour(frames[:2]) is None  # fewer frames than min_frames
    narrow = scene_colour(frames, StaticSceneConfig(min_frames=6))
    assert narrow is not None and not narrow.seen[:, 50].any()  # every column is under the arm once


def test_a_dark_object_is_a_change_and_the_robots_shadow_is_not():
    scene = scene_colour(arm_frames())
    assert scene is not None
    rgb = floor(np.random.default_rng(1))
    rgb[40:60, 40:80] = (35, 35, 38)  # a black knife on the floor
    rgb[80:100, 40:80] = (72, 48, 30)  # the arm's shadow: the floor at 60 % of its light
    found = changed(rgb, scene)
    assert found[40:60, 40:80].all()
    assert not found[80:100, 40:80].any()
    assert found.sum() == 20 * 40  # the floor's noise is no change anywhere
    with pytest.raises(Exception, match="scene's size"):
        changed(rgb[:60], scene)


def test_the_object_grows_through_changes_it_touches_within_reach_and_off_the_robot():
    scene = scene_colour(arm_frames())
    assert scene is not None
    rgb = floor(np.random.default_rng(2))
    rgb[50:54, 20:120] = (30, 30, 30)  # a black handle 100 px long ...
    rgb[60:70, 130:140] = (30, 30, 30)  # ... and an unrelated dark patch (not touching it)
    robot = np.zeros((H, W), bool)
    robot[40:70, 0:16] = True  # the hand, 4 px from the handle's start
    held = np.zeros((H, W), bool)
    held[:, :110] = True  # the held-object region ends before the handle does
    obj = np.zeros((H, W), bool)
    obj[50:54, 60:64] = True  # the few pixels depth gave
    change = scene_change(rgb, scene)
    grown = extend_through_change(obj, change, held, robot)
    assert grown[50:54, 24:110].all()  # along the handle, to the region's end
    assert not grown[:, 110:].any() and not grown[60:70, 130:140].any()
    assert not grown[50:54, 16:20].any()  # within the robot margin (4 px at 640 wide: 1 px here): not grown into
    seeded = extend_through_change(np.zeros_like(obj), change, held, robot, seeds=obj)
    assert np.array_equal(seeded, grown)  # pass 1's changed object pixels seed it as well


def test_without_a_reading_the_scene_decides_where_it_is_known():
    scene = scene_colour(arm_frames())
    assert scene is not None
    rgb = floor(np.random.default_rng(3))
    rgb[40:80, 40:80] = (200, 40, 30)  # a red object ...
    depth = np.full((H, W), 2.5, np.float32)
    depth[40:80, 40:80] = 1.5
    depth[40:80, 80:90] = np.nan  # ... a stereo shadow band beside it, showing the floor
    depth[55:65, 50:70] = np.nan  # and a stripe of its own without readings
    candidate = np.zeros((H, W), bool)
    candidate[40:80, 40:90] = True  # grown into the band
    robot = np.zeros((H, W), bool)
    kept = supported_without_reading(candidate, depth, rgb, robot, change=scene_change(rgb, scene))
    assert kept[40:80, 40:80].all() and not kept[:, 80:].any()
    unknown = SceneColour(np.full_like(scene.rgb, np.nan), scene.noise_level, scene.frames)
    fallback = supported_without_reading(candidate, depth, rgb, robot, change=scene_change(rgb, unknown))
    assert np.array_equal(fallback, supported_without_reading(candidate, depth, rgb, robot))  # the colour rule


def test_the_scene_is_written_as_a_picture_and_read_back(tmp_path):
    scene = scene_colour(arm_frames(), StaticSceneConfig(min_frames=6))
    assert scene is not None
    path = write_scene(tmp_path / "scene", "stand", scene, "calib/stand.json")
    back = read_scene(path)
    assert np.array_equal(back.seen, scene.seen)
    assert np.abs(back.rgb[back.seen] - scene.rgb[scene.seen]).max() <= 0.5
    assert back.frames == 6 and back.noise_level == pytest.approx(scene.noise_level, abs=1e-3)
    (tmp_path / "scene" / "stand.json").write_text('{"format": "other"}')
    with pytest.raises(Exception, match="rslos3d.scene/1"):
        read_scene(path)
