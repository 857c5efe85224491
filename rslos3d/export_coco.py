"""``python -m rslos3d.export_coco OUT``: COCO instance annotations of a collect output folder.

Writes ``OUT/coco/train.json``, ``val.json`` (one category per held object, one instance per
labelled object-sweep frame), the RGB frames they name under ``OUT/coco/images/`` and
``export.json``: what was exported, the instances dropped and the frames not exported, with
reasons. An older or partial output exports what is valid and lists the rest; ``--sweeps``
locates sweep folders by name where report.json names none (an older collect) or they moved.
``--source gt`` builds the same COCO (same frames, ids and split) from the sweeps' ``gt/`` into
``OUT/coco_gt/``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .cli import EXIT_OK, add_sweeps_argument, run_cli
from .coco import HOLE_MODES, IMAGE_MODES, SOURCES, SPLITS, CocoConfig, export_coco
from .coco_eval import score_against_gt
from .lock import OutputLock


def build_parser() -> argparse.ArgumentParser:
    defaults = CocoConfig()
    parser = argparse.ArgumentParser(prog="python -m rslos3d.export_coco", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="a collect output folder (labels/, report.json)")
    parser.add_argument("--rle", action="store_true", help="masks as COCO RLE instead of polygons")
    parser.add_argument("--holes", choices=HOLE_MODES, default=defaults.holes,
                        help="polygon mode, masks with holes: write them as RLE (default) or fill the holes")
    parser.add_argument("--fill-holes-below", type=float, default=defaults.fill_holes_below_px, metavar="PX",
                        help="polygon mode: fill holes smaller than this (px at 640x480, scaled by area) instead "
                             "(default: %(default)s, none)")
    parser.add_argument("--split-by", choices=SPLITS, default=defaults.split_by,
                        help="val frames drawn at random (frame, default) or whole sweeps to val (sweep)")
    parser.add_argument("--val-fraction", type=float, default=defaults.val_fraction,
                        help="fraction of frames (or sweeps) for val.json (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=defaults.seed, help="seed of the split (default: %(default)s)")
    parser.add_argument("--images", choices=IMAGE_MODES, default=defaults.images,
                        help="copy the RGB frames (default) or link them (relative links: move OUT and the "
                             "dataset together, or use copy)")
    parser.add_argument("--include-robot", action="store_true", help="also export the robot (label 1) as a category")
    parser.add_argument("--source", choices=SOURCES, default=defaults.source,
                        help="collect's labels (default) or the sweeps' ground truth gt/ (into OUT/coco_gt)")
    parser.add_argument("--min-area", type=float, default=defaults.min_area_px,
                        help="drop instances smaller than this, px at 640x480 scaled by area (default: %(default)s)")
    parser.add_argument("--folder", help="folder under OUT to write (default: coco, or coco_gt with --source gt)")
    parser.add_argument("--min-predicted-iou", type=float, default=defaults.min_predicted_iou, metavar="X",
                        help="leave out object frames whose predicted IoU (report.json, no gt needed) is below X; "
                             "counted in export.json (default: %(default)s, every frame; OUT/retention.png shows what "
                             "each X keeps)")
    parser.add_argument("--score-gt", action="store_true",
                        help="also export the sweeps' gt/ (OUT/coco_gt, RLE) and print the COCO AP of the labels "
                             "against it (frames collect labelled; recorded in export.json as 'against_gt')")
    add_sweeps_argument(parser, ", or no report.json")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.score_gt and args.source != "labels":
        parser.error("--score-gt scores collect's labels: leave out --source gt")
    return run_cli(lambda: _export(args))


def _export(args: argparse.Namespace) -> int:
    config = CocoConfig(mask_format="rle" if args.rle else "polygon", holes=args.holes,
                        fill_holes_below_px=args.fill_holes_below, split_by=args.split_by,
                        val_fraction=args.val_fraction, seed=args.seed, images=args.images,
                        include_robot=args.include_robot, source=args.source, min_area_px=args.min_area,
                        folder=args.folder, min_predicted_iou=args.min_predicted_iou)
    with OutputLock(args.out, "python -m rslos3d.export_coco"):  # not while a collect (or export) writes OUT
        summary = export_coco(args.out, config, args.sweeps)
        scores = score_against_gt(summary, args.out, config, args.sweeps) if args.score_gt else None
    print(f"{summary.train_images} train + {summary.val_images} val images, {summary.annotations} instances of "
          f"{len(summary.categories)} categories ({', '.join(summary.categories)}) -> {summary.folder}")
    if summary.rle_for_holes:
        print(f"{summary.rle_for_holes} instances with holes written as RLE")
    for title, counts in (("dropped instances", summary.dropped), ("frames not exported", summary.not_exported)):
        if counts:
            print(f"{title}: " + ", ".join(f"{n} {reason}" for reason, n in sorted(counts.items())))
    if scores:
        print("against gt/ (COCO AP, labels as detections of score 1): " + ", ".join(
            f"{kind} AP {v['AP']:.3f} AP50 {v['AP50']:.3f} AP75 {v['AP75']:.3f}" for kind, v in
            (("box", scores["bbox"]), ("mask", scores["segm"]))))
    print(f"details: {summary.export_json}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
