"""Planned sweeps against the default wrist sweep, and next best views against random ones (issue 37).

For each robot (the demo robot with its head camera, the Panda with synth's stand camera, the LBR Med7 with the
camera of its real frames in ``../shared/assets``) and each object::

    synth (the default wrist sweep of N frames, every object)  ->  collect  ->  default_out
    per object: plan default --views N --object-size D  ->  synth --plan (that object)  ->  collect

(D: the object's bounding-sphere diameter, as a user recording it gives it) and, per sweep: the observed share of
the object's true surface (the synthetic mesh in the gripper frame, points
observed as ``planning.coverage.observed_by`` counts them: facing the camera within 75 deg, first on the camera's
ray, no link before them), the object mIoU by DESIGN.md's rule (report.json ``metrics.contract``), the mean predicted
IoU (``quality``), and the share of frames whose object lies in front of the robot's links (its true mesh rendered:
more than a third of its pixels have a link behind them, the predicted quality's ``in_front_share``). Then the next
best views: K views planned from the default run's output (``plan --from``: they see the model's hull) against K
random feasible views (20 draws of K among the sampled configurations that pass every check, seeded), each scored by
what it adds to the true surface observed.

The objects are ``--objects`` (default: the check objects, run once on the final planner: apple, marker, plate,
brick); ``--dev`` runs the development objects (``DEV_OBJECTS``) instead. Writes WORK/bench_plan.md / .json.

    .venv/bin/python scripts/bench_plan.py --work WORK [--robots demo panda med7] [--views 12] [--size 320x240]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "assets"

from rslos3d.imageio import write_json_atomic, write_text_atomic  # noqa: E402
from rslos3d.planning.config import PlanConfig  # noqa: E402
from rslos3d.planning.coverage import observed_by, surface_samples  # noqa: E402
from rslos3d.planning.kinematics import PlanRobot  # noqa: E402
from rslos3d.planning.planner import make_planner  # noqa: E402
from rslos3d.planning.views import scoring_camera  # noqa: E402
from rslos3d.robot import RobotModel  # noqa: E402
from rslos3d.robot_render import render_robot  # noqa: E402
from rslos3d.sweep import read_sweep  # noqa: E402
from rslos3d.transforms import inv_T  # noqa: E402

DEV_OBJECTS = ("mug", "banana", "bowl", "hammer", "can")
"""The objects the planner was developed on (bowl, hammer and can were the first check set: run once, then looked at,
so development objects since)."""
CHECK_OBJECTS = ("apple", "marker", "plate", "brick")
IN_FRONT_SHARE = 1 / 3
"""A frame counts as "the object in front of links" above this share of its object pixels (``QualityConfig``)."""


def robot_setup(name: str, work: Path, size: str) -> list[str]:
    """synth's options for the robot ``name`` (files it needs written under ``work``)."""
    if name == "demo":
        return []
    if name == "panda":
        return ["--robot", str(SHARED / "robots" / "panda" / "panda.urdf")]
    if name == "med7":
        from rslos3d.testing import write_med7_sweep

        sweep = write_med7_sweep(SHARED, work / "med7_real")
        frames = json.loads((sweep / "sweep.json").read_text())["frames"]
        home = {j: float(np.mean([f["joints"][j] for f in frames])) for j in frames[0]["joints"]}
        wrist = ("lbr_A5", "lbr_A6", "lbr_A7")
        profile = {"camera": "mount", "homes": [home], "sweep_joints": list(wrist),
                   "sweep_ranges": {j: [home[j] - 0.8, home[j] + 0.8] for j in wrist}}
        (work / "med7_profile.json").write_text(json.dumps(profile))
        return ["--robot", str(SHARED / "robots" / "lbr_med7" / "med7.urdf"), "--camera",
                str(work / "med7_real" / "calib" / "zed2i_left.json"), "--profile", str(work / "med7_profile.json")]
    raise SystemExit(f"unknown robot {name}")


def run(command: list, log: Path) -> float:
    start = time.perf_counter()
    with open(log, "ab") as handle:
        result = subprocess.run([sys.executable, *map(str, command)], stdout=handle, stderr=handle, cwd=REPO)
    if result.returncode != 0:
        raise SystemExit(f"failed ({result.returncode}): {' '.join(map(str, command))}; see {log}")
    return time.perf_counter() - start


