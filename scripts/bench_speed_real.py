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
        [--sizes 960x540 1920x1080] [--worker-counts 1 2]

``--sizes`` and ``--worker-counts`` add the cost model (issue 34): the same scenes resampled to each size
(``rescaled``: the robot's and the object's pixels grow with the frame), each run at each worker count, with ms per
frame (labelling wall, whole-run CPU of every process), the robot's and object's pixels, peak memory of the main
process and of the largest worker, frames/s, and each size's ratio to 1280x720: a stage that still scales with the
frame, not with the hand's pixels, shows there.

Printed and written to ``WORK/bench_speed_real.md`` / ``.json``. Targets (issue 34): labelling >= 4 frames/s at
1280x720 with 2 workers and whole collect >= 2.5 (outputs after the last label <= 0.05 s a frame); 960x540 (Med7)
labelling >= 6, whole >= 3; 1920x1080 <= 1.5x the ms per frame of 1280x720; >= 30x the paper's foreground +
refinement; labels within 0.005 IoU of the baseline or better.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import threading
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


def rescaled(source: Path, target: Path, width: int, height: int) -> Path:
    """The composite set ``source`` at ``width`` x ``height``: the same scenes, every image resampled (RGB by area or
    linear interpolation, depth and gt by nearest neighbour) and the camera's intrinsics scaled with them; the robots
    and objects linked, not copied. Made once."""
    import cv2

    from rslos3d.camera import read_camera, write_camera

    if (target / "composite.json").exists():
        return target
    partial = target.with_name(target.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    for entry in source.iterdir():
        if entry.name in ("sweeps", "calib"):
            continue
        (partial / entry.name).symlink_to(entry.resolve())
    for path in sorted((source / "calib").glob("*.json")):
        write_camera(partial / "calib" / path.name, read_camera(path).resized(width, height))
    for sweep in sorted((source / "sweeps").iterdir()):
        (partial / "sweeps" / sweep.name).mkdir(parents=True)
        shutil.copyfile(sweep / "sweep.json", partial / "sweeps" / sweep.name / "sweep.json")
        for folder in ("rgb", "depth", "gt"):
            if not (sweep / folder).is_dir():
                continue
            (partial / "sweeps" / sweep.name / folder).mkdir()
            for image_path in sorted((sweep / folder).glob("*.png")):
                image = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
                smaller = width * height < image.shape[0] * image.shape[1]
                method = (cv2.INTER_AREA if smaller else cv2.INTER_LINEAR) if folder == "rgb" else cv2.INTER_NEAREST
                cv2.imwrite(str(partial / "sweeps" / sweep.name / folder / image_path.name),
                            cv2.resize(image, (width, height), interpolation=method))
    (partial / "composite.json").unlink()  # the link: the rescaled set's own copy marks it whole
    shutil.copyfile(source / "composite.json", partial / "composite.json")
    partial.rename(target)
    return target


def pixels_per_frame(data: Path) -> dict[str, float]:
    """Mean gt pixels of the robot and of the object per object frame of the set (what the cost should follow)."""
    import cv2

    robot, obj, frames = 0, 0, 0
    for path in sorted(data.glob("sweeps/object_*/gt/*.png")):
        gt = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        robot, obj, frames = robot + int((gt == 1).sum()), obj + int((gt == 2).sum()), frames + 1
    return {"robot_px": robot / max(frames, 1), "object_px": obj / max(frames, 1)}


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
    peaks: dict[int, int] = {}
    done = threading.Event()
    watcher = threading.Thread(target=_watch_children, args=(peaks, done), daemon=True)
    watcher.start()
    code = collect_main(argv)
    done.set()
    watcher.join()
    marks["end_s"] = time.perf_counter() - start
    me, workers = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    marks.update(cpu_main_s=me.ru_utime + me.ru_stime, cpu_workers_s=workers.ru_utime + workers.ru_stime,
                 peak_main_mb=me.ru_maxrss / 1024, peak_worker_mb=max(peaks.values(), default=0) / 1024)
    phases_path.write_text(json.dumps(marks))
    return code


def _watch_children(peaks: dict[int, int], done: threading.Event) -> None:
    """Until ``done``: each child process's peak resident memory (kB, ``VmHWM`` of /proc), by pid, read every 0.2 s
    (a spawned worker's own peak: ``RUSAGE_CHILDREN`` would count the parent's memory at the fork too)."""
    me = os.getpid()
    while not done.wait(0.2):
        for status in Path("/proc").glob("[0-9]*/status"):
            try:
                fields = dict(line.split(":", 1) for line in status.read_text().splitlines() if ":" in line)
            except OSError:  # the process ended meanwhile
                continue
            if int(fields.get("PPid", "0").strip() or 0) == me and "VmHWM" in fields:
                pid = int(status.parent.name)
                peaks[pid] = max(peaks.get(pid, 0), int(fields["VmHWM"].split()[0]))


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
            "object_miou": report["metrics"].get("object_miou"), "workers": workers,
            "cpu_s": marks.get("cpu_main_s", 0.0) + marks.get("cpu_workers_s", 0.0),
            "cpu_main_s": marks.get("cpu_main_s"), "peak_main_mb": marks.get("peak_main_mb"),
            "peak_worker_mb": marks.get("peak_worker_mb") if workers > 1 else None}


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


