"""A bounded fuzz of the readers (sweep, camera, ROS CameraInfo, images, URDF, bags): malformed and damaged files let
nothing but ``InputError`` (naming the file and the field) out, and what they accept is valid.

The fuzz is derandomized (the same examples on every run) and bounded by ``FUZZ``: ``FUZZ_EXAMPLES`` per reader.
"""

from __future__ import annotations

import copy
import json
import math
import shutil
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rslos3d.camera import DISTORTION_LENGTHS, Camera, read_camera, read_ros_camera_info
from rslos3d.errors import InputError
from rslos3d.imageio import MAX_IMAGE_PIXELS, read_depth_raw, read_json, read_label, read_rgb
from rslos3d.sweep import FRAME_ID_PATTERN, SWEEP_KINDS, Sweep, read_sweep

FUZZ_EXAMPLES = 2000
"""Generated cases per reader (the bad-input issue asks for >= 2,000 with a fixed seed, within CI's time)."""
FUZZ = settings(max_examples=FUZZ_EXAMPLES, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])
"""The bounded fuzz run: the same examples per reader on every machine (derandomized, no example database)."""

K = [[50.0, 0.0, 31.5], [0.0, 50.0, 23.5], [0.0, 0.0, 1.0]]


def _camera_doc() -> dict:
    return {"format": "rslos3d.camera/1", "width": 64, "height": 48, "K": K, "distortion": [0, 0, 0, 0, 0],
            "depth_unit_m": 0.001, "mount": {"link": "base", "T_link_camera": np.eye(4).tolist()}}


def _sweep_doc(camera: object) -> dict:
    return {"format": "rslos3d.sweep/1", "kind": "object", "object": "mug",
            "robot": {"urdf": "robot.urdf", "gripper_link": "tip"}, "camera": camera,
            "frames": [{"id": "000000", "stamp_s": 0.0, "joints": {"shoulder": 0.1}},
                       {"id": "000001", "stamp_s": 0.1, "joints": {"shoulder": 0.2, "elbow": -0.3}, "note": "x"}]}


