"""BOP export (``rslos3d.export_bop``): a small synth + collect run exported and read back with the BOP toolkit's
own reader (``../shared/oracles/bop_toolkit_lib``): K, depth in mm, 0/255 masks, boxes, poses (the loaded model
projected with the loaded pose onto the loaded masks), units, stable ids, the onboarding layout, bad input."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import warnings

import cv2
import numpy as np
import pytest

from rslos3d.bop import BopConfig, box_xywh, export_bop, models_info, object_ids, pose_quality
from rslos3d.contract import LABEL_OBJECT
from rslos3d.errors import ConfigError, InputError
from rslos3d.export_bop import main as export_bop_main
from rslos3d.imageio import read_label, write_png
from rslos3d.sweep import find_sweeps


@pytest.fixture(scope="module")
def bop_toolkit(shared_assets):
    """The BOP toolkit's reader, imported by path from ../shared/oracles (its README)."""
    sys.path.insert(0, str(shared_assets.parent / "oracles"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its regexes' escape warnings are not ours
        from bop_toolkit_lib import inout
        from bop_toolkit_lib.dataset import bop_scenewise
    return inout, bop_scenewise


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    """(dataset, collect output) of two objects, 8 frames each, labelled with the URDF arm mask (no SRN)."""
    from rslos3d.synth.__main__ import main as synth_main

    root = tmp_path_factory.mktemp("bop_collect")
    dataset, out = root / "data", root / "out"
    assert synth_main(["--out", str(dataset), "--frames", "8", "--size", "320x240", "--objects", "mug", "banana",
                       "--arm-sweeps", "1", "--background-frames", "1"]) == 0
    run = subprocess.run([sys.executable, "-m", "rslos3d.collect", str(dataset), "--out", str(out),
                          "--arm-mask", "model"], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "python -m rslos3d.export_bop" in run.stdout  # collect says how to export
    return dataset, out


def test_the_export_reads_back_with_the_bop_toolkit(collected, bop_toolkit, tmp_path):
    inout, bop_scenewise = bop_toolkit
    dataset, out = collected
    folder = tmp_path / "bop"
    summary = export_bop(out, folder)
    assert set(summary.objects) == {"banana", "mug"} and summary.frames == 16
    sweeps = {s.name: s for s in find_sweeps([dataset])}
    info = inout.load_json(folder / "models" / "models_info.json", keys_to_int=True)
    for sweep_name, scene in summary.scenes.items():
        sweep = sweeps[sweep_name]
        obj_id = summary.objects[sweep.object]
        scene_dir = folder / scene
        infos = bop_scenewise.read_scene_infos(scene_dir, read_image_ids=True, read_n_objects=True)
        assert all(infos[k] for k in ("has_rgb", "has_depth", "has_mask", "has_mask_visib", "has_gt", "has_gt_info"))
        assert len(infos["image_ids"]) == 8
        model = inout.load_ply(folder / "models" / f"obj_{obj_id:06d}.ply")
        assert {"pts", "normals", "colors", "faces"} <= set(model)
        # Millimetres: what 8 small views fuse of a mug or a banana spans centimetres (in metres it would be 0.0x),
        # origin at its box centre.
        assert 10 < info[obj_id]["diameter"] < 300
        assert np.allclose(model["pts"].min(axis=0) + model["pts"].max(axis=0), 0, atol=0.01)
        coverage, off_model, labelled = [], 0, 0
        for image_id in infos["image_ids"]:
            data = bop_scenewise.load_image_data(scene_dir, image_id, load_mask=True, load_gt=True,
                                                 load_gt_info=True)
            frame = next(f for f in sweep.frames if int(f.id) == image_id)
            np.testing.assert_allclose(data["camera"]["cam_K"], sweep.camera.K)
            depth_mm = sweep.load_depth_m(frame) * 1000.0
            valid = np.isfinite(depth_mm)
            np.testing.assert_allclose(data["im_depth"][valid], depth_mm[valid], atol=0.01)
            assert np.all(data["im_depth"][~valid] == 0)
            assert data["im_rgb"].shape == (240, 320, 3)
            assert set(np.unique(data["mask_visib"])) <= {0, 255} and set(np.unique(data["mask"])) <= {0, 255}
            label = read_label(out / "labels" / sweep.name / f"{frame.id}.png") == LABEL_OBJECT
            visib = data["mask_visib"][0] > 0
            np.testing.assert_array_equal(visib, label)
            gt, gt_info = data["gt"][0], data["gt_info"][0]
            assert gt["obj_id"] == obj_id and 200 < np.linalg.norm(gt["cam_t_m2c"]) < 3000  # mm, not m
            assert gt_info["bbox_visib"] == box_xywh(visib) and gt_info["px_count_visib"] == int(visib.sum())
            # The loaded model projected with the loaded pose and K lands on the loaded amodal mask.
            points = model["pts"] @ gt["cam_R_m2c"].T + gt["cam_t_m2c"].ravel()
            uv = points[:, :2] / points[:, 2:] * np.diag(data["camera"]["cam_K"])[:2] + data["camera"]["cam_K"][:2, 2]
            raster = np.zeros((240, 320), np.uint8)
            inside = (uv[:, 0] >= 0) & (uv[:, 0] < 320) & (uv[:, 1] >= 0) & (uv[:, 1] < 240)
            raster[uv[inside, 1].astype(int), uv[inside, 0].astype(int)] = 1
            near_raster = cv2.dilate(raster, np.ones((3, 3), np.uint8)).astype(bool)
            amodal = data["mask"][0] > 0
            if amodal.sum() > 50:  # within a pixel (vertices vs pixel centres) each covers the other
                near_amodal = cv2.dilate(amodal.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
                coverage.append(((amodal & near_raster).sum() / amodal.sum(),
                                 (raster.astype(bool) & near_amodal).sum() / raster.sum()))
            off_model += int((visib & ~near_raster).sum())
            labelled += int(visib.sum())
        assert np.mean(coverage, axis=0).min() > 0.95, coverage
        assert off_model <= 0.1 * labelled  # the labels lie on the posed model
    export = json.loads((folder / "export.json").read_text())
    assert export["format"] == "rslos3d.bop/1" and export["frames"] == 16
    # The pose check's figures are export.json's frames' (what a 320x240, 8-view fixture's labels and fragmentary
    # models give is no benchmark: docs/benchmarks/bench_bop.md's export of the demo is).
    ious = [f["pose"]["iou"] for q in export["per_frame"].values() for f in q.values() if f["pose"]["iou"] is not None]
    assert summary.mean_pose_iou == pytest.approx(np.mean(ious)) and 0 < summary.mean_pose_iou <= 1
    assert summary.flagged == sum(f["pose"]["flagged"] for q in export["per_frame"].values() for f in q.values())
    assert summary.median_residual_mm is not None and summary.median_residual_mm < 10
    assert (folder / "poses.png").stat().st_size > 10_000 and (folder / "camera.json").is_file()


def test_a_filtered_export_leaves_out_the_frames_predicted_low_and_reads_back(collected, bop_toolkit, tmp_path):
    """``--min-predicted-iou X``: frames whose predicted IoU (report.json) is below X are not written, counted per
    sweep in export.json; what is written still reads with the BOP toolkit."""
    _, bop_scenewise = bop_toolkit
    _, out = collected
    report = json.loads((out / "report.json").read_text())
    predicted = {(name, o["id"]): o["predicted_iou"] for name, s in report["sweeps"].items() if s["kind"] == "object"
                 for o in s["outcomes"] if o["status"] == "labelled"}
    threshold = float(np.median(list(predicted.values())))
    summary = export_bop(out, tmp_path / "bop", BopConfig(min_predicted_iou=threshold))
    kept = {key for key, p in predicted.items() if p >= threshold}
    assert 0 < summary.frames == len(kept) < len(predicted)
    export = json.loads((tmp_path / "bop" / "export.json").read_text())
    assert sum(export["below_min_predicted_iou"].values()) == len(predicted) - len(kept)
    assert export["min_predicted_iou"] == threshold
    for sweep_name, scene in summary.scenes.items():
        infos = bop_scenewise.read_scene_infos(tmp_path / "bop" / scene, read_image_ids=True)
        assert sorted(infos["image_ids"]) == sorted(int(i) for s, i in kept if s == sweep_name)


def test_a_frame_without_the_object_is_kept_with_boxes_of_minus_one_and_ids_stay(collected, bop_toolkit, tmp_path):
    inout, _ = bop_toolkit
    dataset, out = collected
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    sweep = next(s for s in find_sweeps([dataset]) if s.object == "mug")
    frame = sweep.frames[2]
    path = copy / "labels" / sweep.name / f"{frame.id}.png"
    labels = read_label(path)
    labels[labels == LABEL_OBJECT] = 0
    write_png(path, labels)
    folder = tmp_path / "bop"
    first = export_bop(copy, folder, BopConfig(objects=("mug",)))
    assert first.objects == {"mug": 1}
    again = export_bop(copy, folder)  # the banana comes later: the mug keeps its id
    assert again.objects == {"mug": 1, "banana": 2}
    scene_dir = folder / again.scenes[sweep.name]
    gt_info = inout.load_scene_gt(scene_dir / "scene_gt_info.json")[int(frame.id)][0]
    assert gt_info["bbox_visib"] == [-1, -1, -1, -1] and gt_info["px_count_visib"] == 0
    assert gt_info["visib_fract"] == 0 and gt_info["px_count_all"] > 0  # the model is still there, hidden
    assert len(inout.load_scene_gt(scene_dir / "scene_gt.json")) == 8


def test_the_onboarding_layout_gives_the_first_pose_and_keeps_all(collected, bop_toolkit, tmp_path):
    inout, bop_scenewise = bop_toolkit
    _, out = collected
    summary = export_bop(out, tmp_path / "bop", BopConfig(split="onboarding_dynamic"))
    for scene in summary.scenes.values():
        assert scene.startswith("onboarding_dynamic/obj_")
        scene_dir = tmp_path / "bop" / scene
        assert bop_scenewise.read_scene_infos(scene_dir)["has_mask_visib"]
        assert len(inout.load_scene_gt(scene_dir / "scene_gt.json")) == 1
        assert len(inout.load_scene_gt(scene_dir / "scene_gt_all.json")) == 8
        assert len(inout.load_scene_camera(scene_dir / "scene_camera.json")) == 8


def test_bad_input_gets_a_clear_error(collected, tmp_path, capsys):
    _, out = collected
    no_clouds = tmp_path / "no_clouds"
    shutil.copytree(out, no_clouds, ignore=shutil.ignore_patterns("clouds"))
    with pytest.raises(InputError, match="fusion.json"):
        export_bop(no_clouds)
    no_amodal = tmp_path / "no_amodal"
    shutil.copytree(out, no_amodal, ignore=shutil.ignore_patterns("amodal"))
    assert export_bop_main([str(no_amodal)]) == 2
    assert "amodal" in capsys.readouterr().err


def test_a_bad_config_fails_naming_the_field_and_what_was_expected():
    with pytest.raises(ConfigError, match=r"^BopConfig: field 'split': expected one of \('train', 'test', "
                                          r"'onboarding_dynamic'\), got 'val'$"):
        BopConfig(split="val")
    with pytest.raises(ConfigError, match=r"^BopConfig: field 'residual_band_m': expected a finite number > 0, "
                                          r"got 0.0$"):
        BopConfig(residual_band_m=0.0)  # each field its own message (they were checked, and named, together)


def test_pose_quality_models_info_and_ids_on_known_arrays():
    model_depth = np.full((20, 20), np.nan, np.float32)
    model_depth[5:15, 5:15] = 1.0
    label = np.zeros((20, 20), bool)
    label[5:15, 5:13] = True  # two columns hidden by a finger
    depth = np.full((20, 20), 1.002, np.float32)
    depth[5:15, 13:15] = 0.9  # the finger's readings, 10 cm in front
    quality = pose_quality(model_depth, label, depth)
    assert quality.iou == pytest.approx(1.0) and quality.depth_residual_mm == pytest.approx(2.0, abs=0.01)
    assert pose_quality(model_depth, np.zeros_like(label), depth).flagged
    assert box_xywh(label) == [5, 5, 8, 10] and box_xywh(np.zeros_like(label)) == [-1, -1, -1, -1]
    from rslos3d.bop import BopModel

    cube = np.array([[x, y, z] for x in (-5, 5) for y in (-10, 10) for z in (-20, 20)], float)
    info = models_info(BopModel(cube, cube, np.zeros((8, 3), np.uint8), np.zeros((0, 3), np.int64), np.eye(4)))
    assert info["diameter"] == pytest.approx(np.sqrt(10 ** 2 + 20 ** 2 + 40 ** 2))
    assert (info["min_x"], info["size_y"], info["size_z"]) == (-5, 20, 40)
    assert object_ids(["b", "a", "c"], {"c": 1}) == {"c": 1, "a": 2, "b": 3}
