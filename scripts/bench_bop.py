"""The BOP export of a collect output, timed and read back with the BOP toolkit's own reader (issue 27's targets).

    .venv/bin/python scripts/bench_bop.py [OUT] [--oracles ../shared/oracles]

OUT (default ``demo/out``, made by ``./scripts/demo.sh``) is exported as ``python -m rslos3d.export_bop OUT`` would,
in a fresh process (the whole command timed, imports included), into ``OUT/bop``; then every scene and frame is
loaded with ``bop_toolkit_lib.dataset.bop_scenewise.load_image_data`` (RGB, depth in mm, gt, gt_info, both masks)
and every model with ``bop_toolkit_lib.inout.load_ply``, and the pose check's figures are printed. Targets: every
frame loads; the model at the exported pose vs mask_visib mean IoU >= 0.90 and median depth residual <= 3 mm on the
demo; the export <= 30 s.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, nargs="?", default=REPO / "demo" / "out")
    parser.add_argument("--oracles", type=Path, default=REPO.parent / "shared" / "oracles")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    run = subprocess.run([sys.executable, "-m", "rslos3d.export_bop", str(args.out)], capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if run.returncode != 0:
        print(run.stderr, file=sys.stderr)
        return run.returncode
    folder = args.out / "bop"
    sys.path.insert(0, str(args.oracles))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from bop_toolkit_lib import inout
        from bop_toolkit_lib.dataset import bop_scenewise
    export = json.loads((folder / "export.json").read_text())
    frames = 0
    for scene in export["scenes"].values():
        infos = bop_scenewise.read_scene_infos(folder / scene, read_image_ids=True)
        for image_id in infos["image_ids"]:
            bop_scenewise.load_image_data(folder / scene, image_id, load_mask=True, load_gt=True, load_gt_info=True)
            frames += 1
    models = [inout.load_ply(path) for path in sorted((folder / "models").glob("obj_*.ply"))]
    print(f"export: {seconds:.1f} s for the whole command (target <= 30 s), {export['frames']} frames of "
          f"{len(export['scenes'])} scenes -> {folder}")
    print(f"read back with bop_toolkit_lib: {frames} of {export['frames']} frames, {len(models)} models")
    print(f"pose check: mean IoU {export['mean_pose_iou']:.3f} (target >= 0.90), median depth residual "
          f"{export['median_depth_residual_mm']:.2f} mm (target <= 3), {export['flagged_frames']} frames flagged")
    return 0 if frames == export["frames"] else 1


if __name__ == "__main__":
    sys.exit(main())
