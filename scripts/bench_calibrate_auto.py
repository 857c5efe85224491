"""``collect --calibrate auto`` against ``--calibrate off`` on real frames with camera errors injected (issue 24).

A composite set of the real LBR Med7 frames (``synth composite``, 4 objects, seed 20) is labelled twice for each
camera error put into its camera file (none, 3 mm / 0.2 deg, 5 mm / 0.3 deg, 20 mm / 2 deg, each in a fixed random
direction): with the camera as recorded and with ``--calibrate auto``. Printed and written to
``WORK/bench_calibrate_auto.md`` / ``.json``: per error the check's correction, whether ``auto`` applied it (and
why), the robot IoU of the arm sweep against SAM2's masks and the object mIoU (DESIGN.md's rule) of both runs.

    .venv/bin/python scripts/bench_calibrate_auto.py --work WORK

Target: ``auto`` never below ``off`` on the provided camera and on errors up to 5 mm.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from rslos3d.camera import read_camera, write_camera
from rslos3d.evaluation import evaluate
from rslos3d.imageio import write_json_atomic, write_text_atomic
from rslos3d.pipeline import CollectConfig, collect
from rslos3d.sweep import find_sweeps
from rslos3d.synth.composite_dataset import make_composite
from rslos3d.testing import write_med7_sweep
from rslos3d.transforms import T_from_twist

REPO = Path(__file__).resolve().parents[1]
ASSETS = REPO.parent / "shared" / "assets"
OBJECTS = [str(ASSETS / "ycb" / n / "textured.obj") for n in ("apple", "mug")] + ["dice", "spoon"]
ERRORS = {"provided": (0.0, 0.0), "3mm_0.2deg": (0.003, 0.2), "5mm_0.3deg": (0.005, 0.3), "20mm_2deg": (0.02, 2.0)}
"""Name -> (translation m, rotation deg) put into the camera file, in a fixed random direction per error (seed 5)."""


def injected(error_m: float, error_deg: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    axis, direction = rng.normal(size=3), rng.normal(size=3)
    return T_from_twist(np.concatenate([axis / np.linalg.norm(axis) * np.deg2rad(error_deg),
                                        direction / np.linalg.norm(direction) * error_m]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, required=True)
    args = parser.parse_args()
    base = args.work / "composite"
    if not (base / "composite.json").exists():
        make_composite(write_med7_sweep(ASSETS, args.work / "recording"), OBJECTS, base, seed=20)
    rows = []
    for index, (name, (error_m, error_deg)) in enumerate(ERRORS.items()):
        dataset = args.work / "sets" / name
        if dataset.exists():
            shutil.rmtree(dataset)
        shutil.copytree(base, dataset)
        camera_file = next((dataset / "calib").glob("*.json"))
        camera = read_camera(camera_file)
        write_camera(camera_file, replace(camera, T_link_camera=camera.T_link_camera @ injected(error_m, error_deg,
                                                                                                 5 + index)))
        sweeps = find_sweeps([dataset])
        row = {"error": name, "error_mm": 1000 * error_m, "error_deg": error_deg}
        for mode in ("off", "auto"):
            out = args.work / "out" / f"{name}_{mode}"
            if out.exists():
                shutil.rmtree(out)
            print(f"== {name}: --calibrate {mode}", flush=True)
            summary = collect(sweeps, out, CollectConfig(calibrate=mode, coco=None, view_page=False))
            overall = evaluate(out, sweeps)["overall"]
            row[mode] = {"robot_iou": overall["robot_miou_arm_sweeps"],
                         "object_miou": overall["contract"]["object_miou"]}
            if mode == "auto":
                (entry,) = summary.calibration.values()
                row["check"] = {k: entry.get(k) for k in ("verdict", "translation_mm", "rotation_deg", "why")}
                row["applied"] = bool((entry.get("acceptance") or {}).get("apply"))
        rows.append(row)
        print(json.dumps(row, indent=1), flush=True)
    lines = ["# collect --calibrate auto on the real Med7 frames with injected camera errors", "",
             "| camera error | check's correction mm / deg | applied | robot IoU off / auto | object mIoU off / auto |",
             "|---|---|---|---|---|"]
    for r in rows:
        check = r["check"]
        known = check.get("translation_mm") is not None
        size = f"{check['translation_mm']:.1f} / {check['rotation_deg']:.2f}" if known else "–"
        lines.append(f"| {r['error']} | {size} ({check['verdict']}) | {'yes' if r['applied'] else 'no'} | "
                     f"{r['off']['robot_iou']:.3f} / {r['auto']['robot_iou']:.3f} | "
                     f"{r['off']['object_miou']:.3f} / {r['auto']['object_miou']:.3f} |")
    lines += ["", "Why, per error:", ""] + [f"- {r['error']}: {r['check']['why']}" for r in rows]
    write_text_atomic(args.work / "bench_calibrate_auto.md", "\n".join(lines) + "\n")
    write_json_atomic(args.work / "bench_calibrate_auto.json", rows)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
