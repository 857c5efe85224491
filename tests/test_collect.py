"""collect, train_srn and evaluate end to end in tmp_path: layout, SRN object labels, baselines, resume, bad input."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rslos3d.collect import main as collect_main
from rslos3d.contract import LABEL_BACKGROUND, LABEL_OBJECT, LABEL_ROBOT
from rslos3d.evaluate import main as evaluate_main
from rslos3d.imageio import read_label, read_rgb, write_png
from rslos3d.no_reading import NoReadingConfig
from rslos3d.pipeline import CollectConfig, collect
from rslos3d.sweep import find_sweeps, read_dataset
from rslos3d.synth.__main__ import main as synth_main
from rslos3d.train_srn import main as train_srn_main

#: SRN training small enough for a test (the default trains for minutes).
FAST_SRN = ["--epochs", "8", "--samples-per-epoch", "32", "--input-width", "160"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("collect_data")
    assert synth_main(["--out", str(out), "--frames", "3", "--size", "320x240", "--objects", "mug",
                       "--arm-sweeps", "1", "--background-frames", "2"]) == 0
    return out


@pytest.fixture(scope="module")
def srn_checkpoint(dataset, tmp_path_factory):
    """An SRN trained by the train_srn CLI on the dataset's arm sweep (labelling it first)."""
    path = tmp_path_factory.mktemp("srn") / "srn.pt"
    assert train_srn_main([str(dataset), "--out", str(path), *FAST_SRN]) == 0
    assert (path.parent / "srn_labels" / "labels" / "arm_00").is_dir()
    assert (path.parent / "srn_augment.png").is_file() and (path.parent / "srn_curve.png").is_file()
    return path


def _copy(dataset, tmp_path):
    target = tmp_path / "data"
    shutil.copytree(dataset, target)
    return target


