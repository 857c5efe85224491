"""The paper's evaluation on a dataset: SRN augmentation ablation (Table III), per object (Table IV), plots.

For each augmentation mode (orig, fg, bg, fgbg, all) ``collect`` trains its own SRN on the
dataset's arm sweeps and labels the object sweeps; then the Browatzki baseline and (optional)
the arm rendered from the URDF label the same frames. Every run is scored against ``gt/``.
Also measured: the SRN's robot IoU on its held-out arm frames against ``gt/`` (training never
sees ``gt/``), and SRN inference time at the images' size.

    .venv/bin/python scripts/ablation.py DATASET --out ABLATION [--modes orig fg bg fgbg all]
        [--epochs 40] [--max-minutes 15] [--model-arm-mask]

Writes ABLATION/<run>/ (collect outputs), ABLATION/tables.md, ablation.json and the plots
miou_vs_pixels.png, miou_vs_saturation.png. Reruns resume (collect and SRN training do).
Targets (issue 4): SRN robot IoU >= 0.90 on held-out arm frames; object mIoU >= 0.80 and at
least 0.25 above Browatzki; inference <= 50 ms per 640x480 frame on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from rslos3d.collect import main as collect_main
from rslos3d.contract import LABEL_BACKGROUND, LABEL_OBJECT, LABEL_ROBOT, REFERENCE_AREA_PX
from rslos3d.evaluation import MIN_OBJECT_PX, evaluate, object_summary, paper_tables, plot_per_object
from rslos3d.imageio import read_label, write_json_atomic, write_text_atomic
from rslos3d.metrics import CLASSES, class_scores
from rslos3d.pipeline import CollectConfig, collect
from rslos3d.srn.data import split_by_frame
from rslos3d.srn.model import ArmSegmenter, read_checkpoint
from rslos3d.sweep import find_sweeps

MODES = ("orig", "fg", "bg", "fgbg", "all")
ROW_NAMES = {"orig": "SRN Orig", "fg": "SRN FG", "bg": "SRN BG", "fgbg": "SRN FGBG", "all": "SRN all"}


def held_out_robot_iou(out: Path, dataset: Path) -> dict:
    """Robot IoU of the run's SRN on the arm frames it held out for validation, against gt/, at full size."""
    checkpoint, saved = read_checkpoint(out / "srn" / "srn.pt")
    config = checkpoint.train_config
    torch.set_num_threads(2)  # the target is per frame on 2 cores (training may have set every core)
    segmenter = ArmSegmenter(checkpoint)
    sweeps = [s for s in find_sweeps([dataset]) if s.kind == "arm"]
    frames = {f"{s.name}/{f.id}": (s, f) for s in sweeps for f in s.frames}
    if "val_keys" in saved:  # the checkpoint names the frames its training held out
        held_out = [frames[k] for k in saved["val_keys"]]
    else:
        keys = [frames[k] for k in frames if (out / "labels" / k).with_suffix(".png").exists()]
        held_out = [keys[i] for i in split_by_frame(len(keys), float(config["val_fraction"]), int(config["seed"]))[1]]
    ious, times = [], []
    for sweep, frame in held_out:
        rgb, gt = sweep.load_rgb(frame), sweep.load_gt(frame)
        start = time.perf_counter()
        predicted = segmenter(rgb)
        times.append(time.perf_counter() - start)
        ious.append(class_scores(predicted.astype(np.uint8), gt, CLASSES["robot"])["iou"])
    return {"held_out_frames": len(held_out), "robot_iou_vs_gt": float(np.mean(ious)),
            "inference_ms": 1000 * float(np.median(times[1:] if len(times) > 1 else times)),
            "val_iou_vs_collect_labels": checkpoint.val_iou}


