"""``python -m rslos3d.synth --out DATASET``: render a synthetic dataset with ground truth (the embedded demo).

``python -m rslos3d.synth composite ARM_SWEEP --objects MESH ... --out DATASET``: objects rendered rigidly into the
hand of a *recorded* arm sweep (real depth, real background), with ground truth (``synth.composite``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from ..cli import EXIT_OK, run_cli
from ..resources import DEMO_OBJECTS
from .composite import PLACEMENTS, CompositeConfig
from .dataset import SynthConfig, make_dataset
from .noise import SENSOR_PROFILES, SENSORS
from .objects import PROCEDURAL_OBJECTS
from .render import LIGHTING_PRESETS, lighting_preset


def parse_size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 640x480, got {text!r}") from None
    if width <= 0 or height <= 0:
        raise argparse.ArgumentTypeError(f"expected positive sizes, got {text!r}")
    return width, height


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m rslos3d.synth", description=__doc__)
    parser.add_argument("--out", type=Path, required=True, help="dataset folder to write")
    parser.add_argument("--robot", type=Path, help="URDF of the robot (default: the demo HSR-like robot)")
    parser.add_argument("--profile", type=Path, help="synth profile JSON (joints to sweep, grasp, camera placement)")
    parser.add_argument("--camera", type=Path, help="camera file (head camera, or intrinsics for a stand camera)")
    parser.add_argument("--objects", nargs="+", default=list(DEMO_OBJECTS),
                        help=f"objects to hold: built-in names ({', '.join(PROCEDURAL_OBJECTS)}) or mesh files")
    parser.add_argument("--frames", type=int, default=24, help="frames per sweep")
    parser.add_argument("--arm-sweeps", type=int, default=2, help="number of arm sweeps (different presentation poses)")
    parser.add_argument("--background-frames", type=int, help="frames of the background sweep (default --frames)")
    parser.add_argument("--positions-per-joint", type=int, default=3, help="grid positions per sweep joint")
    parser.add_argument("--size", type=parse_size, default=(640, 480), help="image size WIDTHxHEIGHT")
    parser.add_argument("--seed", type=int, default=0, help="random seed (scene, noise)")
    parser.add_argument("--scenes", type=int, default=0,
                        help="in-context scenes to render into DATASET/scenes/ (objects resting on the table among "
                             "clutter, with scenes/coco.json: a test set for Mask R-CNN; default: none)")
    parser.add_argument("--held-clearance", type=float, default=0.0, metavar="M",
                        help="hold each object this many metres beyond the grasp point, touching no finger "
                             "(a held object with no depth contact to the hand; default 0: between the fingers)")
    parser.add_argument("--lighting", choices=tuple(LIGHTING_PRESETS), default="default",
                        help="lighting of the room (default: %(default)s)")
    parser.add_argument("--sensor", choices=tuple(SENSORS), default="structured-light",
                        help="depth sensor model: structured light (Kinect / Xtion class, the HSR's; default), "
                             "stereo (RealSense D4xx / ZED class: foreground fattening at edges, holes on textureless "
                             "surfaces, z^2 noise), or a stereo sensor with its holes: realsense-d435 (occlusion bands "
                             "beside depth edges, the colour registration's share, dark / shiny / grazing dropout), "
                             "realsense-d435-filled (the same after librealsense's hole filling: wrong readings in "
                             "the holes), zed2i (passive, 120 mm baseline)")
    parser.add_argument("--package-path", type=Path, action="append", default=[],
                        help="folder to resolve package:// mesh paths in (repeatable)")
    parser.add_argument("--plan", type=Path, metavar="PLAN.json",
                        help="object sweeps record the views of a plan (python -m rslos3d.plan): its joints, camera "
                             "and robot (the other sweeps as usual)")
    return parser


def build_composite_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m rslos3d.synth composite",
        description="Objects rendered rigidly into the hand of a recorded arm sweep (its real depth and background), "
                    "with ground truth: a dataset like synth's, to measure the labeller on your robot and camera.")
    parser.add_argument("arm_sweep", type=Path, metavar="ARM_SWEEP",
                        help="a recorded arm sweep folder (sweep.json kind 'arm'; a URDF with visual meshes)")
    parser.add_argument("--objects", nargs="+", required=True,
                        help=f"objects to hold: mesh files or built-in names ({', '.join(PROCEDURAL_OBJECTS)})")
    parser.add_argument("--out", type=Path, required=True, help="dataset folder to write")
    parser.add_argument("--seed", type=int, default=0, help="random seed (placements, noise)")
    parser.add_argument("--sensor-holes", choices=tuple(SENSOR_PROFILES), metavar="PROFILE",
                        help="also give the object this stereo profile's holes: the occlusion band it casts onto the "
                             f"background, dark / shiny / grazing dropout ({', '.join(SENSOR_PROFILES)}; default: "
                             "the recording's measured halo and holes only)")
    parser.add_argument("--placement", choices=PLACEMENTS, default="beyond",
                        help="hold the objects beyond the hand along the gripper's z (default) or in front of the "
                             "hand, between it and the camera")
    parser.add_argument("--touching-share", type=float, metavar="SHARE",
                        help="share of placements touching the hand, the rest held 1-5 cm clear (default 0.5)")
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["composite"]:
        composite_args = build_composite_parser().parse_args(argv[1:])
        return run_cli(lambda: _composite(composite_args))
    args = build_parser().parse_args(argv)
    if args.frames < 1:
        build_parser().error("--frames must be at least 1")
    if args.held_clearance < 0:
        build_parser().error("--held-clearance must be 0 or more")
    if args.scenes < 0:
        build_parser().error("--scenes must be 0 or more")
    return run_cli(lambda: _make(args))


def _composite(args: argparse.Namespace) -> int:
    from ..sweep import read_sweep
    from .composite_dataset import make_composite

    frames = len(read_sweep(args.arm_sweep).frames)
    overrides: dict = {"placement": args.placement}
    if args.sensor_holes is not None:
        overrides["sensor_holes"] = SENSOR_PROFILES[args.sensor_holes]
    if args.touching_share is not None:
        overrides["touching_share"] = args.touching_share
    config = CompositeConfig(**overrides)
    with tqdm(total=2 * frames, unit="frame", desc="composite", file=sys.stderr) as bar:
        summary = make_composite(args.arm_sweep, args.objects, args.out, args.seed, config, progress=bar.update)
    sensor = summary.sensor
    print(f"wrote {summary.frames} frames x {len(summary.sweeps)} sweeps to {summary.root} ({summary.seconds:.1f} s)")
    print(f"sensor near the hand: bias {sensor.bias_m * 1000:+.1f} mm, noise {sensor.sigma_m * 1000:.1f} mm at "
          f"{sensor.depth_m:.2f} m, holes {sensor.hole_share:.0%}, halo {sensor.halo_px:.1f} px, gain "
          f"{', '.join(f'{g:.2f}' for g in sensor.gain_rgb)}")
    for name, placement in summary.placements.items():
        print(f"  {name}: {'touching' if placement.touching else 'clear'} {placement.gap_m * 1000:.0f} mm, in view "
              f"in {len(placement.in_view)} of {summary.frames} frames")
    for frame_id, reason in summary.skipped.items():
        print(f"  skipped {frame_id}: {reason}")
    print(f"contact sheet: {summary.contact_sheet}")
    return EXIT_OK


def _make(args: argparse.Namespace) -> int:
    robot, camera, plan = args.robot, args.camera, None
    if args.plan is not None:  # the plan's robot and camera unless given
        from ..planning.plan_file import read_plan

        plan = read_plan(args.plan)
        robot = robot or Path(plan["robot"]["urdf"])
        camera = camera or (Path(plan["camera"]) if plan.get("camera") else None)
    config = SynthConfig(
        robot_urdf=robot, profile_path=args.profile, camera_path=camera, objects=tuple(args.objects),
        plan_path=args.plan,
        frames_per_sweep=args.frames, arm_sweeps=args.arm_sweeps, background_frames=args.background_frames,
        positions_per_joint=args.positions_per_joint, size=args.size, seed=args.seed,
        package_paths=tuple(args.package_path), scenes=args.scenes, held_clearance_m=args.held_clearance,
        lighting=lighting_preset(args.lighting), noise=SENSORS[args.sensor](),
    )
    per_object = len(plan["views"]) if args.plan is not None else args.frames
    total = (args.frames * args.arm_sweeps + per_object * len(args.objects) + (args.background_frames or args.frames)
             + args.scenes)
    with tqdm(total=total, unit="frame", desc="synth", file=sys.stderr) as bar:
        summary = make_dataset(args.out, config, progress=bar.update)
    print(f"wrote {summary.frames} frames in {len(summary.sweeps)} sweeps to {summary.root} "
          f"({summary.render_s / max(summary.frames, 1) * 1000:.0f} ms/frame)")
    if summary.scenes:
        print(f"{summary.scenes} in-context scenes: {summary.root / 'scenes'} (COCO: scenes/coco.json)")
    print(f"contact sheet: {summary.contact_sheet}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
