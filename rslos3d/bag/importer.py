"""The import: a bag read three times into a sweep folder (rgb/, depth/, camera.json, import.json, sweep.json)."""

from __future__ import annotations

import os
import shutil
import tempfile
from array import array
from collections import Counter, defaultdict
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType

import numpy as np

from ..camera import Camera, read_camera, write_camera
from ..errors import InputError
from ..imageio import write_json_atomic, write_png, write_text_atomic
from ..sweep import FrameRecord, RobotRef, Sweep, read_sweep, write_sweep_json
from .camera_info import CameraInfoData, camera_from_info, camera_info_data, camera_info_difference
from .decode import FrameDropped, decode_depth_raw, decode_rgb
from .reader import check_topics, header_stamp, messages, open_bag, reader_topics, recovery
from .sync import FramePlan, JointSeries, StampIndex, plan_frames
from .tf import TfEdge, add_tf_message, mount_from_tf
from .topics import BagImportConfig, BagImportSummary, BagTopics, reason_kind


def import_bag(
    bag: str | Path,
    out: str | Path,
    config: BagImportConfig,
    progress: Callable[[int], None] | None = None,
) -> BagImportSummary:
    """Reads ``bag`` and writes the sweep folder ``out`` (sweep.json, rgb/, depth/, camera.json, import.json).

    The bag is read three times: small topics (CameraInfo, joints, tf, robot_description), then
    rgb and depth stamps (to synchronise without holding images), then rgb and depth images, each
    depth frame written once its rgb message is seen. ``progress(1)`` is called per depth message
    of the last read. Raises ``InputError`` for a bag that cannot give a sweep (missing topic,
    no URDF, no mount, no frame kept: import.json still says why).
    """
    bag, out = Path(bag), Path(out)
    _check_out(out, config.force)
    stage = _stage_folder(out)
    try:
        summary = _import_into(bag, out, stage, config, progress)
    except InputError:
        if (stage / "import.json").is_file():  # no frame kept: out holds the reasons alone, no sweep (as --force asks)
            for entry in stage.iterdir():
                if entry.name != "import.json":
                    shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
            _publish(stage, out)
        raise
    else:
        _publish(stage, out)
        return summary
    finally:  # whatever stopped the import: the stage is published or gone
        shutil.rmtree(stage, ignore_errors=True)


