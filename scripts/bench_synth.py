"""Benchmark of ``rslos3d.synth`` at 640x480: frames per second and peak memory, demo robot and Panda.

Each configuration runs in a fresh subprocess (for its own peak memory) twice: on one core
(Open3D, BLAS and OpenMP limited to one thread, the process pinned to one CPU) — the
per-core figure the target is stated in — and on all cores. Beside it, in the same process,
the reference: a bare Open3D ray cast of the same scene (primary rays only, no shading, noise
or files), the floor any ray-cast renderer pays.

    .venv/bin/python scripts/bench_synth.py [--frames N] [--robot demo|panda ...]

Target (issue 2): rendering 640x480 takes at most 150 ms per frame per core. "Rendering" is the
render and depth_noise stages; pose planning and PNG encoding are reported beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROBOTS = {"demo": None, "panda": REPO.parent / "shared" / "assets" / "robots" / "panda" / "panda.urdf"}
TARGET_MS_PER_CORE = 150.0


def worker(robot: str, frames: int, one_core: bool) -> dict:
    if one_core:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    import numpy as np
    import open3d as o3d

    import rslos3d.synth.render as render_module
    from rslos3d.geometry import pixel_rays
    from rslos3d.synth.dataset import SynthConfig, make_dataset

    render_module.RAYCAST_THREADS = 1 if one_core else 0
    config = SynthConfig(robot_urdf=ROBOTS[robot], objects=("mug",), frames_per_sweep=frames, arm_sweeps=1,
                         background_frames=frames, size=(640, 480), seed=0)
    with tempfile.TemporaryDirectory() as out:
        summary = make_dataset(out, config)

        # Reference: the same robot scene ray cast once per frame, nothing else.
        from rslos3d.robot import RobotModel
        from rslos3d.sweep import read_dataset
        from rslos3d.synth.dataset import SceneRenderer

        sweep = read_dataset(out).by_kind("arm")[0]
        model = RobotModel(sweep.robot.urdf)
        scene_renderer = SceneRenderer(model, sweep.camera, config, np.random.default_rng(0), sweep.robot.gripper_link)
        start = time.perf_counter()
        for frame in sweep.frames:
            placed, T_base_camera = scene_renderer.placed(model.joint_vector(frame.joints))
            bare = render_module.build_scene(placed)
            directions = pixel_rays(sweep.camera).reshape(-1, 3) @ T_base_camera[:3, :3].T.astype(np.float32)
            rays = np.concatenate([np.broadcast_to(T_base_camera[:3, 3].astype(np.float32), directions.shape),
                                   directions], 1)
            bare.cast_rays(o3d.core.Tensor(rays), nthreads=render_module.RAYCAST_THREADS)
        reference_ms = (time.perf_counter() - start) / len(sweep.frames) * 1000
    return {
        "robot": robot, "one_core": one_core, "frames": summary.frames,
        "ms_per_frame": summary.render_s / summary.frames * 1000, "stage_ms": summary.stage_ms,
        "reference_raycast_ms": reference_ms, "setup_s": summary.setup_s,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=8, help="frames per sweep (3 sweeps: arm, background, object)")
    parser.add_argument("--robot", nargs="+", default=["demo", "panda"], choices=sorted(ROBOTS))
    parser.add_argument("--worker", nargs=2, metavar=("ROBOT", "ONE_CORE"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker[0], args.frames, args.worker[1] == "1")))
        return 0

    results = []
    for robot in args.robot:
        if ROBOTS[robot] is not None and not ROBOTS[robot].is_file():
            print(f"skipping {robot}: {ROBOTS[robot]} not found")
            continue
        for one_core in (True, False):
            env = dict(os.environ)
            if one_core:
                env.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
            output = subprocess.run([sys.executable, __file__, "--frames", str(args.frames), "--worker", robot,
                                     "1" if one_core else "0"], env=env, capture_output=True, text=True, check=True)
            results.append(json.loads(output.stdout.strip().splitlines()[-1]))

    print(f"\nrslos3d.synth at 640x480, {args.frames} frames x 3 sweeps per run (cores: {os.cpu_count()})\n")
    print("| robot | cores | ms/frame | frames/s | bare ray cast ms | ratio | peak RSS MB | per-stage ms |")
    print("|---|---|---|---|---|---|---|---|")
    for r in results:
        stages = ", ".join(f"{k} {v:.1f}" for k, v in r["stage_ms"].items())
        cores = "1" if r["one_core"] else str(os.cpu_count())
        print(f"| {r['robot']} | {cores} | {r['ms_per_frame']:.1f} | {1000 / r['ms_per_frame']:.2f} | "
              f"{r['reference_raycast_ms']:.1f} | {r['ms_per_frame'] / r['reference_raycast_ms']:.2f} | "
              f"{r['peak_rss_mb']:.0f} | {stages} |")
    print()
    for r in results:
        if r["one_core"]:
            rendering = r["stage_ms"]["render"] + r["stage_ms"]["depth_noise"]
            verdict = "meets" if rendering <= TARGET_MS_PER_CORE else "MISSES"
            print(f"{r['robot']}: rendering (ray cast, shading, depth noise) {rendering:.1f} ms per frame per core "
                  f"{verdict} the {TARGET_MS_PER_CORE:.0f} ms target; end to end with pose planning and PNG "
                  f"encoding {r['ms_per_frame']:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
