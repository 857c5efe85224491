"""Bag import's pure steps on hand-made messages: sampling, synchronisation plans, image decoding, CameraInfo, tf,
topic presets."""

from __future__ import annotations

import numpy as np
import pytest
from bag_writing import HSR, HSR_RECT, MS, OPTICAL, Bag, rot

from rslos3d.bag import (
    IMAGE_TYPE,
    FrameDropped,
    StampIndex,
    SyncConfig,
    TfEdge,
    camera_from_info,
    camera_info_data,
    decode_depth_raw,
    decode_rgb,
    mount_from_tf,
    plan_frames,
    resolve_topics,
    sample_at,
)
from rslos3d.errors import InputError
from rslos3d.transforms import make_T


# --------------------------------------------------------------------------- units: sampling
def test_sample_at_takes_the_newest_message_at_or_before_within_the_age():
    index = StampIndex.from_stamps([300, 100, 200, 200])  # bag order; two messages share stamp 200
    assert index.latest(99) is None
    assert index.latest(100) == (1, 0)
    assert index.latest(250) == (3, 50)   # the later of the equal stamps
    assert index.latest(10**6) == (0, 10**6 - 300)
    assert sample_at(index, 350, 50e-9, "rgb", "image") == (0, None)   # age == max age is kept
    assert sample_at(index, 351, 50e-9, "rgb", "image") == (
        None, "rgb: the newest image at or before the depth stamp is 0.000 s older (max age 0.000 s)")
    assert sample_at(index, 50, 1.0, "rgb", "image") == (None, "rgb: no image at or before the depth stamp")


def test_plan_frames_drops_duplicates_and_keeps_joints_exact():
    from rslos3d.bag import JointSeries

    rgb = StampIndex.from_stamps([0, 10 * MS, 20 * MS])
    joints = {"a": JointSeries(StampIndex.from_stamps([0, 15 * MS]), np.array([0.5, 1.25])),
              "b": JointSeries(StampIndex.from_stamps([5 * MS]), np.array([np.nan]))}
    plans = plan_frames([10 * MS, 10 * MS, 16 * MS, 3 * MS], rgb, joints, SyncConfig())
    assert [(p.id, p.rgb_index, p.reason) for p in plans] == [
        ("000000", None, "joints: the b reading at or before the depth stamp is nan"),
        ("000001", None, "duplicate: the same depth stamp as frame 000000"),
        ("000002", None, "joints: the b reading at or before the depth stamp is nan"),
        ("000003", None, "joints: no b reading at or before the depth stamp"),
    ]
    plans = plan_frames([16 * MS], rgb, {"a": joints["a"]}, SyncConfig())
    assert (plans[0].rgb_index, dict(plans[0].joints), plans[0].reason) == (1, {"a": 1.25}, None)


# --------------------------------------------------------------------------- units: decoding
def _image(encoding: str, pixels: np.ndarray, step_pad: int = 0, bigendian: bool = False):
    bag = Bag("sqlite3")
    bag.image("/x", 0, pixels, encoding, step_pad=step_pad, bigendian=bigendian)
    return bag.items[0][3]


def test_decode_rgb_reads_every_supported_encoding_and_row_padding():
    rgb = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    alpha = np.full((5, 7, 1), 9, np.uint8)
    cases = {"rgb8": rgb, "bgr8": rgb[:, :, ::-1], "rgba8": np.dstack([rgb, alpha]),
             "bgra8": np.dstack([rgb[:, :, ::-1], alpha])}
    for encoding, pixels in cases.items():
        decoded = decode_rgb(_image(encoding, np.ascontiguousarray(pixels), step_pad=3), IMAGE_TYPE)
        assert decoded.dtype == np.uint8 and np.array_equal(decoded, rgb), encoding
    gray = rgb[:, :, 0].copy()
    assert np.array_equal(decode_rgb(_image("mono8", gray), IMAGE_TYPE), np.dstack([gray] * 3))
    with pytest.raises(FrameDropped, match=r"^rgb: unsupported encoding 'yuv422' \(expected one of rgb8, bgr8"):
        decode_rgb(_image("yuv422", rgb[:, :, :2].copy()), IMAGE_TYPE)
    short = _image("rgb8", rgb)
    short.data = short.data[:-1]
    with pytest.raises(FrameDropped, match=r"^rgb: 104 bytes for a 7x5 rgb8 image with step 21 \(expected step >= 21 "
                                           r"and 105 bytes\)$"):
        decode_rgb(short, IMAGE_TYPE)


