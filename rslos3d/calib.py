"""``python -m rslos3d.calib check DATASET_OR_SWEEP ... [--write PATH]``: do camera and robot agree?

Takes up to ``--frames`` frames (evenly over the arm and object sweeps, robot in view) of each
camera file, and reports (``--out``: calib.json, calib.md):

- model-free, always: the measured depth at the projected link origins (a calibrated camera
  reads about a link radius nearer than the origin) and the share of links that seed;
- model-based, when the URDF has visual meshes: the correction of the camera mount
  ``T_link_camera`` by robust point-to-plane ICP of the readings against the posed model over
  all frames jointly (``rslos3d.calibration``), its size in mm and degrees with the spread over
  frames, and per frame before / after: depth residual in the model silhouette, silhouette IoU,
  boundary distance.

Exit status 0 when the check passes (the correction is within ``--max-translation-mm`` and
``--max-rotation-deg``), 1 when it fails, 2 on bad input. ``--write PATH`` saves the corrected
camera file (same schema); the original is never overwritten.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from .calibration import CalibConfig
from .calibration_check import check, markdown
from .camera import write_camera
from .cli import EXIT_FAILED, EXIT_OK, run_cli
from .errors import InputError
from .imageio import write_json_atomic, write_text_atomic
from .sweep import find_sweeps

CALIB_FORMAT = "rslos3d.calib/1"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m rslos3d.calib", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("check", help="check camera-to-robot alignment")
    p.add_argument("inputs", nargs="+", type=Path, help="dataset or sweep folders")
    p.add_argument("--write", type=Path, help="save the corrected camera file here (never over the original)")
    p.add_argument("--out", type=Path, default=Path("calib_check"), help="folder for calib.json and calib.md")
    p.add_argument("--frames", type=int, default=10, help="frames per camera (default %(default)s)")
    p.add_argument("--max-translation-mm", type=float, default=CalibConfig().max_translation_mm)
    p.add_argument("--max-rotation-deg", type=float, default=CalibConfig().max_rotation_deg)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_cli(lambda: _check(args))


def _check(args: argparse.Namespace) -> int:
    config = replace(CalibConfig(), max_translation_mm=args.max_translation_mm, max_rotation_deg=args.max_rotation_deg)
    sweeps = list(find_sweeps(args.inputs))
    results = check(sweeps, config, args.frames, args.out / "overlays")
    if args.write is not None:
        if len(results) != 1 or not results[0].get("model_based"):
            raise InputError(args.write, "--write", "one camera with a model-based correction",
                             f"{len(results)} cameras")
        original = sweeps[0].camera
        if original.source and Path(original.source).resolve() == args.write.resolve():
            raise InputError(args.write, "--write", "a new path (the original camera file is never overwritten)",
                             "the camera file itself")
        corrected = replace(original, T_link_camera=np.array(results[0]["model_based"]["T_link_camera_corrected"]))
        write_camera(args.write, corrected)
    write_json_atomic(args.out / "calib.json", {"format": CALIB_FORMAT, "cameras": results})
    text = markdown(results)
    write_text_atomic(args.out / "calib.md", text)
    print(text)
    return EXIT_OK if all(r["verdict"] == "pass" for r in results) else EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
