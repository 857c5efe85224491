"""Labels where the hand holds little: a 15 mm cube inside the fingers, an object held 4 cm off the flange, and the
robot's outline on a stereo camera with a halo (issue 33's feature tests).

The occluder margin (``ObjectConfig.occluder_from_arm_sweeps``): what the arm sweeps measure of how near the empty
hand's readings come in front of its meshes, unit-tested on drawn depth; then end to end on small synthetic renders
(the demo robot, structured light or stereo) against their ground truth, each beside the setting it replaced, so that
the test fails if the feature stops working."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rslos3d.camera import read_camera, write_camera
from rslos3d.contract import LABEL_OBJECT
from rslos3d.evaluation import evaluate
from rslos3d.imageio import read_label
from rslos3d.objectmask import ObjectConfig, occluder_margin_m
from rslos3d.pipeline import CollectConfig, collect
from rslos3d.robot_check import nearer_quantile_m
from rslos3d.sweep import find_sweeps
from rslos3d.synth.dataset import SynthConfig, make_dataset
from rslos3d.synth.noise import SENSORS
from rslos3d.transforms import T_from_twist


def test_the_hands_readings_in_front_of_its_mesh_are_measured_as_a_quantile():
    robot = np.full((40, 40), np.nan, np.float32)
    robot[10:30, 10:30] = 1.0
    depth = np.full((40, 40), 2.0, np.float32)
    rng = np.random.default_rng(0)
    depth[10:30, 10:30] = 1.0 + rng.uniform(-0.003, 0.003, (20, 20))  # the hand's readings within 3 mm of the mesh
    depth[12, 12] = np.nan  # no reading: not counted
    region = np.isfinite(robot)
    nearer = nearer_quantile_m(depth, robot, region, 0.99, 100)
    assert 0.0025 < nearer <= 0.003
    depth[10:12, 10:30] = 0.97  # 40 readings 3 cm in front: more than 1 % of 399
    assert nearer_quantile_m(depth, robot, region, 0.99, 100) == pytest.approx(0.03, abs=1e-5)
    assert np.isnan(nearer_quantile_m(depth, robot, region, 0.99, 401))  # too few readings: not measured
    assert np.isnan(nearer_quantile_m(depth, robot, np.zeros_like(region), 0.99, 1))


def test_the_occluder_margin_is_the_arm_sweeps_median_within_its_bounds():
    config = ObjectConfig()
    assert occluder_margin_m([0.005, 0.006, 0.5], config) == pytest.approx(0.006)
    assert occluder_margin_m([0.001, 0.002], config) == config.occluder_min_m  # never below a mesh's error
    assert occluder_margin_m([0.05, 0.06], config) == config.model_occluder_margin_m  # never above the fixed one
    assert occluder_margin_m([], config) is None and occluder_margin_m([float("nan")], config) is None
    assert occluder_margin_m([0.006], replace(config, occluder_from_arm_sweeps=False)) is None


def _render(out: Path, **settings) -> list:
    base = dict(frames_per_sweep=4, arm_sweeps=1, background_frames=2, seed=3)
    make_dataset(out, SynthConfig(**{**base, **settings}))
    return find_sweeps([out])


def _object_frames(out: Path, sweeps: list) -> list[dict]:
    """Per object frame with ground truth: its pass-1 status, gt object px and the final label's object IoU."""
    outcomes = {(s, o["id"]): o for s, v in json.loads((out / "report.json").read_text())["sweeps"].items()
                for o in v["outcomes"]}
    rows = []
    for sweep in sweeps:
        if sweep.kind != "object":
            continue
        for frame in sweep.frames:
            gt = sweep.load_gt(frame) == LABEL_OBJECT
            path = out / "labels" / sweep.name / f"{frame.id}.png"
            label = read_label(path) == LABEL_OBJECT if path.exists() else np.zeros_like(gt)
            union = (gt | label).sum()
            rows.append({"id": frame.id, "gt_px": int(gt.sum()), "status": outcomes[(sweep.name, frame.id)]["status"],
                         "iou": float((gt & label).sum() / union) if union else 1.0})
    return rows


def test_a_15mm_cube_inside_the_fingers_is_labelled_not_skipped(tmp_path):
    sweeps = _render(tmp_path / "data", objects=("tiny_cube",), frames_per_sweep=8)
    config = CollectConfig(arm_mask="model", coco=None, view_page=False)
    collect(sweeps, tmp_path / "out", config)
    rows = [r for r in _object_frames(tmp_path / "out", sweeps) if r["gt_px"] >= 40]  # 40-110 px at 640x480
    assert len(rows) >= 4
    assert all(r["status"] == "labelled" for r in rows), rows
    assert np.mean([r["iou"] for r in rows]) >= 0.5, rows
    # The fixed 2 cm margin and the old 50 px floor: the cube lies within 2 cm of the palm behind it and is the arm.
    old = replace(config, objects=replace(config.objects, occluder_from_arm_sweeps=False, min_object_px=50))
    collect(sweeps, tmp_path / "old", old)
    old_rows = [r for r in _object_frames(tmp_path / "old", sweeps) if r["gt_px"] >= 40]
    assert sum(r["status"] == "skipped" for r in old_rows) >= len(old_rows) // 2, old_rows
    assert np.mean([r["iou"] for r in old_rows]) < np.mean([r["iou"] for r in rows]) - 0.2, (old_rows, rows)


