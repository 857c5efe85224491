"""Benchmark of the robot mask: the depth foreground checked against the robot's model, against the unchecked one.

Both run in this process on the same frames (``label_frame``, collect's per-frame path, arm sweeps):

- checked: the refined foreground bounded by the rendered URDF silhouette, unmodelled attached parts kept, the
  silhouette filled where depth is missing (``robot_check``, the default);
- unchecked: the refined depth foreground as it is (``collect --no-model-prior``, the paper's robot mask).

On every dataset given (synthetic, with ``gt/``), each with the camera as recorded and with a calibration error
injected (a fixed random direction per sweep, ``--errors MM:DEG ...``), and on the real LBR Med7 frames against their
SAM2 masks when ../shared/assets is present. Printed (and written to ``WORK/bench_robot_mask.md`` / ``.json``): robot
IoU (mean and worst frame) of both, and milliseconds per frame of each stage.

    .venv/bin/python scripts/bench_robot_mask.py DATASET [DATASET ...] --work WORK [--errors 0:0 2:0.2 4:0.4]

Targets (issue 14): real Med7 robot IoU >= 0.925 mean, every frame >= 0.88.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "assets"

from rslos3d.imageio import write_json_atomic, write_text_atomic  # noqa: E402
from rslos3d.objectmask import LABEL_ROBOT  # noqa: E402
from rslos3d.pipeline import CollectConfig, SweepContext, _worker_mesh, label_frame, robot_and_volumes  # noqa: E402
from rslos3d.sweep import Sweep, find_sweeps  # noqa: E402
from rslos3d.timing import StageTimer  # noqa: E402
from rslos3d.transforms import rotation_about_axis  # noqa: E402

CHECKED = CollectConfig()
UNCHECKED = replace(CHECKED, model_check=replace(CHECKED.model_check, enabled=False))


def camera_error(mm: float, deg: float, seed: int) -> np.ndarray:
    """(4, 4) T_camera_camera' of ``mm`` millimetres and ``deg`` degrees, in a random direction drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    axis, direction = rng.normal(size=3), rng.normal(size=3)
    T = np.eye(4)
    T[:3, :3] = rotation_about_axis(axis / np.linalg.norm(axis), np.deg2rad(deg))
    T[:3, 3] = direction / np.linalg.norm(direction) * mm / 1000.0
    return T


def robot_ious(sweep: Sweep, config: CollectConfig, timer: StageTimer) -> list[float]:
    """Robot IoU against gt/ of every frame of an arm sweep labelled by ``label_frame`` (a skipped frame scores 0)."""
    robot, volumes = robot_and_volumes(sweep.robot.urdf, config.foreground)
    mesh = _worker_mesh(robot) if config.model_check.enabled else None
    context = SweepContext(sweep, robot, volumes, None, mesh)
    ious = []
    for frame in sweep.frames:
        gt = sweep.load_gt(frame) == LABEL_ROBOT
        if gt.sum() < 100 * sweep.camera.area_scale:
            continue
        _, labels, _ = label_frame(context, frame, config, timer)
        mask = labels == LABEL_ROBOT if labels is not None else np.zeros_like(gt)
        ious.append(float((mask & gt).sum() / max((mask | gt).sum(), 1)))
    return ious


def run(name: str, sweeps: list[Sweep]) -> dict:
    row = {"set": name}
    for label, config in (("checked", CHECKED), ("unchecked", UNCHECKED)):
        timer = StageTimer()
        ious = [iou for sweep in sweeps for iou in robot_ious(sweep, config, timer)]
        frames = len(ious)
        row[label] = {"mean": float(np.mean(ious)), "min": float(np.min(ious)), "frames": frames,
                      "per_frame": ious, "stage_ms": {k: 1000 * v / frames for k, v in timer.seconds.items()}}
    print(f"{name}: checked {row['checked']['mean']:.3f} (worst {row['checked']['min']:.3f}), unchecked "
          f"{row['unchecked']['mean']:.3f} (worst {row['unchecked']['min']:.3f}), {row['checked']['frames']} frames",
          flush=True)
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
            moved = [replace(s, camera=replace(s.camera, T_link_camera=s.camera.T_link_camera @ camera_error(mm, deg, i)))
                     for i, s in enumerate(sweeps)]
            rows.append(run(f"{dataset.name}, camera off by {mm:g} mm / {deg:g} deg", moved))
    if SHARED.is_dir():
        sys.path.insert(0, str(REPO / "tests"))  # the real Med7 conversion helper lives with the tests
        from real_med7 import write_med7_sweep

        with tempfile.TemporaryDirectory() as tmp:
            rows.append(run("real LBR Med7 (ZED 2i) vs SAM2", find_sweeps([write_med7_sweep(SHARED, Path(tmp))])))
    stages = sorted({k for r in rows for c in ("checked", "unchecked") for k in r[c]["stage_ms"]})
    lines = ["# Robot mask: checked against the robot model, and not", "",
             "| frames | robot mask | mean robot IoU | worst frame | " + " | ".join(f"{s} ms" for s in stages) + " |",
             "|---|---|---|---|" + "---|" * len(stages)]
    for r in rows:
        for label in ("checked", "unchecked"):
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
