"""Before any frame is labelled: ``collect --calibrate auto`` (the calibration check on each camera's sweeps; a
failing camera replaced by its correction, written to ``OUT/calib/``) and ``--time-offset`` (the camera-joint clock
offset, given or estimated by silhouette alignment, applied to every frame's joints)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..calibration_check import camera_source, check
from ..camera import write_camera
from ..errors import InputError
from ..foreground import segment_foreground
from ..robot_check import model_residuals
from ..robot_render import render_robot
from ..sweep import Sweep
from ..time_offset import Scorer, TimeOffset, estimate_time_offset, has_stamps, joints_at, shift_frames
from .config import CALIB_FOLDER, CollectConfig
from .workers import robot_and_volumes, worker_mesh


def calibrate_cameras(sweeps: Sequence[Sweep], out: Path) -> tuple[list[Sweep], dict]:
    """``collect --calibrate auto``: the calibration check on each camera file's arm and object sweeps; a camera that
    fails it (with a model-based correction) is replaced, in every sweep that uses it, by the corrected camera, written
    to ``out/calib/<camera>.corrected.json``. Returns the sweeps to label and, per camera file, what was decided."""
    seen = [s for s in sweeps if s.kind != "background"]
    if not seen:
        return list(sweeps), {}
    decided, replaced = {}, {}
    for result in check(seen):
        source, model = result["camera"], result.get("model_based")
        entry = {"verdict": result["verdict"], "used": source, "frames": len(result["frames_used"])}
        if model:
            thresholds = result["thresholds"]
            entry.update(translation_mm=model["translation_mm"], rotation_deg=model["rotation_deg"],
                         silhouette_iou_before=model["mean"]["before"]["silhouette_iou"],
                         silhouette_iou_after=model["mean"]["after"]["silhouette_iou"])
            size = (f"correction {model['translation_mm']:.1f} mm / {model['rotation_deg']:.2f} deg (thresholds "
                    f"{thresholds['max_translation_mm']:g} mm / {thresholds['max_rotation_deg']:g} deg)")
        acceptance = (model or {}).get("acceptance", {})
        if result["verdict"] == "fail" and model and acceptance.get("apply"):
            original = next(s.camera for s in sweeps if camera_source(s) == source)
            path = out / CALIB_FOLDER / f"{Path(source).stem}.corrected.json"
            corrected = replace(original, T_link_camera=np.array(model["T_link_camera_corrected"]), source=str(path))
            write_camera(path, corrected)
            replaced[source] = corrected
            entry.update(used=str(path), acceptance=acceptance,
                         why=f"the check failed: {size}; correction {acceptance['why']}; labelled with the corrected "
                             "camera")
        elif result["verdict"] == "fail" and model:
            entry.update(acceptance=acceptance, why=f"the check failed: {size}; correction {acceptance['why']}; "
                                                    "labelled with the camera as recorded")
        elif result["verdict"] == "pass":
            entry["why"] = f"the check passed: {size}; labelled with the camera as recorded"
        else:
            entry["why"] = f"{result.get('reason') or 'the check failed'}; labelled with the camera as recorded"
        decided[source] = entry
    return [replace(s, camera=replaced.get(camera_source(s), s.camera)) for s in sweeps], decided


def apply_time_offset(sweeps: Sequence[Sweep], config: CollectConfig) -> tuple[list[Sweep], dict]:
    """``collect --time-offset``: the sweeps with every frame's joints read at its stamp + the offset (given, or
    estimated over the arm and object sweeps with ``"auto"``), and what was done (report.json ``time_offset``)."""
    stamped = [s for s in sweeps if has_stamps(s)]
    report: dict = {"mode": "auto" if config.time_offset == "auto" else "given", "sweeps_shifted": []}
    offset = 0.0 if config.time_offset == "auto" else float(config.time_offset)
    if config.time_offset == "auto":
        found = estimate_sweeps_time_offset([s for s in stamped if s.kind != "background"], config)
        if isinstance(found, str):
            report["why"] = found
        else:
            offset = found.offset_s
            report.update(frames=found.frames, iou_by_offset={f"{k:+.3f}": v for k, v in found.iou_by_offset.items()},
                          gain=found.gain)
            report["why"] = (f"mean silhouette IoU {found.iou_by_offset[round(offset, 6)]:.4f} at {offset * 1000:+.0f} "
                             f"ms against {found.iou_by_offset[0.0]:.4f} at 0 over {found.frames} frames")
    report["offset_s"] = offset
    if offset == 0:
        return list(sweeps), report
    report["sweeps_shifted"] = [s.name for s in stamped]
    return [shift_frames(s, offset) for s in sweeps], report


def estimate_sweeps_time_offset(sweeps: Sequence[Sweep], config: CollectConfig) -> TimeOffset | str:
    """``TimeOffset`` over up to ``time_search.max_frames`` frames spread over ``sweeps`` (one robot), or why none."""
    if not sweeps:
        return "no arm or object sweep with increasing stamps"
    robot, volumes = robot_and_volumes(sweeps[0].robot.urdf, config.foreground)
    mesh = worker_mesh(robot)
    if mesh is None:
        return f"{robot.urdf_path.name} has no visual meshes to align with"
    candidates = [(s, f) for s in sweeps for f in s.frames if all(math.isfinite(v) for v in f.joints.values())]
    picks = [candidates[i] for i in np.unique(np.linspace(0, len(candidates) - 1,
                                                          min(config.time_search.max_frames,
                                                              len(candidates))).astype(int))]
    loaded = []
    for sweep, frame in picks:
        try:
            loaded.append((sweep, frame, sweep.load_depth_m(frame)))
        except InputError:
            continue

    def measured(offset_s: float) -> list:
        """The depth foreground of each sampled frame, found with the joints at its stamp + ``offset_s``."""
        samples = []
        for sweep, frame, depth_m in loaded:
            q = joints_at(sweep.frames, np.array([frame.stamp_s + offset_s]))[0]
            T_base_link = robot.forward_kinematics(robot.joint_vector(q))
            T_base_camera = robot.camera_pose(T_base_link, sweep.camera)
            foreground = segment_foreground(depth_m, T_base_link, T_base_camera, robot, volumes, sweep.camera,
                                            sweep.robot.gripper_link, sweep.kind == "object", config.foreground).mask
            if foreground.any():
                samples.append((sweep, frame, depth_m, foreground))
        return samples

    def score_against(samples: list) -> Scorer:
        def score(joints: list[dict[str, float]]) -> float:
            ious = []
            for (sweep, _, depth_m, foreground), q in zip(samples, joints):
                T_base_link = robot.forward_kinematics(robot.joint_vector(q))
                render = render_robot(mesh, T_base_link, robot.camera_pose(T_base_link, sweep.camera), sweep.camera)
                ious.append(model_residuals(foreground, render.depth_m, depth_m, config.model_check).silhouette_iou)
            return float(np.nanmean(ious)) if np.isfinite(ious).any() else 0.0
        return score

    # The foreground is found around the links posed by FK, so it leans towards the joints it was found with: each
    # further round finds it again at the last estimate's joints and searches again (as the calibration's outline
    # rounds do), until the estimate stays.
    found, offset = None, 0.0
    for _ in range(config.time_search.rounds):
        samples = measured(offset)
        if not samples:
            return "no sampled frame with the robot in the depth foreground"
        found = estimate_time_offset([f for _, f, _, _ in samples], [s.frames for s, _, _, _ in samples],
                                     score_against(samples), config.time_search)
        if found.offset_s == offset:
            break
        offset = found.offset_s
    assert found is not None  # time_search.rounds >= 1 (TimeOffsetConfig): the loop ran
    return found
