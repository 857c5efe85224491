"""Scoring labels against ground truth: per image, per sweep, overall (the paper's mIoUs) and its tables and plots.

Overall object mIoU is the mean of per-object mean IoUs, as the paper computes it; robot mIoU
is the mean over arm sweeps; foreground mIoU (arm + object) the mean over object sweeps.
DESIGN.md's rule (every frame with an object pixel scored, unlabelled frames as empty
predictions) is ``contract``. ``python -m rslos3d.evaluate`` is the command line.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from .contract import LABEL_IGNORE, LABEL_OBJECT
from .errors import InputError
from .imageio import read_label, write_figure
from .metrics import BOUNDARY_DILATION_RATIO, BOUNDARY_F_TOLERANCE_RATIO, image_scores, mean_scores
from .sweep import FrameRecord, Sweep, find_sweeps

EVALUATION_FORMAT = "rslos3d.evaluation/1"
MIN_OBJECT_PX = 100
"""A ground-truth object smaller than this (px at 640x480, scaled by area) is all but hidden behind the
arm: its pixels are ignored (255) instead of scored, and the frames are counted in ``tiny_objects``."""


PASS1_FOLDER = "pass1"
"""Pass 1's labels of the object sweeps pass 2 relabelled (``collect``'s ``OUT/pass1/<sweep>/``)."""


def evaluate(out: Path, gt_inputs: Sequence[Path | Sweep], labels_folder: str = "labels",
             scored: Mapping[str, dict | None] | None = None, scored_clouds: Mapping[str, dict] | None = None) -> dict:
    """The evaluation of ``out/labels`` against the ground truth of the sweeps (or dataset / sweep folders)
    ``gt_inputs``.

    ``labels_folder="pass1"`` scores pass 1's labels instead, for the object sweeps that have them there (the other
    sweeps' labels are pass 1's anyway). ``scored``: sweep name -> its entry from ``score_sweep`` made earlier (by
    ``collect`` as each sweep finished: the same figures, not read again); the other sweeps are scored here;
    ``scored_clouds``: the same for the clouds' scores (``clouds.score_clouds``' ``scored``).
    """
    out = Path(out)
    if not (out / "labels").is_dir():
        raise InputError(out, None, "a collect output folder with labels/", "no labels/ folder")
    scored = scored or {}
    sweeps_out = {}
    paths = [p for p in gt_inputs if not isinstance(p, Sweep)]
    sweeps = [s for s in gt_inputs if isinstance(s, Sweep)] + list(find_sweeps(paths) if paths else ())
    for sweep in sweeps:
        entry = scored[sweep.name] if sweep.name in scored else score_sweep(out, sweep, labels_folder)
        if entry is not None:
            sweeps_out[sweep.name] = entry
    if not sweeps_out:
        raise InputError(paths[0] if paths else None, "gt/", "sweeps with ground-truth label images", "none")

    def sweep_mean(kind: str, cls: str) -> list[float]:
        return [s["mean"][cls]["iou"] for s in sweeps_out.values() if s["kind"] == kind and cls in s["mean"]]

    per_object: dict[str, list[float]] = {}
    object_images: dict[str, list[dict]] = {}
    for s in sweeps_out.values():
        if s["kind"] == "object" and "object" in s["mean"]:
            per_object.setdefault(s["object"], []).append(s["mean"]["object"]["iou"])
            object_images.setdefault(s["object"], []).extend(i for i in s["images"] if "object" in i["scores"])
    overall = {
        "robot_miou_arm_sweeps": _mean(sweep_mean("arm", "robot")),
        "foreground_miou_object_sweeps": _mean(sweep_mean("object", "foreground")),
        "object_miou": _mean([_mean(v) for v in per_object.values()]),
        "per_object_iou": {k: _mean(v) for k, v in per_object.items()},
        "per_object": {name: {
            "iou": _mean([i["scores"]["object"]["iou"] for i in images]),
            "boundary_iou": _mean([i["scores"]["object"].get("boundary_iou") for i in images]),
            "boundary_f": _mean([i["scores"]["object"].get("boundary_f") for i in images]),
            "precision": _mean([i["scores"]["object"]["precision"] for i in images]),
            "recall": _mean([i["scores"]["object"]["recall"] for i in images]),
            "object_px": _mean([i["scores"]["object"]["gt_px"] for i in images]),
            "saturation": _mean([i["object_saturation"] for i in images]),
            "frames": len(images)} for name, images in object_images.items()},
        "object_labels_present": any(image["scores"].get("object", {}).get("precision", 0) > 0
                                     for s in sweeps_out.values() for image in s["images"]),
        "frames": sum(s["frames_with_gt"] for s in sweeps_out.values()),
        "labelled": sum(s["labelled"] for s in sweeps_out.values()),
        "tiny_objects": sum(s["tiny_objects"] for s in sweeps_out.values()),
        "contract": contract_scores(sweeps_out),
        "object_in_view": sum(s["object_in_view"] for s in sweeps_out.values()),
        "object_in_view_labelled": sum(s["object_in_view_labelled"] for s in sweeps_out.values()),
    }
    overall["object_boundary_iou"] = _mean([v["boundary_iou"] for v in overall["per_object"].values()])
    overall["object_boundary_f"] = _mean([v["boundary_f"] for v in overall["per_object"].values()])
    evaluation = {"format": EVALUATION_FORMAT, "labels": labels_folder, "overall": overall, "sweeps": sweeps_out}
    if (out / "clouds").is_dir() and labels_folder == "labels":
        from .clouds import score_clouds

        evaluation["clouds"] = score_clouds(out, sweeps, scored=scored_clouds)
    return evaluation


def score_sweep(out: Path, sweep: Sweep, labels_folder: str = "labels",
                rgb_of: Callable[[str], np.ndarray | None] | None = None,
                gt_of: Callable[[FrameRecord], np.ndarray | None] | None = None) -> dict | None:
    """One sweep's entry of ``evaluate``'s ``sweeps``: every frame with gt scored (``image_scores``: DESIGN.md's rule
    as ``contract``, and with tiny objects ignored as ``scores``), or None when the sweep has no gt.

    ``rgb_of``: frame id -> its RGB image where the caller holds it (for the object's saturation; None: read);
    ``gt_of``: a frame's gt labels as ``Sweep.load_gt`` gives them (None: read them)."""
    out = Path(out)
    images, labelled, with_gt, tiny, visible, visible_labelled = [], 0, 0, 0, 0, 0
    min_object_px = MIN_OBJECT_PX * sweep.camera.area_scale
    folder = labels_folder if (out / labels_folder / sweep.name).is_dir() else "labels"
    for frame in sweep.frames:
        gt = sweep.load_gt(frame) if gt_of is None else gt_of(frame)
        if gt is None:
            continue
        with_gt += 1
        object_px = int(np.sum(gt == LABEL_OBJECT))
        path = out / folder / sweep.name / f"{frame.id}.png"
        prediction = read_label(path) if path.exists() else np.zeros_like(gt)  # unlabelled: an empty prediction
        contract = image_scores(prediction, gt)  # DESIGN's rule: every frame with an object pixel is scored
        scores = contract
        if 0 < object_px < min_object_px:
            scores = image_scores(prediction, np.where(gt == LABEL_OBJECT, LABEL_IGNORE, gt).astype(np.uint8))
            tiny += 1
        labelled += path.exists()
        if object_px >= min_object_px:  # the object in plain view: a frame that should have a label
            visible += 1
            visible_labelled += path.exists()
        image = {"id": frame.id, "labelled": path.exists(), "scores": scores, "contract": contract}
        if "object" in scores:  # what the paper plots per-object IoU against
            rgb = rgb_of(frame.id) if rgb_of is not None else None
            try:
                rgb = sweep.load_rgb(frame) if rgb is None else rgb
                image["object_saturation"] = object_saturation(rgb, gt == LABEL_OBJECT)
            except InputError:  # an unreadable RGB frame: scored, but it has no colour to report
                image["object_saturation"] = float("nan")
        images.append(image)
    if with_gt == 0:
        return None
    return {"kind": sweep.kind, "object": sweep.object, "frames_with_gt": with_gt, "labelled": labelled,
            "tiny_objects": tiny, "object_in_view": visible, "object_in_view_labelled": visible_labelled,
            "mean": mean_scores(image["scores"] for image in images),
            "contract_mean": mean_scores(image["contract"] for image in images), "images": images}


def contract_scores(sweeps_out: dict[str, dict]) -> dict:
    """The scores exactly as ``DESIGN.md`` ("How labels are scored") defines them, which held-back benchmarks use:
    every frame whose ``gt/`` shows an object pixel is scored, however few (no floor), a skipped frame scores 0;
    object mIoU is the mean of per-object means of the per-sweep frame means; robot mIoU the mean over arm sweeps.
    Precision and recall are averaged the same way."""
    per_object: dict[str, list[dict]] = {}
    robot = []
    for s in sweeps_out.values():
        mean = s["contract_mean"]
        if s["kind"] == "object" and "object" in mean:
            per_object.setdefault(s["object"], []).append(mean["object"])
        if s["kind"] == "arm" and "robot" in mean:
            robot.append(mean["robot"]["iou"])
    objects = {name: {key: _mean([m.get(key) for m in means]) for key in ("iou", "precision", "recall", "boundary_iou",
                                                                                "boundary_f")}
               for name, means in per_object.items()}
    for name, means in per_object.items():
        objects[name]["frames"] = int(sum(m["images"] for m in means))
    return {"object_miou": _mean([o["iou"] for o in objects.values()]),
            "object_precision": _mean([o["precision"] for o in objects.values()]),
            "object_recall": _mean([o["recall"] for o in objects.values()]),
            "object_boundary_iou": _mean([o["boundary_iou"] for o in objects.values()]),
            "object_boundary_f": _mean([o["boundary_f"] for o in objects.values()]),
            "robot_miou_arm_sweeps": _mean(robot), "per_object": objects}


def figure(value: float | None, digits: int = 3) -> str:
    """A figure for a markdown table: ``digits`` decimals, "–" where there is none."""
    return "–" if value is None else f"{value:.{digits}f}"


def object_saturation(rgb: np.ndarray, mask: np.ndarray) -> float:
    """Mean HSV saturation in [0, 1] of the (H, W, 3) uint8 RGB pixels under the (H, W) bool mask."""
    saturation = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)[..., 1]
    return float(saturation[mask].mean() / 255.0) if mask.any() else float("nan")