ROS1_DOC = {"image_width": 64, "image_height": 48, "camera_name": "head",
            "camera_matrix": {"rows": 3, "cols": 3, "data": [50.0, 0, 31.5, 0, 50.0, 23.5, 0, 0, 1]},
            "distortion_model": "plumb_bob",
            "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.1, 0, 0, 0, 0]}}
ROS2_DOC = {"header": {"frame_id": "head"}, "height": 48, "width": 64, "distortion_model": "plumb_bob",
            "d": [0.0] * 5, "k": [50.0, 0, 31.5, 0, 50.0, 23.5, 0, 0, 1], "r": [1.0, 0, 0, 0, 1, 0, 0, 0, 1]}

_numbers = st.one_of(st.integers(-10, 10), st.floats(allow_nan=True, allow_infinity=True),
                     st.sampled_from([0, -1, -640, 2 ** 63, 10 ** 400, -(10 ** 400), 1e308]))
_matrices = st.tuples(st.integers(0, 5), st.integers(0, 5)).flatmap(
    lambda shape: st.lists(st.lists(_numbers, min_size=shape[1], max_size=shape[1]),
                           min_size=shape[0], max_size=shape[0]))
_scalars = st.one_of(st.none(), st.booleans(), _numbers, st.text(max_size=10),
                     st.sampled_from(["", ".", "..", "../x", "000000\n", "a\x00b", "arm", "object", "cam.json",
                                      "rslos3d.sweep/1", "rslos3d.camera/1", "x" * 300]))
JSON_VALUES = st.recursive(st.one_of(_scalars, _matrices),
                           lambda inner: (st.lists(inner, max_size=3)
                                          | st.dictionaries(st.text(max_size=6), inner, max_size=3)),
                           max_leaves=8)
"""Wrong types for any field: null, bools, numbers out of range or non-finite, odd strings, matrices of any shape."""


def _is_matrix(value) -> bool:
    """A list of numbers or of lists of numbers (K, distortion, T_link_camera, ROS data arrays)."""
    return isinstance(value, list) and all(isinstance(v, (int, float)) or _is_matrix(v) for v in value) and bool(value)


def _paths(value, prefix=()) -> tuple[list[tuple], list[tuple]]:
    """(paths of every field and list item, paths of every matrix entry) in a JSON document.

    Matrix entries are kept apart so that a 4x4 matrix does not draw 20 times the mutations of a frame id."""
    fields, entries = [], []
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        path = prefix + (key,)
        (entries if _is_matrix(value) else fields).append(path)
        inner_fields, inner_entries = _paths(item, path)
        (entries if _is_matrix(value) else fields).extend(inner_fields)
        entries.extend(inner_entries)
    return fields, entries


@st.composite
def malformed_documents(draw, base: dict) -> object:
    """``base`` with a field (mostly one, at times 2 or 3) replaced by another value, deleted or joined by an
    extra one, a matrix entry changed, or the whole document replaced."""
    document = copy.deepcopy(base)
    for _ in range(draw(st.sampled_from([1, 1, 1, 2, 3]))):
        fields, entries = _paths(document)
        operations = (["replace"] * 4 + ["delete", "extra", "whole"]) * bool(fields) + ["entry"] * 2 * bool(entries)
        operation = draw(st.sampled_from(operations)) if fields or entries else "whole"
        if operation == "whole":
            document = draw(JSON_VALUES)
            if not isinstance(document, (dict, list)):
                break
            continue
        path = draw(st.sampled_from(entries if operation == "entry" else fields))
        parent = document
        for key in path[:-1]:
            parent = parent[key]
        if operation in ("replace", "entry"):
            parent[path[-1]] = draw(_numbers if operation == "entry" else JSON_VALUES)
        elif operation == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(st.text(max_size=8))] = draw(JSON_VALUES)
        else:
            parent.append(draw(JSON_VALUES))
    return document


@st.composite
def encoded(draw, documents, dump=lambda d: json.dumps(d)) -> bytes:
    """A document's bytes as written, or cut short, or with bytes that are not UTF-8 spliced in."""
    data = dump(draw(documents)).encode("utf-8")
    how = draw(st.sampled_from(["whole"] * 6 + ["truncated", "not utf-8"]))
    cut = draw(st.integers(0, max(len(data) - 1, 0)))
    if how == "truncated":
        return data[:cut]
    if how == "not utf-8":
        return data[:cut] + draw(st.sampled_from([b"\xff", b"\xc3\x28", b"\xed\xa0\x80", b"\x80\x80"])) + data[cut:]
    return data


#: Documents no mutation above makes: what a hand-written or a broken writer's file can also hold.
RAW_JSON = [b"", b"\xef\xbb\xbf{}", b"[" * 100_000 + b"]" * 100_000, b'{"a": ' + b"1" * 5000 + b"}", b"null",
            b'{"format": NaN}', b"\x00\x00\x00", "{\"format\": \"é\"}".encode("latin-1")]


def _parses_to_object(data: bytes) -> bool:
    try:
        return isinstance(json.loads(data.decode("utf-8")), dict)
    except (ValueError, RecursionError):
        return False


def _only_input_errors(read, files: tuple[Path, ...], names_a_field: bool):
    """``read()``'s result, or None after an ``InputError`` that names one of ``files`` (and a field when
    ``names_a_field``); any other exception fails the test (hypothesis then shows the example)."""
    try:
        return read()
    except InputError as error:
        assert error.source is not None and any(str(f) in error.source for f in files), str(error)
        assert str(error).startswith(f"{error.source}: "), str(error)
        if names_a_field:
            assert error.field, f"no field named in: {error}"
        return None


