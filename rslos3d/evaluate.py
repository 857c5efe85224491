"""``python -m rslos3d.evaluate OUT --gt DATASET``: score ``collect``'s labels against the dataset's ``gt/``.

Writes ``OUT/evaluation.json`` (per image, per sweep, overall) and ``OUT/evaluation.md``.
Overall object mIoU is the mean of per-object mean IoUs, as the paper computes it; robot mIoU
is the mean over arm sweeps; foreground mIoU (arm + object) the mean over object sweeps.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .errors import InputError
from .imageio import read_label, write_json_atomic, write_text_atomic
from .metrics import image_scores, mean_scores
from .sweep import find_sweeps

EVALUATION_FORMAT = "rslos3d.evaluation/1"


def evaluate(out: Path, gt_inputs: list[Path]) -> dict:
    """The evaluation of ``out/labels`` against the ground truth of the sweeps in ``gt_inputs``."""
    if not (out / "labels").is_dir():
        raise InputError(out, None, "a collect output folder with labels/", "no labels/ folder")
    sweeps_out = {}
    for sweep in find_sweeps(gt_inputs):
        images, labelled, with_gt = [], 0, 0
        for frame in sweep.frames:
            gt = sweep.load_gt(frame)
            if gt is None:
                continue
            with_gt += 1
            path = out / "labels" / sweep.name / f"{frame.id}.png"
            if path.exists():
                prediction = read_label(path)
                labelled += 1
            else:
                prediction = np.zeros_like(gt)  # an unlabelled frame scores as an empty prediction
            scores = image_scores(prediction, gt)
            images.append({"id": frame.id, "labelled": path.exists(), "scores": scores})
        if with_gt == 0:
            continue
        sweeps_out[sweep.name] = {
            "kind": sweep.kind, "object": sweep.object, "frames_with_gt": with_gt, "labelled": labelled,
            "mean": mean_scores(image["scores"] for image in images), "images": images,
        }
    if not sweeps_out:
        raise InputError(gt_inputs[0], "gt/", "sweeps with ground-truth label images", "none")

    def sweep_mean(kind: str, cls: str) -> list[float]:
        return [s["mean"][cls]["iou"] for s in sweeps_out.values() if s["kind"] == kind and cls in s["mean"]]

    per_object: dict[str, list[float]] = {}
    for s in sweeps_out.values():
        if s["kind"] == "object" and "object" in s["mean"]:
            per_object.setdefault(s["object"], []).append(s["mean"]["object"]["iou"])
    overall = {
        "robot_miou_arm_sweeps": _mean(sweep_mean("arm", "robot")),
        "foreground_miou_object_sweeps": _mean(sweep_mean("object", "foreground")),
        "object_miou": _mean([_mean(v) for v in per_object.values()]),
        "per_object_iou": {k: _mean(v) for k, v in per_object.items()},
        "object_labels_present": any(image["scores"].get("object", {}).get("precision", 0) > 0
                                     for s in sweeps_out.values() for image in s["images"]),
        "frames": sum(s["frames_with_gt"] for s in sweeps_out.values()),
        "labelled": sum(s["labelled"] for s in sweeps_out.values()),
    }
    return {"format": EVALUATION_FORMAT, "overall": overall, "sweeps": sweeps_out}


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def markdown(evaluation: dict) -> str:
    """The evaluation as a markdown report."""
    o = evaluation["overall"]
    fmt = lambda v: "–" if v is None else f"{v:.3f}"  # noqa: E731
    lines = ["# rslos3d evaluation", "",
             f"{o['labelled']} of {o['frames']} frames with ground truth were labelled (unlabelled frames score as empty).", "",
             "| metric | value |", "|---|---|",
             f"| robot mIoU (arm sweeps) | {fmt(o['robot_miou_arm_sweeps'])} |",
             f"| arm + object foreground mIoU (object sweeps) | {fmt(o['foreground_miou_object_sweeps'])} |",
             f"| object mIoU (mean of per-object means) | {fmt(o['object_miou'])} |", ""]
    if o["object_miou"] is not None and not o["object_labels_present"]:
        lines += ["No frame carries object labels (2): object sweeps hold the arm + object foreground as robot (1) "
                  "until the SRN separates them, so object mIoU is 0 and the foreground row is the one to read.", ""]
    lines += [
             "| sweep | kind | object | labelled | class | IoU | precision | recall |", "|---|---|---|---|---|---|---|---|"]
    for name, s in evaluation["sweeps"].items():
        for cls, m in s["mean"].items():
            lines.append(f"| {name} | {s['kind']} | {s['object'] or ''} | {s['labelled']}/{s['frames_with_gt']} | {cls} | "
                         f"{m['iou']:.3f} | {m['precision']:.3f} | {m['recall']:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rslos3d.evaluate", description=__doc__)
    parser.add_argument("out", type=Path, help="a collect output folder")
    parser.add_argument("--gt", type=Path, nargs="+", required=True, help="dataset or sweep folders with gt/")
    args = parser.parse_args(argv)
    try:
        evaluation = evaluate(args.out, args.gt)
    except InputError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    write_json_atomic(args.out / "evaluation.json", evaluation)
    text = markdown(evaluation)
    write_text_atomic(args.out / "evaluation.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
