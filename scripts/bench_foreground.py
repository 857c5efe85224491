"""Benchmark of the foreground + refinement (640x480, 1280x720, ...): rslos3d's 3D pipeline against the paper's,
side by side.

Both run in this process on the same frames of the demo dataset (arm and object sweeps):

- rslos3d: depth back-projection and FK, 3D region growing (``segmenter='region'``), the default
  refinement (``depth_gated``);
- the paper's: Felzenszwalb on the depth image (sigma 0.5, k 800) and full-frame GrabCut
  (``refine='grabcut'``, no crop, full resolution).

Printed: per-stage milliseconds, frames per second on one process and on two worker processes
(the 2-core figure), the speed ratio, and the mean IoU (arm + object foreground) of each against
``gt/``; the real LBR Med7 frames' robot IoU for both when ../shared/assets is present; and the
check that GrabCut on a crop around Mr gives the same masks as on the full frame.

    .venv/bin/python scripts/bench_foreground.py [--dataset DATASET [DATASET ...]] [--frames N]

With several datasets (e.g. the demo at 640x480 and a 1280x720 render) each is measured in turn and a
side-by-side table ends the per-resolution ones.

Targets (issue 3): >= 10 frames/s on 2 cores, >= 5x the paper's pipeline with IoU no worse than
0.01 below it; robot IoU >= 0.95 on synthetic arm sweeps, arm + object >= 0.90 on object sweeps;
real Med7 mean >= 0.88 and every frame >= 0.80.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

from rslos3d.contract import LABEL_BACKGROUND, LABEL_IGNORE  # noqa: E402
from rslos3d.foreground import ForegroundConfig, link_volumes, segment_foreground  # noqa: E402
from rslos3d.refine import RefineConfig, refine  # noqa: E402
from rslos3d.robot import RobotModel  # noqa: E402
from rslos3d.sweep import Sweep, find_sweeps  # noqa: E402
from rslos3d.timing import StageTimer  # noqa: E402

OURS = (ForegroundConfig(), RefineConfig())
PAPER = (ForegroundConfig(segmenter="felzenszwalb"),
         RefineConfig(mode="grabcut", grabcut_crop=False, grabcut_scale=1.0))


def run(sweep: Sweep, frames, config, timer: StageTimer, robot: RobotModel, volumes) -> list[float]:
    """IoU (arm + object foreground vs gt) of each frame; stage times accumulate in ``timer``."""
    foreground_config, refine_config = config
    ious = []
    for frame in frames:
        data = sweep.load(frame)
        with timer("kinematics"):
            T = robot.forward_kinematics(robot.joint_vector(frame.joints))
            T_base_camera = robot.camera_pose(T, sweep.camera)
        with timer("foreground"):
            fg = segment_foreground(data.depth_m, T, T_base_camera, robot, volumes, sweep.camera,
                                    sweep.robot.gripper_link, sweep.kind == "object", foreground_config)
        with timer("refine"):
            mask = refine(fg.mask, data.rgb, data.depth_m, refine_config)
        truth = (data.gt != LABEL_BACKGROUND) & (data.gt != LABEL_IGNORE)
        ious.append((mask & truth).sum() / max((mask | truth).sum(), 1))
    return ious


def _worker(job):
    sweep_dir, frame_ids = job
    sweep = find_sweeps([sweep_dir])[0]
    robot = RobotModel(sweep.robot.urdf)
    frames = [f for f in sweep.frames if f.id in frame_ids]
    run(sweep, frames, OURS, StageTimer(), robot, link_volumes(robot, OURS[0]))
    return len(frames)


def _sampled(frames: tuple, count: int) -> tuple:
    """``count`` frames evenly spread over a sweep (all when it has fewer)."""
    return frames[:: max(1, len(frames) // count)][:count]


def measure(dataset: Path, frames_per_sweep: int) -> dict:
    """Both pipelines over ``dataset``'s arm and object sweeps (one process), then rslos3d on 2 worker processes;
    prints the per-stage table and returns the figures of the side-by-side summary."""
    if not (dataset / "sweeps").is_dir():
        from rslos3d.synth.dataset import SynthConfig, make_dataset

        print(f"rendering {dataset} ...")
        make_dataset(dataset, SynthConfig())
    sweeps = [s for s in find_sweeps([dataset]) if s.kind in ("arm", "object")]
    robot = RobotModel(sweeps[0].robot.urdf)
    volumes = link_volumes(robot)
    timers = {"rslos3d": StageTimer(), "paper": StageTimer()}
    ious = {name: {"arm": [], "object": []} for name in timers}
    n = 0
    for sweep in sweeps:
        frames = _sampled(sweep.frames, frames_per_sweep)
        n += len(frames)
        for name, config in (("rslos3d", OURS), ("paper", PAPER)):
            ious[name][sweep.kind] += run(sweep, frames, config, timers[name], robot, volumes)

    # Two worker processes over the same frames: throughput on 2 cores.
    jobs = [(s.root, {f.id for f in _sampled(s.frames, frames_per_sweep)}) for s in sweeps]
    start = time.perf_counter()
    with ProcessPoolExecutor(2) as pool:
        done = sum(pool.map(_worker, jobs))
    two_core_fps = done / (time.perf_counter() - start)

    size = f"{sweeps[0].camera.width}x{sweeps[0].camera.height}"
    print(f"\nforeground + refinement at {size}, {n} frames ({len(sweeps)} sweeps of {dataset.name})\n")
    print("| pipeline | kinematics ms | foreground ms | refine ms | total ms | frames/s (1 process) | "
          "arm robot IoU | object-sweep fg IoU |")
    print("|---|---|---|---|---|---|---|---|")
    totals = {}
    for name, timer in timers.items():
        stage = timer.per_frame_ms(n)
        totals[name] = sum(stage.values())
        print(f"| {name} | {stage['kinematics']:.1f} | {stage['foreground']:.1f} | {stage['refine']:.1f} | "
              f"{totals[name]:.1f} | {1000 / totals[name]:.1f} | {np.mean(ious[name]['arm']):.3f} | "
              f"{np.mean(ious[name]['object']):.3f} |")
    ratio = totals["paper"] / totals["rslos3d"]
    mean_ours = np.mean(ious["rslos3d"]["arm"] + ious["rslos3d"]["object"])
    mean_paper = np.mean(ious["paper"]["arm"] + ious["paper"]["object"])
    print(f"\nrslos3d on 2 worker processes: {two_core_fps:.1f} frames/s (target >= 10)")
    print(f"speed ratio rslos3d / paper: {ratio:.1f}x (target >= 5x); mean IoU {mean_ours:.3f} vs {mean_paper:.3f} "
          f"(target: no worse than 0.01 below)")
    return {"size": size, "frames": n, "ours_ms": totals["rslos3d"], "paper_ms": totals["paper"], "ratio": ratio,
            "two_core_fps": two_core_fps, "iou_ours": mean_ours, "iou_paper": mean_paper,
            "sweeps": sweeps, "robot": robot, "volumes": volumes}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", type=Path, nargs="+", default=[REPO / "demo" / "dataset"],
                        help="synth datasets, e.g. one at 640x480 and one at 1280x720 (measured one after the other)")
    parser.add_argument("--frames", type=int, default=8, help="frames per sweep")
    args = parser.parse_args()
    results = [measure(dataset, args.frames) for dataset in args.dataset]
    if len(results) > 1:
        print("\n| frames | rslos3d ms | paper ms | ratio | rslos3d frames/s, 1 process | 2 workers | "
              "IoU rslos3d | paper |")
        print("|---|---|---|---|---|---|---|---|")
        for r in results:
            print(f"| {r['size']} ({r['frames']}) | {r['ours_ms']:.1f} | {r['paper_ms']:.1f} | {r['ratio']:.1f}x | "
                  f"{1000 / r['ours_ms']:.1f} | {r['two_core_fps']:.1f} | {r['iou_ours']:.3f} | {r['iou_paper']:.3f} |")
    sweeps, robot, volumes = results[0]["sweeps"], results[0]["robot"], results[0]["volumes"]

    # GrabCut on the crop around Mr against the full frame: the same masks?
    sweep = sweeps[0]
    agreement, full_ms, crop_ms = [], 0.0, 0.0
    for frame in sweep.frames[:4]:
        data = sweep.load(frame)
        T = robot.forward_kinematics(robot.joint_vector(frame.joints))
        fg = segment_foreground(data.depth_m, T, robot.camera_pose(T, sweep.camera), robot, volumes, sweep.camera,
                                sweep.robot.gripper_link, False)
        t0 = time.perf_counter()
        full = refine(fg.mask, data.rgb, data.depth_m,
                      RefineConfig(mode="grabcut", grabcut_crop=False, grabcut_scale=1.0))
        t1 = time.perf_counter()
        crop = refine(fg.mask, data.rgb, data.depth_m,
                      RefineConfig(mode="grabcut", grabcut_crop=True, grabcut_scale=1.0))
        t2 = time.perf_counter()
        full_ms += (t1 - t0) * 250
        crop_ms += (t2 - t1) * 250
        agreement.append((full & crop).sum() / max((full | crop).sum(), 1))
    print(f"paper GrabCut, crop around Mr vs full frame: mask IoU {np.mean(agreement):.4f} (min "
          f"{np.min(agreement):.4f}), {crop_ms:.0f} ms vs {full_ms:.0f} ms per frame")

    assets = REPO.parent / "shared" / "assets"
    if assets.is_dir():
        from rslos3d.testing import write_med7_sweep

        with tempfile.TemporaryDirectory() as tmp:
            real = find_sweeps([write_med7_sweep(assets, Path(tmp))])[0]
            med7 = RobotModel(real.robot.urdf)
            med7_volumes = link_volumes(med7)
            for name, config in (("rslos3d", OURS), ("paper", PAPER)):
                values = run(real, real.frames, config, StageTimer(), med7, med7_volumes)
                print(f"real LBR Med7 vs SAM2, {name}: mean IoU {np.mean(values):.3f}, per frame "
                      f"{', '.join(f'{v:.3f}' for v in values)}")
            for mode in ("morphology", "grabcut", "grabcut_depth", "grabcut_fused"):
                values = run(real, real.frames, (ForegroundConfig(), replace(RefineConfig(), mode=mode)), StageTimer(),
                             med7, med7_volumes)
                print(f"real LBR Med7 vs SAM2, 3D foreground + refine={mode}: mean IoU {np.mean(values):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
