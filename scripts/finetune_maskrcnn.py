"""Fine-tune torchvision's Mask R-CNN R50-FPN on a COCO export and score box and mask AP on a test set.

    .venv/bin/python scripts/finetune_maskrcnn.py --train OUT/coco/train.json \\
        --test DATASET/scenes/coco.json --out OUT/maskrcnn [--weights FILE] [--epochs 10]

The model's classes are the training file's categories (by name); a test set written apart
(the synth in-context scenes, another export) is mapped onto them by name, and its categories
the model lacks are reported, not scored. ``--weights`` starts from a state_dict file (e.g.
COCO-pretrained weights saved beforehand): tensors of matching name and shape are loaded, the
rest (the class-specific heads of another class count) stay fresh, and what was loaded is
reported; without it the weights are random. Nothing is downloaded.

Writes ``OUT/result.json`` (settings, per-epoch losses, COCOeval numbers), ``OUT/result.md``
(the table printed at the end) and ``OUT/maskrcnn.pt`` (the fine-tuned weights with their class
names; ``--no-save-weights`` to skip).
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import torch
from tqdm import tqdm

from rslos3d.errors import InputError
from rslos3d.imageio import write_bytes_atomic, write_json_atomic, write_text_atomic
from rslos3d.maskrcnn import (
    CocoMaskDataset,
    Evaluation,
    FinetuneConfig,
    NonFiniteLoss,
    build_maskrcnn,
    evaluate_model,
    finetune,
    load_matching_weights,
    resolve_device,
)

RESULT_FORMAT = "rslos3d.finetune/1"
WEIGHTS_FORMAT = "rslos3d.maskrcnn/1"


def build_parser() -> argparse.ArgumentParser:
    d = FinetuneConfig()
    parser = argparse.ArgumentParser(prog="scripts/finetune_maskrcnn.py", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--train", type=Path, required=True,
                        help="COCO instances JSON to train on (OUT/coco/train.json)")
    parser.add_argument("--test", type=Path, help="held-out COCO JSON to score (e.g. DATASET/scenes/coco.json)")
    parser.add_argument("--test-images", type=Path,
                        help="folder the test file_name paths are relative to (default: its folder)")
    parser.add_argument("--out", type=Path, required=True, help="folder for result.json, result.md, maskrcnn.pt")
    parser.add_argument("--weights", type=Path,
                        help="state_dict to start from (matching tensors loaded; default random)")
    parser.add_argument("--epochs", type=int, default=d.epochs, help="default: %(default)s")
    parser.add_argument("--batch", type=int, default=d.batch_size, help="images per step (default: %(default)s)")
    parser.add_argument("--lr", type=float, default=d.lr, help="SGD learning rate (default: %(default)s)")
    parser.add_argument("--min-size", type=int, default=d.min_size_px,
                        help="short side after resizing, px (default: %(default)s)")
    parser.add_argument("--max-size", type=int, default=d.max_size_px,
                        help="long side at most, px (default: %(default)s)")
    parser.add_argument("--device", default=d.device,
                        help="auto (cuda when available), cpu or cuda (default: %(default)s)")
    parser.add_argument("--max-minutes", type=float, default=d.max_minutes,
                        help="stop training after this many minutes, then evaluate (default: %(default)s)")
    parser.add_argument("--max-iterations", type=int, help="stop training after this many steps in all")
    parser.add_argument("--seed", type=int, default=d.seed, help="default: %(default)s")
    parser.add_argument("--eval-before", action="store_true", help="also score the starting weights on the test set")
    parser.add_argument("--no-save-weights", action="store_true", help="do not write OUT/maskrcnn.pt")
    parser.add_argument("--fast", action="store_true",
                        help="fewer sampled anchors / proposals (64 / 64, 100 proposals): quick checks on a CPU")
    return parser


def config_from(args: argparse.Namespace) -> FinetuneConfig:
    config = FinetuneConfig(epochs=args.epochs, batch_size=args.batch, lr=args.lr, min_size_px=args.min_size,
                            max_size_px=args.max_size, device=args.device, max_minutes=args.max_minutes,
                            max_iterations=args.max_iterations, seed=args.seed)
    if args.fast:
        config = replace(config, rpn_batch_size_per_image=64, box_batch_size_per_image=64, rpn_proposals_train=100,
                         rpn_proposals_test=100, warmup_iterations=min(config.warmup_iterations, 10))
    return config.with_weights(args.weights is not None)  # frozen batch norm over given weights, GroupNorm without


def table(rows: dict[str, Evaluation]) -> str:
    """Markdown: one row per evaluated model, box and mask AP / AP50 / AP75."""
    lines = ["| model | test images | detections | box AP | box AP50 | box AP75 | mask AP | mask AP50 | mask AP75 |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, e in rows.items():
        lines.append(f"| {name} | {e.images} | {e.detections} | {e.bbox['AP']:.3f} | {e.bbox['AP50']:.3f} | "
                     f"{e.bbox['AP75']:.3f} | {e.segm['AP']:.3f} | {e.segm['AP50']:.3f} | {e.segm['AP75']:.3f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        config = config_from(args)
    except ValueError as error:
        parser.error(str(error))
    device = resolve_device(config.device)
    start = time.perf_counter()
    try:
        train = CocoMaskDataset(args.train)
        if not train.categories:
            raise InputError(args.train, "categories", "at least one category", "none")
        if len(train) == 0:
            raise InputError(args.train, "images", "at least one image", "none")
        model = build_maskrcnn(len(train.categories) + 1, config)
        weights = load_matching_weights(model, args.weights) if args.weights else None
        print(f"classes: {', '.join(train.categories)}; {len(train)} training images; device {device}")
        print(f"weights: {weights.summary() if weights else 'random (no --weights)'}")
        evaluations: dict[str, Evaluation] = {}
        if args.test and args.eval_before:
            evaluations["start (" + (args.weights.name if args.weights else "random") + ")"] = \
                evaluate_model(model, args.test, train.categories, config, args.test_images)
        steps = config.epochs * -(-len(train) // config.batch_size)
        steps = min(steps, config.max_iterations) if config.max_iterations else steps
        with tqdm(total=steps, unit="step", desc="fine-tune", file=sys.stderr) as bar:
            def epoch_line(record) -> None:
                parts = ", ".join(f"{k.removeprefix('loss_')} {v:.3f}" for k, v in record.losses.items())
                tqdm.write(f"epoch {record.epoch}/{config.epochs}: loss {record.loss:.3f} ({parts}), "
                           f"lr {record.lr:.2g}, {record.iterations} steps, {record.seconds:.1f} s")

            def step(iteration: int, total: int, loss: float) -> None:
                bar.update(1)
                bar.set_postfix(loss=f"{loss:.3f}")

            result = finetune(model, train, config, epoch_line, step)
        if result.stopped:
            print(f"training stopped early: {result.stopped}")
        if args.test:
            evaluations["fine-tuned"] = evaluate_model(model, args.test, train.categories, config, args.test_images)
    except InputError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except NonFiniteLoss as error:
        print(f"error: {error}", file=sys.stderr)
        return 1

    args.out.mkdir(parents=True, exist_ok=True)
    if not args.no_save_weights:
        buffer = io.BytesIO()
        torch.save({"format": WEIGHTS_FORMAT, "classes": ["background", *train.categories],
                    "state_dict": {k: v.cpu() for k, v in model.state_dict().items()}}, buffer)
        write_bytes_atomic(args.out / "maskrcnn.pt", buffer.getvalue())
    report = {
        "format": RESULT_FORMAT, "train": str(args.train.resolve()),
        "test": str(args.test.resolve()) if args.test else None,
        "classes": list(train.categories), "train_images": len(train), "device": str(device),
        "config": asdict(config),
        "weights": None if weights is None else {"path": str(weights.path), "loaded": len(weights.loaded),
                                                 "shape_mismatch": list(weights.shape_mismatch),
                                                 "missing": len(weights.missing), "unused": len(weights.unused)},
        "iterations": result.iterations, "train_minutes": result.seconds / 60, "stopped": result.stopped,
        "history": [asdict(r) for r in result.history],
        "evaluation": {name: {"bbox": dict(e.bbox), "segm": dict(e.segm), "images": e.images,
                              "detections": e.detections, "categories": list(e.categories),
                              "unknown_categories": list(e.unknown_categories)} for name, e in evaluations.items()},
        "minutes": (time.perf_counter() - start) / 60,
    }
    write_json_atomic(args.out / "result.json", json.loads(json.dumps(report, default=str)))
    lines = ["# Mask R-CNN fine-tuning", "",
             f"Trained on `{args.train}` ({len(train)} images, classes {', '.join(train.categories)}) for "
             f"{result.iterations} steps ({result.seconds / 60:.1f} min on {device})"
             + (f", stopped early: {result.stopped}" if result.stopped else "") + ".",
             f"Start: {weights.summary() if weights else 'random weights'}.", ""]
    if evaluations:
        lines += [f"COCOeval on `{args.test}` (AP at IoU 0.50:0.95, maxDets 100):", "", table(evaluations)]
        unknown = sorted({c for e in evaluations.values() for c in e.unknown_categories})
        if unknown:
            lines += ["", f"Test categories the model has no class for (not scored): {', '.join(unknown)}."]
    else:
        lines.append("No test set (--test): nothing scored.")
    text = "\n".join(lines) + "\n"
    write_text_atomic(args.out / "result.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
