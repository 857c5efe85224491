"""The robot model check: a stereo halo bounded, unmodelled attached parts kept, missing depth filled, residuals."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rslos3d.contract import LABEL_ROBOT
from rslos3d.robot_check import ModelCheckConfig, ModelResiduals, check_robot_mask, drift_flags, model_residuals

H, W = 240, 320


def _scene():
    """A rendered arm (a bar at 1 m), its true foreground, and a measured depth with the bar's depth."""
    model = np.full((H, W), np.nan, np.float32)
    model[100:140, 60:260] = 1.0
    depth = np.full((H, W), 2.5, np.float32)
    depth[100:140, 60:260] = 1.0
    return model, depth


def test_a_halo_outside_the_silhouette_is_cut_and_the_true_outline_kept():
    model, depth = _scene()
    truth = np.isfinite(model)
    foreground = cv2.dilate(truth.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (13, 13))) > 0
    depth[foreground] = 1.0  # a 6 px halo all round (stereo fattening: the near depth spread onto the wall)
    foreground[150:200, 150:160] = True  # and a cable hanging from the bar: unmodelled, touching it
    depth[150:200, 150:160] = 1.0
    checked = check_robot_mask(foreground, model, depth, ModelCheckConfig(tolerance_px=1.0))
    assert checked[truth].all() and checked[150:200, 150:160].all()
    halo = foreground & ~truth
    halo[140:200, 140:170] = False  # the halo next to the cable may stay (its edge to the arm)
    assert (checked & halo).sum() < 0.05 * halo.sum()


def test_an_unmodelled_tool_touching_the_arm_stays_with_its_edge():
    model, depth = _scene()
    foreground = np.isfinite(model).copy()
    foreground[140:200, 240:256] = True  # a tool hanging 60 px below the bar's end: not in the URDF
    depth[140:200, 240:256] = 1.0
    foreground[140:144, 100:180] = True  # and a 4 px halo elsewhere on the lower edge
    checked = check_robot_mask(foreground, model, depth)
    assert checked[140:200, 240:256].all()
    assert not checked[142:144, 100:180].any()


def test_the_silhouette_is_filled_where_depth_is_missing_or_on_the_model_but_not_behind_an_occluder():
    model, depth = _scene()
    foreground = np.isfinite(model).copy()
    foreground[100:140, 60:100] = False
    depth[100:140, 60:80] = np.nan  # a black ring: no reading
    depth[100:140, 90:100] = 0.6  # something in front of the arm (a held object)
    checked = check_robot_mask(foreground, model, depth)
    assert checked[100:140, 60:90].all()  # no reading, or a reading on the model
    assert not checked[100:140, 90:100].any()  # nearer: not the robot


def test_held_region_is_never_cut():
    model, depth = _scene()
    foreground = np.isfinite(model).copy()
    foreground[140:146, 100:140] = True
    keep = np.zeros((H, W), bool)
    keep[140:146, 100:140] = True
    assert check_robot_mask(foreground, model, depth, keep=keep)[140:146, 100:140].all()
    assert not check_robot_mask(foreground, model, depth)[142:146, 100:140].any()


def test_residuals_and_drift_flags():
    model, depth = _scene()
    truth = np.isfinite(model)
    good = model_residuals(truth, model, depth + 0.004)
    assert good.silhouette_iou == pytest.approx(1.0) and good.depth_residual_m == pytest.approx(0.004, abs=1e-4)
    shifted = np.roll(truth, 12, axis=0)  # a bumped camera: the measured arm 12 px off the model
    bumped = model_residuals(shifted, model, depth)
    assert bumped.silhouette_iou < 0.7
    residuals = {f"{i:06d}": good for i in range(6)} | {"000006": bumped}
    residuals["000007"] = ModelResiduals(0.99, 0.03, 8000)  # depth 3 cm off: a wrong joint reading
    flags = drift_flags(residuals)
    assert set(flags) == {"000006", "000007"}
    assert "silhouette IoU" in flags["000006"] and "depth residual" in flags["000007"]


