"""Where an SRN training epoch's time goes: augmentation, forward + backward, validation (per input width).

    .venv/bin/python scripts/bench_srn.py DATASET --labels OUT [--widths 320 256]

DATASET holds arm (and background) sweeps, OUT is ``collect``'s output over it (the arm labels the SRN trains on).
For each input width one epoch's work is timed in stages, as ``srn.train.train_srn`` does it: ``samples_per_epoch``
augmented samples drawn (``srn.augment.augment``), ``samples_per_epoch / batch_size`` AdamW steps of the FCN,
validation; plus the once-per-run costs (loading frames, making superposition crops). Prints a table and the
training minutes the default schedule (``TrainConfig.epochs``) and the paper-evaluation's 40 epochs take at that rate.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from rslos3d.errors import InputError
from rslos3d.foreground import ForegroundConfig
from rslos3d.srn.data import load_arm_frames, load_backgrounds, split_by_frame
from rslos3d.srn.model import build_model
from rslos3d.srn.train import (
    TrainConfig,
    _loss,
    augmented_batch,
    evaluate_iou,
    input_size,
    set_threads,
    superposition_crops,
)
from rslos3d.sweep import read_dataset


def epoch_stages(dataset: Path, labels: Path, width: int) -> dict[str, float]:
    """Seconds of each stage of one epoch (and of the once-per-run set-up) at input ``width``."""
    config = TrainConfig(input_width_px=width)
    sweeps = read_dataset(dataset).sweeps
    arm = [s for s in sweeps if s.kind == "arm"]
    if not arm:
        raise InputError(dataset, "sweeps", "arm sweeps (the SRN's training data)", "none")
    size = input_size(config.input_width_px, arm[0].camera.size)
    times: dict[str, float] = {}
    start = time.perf_counter()
    data = load_arm_frames(sweeps, labels / "labels", size, ForegroundConfig().grasp_offset_m)
    times["load frames"] = time.perf_counter() - start
    train_index, val_index = split_by_frame(len(data), config.val_fraction, config.seed)
    backgrounds = load_backgrounds(sweeps, [], size, seed=config.seed)
    start = time.perf_counter()
    crops = superposition_crops(config)
    times["make crops"] = time.perf_counter() - start
    train, val = data.subset(train_index), data.subset(val_index)
    rng = np.random.default_rng(0)
    steps = config.samples_per_epoch // config.batch_size
    start = time.perf_counter()
    batches = [augmented_batch(train, rng, backgrounds, crops, config) for _ in range(steps)]
    times["augment / epoch"] = time.perf_counter() - start
    torch.manual_seed(0)
    model = build_model("fcn", size, config.fcn_width, None)
    optimiser = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    device = torch.device("cpu")
    start = time.perf_counter()
    for batch in batches:
        loss = _loss(model, batch, config, device)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
    times["forward + backward / epoch"] = time.perf_counter() - start
    start = time.perf_counter()
    evaluate_iou(model, val, "fcn", device)
    times["validation / epoch"] = time.perf_counter() - start
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="scripts/bench_srn.py", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--labels", type=Path, required=True, help="collect's output folder over DATASET")
    parser.add_argument("--widths", type=int, nargs="+", default=[TrainConfig().input_width_px])
    args = parser.parse_args(argv)
    set_threads(None)
    default_epochs = TrainConfig().epochs
    try:
        rows = {width: epoch_stages(args.dataset, args.labels, width) for width in args.widths}
    except InputError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    stages = list(next(iter(rows.values())))
    print("| input width | " + " | ".join(f"{s} s" for s in stages)
          + f" | min for {default_epochs} epochs | min for 40 |")
    print("|---" * (len(stages) + 3) + "|")
    for width, t in rows.items():
        epoch = t["augment / epoch"] + t["forward + backward / epoch"] + t["validation / epoch"]
        once = t["load frames"] + t["make crops"]
        print(f"| {width} | " + " | ".join(f"{t[s]:.2f}" for s in stages) +
              f" | {(once + default_epochs * epoch) / 60:.2f} | {(once + 40 * epoch) / 60:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
