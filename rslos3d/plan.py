"""``python -m rslos3d.plan DATASET_OR_ROBOT --out PLAN.json``: a sweep to record, planned for the robot.

N joint configurations whose views keep the held object in the image, within the distance band, against background
rather than in front of the robot's links, seen from directions spread as widely as the robot reaches; collision-
free (links, the held object, the scene's boxes), ordered for a short checked path. Written as PLAN.json and
PLAN.csv (a header of the joint names, a row per view: radians, or metres for prismatic joints).

``python -m rslos3d.plan --from OUT --sweep SWEEP --views K --out NEXT.json``: the K views that observe the most of
what the sweep's views left unseen of its fused object (``OUT/clouds``). docs/cli/plan.md.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

from .camera import Camera, read_camera
from .cli import EXIT_FAILED, EXIT_OK, run_cli
from .errors import InputError
from .planning.collision import Box, read_scene_boxes
from .planning.config import PlanConfig
from .planning.kinematics import PlanRobot
from .planning.plan_file import plan_document, write_plan
from .planning.planner import Plan, make_planner, plan_sweep
from .robot import RobotModel


def build_parser() -> argparse.ArgumentParser:
    defaults = PlanConfig()
    parser = argparse.ArgumentParser(prog="python -m rslos3d.plan", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("source", nargs="?", type=Path,
                        help="a dataset or sweep folder (robot, gripper and camera from its sweeps) or a URDF file")
    parser.add_argument("--out", type=Path, required=True, help="PLAN.json to write (PLAN.csv beside it)")
    parser.add_argument("--camera", type=Path, help="camera file (rslos3d.camera/1: intrinsics and mount); needed "
                                                    "with a URDF, replaces a dataset's")
    parser.add_argument("--gripper-link", help="the link holding the object (default: the sweeps', or the URDF's "
                                               "gripper as synth finds it)")
    parser.add_argument("--grasp-point", type=float, nargs=3, metavar=("X", "Y", "Z"),
                        help="the object's centre in the gripper frame, m (default: synth's grasp point)")
    parser.add_argument("--views", type=int, default=defaults.views, help="views to plan (default: %(default)s)")
    parser.add_argument("--object-size", type=float, default=None, metavar="M",
                        help=f"the held object's diameter, m (default {defaults.object_size_m:g}; with --from: the "
                             "fused model's)")
    parser.add_argument("--distance", type=float, nargs=2, default=defaults.distance_m, metavar=("NEAR", "FAR"),
                        help="camera-to-object distance band, m (default: %(default)s)")
    parser.add_argument("--scene", type=Path, help="JSON of boxes the robot must not touch ({\"boxes\": [{\"name\", "
                                                   "\"center_m\", \"size_m\", \"rpy_rad\"}]}, base frame)")
    parser.add_argument("--candidates", type=int, default=defaults.candidates,
                        help="joint configurations sampled (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--from", dest="from_out", type=Path, metavar="OUT",
                        help="next best views for a sweep of this collect output")
    parser.add_argument("--sweep", help="with --from: the object sweep")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_cli(lambda: _plan(args))


def _plan(args: argparse.Namespace) -> int:
    config = PlanConfig(views=args.views, object_size_m=args.object_size or PlanConfig().object_size_m,
                        distance_m=tuple(args.distance), candidates=args.candidates, seed=args.seed)
    boxes = read_scene_boxes(args.scene) if args.scene else ()
    if args.from_out is not None:
        return _next_best(args, config, boxes)
    if args.source is None:
        raise InputError(None, "source", "a dataset or sweep folder or a URDF file (or --from OUT --sweep S)")
    robot, camera, gripper = _robot_of(args.source, args.camera, args.gripper_link)
    grasp = np.array(args.grasp_point) if args.grasp_point else _grasp_point(robot, gripper, config.object_size_m)
    planner = make_planner(PlanRobot.of(robot, camera, gripper, grasp), config, boxes)
    plan = plan_sweep(planner, _say)
    _report(write_plan(args.out, plan_document(plan, planner)), plan, config)
    return EXIT_OK if plan.views else EXIT_FAILED


def _next_best(args: argparse.Namespace, config: PlanConfig, boxes: tuple[Box, ...]) -> int:
    from .planning.coverage import hull_surface, next_best_views
    from .report import read_report
    from .sweep import read_sweep

    if not args.sweep:
        raise InputError(None, "--sweep", "the object sweep of --from OUT to plan the next views of")
    out = args.from_out
    report = read_report(out)
    entry = report.sweeps.get(args.sweep)
    if entry is None or entry.root is None:
        raise InputError(out / "report.json", "sweeps", f"the sweep '{args.sweep}' with its folder",
                         ", ".join(report.sweeps) or "none")
    sweep = read_sweep(entry.root)
    cloud = _cloud_of(out, args.sweep)
    robot = RobotModel(sweep.robot.urdf)
    camera = read_camera(args.camera) if args.camera else sweep.camera
    centre = (cloud.min(axis=0) + cloud.max(axis=0)) / 2
    size = args.object_size or float(2 * np.linalg.norm(cloud - centre, axis=1).max())
    config = replace(config, object_size_m=size)
    planner = make_planner(PlanRobot.of(robot, camera, sweep.robot.gripper_link, centre), config, boxes)
    labelled = {o.id for o in entry.outcomes if o.status == "labelled"}
    recorded = np.array([robot.joint_vector(f.joints) for f in sweep.frames if f.id in labelled]).reshape(
        -1, len(robot.joint_names))
    points, normals, scene = hull_surface(cloud, config.coverage_points, config.seed)
    _say(f"{len(recorded)} recorded views; the model's hull {len(points)} points; planning {config.views} more")
    plan = next_best_views(planner, recorded, points, normals, scene, config.views)
    document = plan_document(plan, planner, {"out": str(out.resolve()), "sweep": args.sweep})
    _report(write_plan(args.out, document), plan, config)
    assert plan.coverage is not None
    print(f"observed share of the model's hull: {plan.coverage['observed_before']:.3f} -> "
          f"{plan.coverage['observed_after']:.3f}")
    return EXIT_OK


def _robot_of(source: Path, camera_path: Path | None, gripper: str | None) -> tuple[RobotModel, Camera, str]:
    """The robot, camera and gripper link a plan is for, from a dataset / sweep folder or a URDF."""
    from .sweep import find_sweeps
    from .synth.profile import derive_profile

    if source.is_file():
        if camera_path is None:
            raise InputError(source, "--camera", "a camera file with a URDF (its intrinsics and mount)", "none given")
        robot = RobotModel(source)
        return robot, read_camera(camera_path), gripper or derive_profile(robot).gripper_link
    sweeps = find_sweeps([source])
    if not sweeps:
        raise InputError(source, None, "a dataset or sweep folder with sweeps, or a URDF file", "no sweep")
    sweep = next((s for s in sweeps if s.kind == "object"), sweeps[0])
    robot = RobotModel(sweep.robot.urdf)
    camera = read_camera(camera_path) if camera_path else sweep.camera
    return robot, camera, gripper or sweep.robot.gripper_link


def _grasp_point(robot: RobotModel, gripper: str, size_m: float) -> np.ndarray:
    """The held object's centre in the gripper frame: synth's grasp point (the robot's synth profile, shipped or
    derived, where it is for this gripper), moved along the approach axis by how far an object ``size_m`` across
    reaches past the fingers (half its size less their length: a gripper holds a long object by its end, the rest
    beyond the fingertips, as synth places it); else 8 cm along the gripper's z (collect's held region,
    ``ForegroundConfig.grasp_offset_m``)."""
    from .foreground import ForegroundConfig
    from .synth.profile import profile_for

    profile = profile_for(robot)
    if profile.gripper_link != gripper:
        return np.array([0.0, 0.0, ForegroundConfig().grasp_offset_m])
    approach = np.array(profile.approach_axis_gripper)
    return np.array(profile.grasp_point_gripper_m) + approach * max(0.0, size_m / 2 - profile.finger_length_m)


def _cloud_of(out: Path, sweep: str) -> np.ndarray:
    """The fused cloud's points (gripper frame) of ``sweep`` in ``out/clouds``."""
    import trimesh

    from .imageio import read_json

    fusion_path = out / "clouds" / "fusion.json"
    if not fusion_path.is_file():
        raise InputError(fusion_path, None, "the fused clouds of a collect run (clouds/fusion.json)", "no such file")
    fusion = read_json(fusion_path)
    objects = fusion.get("objects", {}) if isinstance(fusion, dict) else {}
    entry = next((e for e in objects.values() if isinstance(e, dict) and e.get("sweep") == sweep), None)
    if entry is None or not entry.get("cloud"):
        why = entry.get("reason") if entry else "no entry"
        raise InputError(fusion_path, f"objects (sweep {sweep})", "a fused cloud of the sweep", why)
    cloud = trimesh.load(out / "clouds" / entry["cloud"], process=False)
    points = np.asarray(getattr(cloud, "vertices", np.zeros((0, 3))))
    if len(points) < 4:
        raise InputError(out / "clouds" / entry["cloud"], None, "a cloud of at least 4 points", len(points))
    return points


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _report(paths: tuple[Path, Path], plan: Plan, config: PlanConfig) -> None:
    reasons = Counter(d.kind for d in plan.dropped)
    print(f"{len(plan.views)} of {config.views} views planned ({plan.feasible_samples} of {config.candidates} sampled "
          f"configurations feasible) in {plan.seconds:.1f} s -> {paths[0]}, {paths[1]}")
    if plan.views:
        px = [v.quality.object_px for v in plan.views]
        print(f"object {min(px):.0f}-{max(px):.0f} px at 640 wide, "
              f"{min(v.quality.distance_m for v in plan.views):.2f}-{max(v.quality.distance_m for v in plan.views):.2f}"
              f" m; in front of links at most {max(v.quality.in_front_share for v in plan.views):.0%} of its pixels")
    if plan.dropped:
        print(f"{len(plan.dropped)} requested views dropped (reasons in PLAN.json): "
              + "; ".join(f"{n} {kind}" for kind, n in reasons.most_common()))
    collisions = [s for s in plan.path if s.collision]
    print(f"path: {sum(s.joint_distance for s in plan.path):.2f} (rad + m) over {len(plan.path)} motions, "
          + (f"{len(collisions)} with a collision (see PLAN.json's path)" if collisions else "collision-free"))
    if plan.rejected_samples and plan.feasible_samples < config.candidates // 10:
        print("samples not feasible: " + "; ".join(f"{n} {kind}" for kind, n in plan.rejected_samples.items()))
    if len(plan.views) < config.views:
        print(f"warning: only {len(plan.views)} usable views found (asked {config.views}): more --candidates, "
              "a wider --distance band or a smaller --object-size may find more", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
