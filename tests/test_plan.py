"""The sweep planner (``rslos3d.plan``): the view IK on the three robots, what a view must not be (behind the hand,
outside the limits, colliding), PLAN.json / PLAN.csv, ``synth --plan``, the next best views."""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import numpy as np
import pytest

from rslos3d.camera import Camera, read_camera
from rslos3d.plan import main as plan_main
from rslos3d.planning.collision import Box
from rslos3d.planning.config import PlanConfig
from rslos3d.planning.coverage import hull_surface, next_best_views
from rslos3d.planning.kinematics import PlanRobot
from rslos3d.planning.planner import make_planner, plan_sweep
from rslos3d.planning.views import view_quality
from rslos3d.resources import DEMO_CAMERA, DEMO_ROBOT_URDF
from rslos3d.robot import RobotModel
from rslos3d.synth.profile import profile_for
from rslos3d.transforms import look_at

SMALL = PlanConfig(views=6, candidates=800)
"""A quick plan: fewer samples and views than the default."""


def _stand_camera(robot: RobotModel, gripper: str, grasp: np.ndarray) -> Camera:
    """A 640x480 camera on a stand 1 m in front of the robot's gripper at its zero configuration, looking at it."""
    T = robot.forward_kinematics(robot.joint_vector({}))[gripper]
    target = T[:3, :3] @ grasp + T[:3, 3]
    eye = target + np.array([1.0, 0.3, 0.4])
    return Camera(640, 480, np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]]),
                  mount_link=robot.root_link, T_link_camera=look_at(eye, target))


def _plan_robot(name: str, shared_assets=None) -> PlanRobot:
    if name == "demo":
        robot = RobotModel(DEMO_ROBOT_URDF)
        profile = profile_for(robot)
        return PlanRobot.of(robot, read_camera(DEMO_CAMERA), profile.gripper_link,
                            np.array(profile.grasp_point_gripper_m))
    urdf = shared_assets / "robots" / ("panda/panda.urdf" if name == "panda" else "lbr_med7/med7.urdf")
    robot = RobotModel(urdf)
    profile = profile_for(robot)
    grasp = np.array(profile.grasp_point_gripper_m)
    return PlanRobot.of(robot, _stand_camera(robot, profile.gripper_link, grasp), profile.gripper_link, grasp)


@pytest.fixture(scope="module")
def demo_planner():
    return make_planner(_plan_robot("demo"), SMALL)


@pytest.fixture(scope="module")
def demo_plan(demo_planner):
    return plan_sweep(demo_planner)


# --------------------------------------------------------------------------------------------------- the IK
@pytest.mark.parametrize("name", ["demo", "panda", "med7"])
def test_the_view_ik_reaches_views_of_known_configurations_from_elsewhere(name, shared_assets):
    """Targets: the views of 12 random configurations; seeds 0.25 rad away on every joint: FK of each solution puts
    the object within 1 mm and 0.5 deg of its target, inside the joint limits."""
    robot = _plan_robot(name, shared_assets)
    rng = np.random.default_rng(3)
    truth = robot.sample(12, rng)
    views = robot.views(truth)
    seeds = truth.copy()
    seeds[:, robot.index] = np.clip(seeds[:, robot.index] + rng.choice([-0.25, 0.25], (12, len(robot.index))),
                                    robot.lower[robot.index], robot.upper[robot.index])
    q, position_error, direction_error = robot.solve(seeds, views.object_camera_m, views.direction_gripper,
                                                     PlanConfig())
    reached = robot.views(q)
    assert np.abs(np.linalg.norm(reached.object_camera_m - views.object_camera_m, axis=1) - position_error).max() < 1e-9
    assert (position_error <= 0.001).all(), position_error
    assert (direction_error <= 0.5).all(), direction_error
    assert all(not robot.robot.joints_outside_limits(c) for c in q)


def test_a_target_out_of_reach_is_not_moved_but_reported_with_its_residual():
    robot = _plan_robot("demo")
    seeds = robot.sample(1, np.random.default_rng(0))
    q, position_error, _ = robot.solve(seeds, np.array([[0.0, 0.0, 6.0]]), robot.views(seeds).direction_gripper,
                                       PlanConfig())
    assert position_error[0] > 1.0  # 6 m from the head camera is beyond the arm: the error says so
    planner = make_planner(robot, replace(SMALL, distance_m=(4.0, 6.0)))
    plan = plan_sweep(planner)
    assert plan.views == () and len(plan.dropped) == SMALL.views * SMALL.targets_per_view
    assert {d.kind for d in plan.dropped} == {"out of reach"}


# ------------------------------------------------------------------------------------------- planned views
def test_every_planned_view_keeps_the_limits_the_object_in_view_and_is_collision_free(demo_planner, demo_plan):
    assert len(demo_plan.views) == SMALL.views
    robot = demo_planner.robot
    for view in demo_plan.views:
        assert not robot.robot.joints_outside_limits(view.joints)
        assert view.quality.reason is None
        assert view.quality.in_front_share <= SMALL.max_in_front_share
        assert SMALL.distance_m[0] <= view.quality.distance_m <= SMALL.distance_m[1]
        views = robot.views(view.joints[None])
        assert demo_planner.collision(views, 0) is None
        np.testing.assert_allclose(views.T_base_gripper[0], view.T_base_gripper, atol=1e-9)
        if view.target_direction_gripper is not None:  # reached by the IK: within its tolerances
            assert view.position_error_m <= 0.001 and view.direction_error_deg <= 0.5
    assert all(step.collision is None for step in demo_plan.path)
    directions = np.stack([v.direction_gripper for v in demo_plan.views])
    assert np.linalg.norm(directions.mean(axis=0)) < 0.8  # spread, not one side


