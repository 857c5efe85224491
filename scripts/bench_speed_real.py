"""Speed of ``collect`` on real frames (issue 25): the whole run and its stages on composite sets of recorded frames,
side by side with the paper's foreground + refinement and (``--baseline``) another checkout, with the labels' IoU.

Sets (``scripts/bench_real.py``'s dev sets, made into ``WORK/sets/`` if missing): ``med7_s0`` (the real LBR Med7 /
ZED 2i frames, 960x540, 10 objects x 5 frames) and ``panda_far_s0`` (a 1280x720 stereo recording of the Panda's
whole arm 1.9 m away, 10 objects x 10 frames). Per set, each in a fresh process:

- ``collect SET --out OUT --arm-mask model --workers N`` of this checkout (and of ``--baseline``'s, by
  ``PYTHONPATH``, in the same run): wall seconds from start to exit (imports, pass 1, pass 2, fusion, COCO, view page
  and the scores against gt included), frames/s over every frame of the set, the per-stage milliseconds per frame
  of ``report.json`` (each summed over the workers and pass 2's thread: they overlap), peak resident memory, and
  the object mIoU by DESIGN.md's rule; the labels of the two checkouts compared pixel by pixel (mean IoU of the
  object label between them over the object frames);
- the paper's per-frame foreground + refinement (Felzenszwalb on depth, full-frame GrabCut) against ours on the
  same frames in one process (``scripts/bench_foreground.py``'s ``measure``; ``--paper-frames`` per sweep).

    .venv/bin/python scripts/bench_speed_real.py --work WORK [--workers 2] [--baseline CHECKOUT] [--sets ...]

Printed and written to ``WORK/bench_speed_real.md`` / ``.json``. Targets (issue 25): >= 4 frames/s at 1280x720 and
>= 8 at 960x540 with 2 workers, whole collect; >= 20x the paper's pipeline; labels within 0.005 IoU.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))
# rslos3d and the other benchmarks are imported where used: a timed collect (``--run-collect``) imports only what
# collect does, from the checkout its PYTHONPATH names.

SETS = {"med7_s0": ("med7", 0), "panda_far_s0": ("panda_far", 0)}
"""Set name -> (recording, composite seed): bench_real's dev sets at 960x540 and 1280x720."""


def dataset(work: Path, name: str) -> Path:
    """The composite set ``name`` under ``work/sets`` (made once, as bench_real makes it)."""
    from bench_real import DEV_OBJECTS, recording

    from rslos3d.synth.composite_dataset import make_composite

    rec, seed = SETS[name]
    root = work / "sets" / name
    if not (root / "composite.json").exists():
        make_composite(recording(rec, work), DEV_OBJECTS, root, seed)
    return root


PHASES = "phases.json"
"""Written beside the run's output by ``--run-collect``: seconds from the process's start to the start and end of
the labelling (``_label_all``: arm sweeps, the hand, the SRN, pass 1 and 2 of every object sweep) and to the end."""


def run_collect_timed(phases_path: Path, argv: list[str]) -> int:
    """``collect argv`` in this process, the seconds of its phases written to ``phases_path`` (the labelling's start
    and end, by wrapping ``pipeline.run._label_all``; the rest is start-up before it and the outputs after it)."""
    start = time.perf_counter()
    try:
        import rslos3d.pipeline.run as pipeline_run
    except ModuleNotFoundError:  # a baseline checkout from before the pipeline package (issue 28): one module then
        import rslos3d.pipeline as pipeline_run
    from rslos3d.collect import main as collect_main

    marks = {"imported_s": time.perf_counter() - start}
    label_all = pipeline_run._label_all

    def timed(*args, **kwargs):
        marks["labelling_start_s"] = time.perf_counter() - start
        try:
            return label_all(*args, **kwargs)
        finally:
            marks["labelling_end_s"] = time.perf_counter() - start

    pipeline_run._label_all = timed
    code = collect_main(argv)
    marks["end_s"] = time.perf_counter() - start
    phases_path.write_text(json.dumps(marks))
    return code


