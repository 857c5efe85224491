"""The calibration check over sweeps: do camera and robot agree, and by how much not (``calib check``'s library).

Per camera file: up to ``max_frames`` frames with the robot in view; model-free figures (the
measured depth at the projected link origins, the share of links that seed) and, where the URDF
has visual meshes, the mount correction that ``calibration.estimate_correction`` finds with
per-frame residuals before / after, before / after overlays, and a verdict against
``CalibConfig``'s thresholds. ``markdown`` renders the results for ``calib.md``.
"""

from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from .calibration import (
    CalibConfig,
    CalibFrame,
    estimate_correction,
    frame_residuals,
    link_origin_residuals,
    render_in_nominal,
)
from .errors import InputError
from .foreground import ForegroundConfig, link_volumes, seed_links, segment_foreground
from .imageio import write_png
from .refine import refine
from .robot import RobotModel
from .robot_render import robot_mesh
from .sweep import Sweep, finite_joints
from .timing import StageTimer
from .transforms import inv_T
from .visualize import calibration_overlay

MIN_MODEL_PX = 500
"""A frame whose rendered robot covers fewer pixels than this (at 640x480, scaled by area) has the robot out of view."""


def check(sweeps: list[Sweep], config: CalibConfig = CalibConfig(), max_frames: int = 10,
          overlays: Path | None = None) -> list[dict]:
    """One result per camera file of ``sweeps``: frames used / left out, model-free and model-based figures, verdict;
    with ``overlays``, a before / after picture of each frame in ``overlays/<camera file stem>/``."""
    by_camera: dict[str, list[Sweep]] = {}
    for sweep in sweeps:
        if sweep.kind != "background":
            by_camera.setdefault(camera_source(sweep), []).append(sweep)
    if not by_camera:
        raise InputError(sweeps[0].json_path if sweeps else None, "kind", "arm or object sweeps (the robot in view)",
                         "only background sweeps")
    return [_check_camera(source, group, config, max_frames, None if overlays is None else overlays / Path(source).stem)
            for source, group in by_camera.items()]


def camera_source(sweep: Sweep) -> str:
    """The camera file ``sweep`` names (its sweep.json for an inline camera): what a check result is keyed by."""
    return str(sweep.camera.source or sweep.json_path)


