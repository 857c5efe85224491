"""``python -m rslos3d.train_srn DATASET_OR_SWEEP ... --out CKPT``: train the self-recognition network.

The training set is the arm sweeps among the inputs, labelled by ``collect``'s kinematic
foreground (never ``gt/``): ``--labels OUT`` reuses a collect output folder; otherwise the arm
and background sweeps are labelled first into ``CKPT``'s folder (``<stem>_labels/``, resumable).
Background substitution uses the inputs' ``background`` sweeps and any ``--backgrounds`` folder.
A rerun continues from ``CKPT.resume`` when settings and data are the same.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from .errors import InputError
from .pipeline import CollectConfig, collect
from .srn.augment import AUGMENT_MODES
from .srn.model import MODEL_KINDS
from .srn.train import TrainConfig, TrainSummary, train_from_sweeps
from .sweep import Sweep, find_sweeps


def add_training_arguments(parser: argparse.ArgumentParser) -> None:
    """The SRN options shared by ``train_srn`` and ``collect``."""
    defaults = TrainConfig()
    group = parser.add_argument_group("SRN training")
    group.add_argument("--model", choices=MODEL_KINDS, default=defaults.model, help="SRN model (default: %(default)s)")
    group.add_argument("--epochs", type=int, default=defaults.epochs, help="training epochs (default: %(default)s)")
    group.add_argument("--samples-per-epoch", type=int, default=defaults.samples_per_epoch)
    group.add_argument("--max-minutes", type=float, default=defaults.max_minutes,
                       help="stop training after this many minutes (default: %(default)s)")
    group.add_argument("--input-width", type=int, default=defaults.input_width_px,
                       help="network input width in px, height by the images' aspect (default: %(default)s)")
    group.add_argument("--augment", choices=AUGMENT_MODES, default=defaults.augment.mode,
                       help="the paper's ablation: orig, fg, bg, fgbg or all (default: %(default)s)")
    group.add_argument("--no-photometric", action="store_true", help="no photometric jitter")
    group.add_argument("--no-flip", action="store_true", help="no horizontal flips")
    group.add_argument("--backgrounds", type=Path, nargs="+", default=[], help="folders of background images")
    group.add_argument("--coco", type=Path, help="COCO instances JSON: object crops for foreground superposition")
    group.add_argument("--coco-images", type=Path, help="folder of the COCO images (default: the JSON's folder)")
    group.add_argument("--weights", type=Path, help="Mask R-CNN state_dict to start from (no downloads)")
    group.add_argument("--seed", type=int, default=defaults.seed)
    group.add_argument("--device", default=defaults.device, help="auto, cpu or cuda (default: %(default)s)")


def training_config(args: argparse.Namespace) -> TrainConfig:
    base = TrainConfig()
    return replace(base, model=args.model, epochs=args.epochs, samples_per_epoch=args.samples_per_epoch,
                   max_minutes=args.max_minutes, input_width_px=args.input_width, seed=args.seed, device=args.device,
                   augment=replace(base.augment, mode=args.augment, photometric=not args.no_photometric,
                                   flip=not args.no_flip),
                   background_folders=tuple(str(p.resolve()) for p in args.backgrounds),
                   coco_annotations=str(args.coco.resolve()) if args.coco else None,
                   coco_images=str(args.coco_images.resolve()) if args.coco_images else None,
                   maskrcnn_weights=str(args.weights.resolve()) if args.weights else None)


def training_progress() -> tuple[Callable[..., None], Callable[[], None]]:
    """A progress callback for SRN training (bars on stderr, one line per epoch) and its closer."""
    bars: dict[str, tqdm] = {}

    def progress(stage: str, done: int, total: int, info: dict | None = None) -> None:
        if stage == "epoch":
            if "train" in bars:
                bars.pop("train").close()
            tqdm.write(f"SRN epoch {done}/{total}: loss {info['loss']:.3f}, validation IoU {info['val_iou']:.3f}",
                       file=sys.stderr)
            return
        if stage not in bars:
            bars[stage] = tqdm(total=total, unit="frame" if stage == "load" else "batch", file=sys.stderr,
                               desc="SRN frames" if stage == "load" else "SRN epoch", leave=False)
        bars[stage].update(done - bars[stage].n)
        if stage == "load" and done >= total:
            bars.pop("load").close()

    def close() -> None:
        for bar in bars.values():
            bar.close()
    return progress, close


def run_training(sweeps: tuple[Sweep, ...], labels: Path, out: Path, config: TrainConfig) -> TrainSummary:
    """Trains with progress bars on stderr."""
    progress, close = training_progress()
    try:
        return train_from_sweeps(sweeps, labels, out, config, progress)
    finally:
        close()


def describe(summary: TrainSummary) -> str:
    last = summary.history[-1] if summary.history else {}
    return (f"SRN: best validation IoU {summary.best_val_iou:.3f} at epoch {summary.best_epoch} of {summary.epochs_run}"
            f" ({summary.train_frames} train / {summary.val_frames} validation frames, {summary.seconds / 60:.1f} min"
            f"{', stopped by --max-minutes' if summary.stopped_early else ''}; last loss {last.get('loss', float('nan')):.3f})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rslos3d.train_srn", description=__doc__)
    parser.add_argument("inputs", nargs="+", type=Path, help="dataset or sweep folders (arm sweeps train, background sweeps augment)")
    parser.add_argument("--out", type=Path, required=True, help="checkpoint file to write (e.g. srn.pt)")
    parser.add_argument("--labels", type=Path, help="a collect output folder holding the arm sweeps' labels")
    add_training_arguments(parser)
    args = parser.parse_args(argv)
    try:
        sweeps = find_sweeps(args.inputs)
        if not any(s.kind == "arm" for s in sweeps):
            raise InputError(args.inputs[0], "kind", "at least one arm sweep (the SRN's training data)",
                             ", ".join(sorted({s.kind for s in sweeps})))
        labels = args.labels
        if labels is None:
            labels = args.out.parent / f"{args.out.stem}_labels"
            own = tuple(s for s in sweeps if s.kind in ("arm", "background"))
            with tqdm(total=sum(len(s.frames) for s in own), unit="frame", desc="arm labels", file=sys.stderr) as bar:
                collect(own, labels, CollectConfig(), progress=bar.update)
        summary = run_training(sweeps, labels / "labels" if (labels / "labels").is_dir() else labels, args.out,
                               training_config(args))
    except InputError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(describe(summary))
    print(f"checkpoint: {summary.checkpoint}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
