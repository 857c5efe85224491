"""The predicted IoU (``rslos3d.quality``) fitted on development sets and checked on others (issue 35).

Three steps, each rerunnable::

    .venv/bin/python scripts/bench_quality.py --work WORK label    # build and label every set (kept under WORK/out)
    .venv/bin/python scripts/bench_quality.py --work WORK fit      # fit -> rslos3d/data/quality_model.json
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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))

import bench_real  # noqa: E402

from rslos3d import quality  # noqa: E402
from rslos3d.evaluation import evaluate  # noqa: E402
from rslos3d.imageio import write_json_atomic, write_text_atomic  # noqa: E402
from rslos3d.pipeline import CollectConfig, collect  # noqa: E402
from rslos3d.report import FrameOutcome, read_report  # noqa: E402
from rslos3d.sweep import find_sweeps  # noqa: E402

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
        ("demo", []),
    ],
}
"""Synthetic sets: (label, ``synth`` arguments). The demo robot; the check sets' objects, seeds, sensors and
lighting are none of the fit sets'; ``demo`` is the embedded demo (``synth``'s defaults)."""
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
                if not (dataset / "sweeps").is_dir():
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
            trained, kept = work / "out" / label / "srn" / "srn.pt", work / "srn" / f"{name}.pt"
            if trained.exists() and not kept.exists():  # the recording's SRN, kept for its other sets
                kept.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(trained, kept)
                srns[name] = kept
            print(f"== {label}: object mIoU {result['object_miou']:.3f}, {result['collect_s']:.0f} s", flush=True)


@dataclass(frozen=True)
class SweepRecord:
    """One object sweep of a labelled set: what collect reported and what gt says (DESIGN.md's rule)."""

    set: str
    sweep: str
    width_px: int
    outcomes: tuple[FrameOutcome, ...]
    pass2: dict | None
    truth: dict[str, float]
    """Frame id -> object IoU, for the frames DESIGN.md scores (gt shows an object; skipped frames 0)."""

    @property
    def score(self) -> float:
        return float(np.mean(list(self.truth.values())))


def sweep_records(work: Path, label: str) -> list[SweepRecord]:
    """The object sweeps of set ``label`` (``WORK/out/<label>`` against ``WORK/sets/<label>``'s gt); the truth is
    cached in ``WORK/truth/<label>.json`` beside the report it was scored from."""
    out = work / "out" / label
    report = read_report(out)
    stamp = (out / "report.json").stat().st_mtime
    cache = work / "truth" / f"{label}.json"
    truth = json.loads(cache.read_text()) if cache.exists() else None
    if truth is None or truth.get("report_mtime") != stamp:
        sweeps = find_sweeps([work / "sets" / label])
        evaluation = evaluate(out, [s for s in sweeps if s.kind == "object"])
        truth = {"report_mtime": stamp, "sweeps": {
            name: {image["id"]: image["contract"]["object"]["iou"] for image in entry["images"]
                   if "object" in image["contract"] and image["contract"]["object"].get("gt_px", 1) > 0}
            for name, entry in evaluation["sweeps"].items() if entry["kind"] == "object"},
            "width_px": {s.name: s.camera.width for s in sweeps}}
        write_json_atomic(cache, truth)
    pass2 = report.pass2 or {}
    return [SweepRecord(label, name, truth["width_px"][name], report.sweeps[name].outcomes, pass2.get(name),
                        frames) for name, frames in truth["sweeps"].items() if frames]


def frame_table(records: list[SweepRecord]) -> tuple[np.ndarray, np.ndarray, list[str], list[str], list[str]]:
    """(X (N, F), true IoU (N,), sweep, set and frame id of each row): the labelled frames with object pixels that gt
    scores."""
    rows, y, sweeps, sets, ids = [], [], [], [], []
    for record in records:
        context = quality.sweep_context(record.outcomes, record.pass2)
        for outcome in record.outcomes:
            if outcome.id in record.truth and outcome.status == "labelled" and outcome.object_px > 0:
                rows.append(quality.frame_features(outcome, context, record.width_px))
                y.append(record.truth[outcome.id])
                sweeps.append(f"{record.set}/{record.sweep}")
                sets.append(record.set)
                ids.append(outcome.id)
    return np.stack(rows), np.array(y), sweeps, sets, ids


def write_table(path: Path, X: np.ndarray, y: np.ndarray, sweeps: list[str], ids: list[str]) -> None:
    """The fit's rows as CSV (set/sweep, frame, every feature, true IoU): shipped beside the model, so it can be
    fitted again or checked without the sets."""
    lines = [",".join(["sweep", "frame", *(f.name for f in quality.FEATURES), "true_iou"])]
    lines += [",".join([sweep, frame, *(f"{v:.6g}" for v in row), f"{truth:.6g}"])
              for sweep, frame, row, truth in zip(sweeps, ids, X, y)]
    write_text_atomic(path, "\n".join(lines) + "\n")


def predictions(records: list[SweepRecord], model: quality.QualityModel) -> list[dict]:
    """Per sweep: its true score, prediction, interval, and per scored frame (true, predicted, interval)."""
    results = []
    for record in records:
        predicted = quality.predict_sweep(record.outcomes, record.pass2, record.width_px, model)
        frames = [(record.truth[o.id], predicted.frames[o.id].predicted_iou, predicted.frames[o.id].interval)
                  for o in record.outcomes if o.id in record.truth]
        results.append({"set": record.set, "sweep": record.sweep, "true": record.score,
                        "predicted": predicted.predicted_iou if predicted.predicted_iou is not None else 0.0,
                        "interval": predicted.interval or (0.0, 0.0), "reasons": list(predicted.reasons),
                        "frames": frames})
    return results


def fit(work: Path) -> quality.QualityModel:
    """Fits the predictor on the fit groups' sets and writes it into the package."""
    labels = [label for group in FIT_GROUPS for label in set_labels(group)]
    records = [r for label in labels for r in sweep_records(work, label)]
    X, y, sweeps, sets, ids = frame_table(records)
    checked_true, checked_pred = [], []
    for held in labels:  # each set predicted by a fit that has not seen it, as collect predicts
        keep = np.array([s != held for s in sets])
        partial = quality.fit_model(X[keep], y[keep], np.asarray(sweeps)[keep], np.asarray(sets)[keep])
        for result in predictions([r for r in records if r.set == held], partial):
            checked_true.append(result["true"])
            checked_pred.append(result["predicted"])
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    provenance = {"fitted_on_sets": labels, "groups": list(FIT_GROUPS), "frames": int(len(y)),
                  "sweeps": len(records), "commit": commit, "command": "scripts/bench_quality.py --work WORK fit",
                  "table": quality.FIT_TABLE_FILE.name,
                  "note": "labels made by collect at that commit (its defaults); checked only on "
                          + ", ".join(CHECK_GROUPS) + " and the demo"}
    model = quality.fit_model(X, y, sweeps, sets, provenance=provenance,
                              sweep_checked=(np.array(checked_true), np.array(checked_pred)))
    write_json_atomic(quality.MODEL_FILE, model.to_dict())
    write_table(quality.FIT_TABLE_FILE, X, y, sweeps, ids)
    oof = np.abs(np.array(checked_true) - np.array(checked_pred))
    print(f"fitted on {len(records)} sweeps, {len(y)} frames of {len(labels)} sets; leave-one-set-out sweep MAE "
          f"{oof.mean():.3f}, Spearman {spearman(np.array(checked_true), np.array(checked_pred)):.3f}")
    for feature, b in zip(quality.FEATURES, model.coefficients):
        print(f"   {feature.name:22s} {b:+.3f}")
    return model


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation (SciPy's; NaN where either side is constant)."""
    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(spearmanr(a, b).statistic)


def bootstrap(values: tuple[np.ndarray, np.ndarray], statistic, samples: int = 2000,
              seed: int = 0) -> tuple[float, float]:
    """The 5th and 95th percentiles of ``statistic(true, predicted)`` over resampled pairs."""
    rng = np.random.default_rng(seed)
    a, b = values
    stats = []
    for _ in range(samples):
        pick = rng.integers(0, len(a), len(a))
        value = statistic(a[pick], b[pick])
        if np.isfinite(value):
            stats.append(value)
    return float(np.percentile(stats, 5)), float(np.percentile(stats, 95))


def summary_rows(results: list[dict]) -> dict:
    """The figures of issue 35's targets over ``results`` (``predictions``)."""
    true = np.array([r["true"] for r in results])
    pred = np.array([r["predicted"] for r in results])
    low = np.array([r["interval"][0] for r in results])
    high = np.array([r["interval"][1] for r in results])
    frames = [f for r in results for f in r["frames"]]
    ft = np.array([f[0] for f in frames])
    fp = np.array([f[1] for f in frames])
    fl = np.array([f[2][0] for f in frames])
    fh = np.array([f[2][1] for f in frames])
    mae = lambda a, b: float(np.mean(np.abs(a - b)))  # noqa: E731
    return {"sweeps": len(results), "mae": mae(true, pred), "mae_90": bootstrap((true, pred), mae),
            "spearman": spearman(true, pred), "spearman_90": bootstrap((true, pred), spearman),
            "coverage": float(np.mean((true >= low) & (true <= high))),
            "frames": len(frames), "frame_mae": mae(ft, fp), "frame_spearman": spearman(ft, fp),
            "frame_coverage": float(np.mean((ft >= fl) & (ft <= fh))),
            "good_predicted_low": [f"{r['set']}/{r['sweep']}" for r in results
                                   if r["true"] >= 0.90 and r["predicted"] < 0.75],
            "poor_predicted_high": [f"{r['set']}/{r['sweep']}" for r in results
                                    if r["true"] <= 0.50 and r["predicted"] > 0.75]}


def check(work: Path, groups: list[str], name: str = "bench_quality") -> str:
    """The shipped predictor's error on ``groups`` (the check groups: never fitted on): markdown, also written to
    ``WORK/<name>.md`` / ``.json``."""
    model = quality.read_model()
    lines = ["# The predicted IoU on sets it was not fitted on", "",
             f"Predictor fitted at {model.provenance.get('commit', '?')[:10]} on "
             f"{', '.join(model.provenance.get('fitted_on_sets', []))} ({model.provenance.get('sweeps')} sweeps, "
             f"{model.provenance.get('frames')} frames); intervals at {model.coverage:.0%} stated coverage.", "",
             "| group | sweeps | sweep MAE [90 % CI] | sweep Spearman [90 % CI] | sweep interval coverage | frames | "
             "frame MAE | frame Spearman | frame interval coverage | true >= 0.90 predicted < 0.75 | "
             "true <= 0.50 predicted > 0.75 |", "|" + "---|" * 11]
    everything: list[dict] = []
    per_group = {}
    for group in [*groups, "all"]:
        if group == "all":
            results = everything
        else:
            labels = [label for label in set_labels(group) if (work / "out" / label / "report.json").exists()]
            results = predictions([r for label in labels for r in sweep_records(work, label)], model)
            everything += results
        if not results:
            continue
        s = summary_rows(results)
        per_group[group] = {**s, "results": results}
        lines.append(f"| {group} | {s['sweeps']} | {s['mae']:.3f} [{s['mae_90'][0]:.3f}, {s['mae_90'][1]:.3f}] | "
                     f"{s['spearman']:.3f} [{s['spearman_90'][0]:.2f}, {s['spearman_90'][1]:.2f}] | "
                     f"{s['coverage']:.2f} | {s['frames']} | {s['frame_mae']:.3f} | {s['frame_spearman']:.3f} | "
                     f"{s['frame_coverage']:.2f} | {', '.join(s['good_predicted_low']) or 'none'} | "
                     f"{', '.join(s['poor_predicted_high']) or 'none'} |")
    lines += ["", "Per sweep (true score by DESIGN.md's rule, predicted, interval, the reasons report.md gives):", "",
              "| set | sweep | true | predicted | interval | re-record reasons |", "|---|---|---|---|---|---|"]
    for r in everything:
        lines.append(f"| {r['set']} | {r['sweep']} | {r['true']:.3f} | {r['predicted']:.3f} | "
                     f"[{r['interval'][0]:.2f}, {r['interval'][1]:.2f}] | {'; '.join(r['reasons'])} |")
    text = "\n".join(lines) + "\n"
    write_text_atomic(work / f"{name}.md", text)
    write_json_atomic(work / f"{name}.json", {g: {k: v for k, v in s.items() if k != "results"}
                                                   for g, s in per_group.items()})
    return text


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("step", choices=("label", "fit", "check"))
    parser.add_argument("--groups", nargs="+", default=None,
                        help="label: only these groups (default: the fit and the check groups)")
    parser.add_argument("--again", action="store_true", help="label: relabel sets already labelled")
    parser.add_argument("--name", default="bench_quality",
                        help="check: the result files' name under WORK (default: %(default)s; e.g. bench_quality_fit "
                             "with --groups dev far_dev synth_dev, the in-sample figures)")
    args = parser.parse_args()
    if args.step == "label":
        label_sets(args.work, args.groups or [*FIT_GROUPS, *CHECK_GROUPS], args.again)
        return 0
    if args.step == "fit":
        fit(args.work)
        return 0
    print(check(args.work, args.groups or list(CHECK_GROUPS), args.name))
    return 0


if __name__ == "__main__":
    sys.exit(main())
