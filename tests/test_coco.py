"""COCO export, its masks and splits, partial outputs, the synth in-context scenes and Mask R-CNN on them.

Every test runs with warnings turned into errors (the issue: the export "loads in pycocotools and
in torchvision's Mask R-CNN with no warnings"); only pytorch_kinematics' own DeprecationWarnings
(raised while collect builds the robot, as pyproject.toml ignores them) are let through.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import torchvision
from pycocotools import mask as mask_utils

from rslos3d.coco import CocoConfig, export_coco, gt_coco, mask_instance, split_val
from rslos3d.coco_eval import annotations_as_results, coco_eval, load_coco
from rslos3d.coco_masks import annotation_mask, mask_polygons, polygons_to_rle, rle_decode, rle_encode
from rslos3d.contract import LABEL_BACKGROUND, LABEL_IGNORE, LABEL_OBJECT, LABEL_ROBOT
from rslos3d.copy_paste import CopyPasteConfig
from rslos3d.errors import ConfigError, InputError
from rslos3d.export_coco import main as export_main
from rslos3d.imageio import read_label, read_rgb, write_png
from rslos3d.maskrcnn import PRESETS, CocoMaskDataset, CopyPasteDataset, FinetuneConfig, build_maskrcnn, collate

pytestmark = [pytest.mark.filterwarnings("error"),
              pytest.mark.filterwarnings("ignore::DeprecationWarning:pytorch_kinematics.*")]

REPO = Path(__file__).resolve().parents[1]
W, H = 128, 96
#: Mask R-CNN small enough for a CPU test: tiny images, few sampled anchors and proposals.
FAST = FinetuneConfig(min_size_px=96, max_size_px=128, rpn_batch_size_per_image=64, box_batch_size_per_image=64,
                      rpn_proposals_train=100, rpn_proposals_test=100, device="cpu")


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def _shapes() -> dict[str, np.ndarray]:
    yy, xx = np.mgrid[:H, :W]
    triangle = np.zeros((H, W), np.uint8)
    cv2.fillPoly(triangle, [np.array([[10, 90], [60, 5], [120, 80]])], 1)
    blobs = cv2.GaussianBlur(np.random.default_rng(3).random((H, W)), (0, 0), 5) > 0.52
    line = np.zeros((H, W), bool)
    line[40, 10:100] = True
    return {"square": (xx >= 20) & (xx < 60) & (yy >= 10) & (yy < 50),
            "disk": (xx - 60.3) ** 2 + (yy - 45.7) ** 2 < 25 ** 2,
            "small disk": (xx - 30.5) ** 2 + (yy - 30.2) ** 2 < 5 ** 2,
            "ellipse": ((xx - 64) / 50) ** 2 + ((yy - 48) / 15) ** 2 < 1,
            "triangle": triangle.astype(bool), "blobs": blobs, "1-px line": line}


@pytest.mark.parametrize("name", list(_shapes()))
def test_polygon_and_rle_round_trips_match_the_mask(name):
    mask = _shapes()[name]
    polygons, _ = mask_polygons(mask)
    assert polygons and all(len(p) >= 6 for p in polygons)
    # Through pycocotools' own rasteriser (frPyObjects): exact, since vertices sit a quarter pixel inside.
    back = rle_decode(polygons_to_rle(polygons, H, W))
    assert _iou(back, mask) >= 0.99 and np.array_equal(back, mask)
    rle = rle_encode(mask)
    assert isinstance(rle["counts"], str) and np.array_equal(rle_decode(rle), mask)
    with warnings.catch_warnings():  # pycocotools' decoder, only to compare against (it warns, see below)
        warnings.simplefilter("ignore", DeprecationWarning)
        theirs = mask_utils.decode({"size": rle["size"], "counts": rle["counts"].encode()})
    assert np.array_equal(theirs.astype(bool), mask)
    assert mask_utils.area(rle) == mask.sum()


def test_pycocotools_decoder_warns_and_ours_is_used_instead():
    """The known NumPy 2 DeprecationWarning: in pycocotools' ``_mask.decode`` (so ``COCO.annToMask``) on every call."""
    mask = _shapes()["disk"]
    rle = rle_encode(mask)
    with pytest.warns(DeprecationWarning, match="copy keyword"):
        mask_utils.decode(rle)
    annotation = {"segmentation": mask_polygons(mask)[0]}
    assert np.array_equal(annotation_mask(annotation, H, W), mask)  # under 'error': no warning
    assert np.array_equal(annotation_mask({"segmentation": rle}, H, W), mask)
    uncompressed = {"size": [H, W], "counts": [int(v) for v in np.diff(np.flatnonzero(np.diff(np.r_[
        -1, mask.T.reshape(-1).astype(int), -1])))]}
    if mask.T.reshape(-1)[0]:
        uncompressed["counts"] = [0] + uncompressed["counts"]
    assert np.array_equal(annotation_mask({"segmentation": uncompressed}, H, W), mask)
    with pytest.raises(ValueError, match="add up"):
        rle_decode({"size": [H, W], "counts": [5, 5]})


