"""Benchmark of collect's scale-out: frames/s at 1 and 2 workers, local and Ray; peak memory of a long sweep.

    .venv/bin/python scripts/bench_scale.py [--work DIR] [--srn CKPT] [--long 2000] [--short 200]
                                            [--no-throughput] [--no-memory]

Throughput: ``collect`` over the demo dataset (rendered if missing; 7 sweeps of 24 frames at
640x480), object sweeps with the SRN of ``--srn`` (default ``demo/out/srn/srn.pt`` when present,
else the arm rendered from the URDF: ``--arm-mask model``), once per configuration, each in a
fresh process: 1 worker in this process (all cores, the reference), 1 worker on 1 thread, 2 local
worker processes of 1 thread each, 2 Ray actors of 1 thread each. Per configuration: the wall
time of the labelling (from collect's start to the last frame, worker start-up included), the
steady rate (frames after the first 2 x workers over the time since), and the per-stage
milliseconds per frame from report.json; and the outputs are compared byte for byte with the
reference's.

Memory: an object sweep of ``--long`` frames and one of ``--short`` frames, made of the demo's
object_mug frames hard-linked in turn (no copies on disk), through the whole of ``collect``
(labels with ``--arm-mask model``, fusion of every view, COCO export, scores, view page) in a
fresh process each; peak resident memory of that process (``ru_maxrss``).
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

REPO = Path(__file__).resolve().parents[1]


from rslos3d.engines import limit_threads  # noqa: E402
from rslos3d.testing import comparable_outputs  # noqa: E402


def child(out: Path, result_path: Path, argv: list[str]) -> int:
    """Runs collect in this process with ``argv`` (collect's CLI options) and writes what was measured."""
    from rslos3d.collect_cli import build_parser, config_from_args
    from rslos3d.pipeline import collect
    from rslos3d.sweep import find_sweeps

    args = build_parser().parse_args([*argv, "--out", str(out)])
    config = config_from_args(args)
    sweeps = find_sweeps(args.inputs)
    stamps: list[float] = []
    start = time.perf_counter()
    summary = collect(sweeps, out, config, progress=lambda n: stamps.extend([time.perf_counter()] * n),
                      srn_checkpoint=args.srn)
    end = time.perf_counter()
    labelled = [t - start for t in stamps]
    skip = min(len(labelled) - 1, 2 * config.engine.workers)
    steady = ((len(labelled) - 1 - skip) / (labelled[-1] - labelled[skip]) if labelled[-1] > labelled[skip]
              else float("nan"))
    result = {"frames": len(labelled), "labelled": summary.labelled, "label_s": labelled[-1], "total_s": end - start,
              "steady_fps": steady, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
              "peak_rss_children_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024,
              "stage_ms": summary.stage_ms}
    result_path.write_text(json.dumps(result, indent=2))
    return 0


def run_child(out: Path, argv: list[str]) -> dict:
    if out.exists():
        shutil.rmtree(out)
    result_path = out.with_suffix(".json")
    subprocess.run([sys.executable, __file__, "--child", str(out), str(result_path), "--", *argv], check=True,
                   stdout=subprocess.DEVNULL)
    return json.loads(result_path.read_text())


def _busy(png: bytes, repeats: int) -> float:
    """A fixed CPU job of the kind a frame is (PNG decode, a sort, a blur), one thread: its seconds."""
    import cv2
    import numpy as np

    cv2.setNumThreads(1)
    start = time.perf_counter()
    rng = np.random.default_rng(0)
    for _ in range(repeats):
        image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        cv2.GaussianBlur(image, (9, 9), 2.0)
        np.sort(rng.random(300_000))
    return time.perf_counter() - start


def machine_scaling(png: bytes, jobs: int = 40, repeats: int = 5) -> float:
    """How much faster 2 processes run ``jobs`` fixed CPU jobs than 1 on this machine: the ceiling of any
    2-worker speed-up here (a VM's two vCPUs rarely give 2.0)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    rates = {}
    for workers in (1, 2):
        with ProcessPoolExecutor(workers, multiprocessing.get_context("spawn"), initializer=limit_threads,
                                 initargs=(1,)) as pool:
            list(pool.map(_busy, [png] * workers, [1] * workers))  # start the workers first
            start = time.perf_counter()
            list(pool.map(_busy, [png] * jobs, [repeats] * jobs))
            rates[workers] = jobs / (time.perf_counter() - start)
    return rates[2] / rates[1]


def long_sweep(source: Path, target: Path, frames: int) -> Path:
    """A sweep of ``frames`` frames made of ``source``'s, hard-linked in turn (rgb, depth, gt), joints copied."""
    data = json.loads((source / "sweep.json").read_text())
    if target.exists():
        shutil.rmtree(target)
    for folder in ("rgb", "depth", "gt"):
        (target / folder).mkdir(parents=True)
    records = []
    for i in range(frames):
        original = data["frames"][i % len(data["frames"])]
        frame_id = f"{i:06d}"
        for folder in ("rgb", "depth", "gt"):
            os.link(source / folder / f"{original['id']}.png", target / folder / f"{frame_id}.png")
        records.append({**original, "id": frame_id, "stamp_s": i / 10})
    for key in ("camera", "robot"):  # paths are relative to sweep.json: make them absolute
        value = data[key] if key == "camera" else data[key]["urdf"]
        absolute = str((source / value).resolve())
        if key == "camera":
            data["camera"] = absolute
        else:
            data["robot"] = {**data["robot"], "urdf": absolute}
    if "synth" in data and "object_mesh" in data["synth"]:
        data["synth"] = {**data["synth"], "object_mesh": str((source / data["synth"]["object_mesh"]).resolve())}
    (target / "sweep.json").write_text(json.dumps({**data, "frames": records}))
    return target


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--child":
        return child(Path(argv[1]), Path(argv[2]), argv[4:])
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, default=Path("bench_scale"))
    parser.add_argument("--srn", type=Path, default=REPO / "demo" / "out" / "srn" / "srn.pt")
    parser.add_argument("--long", type=int, default=2000)
    parser.add_argument("--short", type=int, default=200)
    parser.add_argument("--no-throughput", action="store_true")
    parser.add_argument("--no-memory", action="store_true")
    args = parser.parse_args(argv)
    from rslos3d.collect_cli import ensure_demo_dataset

    dataset = ensure_demo_dataset()
    args.work.mkdir(parents=True, exist_ok=True)
    lines = []
    if not args.no_throughput:
        arm = ["--srn", str(args.srn)] if args.srn.is_file() else ["--arm-mask", "model"]
        configurations = {
            "local, 1 worker (this process, all threads)": [],
            "local, 1 worker, 1 thread": ["--threads-per-worker", "1"],
            "local, 2 workers x 1 thread": ["--workers", "2", "--threads-per-worker", "1"],
            "ray, 2 actors x 1 thread": ["--workers", "2", "--threads-per-worker", "1", "--engine", "ray"],
        }
        results, reference = {}, None
        for i, (name, flags) in enumerate(configurations.items()):
            out = args.work / f"throughput_{i}"
            results[name] = run_child(out, [str(dataset), *arm, *flags])
            files = comparable_outputs(out)
            reference = files if reference is None else reference
            results[name]["identical"] = files == reference
            r = results[name]
            print(f"{name}: {r['frames'] / r['label_s']:.2f} frames/s ({r['steady_fps']:.2f} steady), "
                  f"identical outputs: {r['identical']}", flush=True)
        base = results["local, 1 worker, 1 thread"]
        lines += [f"Throughput, demo dataset ({base['frames']} frames, {' '.join(arm)}), {os.cpu_count()} cores:", "",
                  "| configuration | labelling s | frames/s | steady frames/s | x 1 worker 1 thread (steady) | "
                  "identical outputs |", "|---|---|---|---|---|---|"]
        for name, r in results.items():
            lines.append(f"| {name} | {r['label_s']:.1f} | {r['frames'] / r['label_s']:.2f} | {r['steady_fps']:.2f} | "
                         f"{r['steady_fps'] / base['steady_fps']:.2f} | {r['identical']} |")
        local2, ray2 = results["local, 2 workers x 1 thread"], results["ray, 2 actors x 1 thread"]
        png = (dataset / "sweeps" / "object_mug" / "rgb" / "000000.png").read_bytes()
        ceiling = machine_scaling(png)
        lines += ["", f"2 workers vs 1 (1 thread each, steady): {local2['steady_fps'] / base['steady_fps']:.2f}x; "
                  f"with start-up: {(local2['frames'] / local2['label_s']) / (base['frames'] / base['label_s']):.2f}x. "
                  f"Ray vs local at 2 (steady): {ray2['steady_fps'] / local2['steady_fps']:.2f}; with start-up: "
                  f"{(ray2['frames'] / ray2['label_s']) / (local2['frames'] / local2['label_s']):.2f}. "
                  f"This machine's own ceiling, 2 processes vs 1 on a fixed CPU job (PNG decode, blur, sort): "
                  f"{ceiling:.2f}x.", ""]
        stages = list(next(iter(results.values()))["stage_ms"])
        lines += ["| configuration | " + " | ".join(f"{s} ms" for s in stages) + " |", "|---|" + "---|" * len(stages)]
        lines += [f"| {name} | " + " | ".join(f"{r['stage_ms'].get(s, 0):.1f}" for s in stages) + " |"
                  for name, r in results.items()]
        lines.append("")
    if not args.no_memory:
        source = dataset / "sweeps" / "object_mug"
        memory = {}
        for frames in (args.short, args.long):
            sweep = long_sweep(source, args.work / "long" / f"object_mug_{frames}" / "object_mug", frames)
            memory[frames] = run_child(args.work / f"memory_{frames}", [str(sweep), "--arm-mask", "model"])
            print(f"{frames} frames: peak {memory[frames]['peak_rss_mb']:.0f} MB, {memory[frames]['total_s']:.0f} s",
                  flush=True)
        short, long = memory[args.short], memory[args.long]
        lines += ["Memory, one object sweep through the whole of collect (--arm-mask model), peak resident:", "",
                  "| frames | labelled | peak MB | collect s |", "|---|---|---|---|"]
        lines += [f"| {n} | {m['labelled']} | {m['peak_rss_mb']:.0f} | {m['total_s']:.0f} |" for n, m in memory.items()]
        lines += ["", f"{args.long} vs {args.short} frames: {long['peak_rss_mb'] / short['peak_rss_mb']:.3f}x"]
    text = "\n".join(lines)
    print(text)
    (args.work / "bench_scale.md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