def test_an_object_held_4cm_off_the_flange_touching_nothing_is_found(tmp_path):
    sweeps = _render(tmp_path / "data", objects=("brick",), held_clearance_m=0.04)
    config = CollectConfig(arm_mask="model", coco=None, view_page=False)
    collect(sweeps, tmp_path / "out", config)
    rows = [r for r in _object_frames(tmp_path / "out", sweeps) if r["gt_px"] >= 300]
    assert len(rows) >= 3
    # Found (IoU >= 0.3, the word) in all but one frame, 0.99 / 0.91 / 0.23 when written.
    assert sum(r["iou"] >= 0.3 for r in rows) >= len(rows) - 1 and np.mean([r["iou"] for r in rows]) >= 0.6, rows


def test_the_robots_outline_halo_is_trimmed_on_a_stereo_arm_frame(tmp_path):
    """A stereo camera spreads the arm's depth a few px onto the wall behind it (its halo) and a real calibration is a
    few mm off (the render overhangs the arm on one side): the arm sweep's robot label, decided within halo and
    tolerance by colour, is closer to the truth than the depth and model outline."""
    _render(tmp_path / "data", objects=(), noise=SENSORS["stereo"](), size=(320, 240))
    camera_file = tmp_path / "data" / "calib" / "demo_head_camera.json"
    camera = read_camera(camera_file)  # 4 mm and 0.3 degrees off, as bench_real's panda_far camera
    error = T_from_twist(np.array([0.0, np.deg2rad(0.3), 0.0, 0.004, 0.0, 0.0]))
    write_camera(camera_file, replace(camera, T_link_camera=camera.T_link_camera @ error))
    sweeps = [s for s in find_sweeps([tmp_path / "data"]) if s.kind == "arm"]
    config = CollectConfig(arm_mask="model", coco=None, view_page=False)
    collect(sweeps, tmp_path / "out", config)
    untrimmed = replace(config, model_check=replace(config.model_check, outline_by_colour=False))
    collect(sweeps, tmp_path / "off", untrimmed)
    trimmed_iou = evaluate(tmp_path / "out", sweeps)["overall"]["robot_miou_arm_sweeps"]
    untrimmed_iou = evaluate(tmp_path / "off", sweeps)["overall"]["robot_miou_arm_sweeps"]
    assert trimmed_iou > untrimmed_iou + 0.005, (trimmed_iou, untrimmed_iou)  # 0.893 against 0.825 when written
    outcomes = json.loads((tmp_path / "out" / "report.json").read_text())["sweeps"][sweeps[0].name]["outcomes"]
    assert np.median([o["model"]["halo_px"] for o in outcomes if o.get("model")]) >= 1.0  # a halo to trim


def test_dark_objects_held_clear_before_a_fixed_stereo_camera_are_found_by_the_scene_colour(shared_assets, tmp_path):
    """A Panda seen from 1.75 m by a stand D435 (960x540, its holes and dark dropout), holding a dark spoon and a black
    knife 4 cm off the fingers: few readings of their own. The scene colour learned from the arm sweep (its frames'
    own noise: rendered apart from the object sweeps, no composite) finds them; without it they are half lost."""
    width, height, fx = 960, 540, 690.0
    profile, camera_file = tmp_path / "profile.json", tmp_path / "camera.json"
    joints = [f"panda_joint{i}" for i in range(1, 7)]
    ranges = dict(zip(joints, ([-0.8, 0.8], [-0.6, 0.6], [-0.8, 0.8], [-2.4, -1.2], [-1.0, 1.0], [1.0, 2.6])))
    profile.write_text(json.dumps({"sweep_joints": joints, "sweep_ranges": ranges, "stand_distance_m": 1.75,
                                   "stand_azimuth_rad": -0.9, "stand_elevation_rad": 0.35}))
    camera_file.write_text(json.dumps({
        "format": "rslos3d.camera/1", "width": width, "height": height,
        "K": [[fx, 0, (width - 1) / 2], [0, fx, (height - 1) / 2], [0, 0, 1]], "distortion": [0.0] * 5,
        "depth_unit_m": 0.001, "mount": {"link": "panda_link0", "T_link_camera": np.eye(4).tolist()}}))
    sweeps = _render(tmp_path / "data", robot_urdf=shared_assets / "robots" / "panda" / "panda.urdf",
                     profile_path=profile, camera_path=camera_file, objects=("dark_spoon", "black_knife"),
                     frames_per_sweep=6, background_frames=1, size=(width, height), seed=4,
                     held_clearance_m=0.04, noise=SENSORS["realsense-d435"]())
    config = CollectConfig(arm_mask="model", coco=None, view_page=False)
    collect(sweeps, tmp_path / "on", config)
    collect(sweeps, tmp_path / "off", replace(config, static_scene=replace(config.static_scene, enabled=False)))
    on = evaluate(tmp_path / "on", sweeps)["overall"]["contract"]["object_miou"]
    off = evaluate(tmp_path / "off", sweeps)["overall"]["contract"]["object_miou"]
    assert list((tmp_path / "on" / "scene").glob("*.png")), "the fixed camera's scene colour is written"
    cameras = json.loads((tmp_path / "on" / "report.json").read_text())["cameras"]
    assert [entry["scene"].startswith("scene/") for entry in cameras.values()] == [True]
    assert "What the arm sweeps measured of each camera" in (tmp_path / "on" / "report.md").read_text()
    assert on >= 0.55 and on >= off + 0.2, (on, off)  # 0.711 against 0.363 when written