def _import_into(bag: Path, out: Path, stage: Path, config: BagImportConfig,
                 progress: Callable[[int], None] | None) -> BagImportSummary:
    """The import, written into ``stage`` (a sibling of ``out``: relative paths are the same from both)."""
    topics, sync = config.topics, config.sync
    notes: list[str] = []
    with open_bag(bag) as reader:
        available = reader_topics(reader)
        recovered = tuple(recovery(reader))
        if getattr(reader, "why", None):
            notes.append(f"{bag}: read record by record, without its index or metadata: {reader.why}")
        for item in recovered:
            notes.append(f"{item['file']} is cut short ({item['why']}): {item['messages']} messages read, "
                         f"recorded {_span(item)}; frames after the cut are lost")
        present = check_topics(bag, available, config)
        has_description = present[topics.robot_description]
        used = {"rgb": topics.rgb, "depth": topics.depth, "joints": topics.joints}

        # Read 1: the small topics (/tf only later, if /tf_static does not reach the mount link).
        small = [topics.joints] + [t for t in (topics.info, topics.tf_static) if present.get(t)]
        small += [topics.robot_description] if has_description and config.robot_urdf is None else []
        infos: list[CameraInfoData] = []
        joint_stamps: dict[str, array] = defaultdict(lambda: array("q"))     # ns, per joint name
        joint_positions: dict[str, array] = defaultdict(lambda: array("d"))  # rad or m
        joint_message_count = 0
        edges: dict[str, TfEdge] = {}
        description: str | None = None
        zero_stamps: Counter = Counter()
        for topic, bag_ns, message, _ in messages(reader, small, bag):
            if topic == topics.joints:
                joint_message_count += 1
                stamp = header_stamp(message, bag_ns, zero_stamps, topic)
                positions = message.position
                for i, name in enumerate(message.name):
                    if i < len(positions):  # a JointState may carry efforts only
                        joint_stamps[name].append(stamp)
                        joint_positions[name].append(float(positions[i]))
            elif topic == topics.info:
                infos.append(camera_info_data(message))
            elif topic == topics.tf_static:
                _add_tf(bag, topic, edges, message, static=True)
            else:
                description = str(message.data)

        robot, urdf_label = _robot(bag, config, description, has_description, notes)
        if config.robot_urdf is None:
            used["robot_description"] = topics.robot_description
            robot_source = f"{topics.robot_description} in the bag, written to {out / 'robot' / 'robot.urdf'}"
        else:
            robot_source = f"--robot {config.robot_urdf}"
        joint_series = _joint_series(bag, topics.joints, joint_stamps, joint_positions, joint_message_count, robot,
                                     notes)
        gripper_link = _gripper_link(config, robot, urdf_label)

        if config.camera_file is not None:
            camera = read_camera(config.camera_file)
            if camera.mount_link not in robot.link_names:
                raise InputError(config.camera_file, "mount.link", f"a link of {urdf_label}", camera.mount_link)
            camera_source, chain = f"camera file {config.camera_file}", ()
        else:
            used["info"] = topics.info

            def read_tf() -> dict[str, TfEdge]:
                with_tf = dict(edges)
                for topic, _, message, _ in messages(reader, [topics.tf] if present[topics.tf] else [], bag):
                    _add_tf(bag, topic, with_tf, message, static=False)
                return with_tf

            camera, chain, camera_source = _camera_from_bag(bag, topics, infos, edges, read_tf, robot, urdf_label,
                                                            config, used, notes)

        # Read 2: rgb and depth stamps.
        rgb_stamps, depth_stamps = [], []
        depth_frames: set[str] = set()
        for topic, bag_ns, message, _ in messages(reader, [topics.rgb, topics.depth], bag):
            stamp = header_stamp(message, bag_ns, zero_stamps, topic)
            if topic == topics.depth:
                depth_stamps.append(stamp)
                depth_frames.add(str(message.header.frame_id).lstrip("/"))
            else:
                rgb_stamps.append(stamp)
        plans = plan_frames(depth_stamps, StampIndex.from_stamps(rgb_stamps), joint_series, sync)
        if config.camera_file is None and chain and depth_frames - {chain[0]}:
            notes.append(f"{topics.depth}: frame_id {', '.join(sorted(depth_frames))} is not the camera frame "
                         f"{chain[0]} of {topics.info}; the depth is assumed registered to the rgb image anyway")
        for topic, count in sorted(zero_stamps.items()):
            notes.append(f"{topic}: {count} messages with a zero header stamp; their recording time was used")

        # Read 3: images.
        reasons = {p.id: p.reason for p in plans if p.reason is not None}
        written = _write_frames(reader, bag, stage, topics, plans, camera, camera_source, reasons, progress)

    kept = tuple(p.id for p in plans if p.id in written)
    summary = BagImportSummary(
        bag=bag, out=out, kept=kept, dropped=MappingProxyType(reasons),
        stamps_ns=MappingProxyType({p.id: p.stamp_ns for p in plans}),
        topics=MappingProxyType(available), used=MappingProxyType(used),
        camera_source=camera_source, robot_source=robot_source, mount_chain=chain, notes=tuple(notes),
        recovered=recovered,
    )
    write_json_atomic(stage / "import.json", summary.to_dict())
    if not kept:
        counts = Counter(reason_kind(r) for r in reasons.values())
        raise InputError(bag, topics.depth, f"at least one depth frame with rgb and joint readings in time (reasons "
                         f"in {out / 'import.json'})", f"none of {len(plans)} kept: "
                         + ", ".join(f"{n} {kind}" for kind, n in counts.most_common()))
    if config.robot_urdf is None:
        urdf_path = stage / "robot" / "robot.urdf"
        write_text_atomic(urdf_path, description)
    else:
        urdf_path = config.robot_urdf
    write_camera(stage / "camera.json", camera)
    # The exact header stamp rides along in each frame's extra fields (sweep.json keeps it next to stamp_s).
    frames = tuple(FrameRecord(p.id, p.stamp_ns / 1e9, p.joints, MappingProxyType({"stamp_ns": p.stamp_ns}))
                   for p in plans if p.id in written)
    source = MappingProxyType({"source": {"bag": str(bag.resolve()), "import": "import.json"}})
    sweep = Sweep(stage.resolve(), config.kind, config.object if config.kind == "object" else None,
                  RobotRef(Path(urdf_path).resolve(), gripper_link), camera, frames, "camera.json", source)
    write_sweep_json(sweep)  # written last: its presence marks a complete sweep
    read_sweep(stage)  # the contract reader accepts what was written
    return summary


def _stage_folder(out: Path) -> Path:
    """The hidden sibling of ``out`` an import is written into; one a killed import left behind is removed first."""
    stage = out.parent / f".{out.name}.importing"
    shutil.rmtree(stage, ignore_errors=True)
    shutil.rmtree(out.parent / f".{out.name}.replaced", ignore_errors=True)
    stage.mkdir(parents=True)
    return stage


