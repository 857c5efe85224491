"""Benchmark of pass 2 (``relabel``): collect with ``--passes 1`` and ``--passes 2`` side by side on one dataset.

Both runs label the same sweeps in this process with the same SRN checkpoint (``--srn``, so no training
is timed) or the URDF's meshes (``--arm-mask model``), each into a fresh output folder; then both are
scored against ``gt/`` by DESIGN.md's rule (every frame with an object pixel scored, a skipped frame 0).

Printed (and written to ``WORK/bench_pass2.md`` / ``.json``): milliseconds per object frame of every
stage of both runs (pass 1's per-frame stages, the fusion, pass 2's read / model / carve / relabel /
write / fusion), the extra cost of the second pass (everything the two-pass run spends after pass 1,
writing and fusion included, less the one-pass run's writing and fusion), object mIoU, precision and recall of both, the
labelled frames, and the fused clouds' F-score at 5 mm where the sweeps name their true meshes.

    .venv/bin/python scripts/bench_pass2.py DATASET --work WORK (--srn CKPT | --arm-mask model)

Target (issue 13): the extra cost of pass 2 <= 15 ms per object frame at 640x480.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from rslos3d.evaluation import evaluate
from rslos3d.imageio import write_json_atomic, write_text_atomic
from rslos3d.pipeline import ARM_MASKS, CollectConfig, collect
from rslos3d.sweep import find_sweeps

PASS1_STAGES = ("read", "kinematics", "foreground", "refine", "arm_srn", "arm_model", "object")
"""Pass 1's per-frame compute; everything else (writing files, fusion, pass 2) is what the passes differ in: with
two, pass 1 no longer draws the overlays (pass 2 does), pass 2 reads, relabels, writes and fuses."""


def run(sweeps, out: Path, config: CollectConfig, srn: Path | None) -> dict:
    """One collect run into a fresh ``out``: per-stage ms per object frame, wall seconds, scores."""
    if out.exists():
        shutil.rmtree(out)
    start = time.perf_counter()
    summary = collect(sweeps, out, config, srn_checkpoint=srn)
    wall_s = time.perf_counter() - start
    frames = sum(len(s.frames) for s in sweeps)
    object_frames = sum(len(s.frames) for s in sweeps if s.kind == "object")
    # Stage times are per processed frame; the per-sweep steps (fusion, pass 2) scale to object frames.
    per_object = {stage: ms * frames / object_frames for stage, ms in summary.stage_ms.items()}
    evaluation = evaluate(out, sweeps)
    contract = evaluation["overall"]["contract"]
    clouds = [c["surface"]["fscore@5mm"] for c in (evaluation.get("clouds") or {}).values() if "surface" in c]
    return {"stage_ms_per_object_frame": per_object, "wall_s": wall_s, "object_frames": object_frames,
            "labelled_object_frames": sum(o.status == "labelled" for o in summary.outcomes
                                          if o.sweep in {s.name for s in sweeps if s.kind == "object"}),
            "object_miou": contract["object_miou"], "precision": contract["object_precision"],
            "recall": contract["object_recall"],
            "per_object": {k: v["iou"] for k, v in contract["per_object"].items()},
            "clouds_f5mm": float(np.mean(clouds)) if clouds else None}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--srn", type=Path, help="a trained SRN checkpoint (the arm mask of both runs)")
    parser.add_argument("--arm-mask", choices=ARM_MASKS, default="srn")
    args = parser.parse_args()
    if args.arm_mask == "srn" and args.srn is None:
        parser.error("give --srn CKPT (training is not what is measured) or --arm-mask model")
    sweeps = find_sweeps([args.dataset])
    base = replace(CollectConfig(), arm_mask=args.arm_mask, coco=None, view_page=False)
    results = {}
    for passes in (1, 2):
        print(f"== --passes {passes}", flush=True)
        results[passes] = run(sweeps, args.work / f"passes{passes}", replace(base, passes=passes), args.srn)
    one, two = results[1], results[2]
    stages = list(dict.fromkeys([*one["stage_ms_per_object_frame"], *two["stage_ms_per_object_frame"]]))
    after_pass1 = lambda r: sum(v for k, v in r["stage_ms_per_object_frame"].items() if k not in PASS1_STAGES)  # noqa: E731
    # Extra cost: what the two-pass run spends beyond pass 1's compute (writing, fusion, pass 2) less the same for
    # the one-pass run (writing, fusion); pass 1's compute is the same code in both and left out (its run-to-run
    # spread, about 10 %, would swamp the difference).
    extra_ms = after_pass1(two) - after_pass1(one)
    fmt = lambda v: "–" if v is None else f"{v:.3f}"  # noqa: E731
    lines = [f"# Pass 2 on {args.dataset.name} ({one['object_frames']} object frames, arm mask {args.arm_mask})", "",
             "Milliseconds per object frame, one process:", "",
             "| stage | --passes 1 | --passes 2 |", "|---|---|---|"]
    for stage in stages:
        a, b = one["stage_ms_per_object_frame"].get(stage), two["stage_ms_per_object_frame"].get(stage)
        lines.append(f"| {stage} | {'' if a is None else f'{a:.1f}'} | {'' if b is None else f'{b:.1f}'} |")
    lines += [f"| beyond pass 1's compute (write, fusion, pass 2) | {after_pass1(one):.1f} | {after_pass1(two):.1f} |",
              f"| collect wall s | {one['wall_s']:.1f} | {two['wall_s']:.1f} |", "",
              f"Extra cost of pass 2: **{extra_ms:.1f} ms per object frame** (target <= 15).", "",
              "| run | object mIoU (DESIGN) | precision | recall | labelled object frames | clouds F@5mm |",
              "|---|---|---|---|---|---|"]
    for passes, r in results.items():
        lines.append(f"| --passes {passes} | {fmt(r['object_miou'])} | {fmt(r['precision'])} | {fmt(r['recall'])} | "
                     f"{r['labelled_object_frames']} of {r['object_frames']} | {fmt(r['clouds_f5mm'])} |")
    lines += ["", "| object | " + " | ".join(one["per_object"]) + " |", "|---|" + "---|" * len(one["per_object"])]
    for passes, r in results.items():
        lines.append(f"| --passes {passes} | " + " | ".join(fmt(r["per_object"].get(k)) for k in one["per_object"])
                     + " |")
    text = "\n".join(lines) + "\n"
    write_text_atomic(args.work / "bench_pass2.md", text)
    write_json_atomic(args.work / "bench_pass2.json", {"runs": {str(k): v for k, v in results.items()},
                                                       "extra_ms_per_object_frame": extra_ms})
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
