"""PLAN.json (``rslos3d.plan/1``) and PLAN.csv: a planned sweep as a robot controller and ``synth --plan`` read it.

PLAN.json: ``robot`` (``urdf``, ``gripper_link``), ``camera`` (the camera file, absolute), ``object_size_m``,
``grasp_point_gripper_m``, ``joint_names`` and ``joint_types`` (URDF order of the chain's joints; revolute and
continuous in radians, prismatic in metres), ``views`` (in path order: ``joints`` by name, ``T_base_gripper``,
``T_base_camera``, ``object_camera_m``, ``direction_gripper``, ``quality`` (``views.ViewQuality``), ``target``
(the requested direction and the IK's ``position_error_mm`` / ``direction_error_deg``, or null for a sample taken
as it is)), ``dropped`` (requested directions not planned, each with its reason), ``path`` (per motion between
consecutive views: steps checked, joint distance, a collision or null), ``config`` (``PlanConfig``), ``seconds``;
next best views also ``source`` (the output and sweep) and ``coverage``. PLAN.csv: a header of the joint names, one
row per view in path order.
"""

from __future__ import annotations

import csv
import io
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..imageio import read_json, write_json_atomic, write_text_atomic
from .planner import Plan, Planner

PLAN_FORMAT = "rslos3d.plan/1"


def plan_document(plan: Plan, planner: Planner, source: dict | None = None) -> dict:
    """PLAN.json's content (see the module docstring)."""
    robot = planner.robot.robot
    names = list(robot.joint_names)

    def rounded(values: np.ndarray, digits: int = 6) -> list:
        return np.round(np.asarray(values, float), digits).tolist()

    views = []
    for view in plan.views:
        target = None
        if view.target_direction_gripper is not None:
            assert view.position_error_m is not None and view.direction_error_deg is not None
            target = {"direction_gripper": rounded(view.target_direction_gripper),
                      "position_error_mm": round(view.position_error_m * 1000, 4),
                      "direction_error_deg": round(view.direction_error_deg, 4)}
        entry: dict[str, object] = {
            "joints": dict(zip(names, rounded(view.joints, 8))), "T_base_gripper": rounded(view.T_base_gripper),
            "T_base_camera": rounded(view.T_base_camera), "object_camera_m": rounded(view.object_camera_m),
            "direction_gripper": rounded(view.direction_gripper), "quality": view.quality.to_dict(), "target": target}
        if view.new_surface_share is not None:
            entry["new_surface_share"] = round(view.new_surface_share, 4)
        views.append(entry)
    document = {
        "format": PLAN_FORMAT,
        "robot": {"urdf": str(robot.urdf_path), "gripper_link": planner.robot.gripper_link},
        "camera": planner.robot.camera.source,
        "object_size_m": planner.config.object_size_m,
        "grasp_point_gripper_m": rounded(planner.robot.grasp_point_gripper_m),
        "joint_names": names,
        "joint_types": {name: robot.joint_types.get(name) for name in names},
        "views": views,
        "dropped": [{"direction_gripper": rounded(d.direction_gripper), "reason": d.reason} for d in plan.dropped],
        "path": [asdict(step) for step in plan.path],
        "feasible_samples": plan.feasible_samples,
        "rejected_samples": plan.rejected_samples,
        "config": asdict(planner.config),
        "seconds": round(plan.seconds, 2),
    }
    if source is not None:
        document["source"] = source
    if plan.coverage is not None:
        document["coverage"] = plan.coverage
    return document


def write_plan(path: str | Path, document: dict) -> tuple[Path, Path]:
    """Writes PLAN.json at ``path`` and PLAN.csv beside it (atomically); returns both paths."""
    path = Path(path)
    write_json_atomic(path, document)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(document["joint_names"])
    for view in document["views"]:
        writer.writerow([repr(float(view["joints"][name])) for name in document["joint_names"]])
    csv_path = path.with_suffix(".csv")
    write_text_atomic(csv_path, buffer.getvalue())
    return path, csv_path


def read_plan(path: str | Path) -> dict:
    """A PLAN.json, checked: ``InputError`` naming the file and field where it is not one."""
    data = read_json(path)
    if not isinstance(data, dict) or data.get("format") != PLAN_FORMAT:
        raise InputError(path, "format", PLAN_FORMAT, data.get("format") if isinstance(data, dict) else None)
    for key in ("robot", "camera", "joint_names", "views"):
        if key not in data:
            raise InputError(path, key, "present in a plan", "missing")
    if not isinstance(data["views"], list) or not data["views"]:
        raise InputError(path, "views", "a list of at least one view", data["views"])
    for i, view in enumerate(data["views"]):
        joints = view.get("joints") if isinstance(view, dict) else None
        if not isinstance(joints, dict) or not all(isinstance(v, (int, float)) for v in joints.values()):
            raise InputError(path, f"views[{i}].joints", "an object of joint name -> number", joints)
    return data
