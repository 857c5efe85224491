"""The labels proved downstream: one detector trained on rslos3d's labels and, identically, on the ground truth.

    .venv/bin/python scripts/downstream.py DATASET --labels OUT --work WORK [--seeds 0 1] [--backbone resnet18]
        [--epochs 6] [--min-size 240] [--weights FILE] [--device auto]

DATASET is a synthetic dataset with in-context scenes (``synth --scenes N``: ``DATASET/scenes/coco.json``, objects
resting on the table among clutter the detector never saw, same room, lighting and sensor as the sweeps); OUT is
``collect``'s output over its sweeps. The same frames are exported twice as COCO (``export_coco``: collect's
``labels/`` into ``OUT/coco_downstream/``, the sweeps' ``gt/`` into ``OUT/coco_downstream_gt/``, every labelled
frame in train), then per seed the same Mask R-CNN (``--backbone``, random weights or ``--weights``) is trained on
each with the same schedule and scored on the scenes: box and mask AP, AP50, AP75 (pycocotools). Written to WORK:
``result.md`` / ``result.json`` (the table, the ratio ours / ground truth per seed and its spread, per-epoch losses,
settings, minutes) and ``predictions.png`` (detections of both seed-0 models on four test scenes).

The CPU default is the ResNet-18 FPN at 240 px; ``--backbone resnet50 --min-size 480`` is the paper's R50-FPN (with
``--weights`` a COCO state_dict, on a GPU when one is present).

Targets (issue 15): <= 30 min on 2 cores for the 12 YCB objects with >= 20 frames per sweep; mask AP trained on
rslos3d's labels >= 0.90 x trained on ground truth; the ratio over two seeds.
"""

from __future__ import annotations

