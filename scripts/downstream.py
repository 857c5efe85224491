"""The labels proved downstream: one detector trained on rslos3d's labels and, identically, on the ground truth.

    .venv/bin/python scripts/downstream.py DATASET --labels OUT --work WORK [--seeds 0 1] [--preset cpu|paper]
        [--weights FILE] [--device auto] [overrides: --epochs N --lr LR --crop PX --paste N ...]

DATASET is a synthetic dataset with in-context scenes (``synth --scenes N``: ``DATASET/scenes/coco.json``, objects
resting on the table among clutter the detector never saw, same room, lighting and sensor as the sweeps); OUT is
``collect``'s output over its sweeps. The same frames are exported as COCO once per label source (``export_coco``:
collect's ``labels/`` into ``OUT/coco_downstream/``, the sweeps' ``gt/`` into ``OUT/coco_downstream_gt/``, with
``--pass1`` ``pass1/`` into ``OUT/coco_downstream_pass1/``; every labelled frame in train), then per seed the same
Mask R-CNN (``--preset``, random weights or ``--weights``) is trained on each with the same schedule and scored
on the scenes: box and mask AP, AP50, AP75 (pycocotools). Written to WORK:
``result.md`` / ``result.json`` (the table, the ratio ours / ground truth per seed and its spread, per-epoch losses,
settings, minutes, and the training labels against the ground truth: object mIoU, boundary IoU and boundary F by
``rslos3d.evaluate``'s rule, so a label change is judged by its outlines and by what it does to a detector) and
``predictions.png`` (detections of the first seed's models on four test scenes, a row per
label source, kept in ``predictions/``).
A call into a WORK holding results of the same data and schedule keeps them and trains only what is missing (an
interrupted experiment resumed; ``--pass1``, pass 1's labels, or another seed added later).

``--preset cpu`` (default) is a ResNet-18 FPN that learns from random weights in minutes on two cores (GroupNorm,
light heads, half-size frames, crops with copy-paste, AdamW: ``rslos3d.maskrcnn.PRESETS``); ``--preset paper`` is
the paper's R50-FPN at 640x480 (with ``--weights`` a COCO state_dict, on a GPU when one is present).

Targets (issue 15): <= 30 min on 2 cores for the 12 YCB objects with >= 20 frames per sweep; mask AP trained on
rslos3d's labels >= 0.90 x trained on ground truth; the ratio over two seeds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import cv2
import numpy as np
import torch
from pycocotools import mask as mask_utils
from tqdm import tqdm

from rslos3d.coco import CocoConfig, export_coco
from rslos3d.errors import InputError
from rslos3d.imageio import read_json, read_rgb, write_json_atomic, write_png, write_text_atomic
from rslos3d.maskrcnn import (
    BACKBONES,
    OPTIMIZERS,
    PRESETS,
    CocoMaskDataset,
    Evaluation,
    FinetuneConfig,
    build_maskrcnn,
    evaluate_model,
    finetune,
    load_matching_weights,
    predict,
    resolve_device,
)
from rslos3d.synth.poor import POOR_KINDS, make_poor

PASS1 = "rslos3d pass 1"
FILTERED = "rslos3d filtered"
REFERENCE = "ground truth"
SOURCES = {"rslos3d": ("labels", "coco_downstream"), FILTERED: ("labels", "coco_downstream_filtered"),
           PASS1: ("pass1", "coco_downstream_pass1"), REFERENCE: ("gt", "coco_downstream_gt")}
"""Label source -> (export_coco source, folder under OUT). ``PASS1`` (the labels before the consistent-labels stage,
``OUT/pass1``) only with ``--pass1``; ``FILTERED`` (collect's labels less the frames predicted below
``--min-predicted-iou``, trained for as many steps as the unfiltered labels) only with it; ratios are to
``REFERENCE`` (left out with ``--no-gt``)."""

RESULT_FORMAT = "rslos3d.downstream/1"
PICTURE_SCENES = 4
PICTURE_MIN_SCORE = 0.5


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="scripts/downstream.py", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", type=Path, help="synthetic dataset with scenes/coco.json (synth --scenes N)")
    parser.add_argument("--labels", type=Path, required=True, help="collect's output folder over the dataset")
    parser.add_argument("--work", type=Path, required=True, help="folder for result.md, result.json, predictions.png")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="default: %(default)s")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="cpu",
                        help="schedule (rslos3d.maskrcnn.PRESETS): cpu (ResNet-18 FPN from random weights, about 6 min "
                             "a training on 2 cores) or paper (R50-FPN at 640x480; a GPU). Default: %(default)s")
    parser.add_argument("--weights", type=Path, help="state_dict to start from (matching tensors; default random)")
    parser.add_argument("--pass1", action="store_true",
                        help="also train on pass 1's labels (OUT/pass1: the labels before the consistent-labels stage)")
    parser.add_argument("--min-predicted-iou", type=float, default=None, metavar="X",
                        help="also train on collect's labels less the frames predicted below X (export_coco "
                             "--min-predicted-iou), for as many steps as on all of them: the pair compared per seed")
    parser.add_argument("--no-gt", action="store_true",
                        help="do not train on the ground truth (one training a seed fewer)")
    parser.add_argument("--make-poor", nargs="+", metavar="SWEEP=KIND", default=None,
                        help=f"instead of training: copy DATASET to --work/dataset with these sweeps made poor on "
                             f"purpose ({', '.join(POOR_KINDS)}), then stop")
    overrides = parser.add_argument_group("overrides of the preset")
    overrides.add_argument("--backbone", choices=BACKBONES)
    overrides.add_argument("--epochs", type=int)
    overrides.add_argument("--batch", type=int, help="images per step")
    overrides.add_argument("--optimizer", choices=OPTIMIZERS)
    overrides.add_argument("--lr", type=float, help="learning rate")
    overrides.add_argument("--image-scale", type=float, help="factor every image is scaled by before the network")
    overrides.add_argument("--crop", type=int, help="training crop side, px of the frame (0: whole frames)")
    overrides.add_argument("--paste", type=int, help="up to this many instances pasted per training image (0: none)")
    parser.add_argument("--max-minutes", type=float, default=FinetuneConfig().max_minutes,
                        help="per training run, then it is scored (default: %(default)s)")
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda (default: %(default)s)")
    return parser


def config_from(args: argparse.Namespace, seed: int) -> FinetuneConfig:
    """The schedule both label sources train with: the preset, the flags given over it, ``norm`` for ``--weights``."""
    config = PRESETS[args.preset]
    given = {"backbone": args.backbone, "epochs": args.epochs, "batch_size": args.batch, "optimizer": args.optimizer,
             "lr": args.lr, "image_scale": args.image_scale}
    config = replace(config, **{k: v for k, v in given.items() if v is not None}, device=args.device,
                     max_minutes=args.max_minutes, seed=seed)
    augment = config.augment
    if args.crop is not None:
        augment = replace(augment, crop_px=args.crop or None)
    if args.paste is not None:
        augment = replace(augment, paste_max=args.paste)
    return replace(config, augment=augment).with_weights(args.weights is not None)


def sources_of(args: argparse.Namespace) -> list[str]:
    return [name for name in SOURCES if (name != PASS1 or args.pass1) and (name != REFERENCE or not args.no_gt)
            and (name != FILTERED or args.min_predicted_iou is not None)]


def export_sources(labels: Path, dataset: Path, names: list[str],
                   min_predicted_iou: float | None = None) -> dict[str, Path]:
    """COCO train files of the same frames from each label source: source name -> train.json."""
    files = {}
    for name in names:
        source, folder = SOURCES[name]
        threshold = min_predicted_iou if name == FILTERED and min_predicted_iou is not None else 0.0
        summary = export_coco(labels, CocoConfig(source=source, folder=folder, val_fraction=0.0, images="link",
                                                 min_predicted_iou=threshold), [dataset])
        files[name] = summary.folder / "train.json"
    return files


def matched_steps(config: FinetuneConfig, images: int, reference_images: int) -> FinetuneConfig:
    """``config`` with as many epochs as make a training on ``images`` images take the steps one on
    ``reference_images`` takes (the filtered labels against all of them: the same number of iterations)."""
    steps = config.epochs * -(-reference_images // config.batch_size)
    return replace(config, epochs=max(1, round(steps / -(-images // config.batch_size))))


def label_quality(labels: Path, dataset: Path, names: list[str]) -> dict[str, dict]:
    """The training labels of each source but the ground truth against the ground truth (``rslos3d.evaluation``,
    DESIGN.md's rule): source name -> object mIoU, boundary IoU, boundary F, precision, recall, per object."""
    from rslos3d.evaluation import evaluate

    quality = {}
    for name in names:
        if name == REFERENCE:
            continue
        contract = evaluate(labels, [dataset], SOURCES[name][0])["overall"]["contract"]
        quality[name] = {key: contract[f"object_{key}"] for key in ("miou", "boundary_iou", "boundary_f", "precision",
                                                                     "recall")}
        quality[name]["per_object"] = {obj: {k: v[k] for k in ("iou", "boundary_iou", "boundary_f")}
                                       for obj, v in contract["per_object"].items()}
    return quality


def earlier_runs(args: argparse.Namespace) -> dict[int, dict]:
    """Runs of an earlier call into the same WORK with the same data and schedule (what a resumed or extended
    experiment keeps: ``--pass1`` or more ``--seeds`` later adds only the missing trainings); {} otherwise."""
    path = args.work / "result.json"
    if not path.is_file():
        return {}
    try:
        earlier = read_json(path)
    except InputError:
        return {}
    settings = earlier.get("settings", {}) if isinstance(earlier, dict) else {}
    if earlier.get("format") != RESULT_FORMAT or any(settings.get(k) != v
                                                     for k, v in _jsonable(experiment(args)).items()):
        return {}
    return {int(seed): by_source for seed, by_source in earlier.get("runs", {}).items()}


def experiment(args: argparse.Namespace) -> dict:
    """What makes two calls' trainings the same experiment: data, schedule (seed apart), starting weights."""
    return {"dataset": str(args.dataset), "labels": str(args.labels), "config": asdict(config_from(args, 0)),
            "weights": str(args.weights) if args.weights else None}


def _jsonable(value):
    """``value`` as JSON reads it back (tuples as lists)."""
    return json.loads(json.dumps(value))


def train_and_score(train_json: Path, test_json: Path, config: FinetuneConfig, weights: Path | None,
                    label: str) -> tuple[torch.nn.Module, CocoMaskDataset, Evaluation, dict]:
    train = CocoMaskDataset(train_json)
    if len(train) == 0 or not train.categories:
        raise InputError(train_json, "images", "labelled frames with object instances", "none")
    model = build_maskrcnn(len(train.categories) + 1, config)
    loaded = load_matching_weights(model, weights).summary() if weights else "random"
    steps = config.epochs * -(-len(train) // config.batch_size)
    with tqdm(total=steps, unit="step", desc=label, file=sys.stderr) as bar:
        result = finetune(model, train, config, step_progress=lambda i, t, loss: bar.update(1))
    evaluation = evaluate_model(model, test_json, train.categories, config)
    record = {"train_images": len(train), "classes": list(train.categories), "weights": loaded,
              "minutes": result.seconds / 60, "stopped": result.stopped,
              "epochs": [asdict(e) for e in result.history], "bbox": dict(evaluation.bbox),
              "segm": dict(evaluation.segm), "test_images": evaluation.images, "detections": evaluation.detections,
              "unknown_categories": list(evaluation.unknown_categories)}
    return model, train, evaluation, record


def predictions_row(name: str, model: torch.nn.Module, classes: list[str], test_json: Path,
                    config: FinetuneConfig) -> np.ndarray:
    """A model's detections (score >= PICTURE_MIN_SCORE) over the first PICTURE_SCENES test scenes, side by side."""
    dataset = CocoMaskDataset(test_json, categories=classes)
    results = predict(model, dataset, config)
    names = {c["id"]: c["name"] for c in dataset.data["categories"]}
    panels = []
    for index in range(min(PICTURE_SCENES, len(dataset))):
        image = read_rgb(dataset.image_path(index)).copy()
        image_id = int(dataset.images[index]["id"])
        rng = np.random.default_rng(0)
        for r in (r for r in results if r["image_id"] == image_id and r["score"] >= PICTURE_MIN_SCORE):
            mask = mask_utils.decode(r["segmentation"]).astype(bool)
            color = rng.integers(64, 256, 3)
            image[mask] = (0.5 * image[mask] + 0.5 * color).astype(np.uint8)
            x, y = int(r["bbox"][0]), max(int(r["bbox"][1]) - 4, 10)
            cv2.putText(image, f"{names[r['category_id']]} {r['score']:.2f}", (x, y), cv2.FONT_HERSHEY_SIMPLEX,
                        0.4, (255, 255, 255), 1, cv2.LINE_AA)
        panels.append(image)
    row = np.hstack(panels)
    cv2.putText(row, f"trained on {name}", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 0), 2, cv2.LINE_AA)
    return row


def row_path(work: Path, name: str) -> Path:
    """Where the first seed's picture row of label source ``name`` is kept (a resumed call adds its rows)."""
    return work / "predictions" / (name.replace(" ", "_") + ".png")


def predictions_picture(work: Path) -> np.ndarray | None:
    """The kept rows, one per label source in ``SOURCES`` order (None when there are none)."""
    rows = [read_rgb(row_path(work, name)) for name in SOURCES if row_path(work, name).is_file()]
    return np.vstack(rows) if rows else None


def _ratio(by_source: dict, name: str, kind: str) -> float:
    """AP of the detector trained on source ``name``'s labels over the one trained on gt/ (NaN when the latter is 0)."""
    gt = by_source[REFERENCE][kind]["AP"]
    return by_source[name][kind]["AP"] / gt if gt > 0 else float("nan")


def markdown(runs: dict, settings: dict) -> str:
    c = settings["config"]
    lines = ["# Downstream: the same detector trained on rslos3d's labels and on the ground truth", "",
             f"Preset {settings['preset']}: {c['backbone']} FPN ({c['norm']}, {c['fpn_channels']} channels), "
             f"{c['epochs']} epochs, batch {c['batch_size']}, {c['optimizer']} lr {c['lr']}, images "
             f"x{c['image_scale']}, crops {c['augment']['crop_px']} px, up to {c['augment']['paste_max']} pasted "
             f"instances; weights {settings['weights'] or 'random'}; {settings['device']}. Test: "
             f"{settings['test_images']} in-context scenes ({settings['test']}).", "",
             "| seed | labels | train images | box AP | box AP50 | box AP75 | mask AP | mask AP50 | "
             "mask AP75 | minutes |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for seed, by_source in runs.items():
        for name in (n for n in SOURCES if n in by_source):
            r = by_source[name]
            b, m = r["bbox"], r["segm"]
            lines.append(f"| {seed} | {name} | {r['train_images']} | {b['AP']:.3f} | {b['AP50']:.3f} | "
                         f"{b['AP75']:.3f} | {m['AP']:.3f} | {m['AP50']:.3f} | {m['AP75']:.3f} | {r['minutes']:.1f} |")
    names = [name for name in SOURCES if name != REFERENCE and any(name in by_source for by_source in runs.values())]
    lines += ["", "| seed | labels | mask AP ratio to ground truth | box AP ratio |", "|---|---|---|---|"]
    spreads = []
    for name in names:
        ratios = []
        for seed, by_source in runs.items():
            if name in by_source and REFERENCE in by_source:
                ratio = [_ratio(by_source, name, kind) for kind in ("segm", "bbox")]
                ratios.append(ratio[0])
                lines.append(f"| {seed} | {name} | {ratio[0]:.3f} | {ratio[1]:.3f} |")
        finite = [r for r in ratios if np.isfinite(r)]
        if finite:
            spreads.append(f"{name}: mean {np.mean(finite):.3f} over {len(finite)} seed(s), spread (max - min) "
                           f"{max(finite) - min(finite):.3f}")
    if spreads:
        lines += ["", "Mask AP ratio " + "; ".join(spreads) + "."]
    paired = [(seed, by_source[FILTERED], by_source["rslos3d"]) for seed, by_source in runs.items()
              if FILTERED in by_source and "rslos3d" in by_source]
    if paired:
        lines += ["", f"Filtered (frames predicted below {settings.get('min_predicted_iou')} left out, trained for as "
                  "many steps) against all of collect's labels, paired by seed (same initial weights and schedule):",
                  "", "| seed | train images all / filtered | epochs all / filtered | mask AP all | mask AP filtered | "
                  "difference | box AP difference |", "|---|---|---|---|---|---|---|"]
        differences = []
        for seed, filtered, unfiltered in paired:
            difference = filtered["segm"]["AP"] - unfiltered["segm"]["AP"]
            differences.append(difference)
            lines.append(f"| {seed} | {unfiltered['train_images']} / {filtered['train_images']} | "
                         f"{c['epochs']} / {filtered.get('epochs_run_for', '?')} | {unfiltered['segm']['AP']:.3f} | "
                         f"{filtered['segm']['AP']:.3f} | {difference:+.3f} | "
                         f"{filtered['bbox']['AP'] - unfiltered['bbox']['AP']:+.3f} |")
        mean, spread = float(np.mean(differences)), float(np.max(differences) - np.min(differences))
        sign = np.sign(differences)
        verdict = ("a gain beyond the spread" if mean > 0 and np.all(sign > 0) and mean > spread / 2 else
                   "a loss beyond the spread" if mean < 0 and np.all(sign < 0) and -mean > spread / 2 else
                   "no difference beyond the seeds' spread")
        lines += ["", f"Mask AP difference filtered - all: mean {mean:+.3f} over {len(differences)} seeds, spread "
                  f"(max - min) {spread:.3f}: {verdict}."]
    quality = settings.get("label_quality") or {}
    if quality:
        fmt = lambda v: "–" if v is None else f"{v:.3f}"  # noqa: E731
        objects = sorted({o for q in quality.values() for o in q["per_object"]})
        from rslos3d.metrics import BOUNDARY_DILATION_RATIO, BOUNDARY_F_TOLERANCE_RATIO

        lines += ["", "The training labels against the ground truth of the same frames (DESIGN.md's rule; boundary IoU:"
                  f" Cheng et al. 2021, band {100 * BOUNDARY_DILATION_RATIO:g} % of the diagonal; boundary F: outlines "
                  f"within {100 * BOUNDARY_F_TOLERANCE_RATIO:g} % of it):", "",
                  "| labels | object mIoU | boundary IoU | boundary F | precision | recall |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {name} | {fmt(q['miou'])} | {fmt(q['boundary_iou'])} | {fmt(q['boundary_f'])} | "
                  f"{fmt(q['precision'])} | {fmt(q['recall'])} |" for name, q in quality.items()]
        lines += ["", "| object | " + " | ".join(f"{name} IoU / boundary IoU / boundary F" for name in quality) + " |",
                  "|---|" + "---|" * len(quality)]
        for obj in objects:
            cells = []
            for q in quality.values():
                v = q["per_object"].get(obj)
                cells.append("–" if v is None else f"{fmt(v['iou'])} / {fmt(v['boundary_iou'])} / "
                             f"{fmt(v['boundary_f'])}")
            lines.append(f"| {obj} | " + " | ".join(cells) + " |")
    lines += ["", f"Wall time of this call {settings['minutes']:.1f} min (trainings kept from an earlier "
                  "call not counted)."]
    return "\n".join(lines) + "\n"


def write_results(args: argparse.Namespace, runs: dict, start: float, quality: dict | None = None) -> str:
    """``result.md`` / ``result.json`` of the runs so far (``quality``: ``label_quality``'s); returns the markdown."""
    first = next(r for by_source in runs.values() for r in by_source.values())
    settings = {**experiment(args), "test": str(args.dataset / "scenes" / "coco.json"), "label_quality": quality,
                "min_predicted_iou": args.min_predicted_iou,
                "test_images": first["test_images"], "preset": args.preset, "seeds": args.seeds,
                "device": str(resolve_device(args.device)), "minutes": (time.perf_counter() - start) / 60}
    args.work.mkdir(parents=True, exist_ok=True)
    text = markdown(runs, settings)
    write_text_atomic(args.work / "result.md", text)
    write_json_atomic(args.work / "result.json", {"format": RESULT_FORMAT, "settings": settings,
                                                  "runs": {str(k): v for k, v in runs.items()}})
    return text


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    test_json = args.dataset / "scenes" / "coco.json"
    start = time.perf_counter()
    if args.make_poor:
        poor = dict(item.split("=", 1) if "=" in item else (item, "") for item in args.make_poor)
        try:
            make_poor(args.dataset, args.work / "dataset", poor)
        except InputError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        print(f"{args.work / 'dataset'}: {', '.join(f'{k} {v}' for k, v in poor.items())}")
        return 0
    try:
        if not test_json.is_file():
            raise InputError(test_json, None, "the in-context scenes' COCO file (synth --scenes N)", "no such file")
        train_files = export_sources(args.labels, args.dataset, sources_of(args), args.min_predicted_iou)
        quality = label_quality(args.labels, args.dataset, [n for n in sources_of(args) if n != FILTERED])
        images = {name: len(read_json(path)["images"]) for name, path in train_files.items()}
        runs = earlier_runs(args)
        for seed in args.seeds:
            config = config_from(args, seed)
            runs.setdefault(seed, {})
            for name, train_json in train_files.items():
                if name in runs[seed]:
                    print(f"seed {seed}, trained on {name}: kept from {args.work / 'result.json'}", flush=True)
                    continue
                schedule = matched_steps(config, images[name], images["rslos3d"]) if name == FILTERED else config
                model, train, evaluation, record = train_and_score(train_json, test_json, schedule, args.weights,
                                                                   f"seed {seed}, {name}")
                record["epochs_run_for"] = schedule.epochs
                runs[seed][name] = record
                print(f"seed {seed}, trained on {name}: mask AP {evaluation.segm['AP']:.3f}, box AP "
                      f"{evaluation.bbox['AP']:.3f} ({record['minutes']:.1f} min)", flush=True)
                if seed == args.seeds[0]:
                    write_png(row_path(args.work, name),
                              predictions_row(name, model, list(train.categories), test_json, config))
                # After every run: a stopped experiment keeps what it measured.
                write_results(args, runs, start, quality)
        text = write_results(args, runs, start, quality)
        picture = predictions_picture(args.work)
        if picture is not None:
            write_png(args.work / "predictions.png", picture)
    except InputError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
