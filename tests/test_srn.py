"""SRN: model shapes, the checkpoint format and its errors, augmentation, training (learns, resumes, deterministic)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from rslos3d.errors import InputError
from rslos3d.srn.augment import (
    AugmentConfig,
    Crop,
    augment,
    coco_crops,
    procedural_crops,
    substitute_background,
    superpose,
)
from rslos3d.srn.data import TrainingSet, split_by_frame
from rslos3d.srn.model import (
    CLASSES,
    ArmSegmenter,
    Checkpoint,
    CompactFCN,
    build_model,
    check_compatible,
    read_checkpoint,
    save_checkpoint,
)
from rslos3d.srn.train import TrainConfig, input_size, train_srn


def test_compact_fcn_maps_images_to_logits_of_the_same_size():
    model = CompactFCN(8).eval()
    with torch.no_grad():
        out = model(torch.zeros(2, 3, 96, 128))
    assert out.shape == (2, 1, 96, 128)
    with pytest.raises(ValueError, match="multiples of 16"):
        build_model("fcn", (100, 96))


def test_input_size_keeps_the_aspect_ratio_in_multiples_of_16():
    assert input_size(320, (640, 480)) == (320, 240)
    assert input_size(320, (1280, 720)) == (320, 176)
    assert input_size(160, (320, 240)) == (160, 128)


def _checkpoint(image_size=(64, 48), classes=CLASSES, kind="fcn", input_size=(64, 48)) -> Checkpoint:
    model = build_model(kind, input_size, 8)
    return Checkpoint(kind, input_size, image_size, classes, model.state_dict(), {"fcn_width": 8}, 3, 0.5)


def test_checkpoint_round_trip_and_errors(tmp_path):
    path = tmp_path / "srn.pt"
    save_checkpoint(path, _checkpoint())
    checkpoint, _ = read_checkpoint(path)
    assert checkpoint.kind == "fcn" and checkpoint.input_size == (64, 48) and checkpoint.epoch == 3
    segmenter = ArmSegmenter(checkpoint)
    assert segmenter(np.zeros((48, 64, 3), np.uint8)).shape == (48, 64)
    check_compatible(checkpoint, (64, 48), tmp_path)
    with pytest.raises(InputError, match="image_size.*64x48.*expected the size of the sweep's images 128x96|"
                                         "image_size': expected the size of the sweep's images 128x96"):
        check_compatible(checkpoint, (128, 96), tmp_path)
    save_checkpoint(path, _checkpoint(classes=("background", "robot", "object")))
    with pytest.raises(InputError, match="classes.*expected 2 classes.*got 3 classes"):
        check_compatible(read_checkpoint(path)[0], (64, 48), tmp_path)
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="bad.pt.*rslos3d.srn/1"):
        read_checkpoint(tmp_path / "bad.pt")
    torch.save({"format": "something/else"}, tmp_path / "other.pt")
    with pytest.raises(InputError, match="format.*expected rslos3d.srn/1"):
        read_checkpoint(tmp_path / "other.pt")
    with pytest.raises(InputError, match="no such file"):
        read_checkpoint(tmp_path / "missing.pt")


def test_background_substitution_keeps_the_arm_and_replaces_the_rest():
    rgb = np.full((20, 30, 3), 200, np.uint8)
    robot = np.zeros((20, 30), bool)
    robot[5:15, 10:20] = True
    background = np.full((20, 30, 3), 10, np.uint8)
    out = substitute_background(rgb, robot, background)
    assert (out[7:13, 12:18] == 200).all()  # inside the arm, beyond the 1 px feather
    assert (out[0:3] == 10).all()


def test_superposed_crop_occludes_the_arm_and_leaves_its_pixels_unlabelled():
    rgb = np.zeros((40, 40, 3), np.uint8)
    robot = np.ones((40, 40), bool)
    crop = Crop(np.full((10, 10, 3), 255, np.uint8), np.ones((10, 10), np.float32))
    out, label = superpose(rgb, robot, crop, (20, 20), 10, 0.0)
    assert (out[17:23, 17:23] == 255).all() and not label[17:23, 17:23].any()
    assert label[0:10, 0:10].all() and (out[0:10, 0:10] == 0).all()


def test_augmentation_is_reproducible_by_seed_and_switchable():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    robot = np.zeros((48, 64), bool)
    robot[10:40, 20:40] = True
    backgrounds = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)]
    crops = procedural_crops(5, np.random.default_rng(1), size_px=32)
    assert len(crops) == 5 and all(0 <= c.alpha.min() and c.alpha.max() <= 1 for c in crops)
    config = AugmentConfig(mode="fgbg")
    a = augment(rgb, robot, (32, 24), np.random.default_rng(7), backgrounds, crops, config)
    b = augment(rgb, robot, (32, 24), np.random.default_rng(7), backgrounds, crops, config)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], rgb)
    plain = AugmentConfig(mode="orig", photometric=False, flip=False)
    c = augment(rgb, robot, (32, 24), np.random.default_rng(7), backgrounds, crops, plain)
    assert np.array_equal(c[0], rgb) and np.array_equal(c[1], robot)
    with pytest.raises(ValueError, match="AugmentConfig: field 'mode'"):
        AugmentConfig(mode="everything")


def test_rendered_crops_are_shaded_3d_shapes_with_soft_alpha():
    from rslos3d.srn.augment import rendered_crops

    crops = rendered_crops(4, np.random.default_rng(0), size_px=48)
    assert len(crops) == 4
    for crop in crops:
        assert crop.rgb.shape[:2] == crop.alpha.shape and crop.alpha.max() == pytest.approx(1.0)
        assert ((crop.alpha > 0) & (crop.alpha < 1)).any()  # anti-aliased edges
        inside = crop.rgb[crop.alpha > 0.99].astype(float)
        assert inside.std(axis=0).max() > 1.0  # shading varies across the shape


def test_coco_crops_cut_instances_by_their_masks(tmp_path):
    from rslos3d.imageio import write_png

    image = np.zeros((40, 60, 3), np.uint8)
    image[10:30, 20:40] = (255, 0, 0)
    write_png(tmp_path / "a.png", image)
    coco = {"images": [{"id": 1, "file_name": "a.png", "width": 60, "height": 40}],
            "annotations": [{"id": 5, "image_id": 1, "category_id": 1, "iscrowd": 0, "area": 400,
                             "bbox": [20, 10, 20, 20], "segmentation": [[20, 10, 40, 10, 40, 30, 20, 30]]}],
            "categories": [{"id": 1, "name": "box"}]}
    (tmp_path / "coco.json").write_text(json.dumps(coco))
    crops = coco_crops(tmp_path / "coco.json", min_area_px=10)
    assert len(crops) == 1
    crop = crops[0]
    assert abs(crop.rgb.shape[0] - 20) <= 1 and abs(crop.rgb.shape[1] - 20) <= 1
    assert (crop.rgb[crop.alpha > 0.99] == (255, 0, 0)).all()
    (tmp_path / "broken.json").write_text("{}")
    with pytest.raises(InputError, match="broken.json.*images"):
        coco_crops(tmp_path / "broken.json")


def test_split_by_frame_is_seeded_and_disjoint():
    train, val = split_by_frame(20, 0.2, seed=3)
    assert len(val) == 4 and len(train) == 16 and not set(train) & set(val)
    assert np.array_equal(split_by_frame(20, 0.2, seed=3)[1], val)
    assert len(split_by_frame(2, 0.2, seed=0)[1]) == 1


def _toy_set(count: int, seed: int) -> TrainingSet:
    """A blue 'arm' (a bar from the bottom edge to a gripper disk) on random clutter: learnable in seconds."""
    import cv2

    rng = np.random.default_rng(seed)
    images, robots, uvs = [], [], []
    for _ in range(count):
        image = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
        image = cv2.GaussianBlur(image, (7, 7), 0)
        robot = np.zeros((48, 64), np.uint8)
        tip = (int(rng.integers(16, 48)), int(rng.integers(8, 30)))
        cv2.line(robot, (32, 47), tip, 1, 7)
        cv2.circle(robot, tip, 6, 1, -1)
        image[robot > 0] = (30, 60, 220)
        images.append(image)
        robots.append(robot > 0)
        uvs.append(tip)
    return TrainingSet(np.stack(images), np.stack(robots), np.array(uvs, float), tuple(map(str, range(count))),
                       (64, 48))


def _toy_config(**changes) -> TrainConfig:
    base = dict(epochs=4, samples_per_epoch=48, batch_size=8, fcn_width=8, learning_rate=1e-2, max_minutes=None,
                device="cpu", augment=AugmentConfig(mode="all"))
    return TrainConfig(**{**base, **changes})


def test_training_learns_keeps_the_best_and_resumes_to_the_same_weights(tmp_path):
    torch.set_num_threads(1)
    train, val = _toy_set(24, 0), _toy_set(8, 1)
    backgrounds = [image for image in _toy_set(4, 2).images]
    crops = procedural_crops(10, np.random.default_rng(0), size_px=24)
    full = train_srn(train, val, backgrounds, crops, tmp_path / "full" / "srn.pt", _toy_config())
    assert full.epochs_run == 4 and full.best_val_iou > 0.6
    assert full.best_val_iou == max(h["val_iou"] for h in full.history)
    best, _ = read_checkpoint(tmp_path / "full" / "srn.pt")
    assert best.epoch == full.best_epoch and best.image_size == (64, 48)

    # A run killed after epoch 2 and rerun with the same settings ends with the uninterrupted run's weights.
    class Killed(Exception):
        pass

    def kill_after_two(stage, done, total, info):
        if stage == "epoch" and done == 2:
            raise Killed

    with pytest.raises(Killed):
        train_srn(train, val, backgrounds, crops, tmp_path / "cut" / "srn.pt", _toy_config(), kill_after_two)
    epochs_seen = []
    resumed = train_srn(train, val, backgrounds, crops, tmp_path / "cut" / "srn.pt", _toy_config(),
                        lambda stage, done, total, info: epochs_seen.append(done) if stage == "epoch" else None)
    assert epochs_seen == [3, 4] and resumed.epochs_run == 4 and resumed.history == full.history
    a = torch.load(tmp_path / "full" / "srn.pt.resume", weights_only=True)["state_dict"]
    b = torch.load(tmp_path / "cut" / "srn.pt.resume", weights_only=True)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    # Finished: a rerun does nothing and reports the same.
    again = train_srn(train, val, backgrounds, crops, tmp_path / "full" / "srn.pt", _toy_config())
    assert again.history == full.history
    # Stopped by its time limit, a run continues under a larger one (the limit is not part of the settings).
    stopped = train_srn(train, val, backgrounds, crops, tmp_path / "timed" / "srn.pt", _toy_config(max_minutes=1e-9))
    assert stopped.epochs_run == 1 and stopped.stopped_early
    continued = train_srn(train, val, backgrounds, crops, tmp_path / "timed" / "srn.pt", _toy_config())
    assert continued.epochs_run == 4 and continued.history == full.history


def test_mask_rcnn_option_trains_a_step_and_runs(tmp_path):
    torch.set_num_threads(2)
    train, val = _toy_set(2, 0), _toy_set(1, 1)
    config = _toy_config(model="maskrcnn", epochs=1, samples_per_epoch=2, batch_size=2,
                         augment=AugmentConfig(mode="orig"))
    summary = train_srn(train, val, [], [], tmp_path / "srn.pt", config)
    assert summary.epochs_run == 1
    checkpoint, _ = read_checkpoint(tmp_path / "srn.pt")
    assert checkpoint.kind == "maskrcnn"
    assert ArmSegmenter(checkpoint)(train.images[0]).shape == (48, 64)
    # A user's weights file: matching tensors are loaded, the rest keep their fresh values.
    torch.save(checkpoint.state_dict, tmp_path / "weights.pt")
    model = build_model("maskrcnn", (64, 48), weights_path=tmp_path / "weights.pt")
    key = "backbone.body.conv1.weight"
    assert torch.equal(model.state_dict()[key], checkpoint.state_dict[key])


def test_batches_made_in_the_background_thread_are_those_of_a_plain_loop():
    from rslos3d.srn.train import _augmented_batches, _uv

    train = _toy_set(6, 3)
    config = _toy_config()
    crops = procedural_crops(8, np.random.default_rng(1))
    backgrounds = [np.full((48, 64, 3), 90, np.uint8)]
    threaded = list(_augmented_batches(train, np.random.default_rng([0, 2]), backgrounds, crops, config, 5))
    rng = np.random.default_rng([0, 2])
    plain = []
    for _ in range(5):
        index = rng.integers(0, len(train), config.batch_size)
        plain.append([augment(train.images[i], train.robot[i], _uv(train.gripper_uv[i]), rng, backgrounds, crops,
                              config.augment) for i in index])
    assert len(threaded) == len(plain) == 5
    for a, b in zip(threaded, plain):
        assert len(a) == len(b) == config.batch_size
        assert all((x[0] == y[0]).all() and (x[1] == y[1]).all() for x, y in zip(a, b))