def test_decode_depth_converts_units_endianness_and_no_readings():
    depth_mm = np.array([[0, 1, 1234], [65535, 400, 7]], dtype=np.uint16)
    assert np.array_equal(decode_depth_raw(_image("16UC1", depth_mm.astype(">u2"), bigendian=True), IMAGE_TYPE, 0.001),
                          depth_mm)
    assert np.array_equal(decode_depth_raw(_image("16UC1", depth_mm, step_pad=2), IMAGE_TYPE, 0.0001),
                          [[0, 10, 12340], [0, 4000, 70]])  # 65.535 m does not fit in 0.1 mm units
    depth_m = np.array([[np.nan, 0.0, -1.0], [np.inf, 1.2344, 0.0015]], dtype=np.float32)
    assert np.array_equal(decode_depth_raw(_image("32FC1", depth_m), IMAGE_TYPE, 0.001), [[0, 0, 0], [0, 1234, 2]])
    with pytest.raises(FrameDropped, match=r"^depth: unsupported encoding '8UC1'"):
        decode_depth_raw(_image("8UC1", depth_mm.astype(np.uint8)), IMAGE_TYPE, 0.001)


# --------------------------------------------------------------------------- units: CameraInfo and tf
def _info(fmt: str, K, D, P, model="plumb_bob"):
    bag = Bag(fmt)
    camera = type("C", (), {"K": np.asarray(K, float), "width": 64, "height": 48})
    bag.info("/i", 0, camera, np.asarray(P, float))
    message = bag.items[0][3]
    setattr(message, "D" if bag.ros1 else "d", np.asarray(D, float))
    message.distortion_model = model
    return camera_info_data(message)


@pytest.mark.parametrize("fmt", ["sqlite3", "ros1"])
def test_camera_from_info_uses_P_for_rectified_and_K_D_for_raw_images(fmt):
    K = [[50.0, 0, 31.5], [0, 51.0, 23.5], [0, 0, 1]]
    P = [[48.0, 0, 30.0, 0], [0, 49.0, 22.0, 0], [0, 0, 1, 0]]
    D = [0.1, -0.2, 0.001, 0.002, 0.03]
    info = _info(fmt, K, D, P)
    assert info.frame_id == OPTICAL and (info.width, info.height) == (64, 48)
    rectified, notes = camera_from_info(info, True, "base", np.eye(4), "bag (/i)")
    assert rectified.K.tolist() == [row[:3] for row in P] and rectified.distortion.tolist() == [0] * 5 and notes == ()
    raw, _ = camera_from_info(info, False, "base", np.eye(4), "bag (/i)")
    assert raw.K.tolist() == K and raw.distortion.tolist() == D
    with pytest.raises(InputError, match=r"^bag \(/i\): field 'distortion_model': expected plumb_bob or "
                                         r"rational_polynomial .*, got 'equidistant' with 4 coefficients$"):
        camera_from_info(_info(fmt, K, D[:4], P, "equidistant"), False, "base", np.eye(4), "bag (/i)")


def test_mount_from_tf_stops_at_the_nearest_urdf_link_and_names_a_broken_chain():
    T_a_b = make_T(rot("x", 0.5), [1, 2, 3])
    T_b_c = make_T(rot("z", -1.0), [0.1, 0, 0])
    edges = {"b": TfEdge("a", "b", T_a_b, True), "c": TfEdge("b", "c", T_b_c, True)}
    mount = mount_from_tf("c", edges, {"a", "root"}, SyncConfig())
    assert mount.link == "a" and mount.chain == ("c", "b", "a")
    assert np.abs(mount.T_link_camera - T_a_b @ T_b_c).max() < 1e-15
    assert mount_from_tf("a", edges, {"a"}, SyncConfig()).T_link_camera.tolist() == np.eye(4).tolist()
    with pytest.raises(InputError, match=r"the chain c -> b -> a ends there; tf frames: a, b, c$"):
        mount_from_tf("c", edges, {"a"}, SyncConfig(), mount_link="root", source="bag")


def test_resolve_topics_detects_presets_and_applies_overrides():
    available = {t: ("x", 1) for t in HSR.values()}
    topics, name = resolve_topics("bag", available)
    assert name == "hsr" and (topics.rgb, topics.depth, topics.info, topics.joints) == tuple(HSR.values())
    assert topics.rectified  # image_rect_color
    topics, name = resolve_topics("bag", available, "realsense", {"rgb": "/camera/color/image_raw/compressed"})
    assert name == "realsense" and topics.rgb == "/camera/color/image_raw/compressed" and not topics.rectified
    assert topics.depth == "/camera/aligned_depth_to_color/image_raw"  # the first candidate when none is present
    assert resolve_topics("bag", {}, None, dict(HSR_RECT))[0].depth == HSR_RECT["depth"]