def true_mesh(sweep_root: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A synthetic sweep's true object mesh: vertices (V, 3) in the object's frame, faces (F, 3), T_gripper_object."""
    import trimesh

    data = json.loads((sweep_root / "sweep.json").read_text())["synth"]
    mesh = trimesh.load(sweep_root / data["object_mesh"], process=False)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), np.array(data["T_gripper_object"])


def in_gripper(sweep_root: Path) -> tuple[np.ndarray, np.ndarray]:
    """The true mesh's vertices in the gripper frame and its faces."""
    vertices, faces, T = true_mesh(sweep_root)
    return vertices @ T[:3, :3].T + T[:3, 3], faces


def sphere_diameter(vertices: np.ndarray) -> float:
    """The diameter of the bounding sphere about the vertices' box centre, m."""
    centre = (vertices.min(0) + vertices.max(0)) / 2
    return float(2 * np.linalg.norm(vertices - centre, axis=1).max())


def true_surface(sweep_root: Path, count: int) -> tuple[np.ndarray, np.ndarray, object, object]:
    """Points, normals and the ray casting scene of a synthetic sweep's true object mesh in the gripper frame; the
    mesh itself (vertices, faces) for the in-front test."""
    vertices, faces = in_gripper(sweep_root)
    points, normals, scene = surface_samples(vertices, faces, count)
    return points, normals, scene, (vertices, faces)


def in_front_share(planner, views, mesh_gripper) -> float:
    """The share of views whose object (its true mesh, rendered) has a link behind more than a third of its
    pixels."""
    import open3d as o3d

    vertices, faces = mesh_gripper
    camera = planner.robot.camera
    low = scoring_camera(camera, planner.config)
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(o3d.core.Tensor(low.K), o3d.core.Tensor(np.eye(4)),
                                                              low.width, low.height)  # the same for every view
    counted = 0
    for b in range(len(views.object_camera_m)):
        T_camera_gripper = inv_T(views.T_base_camera[b]) @ views.T_base_gripper[b]
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor((vertices @ T_camera_gripper[:3, :3].T + T_camera_gripper[:3, 3])
                                            .astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
        depth = scene.cast_rays(rays)["t_hit"].numpy()
        on_object = np.isfinite(depth)
        if not on_object.any():
            continue
        robot = render_robot(planner.mesh, {k: t[b] for k, t in views.T_base_link.items()}, views.T_base_camera[b],
                             low).depth_m
        behind = on_object & np.isfinite(robot) & (robot > depth + 0.01)
        counted += behind.sum() / on_object.sum() > IN_FRONT_SHARE
    return counted / max(1, len(views.object_camera_m))


def object_size(sweep_root: Path) -> float:
    """The diameter of the bounding sphere (about the box centre) of a synthetic sweep's true object, m."""
    return sphere_diameter(true_mesh(sweep_root)[0])


def planner_for(sweep_root: Path, config: PlanConfig):
    from dataclasses import replace

    sweep = read_sweep(sweep_root)
    robot = RobotModel(sweep.robot.urdf)
    vertices, _ = in_gripper(sweep_root)
    centre = (vertices.min(0) + vertices.max(0)) / 2
    return sweep, robot, make_planner(PlanRobot.of(robot, sweep.camera, sweep.robot.gripper_link, centre),
                                      replace(config, object_size_m=sphere_diameter(vertices)))


def sweep_figures(out: Path, sweep_root: Path, config: PlanConfig) -> dict:
    """Coverage, mIoU, predicted IoU and the in-front share of one labelled synthetic object sweep."""
    report = json.loads((out / "report.json").read_text())
    name = sweep_root.name
    sweep, robot, planner = planner_for(sweep_root, config)
    q = np.array([robot.joint_vector(f.joints) for f in sweep.frames])
    views = planner.robot.views(q)
    points, normals, scene, mesh = true_surface(sweep_root, config.coverage_points)
    seen = observed_by(planner, views, points, normals, scene)
    per_object = report["metrics"]["contract"]["per_object"]
    return {"frames": len(q), "coverage": float(seen.any(axis=0).mean()),
            "object_miou": (per_object.get(sweep.object) or {}).get("iou"),
            "predicted_iou": report["sweeps"][name].get("predicted_iou"),
            "in_front_share": in_front_share(planner, views, mesh)}


def next_best_figures(default_out: Path, sweep_root: Path, config: PlanConfig, views: int, work: Path,
                      log: Path) -> dict:
    """K next best views (``plan --from``) against K random feasible views: what each adds to the true surface."""
    nbv_path = work / f"nbv_{sweep_root.name}.json"
    seconds = run(["-m", "rslos3d.plan", "--from", default_out, "--sweep", sweep_root.name, "--views", views,
                   "--out", nbv_path], log)
    plan = json.loads(nbv_path.read_text())
    sweep, robot, planner = planner_for(sweep_root, config)
    points, normals, scene, _ = true_surface(sweep_root, config.coverage_points)
    recorded = np.array([robot.joint_vector(f.joints) for f in sweep.frames])
    before = observed_by(planner, planner.robot.views(recorded), points, normals, scene).any(axis=0)
    planned_q = np.array([robot.joint_vector(v["joints"]) for v in plan["views"]])
    planned = observed_by(planner, planner.robot.views(planned_q), points, normals, scene).any(axis=0) \
        if len(planned_q) else np.zeros_like(before)
    rng = np.random.default_rng(config.seed + 7)
    feasible, _, _ = planner.feasible(np.random.default_rng(config.seed))  # the sampled configurations that pass
    gains = []
    for _ in range(20):  # 20 draws of K random feasible views
        pick = rng.choice(len(feasible), size=min(views, len(feasible)), replace=False)
        seen = observed_by(planner, planner.robot.views(feasible[pick]), points, normals, scene).any(axis=0)
        gains.append(float((before | seen).mean() - before.mean()))
    return {"before": float(before.mean()), "planned_gain": float((before | planned).mean() - before.mean()),
            "random_gain_mean": float(np.mean(gains)), "random_gain_max": float(np.max(gains)),
            "planned_views": len(planned_q), "plan_s": seconds}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--robots", nargs="+", default=["demo", "panda", "med7"])
    parser.add_argument("--objects", nargs="+", default=None)
    parser.add_argument("--dev", action="store_true", help="the development objects")
    parser.add_argument("--views", type=int, default=12)
    parser.add_argument("--nbv-views", type=int, default=4)
    parser.add_argument("--size", default="320x240", help="image size of the synthetic sweeps (Med7: its aspect)")
    args = parser.parse_args()
    objects = args.objects or list(DEV_OBJECTS if args.dev else CHECK_OBJECTS)
    config = PlanConfig()
    results: dict = {"objects": objects, "views": args.views, "nbv_views": args.nbv_views, "robots": {}}
    for name in args.robots:
        work = args.work / name
        work.mkdir(parents=True, exist_ok=True)
        log = work / "log.txt"
        options = robot_setup(name, work, args.size)
        size = args.size if name != "med7" else "480x270"
        rest = ["--frames", args.views, "--arm-sweeps", 1, "--background-frames", 2, "--size", size]
        common = ["--objects", *objects, *rest]
        timings = {}
        timings["synth_default"] = run(["-m", "rslos3d.synth", "--out", work / "default", *options, *common], log)
        timings["collect_default"] = run(["-m", "rslos3d.collect", work / "default", "--out", work / "default_out",
                                          "--arm-mask", "model"], log)
        profile = options[options.index("--profile"):][:2] if "--profile" in options else []
        entry: dict = {"timings_s": timings, "objects": {}}
        for obj in objects:  # a plan per object, for its size (what a user recording it would give --object-size)
            sweep = f"object_{obj}"
            size = object_size(work / "default" / "sweeps" / sweep)
            plan_path = work / f"plan_{obj}.json"
            timings[f"plan_{obj}"] = run(["-m", "rslos3d.plan", work / "default", "--views", args.views,
                                          "--object-size", f"{size:.3f}", "--out", plan_path], log)
            planned = work / f"planned_{obj}"
            run(["-m", "rslos3d.synth", "--out", planned, "--plan", plan_path, *profile,
                 "--objects", obj, *rest], log)
            timings[f"collect_planned_{obj}"] = run(["-m", "rslos3d.collect", planned, "--out", work /
                                                     f"planned_{obj}_out", "--arm-mask", "model"], log)
            plan = json.loads(plan_path.read_text())
            entry["objects"][obj] = {
                "object_size_m": round(size, 3), "plan_seconds": plan["seconds"], "planned_views": len(plan["views"]),
                "dropped": len(plan["dropped"]),
                "default": sweep_figures(work / "default_out", work / "default" / "sweeps" / sweep, config),
                "planned": sweep_figures(work / f"planned_{obj}_out", planned / "sweeps" / sweep, config),
                "next_best": next_best_figures(work / "default_out", work / "default" / "sweeps" / sweep, config,
                                               args.nbv_views, work, log)}
        entry["timings_s"] = {k: round(v, 1) for k, v in timings.items()}
        results["robots"][name] = entry
        write_json_atomic(args.work / "bench_plan.json", results)
        print(json.dumps(entry, indent=1), flush=True)
    write_text_atomic(args.work / "bench_plan.md", markdown(results))
    print(markdown(results))
    return 0


def markdown(results: dict) -> str:
    def f(x):
        return "-" if x is None else f"{x:.3f}"

    lines = [f"Objects {', '.join(results['objects'])}; {results['views']} views; next best: "
             f"{results['nbv_views']} views.", "",
             "| robot | object | coverage default -> planned | object mIoU default -> planned | predicted IoU "
             "default -> planned | in front of links default -> planned | next best gain (random mean / max of 20) |",
             "|---|---|---|---|---|---|---|"]
    for robot, entry in results["robots"].items():
        for obj, o in entry["objects"].items():
            d, p, n = o["default"], o["planned"], o["next_best"]
            lines.append(f"| {robot} | {obj} | {f(d['coverage'])} -> {f(p['coverage'])} | {f(d['object_miou'])} -> "
                         f"{f(p['object_miou'])} | {f(d['predicted_iou'])} -> {f(p['predicted_iou'])} | "
                         f"{d['in_front_share']:.0%} -> {p['in_front_share']:.0%} | {f(n['planned_gain'])} "
                         f"({f(n['random_gain_mean'])} / {f(n['random_gain_max'])}) |")
    lines += ["", "| robot | object | size m | plan s | planned views | dropped requests |",
              "|---|---|---|---|---|---|"]
    for robot, entry in results["robots"].items():
        for obj, o in entry["objects"].items():
            lines.append(f"| {robot} | {obj} | {o['object_size_m']} | {o['plan_seconds']} | {o['planned_views']} | "
                         f"{o['dropped']} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
