"""``python -m rslos3d.export_bop OUT``: every object sweep of a collect output as a BOP dataset (6D object pose).

Writes ``OUT/bop/`` (or ``--out DIR``) in the BOP toolkit's scenewise format: ``models/`` (the fused objects in mm,
``models_info.json``), ``camera.json``, one scene per object sweep under ``train/`` (or ``test/``, or per object
under ``onboarding_dynamic/`` for BOP 2024's model-free tasks) with ``scene_camera.json``, ``scene_gt.json``,
``scene_gt_info.json``, ``rgb/``, ``depth/``, ``mask/`` (amodal) and ``mask_visib/``; ``export.json`` (each frame's
pose checked: the model at the pose against the label and the depth) and ``poses.png``. See ``rslos3d.bop``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .bop import SPLITS, BopConfig, export_bop
from .cli import EXIT_OK, add_sweeps_argument, run_cli
from .lock import OutputLock


def build_parser() -> argparse.ArgumentParser:
    defaults = BopConfig()
    parser = argparse.ArgumentParser(prog="python -m rslos3d.export_bop", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="a collect output folder (labels/, clouds/, amodal/, report.json)")
    parser.add_argument("--out", dest="folder", type=Path, default=None, metavar="DIR",
                        help="the BOP dataset's folder (default: OUT/bop)")
    parser.add_argument("--split", choices=SPLITS, default=defaults.split,
                        help="train (default), test, or onboarding_dynamic (BOP 2024: per object, the first "
                             "frame's pose in scene_gt.json, every frame's in scene_gt_all.json)")
    parser.add_argument("--objects", nargs="+", default=None, metavar="NAME", help="only these objects")
    parser.add_argument("--min-pose-iou", type=float, default=defaults.min_pose_iou,
                        help="flag frames whose model at the exported pose overlaps the label less "
                             "(default: %(default)s)")
    parser.add_argument("--min-predicted-iou", type=float, default=defaults.min_predicted_iou, metavar="X",
                        help="leave out frames whose predicted IoU (report.json, no gt needed) is below X; counted "
                             "in export.json (default: %(default)s, every labelled frame)")
    add_sweeps_argument(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_cli(lambda: _export(args))


def _export(args: argparse.Namespace) -> int:
    config = BopConfig(split=args.split, objects=tuple(args.objects) if args.objects else None,
                       min_pose_iou=args.min_pose_iou, min_predicted_iou=args.min_predicted_iou)
    # The folder written is held (OUT itself for the default OUT/bop: not while a collect writes it).
    with OutputLock(args.folder or args.out, "python -m rslos3d.export_bop"):
        summary = export_bop(args.out, args.folder, config, args.sweeps)
    fmt = lambda v, p=3: "-" if v is None else f"{v:.{p}f}"  # noqa: E731
    print(f"{len(summary.objects)} objects, {len(summary.scenes)} scenes, {summary.frames} frames -> {summary.folder}")
    print(f"poses: model at the exported pose vs mask_visib mean IoU {fmt(summary.mean_pose_iou)}, median depth "
          f"residual {fmt(summary.median_residual_mm, 2)} mm; {summary.flagged} frames flagged "
          f"(IoU < {config.min_pose_iou:g}); outlines: {summary.folder / 'poses.png'}")
    if config.min_predicted_iou > 0:
        print(f"frames below predicted IoU {config.min_predicted_iou:g} left out: see {summary.folder / 'export.json'}")
    for name, reason in summary.not_exported.items():
        print(f"not exported: {name}: {reason}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
