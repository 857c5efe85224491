"""Benchmark of the calibration check: injected camera-mount errors recovered, against Open3D's ICP.

    .venv/bin/python scripts/bench_calib.py [--work DIR] [--frames 10] [--size 640x480] [--no-real]

Renders a synthetic arm sweep (``synth --frames N --arm-sweeps 1`` at ``--size``), injects known
errors of 1-3 cm and 1-3 deg into its camera file, and runs ``rslos3d.calib.check`` on each:
the recovered camera's distance from the true one (mm, deg), the check's wall time and its
per-stage seconds. With ../shared present it does the same on the real LBR Med7 / ZED 2i
frames: the provided calibration (HT_left_dr) and the same shifted by 2 cm / 2 deg, measured
against the provided one.

Side by side in the same run, the reference: Open3D's point-to-plane ``registration_icp``
(Tukey robust kernel, the same shrinking correspondence distance) of the same frames'
readings, all frames stacked, against points sampled on each frame's posed model. It has no
silhouette term and no depth scale, and matches any frame's readings to any frame's model.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "assets"

from rslos3d.calibration import CalibConfig  # noqa: E402
from rslos3d.calibration_check import check  # noqa: E402
from rslos3d.camera import read_camera, write_camera  # noqa: E402
from rslos3d.geometry import back_project  # noqa: E402
from rslos3d.robot import RobotModel  # noqa: E402
from rslos3d.robot_render import posed_vertices, robot_mesh  # noqa: E402
from rslos3d.sweep import find_sweeps  # noqa: E402
from rslos3d.transforms import T_from_twist, inv_T, rotation_angle_deg  # noqa: E402


def _error(rotation_deg: float, translation_m: float, axis_seed: int) -> np.ndarray:
    """A rigid error of the given size about / along directions drawn from ``axis_seed``."""
    rng = np.random.default_rng(axis_seed)
    r, t = rng.normal(size=3), rng.normal(size=3)
    return T_from_twist(np.concatenate([np.radians(rotation_deg) * r / np.linalg.norm(r),
                                        translation_m * t / np.linalg.norm(t)]))


INJECTED = [(1.0, 0.01, 1), (2.0, 0.02, 2), (3.0, 0.03, 3), (1.0, 0.03, 4), (3.0, 0.01, 5)]
"""(deg, m, axis seed) of each synthetic error."""


def reference_icp(sweep_dir: Path, config: CalibConfig, max_frames: int) -> tuple[np.ndarray, float]:
    """Open3D point-to-plane ICP of the stacked readings onto the stacked posed model: (T_nominal_true, seconds)."""
    import open3d as o3d
    import trimesh

    sweep = next(iter(find_sweeps([sweep_dir])))
    robot = RobotModel(sweep.robot.urdf)
    mesh = robot_mesh(robot)
    records = [sweep.frames[i] for i in np.unique(np.linspace(0, len(sweep.frames) - 1, max_frames).astype(int))]
    start = time.perf_counter()
    source, target, normals = [], [], []
    for record in records:
        depth_m = sweep.load_depth_m(record)
        T_base_link = robot.forward_kinematics(robot.joint_vector(record.joints, sweep.json_path))
        T_camera_base = inv_T(robot.camera_pose(T_base_link, sweep.camera))
        vertices = posed_vertices(mesh, {link: T_camera_base @ T_base_link[link] for link in mesh.links})
        posed = trimesh.Trimesh(vertices, mesh.triangles, process=False)
        samples, faces = trimesh.sample.sample_surface(posed, 20000, seed=0)
        target.append(samples)
        normals.append(posed.face_normals[faces])
        points = back_project(depth_m, sweep.camera).reshape(-1, 3)
        points = points[np.all(np.isfinite(points), axis=1)]
        source.append(points[:: max(1, len(points) // 20000)])
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(source).astype(np.float64)))
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(target)))
    tgt.normals = o3d.utility.Vector3dVector(np.concatenate(normals))
    C = np.eye(4)
    reg = o3d.pipelines.registration
    for i in range(config.icp_iterations):
        gate = config.gate_start_m * (config.gate_end_m / config.gate_start_m) ** (i / (config.icp_iterations - 1))
        estimation = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=gate / 2))
        C = reg.registration_icp(src, tgt, gate, C, estimation,
                                 reg.ICPConvergenceCriteria(max_iteration=1)).transformation
    return np.asarray(C), time.perf_counter() - start


def _apart(T: np.ndarray) -> tuple[float, float]:
    return 1000 * float(np.linalg.norm(T[:3, 3])), rotation_angle_deg(T)


def _run(name: str, sweep_dir: Path, T_error: np.ndarray, max_frames: int, out: Path) -> dict:
    """Our check and the reference on one sweep whose nominal camera is the truth @ T_error."""
    config = CalibConfig()
    start = time.perf_counter()
    result = check(list(find_sweeps([sweep_dir])), config, max_frames, out / _slug(name) / "overlays")[0]
    seconds = time.perf_counter() - start
    ours = _apart(T_error @ np.array(result["model_based"]["T_nominal_true"]))
    C_ref, ref_seconds = reference_icp(sweep_dir, config, max_frames)
    reference = _apart(T_error @ C_ref)
    return {"name": name, "injected": _apart(T_error), "ours": ours, "reference": reference,
            "verdict": result["verdict"],
            "seconds": seconds, "reference_seconds": ref_seconds, "frames": len(result["frames_used"]),
            "stage_s": dict(result["stage_s"])}


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name)


def _camera_copy(dataset: Path, work: Path, T_error: np.ndarray) -> Path:
    """A copy of the dataset's arm sweep with the camera file's mount multiplied by T_error."""
    if work.exists():
        shutil.rmtree(work)
    shutil.copytree(dataset, work)
    sweep = work / "sweeps" / "arm_00"
    camera_path = (sweep / json.loads((sweep / "sweep.json").read_text())["camera"]).resolve()
    camera = read_camera(camera_path)
    write_camera(camera_path,
                 type(camera)(camera.width, camera.height, camera.K, camera.distortion, camera.depth_unit_m,
                                          camera.mount_link, camera.T_link_camera @ T_error))
    return sweep


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, default=Path("bench_calib"))
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--no-real", action="store_true", help="skip the real Med7 frames")
    args = parser.parse_args(argv)
    from rslos3d.synth.__main__ import main as synth_main

    dataset = args.work / "synthetic"
    if not (dataset / "sweeps" / "arm_00" / "sweep.json").exists():
        assert synth_main(["--out", str(dataset), "--frames", str(args.frames), "--size", args.size, "--objects", "mug",
                           "--arm-sweeps", "1", "--background-frames", "1"]) == 0
    rows = []
    for deg, m, seed in INJECTED:
        T_error = _error(deg, m, seed)
        sweep = _camera_copy(dataset, args.work / "injected", T_error)
        rows.append(_run(f"synthetic {1000 * m:.0f} mm / {deg:g} deg", sweep, T_error, args.frames,
                         args.work / "report"))
        print(_row(rows[-1]), flush=True)
    if not args.no_real and SHARED.exists():
        from rslos3d.testing import write_med7_sweep

        shifted = T_from_twist(np.array([np.radians(2) / np.sqrt(2), np.radians(2) / np.sqrt(2), 0,
                                         0.02 / np.sqrt(3), 0.02 / np.sqrt(3), -0.02 / np.sqrt(3)]))
        for name, T_error in (("Med7 provided", np.eye(4)), ("Med7 provided + 2 cm / 2 deg", shifted)):
            sweep = write_med7_sweep(SHARED, args.work / _slug(name), T_correction=T_error)
            rows.append(_run(name, sweep, T_error, args.frames, args.work / "report"))
            print(_row(rows[-1]), flush=True)
    lines = ["| case | frames | injected mm / deg | ours: left mm / deg | reference: left mm / deg | verdict | "
             "ours s | reference s |",
             "|---|---|---|---|---|---|---|---|"] + [_row(r) for r in rows]
    stages = sorted({s for r in rows for s in r["stage_s"]}, key=lambda s: list(rows[0]["stage_s"]).index(s)
                    if s in rows[0]["stage_s"] else 99)
    lines += ["", "| case | " + " | ".join(f"{s} s" for s in stages) + " |", "|---|" + "---|" * len(stages)]
    lines += [f"| {r['name']} | " + " | ".join(f"{r['stage_s'].get(s, 0):.2f}" for s in stages) + " |" for r in rows]
    print("\n".join(lines))
    (args.work / "report").mkdir(parents=True, exist_ok=True)
    (args.work / "report" / "bench_calib.md").write_text("\n".join(lines) + "\n")
    (args.work / "report" / "bench_calib.json").write_text(json.dumps(rows, indent=2))
    return 0


def _row(r: dict) -> str:
    return (f"| {r['name']} | {r['frames']} | {r['injected'][0]:.1f} / {r['injected'][1]:.2f} | {r['ours'][0]:.2f} / "
            f"{r['ours'][1]:.3f} | {r['reference'][0]:.2f} / {r['reference'][1]:.3f} | {r['verdict']} | "
            f"{r['seconds']:.1f} | {r['reference_seconds']:.1f} |")


if __name__ == "__main__":
    sys.exit(main())
