"""No reading, no guess (``rslos3d.no_reading``): a pixel without depth is object only on positive evidence.

Feature tests on a drawn frame with known answers: a red object with readings on a grey wall, a stereo shadow band
(no reading, the wall's colour) beside a link next to it, a dark stripe without readings across the object, the
object's own rim without readings."""

from __future__ import annotations

import numpy as np
import pytest

from rslos3d.errors import ConfigError
from rslos3d.no_reading import NoReadingConfig, supported_without_reading

H, W = 240, 320
OBJECT = (slice(100, 160), slice(140, 200))
"""The object's pixels (60 x 60) in the drawn frame."""
LINK = (slice(40, 200), slice(60, 110))
"""A link of the robot, left of the object, nearer the camera."""
BAND = (slice(40, 200), slice(110, 122))
"""The second imager's shadow beside the link: wall seen by one imager only, no reading."""


def frame() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb (H, W, 3) uint8, depth_m (H, W) float32 NaN = no reading, robot (H, W) bool) of the drawn scene."""
    rng = np.random.default_rng(0)
    rgb = np.full((H, W, 3), 128, np.uint8) + rng.integers(0, 8, (H, W, 3), dtype=np.uint8)  # grey wall
    depth = np.full((H, W), 3.0, np.float32)
    rgb[OBJECT] = (200, 40, 30)
    depth[OBJECT] = 1.8
    rgb[LINK] = (240, 240, 235)
    depth[LINK] = 1.75
    robot = np.zeros((H, W), bool)
    robot[LINK] = True
    depth[BAND] = np.nan
    return rgb, depth, robot


def test_a_shadow_band_beside_a_link_is_not_object():
    rgb, depth, robot = frame()
    candidate = np.zeros((H, W), bool)
    candidate[OBJECT] = True
    candidate[BAND] = True  # GrabCut's smoothing (or growth through holes) carried the label into the band
    candidate[100:160, 122:140] = True  # and the wall between band and object, which has readings: not our business
    kept = supported_without_reading(candidate, depth, rgb, robot)
    assert kept[OBJECT].all()
    assert not kept[BAND].any()
    assert kept[100:160, 122:140].all()  # pixels with a reading are never this rule's to take


def test_a_dark_stripe_without_readings_inside_the_object_stays_object():
    rgb, depth, robot = frame()
    stripe = (slice(120, 124), slice(140, 200))  # 8 px at 640 wide: within outline_close_px
    rgb[stripe] = (190, 35, 25)  # the object's colour, no reading (specular)
    depth[stripe] = np.nan
    candidate = np.zeros((H, W), bool)
    candidate[OBJECT] = True
    kept = supported_without_reading(candidate, depth, rgb, robot)
    assert kept[stripe].all()


def test_a_hole_of_the_background_colour_inside_the_outline_is_not_object():
    rgb, depth, robot = frame()
    hole = (slice(125, 135), slice(165, 175))
    rgb[hole] = 128  # the wall seen through a hole the object's readings enclose, no reading
    depth[hole] = np.nan
    candidate = np.zeros((H, W), bool)
    candidate[OBJECT] = True
    kept = supported_without_reading(candidate, depth, rgb, robot)
    assert not kept[hole].any()
    assert kept[OBJECT].sum() == 60 * 60 - 100


def test_the_objects_own_rim_without_readings_stays_object():
    rgb, depth, robot = frame()
    rim = np.zeros((H, W), bool)
    rim[98:162, 138:202] = True
    rim[OBJECT] = False
    rgb[rim] = (200, 40, 30)  # the object is 2 px larger than its readings: its rim lost them at the depth edge
    depth[rim] = np.nan
    candidate = np.zeros((H, W), bool)
    candidate[98:162, 138:202] = True
    kept = supported_without_reading(candidate, depth, rgb, robot)
    corners = rim & np.isin(np.arange(H), (98, 99, 160, 161))[:, None] & np.isin(np.arange(W), (138, 139, 200, 201))
    assert kept[rim & ~corners].all()  # a square's corners lie 2.8 px from its readings: beyond the rim
    rgb[rim] = 128  # the same rim of the wall's colour: the sensor's shadow, not the object
    assert not supported_without_reading(candidate, depth, rgb, robot)[rim].any()


def test_pixels_the_model_covers_stay_object_without_any_reading():
    rgb, depth, robot = frame()
    depth[OBJECT] = np.nan  # a dark object no view reads
    candidate = np.zeros((H, W), bool)
    candidate[OBJECT] = True
    assert not supported_without_reading(candidate, depth, rgb, robot).any()  # pass 1: no evidence at all
    covered = np.zeros((H, W), bool)
    covered[100:160, 140:170] = True  # pass 2: the model rendered at the pose covers half of it
    kept = supported_without_reading(candidate, depth, rgb, robot, covered=covered)
    assert np.array_equal(kept, candidate & covered)


def test_a_small_object_with_few_readings_keeps_its_outline_without_a_colour_model():
    rgb, depth, robot = frame()
    depth[OBJECT] = np.nan
    small = (slice(128, 133), slice(168, 173))  # 25 px 2 m away, 9 of them with a reading
    depth[129:132, 169:172] = 1.8
    candidate = np.zeros((H, W), bool)
    candidate[small] = True
    kept = supported_without_reading(candidate, depth, rgb, robot)
    assert kept[small].all()


def test_the_rule_switched_off_keeps_every_candidate():
    rgb, depth, robot = frame()
    candidate = np.zeros((H, W), bool)
    candidate[BAND] = True
    candidate[OBJECT] = True
    assert np.array_equal(supported_without_reading(candidate, depth, rgb, robot, NoReadingConfig(enabled=False)),
                          candidate)


@pytest.mark.parametrize("field, value", [("outline_close_px", -1), ("colour_odds", 0.0), ("outline_band_px", -0.5),
                                          ("background_ring_px", 1.5)])
def test_bad_settings_are_refused_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        NoReadingConfig(**{field: value})