def object_summary(evaluation: dict) -> dict[str, float | None]:
    """The paper's Table III row: object mIoU, precision and recall, each the mean of per-object means."""
    per_object = evaluation["overall"]["per_object"]
    return {key: _mean([v[key] for v in per_object.values()]) for key in ("iou", "precision", "recall")}


def paper_tables(evaluations: dict[str, dict]) -> str:
    """Markdown of the paper's Table III (one row per method / ablation) and Table IV (per object, every method)."""
    lines = ["## Table III: object segmentation (means of per-object means)", "",
             "mIoU, precision, recall: frames showing fewer than 100 object px (at 640x480) ignored, as before; "
             "DESIGN mIoU: every frame with an object pixel scored, a skipped frame 0 (DESIGN.md, the held-back "
             "benchmarks' rule).", "",
             "| method | mIoU | precision | recall | DESIGN mIoU | DESIGN precision | DESIGN recall |",
             "|---|---|---|---|---|---|---|"]
    for name, evaluation in evaluations.items():
        row = object_summary(evaluation)
        contract = evaluation["overall"]["contract"]
        lines.append(f"| {name} | {figure(row['iou'])} | {figure(row['precision'])} | {figure(row['recall'])} | "
                     f"{figure(contract['object_miou'])} | {figure(contract['object_precision'])} | "
                     f"{figure(contract['object_recall'])} |")
    objects = sorted({o for e in evaluations.values() for o in e["overall"]["per_object"]})
    names = list(evaluations)
    lines += ["", "## Table IV: object mIoU per object", "",
              "| object | px per frame | mean saturation | " + " | ".join(names) + " |",
              "|---|---|---|" + "---|" * len(names)]
    for obj in objects:
        any_entry = next(e["overall"]["per_object"][obj] for e in evaluations.values()
                         if obj in e["overall"]["per_object"])
        cells = [figure(e["overall"]["per_object"].get(obj, {}).get("iou")) for e in evaluations.values()]
        lines.append(f"| {obj} | {any_entry['object_px']:.0f} | {figure(any_entry['saturation'])} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_per_object(evaluations: dict[str, dict], folder: Path) -> list[Path]:
    """PNG plots of per-object mIoU against pixels per object and against mean saturation (the paper's figures), and
    of per-object boundary IoU against pixels per object (small objects are mostly outline)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for key, label, score, name in (
            ("object_px", "object pixels per frame (ground truth)", "iou", "miou_vs_pixels.png"),
            ("saturation", "mean HSV saturation of the object", "iou", "miou_vs_saturation.png"),
            ("object_px", "object pixels per frame (ground truth)", "boundary_iou", "boundary_iou_vs_pixels.png"),
            ("object_px", "object pixels per frame (ground truth)", "boundary_f", "boundary_f_vs_pixels.png")):
        figure, axes = plt.subplots(figsize=(6, 4), dpi=120)
        for method, evaluation in evaluations.items():
            per_object = evaluation["overall"]["per_object"]
            xs = [v[key] for v in per_object.values()]
            ys = [np.nan if v.get(score) is None else v[score] for v in per_object.values()]
            axes.scatter(xs, ys, label=method, s=24)
            if method == next(iter(evaluations)):
                for obj, x, y in zip(per_object, xs, ys):
                    axes.annotate(obj, (x, y), fontsize=6, xytext=(3, 3), textcoords="offset points")
        axes.set_xlabel(label)
        axes.set_ylabel({"iou": "object mIoU", "boundary_iou": "object boundary IoU (Cheng et al. 2021)",
                         "boundary_f": f"object boundary F ({BOUNDARY_F_TOLERANCE_RATIO:g} of the diagonal)"}[score])
        axes.set_ylim(0, 1)
        axes.grid(alpha=0.3)
        axes.legend(fontsize=7)
        figure.tight_layout()
        path = Path(folder) / name
        write_figure(path, figure)
        written.append(path)
    return written


def _mean(values: list[float]) -> float | None:
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(values)) if values else None


def passes_markdown(final: dict, pass1: dict) -> list[str]:
    """Pass 1 and pass 2 side by side (object mIoU both ways, precision, recall, per object): markdown lines."""
    rows = []
    for name, e in (("pass 1 (each frame on its own)", pass1), ("pass 2 (from the sweep's object model)", final)):
        o, c = e["overall"], e["overall"]["contract"]
        rows.append(f"| {name} | {figure(o['object_miou'])} | {figure(c['object_miou'])} | "
                    f"{figure(c['object_precision'])} | {figure(c['object_recall'])} | "
                    + " | ".join(figure(v["iou"]) for v in c["per_object"].values()) + " |")
    objects = list(final["overall"]["contract"]["per_object"])
    return ["## Pass 1 and pass 2", "",
            "Object mIoU with the 100 px floor and by DESIGN.md's rule (every frame with an object pixel scored, "
            "skipped frames 0); DESIGN precision and recall; DESIGN IoU per object.", "",
            "| labels | object mIoU | DESIGN mIoU | precision | recall | " + " | ".join(objects) + " |",
            "|---|---|---|---|---|" + "---|" * len(objects), *rows, ""]


def markdown(evaluation: dict, pass1: dict | None = None) -> str:
    """The evaluation as a markdown report (with pass 1's beside it, when given)."""
    o = evaluation["overall"]
    lines = ["# rslos3d evaluation", "",
             f"{o['labelled']} of {o['frames']} frames with ground truth were labelled (unlabelled frames score as "
             f"empty). {o['tiny_objects']} frames show less than {MIN_OBJECT_PX} px (at 640x480) of the object: its "
             "pixels there are ignored, not scored.", "",
             "| metric | value |", "|---|---|",
             f"| robot mIoU (arm sweeps) | {figure(o['robot_miou_arm_sweeps'])} |",
             f"| arm + object foreground mIoU (object sweeps) | {figure(o['foreground_miou_object_sweeps'])} |",
             f"| object mIoU (mean of per-object means) | {figure(o['object_miou'])} |",
             f"| object mIoU, every frame scored (DESIGN.md's rule, the held-back benchmarks') | "
             f"{figure(o['contract']['object_miou'])} |",
             f"| object boundary IoU (Cheng et al. 2021, band {BOUNDARY_DILATION_RATIO:g} of the diagonal; mean of "
             f"per-object means) | {figure(o.get('object_boundary_iou'))} |",
             f"| object boundary F (outlines within {BOUNDARY_F_TOLERANCE_RATIO:g} of the diagonal; mean of "
             f"per-object means) | {figure(o.get('object_boundary_f'))} |",
             f"| object frames labelled, of those showing >= {MIN_OBJECT_PX} object px | "
             f"{o['object_in_view_labelled']} of {o['object_in_view']} |", ""]
    if pass1 is not None:
        lines += passes_markdown(evaluation, pass1)
    if o["object_miou"] is not None and not o["object_labels_present"]:
        lines += ["No frame carries object labels (2) — an output of a version before the SRN, or every object frame "
                  "skipped (see report.md) — so object mIoU is 0 and the foreground row is the one to read.", ""]
    if o["per_object"]:
        lines += ["| object | frames | px per frame | saturation | IoU | boundary IoU | boundary F | precision "
                  "| recall |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for name, v in o["per_object"].items():
            lines.append(f"| {name} | {v['frames']} | {v['object_px']:.0f} | {figure(v['saturation'])} | "
                         f"{figure(v['iou'])} | {figure(v.get('boundary_iou'))} | {figure(v.get('boundary_f'))} | "
                         f"{figure(v['precision'])} | "
                         f"{figure(v['recall'])} |")
        lines += ["", "Plots: `miou_vs_pixels.png`, `miou_vs_saturation.png`, `boundary_iou_vs_pixels.png`, "
                  "`boundary_f_vs_pixels.png`.", ""]
    lines += clouds_markdown(evaluation.get("clouds") or {})
    lines += sweeps_markdown(evaluation["sweeps"])
    return "\n".join(lines) + "\n"


def sweeps_markdown(sweeps: dict[str, dict]) -> list[str]:
    """The per-sweep table: each class's mean scores over the frames whose gt holds it, with their count; a sweep
    none of whose frames holds a class (the arm out of sight in every background frame) on one row of "–"."""
    lines = ["| sweep | kind | object | labelled | class | frames scored | IoU | boundary IoU | boundary F | precision "
             "| recall |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, s in sweeps.items():
        head = f"| {name} | {s['kind']} | {s['object'] or ''} | {s['labelled']}/{s['frames_with_gt']} |"
        if not s["mean"]:
            lines.append(f"{head} – | 0 | – | – | – | – | – |")
        for cls, m in s["mean"].items():
            lines.append(f"{head} {cls} | {m.get('images', '–')} | {figure(m['iou'])} | "
                         f"{figure(m.get('boundary_iou'))} | {figure(m.get('boundary_f'))} | "
                         f"{figure(m['precision'])} | {figure(m['recall'])} |")
    lines += ["", f"A class is scored on the frames whose gt/ holds it (a frame without a label file scores 0 there; "
              f"the object's pixels of a frame showing less than {MIN_OBJECT_PX} px of it are ignored, as above); a "
              "frame whose gt/ holds none of it is not scored, so a sweep with nothing to find shows \"–\" (no frame "
              "scored), never 0.", ""]
    return lines


def clouds_markdown(clouds: dict[str, dict]) -> list[str]:
    """The fused clouds' table (Chamfer, precision / recall / F at 5 mm), markdown lines; none without clouds."""
    if not clouds:
        return []
    lines = ["## Fused object clouds against the true mesh", "",
             "Gripper frame. Precision: fused points within 5 mm of the true surface. Recall: true-surface points "
             "with a fused point within 5 mm, on the whole surface and on the part some view saw (observed). "
             "Chamfer: Open3D's (the sum of both mean nearest-neighbour distances).", "",
             "| object | points | precision@5mm | recall@5mm | F@5mm | Chamfer (mm) | observed share | "
             "recall@5mm observed | F@5mm observed |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, c in clouds.items():
        if "reason" in c:
            lines.append(f"| {name} | no cloud: {c['reason']} | | | | | | | |")
            continue
        s, o = c["surface"], c["observed"]
        lines.append(f"| {name} | {s['points']} | {figure(s['precision@5mm'])} | {figure(s['recall@5mm'])} | "
                     f"{figure(s['fscore@5mm'])} | {figure(s['chamfer_mm'], 2)} | "
                     f"{figure(c['observed_fraction'], 2)} | "
                     f"{figure(o['recall@5mm'])} | {figure(o['fscore@5mm'])} |")
    scored = [c for c in clouds.values() if "surface" in c]
    if scored:
        mean = lambda key: float(np.mean([c["surface"][key] for c in scored]))  # noqa: E731
        lines.append(f"| mean of {len(scored)} | | {mean('precision@5mm'):.3f} | {mean('recall@5mm'):.3f} | "
                     f"{mean('fscore@5mm'):.3f} | {mean('chamfer_mm'):.2f} | | | |")
    return lines + [""]