def cost_markdown(cost: list[dict]) -> str:
    """The cost model: ms per frame (wall over the labelling, CPU over the whole run) against frame size and the
    robot's and object's pixels, at each worker count, and each size's ratio to 1280x720 at the same count."""
    lines = ["", "## Cost model", "",
             "Per frame: labelling wall ms (first frame's work to the last final label, over every frame) and CPU ms "
             "(the whole run, all processes); pixels are gt's mean per object frame. Ratio: ms against the same "
             "scenes at 1280x720 with the same workers.", "",
             "| set | size | workers | robot px | object px | labelling ms | CPU ms | ratio (wall) | ratio (CPU) | "
             "labelling frames/s | whole frames/s | outputs s/frame | peak MB main / worker | object mIoU |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    reference = {(c["set"], c["workers"]): c for c in cost if c["size"] == "1280x720"}
    for c in cost:
        ref = reference.get((c["set"], c["workers"]))
        ratio = (f"{c['labelling_ms'] / ref['labelling_ms']:.2f}", f"{c['cpu_ms'] / ref['cpu_ms']:.2f}") if ref \
            else ("-", "-")
        worker_mb = f"{c['peak_worker_mb']:.0f}" if c["peak_worker_mb"] else "-"
        lines.append(f"| {c['set']} | {c['size']} | {c['workers']} | {c['robot_px']:.0f} | {c['object_px']:.0f} | "
                     f"{c['labelling_ms']:.0f} | {c['cpu_ms']:.0f} | {ratio[0]} | {ratio[1]} | "
                     f"**{c['labelling_fps']:.2f}** | {c['whole_fps']:.2f} | {c['outputs_s_per_frame']:.3f} | "
                     f"{c['peak_main_mb']:.0f} / {worker_mb} | {c['object_miou']:.3f} |")
    return "\n".join(lines) + "\n"


def cost_entry(name: str, size: str, run: dict, pixels: dict[str, float]) -> dict:
    """One run's row of the cost model."""
    phases = list(run["phases_s"].values())  # start-up, labelling, outputs
    return {"set": name, "size": size, "workers": run["workers"], **pixels,
            "labelling_ms": 1000 * phases[1] / run["frames"], "cpu_ms": 1000 * run["cpu_s"] / run["frames"],
            "labelling_fps": run["frames"] / phases[1], "whole_fps": run["fps"],
            "outputs_s_per_frame": phases[2] / run["frames"], "peak_main_mb": run["peak_main_mb"] or 0.0,
            "peak_worker_mb": run["peak_worker_mb"], "object_miou": run["object_miou"]}


def main() -> int:
    if len(sys.argv) > 2 and sys.argv[1] == "--run-collect":  # the timed collect of one run, in its own process
        return run_collect_timed(Path(sys.argv[2]), sys.argv[3:])
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--baseline", type=Path, help="another checkout to run side by side (PYTHONPATH)")
    parser.add_argument("--sets", nargs="+", choices=list(SETS), default=list(SETS))
    parser.add_argument("--paper-frames", type=int, default=3, help="frames per sweep for the paper's comparison")
    parser.add_argument("--sizes", nargs="*", default=[], metavar="WxH",
                        help="also run each set's scenes resampled to these sizes (the cost model), e.g. 1920x1080")
    parser.add_argument("--worker-counts", nargs="+", type=int, metavar="N",
                        help="worker counts of the cost model (default: --workers)")
    args = parser.parse_args()
    from bench_foreground import measure

    from rslos3d.imageio import write_json_atomic, write_text_atomic

    rows, cost = [], []
    counts = args.worker_counts or [args.workers]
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
        variants = [(paper["size"], data)] + [
            (size, rescaled(data, args.work / "sets" / f"{name}@{size}", *map(int, size.split("x"))))
            for size in args.sizes if size != paper["size"]]
        for size, variant in variants:
            pixels = pixels_per_frame(variant)
            for workers in counts:
                run = runs["this"] if (size, workers) == (paper["size"], args.workers) else run_collect(
                    variant, args.work / "speed" / name / f"this@{size}x{workers}", workers, REPO)
                cost.append(cost_entry(name, size, run, pixels))
                print(f"  {size}, {workers} workers: labelling {cost[-1]['labelling_fps']:.2f} frames/s, "
                      f"whole {run['fps']:.2f}")
    text = markdown(rows, args.workers, str(args.baseline) if args.baseline else None) + cost_markdown(cost)
    print("\n" + text)
    write_text_atomic(args.work / "bench_speed_real.md", text)
    write_json_atomic(args.work / "bench_speed_real.json", {"sets": rows, "cost": cost})
    return 0


if __name__ == "__main__":
    sys.exit(main())
