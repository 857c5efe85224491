"""``python -m rslos3d.import_bag BAG --out SWEEP``: a ROS 1 / ROS 2 (sqlite3, MCAP) RGB-D bag to a sweep folder.

Every depth message becomes a frame with the newest rgb image and joint readings stamped at or
before it (within --max-age-s / --joints-max-age-s). The camera comes from CameraInfo and the
tf chain up to the nearest URDF link (or --camera FILE), the robot from --robot or the bag's
/robot_description. Dropped frames and their reasons are listed in SWEEP/import.json.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

from tqdm import tqdm

from .bag import PRESETS, BagImportConfig, SyncConfig, bag_topics, check_topics, import_bag, resolve_topics
from .cli import EXIT_OK, run_cli
from .sweep import SWEEP_KINDS

INTRINSICS = {"auto": None, "raw": False, "rectified": True}


def build_parser() -> argparse.ArgumentParser:
    sync = SyncConfig()
    parser = argparse.ArgumentParser(prog="python -m rslos3d.import_bag", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bag", type=Path, help="a ROS 1 .bag file or a ROS 2 bag folder (sqlite3 or MCAP)")
    parser.add_argument("--out", type=Path, required=True, help="the sweep folder to write")
    parser.add_argument("--preset", choices=["auto", *PRESETS, "none"], default="auto",
                        help="topic names of a robot's drivers (default auto: the preset whose rgb and depth "
                             "topics the bag has)")
    parser.add_argument("--rgb-topic", help="colour images: sensor_msgs/Image or CompressedImage")
    parser.add_argument("--depth-topic", help="registered depth: sensor_msgs/Image 16UC1 (mm) or 32FC1 (m)")
    parser.add_argument("--info-topic", help="sensor_msgs/CameraInfo of the colour camera")
    parser.add_argument("--joints-topic", help="sensor_msgs/JointState")
    parser.add_argument("--intrinsics", choices=list(INTRINSICS), default="auto",
                        help="rectified: CameraInfo P and no distortion; raw: K and D; auto (default): rectified "
                             "when the rgb topic is an image_rect* topic")
    parser.add_argument("--kind", choices=SWEEP_KINDS, default="arm", help="the sweep kind (default arm)")
    parser.add_argument("--object", help="the held object's name (kind object)")
    parser.add_argument("--robot", type=Path, help="URDF (default: the bag's /robot_description)")
    parser.add_argument("--gripper-link", help="URDF link that holds objects (default: the preset's)")
    parser.add_argument("--camera", type=Path, help="rslos3d.camera/1 file used instead of CameraInfo and tf")
    parser.add_argument("--mount-link", help="URDF link to express the camera mount in (default: the nearest "
                                             "URDF link above the camera frame in tf)")
    parser.add_argument("--max-age-s", type=float, default=sync.rgb_max_age_s,
                        help="seconds an rgb image may precede its depth frame (default %(default)s)")
    parser.add_argument("--joints-max-age-s", type=float, default=sync.joints_max_age_s,
                        help="seconds a joint reading may precede its depth frame (default %(default)s)")
    parser.add_argument("--force", action="store_true", help="overwrite an earlier import in --out")
    return parser


class LazyBar:
    """A tqdm bar over the depth messages that appears with the first image read, so errors found before stay alone
    on stderr."""

    def __init__(self, total: int):
        self.total = total
        self.bar: tqdm | None = None

    def __call__(self, n: int) -> None:
        if self.bar is None:
            self.bar = tqdm(total=self.total, unit="frame", desc="import_bag", file=sys.stderr)
        self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_cli(lambda: _import(args))


def _import(args: argparse.Namespace) -> int:
    available = bag_topics(args.bag)
    overrides = {"rgb": args.rgb_topic, "depth": args.depth_topic, "info": args.info_topic,
                 "joints": args.joints_topic}
    preset = None if args.preset == "none" else args.preset
    topics, preset_name = resolve_topics(args.bag, available, preset, overrides, INTRINSICS[args.intrinsics],
                                         need_info=args.camera is None)
    gripper_link = args.gripper_link or (PRESETS[preset_name].gripper_link if preset_name else None)
    config = BagImportConfig(
        topics=topics, sync=SyncConfig(rgb_max_age_s=args.max_age_s, joints_max_age_s=args.joints_max_age_s),
        kind=args.kind, object=args.object, robot_urdf=args.robot, gripper_link=gripper_link,
        camera_file=args.camera, mount_link=args.mount_link, force=args.force,
    )
    check_topics(args.bag, available, config)
    progress = LazyBar(available[topics.depth][1])
    try:
        summary = import_bag(args.bag, args.out, config, progress=progress)
    finally:
        progress.close()
    frames = len(summary.stamps_ns)
    print(f"{len(summary.kept)} of {frames} frames kept -> {summary.out}"
          + (f" (preset {preset_name})" if preset_name else ""))
    if summary.dropped:
        counts = Counter(reason.split(":", 1)[0] for reason in summary.dropped.values())
        print(f"dropped: {', '.join(f'{n} {kind}' for kind, n in counts.most_common())} (reasons in import.json)")
    print(f"camera: {summary.camera_source}")
    print(f"robot: {summary.robot_source}")
    for note in summary.notes:
        print(f"note: {note}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
