"""``SynthProfile``: how the synthetic robot presents its gripper — which joints a sweep moves, the grasp, the camera.

The demo robot ships a profile (``data/robots/demo_hsr/synth_profile.json``); for any other
URDF one is derived from the kinematic tree (gripper link, fingers, the last three revolute
joints as sweep joints, mid-range presentation pose, a camera on a stand) and any field can be
overridden by a JSON file with the same keys.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..imageio import read_json
from ..robot import RobotModel
from ..transforms import apply_T, inv_T

GRIPPER_NAME_HINTS = ("hand_palm_link", "gripper_link", "hand", "gripper", "tool0", "ee_link", "flange", "link_ee")
GRASP_NAME_HINTS = ("grasp", "tcp", "fingertip")


@dataclass(frozen=True)
class SynthProfile:
    """What a synthetic sweep does with a robot. Lengths in metres, angles in radians, frames named.

    Attributes:
        gripper_link: the link that holds objects (written to sweep.json).
        grasp_point_gripper_m: (3,) point between the closed fingertips, gripper frame.
        approach_axis_gripper: (3,) unit vector from palm towards the fingertips, gripper frame.
        closing_axis_gripper: (3,) unit vector the fingers close along, gripper frame.
        finger_joints: prismatic finger joints driven by the grasp (mimic joints follow).
        finger_gap_at_zero_m: gap between the finger pads with finger joints at 0.
        finger_length_m: how deep an object may sit between the fingers.
        sweep_joints: joints permuted over a grid (the paper's wrist sweep).
        sweep_ranges: optional (lower, upper) per sweep joint; default the URDF limits.
        homes: presentation poses for the other joints, one per sweep variant (cycled).
        stow: joint values that take the arm out of the camera's view (background sweeps).
        camera: 'mount' to use the camera file's mount (a head camera), 'stand' for a fixed
            camera on a stand looking at the gripper's workspace.
        stand_distance_m, stand_azimuth_rad, stand_elevation_rad: the stand camera's placement
            relative to the mean grasp point, base frame.
    """

    gripper_link: str
    grasp_point_gripper_m: tuple[float, float, float]
    approach_axis_gripper: tuple[float, float, float] = (0.0, 0.0, 1.0)
    closing_axis_gripper: tuple[float, float, float] = (0.0, 1.0, 0.0)
    finger_joints: tuple[str, ...] = ()
    finger_gap_at_zero_m: float = 0.0
    finger_length_m: float = 0.05
    sweep_joints: tuple[str, ...] = ()
    sweep_ranges: dict[str, tuple[float, float]] = field(default_factory=dict)
    homes: tuple[dict[str, float], ...] = ({},)
    stow: dict[str, float] = field(default_factory=dict)
    camera: str = "stand"
    stand_distance_m: float = 0.9
    stand_azimuth_rad: float = 0.6
    stand_elevation_rad: float = 0.35

    def validate(self, robot: RobotModel, source: str | None) -> SynthProfile:
        """Checks every joint and link name against ``robot``; raises ``InputError`` naming ``source``."""
        if self.gripper_link not in robot.link_names:
            raise InputError(source, "gripper_link", f"a link of {robot.urdf_path.name}", self.gripper_link)
        names = list(self.finger_joints) + list(self.sweep_joints) + list(self.sweep_ranges) + list(self.stow)
        for home in self.homes:
            names += list(home)
        for name in names:
            if name not in robot.joint_names:
                raise InputError(source, "joints", f"movable joints of {robot.urdf_path.name}", name)
        if self.camera not in ("mount", "stand"):
            raise InputError(source, "camera", "'mount' or 'stand'", self.camera)
        if not self.sweep_joints:
            raise InputError(source, "sweep_joints", "at least one joint to sweep", "none")
        return self


def read_profile(path: str | Path, robot: RobotModel, base: SynthProfile | None = None) -> SynthProfile:
    """A profile from JSON; keys not given come from ``base`` (the derived profile)."""
    path = Path(path)
    data = read_json(path)
    known = {f.name for f in fields(SynthProfile)}
    if not isinstance(data, dict):
        raise InputError(path, None, "a JSON object of profile fields", type(data).__name__)
    unknown = set(data) - known - {"format", "comment"}
    if unknown:
        raise InputError(path, sorted(unknown)[0], f"one of {sorted(known)}", "an unknown key")
    values = {}
    for key, value in data.items():
        if key in ("format", "comment"):
            continue
        if key == "homes":
            value = tuple(dict(h) for h in value)
        elif key == "sweep_ranges":
            value = {k: tuple(v) for k, v in value.items()}
        elif isinstance(value, list):
            value = tuple(value)
        values[key] = value
    profile = replace(base, **values) if base is not None else SynthProfile(**values)
    return profile.validate(robot, str(path))


def derive_profile(robot: RobotModel) -> SynthProfile:
    """A profile for any arm URDF, from its kinematic tree alone (see module docstring)."""
    gripper = _find_gripper(robot)
    below = robot.descendants(gripper)
    q0 = np.zeros(len(robot.joint_names))
    fk = robot.forward_kinematics(q0)
    T_gripper_base = inv_T(fk[gripper])
    mimic_names = {m.name for m in robot.mimics}
    finger_joints = [j for j in robot.moving_joints_below(gripper) if robot.joint_types.get(j) == "prismatic"]
    grasp_links = [link for link in below if any(h in link.lower() for h in GRASP_NAME_HINTS)]
    finger_links = [robot.joint_child(j) for j in finger_joints]
    if grasp_links:
        grasp = apply_T(T_gripper_base, fk[grasp_links[0]][:3, 3])
    elif finger_links:
        grasp = apply_T(T_gripper_base, np.mean([fk[link][:3, 3] for link in finger_links], axis=0)) + [0, 0, 0.04]
    else:
        grasp = np.array([0.0, 0.0, 0.08])
    approach = grasp / np.linalg.norm(grasp) if np.linalg.norm(grasp) > 1e-6 else np.array([0.0, 0.0, 1.0])
    closing = np.array([0.0, 1.0, 0.0])
    if finger_joints:
        axis_base = fk[robot.joint_child(finger_joints[0])][:3, :3] @ robot.joint_axis(finger_joints[0])
        closing = T_gripper_base[:3, :3] @ axis_base
    arm_joints = robot.moving_joints_above(gripper)
    arm_chain = [j for j in arm_joints if robot.joint_types.get(j) in ("revolute", "continuous")]
    sweep = tuple(arm_chain[-3:])
    home = {}
    for name in arm_joints:
        if name in sweep:
            continue
        i = robot.joint_names.index(name)
        lower, upper = robot.joint_lower[i], robot.joint_upper[i]
        home[name] = 0.0 if not (np.isfinite(lower) and np.isfinite(upper)) else float((lower + upper) / 2)
    stow = dict(home)
    if arm_joints:
        first = arm_joints[0]
        i = robot.joint_names.index(first)
        # Turn the arm's first joint away from the camera (the stand looks at the front).
        stow[first] = float(np.clip(np.pi, robot.joint_lower[i], robot.joint_upper[i]))
    return SynthProfile(
        gripper_link=gripper,
        grasp_point_gripper_m=tuple(float(x) for x in grasp),
        approach_axis_gripper=tuple(float(x) for x in approach),
        closing_axis_gripper=tuple(float(x) for x in closing / np.linalg.norm(closing)),
        finger_joints=tuple(j for j in finger_joints if j not in mimic_names),
        finger_gap_at_zero_m=0.0,
        finger_length_m=0.05,
        sweep_joints=sweep,
        homes=(home,),
        stow=stow,
        camera="stand",
    ).validate(robot, str(robot.urdf_path))


def profile_for(robot: RobotModel, profile_path: str | Path | None = None) -> SynthProfile:
    """The robot's profile: ``profile_path`` if given, else ``synth_profile.json`` beside the URDF, else derived."""
    derived = derive_profile(robot)
    if profile_path is None:
        beside = robot.urdf_path.parent / "synth_profile.json"
        profile_path = beside if beside.is_file() else None
    return derived if profile_path is None else read_profile(profile_path, robot, derived)


def profile_to_json(profile: SynthProfile) -> str:
    """The profile as JSON (for the dataset's record of how it was made)."""
    data = {f.name: getattr(profile, f.name) for f in fields(SynthProfile)}
    return json.dumps(data, indent=2)


def _find_gripper(robot: RobotModel) -> str:
    for hint in GRIPPER_NAME_HINTS:
        for link in robot.link_names:
            if link == hint:
                return link
    for hint in GRIPPER_NAME_HINTS:
        for link in robot.link_names:
            if hint in link.lower() and "finger" not in link.lower():
                return link
    # The deepest link of the tree.
    return max(robot.link_names, key=lambda link: len(robot.chain_to(link)))