def object_pixel_breakdown(out: Path, dataset: Path) -> dict[str, float]:
    """Where the ground-truth object pixels went (fractions, frames with >= MIN_OBJECT_PX of object):
    labelled object, labelled robot, left background with / without a depth reading, or in a skipped frame."""
    counts = dict.fromkeys(("object", "robot", "background_no_depth", "background_with_depth", "skipped_frame"), 0)
    for sweep in (s for s in find_sweeps([dataset]) if s.kind == "object"):
        min_px = MIN_OBJECT_PX * sweep.camera.width * sweep.camera.height / REFERENCE_AREA_PX
        for frame in sweep.frames:
            gt = sweep.load_gt(frame)
            if gt is None or (gt == LABEL_OBJECT).sum() < min_px:
                continue
            truth = gt == LABEL_OBJECT
            path = out / "labels" / sweep.name / f"{frame.id}.png"
            if not path.exists():
                counts["skipped_frame"] += int(truth.sum())
                continue
            labels, valid = read_label(path), np.isfinite(sweep.load_depth_m(frame))
            counts["object"] += int((truth & (labels == LABEL_OBJECT)).sum())
            counts["robot"] += int((truth & (labels == LABEL_ROBOT)).sum())
            counts["background_no_depth"] += int((truth & (labels == LABEL_BACKGROUND) & ~valid).sum())
            counts["background_with_depth"] += int((truth & (labels == LABEL_BACKGROUND) & valid).sum())
    total = max(sum(counts.values()), 1)
    return {k: v / total for k, v in counts.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--max-minutes", type=float, default=15.0)
    parser.add_argument("--model-arm-mask", action="store_true", help="also subtract the arm rendered from the URDF")
    parser.add_argument("--report-only", action="store_true",
                        help="score the runs already in --out again (no labelling): rewrites the tables and plots")
    parser.add_argument("--paper-subtraction", action="store_true",
                        help="also label with the last SRN as the paper does: no held-region restriction, "
                             "9 px GrabCut band")
    args = parser.parse_args()
    torch.set_num_threads(2)
    runs: dict[str, Path] = {}
    srn: dict[str, dict] = {}
    for mode in args.modes:
        out = args.out / f"srn_{mode}"
        print(f"== SRN {mode}", flush=True)
        if not args.report_only and collect_main([str(args.dataset), "--out", str(out), "--augment", mode,
                                                  "--epochs", str(args.epochs),
                         "--max-minutes", str(args.max_minutes)]) != 0:
            return 1
        runs[ROW_NAMES[mode]] = out
        srn[ROW_NAMES[mode]] = {**held_out_robot_iou(out, args.dataset),
                                **{k: v for k, v in json.loads((out / "report.json").read_text())["srn"].items()
                                   if k in ("minutes", "epochs_run", "stopped_early")}}
    extra = [("Browatzki", ["--method", "browatzki"])]
    if srn:  # the last SRN again, one pass only: the paper's per-frame subtraction (today's labels before pass 2)
        last = args.out / f"srn_{args.modes[-1]}" / "srn" / "srn.pt"
        extra.append((f"{ROW_NAMES[args.modes[-1]]}, one pass (--passes 1)", ["--srn", str(last), "--passes", "1"]))
    if args.model_arm_mask:
        extra.append(("URDF arm mask", ["--arm-mask", "model"]))
        extra.append(("URDF arm mask, one pass (--passes 1)", ["--arm-mask", "model", "--passes", "1"]))
    for name, options in extra:
        out = args.out / "".join(c if c.isalnum() else "_" for c in name.lower()).strip("_")
        print(f"== {name}", flush=True)
        if not args.report_only and collect_main([str(args.dataset), "--out", str(out), *options]) != 0:
            return 1
        runs[name] = out
    if args.paper_subtraction and srn:
        last = args.out / f"srn_{args.modes[-1]}"
        name = f"{ROW_NAMES[args.modes[-1]]}, paper's subtraction"
        out = args.out / f"srn_{args.modes[-1]}_paper_subtraction"
        print(f"== {name}", flush=True)
        base = CollectConfig()
        config = replace(base, objects=replace(base.objects, held_region_only=False),
                         refine=replace(base.refine, held_band_px=base.refine.gate_band_px), passes=1)
        if not args.report_only:
            collect(find_sweeps([args.dataset]), out, config, srn_checkpoint=last / "srn" / "srn.pt")
        runs[name] = out
    evaluations = {name: evaluate(out, [args.dataset]) for name, out in runs.items()}
    lines = [f"# Object segmentation on {args.dataset.name}", "", paper_tables(evaluations),
             "## SRN on its held-out arm frames", "",
             "| run | frames | robot IoU vs gt | validation IoU vs collect labels | inference ms/frame | "
             "training min | epochs |",
             "|---|---|---|---|---|---|---|"]
    for name, entry in srn.items():
        lines.append(f"| {name} | {entry['held_out_frames']} | {entry['robot_iou_vs_gt']:.3f} | "
                     f"{entry['val_iou_vs_collect_labels']:.3f} | {entry['inference_ms']:.1f} | "
                     f"{entry['minutes']:.1f} | "
                     f"{entry['epochs_run']}{' (time limit)' if entry['stopped_early'] else ''} |")
    breakdown = {name: object_pixel_breakdown(out, args.dataset) for name, out in runs.items()}
    lines += ["", "## Where the ground-truth object pixels went (fraction of all of them)", "",
              "| run | labelled object | labelled robot | background, no depth | "
              "background, with depth | skipped frame |",
              "|---|---|---|---|---|---|"]
    for name, b in breakdown.items():
        lines.append(f"| {name} | {b['object']:.3f} | {b['robot']:.3f} | {b['background_no_depth']:.3f} | "
                     f"{b['background_with_depth']:.3f} | {b['skipped_frame']:.3f} |")
    best = max((n for n in runs if n.startswith("SRN") and "one pass" not in n),
               key=lambda n: object_summary(evaluations[n])["iou"] or 0, default=None)
    if best and "Browatzki" in evaluations:
        margin = object_summary(evaluations[best])["iou"] - object_summary(evaluations["Browatzki"])["iou"]
        lines += ["", f"Best SRN run: {best}, {margin:+.3f} object mIoU over Browatzki on the same frames."]
    text = "\n".join(lines) + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "tables.md", text)
    write_json_atomic(args.out / "ablation.json", {"runs": {n: str(p) for n, p in runs.items()}, "srn": srn,
                                                   "table3": {n: object_summary(e) for n, e in evaluations.items()},
                                                   "per_object": {n: e["overall"]["per_object"]
                                                                  for n, e in evaluations.items()},
                                                   "object_pixels": breakdown})
    plot_per_object(evaluations, args.out)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
