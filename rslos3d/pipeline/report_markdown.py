"""A collect run's reports: ``OUT/report.json`` (``report.CollectReport``, every frame's outcome) and ``OUT/report.md``
(what a person reads: the sweeps, scores against gt, pass 2, the model check, the hand, cameras, SRN, clouds, COCO,
skipped frames, time per frame), from the run's ``CollectSummary``."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..evaluation import clouds_markdown, figure, passes_markdown
from ..imageio import write_text_atomic
from ..metrics import BOUNDARY_F_TOLERANCE_RATIO
from ..quality import QualityConfig, expected_scored
from ..relabel_config import RelabelConfig
from ..report import VIEW_PAGE, CollectReport, FrameOutcome, SweepReport, write_report
from ..robot_check import ModelCheckConfig, ModelResiduals, drift_flags
from ..sweep import Sweep
from .config import CollectConfig
from .summary import CollectSummary


def write_reports(summary: CollectSummary, sweeps: Sequence[Sweep], config: CollectConfig) -> None:
    """``report.json`` (every frame's status) and ``report.md`` (a summary a person reads)."""
    by_sweep: dict[str, list[FrameOutcome]] = {}
    for outcome in summary.outcomes:
        by_sweep.setdefault(outcome.sweep, []).append(outcome)
    notes = [
        f"Foreground: 3D ({config.foreground.segmenter} segmenter), refinement mode '{config.refine.mode}' "
        "(the default: best on both the synthetic structured-light demo and the real stereo Med7 frames).",
    ]
    if any(s.kind == "object" for s in sweeps):
        if config.method == "browatzki":
            notes.append("Object sweeps: the Browatzki baseline (one Gaussian of the ring between the "
                         f"{config.browatzki.outer_box_px} and {config.browatzki.inner_box_px} px boxes around the "
                         f"grasp point; likelihood < {config.browatzki.likelihood_threshold:g} is object, "
                         "2); no robot label.")
        else:
            source = "the SRN" if config.arm_mask == "srn" else "the URDF's meshes rendered at FK"
            notes.append(f"Object sweeps: object (2) = open(Mfg AND NOT Marm, J{config.objects.open_px}) with Marm "
                         f"from {source}; the rest of the foreground is robot (1).")
    model_check = model_check_summary(by_sweep, config.model_check)
    if model_check:
        notes.append(f"Robot mask: the refined depth foreground bounded by the robot's rendered silhouette grown by "
                     f"{config.model_check.tolerance_px:g} px, unmodelled parts reaching beyond "
                     f"{config.model_check.attached_reach_px:g} px kept, the silhouette filled where depth is missing "
                     "or on the model (robot_check).")
    elif config.model_check.enabled:
        notes.append("Robot mask: the depth foreground as it is (the URDF has no visual meshes to check it against).")
    else:
        notes.append("Robot mask: the depth foreground as it is (--no-model-prior).")
    if summary.srn and not summary.srn.given and summary.srn.stopped_early:
        notes.append(f"SRN training stopped at its time limit ({config.srn.max_minutes} min) after "
                     f"{summary.srn.epochs_run} of {config.srn.epochs} epochs.")
    report = CollectReport(
        {s.name: SweepReport(s.name, str(s.root), s.kind, s.object, len(s.frames), tuple(by_sweep.get(s.name, ())),
                             (summary.quality or {}).get(s.name))
         for s in sweeps},
        summary.stage_ms, summary.resumed, summary.srn, summary.metrics, summary.clouds, summary.coco,
        summary.view_page, summary.cloud_scores, summary.pass2, model_check or None, summary.calibration,
        summary.time_offset, tuple(notes), config.to_dict(), hand=summary.hand, cameras=summary.cameras,
        wall_s=summary.wall_s, engine=summary.engine)
    write_report(summary.out, report)
    lines = ["# rslos3d collect report", "", f"{summary.labelled} frames labelled, {summary.skipped} skipped"
             f" ({summary.resumed} taken from an earlier run).", "",
             "| sweep | kind | object | frames | labelled | skipped |",
             "|---|---|---|---|---|---|"]
    for name, entry in report.sweeps.items():
        lines.append(f"| {name} | {entry.kind} | {entry.object or ''} | {entry.frames} | {entry.labelled} | "
                     f"{entry.skipped} |")
    if summary.quality:
        lines += quality_markdown(summary, config.quality, by_sweep)
    if summary.metrics and "error" in summary.metrics:
        lines += ["", "## Against ground truth (gt/)", "", f"Not scored: {summary.metrics['error']}"]
    elif summary.metrics:
        m = summary.metrics
        lines += ["", "## Against ground truth (gt/)", "", "| metric | value |", "|---|---|",
                  f"| object mIoU (mean of per-object means) | {figure(m['object_miou'])} |",
                  f"| robot mIoU (arm sweeps) | {figure(m['robot_miou_arm_sweeps'])} |",
                  f"| arm + object foreground mIoU (object sweeps) | {figure(m['foreground_miou_object_sweeps'])} |"]
        lines += [f"| object mIoU, every frame scored (DESIGN.md's rule) | {figure(m['contract']['object_miou'])} |",
                  f"| object boundary IoU (Cheng et al. 2021) | {figure(m.get('object_boundary_iou'))} |",
                  f"| object boundary F (outlines within {100 * BOUNDARY_F_TOLERANCE_RATIO:g} % of the diagonal) | "
                  f"{figure(m.get('object_boundary_f'))} |"]
        lines += [f"| object IoU, {name} (boundary IoU) | {figure(v)} "
                  f"({figure(m['per_object'][name].get('boundary_iou'))}) |" for name, v in m["per_object_iou"].items()]
        if "pass1" in m:
            lines += [""] + passes_markdown({"overall": m}, {"overall": m["pass1"]})[:-1]
    if summary.pass2:
        lines += pass2_markdown(summary, config.relabel)
    if model_check:
        lines += model_check_markdown(model_check, config.model_check)
    if summary.hand:
        lines += ["", "## The robot's unmodelled hand (learned from the arm sweeps)", "",
                  "Robot-labelled readings near the hand that the URDF's meshes do not explain (a tool, a flange "
                  "adapter), fused in the gripper frame over the arm sweeps and carved by the views that see through "
                  "them; object sweeps render it with the robot.", "",
                  "| robot / gripper link | views | triangles | reach along z mm | mesh |", "|---|---|---|---|---|"]
        for name, entry in summary.hand.items():
            if entry.get("path"):
                lines.append(f"| {name} | {entry['views']} | {entry['triangles']} | {entry['reach_mm']:.0f} | "
                             f"[{entry['path']}]({entry['path']}) |")
            else:
                lines.append(f"| {name} | {entry.get('views', 0)} | – | – | none: {entry['reason']} |")
    if summary.cameras:
        lines += ["", "## What the arm sweeps measured of each camera", "",
                  "The sensor's halo past the robot's outline, how much nearer than the rendered robot a reading must "
                  "be to be something in front of it (and whether it then overrules the SRN), and for a fixed camera "
                  "the static scene's colour, against which object frames' pixels without a reading are told.", "",
                  "| camera | halo px | occluder margin mm | depth overrules SRN | static scene |",
                  "|---|---|---|---|---|"]
        for source, entry in summary.cameras.items():
            margin = "fixed" if entry["occluder_margin_m"] is None else f"{1000 * entry['occluder_margin_m']:.1f}"
            scene = f"[{entry['scene']}]({entry['scene']})" if entry["scene"] else "none (a moving camera, or too few)"
            lines.append(f"| {source} | {entry['halo_px']:.1f} | {margin} | {'yes' if entry['srn_overruled'] else 'no'}"
                         f" | {scene} |")
    if summary.time_offset:
        t = summary.time_offset
        moved = ", ".join(t["sweeps_shifted"]) or "none"
        lines += ["", "## Camera-joint time offset", "",
                  f"{t['mode']}: {t['offset_s'] * 1000:+.1f} ms applied (joints read at each image's stamp + the "
                  f"offset); sweeps moved: {moved}." + (f" {t['why']}." if t.get("why") else "")]
    if summary.calibration:
        lines += ["", "## Cameras (collect --calibrate auto)", "",
                  "| camera file | check | correction mm / deg | silhouette IoU before / after | labelled with | why |",
                  "|---|---|---|---|---|---|"]
        for source, entry in summary.calibration.items():
            size = (f"{entry['translation_mm']:.1f} / {entry['rotation_deg']:.2f}" if "translation_mm" in entry
                    else "–")
            iou = (f"{entry['silhouette_iou_before']:.3f} / {entry['silhouette_iou_after']:.3f}"
                   if "silhouette_iou_before" in entry else "–")
            lines.append(f"| {source} | {entry['verdict']} | {size} | {iou} | {entry['used']} | {entry['why']} |")
    if summary.srn:
        srn = summary.srn
        lines += ["", "## SRN", ""]
        if srn.given:
            lines.append(f"Given checkpoint {srn.checkpoint} ({srn.kind}, validation IoU {srn.val_iou:.3f}).")
        else:
            frames = f" on {srn.train_frames} arm frames" if srn.train_frames is not None else ""
            held_out = f", {srn.val_frames} held-out frames" if srn.val_frames is not None else ""
            lines.append(f"Trained {srn.epochs_run} epochs in {srn.minutes:.1f} min{frames}; best validation IoU "
                         f"{srn.val_iou:.3f} (epoch {srn.epoch}{held_out}, against collect's labels) -> "
                         f"{srn.checkpoint}.")
    if summary.clouds:
        lines += ["", "## Fused object clouds (clouds/, gripper frame)", "",
                  "| object | sweep | views fused | points | cloud | mesh |", "|---|---|---|---|---|---|"]
        for name, entry in summary.clouds["objects"].items():
            if entry["cloud"] is None:
                lines.append(f"| {name} | {entry['sweep']} | no cloud: {entry['reason']} | | | |")
            else:
                lines.append(f"| {name} | {entry['sweep']} | {entry['views_used']} of {entry['frames']} | "
                             f"{entry['points']} | {entry['cloud']} | {entry['mesh'] or '–'} |")
        if summary.cloud_scores:
            lines += [""] + clouds_markdown(summary.cloud_scores)[:-1]
    if summary.coco:
        c = summary.coco
        lines += ["", "## COCO export (coco/)", ""]
        if "error" in c:
            lines.append(f"Not exported: {c['error']}")
        else:
            dropped = ", ".join(f"{n} {why}" for why, n in c["dropped"].items()) or "none"
            lines.append(f"{c['annotations']} instances of {len(c['categories'])} categories in {c['train_images']} "
                         f"train + {c['val_images']} val images ({c['rle_for_holes']} with holes written as RLE); "
                         f"dropped: {dropped}; {sum(c['not_exported'].values())} frames not exported "
                         "(coco/export.json says why).")
    if summary.view_page:
        lines += ["", "## 3D view", "",
                  f"[{summary.view_page}]({summary.view_page}): the fused clouds, one frame's robot, "
                  "camera and labelled points in Meshcat (open it in a browser; `python -m rslos3d.view OUT` "
                  "serves it live)."
                  if summary.view_page == VIEW_PAGE else f"view.html {summary.view_page}"]
    skipped = [o for o in summary.outcomes if o.status == "skipped"]
    if skipped:
        lines += ["", "## Skipped frames", "", "| sweep | frame | reason |", "|---|---|---|"]
        lines += [f"| {o.sweep} | {o.id} | {o.reason} |" for o in skipped]
    engine = summary.engine or {}
    if engine.get("workers_lost") or any(v != "used" for v in engine.get("nodes", {}).values()):
        lines += ["", "## Workers", "", f"{engine['workers_lost']} worker(s) lost, {engine['workers_started_again']} "
                  f"started again; {engine['items_retried']} frame run(s) repeated, {engine['items_given_up']} "
                  "given up (skipped above; the same command labels them)."]
        lines += [f"- {note}" for note in engine.get("notes", [])]
        lines += [f"- Ray node {node}: {verdict}" for node, verdict in engine.get("nodes", {}).items()]
    if summary.wall_s:
        wall = summary.wall_s
        lines += ["", "## Wall time", "", f"{wall['total']:.1f} s: start-up {wall['start_up']:.1f} s, labelling "
                  f"{wall['labelling']:.1f} s, outputs after the last label {wall['outputs']:.1f} s."]
    if summary.stage_ms:
        lines += ["", "## Time per frame (ms)", "", "| " + " | ".join(summary.stage_ms) + " |",
                  "|" + "---|" * len(summary.stage_ms),
                  "| " + " | ".join(f"{v:.1f}" for v in summary.stage_ms.values()) + " |"]
    lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    write_text_atomic(summary.out / "report.md", "\n".join(lines) + "\n")


def model_check_summary(by_sweep: dict[str, list[FrameOutcome]], config: ModelCheckConfig) -> dict:
    """Per sweep whose frames the robot model checked: the median residuals and the frames far from them (drift
    monitor: a bumped camera, a wrong joint reading)."""
    summary = {}
    for name, outcomes in by_sweep.items():
        residuals = {o.id: ModelResiduals.from_dict(o.model) for o in outcomes if o.model is not None}
        if not residuals:
            continue
        ious = [r.silhouette_iou for r in residuals.values() if np.isfinite(r.silhouette_iou)]
        depths = [r.depth_residual_m for r in residuals.values() if np.isfinite(r.depth_residual_m)]
        summary[name] = {"frames": len(residuals),
                         "median_silhouette_iou": float(np.median(ious)) if ious else None,
                         "median_depth_residual_m": float(np.median(depths)) if depths else None,
                         "flagged": drift_flags(residuals, config)}
    return summary


def model_check_markdown(model_check: dict, config: ModelCheckConfig) -> list[str]:
    """report.md's section on the robot model against the measurement: medians per sweep and the frames flagged."""
    lines = ["", "## Robot model against measurement (drift monitor)", "",
             "Per frame: IoU of the robot's rendered silhouette (at FK, with the camera it was labelled with) with the "
             "measured depth foreground near it, and the median of measured minus rendered depth on it. Frames whose "
             f"IoU is {config.drift_iou_drop:g} below their sweep's median, or whose depth residual is "
             f"{config.drift_depth_m * 1000:g} mm from it, are flagged: a bumped camera, a wrong joint reading, a "
             "time offset.", "",
             "| sweep | frames checked | median silhouette IoU | median depth residual mm | flagged |",
             "|---|---|---|---|---|"]
    flagged = []
    for name, entry in model_check.items():
        iou = "–" if entry["median_silhouette_iou"] is None else f"{entry['median_silhouette_iou']:.3f}"
        depth = "–" if entry["median_depth_residual_m"] is None else f"{entry['median_depth_residual_m'] * 1000:+.1f}"
        lines.append(f"| {name} | {entry['frames']} | {iou} | {depth} | {len(entry['flagged'])} |")
        flagged += [(name, frame_id, why) for frame_id, why in entry["flagged"].items()]
    if flagged:
        lines += ["", "| sweep | frame | why flagged |", "|---|---|---|"]
        lines += [f"| {name} | {frame_id} | {why} |" for name, frame_id, why in flagged]
    return lines


def quality_markdown(summary: CollectSummary, config: QualityConfig,
                     by_sweep: dict[str, list[FrameOutcome]]) -> list[str]:
    """report.md's section on the predicted IoU: per object sweep its figure and interval, the frames it trusts
    least, and the sweeps to record again with why (``by_sweep``: the run's outcomes by sweep)."""
    assert summary.quality is not None  # asked for only where predictions were made
    lines = ["", "## Predicted label quality (no ground truth needed)", ""]
    if "error" in summary.quality:
        return lines + [f"Not predicted: {summary.quality['error']}"]
    model_note = "the quality model shipped in the package (rslos3d/data/quality_model.json)"
    lines += [f"Each object sweep's object IoU as DESIGN.md would score it, predicted from its own signals by "
              f"{model_note}: pass 1 / pass 2 agreement, depth on the model, pixels without depth or decided by "
              "colour alone, the object before the hand, its size, the views' spread (docs/quality.md says how it "
              "was fitted and how well it predicts on sets it was not fitted on).", "",
              "Frames whose labels hold no object (the arm hides it) are not counted: DESIGN.md would most likely not "
              "score them; skipped frames count 0, as it scores them.", "",
              "| sweep | predicted IoU | interval | frames predicted below 0.5 | lowest frames |",
              "|---|---|---|---|---|"]
    again = []
    for name, entry in summary.quality.items():
        outcomes = [o for o in by_sweep.get(name, []) if o.predicted_iou is not None and expected_scored(o)]
        low = sorted(outcomes, key=lambda o: o.predicted_iou or 0.0)[:3]
        interval = entry["predicted_iou_interval"]
        lines.append(f"| {name} | {figure(entry['predicted_iou'], 2)} | "
                     f"{'–' if interval is None else f'{interval[0]:.2f}-{interval[1]:.2f}'} | "
                     f"{sum((o.predicted_iou or 0) < 0.5 for o in outcomes)} of {len(outcomes)} | "
                     + ", ".join(f"{o.id} ({o.predicted_iou:.2f})" for o in low) + " |")
        if entry["re_record"]:
            again.append((name, entry))
    lines += ["", f"### To record again (predicted below {config.re_record_below:.2f})", ""]
    lines += [f"- {name} ({entry['predicted_iou']:.2f}): " + "; ".join(entry["re_record"]) for name, entry in again] \
        or ["- none"]
    return lines


def pass2_markdown(summary: CollectSummary, config: RelabelConfig) -> list[str]:
    """report.md's pass-2 section: each sweep's model, frames labelled by pass 1 and 2, what its signals predict, the
    frames flagged."""
    lines = ["", "## Pass 2 (every object frame relabelled from the sweep's object model)", "",
             "| sweep | model views | triangles | carved | labelled pass 1 -> 2 | median object IoU with pass 1 | "
             "view spread | median depth agreement | median unexplained px |", "|---|---|---|---|---|---|---|---|---|"]
    assert summary.pass2 is not None  # write_reports asks for this section only where pass 2 ran
    flagged = []  # (outcome, its depth agreement)
    for name, entry in summary.pass2.items():
        outcomes = [o for o in summary.outcomes if o.sweep == name]
        before = sum(o.pass1 is not None and o.pass1["status"] == "labelled" for o in outcomes)
        ious = [o.pass2["pass1_iou"] for o in outcomes if o.pass2 and o.pass2.get("pass1_iou") is not None]
        agreements = [o.pass2["depth_agreement"] for o in outcomes
                      if o.pass2 and o.pass2.get("depth_agreement") is not None]
        median_agreement = float(np.median(agreements)) if agreements else None
        if median_agreement is not None:
            flagged += [(o, o.pass2["depth_agreement"]) for o in outcomes if o.pass2
                        and o.pass2.get("depth_agreement") is not None
                        and o.pass2["depth_agreement"] < config.flag_depth_agreement * median_agreement]
        if entry["reason"]:
            lines.append(f"| {name} | no model: {entry['reason']} | | | pass 1's labels kept | | | | |")
            continue
        unexplained = [o.pass2["unexplained_px"] for o in outcomes if o.pass2 and "unexplained_px" in o.pass2]
        pass_agreement = float(np.median(ious)) if ious else None
        lines.append(f"| {name} | {entry['model_views']} | {entry['model_triangles']} | {entry['carved_triangles']} | "
                     f"{before} -> {entry['labelled']} of {entry['frames']} | {figure(pass_agreement, 2)} | "
                     f"{figure(entry.get('view_spread'), 2)} | {figure(median_agreement, 2)} | "
                     f"{int(np.median(unexplained)) if unexplained else '–'} |")
    lines += ["", "View spread: how widely the views that labelled the object look at it (0 all from one direction, 1 "
              "evenly around it). Depth agreement: the share of a "
              f"frame's visible model pixels whose reading lies on the model (within "
              f"{config.surface_margin_m * 1000:.0f} mm); a real stereo camera's good sweeps show 0.6-0.96, so it says "
              "little on its own. Unexplained: pass 1's foreground where a held object can be that neither the object "
              "model nor the robot's meshes explain (an unmodelled tool or cable, the SRN's mistakes; labelled robot "
              f"where pass 1 said so). Frames below {config.flag_depth_agreement:.2f} of their sweep's median depth "
              "agreement (a bumped camera, a wrong joint reading, a model gone wrong):"]
    lines += [f"- {o.sweep}/{o.id}: {agreement:.2f}" for o, agreement in flagged] or ["- none"]
    return lines