def test_holes_become_rle_or_are_filled_and_tiny_or_empty_instances_are_dropped():
    yy, xx = np.mgrid[:H, :W]
    ring = ((xx - 64) ** 2 + (yy - 48) ** 2 < 30 ** 2) & ((xx - 64) ** 2 + (yy - 48) ** 2 >= 12 ** 2)
    assert mask_polygons(ring)[1]
    instance = mask_instance(ring, CocoConfig())
    assert instance.rle_for_holes and isinstance(instance.segmentation, dict)
    assert np.array_equal(rle_decode(instance.segmentation), ring) and instance.area_px == ring.sum()
    filled = mask_instance(ring, CocoConfig(holes="fill"))
    assert isinstance(filled.segmentation, list) and not filled.rle_for_holes
    assert filled.area_px == ((xx - 64) ** 2 + (yy - 48) ** 2 < 30 ** 2).sum()  # the hole is filled: documented
    rows, cols = np.nonzero(ring)  # |x - 64| <= 29: columns 35..93
    assert instance.bbox == (35.0, 19.0, 59.0, 59.0) == (cols.min(), rows.min(), np.ptp(cols) + 1, np.ptp(rows) + 1)
    pinhole = ((xx - 64) ** 2 + (yy - 48) ** 2 < 30 ** 2) & ~((xx == 50) & (yy == 40))  # one 1-px hole
    small = mask_instance(pinhole, CocoConfig(fill_holes_below_px=100))  # 100 px at 640x480: 4 px here
    assert isinstance(small.segmentation, list) and small.filled_hole_px == 1 and small.area_px == pinhole.sum() + 1
    still = mask_instance(ring, CocoConfig(fill_holes_below_px=100))  # a 441-px hole stays a hole: RLE
    assert still.rle_for_holes and still.filled_hole_px == 0
    assert mask_instance(np.zeros((H, W), bool), CocoConfig()).dropped == "empty mask"
    speck = np.zeros((H, W), bool)
    speck[5, 5:7] = True  # 2 px; min_area_px 100 at 640x480 is 4 px at 128x96
    assert mask_instance(speck, CocoConfig()).dropped.startswith("below min_area_px (2 < 4 px)")
    assert mask_instance(speck, CocoConfig(min_area_px=0)).dropped is None


def test_split_by_frame_and_by_sweep_is_seeded():
    keys = [(f"object_{s}", f"{i:06d}") for s in "abcde" for i in range(10)]
    val = split_val(keys, CocoConfig(val_fraction=0.2, seed=1))
    assert len(val) == 10 and val == split_val(list(reversed(keys)), CocoConfig(val_fraction=0.2, seed=1))
    assert val != split_val(keys, CocoConfig(val_fraction=0.2, seed=2))
    by_sweep = split_val(keys, CocoConfig(val_fraction=0.4, split_by="sweep"))
    sweeps = {k[0] for k in by_sweep}
    assert len(sweeps) == 2 and by_sweep == {k for k in keys if k[0] in sweeps}  # whole sweeps
    assert split_val(keys, CocoConfig(val_fraction=0.0)) == set()
    assert split_val(keys[:10], CocoConfig(split_by="sweep")) == set()  # one sweep: all train


# --- a hand-made output folder: known shapes as labels and gt ----------------------------------

def _camera() -> dict:
    return {"format": "rslos3d.camera/1", "width": W, "height": H, "K": [[100.0, 0, 63.5], [0, 100.0, 47.5], [0, 0, 1]],
            "distortion": [0, 0, 0, 0, 0], "depth_unit_m": 0.001,
            "mount": {"link": "base", "T_link_camera": np.eye(4).tolist()}}


def _frame_labels(kind: str, index: int) -> np.ndarray:
    yy, xx = np.mgrid[:H, :W]
    labels = np.zeros((H, W), np.uint8)
    labels[60:, 50:80] = LABEL_ROBOT  # the arm, from below
    if kind == "cup":
        labels[(xx - 40 - 8 * index) ** 2 + (yy - 35) ** 2 < 15 ** 2] = LABEL_OBJECT
    elif kind == "box":
        labels[20 + index:50 + index, 70:100] = LABEL_OBJECT
        if index == 2:  # a hole (seen through a handle): RLE in polygon mode
            labels[30:38, 80:88] = LABEL_BACKGROUND
    return labels