def _check_camera(source: str, sweeps: list[Sweep], config: CalibConfig, max_frames: int,
                  overlays: Path | None = None) -> dict:
    robot = RobotModel(sweeps[0].robot.urdf)
    mesh = robot_mesh(robot)
    camera = sweeps[0].camera
    candidates = [(s, f) for s in sweeps for f in s.frames]
    picked = [candidates[i]
              for i in np.unique(np.linspace(0, len(candidates) - 1, min(max_frames, len(candidates))).astype(int))]
    frames, left_out, model_free, inputs, renders = [], {}, {}, {}, {}
    min_px = MIN_MODEL_PX * camera.area_scale
    timer = StageTimer()
    for sweep, record in picked:
        key = f"{sweep.name}/{record.id}"
        if not finite_joints(record):
            left_out[key] = "joint readings not finite"
            continue
        try:
            with timer("read, FK"):
                depth_m = sweep.load_depth_m(record)
                T_base_link = robot.forward_kinematics(robot.joint_vector(record.joints, sweep.json_path))
        except InputError as error:
            left_out[key] = str(error)
            continue
        T_base_camera = robot.camera_pose(T_base_link, sweep.camera)
        T_camera_base = inv_T(T_base_camera)
        origins = robot.link_origins_camera(T_base_link, T_base_camera, robot.link_names)
        tested, seeded, _ = seed_links(depth_m, origins, sweep.camera, ForegroundConfig())
        frame = CalibFrame(key, depth_m, sweep.camera,
                           {link: T_camera_base @ T_base_link[link] for link in robot.link_names})
        if mesh is not None:
            with timer("render"):
                renders[key] = render_in_nominal(mesh, frame, np.eye(4))
            if renders[key].mask.sum() < min_px:
                left_out[key] = "robot not in view (model silhouette below the pixel floor)"
                continue
        if not tested.any():
            left_out[key] = "robot not in view (no link origin projects into the image)"
            continue
        residuals = link_origin_residuals(depth_m, origins, sweep.camera)
        model_free[key] = {"links_tested": int(tested.sum()), "links_seeded": int(seeded.sum()),
                           "origin_depth_residual_mm_median": _median_mm(residuals)}
        inputs[key] = (sweep, record, T_base_link, T_base_camera)
        frames.append(frame)
    result = {"camera": source, "mount_link": camera.mount_link, "frames_used": [f.key for f in frames],
              "frames_left_out": left_out, "model_free": model_free, "thresholds": asdict(config),
              "stage_s": timer.seconds}
    seeded = [v["links_seeded"] / v["links_tested"] for v in model_free.values()]
    result["seeded_fraction"] = float(np.mean(seeded)) if seeded else None
    if not frames:
        result.update(verdict="fail", reason="no usable frame with the robot in view")
        return result
    if mesh is None:
        result.update(model_based=None, verdict="unknown", skipped=["model residuals", "silhouette IoU", "correction"],
                      reason=f"{robot.urdf_path} has no visual meshes: the model-based check and the "
                             "correction were skipped")
        return result
    volumes = link_volumes(robot)

    def measured(C: np.ndarray) -> list[CalibFrame]:
        with timer("segment robot"):
            return [replace(f, foreground=measured_robot(*inputs[f.key], f.depth_m, C, robot, volumes)) for f in frames]

    nominal = corrected = measured(np.eye(4))
    with timer("ICP"):
        correction = estimate_correction(nominal, mesh, config, per_frame=config.outline_rounds == 1)
    for round in range(1, config.outline_rounds):  # the robot segmented again where the corrected camera puts it
        corrected = measured(correction.T_nominal_true)
        with timer("ICP"):
            correction = estimate_correction(corrected, mesh, config, correction,
                                             per_frame=round == config.outline_rounds - 1)
    C = correction.T_nominal_true
    spread_mm, spread_deg = correction.spread()
    per_frame = {}
    for before, after in zip(nominal, corrected):
        with timer("residuals"):
            render_after = render_in_nominal(mesh, after, C)
            per_frame[before.key] = {
                "before": asdict(frame_residuals(mesh, before, np.eye(4), before.foreground, config,
                                                 renders[before.key])),
                "after": asdict(frame_residuals(mesh, after, C, after.foreground, config, render_after))}
        if overlays is not None:
            sweep, record = inputs[before.key][:2]
            try:
                rgb = sweep.load_rgb(record)
            except InputError as error:
                per_frame[before.key]["overlay"] = f"not drawn: {error}"
                continue
            path = overlays / (before.key.replace("/", "_") + ".png")
            T_true_link = {link: inv_T(C) @ T for link, T in before.T_camera_link.items()}
            panels = [("before (nominal camera)", renders[before.key].mask, before.foreground, before.T_camera_link),
                      (f"after ({correction.translation_mm:.1f} mm, {correction.rotation_deg:.2f} deg)",
                       render_after.mask, after.foreground, T_true_link)]
            with timer("overlays"):
                write_png(path, calibration_overlay(rgb, before.camera, panels))
            per_frame[before.key]["overlay"] = str(path)
    mean = lambda when, key: float(np.nanmean([v[when][key] for v in per_frame.values()]))  # noqa: E731
    passed = (correction.translation_mm <= config.max_translation_mm
              and correction.rotation_deg <= config.max_rotation_deg
              and mean("before", "silhouette_iou") >= config.min_silhouette_iou)
    result["model_based"] = {
        "T_nominal_true": C.tolist(), "translation_mm": correction.translation_mm,
        "rotation_deg": correction.rotation_deg, "translation_spread_mm": spread_mm, "rotation_spread_deg": spread_deg,
        "depth_scale": correction.depth_scale, "icp_points": correction.points, "icp_iterations": correction.iterations,
        "T_link_camera_corrected": (camera.T_link_camera @ C).tolist(),
        "per_frame": per_frame,
        "mean": {when: {key: mean(when, key) for key in ("depth_residual_mm", "silhouette_iou", "boundary_px")}
                 for when in ("before", "after")}}
    result["verdict"] = "pass" if passed else "fail"
    result["model_based"]["acceptance"] = held_out_acceptance(nominal, mesh, config, renders) if not passed else {
        "apply": False, "why": "the check passed: nothing to apply"}
    return result


