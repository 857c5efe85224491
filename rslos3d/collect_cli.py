"""The body of ``python -m rslos3d.collect [DATASET_OR_SWEEP ...] --out OUT``: label every frame of the given sweeps.

With no input it runs on the embedded demo (rendered into demo/dataset on first use). ``rslos3d.collect`` (the
entry point) takes OUT's lock and imports this module only then: its imports are torch's, Open3D's and OpenCV's.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from .cli import EXIT_FAILED, EXIT_OK, add_training_arguments, run_cli, training_config, training_progress
from .coco import MASK_FORMATS, CocoConfig
from .engines import ENGINES, EngineConfig, EngineFailed, EngineUnavailable
from .foreground import SEGMENTERS
from .pipeline import ARM_MASKS, CALIBRATE, METHODS, PASSES, CollectConfig, collect
from .refine import REFINE_MODES
from .resources import DEMO_DATASET
from .sweep import find_sweeps

DESCRIPTION = """Label every frame of the given sweeps (dataset or sweep folders) into OUT. With no input it runs on
the embedded demo (rendered into demo/dataset on first use)."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m rslos3d.collect", description=DESCRIPTION)
    parser.add_argument("inputs", nargs="*", type=Path, help="dataset folders or sweep folders (default: the demo)")
    parser.add_argument("--out", type=Path, required=True, help="output folder (labels/, report.json, report.md)")
    parser.add_argument("--method", choices=METHODS, default=CollectConfig().method,
                        help="object sweeps: rslos (foreground minus arm, default) or the browatzki baseline")
    parser.add_argument("--srn", type=Path, help="a trained SRN checkpoint (train_srn --out) instead of training one")
    parser.add_argument("--arm-mask", choices=ARM_MASKS, default=CollectConfig().arm_mask,
                        help="subtract the arm found by the SRN (default) or rendered from the URDF's meshes (model)")
    parser.add_argument("--segmenter", choices=SEGMENTERS, default=CollectConfig().foreground.segmenter,
                        help="3D region growing (default) or the paper's Felzenszwalb on depth")
    parser.add_argument("--refine", choices=REFINE_MODES, default=CollectConfig().refine.mode,
                        help="refinement of the foreground (default: %(default)s)")
    parser.add_argument("--passes", type=int, choices=PASSES, default=CollectConfig().passes,
                        help="object sweeps: 1 labels each frame on its own (the paper's subtraction); 2 (default) "
                             "labels every frame again from the sweep's fused object model and the robot's meshes")
    parser.add_argument("--calibrate", choices=CALIBRATE, default=CollectConfig().calibrate,
                        help="auto: run the calibration check on each camera's arm and object sweeps first and label "
                             "with the corrected camera where it fails (written to OUT/calib/, the original never "
                             "touched); off (default): the cameras as recorded")
    parser.add_argument("--time-offset", type=_time_offset, default=0.0, metavar="auto|SECONDS",
                        help="camera-joint clock offset: an image stamped t shows the joints at t + offset (joints "
                             "interpolated there); auto estimates it by aligning the robot's rendered silhouette with "
                             "the depth over the sweeps, reports and applies it (default: 0)")
    parser.add_argument("--no-model-prior", action="store_true",
                        help="do not check the depth foreground against the robot's rendered meshes (the paper's "
                             "robot mask; without visual meshes in the URDF it is never checked)")
    parser.add_argument("--no-hand-model", action="store_true",
                        help="do not learn the robot's unmodelled hand (a tool on the flange) from the arm sweeps "
                             "(the URDF's meshes as they are)")
    parser.add_argument("--coco-masks", choices=MASK_FORMATS, default=CocoConfig().mask_format,
                        help="COCO export masks as polygons (default) or RLE (python -m rslos3d.export_coco "
                             "for more options)")
    parser.add_argument("--force", action="store_true", help="relabel every frame instead of resuming")
    parser.add_argument("--workers", type=int, default=1,
                        help="label frames in N worker processes (local) or N Ray actors (default: 1, this process)")
    parser.add_argument("--engine", choices=ENGINES, default=EngineConfig().engine,
                        help="where the per-frame stages run: local processes (default) or Ray (needs the ray extra)")
    parser.add_argument("--address",
                        help="with --engine ray: the Ray cluster to join (default: a local one for this run)")
    parser.add_argument("--threads-per-worker", type=int,
                        help="threads each worker's libraries may use (default: the cores divided by the workers)")
    add_training_arguments(parser)
    return parser