def test_collect_writes_the_contract_layout_and_evaluate_scores_it(dataset, tmp_path):
    out = tmp_path / "out"
    assert collect_main([str(dataset), "--out", str(out), *FAST_SRN]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["format"] == "rslos3d.report/1"
    assert report["sweeps"]["arm_00"]["labelled"] == 3
    labels = read_label(out / "labels" / "arm_00" / "000000.png")
    assert set(np.unique(labels)) <= {LABEL_BACKGROUND, LABEL_ROBOT} and (labels == LABEL_ROBOT).sum() > 500
    assert (out / "report.md").read_text().startswith("# rslos3d collect report")
    assert any((out / "overlays" / "arm_00").iterdir())
    report_md = (out / "report.md").read_text()
    assert "## SRN" in report_md and "## Against ground truth" in report_md
    assert (out / "srn" / "srn.pt").is_file() and report["srn"]["epochs_run"] == 8
    assert report["metrics"]["object_miou"] is not None
    object_labels = [read_label(p) for p in (out / "labels" / "object_mug").glob("*.png")]
    assert all(set(np.unique(label)) <= {0, 1, 2} for label in object_labels)
    # The contract: a frame has a label file or, skipped, a reason in report.json (the test-sized SRN can leave the mug
    # a few pixels in every frame, under the object's minimum: then all three are skipped, each saying why).
    labelled = {p.stem for p in (out / "labels" / "object_mug").glob("*.png")}
    for outcome in report["sweeps"]["object_mug"]["outcomes"]:
        assert (outcome["id"] in labelled) == (outcome["status"] == "labelled") and (outcome["id"] in labelled
                                                                                     or outcome["reason"])
    # The test-sized SRN, trained on 3 arm frames, finds little of the mug (object IoU ~0.03): the export holds
    # what the labels hold (its content is asserted with the URDF arm mask below and in test_coco).
    coco = [json.loads((out / "coco" / f"{split}.json").read_text()) for split in ("train", "val")]
    assert report["coco"]["annotations"] == sum(len(c["annotations"]) for c in coco) and "## COCO export" in report_md
    assert report["view_page"] == "view.html" and "three" in (out / "view.html").read_text()[:200_000].lower()
    fusion = json.loads((out / "clouds" / "fusion.json").read_text())["objects"]["mug"]
    assert fusion["sweep"] == "object_mug" and fusion["frames"] == 3
    if fusion["cloud"] is None:  # 3 test frames: a view the test-sized SRN leaves without object is not usable
        assert "usable views" in fusion["reason"] and fusion["reason"] in report_md
    else:
        assert (out / "clouds" / "mug.ply").is_file() and "## Fused object clouds" in report_md
    # A rerun finds every frame done and the SRN trained: it resumes, retrains nothing, reports the same.
    labels_before = {p: p.read_bytes() for p in (out / "labels").rglob("*.png")}
    srn_before = (out / "srn" / "srn.pt").read_bytes()
    assert collect_main([str(dataset), "--out", str(out), *FAST_SRN]) == 0
    again = json.loads((out / "report.json").read_text())
    assert again["resumed_frames"] == sum(len(s.frames) for s in read_dataset(dataset).sweeps)
    assert again["srn"]["val_iou"] == report["srn"]["val_iou"] and again["srn"]["epochs_run"] == 8
    assert again["srn"]["train_frames"] is None  # taken from the finished run, not trained again
    assert (out / "srn" / "srn.pt").read_bytes() == srn_before
    assert {p: p.read_bytes() for p in (out / "labels").rglob("*.png")} == labels_before
    assert evaluate_main([str(out), "--gt", str(dataset)]) == 0
    evaluation = json.loads((out / "evaluation.json").read_text())
    # collect scored each sweep as it finished (from the images it held, each gt read once): the same figures as
    # evaluate makes from the folder afterwards, clouds included.
    assert report["metrics"] == {**evaluation["overall"], "pass1": report["metrics"]["pass1"]}
    assert report["cloud_scores"] == evaluation["clouds"]
    assert evaluation["overall"]["robot_miou_arm_sweeps"] > 0.9
    # Object frames the test-sized SRN left without an object are skipped and score 0 here (DESIGN.md's rule), the
    # labelled ones their foreground's IoU; the 3D foreground itself is held to 0.9 in test_foreground and
    # bench_foreground.
    foreground = evaluation["overall"]["foreground_miou_object_sweeps"]
    assert foreground > 0.3 * len(labelled) / 3 if labelled else foreground == 0.0
    assert "| robot mIoU (arm sweeps) |" in (out / "evaluation.md").read_text()
    assert (out / "miou_vs_pixels.png").is_file() and (out / "miou_vs_saturation.png").is_file()


def test_collect_resumes_and_loses_nothing(dataset, srn_checkpoint, tmp_path):
    out = tmp_path / "out"
    assert collect_main([str(dataset), "--out", str(out), "--srn", str(srn_checkpoint)]) == 0
    first = {p.relative_to(out): p.read_bytes() for p in (out / "labels").rglob("*.png")}
    # Simulate an interrupted run: one label and its journal line gone, a torn line appended.
    (out / "labels" / "arm_00" / "000001.png").unlink()
    journal = out / "journal" / "arm_00.jsonl"
    lines = journal.read_text().splitlines()
    journal.write_text("\n".join(line for line in lines if '"000001"' not in line)
                       + '\n{"sweep": "arm_00", "id": "0000')
    assert collect_main([str(dataset), "--out", str(out), "--srn", str(srn_checkpoint)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["resumed_frames"] == sum(len(s.frames) for s in read_dataset(dataset).sweeps) - 1
    again = {p.relative_to(out): p.read_bytes() for p in (out / "labels").rglob("*.png")}
    assert again == first
    assert not list(out.rglob("*.tmp"))
    # The line written after the torn one is whole: a third run resumes every frame.
    assert collect_main([str(dataset), "--out", str(out), "--srn", str(srn_checkpoint)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["resumed_frames"] == sum(len(s.frames) for s in read_dataset(dataset).sweeps)


def test_bad_frames_are_skipped_with_reasons(dataset, tmp_path):
    data = _copy(dataset, tmp_path)
    sweep_json = data / "sweeps" / "arm_00" / "sweep.json"
    content = json.loads(sweep_json.read_text())
    content["frames"][0]["joints"]["wrist_flex_joint"] = 5.0  # beyond its limit
    content["frames"][1]["joints"]["wrist_roll_joint"] = float("nan")
    sweep_json.write_text(json.dumps(content))
    write_png(data / "sweeps" / "arm_00" / "depth" / "000002.png", np.zeros((240, 320), np.uint16))
    (data / "sweeps" / "object_mug" / "rgb" / "000000.png").write_bytes(b"not a png")
    # Point the object sweep's joints so the robot is out of view: head turned away.
    obj_json = data / "sweeps" / "object_mug" / "sweep.json"
    obj = json.loads(obj_json.read_text())
    obj["frames"][1]["joints"]["head_pan_joint"] = -3.0
    obj["frames"][1]["joints"]["head_tilt_joint"] = -1.4
    obj_json.write_text(json.dumps(obj))
    out = tmp_path / "out"
    # The URDF's meshes as the arm mask (the test-sized SRN finds too little of the mug to keep a frame labelled).
    assert collect_main([str(data / "sweeps" / "arm_00"), str(data / "sweeps" / "object_mug"), "--out", str(out),
                         "--arm-mask", "model"]) == 0
    outcomes = {(o["sweep"], o["id"]): o for s in json.loads((out / "report.json").read_text())["sweeps"].values()
                for o in s["outcomes"]}
    assert "outside their URDF limits: wrist_flex_joint" in outcomes[("arm_00", "000000")]["reason"]
    assert "non-finite joint reading: wrist_roll_joint" in outcomes[("arm_00", "000001")]["reason"]
    assert "no valid depth" in outcomes[("arm_00", "000002")]["reason"]
    assert "rgb/000000.png: expected a readable PNG" in outcomes[("object_mug", "000000")]["reason"]
    assert outcomes[("object_mug", "000001")]["reason"].startswith(("robot out of view", "nothing seeded"))
    assert outcomes[("object_mug", "000002")]["status"] == "labelled"
    assert not (out / "labels" / "arm_00" / "000000.png").exists()
    assert "| arm_00 | 000002 | no valid depth" in (out / "report.md").read_text()


def test_configuration_errors_stop_before_any_work(dataset, tmp_path, capsys):
    data = _copy(dataset, tmp_path)
    sweep_json = data / "sweeps" / "arm_00" / "sweep.json"
    content = json.loads(sweep_json.read_text())
    content["frames"][2]["joints"]["shoulder_lift"] = 0.0
    sweep_json.write_text(json.dumps(content))
    out = tmp_path / "out"
    assert collect_main([str(data), "--out", str(out)]) == 2
    assert "sweep.json: field 'frames[2].joints.shoulder_lift': expected a movable joint" in capsys.readouterr().err
    assert not (out / "labels").exists()

    data = _copy(dataset, tmp_path / "b")
    camera_json = data / "calib" / "demo_head_camera.json"
    camera = json.loads(camera_json.read_text())
    camera["width"], camera["height"] = 640, 480
    camera_json.write_text(json.dumps(camera))
    assert collect_main([str(data), "--out", str(tmp_path / "out_b")]) == 2
    err = capsys.readouterr().err
    assert "demo_head_camera.json: field 'width/height': expected the size of the sweep's images (320x240" in err


def test_resume_refuses_other_settings(dataset, tmp_path, capsys):
    out = tmp_path / "out"
    assert collect_main([str(dataset / "sweeps" / "arm_00"), "--out", str(out)]) == 0
    assert collect_main([str(dataset / "sweeps" / "arm_00"), "--out", str(out), "--refine", "grabcut"]) == 2
    assert "expected the settings of the run being resumed" in capsys.readouterr().err
    assert collect_main([str(dataset / "sweeps" / "arm_00"), "--out", str(out), "--refine", "grabcut", "--force"]) == 0


def test_object_sweeps_need_arm_sweeps_or_a_checkpoint(dataset, srn_checkpoint, tmp_path, capsys):
    out = tmp_path / "out"
    assert collect_main([str(dataset / "sweeps" / "object_mug"), "--out", str(out)]) == 2
    assert ("expected arm sweeps among the inputs to train the SRN on, or a trained "
            "SRN (--srn CKPT)") in capsys.readouterr().err
    assert not out.exists()
    # A checkpoint trained for other images: a clear error before any work.
    data = _copy(dataset, tmp_path)
    camera_json = data / "calib" / "demo_head_camera.json"
    camera = json.loads(camera_json.read_text())
    camera["width"], camera["height"] = 160, 120
    camera["K"] = [[v / 2 if i < 2 else v for v in row] for i, row in enumerate(camera["K"])]
    camera_json.write_text(json.dumps(camera))
    sweep = data / "sweeps" / "object_mug"
    for folder in ("rgb", "depth", "gt"):
        import cv2
        for path in (sweep / folder).glob("*.png"):
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            cv2.imwrite(str(path), cv2.resize(image, (160, 120), interpolation=cv2.INTER_NEAREST))
    assert collect_main([str(sweep), "--out", str(out), "--srn", str(srn_checkpoint)]) == 2
    assert "field 'image_size': expected the size of the sweep's images 160x120" in capsys.readouterr().err
    assert not out.exists()


def test_browatzki_and_model_arm_mask_label_objects(dataset, tmp_path):
    for method in (["--method", "browatzki"], ["--arm-mask", "model"]):
        out = tmp_path / method[1]
        assert collect_main([str(dataset), "--out", str(out), *method]) == 0
        report = json.loads((out / "report.json").read_text())
        assert report["srn"] is None and not (out / "srn").exists()  # neither needs an SRN
        labels = [read_label(p) for p in (out / "labels" / "object_mug").glob("*.png")]
        assert labels and any((label == LABEL_OBJECT).any() for label in labels)
        if method[0] == "--arm-mask":  # the URDF's own meshes subtract the arm well (the baseline need not)
            assert report["metrics"]["object_miou"] > 0.5
            train = json.loads((out / "coco" / "train.json").read_text())
            assert report["coco"]["annotations"] > 0 and train["categories"][0]["name"] == "mug"


def test_paper_tables_compare_runs(dataset, srn_checkpoint, tmp_path):
    from rslos3d.evaluation import evaluate, paper_tables, plot_per_object

    runs = {"SRN": ["--srn", str(srn_checkpoint)], "Browatzki": ["--method", "browatzki"]}
    evaluations = {}
    for name, options in runs.items():
        out = tmp_path / name
        assert collect_main([str(dataset), "--out", str(out), *options]) == 0
        evaluations[name] = evaluate(out, [dataset])
    text = paper_tables(evaluations)
    assert "## Table III" in text and "| SRN |" in text and "| Browatzki |" in text
    assert "## Table IV" in text and "| mug |" in text
    paths = plot_per_object(evaluations, tmp_path / "plots")
    assert all(p.stat().st_size > 1000 for p in paths)
    assert {p.name for p in paths} >= {"boundary_iou_vs_pixels.png", "boundary_f_vs_pixels.png"}


def test_an_all_robot_foreground_is_reported_not_labelled(dataset):
    from rslos3d.foreground import link_volumes
    from rslos3d.pipeline.frame import SweepContext, label_frame
    from rslos3d.robot import RobotModel
    from rslos3d.timing import StageTimer

    sweep = next(s for s in read_dataset(dataset).sweeps if s.kind == "object")
    robot = RobotModel(sweep.robot.urdf)
    everything = lambda data, T_base_link, T_base_camera: np.ones(data.depth_m.shape, bool)  # noqa: E731
    context = SweepContext(sweep, robot, link_volumes(robot), everything)
    outcome, labels, *_ = label_frame(context, sweep.frames[0], CollectConfig(), StageTimer())
    assert outcome.status == "skipped" and outcome.reason.startswith("all-robot foreground")
    # Its labels (all robot) go on to pass 2's model when pass 2 follows; label_and_write keeps them in pass1/ only.
    assert labels is not None and (labels == LABEL_ROBOT).any() and not (labels == LABEL_OBJECT).any()


def test_one_robot_render_serves_the_model_check_the_arm_mask_and_pass_2(dataset):
    """The model check's render (in the foreground's box) is the URDF arm mask and, handed over, pass 2's render:
    inside any box within it the very depths a render there gives; a box beyond it is rendered again (None)."""
    from rslos3d.foreground import link_volumes
    from rslos3d.pass2 import Pass1Frame
    from rslos3d.pipeline.frame import SweepContext, label_frame, model_arm_mask
    from rslos3d.robot import RobotModel
    from rslos3d.robot_render import render_robot, robot_mesh, visible_robot_mask
    from rslos3d.timing import StageTimer

    sweep = next(s for s in read_dataset(dataset).sweeps if s.kind == "object")
    robot = RobotModel(sweep.robot.urdf)
    mesh, config = robot_mesh(robot), CollectConfig(arm_mask="model")
    context = SweepContext(sweep, robot, link_volumes(robot), model_arm_mask(robot, sweep.camera, config.objects, mesh),
                           mesh)
    timer = StageTimer()
    frame = sweep.frames[0]
    result = label_frame(context, frame, config, timer)
    outcome, labels, data, robot_render = result.outcome, result.labels, result.data, result.robot_render
    assert outcome.status == "labelled" and robot_render is not None
    box, depth_box = robot_render
    T_base_link = robot.forward_kinematics(robot.joint_vector(frame.joints))
    T_base_camera = robot.camera_pose(T_base_link, sweep.camera)
    # The arm mask it made equals the URDF arm mask rendered over the whole frame, on the foreground.
    full = render_robot(mesh, T_base_link, T_base_camera, sweep.camera)
    whole_arm = visible_robot_mask(full, data.depth_m, config.objects.model_occluder_margin_m)
    foreground = labels != 0
    assert np.array_equal(np.isfinite(full.depth_m[box[0]:box[1], box[2]:box[3]]), np.isfinite(depth_box))
    handed = Pass1Frame(data.rgb, data.depth_m, labels, box, depth_box)
    inner = (box[0] + 5, box[1] - 5, box[2] + 7, box[3] - 3)
    again = render_robot(mesh, T_base_link, T_base_camera, sweep.camera, within=inner).depth_m
    np.testing.assert_array_equal(handed.robot_depth_within(inner), again)
    whole_image = (0, sweep.camera.height, 0, sweep.camera.width)
    assert box != whole_image and handed.robot_depth_within(whole_image) is None
    assert Pass1Frame(data.rgb, data.depth_m, labels).robot_depth_within(inner) is None
    assert not (foreground & whole_arm & (labels == LABEL_OBJECT)).any()  # object pixels are off the visible arm
    # Where a held object can be, handed over too: the region pass 2 would find from the gripper's pose.
    from rslos3d.foreground import held_object_region
    from rslos3d.transforms import apply_T, inv_T

    T_gripper_camera = inv_T(T_base_link[sweep.robot.gripper_link]) @ T_base_camera  # as pass 2 finds it
    center = apply_T(inv_T(T_gripper_camera), np.array([0.0, 0.0, config.foreground.grasp_offset_m]))
    reach = held_object_region(data.depth_m, sweep.camera, center, config.foreground.held_object_radius_m)
    assert result.held_region is not None and result.held_region.sum() > 1000
    np.testing.assert_array_equal(result.held_region, reach)


def test_train_srn_needs_arm_sweeps(dataset, tmp_path, capsys):
    assert train_srn_main([str(dataset / "sweeps" / "object_mug"), "--out", str(tmp_path / "srn.pt")]) == 2
    assert "expected at least one arm sweep" in capsys.readouterr().err
    # Arm sweeps with no labelled frame (an empty labels folder): a clear error naming it.
    (tmp_path / "labels").mkdir()
    assert train_srn_main([str(dataset), "--labels", str(tmp_path / "labels"), "--out", str(tmp_path / "srn.pt")]) == 2
    assert "expected labelled frames of at least one arm sweep" in capsys.readouterr().err


def test_clouds_from_ground_truth_score_well_and_too_few_views_leave_no_cloud(dataset, tmp_path):
    from rslos3d.clouds import fuse_outputs, score_clouds

    data = _copy(dataset, tmp_path)
    sweeps = [s for s in find_sweeps([data]) if s.kind == "object"]
    report = fuse_outputs(tmp_path / "out", sweeps, source="gt")
    mug = report["objects"]["mug"]
    assert (mug["cloud"] == "mug.ply" and mug["views_used"] == 3
            and (tmp_path / "out" / "clouds" / "mug_mesh.ply").is_file())
    scores = score_clouds(tmp_path / "out", sweeps)["mug"]
    assert scores["surface"]["precision@5mm"] > 0.9 and scores["observed"]["recall@5mm"] > 0.7
    (data / "sweeps" / "object_mug" / "gt" / "000001.png").unlink()
    report = fuse_outputs(tmp_path / "out", find_sweeps([data / "sweeps" / "object_mug"]), source="gt")
    mug = report["objects"]["mug"]
    assert mug["cloud"] is None and mug["reason"] == "2 usable views (at least 3 needed)"
    assert mug["views_skipped"] == {"object_mug/000001": "no ground truth file 000001.png"}
    assert not (tmp_path / "out" / "clouds" / "mug.ply").exists()  # the earlier cloud does not outlive its views
    assert "reason" in score_clouds(tmp_path / "out", sweeps)["mug"]


GOLDEN_DATA = Path(__file__).parent / "data" / "collect_320x240"
"""The fixture dataset pinned as files (tests/data/README.md): the renderer's pixels differ between platforms."""
#: sha256 over GOLDEN_DATA's decoded sweep images and over collect's decoded label images of it (path + pixels, sorted;
#: pixels, not PNG bytes, which change with the zlib build) with ``--arm-mask model``, made by the code before pass 2
#: existed (commit c0ea3bf, which had neither --passes nor the model check, so this run turns both off:
#: ``--passes 1 --no-model-prior``): ``git worktree add /tmp/old c0ea3bf`` then, with this venv,
#: ``PYTHONPATH=/tmp/old python -m rslos3d.collect tests/data/collect_320x240 --out OUT --arm-mask model``, hashing
#: as ``_pixels_digest`` does (the same digest as on the machine the golden was first made on, whose render of the
#: fixture differed in its pixels).
#: Since issue 33 pass 1 keeps a pixel without a reading as object only on positive evidence (``rslos3d.no_reading``):
#: with that rule off (``ObjectConfig.no_reading``) the labels are still c0ea3bf's, ``PASS1_LABELS_SHA256``; the command
#: line's labels, with it, are ``PASS1_NO_READING_LABELS_SHA256`` (this code's, hashed the same way).
GOLDEN_DATA_SHA256 = "150160adb119fa81c7c7006d9c87483796181cbca927d087d851d7c25ab1fce7"
PASS1_LABELS_SHA256 = "9d70b506f19672034ef4e8579dea033d0b4420bb91ed055e19541661afee922e"
PASS1_NO_READING_LABELS_SHA256 = "9caa348ddd5c8ac96f2b7222b0f347d589142ea3229e027fed26ce1f60eff7ff"


def _pixels_digest(root, paths) -> str:
    import hashlib

    import cv2

    digest = hashlib.sha256()
    for path in sorted(paths):
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        digest.update(path.relative_to(root).as_posix().encode() + str(image.shape).encode() + image.tobytes())
    return digest.hexdigest()


def test_one_pass_without_the_model_check_reproduces_the_labels_from_before_pass_2(tmp_path):
    dataset = _copy(GOLDEN_DATA, tmp_path)
    assert _pixels_digest(dataset, (dataset / "sweeps").rglob("*.png")) == GOLDEN_DATA_SHA256, "the pinned data changed"
    one = tmp_path / "one"
    assert collect_main([str(dataset), "--out", str(one), "--arm-mask", "model", "--passes", "1",
                         "--no-model-prior"]) == 0
    assert _pixels_digest(one, (one / "labels").rglob("*.png")) == PASS1_NO_READING_LABELS_SHA256
    assert not (one / "pass1").exists() and not (one / "amodal").exists()
    assert json.loads((one / "report.json").read_text())["pass2"] is None
    # The same run with pixels without a reading decided as before issue 33: c0ea3bf's labels, pixel for pixel.
    config = CollectConfig(arm_mask="model", passes=1)
    config = replace(config, model_check=replace(config.model_check, enabled=False),
                     objects=replace(config.objects, no_reading=NoReadingConfig(enabled=False)))
    old = tmp_path / "old"
    collect(find_sweeps([dataset]), old, config)
    assert _pixels_digest(old, (old / "labels").rglob("*.png")) == PASS1_LABELS_SHA256
    # Two passes: pass 1's labels of the object sweep in pass1/, the final ones and the amodal masks beside them.
    two = tmp_path / "two"
    assert collect_main([str(dataset), "--out", str(two), "--arm-mask", "model", "--no-model-prior"]) == 0
    report = json.loads((two / "report.json").read_text())
    assert set(report["pass2"]) == {"object_mug"}
    ids = {p.stem for p in (dataset / "sweeps" / "object_mug" / "rgb").glob("*.png")}
    assert {p.stem for p in (two / "amodal" / "object_mug").glob("*.png")} <= ids
    assert {p.stem for p in (two / "pass1" / "object_mug").glob("*.png")} <= ids
    outcomes = report["sweeps"]["object_mug"]["outcomes"]
    assert all(o["pass1"] is not None and o["pass2"] is not None for o in outcomes)
    for arm in ("arm_00", "background_00"):  # arm and background sweeps are pass 1's in both runs
        for path in (one / "labels" / arm).glob("*.png"):
            assert (two / "labels" / arm / path.name).read_bytes() == path.read_bytes()
    report_md = (two / "report.md").read_text()
    assert "## Pass 1 and pass 2" in report_md
    # What the sweep's own signals predict, without gt: the predicted IoU of the sweep and of every frame.
    assert "## Predicted label quality (no ground truth needed)" in report_md and "| view spread |" in report_md
    entry = report["sweeps"]["object_mug"]
    assert 0.0 <= entry["predicted_iou"] <= 1.0 and len(entry["predicted_iou_interval"]) == 2
    low, high = entry["predicted_iou_interval"]
    assert low <= entry["predicted_iou"] <= high
    assert all(0.0 <= o["predicted_iou"] <= 1.0 for o in outcomes)
    assert (two / "uncertain" / "object_mug").is_dir()
    # Where a person looks: the overlays' corner (a black box with the figure), the view page's panel, the retention
    # curve of the exports' --min-predicted-iou (gt exists here, so with the true IoU beside).
    overlay = next(p for p in (two / "overlays" / "object_mug").glob("*.png")
                   if next(o for o in outcomes if o["id"] == p.stem)["status"] == "labelled")
    assert (read_rgb(overlay)[:3, :3] == 0).all()
    page = (two / "view.html").read_text()
    assert "rslos3d-quality" in page and f"object_mug: predicted IoU {entry['predicted_iou']:.2f}" in page
    retention = json.loads((two / "retention.json").read_text())
    shares = [row["kept_share"] for row in retention["rows"]]
    assert shares[0] == 1.0 and all(a >= b for a, b in zip(shares, shares[1:]))
    assert retention["rows"][0]["mean_true_iou"] is not None and (two / "retention.png").stat().st_size > 5000


def test_an_object_held_clear_of_the_fingers_is_labelled(tmp_path):
    data = tmp_path / "clear"
    assert synth_main(["--out", str(data), "--frames", "4", "--size", "320x240", "--objects", "banana",
                       "--arm-sweeps", "1", "--background-frames", "1", "--held-clearance", "0.03", "--seed", "3"]) == 0
    scores = {}
    for passes in ("1", "2"):
        out = tmp_path / f"out{passes}"
        assert collect_main([str(data), "--out", str(out), "--arm-mask", "model", "--passes", passes]) == 0
        scores[passes] = json.loads((out / "report.json").read_text())["metrics"]["contract"]["object_miou"]
    assert scores["2"] > 0.7 and scores["2"] > scores["1"] + 0.1, scores


def test_a_robot_without_readings_is_labelled_from_its_meshes(dataset):
    """Where no link origin or axis point seeds (the demo's background frame 000019: the robot's body 6 cm before the
    lens, nearer than the sensor reads), the robot's meshes projected at FK label it: an arm frame with every reading
    on the robot removed is labelled robot where gt says so, not skipped as nothing seeded."""
    import dataclasses

    from rslos3d.foreground import link_volumes
    from rslos3d.pipeline.frame import SweepContext, label_frame
    from rslos3d.robot import RobotModel
    from rslos3d.robot_render import robot_mesh
    from rslos3d.timing import StageTimer

    sweep = next(s for s in read_dataset(dataset).sweeps if s.kind == "arm")
    frame = sweep.frames[1]
    gt = sweep.load_gt(frame)
    depth = np.where(gt == LABEL_ROBOT, np.nan, sweep.load_depth_m(frame)).astype(np.float32)

    class NoRobotReadings(type(sweep)):  # the sweep as recorded, but its depth has no reading on the robot
        def load_depth_m(self, record):
            return depth.copy()

    holed = NoRobotReadings(**{f.name: getattr(sweep, f.name) for f in dataclasses.fields(sweep)})
    robot = RobotModel(sweep.robot.urdf)
    config = CollectConfig()
    labelled = label_frame(SweepContext(holed, robot, link_volumes(robot), None, robot_mesh(robot)), frame, config,
                           StageTimer())
    assert labelled.outcome.status == "labelled", labelled.outcome.reason
    robot_px = labelled.labels == LABEL_ROBOT
    truth = gt == LABEL_ROBOT
    assert (robot_px & truth).sum() / (robot_px | truth).sum() > 0.9
    without = dataclasses.replace(config, foreground=dataclasses.replace(config.foreground, mesh_seed_margin_m=0.0))
    skipped = label_frame(SweepContext(holed, robot, link_volumes(robot), None, robot_mesh(robot)), frame, without,
                          StageTimer())
    assert skipped.outcome.status == "skipped" and skipped.outcome.reason.startswith("nothing seeded")