def _assert_valid_camera(camera: Camera) -> None:
    for size in camera.size:
        assert type(size) is int and size > 0
    assert camera.K.shape == (3, 3) and np.isfinite(camera.K).all() and camera.fx > 0 and camera.fy > 0
    assert camera.distortion.size in DISTORTION_LENGTHS and np.isfinite(camera.distortion).all()
    assert math.isfinite(camera.depth_unit_m) and camera.depth_unit_m > 0
    assert isinstance(camera.mount_link, str) and camera.mount_link
    T = camera.T_link_camera
    assert T.shape == (4, 4) and np.isfinite(T).all() and np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-4)


def _assert_valid_sweep(sweep: Sweep) -> None:
    assert sweep.kind in SWEEP_KINDS
    if sweep.kind == "object":
        assert isinstance(sweep.object, str) and sweep.object
    ids = [f.id for f in sweep.frames]
    assert len(set(ids)) == len(ids) and all(FRAME_ID_PATTERN.fullmatch(i) for i in ids)
    for frame in sweep.frames:
        assert type(frame.stamp_s) is float
        assert all(isinstance(k, str) and type(v) is float for k, v in frame.joints.items())
    assert sweep.robot.urdf.is_absolute() and not sweep.robot.urdf.is_dir()
    assert isinstance(sweep.robot.gripper_link, str)
    _assert_valid_camera(sweep.camera)


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory) -> Path:
    """A sweep folder the fuzz examples overwrite (hypothesis runs many examples per test call)."""
    folder = tmp_path_factory.mktemp("fuzz") / "sweep"
    folder.mkdir()
    (folder / "cam.json").write_text(json.dumps(_camera_doc()))
    return folder


@FUZZ
@given(data=st.one_of(encoded(malformed_documents(_sweep_doc("cam.json"))),
                      encoded(malformed_documents(_sweep_doc(_camera_doc()))), st.sampled_from(RAW_JSON)))
def test_fuzz_sweep_reader(fuzz_dir, data):
    (fuzz_dir / "sweep.json").write_bytes(data)
    sweep = _only_input_errors(lambda: read_sweep(fuzz_dir), (fuzz_dir / "sweep.json", fuzz_dir / "cam.json"),
                               _parses_to_object(data))
    if sweep is not None:
        _assert_valid_sweep(sweep)


@FUZZ
@given(data=st.one_of(encoded(malformed_documents(_camera_doc())), st.sampled_from(RAW_JSON)))
def test_fuzz_camera_reader(fuzz_dir, data):
    path = fuzz_dir / "fuzzed_camera.json"
    path.write_bytes(data)
    camera = _only_input_errors(lambda: read_camera(path), (path,), _parses_to_object(data))
    if camera is not None:
        _assert_valid_camera(camera)


#: YAML only a hand or another tool writes: bad syntax, tags, anchors, dates, yes/no booleans, deep nesting.
RAW_YAML = [b"", b"k: [1, 2", b"!!python/object/apply:os.system [echo]", b"k: *nowhere", b"- [" * 3000,
            b"width: yes\nheight: 48\nk: [50, 0, 31.5, 0, 50, 23.5, 0, 0, 1]", b"k: 2001-12-14\nwidth: 64\nheight: 48",
            b"image_width: 64\nimage_height: 48\ncamera_matrix: {data: [50, 0, 31.5, 0, 50, 23.5, 0, 0]}",
            b"k: [50, 0, 31.5, 0, 50, 23.5, 0, 0, 1]\nwidth: 64\nheight: 48\nd: [1, 2, 3]",
            b"k: !!binary aGVsbG8=\nwidth: 64\nheight: 48", b"\tk: [1]", b"? [a, b]\n: c", b"\xff\xfe"]


def _parses_to_mapping(data: bytes) -> bool:
    try:
        return isinstance(yaml.safe_load(data.decode("utf-8")), dict)
    except (ValueError, yaml.YAMLError, RecursionError):
        return False


@FUZZ
@given(data=st.one_of(encoded(malformed_documents(ROS1_DOC), yaml.safe_dump), encoded(malformed_documents(ROS2_DOC),
                      yaml.safe_dump), st.sampled_from(RAW_YAML)))
