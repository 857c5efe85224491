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
from pathlib import Path

from tqdm import tqdm

from .cli import EXIT_OK, add_training_arguments, run_cli, run_training, training_config
from .errors import InputError
from .pipeline import CollectConfig, collect
from .sweep import find_sweeps


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rslos3d.train_srn", description=__doc__)
    parser.add_argument("inputs", nargs="+", type=Path,
                        help="dataset or sweep folders (arm sweeps train, background sweeps augment)")
    parser.add_argument("--out", type=Path, required=True, help="checkpoint file to write (e.g. srn.pt)")
    parser.add_argument("--labels", type=Path, help="a collect output folder holding the arm sweeps' labels")
    add_training_arguments(parser)
    args = parser.parse_args(argv)
    return run_cli(lambda: _train(args))


def _train(args: argparse.Namespace) -> int:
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
    print(summary.describe())
    print(f"checkpoint: {summary.checkpoint}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