import argparse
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
from rslos3d.imageio import read_rgb, write_json_atomic, write_png, write_text_atomic
from rslos3d.maskrcnn import (
    BACKBONES,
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

SOURCES = {"rslos3d": ("labels", "coco_downstream"), "ground truth": ("gt", "coco_downstream_gt")}
"""Label source -> (export_coco source, folder under OUT)."""
PICTURE_SCENES = 4
PICTURE_MIN_SCORE = 0.5


def build_parser() -> argparse.ArgumentParser:
    d = FinetuneConfig()
    parser = argparse.ArgumentParser(prog="scripts/downstream.py", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", type=Path, help="synthetic dataset with scenes/coco.json (synth --scenes N)")
    parser.add_argument("--labels", type=Path, required=True, help="collect's output folder over the dataset")
    parser.add_argument("--work", type=Path, required=True, help="folder for result.md, result.json, predictions.png")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="default: %(default)s")
    parser.add_argument("--backbone", choices=BACKBONES, default="resnet18", help="default: %(default)s")
    parser.add_argument("--weights", type=Path, help="state_dict to start from (matching tensors; default random)")
    parser.add_argument("--epochs", type=int, default=6, help="default: %(default)s")
    parser.add_argument("--batch", type=int, default=d.batch_size, help="default: %(default)s")
    parser.add_argument("--lr", type=float, default=0.01, help="SGD learning rate (default: %(default)s)")
    parser.add_argument("--min-size", type=int, default=240, help="short side after resizing, px (default: %(default)s)")
    parser.add_argument("--max-size", type=int, default=320, help="long side at most, px (default: %(default)s)")
    parser.add_argument("--max-minutes", type=float, default=d.max_minutes,
                        help="per training run, then it is scored (default: %(default)s)")
    parser.add_argument("--device", default=d.device, help="auto, cpu or cuda (default: %(default)s)")
    return parser


def config_from(args: argparse.Namespace, seed: int) -> FinetuneConfig:
    """The schedule both label sources train with; on a CPU fewer sampled anchors and proposals (half the time)."""
    config = FinetuneConfig(backbone=args.backbone, epochs=args.epochs, batch_size=args.batch, lr=args.lr,
                            min_size_px=args.min_size, max_size_px=args.max_size, device=args.device,
                            max_minutes=args.max_minutes, seed=seed, warmup_iterations=50)
    if resolve_device(args.device).type == "cpu":
        config = replace(config, rpn_batch_size_per_image=128, box_batch_size_per_image=128,
                         rpn_proposals_train=600, rpn_proposals_test=300)
    return config


def export_sources(labels: Path, dataset: Path) -> dict[str, Path]:
    """COCO train files of the same frames from collect's labels and from gt/: source name -> train.json."""
    files = {}
    for name, (source, folder) in SOURCES.items():
        summary = export_coco(labels, CocoConfig(source=source, folder=folder, val_fraction=0.0, images="link"),
                              [dataset])
        files[name] = summary.folder / "train.json"
    return files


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


def predictions_picture(models: dict[str, tuple[torch.nn.Module, list[str]]], test_json: Path,
                        config: FinetuneConfig) -> np.ndarray:
    """One row per model: detections (score >= PICTURE_MIN_SCORE) over the first PICTURE_SCENES test scenes."""
    rows = []
    for name, (model, classes) in models.items():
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
        rows.append(row)
    return np.vstack(rows)


def _ratio(by_source: dict, kind: str) -> float:
    """AP of the detector trained on rslos3d's labels over the one trained on gt/ (NaN when the latter is 0)."""
    gt = by_source["ground truth"][kind]["AP"]
    return by_source["rslos3d"][kind]["AP"] / gt if gt > 0 else float("nan")


def markdown(runs: dict, settings: dict) -> str:
    lines = ["# Downstream: the same detector trained on rslos3d's labels and on the ground truth", "",
             f"Backbone {settings['backbone']} FPN, {settings['epochs']} epochs, {settings['min_size']} px, "
             f"weights {settings['weights'] or 'random'}; test: {settings['test_images']} in-context scenes "
             f"({settings['test']}).", "",
             "| seed | labels | train images | box AP | box AP50 | box AP75 | mask AP | mask AP50 | mask AP75 | minutes |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    ratios = []
    for seed, by_source in runs.items():
        for name, r in by_source.items():
            b, m = r["bbox"], r["segm"]
            lines.append(f"| {seed} | {name} | {r['train_images']} | {b['AP']:.3f} | {b['AP50']:.3f} | {b['AP75']:.3f} | "
                         f"{m['AP']:.3f} | {m['AP50']:.3f} | {m['AP75']:.3f} | {r['minutes']:.1f} |")
    complete = {seed: by_source for seed, by_source in runs.items() if set(by_source) == set(SOURCES)}
    lines += ["", "| seed | mask AP ratio rslos3d / ground truth | box AP ratio |", "|---|---|---|"]
    for seed, by_source in complete.items():
        ratio = [_ratio(by_source, kind) for kind in ("segm", "bbox")]
        ratios.append(ratio[0])
        lines.append(f"| {seed} | {ratio[0]:.3f} | {ratio[1]:.3f} |")
    finite = [r for r in ratios if np.isfinite(r)]
    if finite:
        lines += ["", f"Mask AP ratio: mean {np.mean(finite):.3f}, spread (max - min over seeds) "
                  f"{max(finite) - min(finite):.3f}; wall time {settings['minutes']:.1f} min."]
    return "\n".join(lines) + "\n"


def write_results(args: argparse.Namespace, runs: dict, start: float) -> str:
    """``result.md`` / ``result.json`` of the runs so far; returns the markdown."""
    first = next(r for by_source in runs.values() for r in by_source.values())
    settings = {"dataset": str(args.dataset), "labels": str(args.labels), "test": str(args.dataset / "scenes" / "coco.json"),
                "test_images": first["test_images"], "backbone": args.backbone, "epochs": args.epochs,
                "min_size": args.min_size, "max_size": args.max_size, "lr": args.lr, "batch": args.batch,
                "weights": str(args.weights) if args.weights else None, "seeds": args.seeds,
                "device": str(resolve_device(args.device)), "minutes": (time.perf_counter() - start) / 60}
    args.work.mkdir(parents=True, exist_ok=True)
    text = markdown(runs, settings)
    write_text_atomic(args.work / "result.md", text)
    write_json_atomic(args.work / "result.json", {"format": "rslos3d.downstream/1", "settings": settings,
                                                  "runs": {str(k): v for k, v in runs.items()}})
    return text


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    test_json = args.dataset / "scenes" / "coco.json"
    start = time.perf_counter()
    try:
        if not test_json.is_file():
            raise InputError(test_json, None, "the in-context scenes' COCO file (synth --scenes N)", "no such file")
        train_files = export_sources(args.labels, args.dataset)
        runs: dict[int, dict] = {}
        pictured = {}
        for seed in args.seeds:
            config = config_from(args, seed)
            runs[seed] = {}
            for name, train_json in train_files.items():
                model, train, evaluation, record = train_and_score(train_json, test_json, config, args.weights,
                                                                   f"seed {seed}, {name}")
                runs[seed][name] = record
                print(f"seed {seed}, trained on {name}: mask AP {evaluation.segm['AP']:.3f}, box AP "
                      f"{evaluation.bbox['AP']:.3f} ({record['minutes']:.1f} min)", flush=True)
                if seed == args.seeds[0]:
                    pictured[name] = (model, list(train.categories))
                text = write_results(args, runs, start)  # after every run: a stopped experiment keeps what it measured
        write_png(args.work / "predictions.png", predictions_picture(pictured, test_json, config_from(args, args.seeds[0])))
    except InputError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