def test_fuzz_ros_camera_info_reader(fuzz_dir, data):
    path = fuzz_dir / "camera_info.yaml"
    path.write_bytes(data)
    camera = _only_input_errors(lambda: read_ros_camera_info(path, "head_link"), (path,), _parses_to_mapping(data))
    if camera is not None:
        _assert_valid_camera(camera)


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _png_claiming(width: int, height: int) -> bytes:
    """A PNG whose IHDR (valid CRC) claims ``width`` x ``height`` 8-bit grey pixels, with one tiny IDAT."""
    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", header) + _png_chunk(b"IDAT", zlib.compress(b"\0" * 8))
            + _png_chunk(b"IEND", b""))


def _encode(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image)
    assert ok
    return data.tobytes()


_rng = np.random.default_rng(1)
VALID_PNGS = [_encode(_rng.integers(0, 256, shape, dtype=dtype)) for shape, dtype in [
    ((6, 8), np.uint8), ((6, 8, 3), np.uint8), ((6, 8, 4), np.uint8), ((6, 8), np.uint16), ((6, 8, 3), np.uint16)]]
"""An 8-bit grey, RGB and RGBA PNG and a 16-bit grey and RGB one: each reader takes one or two of them."""


@st.composite
def damaged_pngs(draw) -> bytes:
    data = bytearray(draw(st.sampled_from(VALID_PNGS)))
    how = draw(st.sampled_from(["truncated", "bytes overwritten", "as is"]))
    if how == "truncated":
        return bytes(data[: draw(st.integers(0, len(data) - 1))])
    if how == "bytes overwritten":
        for _ in range(draw(st.integers(1, 4))):
            data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    return bytes(data)


IMAGE_READERS = {read_rgb: (3, np.uint8), read_depth_raw: (2, np.uint16), read_label: (2, np.uint8)}


@FUZZ
@given(data=st.one_of(st.binary(max_size=2048), damaged_pngs(),
                      # Over OpenCV's pixel limit, or tiny: sizes between would make OpenCV allocate up to 1 GB.
                      st.builds(_png_claiming, st.integers(1 << 15, 2 ** 31 - 1), st.integers(1 << 15, 2 ** 31 - 1)),
                      st.builds(_png_claiming, st.integers(0, 64), st.integers(0, 64)),
                      st.sampled_from([b"P5\n2 2\n255\n\0\0\0\0", b"P6\n100000 100000\n255\n", b"BM" + b"\0" * 60])))
def test_fuzz_image_readers(fuzz_dir, data):
    path = fuzz_dir / "image.png"
    path.write_bytes(data)
    for reader, (ndim, dtype) in IMAGE_READERS.items():
        image = _only_input_errors(lambda reader=reader: reader(path), (path,), False)
        if image is not None:
            assert image.ndim == ndim and image.dtype == dtype and image.size > 0
            assert ndim == 2 or image.shape[2] == 3


#: A valid two-joint URDF (revolute with limits, prismatic, a mimic, a box and a cylinder visual with a material).
URDF_DOC = """<robot name="fuzz">
  <material name="grey"><color rgba="0.5 0.5 0.5 1"/></material>
  <link name="base"><visual><origin xyz="0 0 0.05" rpy="0 0 0"/><geometry><box size="0.1 0.1 0.1"/></geometry>
    <material name="grey"/></visual></link>
  <link name="arm"><visual><geometry><cylinder radius="0.02" length="0.3"/></geometry></visual></link>
  <link name="tip"/>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="arm"/><origin xyz="0 0 0.1" rpy="0 0.1 0"/>
    <axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" effort="1" velocity="1"/></joint>
  <joint name="slide" type="prismatic"><parent link="arm"/><child link="tip"/><origin xyz="0 0 0.3"/>
    <axis xyz="0 0 1"/><limit lower="0" upper="0.1" effort="1" velocity="1"/><mimic joint="shoulder" multiplier="0.05"/>
  </joint>
  <transmission name="t"><joint name="shoulder"/><actuator name="m"><mechanicalReduction>50</mechanicalReduction>
    </actuator></transmission>
</robot>
"""
_URDF_ATTRIBUTES = [("link", "name"), ("joint", "name"), ("joint", "type"), ("parent", "link"), ("child", "link"),
                    ("origin", "xyz"), ("origin", "rpy"), ("axis", "xyz"), ("limit", "lower"), ("limit", "upper"),
                    ("box", "size"), ("cylinder", "radius"), ("cylinder", "length"), ("color", "rgba"),
                    ("mimic", "joint"), ("mimic", "multiplier"), ("material", "name")]