def run_collect(data: Path, out: Path, workers: int, pythonpath: Path) -> dict:
    """``collect`` of the checkout at ``pythonpath`` over ``data`` in a fresh process: wall s, phases, peak MB,
    report."""
    if out.exists():
        shutil.rmtree(out)
    env = {**os.environ, "PYTHONPATH": str(pythonpath)}
    phases_path = out.parent / f"{out.name}.{PHASES}"
    command = [sys.executable, __file__, "--run-collect", str(phases_path), str(data), "--out", str(out),
               "--arm-mask", "model", "--workers", str(workers)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    start = time.perf_counter()
    done = subprocess.run(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall_s = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"collect failed ({pythonpath}):\n{done.stderr[-3000:]}")
    peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    report = json.loads((out / "report.json").read_text())
    frames = sum(len(s["outcomes"]) for s in report["sweeps"].values())
    marks = json.loads(phases_path.read_text())
    phases = {"start-up": marks["labelling_start_s"],
              "labelling": marks["labelling_end_s"] - marks["labelling_start_s"],
              "outputs (fusion, scores, COCO, view page)": marks["end_s"] - marks["labelling_end_s"]}
    return {"wall_s": wall_s, "frames": frames, "fps": frames / wall_s, "phases_s": phases,
            "peak_mb": peak_kb / 1024 if peak_kb > before else None, "stage_ms": report["stage_ms_per_frame"],
            "object_miou": report["metrics"].get("object_miou")}


def label_agreement(a: Path, b: Path) -> float | None:
    """Mean IoU of the object label (2) between two runs' ``labels/`` over the object frames either labelled (both
    empty: 1); None when neither has any."""
    from rslos3d.contract import LABEL_OBJECT
    from rslos3d.imageio import read_label

    ious = []
    for path in sorted((a / "labels").glob("object_*/*.png")):
        other = b / path.relative_to(a)
        x = read_label(path) == LABEL_OBJECT
        y = read_label(other) == LABEL_OBJECT if other.exists() else np.zeros_like(x)
        union = (x | y).sum()
        ious.append(1.0 if union == 0 else (x & y).sum() / union)
    return float(np.mean(ious)) if ious else None


def markdown(rows: list[dict], workers: int, baseline: str | None) -> str:
    lines = ["# collect on real frames: speed", "",
             f"`collect --arm-mask model --workers {workers}`, whole run in a fresh process; frames/s over every "
             "frame of the set. Stage ms per frame summed over the workers (and pass 2's thread).", "",
             "| set | size | frames | checkout | wall s | frames/s | peak MB | object mIoU | labels vs baseline |",
             "|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        for name, run in row["runs"].items():
            agree = row.get("agreement") if name == "this" and baseline else None
            peak = f"{run['peak_mb']:.0f}" if run["peak_mb"] else "-"
            lines.append(f"| {row['set']} | {row['size']} | {run['frames']} | {name} | {run['wall_s']:.1f} | "
                         f"**{run['fps']:.2f}** | {peak} | {run['object_miou']:.3f} | "
                         f"{'-' if agree is None else f'{agree:.4f}'} |")
    lines += ["", "Where the wall time goes, s (start-up: imports, reading the sweeps, the workers' start with the "
              "first sweep's frames is labelling):", "",
              "| set | checkout | " + " | ".join(next(iter(rows[0]["runs"].values()))["phases_s"]) + " |",
              "|---|---|" + "---|" * len(next(iter(rows[0]["runs"].values()))["phases_s"])]
    for row in rows:
        for name, run in row["runs"].items():
            lines.append(f"| {row['set']} | {name} | " + " | ".join(f"{v:.1f}" for v in run["phases_s"].values())
                         + " |")
    lines += ["", "Per stage, ms per frame (this checkout):", ""]
    stages = sorted({k for row in rows for k in row["runs"]["this"]["stage_ms"]})
    lines += ["| set | " + " | ".join(stages) + " |", "|---|" + "---|" * len(stages)]
    for row in rows:
        stage = row["runs"]["this"]["stage_ms"]
        lines.append(f"| {row['set']} | " + " | ".join(f"{stage.get(k, 0):.1f}" for k in stages) + " |")
    lines += ["", "The paper's foreground + refinement against ours, the same frames, one process:", "",
              "| set | ours ms | paper ms | ratio | IoU ours | IoU paper |", "|---|---|---|---|---|---|"]
    for row in rows:
        p = row["paper"]
        lines.append(f"| {row['set']} | {p['ours_ms']:.0f} | {p['paper_ms']:.0f} | {p['ratio']:.1f}x | "
                     f"{p['iou_ours']:.3f} | {p['iou_paper']:.3f} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    if len(sys.argv) > 2 and sys.argv[1] == "--run-collect":  # the timed collect of one run, in its own process
        return run_collect_timed(Path(sys.argv[2]), sys.argv[3:])
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--baseline", type=Path, help="another checkout to run side by side (PYTHONPATH)")
    parser.add_argument("--sets", nargs="+", choices=list(SETS), default=list(SETS))
    parser.add_argument("--paper-frames", type=int, default=3, help="frames per sweep for the paper's comparison")
    args = parser.parse_args()
    from bench_foreground import measure

    from rslos3d.imageio import write_json_atomic, write_text_atomic

    rows = []
    for name in args.sets:
        data = dataset(args.work, name)
        runs = {"this": run_collect(data, args.work / "speed" / name / "this", args.workers, REPO)}
        row = {"set": name, "runs": runs}
        if args.baseline:
            runs["baseline"] = run_collect(data, args.work / "speed" / name / "baseline", args.workers,
                                           args.baseline.resolve())
            row["agreement"] = label_agreement(args.work / "speed" / name / "this",
                                               args.work / "speed" / name / "baseline")
        paper = measure(data, args.paper_frames)
        row["size"] = paper["size"]
        row["paper"] = {k: paper[k] for k in ("ours_ms", "paper_ms", "ratio", "iou_ours", "iou_paper")}
        rows.append(row)
        print(f"{name}: " + ", ".join(f"{k} {r['fps']:.2f} frames/s ({r['wall_s']:.1f} s)" for k, r in runs.items()))
    text = markdown(rows, args.workers, str(args.baseline) if args.baseline else None)
    print("\n" + text)
    write_text_atomic(args.work / "bench_speed_real.md", text)
    write_json_atomic(args.work / "bench_speed_real.json", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