def test_config_validation():
    with pytest.raises(ValueError, match=r"field 'tolerance_px': expected a finite number >= 0, got -1$"):
        ModelCheckConfig(tolerance_px=-1)
    with pytest.raises(ValueError, match=r"field 'attached_reach_px': expected a finite number >= tolerance_px \(5\), "
                                         r"got 2$"):
        ModelCheckConfig(tolerance_px=5, attached_reach_px=2)


def test_real_med7_robot_labels_improve_with_the_model_check(shared_assets, tmp_path):
    """Real ZED 2i stereo depth, whose halo and holes the check is for; SAM2 masks as ground truth."""
    from dataclasses import replace

    from rslos3d.pipeline import CollectConfig
    from rslos3d.pipeline.frame import SweepContext, label_frame
    from rslos3d.pipeline.workers import robot_and_volumes, worker_mesh
    from rslos3d.sweep import read_sweep
    from rslos3d.testing import write_med7_sweep
    from rslos3d.timing import StageTimer

    sweep = read_sweep(write_med7_sweep(shared_assets, tmp_path))
    robot, volumes = robot_and_volumes(sweep.robot.urdf, CollectConfig().foreground)
    scores = {}
    for name, config, mesh in (("checked", CollectConfig(), worker_mesh(robot)),
                               ("unchecked", replace(CollectConfig(), model_check=ModelCheckConfig(enabled=False)),
                                None)):
        context = SweepContext(sweep, robot, volumes, None, mesh)
        ious = []
        for frame in sweep.frames:
            outcome, labels, *_ = label_frame(context, frame, config, StageTimer())
            robot_px, gt = labels == LABEL_ROBOT, sweep.load_gt(frame) == LABEL_ROBOT
            ious.append((robot_px & gt).sum() / (robot_px | gt).sum())
            assert (outcome.model is not None) == (name == "checked")
        scores[name] = np.array(ious)
    assert scores["checked"].mean() > scores["unchecked"].mean() + 0.01, scores
    assert scores["checked"].min() >= 0.88 and (scores["checked"] >= scores["unchecked"] - 0.005).all(), scores


def test_in_the_held_region_the_cameras_halo_at_the_robots_depth_is_not_kept():
    model, depth = _scene()
    keep = np.zeros((H, W), bool)
    keep[120:200, 100:200] = True  # where a held object can be, over the bar's lower edge
    foreground = np.isfinite(model).copy()
    foreground[140:145, 100:200] = True  # a 5 px halo at the bar's depth
    depth[140:145, 100:200] = 1.0
    foreground[160:190, 130:160] = True  # and a held object below it, nearer than the bar
    depth[160:190, 130:160] = 0.8
    kept = check_robot_mask(foreground, model, depth, keep=keep)
    assert kept[140:145, 100:200].all()  # no halo known: the held region keeps everything
    checked = check_robot_mask(foreground, model, depth, keep=keep, halo_px=5.0)
    assert not checked[140:145, 100:200].any() and checked[160:190, 130:160].all()


def test_the_halo_is_measured_on_every_side_and_an_offset_is_not_a_halo():
    from rslos3d.robot_check import halo_width_px

    model, depth = _scene()
    region = np.isfinite(model)
    fattened = depth.copy()
    grown = cv2.dilate(region.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9))) > 0
    fattened[grown] = 1.0  # a 4 px halo all round
    assert halo_width_px(fattened, model, region, 0.0, 16, 0.02) == pytest.approx(4.0, abs=1.0)
    shifted = np.full((H, W), 2.5, np.float32)
    shifted[106:146, 60:260] = 1.0  # the robot 6 px below its render (a calibration offset): no halo
    assert halo_width_px(shifted, model, region, 0.0, 16, 0.02) < 1.0
    assert halo_width_px(depth, model, region, 0.0, 16, 0.02) == 0.0
