"""Calibration check: a known extrinsic error injected into a synthetic camera file is found, failed and corrected."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from rslos3d.calib import main as calib_main
from rslos3d.camera import read_camera, write_camera
from rslos3d.contract import LABEL_ROBOT
from rslos3d.imageio import read_rgb
from rslos3d.synth.__main__ import main as synth_main
from rslos3d.transforms import T_from_twist, rotation_angle_deg
from rslos3d.visualize import MODEL_COLOR

#: 2 cm and 2 deg, spread over every axis.
INJECTED = T_from_twist(np.array([np.radians(1.2), -np.radians(1.2), np.radians(1.0), 0.012, -0.011, 0.011]))


@pytest.fixture(scope="module")
def arm_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("calib_data")
    assert synth_main(["--out", str(out), "--frames", "6", "--size", "320x240", "--objects", "mug",
                       "--arm-sweeps", "1", "--background-frames", "1"]) == 0
    return out / "sweeps" / "arm_00"


def _with_camera(sweep, tmp_path, T_error):
    """A copy of the sweep whose camera file has T_link_camera @ T_error."""
    copy = tmp_path / "data" / "sweeps" / "arm_00"
    shutil.copytree(sweep.parent.parent, tmp_path / "data")
    data = json.loads((copy / "sweep.json").read_text())
    camera_path = (copy / data["camera"]).resolve()
    camera = read_camera(camera_path)
    write_camera(camera_path,
                 type(camera)(camera.width, camera.height, camera.K, camera.distortion, camera.depth_unit_m,
                                          camera.mount_link, camera.T_link_camera @ T_error))
    return copy, camera.T_link_camera, camera_path


def test_an_injected_error_fails_and_the_written_correction_recovers_it(arm_sweep, tmp_path):
    sweep, T_link_camera_true, camera_path = _with_camera(arm_sweep, tmp_path, INJECTED)
    before = camera_path.read_bytes()
    corrected_path = tmp_path / "corrected.json"
    assert calib_main(["check", str(sweep), "--out", str(tmp_path / "report"), "--write", str(corrected_path)]) == 1
    assert camera_path.read_bytes() == before  # the original is never overwritten
    report = json.loads((tmp_path / "report" / "calib.json").read_text())["cameras"][0]
    model = report["model_based"]
    assert report["verdict"] == "fail" and model["translation_mm"] > 15 and model["rotation_deg"] > 1.5
    assert model["mean"]["after"]["silhouette_iou"] > model["mean"]["before"]["silhouette_iou"] + 0.2
    _assert_overlays(report, tmp_path / "report")
    left = np.linalg.inv(T_link_camera_true) @ read_camera(corrected_path).T_link_camera
    assert 1000 * np.linalg.norm(left[:3, 3]) < 3.0 and rotation_angle_deg(left) < 0.3
    # The corrected camera passes.
    data = json.loads((sweep / "sweep.json").read_text())
    shutil.copyfile(corrected_path, (sweep / data["camera"]).resolve())
    assert calib_main(["check", str(sweep), "--out", str(tmp_path / "again")]) == 0
    assert "**pass**" in (tmp_path / "again" / "calib.md").read_text()


def _assert_overlays(report, out):
    """Every used frame has a before | after picture: twice the image width, the model outline drawn in red."""
    for key in report["frames_used"]:
        path = Path(report["model_based"]["per_frame"][key]["overlay"])
        assert path.parent.parent == out / "overlays"
        image = read_rgb(path)
        assert image.shape == (240, 640, 3)
        for half in (image[:, :320], image[:, 320:]):
            assert np.all(half == MODEL_COLOR, axis=-1).sum() > 50


def test_the_true_camera_passes_and_the_original_is_never_overwritten(arm_sweep, tmp_path):
    sweep, _, camera_path = _with_camera(arm_sweep, tmp_path, np.eye(4))
    assert calib_main(["check", str(sweep), "--out", str(tmp_path / "r")]) == 0
    assert calib_main(["check", str(sweep), "--out", str(tmp_path / "r"), "--write", str(camera_path)]) == 2


def test_a_frame_without_the_robot_in_view_is_listed_not_counted(arm_sweep, tmp_path):
    sweep, _, _ = _with_camera(arm_sweep, tmp_path, np.eye(4))
    background = sweep.parent / "background_00"
    data = json.loads((sweep / "sweep.json").read_text())
    frame = json.loads((background / "sweep.json").read_text())["frames"][0]  # head turned away from the arm
    for folder in ("rgb", "depth"):
        shutil.copyfile(background / folder / f"{frame['id']}.png", sweep / folder / "away.png")
    data["frames"].append({**frame, "id": "away"})
    (sweep / "sweep.json").write_text(json.dumps(data))
    assert calib_main(["check", str(sweep), "--out", str(tmp_path / "r")]) == 0
    report = json.loads((tmp_path / "r" / "calib.json").read_text())["cameras"][0]
    assert "robot not in view" in report["frames_left_out"]["arm_00/away"]
    assert "arm_00/away" not in report["frames_used"] and len(report["frames_used"]) == 6
    assert "arm_00/away" not in report["model_based"]["per_frame"]


def test_a_urdf_without_visual_meshes_runs_the_model_free_part_and_says_what_was_skipped(arm_sweep, tmp_path):
    sweep, _, _ = _with_camera(arm_sweep, tmp_path, INJECTED)
    data = json.loads((sweep / "sweep.json").read_text())
    urdf = (sweep / data["robot"]["urdf"]).resolve()
    urdf.write_text(re.sub(r"<visual>.*?</visual>", "", urdf.read_text(), flags=re.S))
    assert calib_main(["check", str(sweep), "--out", str(tmp_path / "r"), "--write", str(tmp_path / "c.json")]) == 2
    assert calib_main(["check", str(sweep), "--out", str(tmp_path / "r")]) == 1  # not known to pass
    report = json.loads((tmp_path / "r" / "calib.json").read_text())["cameras"][0]
    assert report["verdict"] == "unknown" and report["model_based"] is None
    assert report["skipped"] == ["model residuals", "silhouette IoU", "correction"]
    assert "no visual meshes" in report["reason"] and "no visual meshes" in (tmp_path / "r" / "calib.md").read_text()
    assert len(report["model_free"]) == 6 and 0 < report["seeded_fraction"] <= 1
    for figures in report["model_free"].values():
        assert figures["links_tested"] > 0 and figures["origin_depth_residual_mm_median"] is not None


def _med7_check(shared_assets, out, error):
    from rslos3d.testing import write_med7_sweep

    sweep = write_med7_sweep(shared_assets, out / "data", T_correction=error)
    status = calib_main(["check", str(sweep), "--out", str(out / "report")])
    return status, json.loads((out / "report" / "calib.json").read_text())["cameras"][0]


def test_real_med7_the_provided_calibration_and_an_injected_2cm_2deg_error_land_on_one_camera(shared_assets, tmp_path):
    error = T_from_twist(np.array([np.radians(2) / np.sqrt(2), np.radians(2) / np.sqrt(2), 0,
                                   0.02 / np.sqrt(3), 0.02 / np.sqrt(3), -0.02 / np.sqrt(3)]))
    _, provided = _med7_check(shared_assets, tmp_path / "provided", None)
    status, shifted = _med7_check(shared_assets, tmp_path / "shifted", error)
    assert status == 1 and shifted["verdict"] == "fail"
    before, after = shifted["model_based"]["mean"]["before"], shifted["model_based"]["mean"]["after"]
    assert before["silhouette_iou"] < 0.7 and after["silhouette_iou"] > 0.9 and after["boundary_px"] < 2.5
    # Measured: the provided calibration gets a 6.5 mm / 0.29 deg correction (the 5 mm / 0.5 deg: rotation
    # met, translation not), the injected error is brought back to 6.8 mm / 0.32 deg of the provided calibration.
    C_provided = np.array(provided["model_based"]["T_nominal_true"])
    assert provided["model_based"]["translation_mm"] < 10 and provided["model_based"]["rotation_deg"] < 0.5
    left = error @ np.array(shifted["model_based"]["T_nominal_true"])
    assert 1000 * np.linalg.norm(left[:3, 3]) < 10 and rotation_angle_deg(left) < 0.5
    # Both land on the same camera: the check's answer does not depend on where it starts.
    apart = np.linalg.inv(C_provided) @ left
    assert 1000 * np.linalg.norm(apart[:3, 3]) < 3 and rotation_angle_deg(apart) < 0.1
    # The acceptance rule of --calibrate auto: the provided camera's 6 mm correction does not help frames it was not
    # fitted to (measured: -0.005 IoU, 1 of 5 better), the injected error's does (+0.06, every frame).
    assert provided["verdict"] == "fail" and not provided["model_based"]["acceptance"]["apply"]
    assert provided["model_based"]["acceptance"]["gain"] < 0.005
    accepted = shifted["model_based"]["acceptance"]
    assert accepted["apply"] and accepted["gain"] > 0.03 and accepted["improved_share"] == 1.0
    assert "not applied" in (tmp_path / "provided" / "report" / "calib.md").read_text()


def test_the_acceptance_rule_needs_frames_it_was_not_fitted_to():
    from rslos3d.calibration import CalibConfig
    from rslos3d.calibration_check import held_out_acceptance

    assert held_out_acceptance([object()] * 3, None, CalibConfig(apply_min_frames=4)) == {
        "apply": False, "frames": 3,
        "why": "3 frames cannot test a correction on frames it was not fitted to (at least 4)"}


def test_collect_calibrate_auto_labels_with_the_corrected_camera_where_the_check_fails(arm_sweep, tmp_path):
    from rslos3d.collect import main as collect_main
    from rslos3d.imageio import read_label

    sweep, T_link_camera_true, camera_path = _with_camera(arm_sweep, tmp_path, INJECTED)
    before = camera_path.read_bytes()

    def robot_iou(out):
        ious = []
        for gt_path in sorted((sweep / "gt").glob("*.png")):
            label = read_label(out / "labels" / "arm_00" / gt_path.name) == LABEL_ROBOT
            gt = read_label(gt_path) == LABEL_ROBOT
            ious.append((label & gt).sum() / (label | gt).sum())
        return float(np.mean(ious))

    assert collect_main([str(sweep), "--out", str(tmp_path / "auto"), "--calibrate", "auto"]) == 0
    assert collect_main([str(sweep), "--out", str(tmp_path / "off")]) == 0
    assert camera_path.read_bytes() == before  # the original is never overwritten
    entry = json.loads((tmp_path / "auto" / "report.json").read_text())["calibration"][str(camera_path)]
    assert entry["verdict"] == "fail" and "labelled with the corrected camera" in entry["why"]
    assert entry["acceptance"]["apply"] and "applied: on frames it was not fitted to" in entry["why"]
    corrected = read_camera(entry["used"])
    assert Path(entry["used"]).parent == tmp_path / "auto" / "calib"
    left = np.linalg.inv(T_link_camera_true) @ corrected.T_link_camera
    assert 1000 * np.linalg.norm(left[:3, 3]) < 3.0 and rotation_angle_deg(left) < 0.3
    assert robot_iou(tmp_path / "auto") > robot_iou(tmp_path / "off") + 0.05
    assert "## Cameras (collect --calibrate auto)" in (tmp_path / "auto" / "report.md").read_text()
    # With the true camera the check passes and the camera as recorded labels.
    true_sweep, _, true_camera = _with_camera(arm_sweep, tmp_path / "true", np.eye(4))
    assert collect_main([str(true_sweep), "--out", str(tmp_path / "true_out"), "--calibrate", "auto"]) == 0
    entry = json.loads((tmp_path / "true_out" / "report.json").read_text())["calibration"][str(true_camera)]
    assert entry["verdict"] == "pass" and entry["used"] == str(true_camera)
