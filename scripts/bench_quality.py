"""The predicted IoU (``rslos3d.quality``) fitted on development sets and checked on others (issue 35).

Three steps, each rerunnable::

    .venv/bin/python scripts/bench_quality.py --work WORK label    # build and label every set (kept under WORK/out)
    .venv/bin/python scripts/bench_quality.py --work WORK fit      # fit on the fit sets -> rslos3d/data/quality_model.json
    .venv/bin/python scripts/bench_quality.py --work WORK check    # its error on the check sets (never fitted on)

Sets: the real-frame composites of ``bench_real`` (the Med7's real ZED 2i frames and the Panda's far stereo and
D435 recordings with YCB and procedural objects composited in) and synthetic renders (``synth``: the demo robot and
the Panda, structured-light, stereo and D435 sensors, lighting, few views, objects held off the fingers). The fit
sets are ``dev`` + ``far_dev`` + ``synth_dev``; the check sets (other seeds, other objects, other sensors where the
synthetic ones are concerned) ``check`` + ``far_check`` + ``far_holdout`` + ``synth_check`` and the embedded demo.
Every set is labelled by ``collect`` with its defaults (the SRN trained on the set's arm sweeps; the composites of one
recording share their arm sweep, so its SRN is trained once and given to the others).

``check`` prints, per sweep and per frame, the mean absolute error of the predicted IoU against DESIGN.md's score
(skipped frames 0), Spearman's rank correlation with a bootstrap 90 % interval (sweeps resampled), the coverage of
the stated intervals, and the sweeps that break issue 35's rule (true >= 0.90 predicted < 0.75, or true <= 0.50
predicted > 0.75); written to ``WORK/bench_quality.md`` / ``.json``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))

import bench_real  # noqa: E402

from rslos3d.imageio import write_json_atomic, write_text_atomic  # noqa: E402
from rslos3d.pipeline import CollectConfig, collect  # noqa: E402
from rslos3d.sweep import find_sweeps  # noqa: E402

PANDA = bench_real.ASSETS / "robots" / "panda" / "panda.urdf"
SYNTH_SETS: dict[str, list[tuple[str, list[str]]]] = {
    "synth_dev": [
        ("synth_s0", ["--objects", "mug", "banana", "fork", "small_cube", "--frames", "16", "--seed", "0"]),
        ("synth_s1", ["--objects", "apple", "spoon", "dark_spoon", "eraser", "--frames", "12", "--seed", "1",
                      "--sensor", "stereo", "--lighting", "dim"]),
        ("synth_s2", ["--objects", "brick", "screwdriver", "tiny_cube", "black_knife", "--frames", "8", "--seed", "2",
                      "--sensor", "realsense-d435", "--held-clearance", "0.04"]),
    ],
    "synth_check": [
        ("synth_s10", ["--objects", "bowl", "hammer", "plate", "dice", "--frames", "16", "--seed", "10",
                       "--lighting", "side"]),
        ("synth_s11", ["--objects", "can", "marker", "steel_knife", "small_ball", "--frames", "8", "--seed", "11",
                       "--sensor", "realsense-d435-filled"]),
        ("synth_s12", ["--objects", "nut", "bottle_cap", "black_pen", "dark_fork", "--frames", "12", "--seed", "12",
                       "--sensor", "zed2i", "--held-clearance", "0.03", "--lighting", "bright"]),
    ],
}
"""Synthetic sets: (label, ``synth`` arguments). The demo robot; the check sets' objects, seeds, sensors and
lighting are none of the fit sets'."""
FIT_GROUPS = ("dev", "far_dev", "synth_dev")
CHECK_GROUPS = ("check", "far_check", "far_holdout", "synth_check")


def set_labels(group: str) -> list[str]:
    """The labels (``WORK/out/<label>``) of a group's sets."""
    if group in SYNTH_SETS:
        return [label for label, _ in SYNTH_SETS[group]]
    return [f"{name}_s{seed}" + (f"_{kind[0]}" if kind else "") for name, seed, _, *kind in bench_real.ALL_SETS[group]]


def label_sets(work: Path, groups: list[str], again: bool) -> None:
    """Builds and labels every set of ``groups`` under ``work`` (an output with its report.json is kept unless
    ``again``)."""
    srns: dict[str, Path] = {p.stem: p for p in (work / "srn").glob("*.pt")}
    for group in groups:
        if group in SYNTH_SETS:
            for label, arguments in SYNTH_SETS[group]:
                out = work / "out" / label
                if (out / "report.json").exists() and not again:
                    continue
                dataset = work / "sets" / label
                if not (dataset / "dataset.json").exists() and not (dataset / "sweeps").is_dir():
                    subprocess.run([sys.executable, "-m", "rslos3d.synth", "--out", str(dataset), *arguments],
                                   check=True)
                if out.exists():
                    shutil.rmtree(out)
                start = time.perf_counter()
                collect(find_sweeps([dataset]), out, CollectConfig(coco=None, view_page=False))
                print(f"== {label}: {time.perf_counter() - start:.0f} s", flush=True)
            continue
        for name, seed, objects, *kind in bench_real.ALL_SETS[group]:
            label = f"{name}_s{seed}" + (f"_{kind[0]}" if kind else "")
            if (work / "out" / label / "report.json").exists() and not again:
                continue
            result = bench_real.run_set(work, name, seed, objects, "srn", srns, kind[0] if kind else None)
            trained = work / "out" / label / "srn" / "srn.pt"
            if name not in {p.stem for p in (work / "srn").glob("*.pt")} and trained.exists():
                (work / "srn").mkdir(parents=True, exist_ok=True)
                shutil.copy(trained, work / "srn" / f"{name}.pt")
                srns[name] = work / "srn" / f"{name}.pt"
            print(f"== {label}: object mIoU {result['object_miou']:.3f}, {result['collect_s']:.0f} s", flush=True)


def dataset_of(work: Path, label: str) -> Path:
    return work / "sets" / label


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("step", choices=("label", "fit", "check"))
    parser.add_argument("--groups", nargs="+", default=None,
                        help="label: only these groups (default: the fit and the check groups)")
    parser.add_argument("--again", action="store_true", help="label: relabel sets already labelled")
    args = parser.parse_args()
    if args.step == "label":
        label_sets(args.work, args.groups or [*FIT_GROUPS, *CHECK_GROUPS], args.again)
        return 0
    raise SystemExit(f"{args.step}: not written yet")


if __name__ == "__main__":
    sys.exit(main())
