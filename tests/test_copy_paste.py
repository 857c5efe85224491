"""Detector training samples: crops keep an instance, pasting takes covered pixels, boxes follow masks."""

from __future__ import annotations

import numpy as np
import pytest

from rslos3d.copy_paste import CopyPasteConfig, Instance, boxes_of, crop_window, cut_instances, paste, training_sample
from rslos3d.errors import ConfigError


def _frame(height: int = 120, width: int = 160) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A grey frame with a red 20x30 block (label 1) and a green 10x10 block (label 2)."""
    rgb = np.full((height, width, 3), 90, np.uint8)
    masks = np.zeros((2, height, width), bool)
    masks[0, 40:60, 100:130] = True
    masks[1, 10:20, 10:20] = True
    rgb[masks[0]] = (220, 30, 30)
    rgb[masks[1]] = (30, 220, 30)
    return rgb, masks, np.array([1, 2])


def test_boxes_are_the_masks_extent_with_exclusive_ends():
    _, masks, _ = _frame()
    assert boxes_of(masks).tolist() == [[100, 40, 130, 60], [10, 10, 20, 20]]
    assert boxes_of(np.zeros((1, 5, 5), bool)).tolist() == [[0, 0, 0, 0]]


def test_crop_window_holds_the_drawn_instance_centre_and_stays_in_the_frame():
    rng = np.random.default_rng(0)
    boxes = np.array([[100, 40, 130, 60]], np.float32)
    for _ in range(50):
        top, left, bottom, right = crop_window((120, 160), boxes, 64, rng)
        assert (bottom - top, right - left) == (64, 64)
        assert 0 <= top and bottom <= 120 and 0 <= left and right <= 160
        assert top <= 50 < bottom and left <= 115 < right
    assert crop_window((50, 40), boxes[:0], 64, rng) == (0, 0, 50, 40)  # clipped to a frame smaller than the crop


def test_paste_covers_the_others_and_appends_the_instance():
    rgb, masks, labels = _frame()
    blob = Instance(np.full((30, 30, 3), 255, np.uint8), np.ones((30, 30), bool), 3)
    rng = np.random.default_rng(1)
    out, new_masks, new_labels = paste(rgb, masks, labels, blob, 1.0, False, rng)
    assert new_labels.tolist() == [1, 2, 3] and new_masks.shape == (3, 120, 160)
    assert new_masks[2].sum() == 900 and (out[new_masks[2]] == 255).all()
    assert not (new_masks[:2] & new_masks[2]).any()  # covered pixels left the instances under it
    untouched = ~new_masks[2]
    assert (out[untouched] == rgb[untouched]).all() and (rgb[masks[0]] == (220, 30, 30)).all()  # input unchanged
    too_big = Instance(np.zeros((200, 10, 3), np.uint8), np.ones((200, 10), bool), 3)
    assert paste(rgb, masks, labels, too_big, 1.0, False, rng)[1] is masks


def test_training_sample_crops_pastes_and_drops_instances_mostly_covered_or_cut():
    rgb, masks, labels = _frame()
    bank = cut_instances(rgb, masks, labels)
    assert [(i.rgb.shape, i.label) for i in bank] == [((20, 30, 3), 1), ((10, 10, 3), 2)]
    config = CopyPasteConfig(crop_px=64, paste_max=4)
    rng = np.random.default_rng(2)
    pasted = 0
    for _ in range(40):
        image, m, out_labels, b = training_sample(rgb, masks, labels, bank, config, rng)
        assert image.shape == (64, 64, 3) and m.shape[1:] == (64, 64) and len(m) == len(out_labels) == len(b)
        assert (b == boxes_of(m)).all() and all(mask.any() for mask in m)
        assert ((b[:, 2] - b[:, 0]) >= config.min_box_px).all()
        pasted += max(len(out_labels) - 2, 0)
    assert pasted > 0
    # an instance left with a sliver after cropping loses its label
    sliver = CopyPasteConfig(crop_px=16, min_visible_fraction=0.9)
    for _ in range(20):
        _, m, out_labels, _ = training_sample(rgb, masks, labels, [], sliver, rng)
        assert all(mask.sum() >= 0.9 * masks[label - 1].sum() for mask, label in zip(m, out_labels))


def test_training_sample_without_crop_or_paste_returns_the_frame():
    rgb, masks, labels = _frame()
    image, m, out_labels, b = training_sample(rgb, masks, labels, [], CopyPasteConfig(), np.random.default_rng(0))
    assert (image == rgb).all() and (m == masks).all() and out_labels.tolist() == [1, 2]
    assert not CopyPasteConfig().active and CopyPasteConfig(paste_max=1).active


@pytest.mark.parametrize("field, value, expected", [
    ("crop_px", 4, "an integer >= 16"),
    ("crop_px", 64.0, "an integer >= 16"),
    ("paste_max", -1, "an integer >= 0"),
    ("paste_scale_range", (2.0, 1.0), "a pair (low, high) of finite numbers with 0 < low <= high"),
    ("paste_scale_range", (0.5, float("inf")), "a pair (low, high) of finite numbers with 0 < low <= high"),
    ("paste_scale_range", (1.0,), "a pair (low, high) of finite numbers with 0 < low <= high"),
    ("min_visible_fraction", 1.5, "a finite number in [0, 1]"),
])
def test_config_refuses_bad_values_naming_the_field(field, value, expected):
    with pytest.raises(ConfigError) as error:
        CopyPasteConfig(**{field: value})
    assert str(error.value) == f"CopyPasteConfig: field '{field}': expected {expected}, got {value!r}"


def test_config_edge_values_stay_valid():
    assert CopyPasteConfig(crop_px=16, paste_scale_range=(1.0, 1.0), min_visible_fraction=0.0).active
    assert not CopyPasteConfig(crop_px=None, paste_max=0, min_visible_fraction=1.0).active
    CopyPasteConfig(paste_scale_range=[0.5, 2])  # a list, an int bound: as before


def test_a_frame_without_instances_gets_a_crop_and_pastes():
    rgb, masks, labels = _frame()
    bank = cut_instances(rgb, masks, labels)
    rng = np.random.default_rng(3)
    for _ in range(10):
        image, m, out_labels, b = training_sample(rgb, masks[:0], labels[:0], bank,
                                                  CopyPasteConfig(crop_px=64, paste_max=2), rng)
        assert image.shape == (64, 64, 3) and m.shape[1:] == (64, 64) and len(m) == len(out_labels) == len(b)
    image, m, out_labels, b = training_sample(rgb, masks[:0], labels[:0], [], CopyPasteConfig(crop_px=64), rng)
    assert m.shape == (0, 64, 64) and b.shape == (0, 4)