def ensure_demo_dataset() -> Path:
    """The embedded demo dataset, rendered on first use."""
    if not (DEMO_DATASET / "synth.json").is_file():
        from .synth.dataset import SynthConfig, make_dataset

        config = SynthConfig()
        total = config.frames_per_sweep * (config.arm_sweeps + len(config.objects) + 1)
        with tqdm(total=total, unit="frame", desc="rendering the demo", file=sys.stderr) as bar:
            make_dataset(DEMO_DATASET, config, progress=bar.update)
    return DEMO_DATASET


def config_from_args(args: argparse.Namespace) -> CollectConfig:
    """The CollectConfig the command line asks for (``ConfigError`` for a setting out of range)."""
    config = CollectConfig()
    return replace(config, method=args.method, arm_mask=args.arm_mask, srn=training_config(args), passes=args.passes,
                   foreground=replace(config.foreground, segmenter=args.segmenter),
                   refine=replace(config.refine, mode=args.refine),
                   model_check=replace(config.model_check, enabled=not args.no_model_prior), calibrate=args.calibrate,
                   hand=replace(config.hand, enabled=not args.no_hand_model),
                   time_offset=args.time_offset,
                   coco=replace(config.coco, mask_format=args.coco_masks),
                   engine=EngineConfig(args.engine, args.workers, args.threads_per_worker, args.address))


def _time_offset(text: str) -> float | str:
    if text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto' or a number of seconds, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number of seconds, got {text!r}")
    return value


def main(argv: list[str] | None = None) -> int:
    """``collect``'s command line, in this process (``rslos3d.collect.main`` takes OUT's lock first)."""
    args = build_parser().parse_args(argv)
    return run_cli(lambda: _collect_or_fail(args), EngineUnavailable)


def _collect_or_fail(args: argparse.Namespace) -> int:
    try:
        return _collect(args)
    except EngineFailed as error:  # every worker lost for good: what was written is whole and journaled
        print(f"error: {error}; the frames labelled so far are kept and the same command resumes", file=sys.stderr)
        return EXIT_FAILED


def _collect(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    inputs = args.inputs or [ensure_demo_dataset()]
    sweeps = find_sweeps(inputs)
    total = sum(len(s.frames) * (2 if config.relabels(s) else 1) for s in sweeps)  # pass 2 counts again
    train_progress, close = training_progress()
    try:
        with tqdm(total=total, unit="frame", desc="collect", file=sys.stderr) as bar:
            summary = collect(sweeps, args.out, config, progress=bar.update, force=args.force, srn_checkpoint=args.srn,
                              train_progress=train_progress)
    finally:
        close()
    print(f"{summary.labelled} frames labelled, {summary.skipped} skipped ({summary.resumed} resumed) -> {args.out}")
    if summary.time_offset:
        t = summary.time_offset
        print(f"time offset ({t['mode']}): {t['offset_s'] * 1000:+.1f} ms applied"
              + (f"; {t['why']}" if t.get("why") else ""))
    for source, entry in (summary.calibration or {}).items():
        print(f"camera {source}: calibration check {entry['verdict']}; {entry['why']}")
    if summary.srn and not summary.srn.given:
        print(f"SRN: validation IoU {summary.srn.val_iou:.3f} after {summary.srn.epochs_run} epochs "
              f"({summary.srn.minutes:.1f} min) -> {args.out / summary.srn.checkpoint}")
    if summary.metrics and summary.metrics.get("object_miou") is not None:  # also absent: {"error": ...}
        m = summary.metrics
        passes = f"; pass 1: {m['pass1']['contract']['object_miou']:.3f}" if "pass1" in m else ""
        boundary, outline_f = m.get("object_boundary_iou"), m.get("object_boundary_f")
        print(f"object mIoU {m['object_miou']:.3f} (against gt/; every frame scored, DESIGN.md's rule: "
              f"{m['contract']['object_miou']:.3f}{passes})"
              + (f"; boundary IoU {boundary:.3f}, boundary F {outline_f:.3f}" if boundary is not None else ""))
    if summary.clouds:
        made = [name for name, entry in summary.clouds["objects"].items() if entry["cloud"]]
        print(f"clouds: {len(made)} of {len(summary.clouds['objects'])} objects fused -> {args.out / 'clouds'}")
        if made and (args.out / "amodal").is_dir():
            print(f"6D pose dataset (BOP): python -m rslos3d.export_bop {args.out}")
    if summary.coco and "error" not in summary.coco:
        print(f"coco: {summary.coco['annotations']} instances -> {args.out / 'coco'}")
    if summary.view_page == "view.html":
        print(f"3D view: {args.out / 'view.html'}")
    print(f"report: {args.out / 'report.md'}")
    return EXIT_OK

