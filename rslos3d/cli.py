"""What the command-line modules share: one way to report bad input and exit, and the SRN training options.

Every ``python -m rslos3d.<command>`` parses its arguments, then hands its work to ``run_cli``:
bad input (``InputError``, a config field out of range) prints one ``error: ...`` line on
stderr and exits ``EXIT_BAD_INPUT``; an output it cannot write (full disk, read-only) ``EXIT_CANNOT_WRITE``;
Ctrl-C prints how to resume and exits ``EXIT_INTERRUPTED``, SIGTERM ``EXIT_TERMINATED`` (``exits``).
Tracebacks are left for bugs.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from .errors import InputError, OutputError, cannot_write
from .exits import (  # noqa: F401
    EXIT_BAD_INPUT,
    EXIT_CANNOT_WRITE,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_LOCKED,
    EXIT_OK,
    EXIT_TERMINATED,
    Terminated,
    sigterm_as_interrupt,
    stopped,
)
from .lock import OutputLocked
from .srn.augment import AUGMENT_MODES
from .srn.model import MODEL_KINDS
from .srn.train import TrainConfig, TrainSummary, train_from_sweeps
from .sweep import Sweep


def run_cli(body: Callable[[], int | None], *expected: type[Exception]) -> int:
    """Runs a command's ``body`` and returns its exit code.

    ``InputError`` (``ConfigError`` among them) and the ``expected`` exception types are the user's to fix:
    one ``error:`` line on stderr, exit code ``EXIT_BAD_INPUT``. An output that cannot be written (a full disk, a
    read-only folder: ``OutputError``, or such an ``OSError`` from a library's own writes) says which and how much
    room is left, ``EXIT_CANNOT_WRITE``. A Ctrl-C exits ``EXIT_INTERRUPTED``, SIGTERM ``EXIT_TERMINATED`` (every
    command writes atomically and resumes, so nothing is lost).
    """
    try:
        with sigterm_as_interrupt():
            code = body()
    except (InputError, *expected) as error:
        print(f"error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OutputError as error:
        print(f"error: {error}", file=sys.stderr)
        return EXIT_CANNOT_WRITE
    except OutputLocked as error:
        print(f"error: {error}", file=sys.stderr)
        return EXIT_LOCKED
    except OSError as error:
        if not cannot_write(error):
            raise
        print(f"error: {OutputError(error.filename or '(a file)', error)}", file=sys.stderr)
        return EXIT_CANNOT_WRITE
    except KeyboardInterrupt as interrupt:
        return stopped(interrupt, ": outputs written so far are whole; the same command resumes")
    return EXIT_OK if code is None else code


# ---------------------------------------------------------------------------------------------- SRN training


def add_sweeps_argument(parser: argparse.ArgumentParser, also: str = "") -> None:
    """``--sweeps``: the dataset or sweep folders an exporter finds a collect output's sweeps in by name
    (``sweep.sweeps_by_name``); ``also``: more cases it serves, for the help."""
    parser.add_argument("--sweeps", type=Path, nargs="+", default=None, metavar="DATASET_OR_SWEEP",
                        help="dataset or sweep folders to find sweeps in by name (report.json without 'root', "
                             f"moved sweeps{also})")


def add_training_arguments(parser: argparse.ArgumentParser) -> None:
    """The SRN options shared by ``train_srn`` and ``collect``; ``training_config`` reads them back."""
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
    """The ``TrainConfig`` of the options ``add_training_arguments`` added."""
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
    """``train_from_sweeps`` with progress bars on stderr."""
    progress, close = training_progress()
    try:
        return train_from_sweeps(sweeps, labels, out, config, progress)
    finally:
        close()