def _write_sweep(root: Path, kind: str, obj: str | None, frames: int) -> Path:
    ids = [f"{i:06d}" for i in range(frames)]
    for i, frame_id in enumerate(ids):
        labels = _frame_labels(obj or kind, i)
        rgb = np.full((H, W, 3), 90, np.uint8)
        rgb[labels == LABEL_ROBOT] = (200, 200, 200)
        rgb[labels == LABEL_OBJECT] = (200, 40, 40) if obj == "cup" else (40, 40, 200)
        write_png(root / "rgb" / f"{frame_id}.png", rgb)
        gt = labels.copy()
        gt[0, :] = LABEL_IGNORE  # an ignore band: never part of an instance
        write_png(root / "gt" / f"{frame_id}.png", gt)
    data = {"format": "rslos3d.sweep/1", "kind": kind, "object": obj,
            "robot": {"urdf": "robot.urdf", "gripper_link": "tip"},
            "camera": _camera(), "frames": [{"id": f, "stamp_s": 0.0, "joints": {}} for f in ids]}
    (root / "sweep.json").write_text(json.dumps(data))
    return root


def _handmade(tmp_path: Path) -> tuple[Path, Path]:
    """(dataset, out): sweeps object_cup (4 frames), object_box (4), arm_00 (2), background_00 (1) with labels = gt."""
    dataset, out = tmp_path / "dataset", tmp_path / "out"
    specs = {"object_cup": ("object", "cup", 4), "object_box": ("object", "box", 4), "arm_00": ("arm", None, 2),
             "background_00": ("background", None, 1)}
    report = {"format": "rslos3d.report/1", "sweeps": {}}
    for name, (kind, obj, frames) in specs.items():
        root = _write_sweep(dataset / "sweeps" / name, kind, obj, frames)
        outcomes = []
        for i in range(frames):
            frame_id = f"{i:06d}"
            if name == "object_cup" and i == 3:
                outcomes.append({"sweep": name, "id": frame_id, "status": "skipped", "reason": "nothing seeded"})
                continue
            labels = _frame_labels(obj or kind, i) if kind != "background" else np.zeros((H, W), np.uint8)
            if kind == "arm":
                labels[labels == LABEL_OBJECT] = LABEL_BACKGROUND
            write_png(out / "labels" / name / f"{frame_id}.png", labels)
            outcomes.append({"sweep": name, "id": frame_id, "status": "labelled", "reason": None})
        report["sweeps"][name] = {"root": str(root), "kind": kind, "object": obj, "frames": frames,
                                  "outcomes": outcomes}
    (out / "report.json").write_text(json.dumps(report))
    return dataset, out


def test_export_loads_in_pycocotools_and_the_gt_scores_ap_1_against_itself(tmp_path):
    dataset, out = _handmade(tmp_path)
    summary = export_coco(out, CocoConfig(val_fraction=0.25))
    assert summary.categories == ("box", "cup")
    assert summary.train_images + summary.val_images == 7 and summary.annotations == 7
    assert dict(summary.not_exported) == {"skipped by collect": 1} and summary.rle_for_holes == 1
    for path in (summary.train_json, summary.val_json):
        coco = load_coco(path)  # pycocotools.COCO(path), warnings are errors here
        for info in coco.imgs.values():
            assert (path.parent / info["file_name"]).is_file() and info["file_name"].startswith("images/")
    train = json.loads(summary.train_json.read_text())
    assert {c["name"]: c["id"] for c in train["categories"]} == {"box": 1, "cup": 2}
    report = json.loads(summary.export_json.read_text())
    assert report["not_exported"] == [{"sweep": "object_cup", "id": "000003", "reason": "skipped by collect",
                                       "detail": "nothing seeded"}]
    assert report["rle_for_holes"] == [{"sweep": "object_box", "id": "000002", "category": "box"}]
    assert report["sweeps"]["arm_00"]["exported"] is False  # no robot category unless asked

    truth = gt_coco(out)  # the same frames (all 8: gt ignores collect's skips), ids and split, from gt/
    assert truth.folder == out / "coco_gt" and truth.train_images + truth.val_images == 8
    for split in ("train", "val"):
        gt_doc = json.loads((truth.folder / f"{split}.json").read_text())
        for iou_type in ("segm", "bbox"):
            assert coco_eval(gt_doc, annotations_as_results(gt_doc), iou_type)["AP"] == pytest.approx(1.0)
    # Labels identical to gt (the 255 band aside): the export scores AP 1 against the ground truth too.
    gt_doc = json.loads(truth.train_json.read_text())
    shared = [i["id"] for i in train["images"]]
    assert coco_eval(gt_doc, annotations_as_results(train), "segm", image_ids=shared)["AP"] == pytest.approx(1.0)
    with_robot = export_coco(out, CocoConfig(include_robot=True, folder="coco_robot"))
    assert with_robot.categories == ("box", "cup", "robot") and with_robot.annotations == 7 + 7 + 2