def _publish(stage: Path, out: Path) -> None:
    """Puts the finished ``stage`` at ``out`` by renames, so the sweep folder appears whole or not at all.

    An empty ``out`` is replaced in one rename; an earlier import (``--force``) is first moved aside, then deleted.
    A crash between the two renames leaves no ``out`` and the earlier import in ``.<out>.replaced``.
    """
    if out.exists() and any(out.iterdir()):
        aside = out.parent / f".{out.name}.replaced"
        os.rename(out, aside)
        os.rename(stage, out)
        shutil.rmtree(aside, ignore_errors=True)
    else:
        os.replace(stage, out)  # POSIX: an empty folder is replaced


def _span(item: dict) -> str:
    if item["first_s"] is None:
        return "nothing"
    return f"{item['first_s']:.3f} s to {item['last_s']:.3f} s ({item['last_s'] - item['first_s']:.2f} s)"


def _check_out(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise InputError(out, "--out", "a folder for the sweep", "a file")
    earlier = [name for name in ("sweep.json", "import.json") if (out / name).exists()]
    if earlier and not force:
        raise InputError(out, "--out", "a new or empty folder (or --force to overwrite the earlier import)",
                         f"a folder with {', '.join(earlier)}")
    others = sorted(p.name for p in out.iterdir()) if out.is_dir() and not earlier else []
    if others:  # the finished sweep replaces the folder whole: other files there would be lost
        raise InputError(out, "--out", "a new or empty folder (or an earlier import, with --force)",
                         f"a folder with {', '.join(others[:5])}{' ...' if len(others) > 5 else ''}")


def _robot(bag: Path, config: BagImportConfig, description: str | None, has_description: bool, notes: list):
    """The ``RobotModel`` and the name errors give its URDF; nothing is written yet (a failed import leaves no
    files)."""
    from ..robot import RobotModel  # torch: imported only once the bag is known to be usable

    topic = config.topics.robot_description
    if config.robot_urdf is not None:
        if has_description:
            notes.append(f"--robot {config.robot_urdf} used; the bag's {topic} ignored")
        return RobotModel(config.robot_urdf), config.robot_urdf.name
    if description is None or not description.strip():
        raise InputError(bag, "--robot", f"a URDF file, or the URDF on {topic} in the bag", "neither")
    label = f"{bag} ({topic})"
    if "package://" in description:
        notes.append(f"{topic}: mesh paths are package:// URIs; give later tools --package-path to render them")
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "robot.urdf"
        path.write_text(description)
        try:
            return RobotModel(path), "robot.urdf"
        except InputError as error:
            raise InputError(label, error.field, error.expected, error.got) from None


def _joint_series(bag: Path, topic: str, stamps: Mapping[str, array], positions: Mapping[str, array],
                  message_count: int, robot, notes: list) -> dict[str, JointSeries]:
    """The readings of the URDF's movable joints; other names are dropped with a note."""
    foreign = sorted(name for name in stamps if name not in robot.joint_names)
    stamps = {name: values for name, values in stamps.items() if name in robot.joint_names}
    if foreign:
        fixed = [n for n in foreign if n in robot.joint_types]
        notes.append(f"{topic}: joints not movable in the URDF were dropped: {', '.join(foreign)}"
                     + (f" ({', '.join(sorted(fixed))} fixed)" if fixed else ""))
    if not stamps:
        raise InputError(bag, topic, f"JointState positions named by movable joints of the URDF "
                         f"({', '.join(robot.joint_names)})", f"{message_count} messages naming "
                         f"{', '.join(foreign) or 'nothing'}")
    missing = [n for n in robot.joint_names if n not in stamps]
    if missing:
        notes.append(f"{topic}: no readings of {', '.join(missing)}; they keep the URDF zero")
    return {name: JointSeries(StampIndex.from_stamps(np.frombuffer(stamps[name], np.int64)),
                              np.frombuffer(positions[name], np.float64).copy())
            for name in robot.joint_names if name in stamps}


def _gripper_link(config: BagImportConfig, robot, urdf_label: str) -> str:
    link = config.gripper_link
    if link is None:
        raise InputError(None, "--gripper-link", f"the link of {urdf_label} that holds objects, one of "
                         f"{', '.join(robot.link_names)}", "nothing (no --preset knows this robot's)")
    if link not in robot.link_names:
        raise InputError(None, "--gripper-link", f"a link of {urdf_label}: {', '.join(robot.link_names)}", link)
    return link


def _add_tf(bag: Path, topic: str, edges: dict[str, TfEdge], message: object, static: bool) -> None:
    try:
        add_tf_message(edges, message, static)
    except ValueError as error:
        raise InputError(bag, topic, "transforms with unit quaternions", str(error)) from None


def _camera_from_bag(bag, topics: BagTopics, infos, edges, read_tf, robot, urdf_label: str, config: BagImportConfig,
                     used: dict, notes: list):
    source = f"{bag} ({topics.info})"
    if not infos:
        raise InputError(bag, topics.info, "at least one CameraInfo message (or --camera FILE)", "none")
    first = infos[0]
    for i, info in enumerate(infos[1:], start=1):
        difference = camera_info_difference(first, info)
        if difference > config.sync.intrinsics_tolerance_px:
            raise InputError(bag, topics.info, f"one calibration for the whole bag (CameraInfo messages within "
                             f"intrinsics_tolerance_px {config.sync.intrinsics_tolerance_px})",
                             f"message {i} differs from the first by {difference:.6g}")
    if not first.frame_id:
        raise InputError(bag, f"{topics.info} header.frame_id", "the camera's optical frame (or --camera FILE)", "''")
    links = frozenset(robot.link_names)
    if config.mount_link is not None and config.mount_link not in links:
        raise InputError(None, "--mount-link", f"a link of {urdf_label}: {', '.join(robot.link_names)}",
                         config.mount_link)
    try:
        mount = mount_from_tf(first.frame_id, edges, links, config.sync, config.mount_link, str(bag))
    except InputError:  # static edges alone do not reach the mount link: add /tf's
        edges = read_tf()
        mount = mount_from_tf(first.frame_id, edges, links, config.sync, config.mount_link, str(bag))
    for child in mount.chain[:-1]:
        if edges[child].static:
            used["tf_static"] = topics.tf_static
        else:
            used["tf"] = topics.tf
    camera, info_notes = camera_from_info(first, topics.rectified, mount.link, mount.T_link_camera, source)
    notes.extend(info_notes)
    intrinsics = "P (rectified)" if topics.rectified else "K, D (raw)"
    return camera, mount.chain, f"{topics.info} ({intrinsics}), mount {' -> '.join(mount.chain)} from tf"


def _write_frames(reader, bag: Path, out: Path, topics: BagTopics, plans: Sequence[FramePlan], camera: Camera,
                  camera_source: str, reasons: dict[str, str], progress) -> set[str]:
    """Writes rgb/ and depth/ PNGs of the planned frames; drops undecodable ones into ``reasons``."""
    uses = Counter(p.rgb_index for p in plans if p.reason is None)
    rgb_cache: dict[int, tuple[object, str]] = {}
    waiting: dict[int, list[tuple[FramePlan, object, str]]] = defaultdict(list)
    written: set[str] = set()
    depth_count = rgb_count = 0

    def finish(plan: FramePlan, depth: tuple[object, str], rgb: tuple[object, str]) -> None:
        try:
            rgb_image = decode_rgb(*rgb)
            depth_raw = decode_depth_raw(*depth, camera.depth_unit_m)
            if rgb_image.shape[:2] != depth_raw.shape:
                raise FrameDropped(f"size: rgb is {_size(rgb_image)}, depth is {_size(depth_raw)}")
            if (depth_raw.shape[1], depth_raw.shape[0]) != camera.size:
                raise FrameDropped(f"size: depth is {_size(depth_raw)}, the camera ({camera_source}) is "
                                   f"{camera.width}x{camera.height}")
        except FrameDropped as error:
            reasons[plan.id] = str(error)
        else:
            write_png(out / "rgb" / f"{plan.id}.png", rgb_image)
            write_png(out / "depth" / f"{plan.id}.png", depth_raw)
            written.add(plan.id)
        uses[plan.rgb_index] -= 1
        if uses[plan.rgb_index] == 0:
            rgb_cache.pop(plan.rgb_index, None)

    for topic, _, message, msgtype in messages(reader, [topics.rgb, topics.depth], bag):
        if topic == topics.depth:
            plan = plans[depth_count]
            depth_count += 1
            if plan.reason is None:
                if plan.rgb_index in rgb_cache:
                    finish(plan, (message, msgtype), rgb_cache[plan.rgb_index])
                else:
                    waiting[plan.rgb_index].append((plan, message, msgtype))
            if progress is not None:
                progress(1)
        else:
            index = rgb_count
            rgb_count += 1
            if uses[index] > 0:
                rgb = rgb_cache[index] = (message, msgtype)
                for plan, depth_message, depth_type in waiting.pop(index, []):
                    finish(plan, (depth_message, depth_type), rgb)
    for pending in waiting.values():  # only if the bag changed between reads
        for plan, _, _ in pending:
            reasons[plan.id] = "rgb: the sampled message was not found on the second read"
    return written


def _size(image: np.ndarray) -> str:
    return f"{image.shape[1]}x{image.shape[0]}"