def held_out_acceptance(frames: list[CalibFrame], mesh, config: CalibConfig, renders: dict | None = None) -> dict:
    """Whether a correction would help frames it was not fitted to: the frames split in two folds (alternate frames),
    each fold's robot silhouette IoU (``frame_residuals``, against the robot measured with the nominal camera) with
    the nominal camera and with the correction estimated on the other fold. ``apply`` when the mean gain reaches
    ``apply_min_iou_gain`` and at least ``apply_min_improved_share`` of the frames gain; ``why`` says it in words."""
    if len(frames) < config.apply_min_frames:
        return {"apply": False, "frames": len(frames),
                "why": f"{len(frames)} frames cannot test a correction on frames it was not fitted to (at least "
                       f"{config.apply_min_frames})"}
    renders = renders or {}
    folds = (frames[0::2], frames[1::2])
    before, after = [], []
    for fit, held in ((folds[0], folds[1]), (folds[1], folds[0])):
        C = estimate_correction(fit, mesh, replace(config, outline_rounds=1), per_frame=False).T_nominal_true
        for frame in held:
            before.append(frame_residuals(mesh, frame, np.eye(4), frame.foreground, config,
                                          renders.get(frame.key)).silhouette_iou)
            after.append(frame_residuals(mesh, frame, C, frame.foreground, config).silhouette_iou)
    before, after = np.array(before, float), np.array(after, float)
    gain = float(np.nanmean(after - before))
    improved = float(np.mean(after > before))
    apply = gain >= config.apply_min_iou_gain and improved >= config.apply_min_improved_share
    verdict = "applied" if apply else "not applied"
    return {"apply": bool(apply), "frames": len(frames), "iou_before": float(np.nanmean(before)),
            "iou_after": float(np.nanmean(after)), "gain": gain, "improved_share": improved,
            "why": f"{verdict}: on frames it was not fitted to the correction changes the robot's silhouette IoU by "
                   f"{gain:+.3f} (needs >= {config.apply_min_iou_gain:+.3f}) and improves {improved:.0%} of them "
                   f"(needs >= {config.apply_min_improved_share:.0%})"}


def measured_robot(sweep: Sweep, record, T_base_link: dict[str, np.ndarray], T_base_camera: np.ndarray,
                   depth_m: np.ndarray, T_nominal_true: np.ndarray, robot: RobotModel, volumes) -> np.ndarray:
    """(H, W) bool: the frame's robot pixels as labelling finds them (kinematic foreground, GrabCut) with the
    camera corrected by ``T_nominal_true``; an unreadable RGB image leaves the depth foreground unrefined."""
    T_base_camera = T_base_camera @ T_nominal_true
    mask = segment_foreground(depth_m, T_base_link, T_base_camera, robot, volumes, sweep.camera,
                              sweep.robot.gripper_link, False).mask
    try:
        return refine(mask, sweep.load_rgb(record), depth_m)
    except InputError:
        return mask


def _median_mm(values: np.ndarray) -> float | None:
    finite = values[np.isfinite(values)]
    return float(1000 * np.median(finite)) if len(finite) else None


def markdown(results: list[dict]) -> str:
    lines = ["# rslos3d calibration check", ""]
    for r in results:
        lines += [f"## {r['camera']} (mount {r['mount_link']}): **{r['verdict']}**", ""]
        if r.get("reason"):
            lines += [r["reason"], ""]
        seeded = "–" if r["seeded_fraction"] is None else f"{100 * r['seeded_fraction']:.0f} %"
        lines.append(f"{len(r['frames_used'])} frames used; link origins seeded: {seeded}.")
        m = r.get("model_based")
        if m:
            t = r["thresholds"]
            lines += ["", f"Estimated correction of T_link_camera: {m['translation_mm']:.1f} mm "
                      f"(± {m['translation_spread_mm']:.1f}), {m['rotation_deg']:.2f} deg (± "
                      f"{m['rotation_spread_deg']:.2f}); thresholds {t['max_translation_mm']:g} mm, "
                      f"{t['max_rotation_deg']:g} deg; depth scale {m['depth_scale']:.4f}.",
                      "", f"`collect --calibrate auto`: correction {m['acceptance']['why']}." if "acceptance" in m
                      else "",
                      "", "| frame | depth residual mm before | after | silhouette IoU before | after | "
                          "boundary px before | after |",
                      "|---|---|---|---|---|---|---|"]
            for key, v in m["per_frame"].items():
                b, a = v["before"], v["after"]
                lines.append(f"| {key} | {b['depth_residual_mm']:.1f} | {a['depth_residual_mm']:.1f} | "
                             f"{b['silhouette_iou']:.3f} | {a['silhouette_iou']:.3f} | {b['boundary_px']:.1f} | "
                             f"{a['boundary_px']:.1f} |")
        if r.get("stage_s"):
            lines += ["",
                      "Time: " + ", ".join(f"{stage} {seconds:.1f} s" for stage, seconds in r["stage_s"].items()) + "."]
        if r["frames_left_out"]:
            lines += ["", "Left out: " + "; ".join(f"{k}: {v}" for k, v in r["frames_left_out"].items())]
        lines.append("")
    return "\n".join(lines)
