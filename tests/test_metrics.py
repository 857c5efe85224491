"""Label metrics against hand-computed small masks: region IoU, boundary IoU (Cheng et al. 2021), boundary F."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rslos3d.contract import LABEL_IGNORE, LABEL_OBJECT
from rslos3d.metrics import (
    boundary_band,
    boundary_fscore,
    boundary_iou,
    boundary_width_px,
    class_scores,
    mean_scores,
    outline,
)
from rslos3d.testing import random_box_mask


def _square(shape, v0, u0, size):
    mask = np.zeros(shape, bool)
    mask[v0:v0 + size, u0:u0 + size] = True
    return mask


def _reference_band(mask: np.ndarray, width_px: int) -> np.ndarray:
    """boundary-iou-api's ``mask_to_boundary``: 1 px zero pad, 3x3 erosion ``width_px`` times, mask minus that."""
    padded = cv2.copyMakeBorder(mask.astype(np.uint8), 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    eroded = cv2.erode(padded, np.ones((3, 3), np.uint8), iterations=width_px)[1:-1, 1:-1]
    return mask & ~eroded.astype(bool)


def test_the_band_width_is_two_percent_of_the_diagonal():
    assert boundary_width_px((480, 640)) == 16
    assert boundary_width_px((720, 1280)) == 29
    assert boundary_width_px((20, 20)) == 1  # never below 1 px


def test_a_square_shifted_by_one_pixel():
    """A 10 px square (rows and columns 10-19) and the same shifted right by 1 px. Band 2 px: each band is the square
    less its 6x6 core, 64 px; both bands hold the 90 shared pixels but the truth's core (36) and the column of the
    shifted core beyond it (6): 48; either, 64 + 64 - 48 = 80. Region IoU 90 / 110."""
    truth, shifted = _square((30, 30), 10, 10, 10), _square((30, 30), 10, 11, 10)
    band_truth = boundary_band(truth, 2)
    assert band_truth.sum() == 64
    assert not band_truth[12:18, 12:18].any() and band_truth[10, 10:20].all()
    both = boundary_band(truth, 2) & boundary_band(shifted, 2)
    either = boundary_band(truth, 2) | boundary_band(shifted, 2)
    assert both.sum() == 48 and either.sum() == 80
    assert boundary_iou(shifted, truth, width_px=2) == pytest.approx(48 / 80)
    scores = class_scores(np.where(shifted, LABEL_OBJECT, 0).astype(np.uint8),
                          np.where(truth, LABEL_OBJECT, 0).astype(np.uint8), (LABEL_OBJECT,))
    assert scores["iou"] == pytest.approx(90 / 110)
    # At 30x30 the band is 1 px (2 % of the 42 px diagonal): rings of 36 px sharing the 90 px less the truth's 8x8
    # core and the shifted core's last column (8): 18 of 54.
    assert scores["boundary_iou"] == pytest.approx(18 / 54)
    # The F tolerance at 30x30 is 0.1 px: only coincident outline pixels match, the top and bottom rows' shared 9 + 9
    # of each 36 px outline: precision = recall = 0.5. With 1 px of tolerance every outline pixel matches.
    assert scores["boundary_f"] == pytest.approx(0.5)
    assert boundary_fscore(shifted, truth, tolerance_px=1.0) == pytest.approx(1.0)


def test_a_thin_bar_lost_costs_the_boundary_more_than_the_region():
    """A 40x40 square with a 2 px wide, 30 px long handle: a label without the handle keeps 1600 / 1660 of the
    region (IoU 0.964). Band 3 px (2 % of the 141 px diagonal): the label's is the square's 444 px ring, the truth's
    that and the handle's 60 px: 444 / 504. Outlines (tolerance 0.35 px: exact): the label's 156 px ring, the
    truth's that less the 2 px the handle joins, plus the handle's 60: F = 2 x 154 / (156 + 214)."""
    truth = _square((100, 100), 30, 10, 40)
    truth[49:51, 50:80] = True  # the handle
    label = _square((100, 100), 30, 10, 40)
    scores = class_scores(label.astype(np.uint8) * LABEL_OBJECT, truth.astype(np.uint8) * LABEL_OBJECT,
                          (LABEL_OBJECT,))
    assert scores["iou"] == pytest.approx(1600 / 1660)
    assert scores["boundary_iou"] == pytest.approx(444 / 504)
    assert scores["boundary_f"] == pytest.approx(2 * 154 / (156 + 214))


@pytest.mark.parametrize("seed", range(3))
def test_the_band_in_the_masks_box_is_the_reference_band(seed):
    """``boundary_band`` crops to the mask's box: the reference implementation's band on the whole frame, for masks
    at the edges and corners, several parts and none."""
    rng = np.random.default_rng(seed)
    for _ in range(100):
        mask = random_box_mask(rng, (48, 80), 30, 40)
        width = int(rng.integers(1, 12))
        np.testing.assert_array_equal(boundary_band(mask, width), _reference_band(mask, width))


def test_outlines_and_ignored_pixels():
    """The outline is 4-connected inner pixels, the image's edge none; ignored pixels leave both bands and
    outlines; identical masks score 1, a missing prediction 0."""
    square = _square((20, 20), 0, 0, 5)  # in the corner: its outline is only the two inner sides
    assert outline(square).sum() == 9
    truth = _square((40, 40), 10, 10, 12)
    gt = np.where(truth, LABEL_OBJECT, 0).astype(np.uint8)
    assert class_scores(gt, gt, (LABEL_OBJECT,))["boundary_iou"] == 1.0
    assert class_scores(gt, gt, (LABEL_OBJECT,))["boundary_f"] == 1.0
    nothing = class_scores(np.zeros_like(gt), gt, (LABEL_OBJECT,))
    assert nothing["boundary_iou"] == 0.0 and nothing["boundary_f"] == 0.0
    # A wrong left edge under an ignore strip is not scored.
    wrong = truth.copy()
    wrong[10:22, 10:13] = False
    ignored = gt.copy()
    ignored[:, 8:15] = LABEL_IGNORE
    scored = class_scores(np.where(wrong, LABEL_OBJECT, 0).astype(np.uint8), ignored, (LABEL_OBJECT,))
    assert scored["boundary_f"] == 1.0 and scored["iou"] == 1.0
    assert mean_scores([{"object": scored}, {"object": nothing}])["object"]["boundary_f"] == 0.5