def test_annotations_score_their_predicted_iou_and_the_filter_counts_what_it_leaves_out(tmp_path, capsys):
    """COCO's ``score`` is the predicted IoU of that frame's object (report.json); ``--min-predicted-iou X`` leaves
    out the object frames below X (and frames without a prediction), counted in export.json; the robot's instances
    carry no score and are never filtered."""
    dataset, out = _handmade(tmp_path)
    report = json.loads((out / "report.json").read_text())
    predicted = {}
    for name, sweep in report["sweeps"].items():
        for i, outcome in enumerate(sweep["outcomes"]):
            if sweep["kind"] == "object" and outcome["status"] == "labelled":
                outcome["predicted_iou"] = predicted[(name, outcome["id"])] = round(0.3 + 0.2 * i, 2)
    del report["sweeps"]["object_box"]["outcomes"][1]["predicted_iou"]  # an older collect's frame
    del predicted[("object_box", "000001")]
    (out / "report.json").write_text(json.dumps(report))
    summary = export_coco(out, CocoConfig(val_fraction=0.0, include_robot=True))
    train = json.loads(summary.train_json.read_text())
    image_of = {i["id"]: (i["sweep"], i["frame_id"]) for i in train["images"]}
    category = {c["id"]: c["name"] for c in train["categories"]}
    for annotation in train["annotations"]:
        key = image_of[annotation["image_id"]]
        if category[annotation["category_id"]] == "robot" or key == ("object_box", "000001"):
            assert "score" not in annotation
        else:
            assert annotation["score"] == predicted[key]
    assert load_coco(summary.train_json)  # pycocotools reads it with the extra field
    assert export_main([str(out), "--min-predicted-iou", "0.6", "--folder", "coco_06",
                             "--include-robot"]) == 0
    export = json.loads((out / "coco_06" / "export.json").read_text())
    below = [d for d in export["not_exported"] if d["reason"] == "below min_predicted_iou"]
    assert {(d["sweep"], d["id"]) for d in below} == {k for k, p in predicted.items() if p < 0.6}
    assert [(d["sweep"], d["id"]) for d in export["not_exported"] if d["reason"] == "no predicted IoU"] == \
        [("object_box", "000001")]
    kept = [image for split in ("train", "val")
            for image in json.loads((out / "coco_06" / f"{split}.json").read_text())["images"]]
    kept_objects = {(i["sweep"], i["frame_id"]) for i in kept if i["sweep"].startswith("object")}
    assert kept_objects == {k for k, p in predicted.items() if p >= 0.6}
    assert {i["sweep"] for i in kept} >= {"arm_00"}  # the robot's frames are not filtered
    assert "below min_predicted_iou" in capsys.readouterr().out


def test_partial_output_exports_the_rest_and_lists_it(tmp_path, capsys):
    dataset, out = _handmade(tmp_path)
    (out / "labels" / "object_box" / "000000.png").unlink()
    (out / "labels" / "object_box" / "000001.png").write_bytes(b"not a png")
    write_png(out / "labels" / "object_cup" / "000001.png", np.zeros((10, 10), np.uint8))
    report = json.loads((out / "report.json").read_text())
    del report["sweeps"]["object_cup"]["root"]  # an older collect
    (out / "report.json").write_text(json.dumps(report))
    summary = export_coco(out)
    assert summary.annotations == 2  # object_box 000002, 000003
    assert dict(summary.not_exported) == {"missing label file": 1, "unreadable label": 1, "sweep folder unknown": 4}
    listed = {(d["sweep"], d["id"]): d for d in json.loads(summary.export_json.read_text())["not_exported"]}
    assert "collect labelled it" in listed[("object_box", "000000")]["detail"]
    assert "expected a readable PNG" in listed[("object_box", "000001")]["detail"]
    assert "pass --sweeps" in listed[("object_cup", "000000")]["detail"]
    # --sweeps finds the root-less sweep by name; its wrong-size label and collect's skip are listed.
    summary = export_coco(out, CocoConfig(), [dataset])
    assert dict(summary.not_exported) == {"missing label file": 1, "unreadable label": 1, "wrong-size label": 1,
                                          "skipped by collect": 1}
    assert summary.annotations == 4
    # A sweep folder that moved: its frames are listed, the rest exported.
    (tmp_path / "elsewhere").mkdir()
    shutil.move(str(dataset / "sweeps" / "object_box"), str(tmp_path / "elsewhere" / "object_box"))
    summary = export_coco(out, CocoConfig(), [dataset / "sweeps" / "object_cup"])
    assert summary.not_exported["sweep folder missing"] == 4 and summary.annotations == 2
    # No report.json: with --sweeps the frames with label files are exported; without, a clear error.
    (out / "report.json").unlink()
    assert export_main([str(out), "--sweeps", str(dataset), str(tmp_path / "elsewhere" / "object_box")]) == 0
    assert json.loads((out / "coco" / "export.json").read_text())["counts"]["annotations"] == 4
    assert export_main([str(out)]) == 2
    err = capsys.readouterr().err
    assert "report.json: expected a collect report" in err and err.count("\n") == 1
    with pytest.raises(InputError, match="report.json"):
        export_coco(out)