_URDF_VALUES = st.one_of(st.sampled_from(["", "nan", "inf", "-inf", "1e400", "0 0", "1 2 3 4", "a b c", "base", "arm",
                                          "tip", "ghost", "continuous", "fixed", "floating", "planar", "revolute",
                                          "-1", "0", "1e-300", "\u00e9", "1,2,3"]),
                         st.text(max_size=8), st.floats(allow_nan=True, allow_infinity=True).map(repr))


@st.composite
def damaged_urdfs(draw) -> bytes:
    """The valid URDF with attributes set to odd values or dropped, elements removed or repeated, then possibly cut
    or with bytes overwritten."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(URDF_DOC)
    elements = list(root.iter())
    for _ in range(draw(st.integers(0, 4))):
        how = draw(st.sampled_from(["attribute", "drop attribute", "remove", "repeat"]))
        if how in ("attribute", "drop attribute"):
            tag, name = draw(st.sampled_from(_URDF_ATTRIBUTES))
            matches = [e for e in root.iter(tag)]
            if not matches:
                continue
            element = matches[draw(st.integers(0, len(matches) - 1))]
            if how == "attribute":
                element.set(name, draw(_URDF_VALUES))
            else:
                element.attrib.pop(name, None)
        else:
            parents = [(p, c) for p in root.iter() for c in list(p)]
            parent, child = parents[draw(st.integers(0, len(parents) - 1))]
            if how == "remove":
                parent.remove(child)
            else:
                parent.append(copy.deepcopy(child))
    del elements
    data = bytearray(ET.tostring(root))
    cut = draw(st.sampled_from(["whole", "truncated", "bytes overwritten"]))
    if cut == "truncated" and data:
        data = data[: draw(st.integers(0, len(data) - 1))]
    elif cut == "bytes overwritten" and data:
        for _ in range(draw(st.integers(1, 3))):
            data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    return bytes(data)


@FUZZ
@given(data=st.one_of(damaged_urdfs(), st.binary(max_size=512),
                      st.sampled_from([b"", b"<robot/>", b"<robot name='x'><link/></robot>", b"<urdf/>",
                                       b"<robot><link name='a'/><link name='a'/></robot>",
                                       b'<!DOCTYPE r [<!ENTITY a "aaaa">]><robot><link name="&a;"/></robot>'])))
def test_fuzz_urdf_reader(fuzz_dir, data):
    """A URDF either builds a robot whose FK at zero and whose visuals are usable, or fails naming the file."""
    from rslos3d.robot import RobotModel

    path = fuzz_dir / "robot.urdf"
    path.write_bytes(data)

    def read():
        robot = RobotModel(path)
        poses = robot.forward_kinematics(np.zeros(len(robot.joint_names)))
        robot.visual_specs  # noqa: B018  (the visuals are parsed on first use)
        return robot, poses

    result = _only_input_errors(read, (path,), False)
    if result is not None:
        robot, poses = result
        assert robot.link_names and set(poses) == set(robot.link_names)
        assert all(T.shape == (4, 4) and np.isfinite(T).all() for T in poses.values())
        assert np.all(robot.joint_lower <= robot.joint_upper)


def _tiny_bag(folder: Path, fmt: str) -> Path:
    """A 3-message bag (an 8x6 image, a joint state, a string) written by rosbags: ``fmt`` ros1, sqlite3 or mcap."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    T = store.types
    header = {"stamp": T["builtin_interfaces/msg/Time"](sec=1, nanosec=5), "frame_id": "cam"}
    if fmt == "ros1":
        header["seq"] = 0
    messages = [
        ("/image", "sensor_msgs/msg/Image", T["sensor_msgs/msg/Image"](
            header=T["std_msgs/msg/Header"](**header), height=6, width=8, encoding="mono8", is_bigendian=0, step=8,
            data=np.arange(48, dtype=np.uint8))),
        ("/joint_states", "sensor_msgs/msg/JointState", T["sensor_msgs/msg/JointState"](
            header=T["std_msgs/msg/Header"](**header), name=["a"], position=np.array([0.5]), velocity=np.array([]),
            effort=np.array([]))),
        ("/robot_description", "std_msgs/msg/String", T["std_msgs/msg/String"](data="<robot/>")),
    ]
    if fmt == "ros1":
        path, writer, serialize = folder / "tiny.bag", Writer1(folder / "tiny.bag"), store.serialize_ros1
    else:
        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        path, serialize = folder / f"tiny_{fmt}", store.serialize_cdr
        writer = Writer2(path, version=9, storage_plugin=plugin)
    with writer:
        for k, (topic, msgtype, message) in enumerate(messages):
            connection = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(connection, 10**9 + k, serialize(message, msgtype))
    return path