def test_a_view_with_the_object_behind_the_hand_is_rejected(demo_planner, demo_plan):
    """The same configuration with the object put 12 cm further along the line of sight (behind the gripper, seen
    through it): its view is refused with the links that hide it."""
    view = max(demo_plan.views, key=lambda v: v.quality.score)
    robot = demo_planner.robot
    hidden = replace(robot, grasp_point_gripper_m=robot.grasp_point_gripper_m - 0.12 * view.direction_gripper)
    planner = replace(demo_planner, robot=hidden)
    views = hidden.views(view.joints[None])
    quality = view_quality(views, 0, planner.mesh, hidden.camera, planner.config)
    assert quality.reason is not None and quality.reason.startswith("links hide"), quality


def test_self_collisions_and_scene_boxes_are_found(demo_planner):
    robot = demo_planner.robot
    samples = robot.sample(300, np.random.default_rng(5))
    views = robot.views(samples)
    reasons = [demo_planner.collision(views, b) for b in range(len(samples))]
    assert any(r and r.startswith("self-collision") for r in reasons)
    assert any(r is None for r in reasons)
    free = reasons.index(None)
    T_base_box = np.eye(4)
    T_base_box[:3, 3] = demo_planner.held(views, free)[0]  # a box where the held object is
    boxed = replace(demo_planner, boxes=(Box("table", T_base_box, np.array([0.05, 0.05, 0.05])),))
    reason = boxed.collision(views, free)
    assert reason is not None and reason.endswith("hits table"), reason


# ------------------------------------------------------------------------------------------ files and synth
def test_plan_writes_json_and_a_csv_of_the_joints_and_synth_renders_its_poses(tiny_dataset, tmp_path):
    from rslos3d.sweep import read_sweep
    from rslos3d.synth.__main__ import main as synth_main

    plan_path = tmp_path / "plan.json"
    assert plan_main([str(tiny_dataset(4)), "--views", "5", "--candidates", "800", "--out", str(plan_path)]) == 0
    plan = json.loads(plan_path.read_text())
    assert plan["format"] == "rslos3d.plan/1" and len(plan["views"]) == 5
    with open(plan_path.with_suffix(".csv"), newline="") as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == plan["joint_names"]
    for row, view in zip(rows[1:], plan["views"]):
        assert [float(x) for x in row] == [view["joints"][name] for name in rows[0]]
    assert len(rows) == 6 and all(t in ("revolute", "prismatic", "continuous") for t in plan["joint_types"].values())

    dataset = tmp_path / "planned"
    assert synth_main(["--out", str(dataset), "--plan", str(plan_path), "--objects", "mug", "--frames", "3",
                       "--arm-sweeps", "1", "--background-frames", "1", "--size", "160x120"]) == 0
    sweep = read_sweep(dataset / "sweeps" / "object_mug")
    robot = RobotModel(sweep.robot.urdf)
    assert len(sweep.frames) == 5 and sweep.extra["plan"]["views"] == 5
    for frame, view in zip(sweep.frames, plan["views"]):
        T = robot.forward_kinematics(robot.joint_vector(frame.joints))[sweep.robot.gripper_link]
        np.testing.assert_allclose(T, view["T_base_gripper"], atol=1e-6)
        moving = [j for j in plan["joint_names"] if "finger" not in j]
        assert all(abs(frame.joints[j] - view["joints"][j]) < 1e-9 for j in moving)


def test_plan_refuses_a_urdf_without_a_camera(tmp_path, capsys):
    assert plan_main([str(DEMO_ROBOT_URDF), "--out", str(tmp_path / "p.json")]) == 2
    assert "--camera" in capsys.readouterr().err and not (tmp_path / "p.json").exists()


# --------------------------------------------------------------------------------------------- next best views
def test_next_best_views_observe_what_the_recorded_views_did_not(demo_planner, demo_plan):
    """A ball's hull seen by two recorded views; the next 3 views add to the observed share, each something new."""
    rng = np.random.default_rng(0)
    ball = rng.normal(size=(400, 3))
    ball = 0.04 * ball / np.linalg.norm(ball, axis=1, keepdims=True) + demo_planner.robot.grasp_point_gripper_m
    points, normals, scene = hull_surface(ball, 600)
    recorded = np.stack([v.joints for v in demo_plan.views[:2]])
    plan = next_best_views(replace(demo_planner, config=replace(SMALL, views=3)), recorded, points, normals, scene, 3)
    assert plan.coverage["observed_after"] > plan.coverage["observed_before"]
    assert all(v.new_surface_share > 0 for v in plan.views) and len(plan.views) >= 1