def test_cli_rle_sweep_split_and_relative_links(tmp_path, capsys):
    dataset, out = _handmade(tmp_path / "a")
    with pytest.raises(SystemExit) as exit_info:
        export_main(["--help"])
    assert exit_info.value.code == 0 and "--split-by" in capsys.readouterr().out
    assert export_main([str(out), "--rle", "--split-by", "sweep", "--val-fraction", "0.5", "--images", "link",
                        "--score-gt"]) == 0
    assert "against gt/ (COCO AP, labels as detections of score 1): box AP 1.000" in capsys.readouterr().out
    assert json.loads((out / "coco" / "export.json").read_text())["against_gt"]["segm"]["AP"] == pytest.approx(1.0)
    train = json.loads((out / "coco" / "train.json").read_text())
    val = json.loads((out / "coco" / "val.json").read_text())
    assert {i["sweep"] for i in train["images"]}.isdisjoint({i["sweep"] for i in val["images"]})
    assert all(isinstance(a["segmentation"], dict) for a in train["annotations"] + val["annotations"])
    link = out / "coco" / train["images"][0]["file_name"]
    assert link.is_symlink() and not os.path.isabs(os.readlink(link))
    moved = tmp_path / "b"
    shutil.move(str(tmp_path / "a"), str(moved))  # OUT and the dataset moved together: the links still resolve
    assert (moved / "out" / "coco" / train["images"][0]["file_name"]).resolve().is_file()
    assert export_main([str(moved / "out"), "--images", "copy", "--val-fraction", "0",
                        "--sweeps", str(moved / "dataset")]) == 0
    copied = moved / "out" / "coco" / train["images"][0]["file_name"]
    assert copied.is_file() and not copied.is_symlink()
    assert json.loads((moved / "out" / "coco" / "val.json").read_text())["images"] == []


def test_dataset_class_maps_categories_by_name(tmp_path):
    _, out = _handmade(tmp_path)
    summary = export_coco(out, CocoConfig(val_fraction=0.0))
    data = json.loads(summary.train_json.read_text())
    for c in data["categories"]:  # the same names under other ids, as a file written apart may have them
        c["id"] += 10
    for a in data["annotations"]:
        a["category_id"] += 10
    (out / "coco" / "renumbered.json").write_text(json.dumps(data))
    dataset = CocoMaskDataset(out / "coco" / "renumbered.json", categories=("cup", "box"))
    image, target = dataset[0]
    info = dataset.images[0]
    assert (image.shape == (3, H, W) and image.dtype == torch.float32
            and 0 <= float(image.min()) <= float(image.max()) <= 1)
    expected = {"object_cup": 1, "object_box": 2}[info["sweep"]]
    assert target["labels"].tolist() == [expected] and target["masks"].shape == (1, H, W)
    labels = read_label(out / "labels" / info["sweep"] / f"{info['frame_id']}.png")
    assert np.array_equal(target["masks"][0].numpy().astype(bool), labels == LABEL_OBJECT)
    x0, y0, x1, y1 = target["boxes"][0].tolist()
    rows, cols = np.nonzero(labels == LABEL_OBJECT)
    assert (x0, y0, x1, y1) == (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)
    only_cup = CocoMaskDataset(out / "coco" / "renumbered.json", categories=("cup",))
    assert only_cup.unmapped == sum(i["sweep"] == "object_box" for i in data["images"])


# --- a real synth + collect run (with in-context scenes) ---------------------------------------

