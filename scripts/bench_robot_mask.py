"""Benchmark of the robot mask: the depth foreground checked against the robot's model, against the unchecked one.

Both run in this process on the same frames (``label_frame``, collect's per-frame path, arm sweeps):

- checked: the refined foreground bounded by the rendered URDF silhouette, unmodelled attached parts kept, the
  silhouette filled where depth is missing (``robot_check``, the default);
- unchecked: the refined depth foreground as it is (``collect --no-model-prior``, the paper's robot mask);
- and, for scale, the URDF's meshes rendered at FK alone (no measurement).

On every dataset given (synthetic, with ``gt/``), each with the camera as recorded and with a calibration error
injected (a fixed random direction per sweep, ``--errors MM:DEG ...``), and on the real LBR Med7 frames against their
SAM2 masks when ../shared/assets is present, once with the provided camera and once with the camera the
calibration check corrects it to (what ``collect --calibrate auto`` labels with when the check fails). Printed (and
written to ``WORK/bench_robot_mask.md`` / ``.json``): robot IoU (mean and worst frame) of both, and milliseconds per
frame of each stage.

    .venv/bin/python scripts/bench_robot_mask.py DATASET [DATASET ...] --work WORK [--errors 0:0 2:0.2 4:0.4]

Targets (issue 14): real Med7 robot IoU >= 0.925 mean, every frame >= 0.88.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from rslos3d.calibration_check import check
from rslos3d.contract import LABEL_ROBOT
from rslos3d.imageio import write_json_atomic, write_text_atomic
from rslos3d.pipeline import CollectConfig
from rslos3d.pipeline.frame import SweepContext, label_frame
from rslos3d.pipeline.workers import robot_and_volumes, worker_mesh
from rslos3d.robot_render import render_robot
from rslos3d.sweep import Sweep, find_sweeps
from rslos3d.timing import StageTimer
from rslos3d.transforms import T_from_twist

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "assets"

CHECKED = CollectConfig()
UNCHECKED = replace(CHECKED, model_check=replace(CHECKED.model_check, enabled=False))


def camera_error(mm: float, deg: float, seed: int) -> np.ndarray:
    """(4, 4) T_camera_camera' of ``mm`` millimetres and ``deg`` degrees, in a random direction drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    axis, direction = rng.normal(size=3), rng.normal(size=3)
    rotation = axis / np.linalg.norm(axis) * np.deg2rad(deg)
    return T_from_twist(np.r_[rotation, direction / np.linalg.norm(direction) * mm / 1000.0])


def robot_ious(sweep: Sweep, config: CollectConfig | None, timer: StageTimer) -> list[float]:
    """Robot IoU against gt/ of every frame of an arm sweep labelled by ``label_frame`` (a skipped frame scores 0);
    ``config`` None: the URDF's meshes rendered at FK alone."""
    robot, volumes = robot_and_volumes(sweep.robot.urdf, CHECKED.foreground)
    mesh = worker_mesh(robot) if config is None or config.model_check.enabled else None
    context = SweepContext(sweep, robot, volumes, None, mesh)
    ious = []
    for frame in sweep.frames:
        gt = sweep.load_gt(frame) == LABEL_ROBOT
        if gt.sum() < 100 * sweep.camera.area_scale:
            continue
        if config is None:
            with timer("render"):
                T_base_link = robot.forward_kinematics(robot.joint_vector(frame.joints))
                mask = render_robot(mesh, T_base_link, robot.camera_pose(T_base_link, sweep.camera), sweep.camera).mask
        else:
            labels = label_frame(context, frame, config, timer).labels
            mask = labels == LABEL_ROBOT if labels is not None else np.zeros_like(gt)
        ious.append(float((mask & gt).sum() / max((mask | gt).sum(), 1)))
    return ious


def run(name: str, sweeps: list[Sweep]) -> dict:
    row = {"set": name}
    for label, config in (("checked", CHECKED), ("unchecked", UNCHECKED), ("URDF meshes alone", None)):
        timer = StageTimer()
        ious = [iou for sweep in sweeps for iou in robot_ious(sweep, config, timer)]
        frames = len(ious)
        row[label] = {"mean": float(np.mean(ious)), "min": float(np.min(ious)), "frames": frames,
                      "per_frame": ious, "stage_ms": {k: 1000 * v / frames for k, v in timer.seconds.items()}}
    print(f"{name}: checked {row['checked']['mean']:.3f} (worst {row['checked']['min']:.3f}), unchecked "
          f"{row['unchecked']['mean']:.3f} (worst {row['unchecked']['min']:.3f}), meshes alone "
          f"{row['URDF meshes alone']['mean']:.3f}, {row['checked']['frames']} frames", flush=True)
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("datasets", nargs="*", type=Path)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--errors", nargs="+", default=["0:0", "2:0.2", "4:0.4"],
                        help="camera errors MM:DEG injected into the synthetic sweeps (default: %(default)s)")
    args = parser.parse_args(argv)
    rows = []
    for dataset in args.datasets:
        sweeps = [s for s in find_sweeps([dataset]) if s.kind == "arm"]
        for error in args.errors:
            mm, deg = (float(x) for x in error.split(":"))
            moved = [replace(s,
                             camera=replace(s.camera, T_link_camera=s.camera.T_link_camera @ camera_error(mm, deg, i)))
                     for i, s in enumerate(sweeps)]
            rows.append(run(f"{dataset.name}, camera off by {mm:g} mm / {deg:g} deg", moved))
    if SHARED.is_dir():
        from rslos3d.testing import write_med7_sweep

        with tempfile.TemporaryDirectory() as tmp:
            med7 = list(find_sweeps([write_med7_sweep(SHARED, Path(tmp))]))
            rows.append(run("real LBR Med7 (ZED 2i) vs SAM2, provided camera", med7))
            result = check(med7)[0]
            if result.get("model_based"):
                T = np.array(result["model_based"]["T_link_camera_corrected"])
                corrected = [replace(s, camera=replace(s.camera, T_link_camera=T)) for s in med7]
                rows.append(run(f"real LBR Med7 vs SAM2, camera corrected by the check ({result['verdict']}: "
                                f"{result['model_based']['translation_mm']:.1f} mm / "
                                f"{result['model_based']['rotation_deg']:.2f} deg)", corrected))
    labels = ("checked", "unchecked", "URDF meshes alone")
    stages = sorted({k for r in rows for c in labels for k in r[c]["stage_ms"]})
    lines = ["# Robot mask: checked against the robot model, and not", "",
             "| frames | robot mask | mean robot IoU | worst frame | " + " | ".join(f"{s} ms" for s in stages) + " |",
             "|---|---|---|---|" + "---|" * len(stages)]
    for r in rows:
        for label in labels:
            c = r[label]
            lines.append(f"| {r['set']} ({c['frames']}) | {label} | {c['mean']:.3f} | {c['min']:.3f} | "
                         + " | ".join(f"{c['stage_ms'].get(s, 0):.1f}" for s in stages) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    args.work.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.work / "bench_robot_mask.md", text)
    write_json_atomic(args.work / "bench_robot_mask.json", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