BAG_FORMATS = ("ros1", "sqlite3", "mcap")


@pytest.fixture(scope="module")
def tiny_bags(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("tiny_bags")
    return {fmt: _tiny_bag(folder, fmt) for fmt in BAG_FORMATS}


@st.composite
def damaged_bytes(draw, size: int) -> tuple[str, int, list[tuple[int, int]]]:
    """A damage to a file of ``size`` bytes: cut at a byte, or up to 4 bytes overwritten (position, value)."""
    how = draw(st.sampled_from(["truncated", "bytes overwritten"]))
    if how == "truncated":
        return how, draw(st.integers(0, size - 1)), []
    flips = draw(st.integers(1, 4))
    return how, size, [(draw(st.integers(0, size - 1)), draw(st.integers(0, 255))) for _ in range(flips)]


def _damage(data: bytes, damage: tuple[str, int, list]) -> bytes:
    how, end, flips = damage
    out = bytearray(data[:end])
    for position, value in flips:
        out[position] = value
    return bytes(out)


def _fuzz_bag(tiny_bags: dict[str, Path], fuzz_dir: Path, fmt: str, damage, as_plain_file: bool = False) -> None:
    """One damaged copy of the tiny ``fmt`` bag read whole (topics, then every message): valid, or an InputError
    naming the bag, never another exception or a hang."""
    from rslos3d.bag import bag_topics, messages, open_bag

    template = tiny_bags[fmt]
    target = fuzz_dir / f"bag_{fmt}"
    shutil.rmtree(target, ignore_errors=True)
    if template.is_dir():
        shutil.copytree(template, target)
        (storage,) = [p for p in target.iterdir() if p.suffix in (".db3", ".mcap")]
        if as_plain_file:
            storage = storage.rename(fuzz_dir / "bag_plain.mcap")
            target = storage
        bag = target
    else:
        target.mkdir()
        storage = bag = target / template.name
        shutil.copyfile(template, storage)
    storage.write_bytes(_damage(storage.read_bytes(), damage))

    def read():
        topics = bag_topics(bag)
        with open_bag(bag) as reader:
            for topic, _, _, msgtype in messages(reader, list(topics), bag):
                assert isinstance(topic, str) and topics[topic][0] == msgtype
        return topics

    topics = _only_input_errors(read, (bag,), False)
    if topics is not None:
        assert all(isinstance(t, str) and count >= 0 for t, (_, count) in topics.items())


@FUZZ
@given(data=st.data())
@pytest.mark.parametrize("fmt", BAG_FORMATS)
def test_fuzz_bag_readers(tiny_bags, fuzz_dir, fmt, data):
    """ROS 1 bags, ROS 2 sqlite3 and MCAP bag folders, truncated or with bytes overwritten."""
    size = max(p.stat().st_size for p in ([tiny_bags[fmt]] if tiny_bags[fmt].is_file() else
                                           [q for q in tiny_bags[fmt].iterdir() if q.suffix in (".db3", ".mcap")]))
    _fuzz_bag(tiny_bags, fuzz_dir, fmt, data.draw(damaged_bytes(size)))


@FUZZ
@given(data=st.data())
def test_fuzz_plain_mcap_reader(tiny_bags, fuzz_dir, data):
    """A lone .mcap file (read front to back by rslos3d's own reader), truncated or with bytes overwritten."""
    (storage,) = tiny_bags["mcap"].glob("*.mcap")
    _fuzz_bag(tiny_bags, fuzz_dir, "mcap", data.draw(damaged_bytes(storage.stat().st_size)), as_plain_file=True)


# -------------------------------------------- 4. the faults the fuzz found, pinned (fixed in the readers)
BIG = 10 ** 400
"""An integer JSON and YAML parse but no float holds (float() raises OverflowError)."""


@pytest.mark.parametrize("edit, field, expected", [
    (lambda d: d["frames"][0].update(stamp_s=BIG), "frames[0].stamp_s", "a number of seconds within float range"),
    (lambda d: d["frames"][1]["joints"].update(elbow=-BIG), "frames[1].joints.elbow",
     "a number (radians or metres) within"),
    (lambda d: d["frames"][0].update(id="000000\n"), "frames[0].id", "a string of letters, digits"),
    (lambda d: d["robot"].update(urdf="robot\x00.urdf"), "robot.urdf", "a non-empty file path without NUL"),
    (lambda d: d["robot"].update(urdf=""), "robot.urdf", "a non-empty file path"),
    (lambda d: d["robot"].update(urdf="."), "robot.urdf", "the path of a URDF file"),
    (lambda d: d.update(camera="cam\x00.json"), "camera", "a non-empty file path without NUL"),
    (lambda d: d.update(camera="absent.json"), "camera", "the path of an existing camera file"),
    (lambda d: d.update(camera="."), "camera", "the path of an existing camera file"),
    (lambda d: d.update(camera="x" * 300 + ".json"), "camera", "the path of an existing camera file"),
    (lambda d: d.update(camera=dict(_camera_doc(), depth_unit_m=BIG)), "depth_unit_m", "a number within float range"),
    (lambda d: d.update(camera=dict(_camera_doc(), K=[[BIG, 0, 1], [0, 1, 1], [0, 0, 1]])), "K",
     "an array of numbers within"),
    (lambda d: d.update(camera=dict(_camera_doc(), mount={"link": "base", "T_link_camera": [[BIG]]})),
     "mount.T_link_camera", "an array of numbers within float range"),
], ids=["stamp too big", "joint too big", "id with a newline", "urdf with NUL", "urdf empty", "urdf a folder",
        "camera with NUL", "camera absent", "camera a folder", "camera name too long", "depth unit too big",
        "K too big", "T too big"])
def test_sweep_fields_the_fuzz_broke_are_input_errors(fuzz_dir, edit, field, expected):
    document = _sweep_doc("cam.json")
    edit(document)
    (fuzz_dir / "sweep.json").write_text(json.dumps(document))
    with pytest.raises(InputError) as raised:
        read_sweep(fuzz_dir)
    assert raised.value.field == field and raised.value.expected.startswith(expected), str(raised.value)
    assert str(fuzz_dir / "sweep.json") in raised.value.source


@pytest.mark.parametrize("data, expected, got", [
    (b'{"a": ' + b"1" * 5000 + b"}", "valid JSON",
     "Exceeds the limit (4300 digits) for integer string conversion: value has 5000 digits"),
    (b"[" * 100_000 + b"]" * 100_000, "JSON nested less deeply than Python's recursion limit",
     "arrays or objects nested deeper"),
    (b'{"format": "\xff"}', "a UTF-8 JSON file", "byte 0xff at offset 12 is not UTF-8"),
], ids=["integer of 5000 digits", "nested 100000 deep", "not UTF-8"])
def test_json_files_the_fuzz_broke_are_input_errors(tmp_path, data, expected, got):
    (tmp_path / "c.json").write_bytes(data)
    with pytest.raises(InputError) as raised:
        read_json(tmp_path / "c.json")
    assert (raised.value.source, raised.value.field, raised.value.expected, raised.value.got) == (
        str(tmp_path / "c.json"), None, expected, got)
    with pytest.raises(InputError, match=r"^.*c\.json: expected "):
        read_camera(tmp_path / "c.json")


@pytest.mark.parametrize("text, field, expected", [
    ("width: true\nheight: 48\nk: [50, 0, 31.5, 0, 50, 23.5, 0, 0, 1]", "width/height", "positive integers"),
    ("image_width: 64\nimage_height: yes\ncamera_matrix: {data: [50, 0, 31.5, 0, 50, 23.5, 0, 0, 1]}",
     "image_width/image_height", "positive integers"),
    ("image_width: 64\nimage_height: 48\ncamera_matrix: {data: [50, 0, 31.5, 0, 50, 23.5, 0, 0]}",
     "camera_matrix.data", "9 numbers"),
    ("width: 64\nheight: 48\nk: [50, 0, 31.5, 0, 50, 23.5, 0, 0, 1]\nd: [1, 2, 3]", "d", "(4, 5, 8, 12, 14) finite"),
    (f"width: 64\nheight: 48\nk: [{BIG}, 0, 31.5, 0, 50, 23.5, 0, 0, 1]", "k",
     "an array of numbers within float range"),
], ids=["ROS 2 width a bool", "ROS 1 height a bool", "8 numbers in camera_matrix", "3 distortion numbers", "k too big"])
def test_camera_info_fields_the_fuzz_broke_are_input_errors(tmp_path, text, field, expected):
    path = tmp_path / "info.yaml"
    path.write_text(text)
    with pytest.raises(InputError) as raised:
        read_ros_camera_info(path, "head_link")
    assert (raised.value.source, raised.value.field) == (str(path), field)
    assert raised.value.expected.startswith(expected), str(raised.value)


@pytest.mark.parametrize("data, match", [
    (b"\xc3\x28", r"info\.yaml: expected a UTF-8 CameraInfo YAML file, got byte 0xc3 at offset 0 is not UTF-8"),
    (b"- [" * 3000, r"info\.yaml: expected (valid YAML|YAML nested less deeply)"),
], ids=["not UTF-8", "nested 3000 deep"])
def test_camera_info_files_the_fuzz_broke_are_input_errors(tmp_path, data, match):
    (tmp_path / "info.yaml").write_bytes(data)
    with pytest.raises(InputError, match=match):
        read_ros_camera_info(tmp_path / "info.yaml", "head_link")
    with pytest.raises(InputError, match=r"expected a readable CameraInfo YAML file"):
        read_ros_camera_info(tmp_path, "head_link")  # a folder


def test_a_png_header_claiming_too_many_pixels_is_an_input_error(tmp_path):
    """OpenCV raises cv2.error (not None) for a size over its limit; a flipped bit in IHDR makes one."""
    path = tmp_path / "depth.png"
    path.write_bytes(_png_claiming(100_000, 100_000))
    with pytest.raises(InputError) as raised:
        read_depth_raw(path)
    assert (raised.value.source, raised.value.field, raised.value.got) == (
        str(path), "IHDR", "100000x100000 (a corrupted header?)")
    assert raised.value.expected == f"an image of at most {MAX_IMAGE_PIXELS} pixels (OpenCV's limit)"