@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    """(dataset with 2 in-context scenes, collect output labelled with the URDF arm mask: no SRN to train).

    collect runs as its own process, the CLI a user runs: what it does beyond the labels (the
    viewer's page, fusion) is not under this module's warnings-as-errors.
    """
    from rslos3d.synth.__main__ import main as synth_main

    root = tmp_path_factory.mktemp("coco_collect")
    dataset, out = root / "data", root / "out"
    assert synth_main(["--out", str(dataset), "--frames", "3", "--size", "320x240", "--objects", "mug", "banana",
                       "--arm-sweeps", "1", "--background-frames", "1", "--scenes", "2"]) == 0
    run = subprocess.run([sys.executable, "-m", "rslos3d.collect", str(dataset), "--out", str(out),
                          "--arm-mask", "model"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    return dataset, out


def test_synth_scenes_write_coco_whose_masks_match_the_instance_gt(collected):
    dataset, _ = collected
    scenes = dataset / "scenes"
    meta = json.loads((scenes / "scenes.json").read_text())
    assert meta["format"] == "rslos3d.scenes/1" and len(meta["scenes"]) == 2
    assert meta["categories"] == ["banana", "mug"]
    coco = load_coco(scenes / "coco.json")  # warnings are errors
    assert sorted(c["name"] for c in coco.cats.values()) == ["banana", "mug"]
    assert not (dataset / "sweeps" / "scenes").exists()  # outside sweeps/: collect never sees them
    matched = 0
    for image_id, info in coco.imgs.items():
        instances = cv2.imread(str(scenes / "gt_instances" / f"{info['scene']}.png"), cv2.IMREAD_UNCHANGED)
        gt = read_label(scenes / "gt" / f"{info['scene']}.png")
        assert instances.dtype == np.uint16 and (scenes / info["file_name"]).is_file()
        record = next(s for s in meta["scenes"] if s["id"] == info["scene"])
        assert np.array_equal(instances > 0, gt == LABEL_OBJECT)  # every object pixel is one of the instances
        for annotation in coco.imgToAnns[image_id]:
            name = coco.cats[annotation["category_id"]]["name"]
            number = next(i["instance"] for i in record["instances"] if i["object"] == name)
            truth = instances == number
            mask = annotation_mask(annotation, info["height"], info["width"])
            assert _iou(mask, truth) >= 0.99 and annotation["area"] == truth.sum()
            matched += 1
    assert matched >= 2


def test_collect_export_gives_a_finite_maskrcnn_training_step(collected):
    _, out = collected
    summary = export_coco(out)
    assert summary.categories == ("banana", "mug") and summary.annotations >= 4
    coco = load_coco(summary.train_json)  # pycocotools.COCO, warnings are errors
    assert len(coco.getAnnIds()) == len(json.loads(summary.train_json.read_text())["annotations"])
    dataset = CocoMaskDataset(summary.train_json)
    images, targets = collate([dataset[0], dataset[1]])
    assert all(t["masks"].shape[0] == t["boxes"].shape[0] >= 1 for t in targets)
    torch.manual_seed(0)
    model = build_maskrcnn(len(dataset.categories) + 1, FAST).train()
    losses = model(images, targets)
    loss = sum(losses.values())
    loss.backward()
    assert set(losses) == {"loss_classifier", "loss_box_reg", "loss_mask", "loss_objectness", "loss_rpn_box_reg"}
    assert np.isfinite(float(loss.detach()))


def _finetune_script():
    spec = importlib.util.spec_from_file_location("finetune_maskrcnn", REPO / "scripts" / "finetune_maskrcnn.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_finetune_script_trains_and_scores_the_scenes(collected, tmp_path, capsys):
    dataset, out = collected
    summary = export_coco(out)
    # Starting weights from a file: a backbone block and a head of another class count (COCO's 91).
    # (Frozen batch norm, as in torchvision's COCO weights: no num_batches_tracked.)
    weights = {f"backbone.body.layer1.0.{k}": v for k, v in torchvision.models.resnet50().layer1[0].state_dict().items()
               if not k.endswith("num_batches_tracked")}
    weights["roi_heads.box_predictor.cls_score.weight"] = torch.zeros(91, 1024)
    torch.save(weights, tmp_path / "start.pt")
    result_dir = tmp_path / "finetune"
    assert _finetune_script().main([
        "--train", str(summary.train_json), "--test", str(dataset / "scenes" / "coco.json"), "--out", str(result_dir),
        "--weights", str(tmp_path / "start.pt"), "--epochs", "1", "--max-iterations", "1", "--min-size", "96",
        "--max-size", "128", "--fast", "--device", "cpu", "--no-save-weights"]) == 0
    printed = capsys.readouterr().out
    assert f"loaded {len(weights) - 1} of" in printed and "1 of another shape left fresh" in printed
    assert "| fine-tuned | 2 |" in printed
    result = json.loads((result_dir / "result.json").read_text())
    assert result["iterations"] == 1 and result["stopped"] == "iteration limit (1)"
    assert result["weights"]["shape_mismatch"] == ["roi_heads.box_predictor.cls_score.weight"]
    evaluation = result["evaluation"]["fine-tuned"]
    assert set(evaluation["bbox"]) >= {"AP", "AP50"} and 0.0 <= evaluation["segm"]["AP"] <= 1.0
    assert evaluation["categories"] == ["banana", "mug"] and np.isfinite(result["history"][0]["loss"])
    assert "| model | test images |" in (result_dir / "result.md").read_text()
    assert not (result_dir / "maskrcnn.pt").exists()
    assert _finetune_script().main(["--train", str(tmp_path / "none.json"), "--out", str(result_dir)]) == 2


def test_downstream_script_trains_on_both_label_sources_and_reports_the_ratio(collected, tmp_path, capsys):
    dataset, out = collected
    spec = importlib.util.spec_from_file_location("downstream", REPO / "scripts" / "downstream.py")
    downstream = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(downstream)
    work = tmp_path / "downstream"
    quick = ["--labels", str(out), "--work", str(work), "--seeds", "0", "--epochs", "1", "--crop", "64",
             "--device", "cpu"]
    assert downstream.main([str(dataset), *quick]) == 0
    result = json.loads((work / "result.json").read_text())
    runs = result["runs"]["0"]
    assert set(runs) == {"rslos3d", "ground truth"}
    # The same frames, but for one whose labelled object falls under COCO's min area (the banana of frame 2 is 25 px
    # in gt at 320x240, the area's floor; its label, without the pixels no reading supports, 19).
    assert runs["ground truth"]["train_images"] >= runs["rslos3d"]["train_images"] >= 4
    assert runs["rslos3d"]["classes"] == ["banana", "mug"]
    config = result["settings"]["config"]
    assert ((config["backbone"], config["norm"], config["epochs"], config["augment"]["crop_px"])
            == ("resnet18", "group", 1, 64))
    for run in runs.values():
        assert 0.0 <= run["segm"]["AP"] <= 1.0 and np.isfinite(run["epochs"][0]["loss"])
    text = (work / "result.md").read_text()
    assert "| 0 | rslos3d |" in text and "| seed | labels | mask AP ratio to ground truth |" in text
    # Beside the AP table: the training labels' region and boundary scores against gt (what evaluate says of them).
    from rslos3d.evaluation import evaluate

    quality = result["settings"]["label_quality"]["rslos3d"]
    contract = evaluate(out, [dataset])["overall"]["contract"]
    assert quality["boundary_iou"] == pytest.approx(contract["object_boundary_iou"])
    assert quality["miou"] == pytest.approx(contract["object_miou"]) and 0 < quality["boundary_f"] <= 1
    assert "| labels | object mIoU | boundary IoU | boundary F |" in text
    picture = read_rgb(work / "predictions.png")
    assert picture.shape == (2 * 240, 2 * 320, 3)  # a row per label source, the 2 test scenes side by side
    assert (out / "coco_downstream_gt" / "train.json").is_file()
    capsys.readouterr()
    # The same call again with --pass1: the two trainings are kept, only pass 1's labels are trained on.
    assert downstream.main([str(dataset), *quick, "--pass1"]) == 0
    printed = capsys.readouterr().out
    assert printed.count(": kept from") == 2 and "trained on rslos3d pass 1: mask AP" in printed
    again = json.loads((work / "result.json").read_text())["runs"]["0"]
    assert set(again) == {"rslos3d", "rslos3d pass 1", "ground truth"} and again["rslos3d"] == runs["rslos3d"]
    assert again["rslos3d pass 1"]["train_images"] == runs["rslos3d"]["train_images"]
    assert "| 0 | rslos3d pass 1 |" in (work / "result.md").read_text()
    # With --min-predicted-iou: the frames predicted below it left out, trained for as many steps, paired by seed.
    report = json.loads((out / "report.json").read_text())
    predicted = sorted(o["predicted_iou"] for s in report["sweeps"].values() if s["kind"] == "object"
                       for o in s["outcomes"] if o["status"] == "labelled" and o["object_px"] > 0)
    threshold = predicted[len(predicted) // 2]  # about half of them left out
    assert downstream.main([str(dataset), *quick, "--no-gt", "--min-predicted-iou", str(threshold)]) == 0
    assert capsys.readouterr().out.count(": kept from") == 1  # collect's labels, trained on above
    filtered = json.loads((work / "result.json").read_text())["runs"]["0"]["rslos3d filtered"]
    assert 0 < filtered["train_images"] < runs["rslos3d"]["train_images"]
    batch = config["batch_size"]
    steps = lambda images, epochs: epochs * -(-images // batch)  # noqa: E731
    difference = steps(filtered["train_images"], filtered["epochs_run_for"]) - steps(runs["rslos3d"]["train_images"], 1)
    assert abs(difference) <= -(-filtered["train_images"] // batch)  # the same steps, within an epoch of the smaller
    assert "paired by seed" in (work / "result.md").read_text()
    # Another schedule does not reuse them.
    assert downstream.main([str(dataset), *quick[:-2], "--paste", "0", "--device", "cpu"]) == 0
    assert ": kept from" not in capsys.readouterr().out
    assert downstream.main([str(tmp_path), "--labels", str(out), "--work", str(work)]) == 2  # no scenes: a clear error
    assert "synth --scenes N" in capsys.readouterr().err


def test_detector_norm_anchors_and_heads_follow_the_config():
    from torchvision.models.detection import maskrcnn_resnet50_fpn

    light = build_maskrcnn(3, PRESETS["cpu"])
    kinds = {type(m).__name__ for m in light.backbone.modules()}
    assert "GroupNorm" in kinds and "FrozenBatchNorm2d" not in kinds and "BatchNorm2d" not in kinds
    assert light.backbone.out_channels == 64 and light.roi_heads.box_head.fc7.out_features == 256
    assert light.rpn.anchor_generator.sizes == ((8,), (16,), (32,), (64,), (128,))
    assert all(p.requires_grad for p in light.backbone.body.parameters())  # from scratch: every stage trains
    # The paper's R50-FPN with --weights: the tensors of torchvision's model by name and shape
    # (a COCO file loads whole).
    paper = build_maskrcnn(3, PRESETS["paper"].with_weights(True))
    reference = maskrcnn_resnet50_fpn(weights=None, weights_backbone=None, num_classes=3).state_dict()
    own = paper.state_dict()
    assert set(own) == {k for k in reference if not k.endswith("num_batches_tracked")}
    assert all(own[k].shape == reference[k].shape for k in own)
    assert not any(p.requires_grad for p in paper.backbone.body.layer1.parameters())  # torchvision's 3 trainable
    assert PRESETS["paper"].with_weights(False).norm == "group" and FAST.with_weights(True).norm == "frozen-bn"


def test_a_bad_coco_config_fails_naming_the_field_and_what_was_expected():
    with pytest.raises(ConfigError, match=r"^CocoConfig: field 'val_fraction': expected a finite number in \[0, 1\), "
                                          r"got 1.0$"):
        CocoConfig(val_fraction=1.0)  # all val, nothing to train on
    with pytest.raises(ConfigError, match=r"^CocoConfig: field 'holes': expected one of \('rle', 'fill'\), "
                                          r"got 'keep'$"):
        CocoConfig(holes="keep")


def test_a_bad_finetune_config_fails_naming_the_field_and_what_was_expected():
    with pytest.raises(ConfigError, match=r"^FinetuneConfig: field 'fpn_channels': expected an integer multiple of "
                                          r"32 with norm 'auto' \(GroupNorm's groups\), got 48$"):
        FinetuneConfig(fpn_channels=48)
    FinetuneConfig(fpn_channels=48, norm="frozen-bn")  # no groups to divide into
    with pytest.raises(ConfigError, match=r"^FinetuneConfig: field 'anchor_sizes_px': expected 5 finite numbers > 0 "
                                          r"\(one per FPN level\), got \(8, 16\)$"):
        FinetuneConfig(anchor_sizes_px=(8, 16))


def test_fixed_image_scale_maps_detections_back_to_the_input_pixels():
    torch.manual_seed(0)
    model = build_maskrcnn(3, replace(PRESETS["cpu"], score_threshold=0.0, rpn_proposals_test=50)).eval()
    with torch.inference_mode():
        images = [torch.rand(3, 96, 128), torch.rand(3, 60, 200)]
        batch, _ = model.transform(images)
        outputs = model(images)
    assert batch.image_sizes == [(48, 64), (30, 100)]  # one factor for every image: objects keep their size
    for image, output in zip(images, outputs):
        assert output["masks"].shape[-2:] == image.shape[-2:]
        boxes = output["boxes"]
        assert len(boxes) and (boxes[:, 2] <= image.shape[-1]).all() and (boxes[:, 3] <= image.shape[-2]).all()


def test_copy_paste_dataset_crops_and_pastes_consistent_targets(collected):
    _, out = collected
    dataset = CocoMaskDataset(export_coco(out).train_json)
    augmented = CopyPasteDataset(dataset, CopyPasteConfig(crop_px=64, paste_max=3), seed=0)
    assert len(augmented.bank) == sum(len(a) for a in dataset.annotations.values())
    extra = 0
    for index in range(len(dataset)):
        image, target = augmented[index]
        assert image.shape == (3, 64, 64) and target["masks"].shape[1:] == (64, 64)
        assert len(target["boxes"]) == len(target["labels"]) == len(target["masks"])
        for box, mask in zip(target["boxes"], target["masks"].bool()):
            ys, xs = torch.nonzero(mask, as_tuple=True)
            assert box.tolist() == [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]
        extra += len(target["labels"]) - len(dataset.annotations[dataset.images[index]["id"]])
    assert extra > 0
