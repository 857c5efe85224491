"""``plan_sweep``: N views of the held object, spread over the viewing directions the robot can reach; and
``next_best_views``: the K views that see most of what an output's sweep never saw.

``plan_sweep``:

1. ``candidates`` configurations sampled within the joint limits; the view geometry of each from one batched FK;
   those whose object lies outside the image or the distance band, or is too small, go (``views.quick_reasons``).
2. The rest are checked for collisions (``collision``) and rendered (``views.view_quality``): the feasible samples.
3. ``targets_per_view * N`` viewing directions, spread evenly on the sphere (Fibonacci), are requested. Each is
   seeded from the feasible sample that looks from the nearest direction (none within ``max_seed_angle_deg``: the
   direction is dropped as out of reach), then solved by the view IK (``kinematics.PlanRobot.solve``: the object at
   the image centre at the seed's distance, seen from exactly that direction). A solution off by more than the IK
   tolerances, or that collides, or whose view fails ``view_quality``, is dropped with the reason: never moved.
4. N views are chosen among those reached: first the best scored, then each time the one furthest (in viewing
   direction) from those chosen, weighted by its score (``0.5 + 0.5 score``).
5. They are ordered for a short path (nearest neighbour in joint space, improved by 2-opt) from the first
   configuration, and each motion between consecutive views is checked for collisions every ``path_step``; one that
   collides is avoided by swapping the view after it with a later one where that frees the motions (``free_order``),
   else reported in ``Plan.path``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ..robot_render import RobotMesh
from .collision import Box, CollisionModel
from .config import PlanConfig
from .kinematics import PlanRobot, Views
from .views import ViewQuality, quick_reasons, view_quality


@dataclass(frozen=True)
class PlannedView:
    """One view of a plan: its configuration ``joints`` (n,) (``robot.joint_names`` order), poses, quality, and the
    requested target it reached (None: a feasible sample taken as it is) with the IK's errors."""

    joints: np.ndarray = field(repr=False)
    T_base_gripper: np.ndarray = field(repr=False)
    T_base_camera: np.ndarray = field(repr=False)
    object_camera_m: np.ndarray
    direction_gripper: np.ndarray
    quality: ViewQuality
    target_direction_gripper: np.ndarray | None = None
    position_error_m: float | None = None
    direction_error_deg: float | None = None
    new_surface_share: float | None = None
    """Next best views: the share of the object's surface this view observes that no earlier view did."""


@dataclass(frozen=True)
class Dropped:
    """A requested view not in the plan: its direction (gripper frame) and why."""

    direction_gripper: np.ndarray
    reason: str

    @property
    def kind(self) -> str:
        return reason_kind(self.reason)


def reason_kind(reason: str) -> str:
    """A reason's class, for counts: out of reach, not reachable (IK), hidden by links, in front of links,
    self-collision, a collision with the object or the scene, joint limits, and the geometry's reasons (behind the
    camera, outside the distance band or the image, too small)."""
    for words, kind in (("out of reach", "out of reach"), ("not reachable", "not reachable (IK)"),
                        ("links hide", "hidden by links"), ("in front of the robot", "in front of links"),
                        ("self-collision", "self-collision"), ("hits", "collision (object or scene)"),
                        ("joint limits", "joint limits"), ("behind the camera", "behind the camera"),
                        ("outside [", "outside the distance band"), ("leaves the image", "outside the image"),
                        ("px at 640", "too small")):
        if words in reason:
            return kind
    return reason.split(":")[0]


@dataclass(frozen=True)
class PathStep:
    """The motion from view ``start`` to view ``end`` (indices into the ordered views): ``steps`` configurations
    checked, ``joint_distance`` (rad or m, summed over the joints), ``collision`` (why, or None)."""

    start: int
    end: int
    steps: int
    joint_distance: float
    collision: str | None


@dataclass(frozen=True)
class Plan:
    views: tuple[PlannedView, ...]
    dropped: tuple[Dropped, ...]
    path: tuple[PathStep, ...]
    feasible_samples: int
    seconds: float
    coverage: dict | None = None
    """Next best views: the observed share of the model's surface before and after them."""
    rejected_samples: dict[str, int] | None = None
    """Why the sampled configurations that are not feasible are not, by kind (``Dropped.kind``), most first."""


@dataclass(frozen=True, eq=False)
class Planner:
    """What planning needs once per robot: ``robot``, its meshes (None: no visual geometry, nothing rendered or
    checked for collisions), the collision model, the scene, the config."""

    robot: PlanRobot
    mesh: RobotMesh | None
    collisions: CollisionModel | None
    boxes: tuple[Box, ...]
    config: PlanConfig

    def held(self, views: Views, b: int) -> tuple[np.ndarray, float]:
        T = views.T_base_gripper[b]
        return T[:3, :3] @ self.robot.grasp_point_gripper_m + T[:3, 3], self.config.object_size_m / 2

    def collision(self, views: Views, b: int) -> str | None:
        if self.collisions is None:
            return None
        return self.collisions.check({k: t[b] for k, t in views.T_base_link.items()}, self.held(views, b), self.boxes)

    def assess(self, q: np.ndarray) -> tuple[Views, list[ViewQuality | None], list[str | None]]:
        """Configurations (B, n): their views, quality (None where the geometry alone fails) and why each is not
        usable (None: usable)."""
        views = self.robot.views(q)
        quick = quick_reasons(views, self.robot.camera, self.config)
        qualities: list[ViewQuality | None] = []
        reasons: list[str | None] = []
        for b, reason in enumerate(quick):
            if reason is None:
                reason = self.collision(views, b)
            quality = None
            if reason is None:
                quality = view_quality(views, b, self.mesh, self.robot.camera, self.config)
                reason = quality.reason
            qualities.append(quality)
            reasons.append(reason)
        return views, qualities, reasons

    def feasible(self, rng: np.random.Generator, rejected: dict[str, int] | None = None
                 ) -> tuple[np.ndarray, Views, list[ViewQuality]]:
        """The feasible samples: configurations (F, n), their views and qualities; ``rejected`` counts why the others
        are not (by ``Dropped.kind``)."""
        q = self.robot.sample(self.config.candidates, rng)
        views, qualities, reasons = self.assess(q)
        keep = [b for b, reason in enumerate(reasons) if reason is None]
        if rejected is not None:
            for reason in reasons:
                if reason is not None:
                    kind = reason_kind(reason)
                    rejected[kind] = rejected.get(kind, 0) + 1
        return q[keep], _take(views, keep), [qualities[b] for b in keep]  # type: ignore[misc]

    def reach(self, seeds: np.ndarray, seed_views: Views, directions: np.ndarray
              ) -> tuple[list[PlannedView], list[Dropped]]:
        """The view IK for each requested direction (gripper frame) from its seed: the views reached and those
        dropped, with the reason."""
        config = self.config
        targets_camera = np.zeros((len(seeds), 3))
        targets_camera[:, 2] = np.clip(seed_views.distance_m, *config.distance_m)  # the image centre, its distance
        q, position_error, direction_error = self.robot.solve(seeds, targets_camera, directions, config)
        views, qualities, reasons = self.assess(q)
        reached: list[PlannedView] = []
        dropped: list[Dropped] = []
        for b in range(len(q)):
            reason: str | None
            if position_error[b] > config.ik_position_tolerance_m or direction_error[b] > \
                    config.ik_direction_tolerance_deg:
                reason = (f"not reachable: the nearest configuration found leaves the object "
                          f"{position_error[b] * 1000:.1f} mm and {direction_error[b]:.2f} deg off its target")
            elif self.robot.robot.joints_outside_limits(q[b]):
                reason = f"outside joint limits: {', '.join(self.robot.robot.joints_outside_limits(q[b]))}"
            else:
                reason = reasons[b]
            if reason is not None:
                dropped.append(Dropped(directions[b], reason))
                continue
            quality = qualities[b]
            assert quality is not None
            reached.append(PlannedView(q[b], views.T_base_gripper[b], views.T_base_camera[b],
                                       views.object_camera_m[b], views.direction_gripper[b], quality, directions[b],
                                       float(position_error[b]), float(direction_error[b])))
        return reached, dropped

    def path(self, ordered: Sequence[PlannedView]) -> tuple[PathStep, ...]:
        """Each motion between consecutive views, checked every ``path_step`` (the held object included)."""
        return tuple(replace(self.motion(ordered[i], ordered[i + 1]), start=i, end=i + 1)
                     for i in range(len(ordered) - 1))

    def motion(self, a_view: PlannedView, b_view: PlannedView) -> PathStep:
        """The straight joint-space motion from one view to another, checked every ``path_step``."""
        a, b = a_view.joints, b_view.joints
        count = max(2, int(np.ceil(np.abs(b - a).max() / self.config.path_step)) + 1)
        q = a[None] + np.linspace(0.0, 1.0, count)[:, None] * (b - a)[None]
        views = self.robot.views(q)
        collision = None
        for s in range(1, count - 1):
            collision = self.collision(views, s)
            if collision is not None:
                collision = f"{collision} at {s / (count - 1):.0%} of the way"
                break
        return PathStep(0, 1, count, float(np.abs(b - a).sum()), collision)

    def free_order(self, ordered: list[PlannedView]) -> list[PlannedView]:
        """``ordered`` with each motion that collides replaced where another order avoids it: the view after it is
        swapped with a later one whose motions in and out are free (the first found); what no swap frees stays, and
        ``path`` reports it."""
        ordered = list(ordered)
        for i in range(len(ordered) - 1):
            if self.motion(ordered[i], ordered[i + 1]).collision is None:
                continue
            for j in range(i + 2, len(ordered)):
                trial = ordered[:i + 1] + [ordered[j]] + ordered[i + 2:j] + [ordered[i + 1]] + ordered[j + 1:]
                touched = {i, i + 1, j - 1, j} & set(range(len(trial) - 1))
                if all(self.motion(trial[k], trial[k + 1]).collision is None for k in sorted(touched)):
                    ordered = trial
                    break
        return ordered


def plan_sweep(planner: Planner, progress: Callable[[str], None] | None = None) -> Plan:
    """N views for ``planner``'s robot (the module docstring's steps)."""
    start = time.perf_counter()
    config = planner.config
    rng = np.random.default_rng(config.seed)
    say = progress or (lambda _: None)
    say(f"sampling {config.candidates} configurations")
    rejected: dict[str, int] = {}
    q, views, qualities = planner.feasible(rng, rejected)
    say(f"{len(q)} feasible; solving {config.targets_per_view * config.views} requested views")
    directions = fibonacci_sphere(config.targets_per_view * config.views)
    if len(q):
        reached, dropped = reach_directions(planner, q, views, directions)
    else:
        reached, dropped = [], [Dropped(d, "out of reach: no sampled configuration gives a feasible view")
                                for d in directions]
    pool = reached + [PlannedView(q[b], views.T_base_gripper[b], views.T_base_camera[b], views.object_camera_m[b],
                                  views.direction_gripper[b], qualities[b]) for b in range(len(q))]
    chosen = spread(pool, config.views)
    ordered = planner.free_order(order_for_path([pool[i] for i in chosen]))
    return Plan(tuple(ordered), tuple(dropped), planner.path(ordered), len(q), time.perf_counter() - start,
                rejected_samples=dict(sorted(rejected.items(), key=lambda kv: -kv[1])))


def reach_directions(planner: Planner, q: np.ndarray, views: Views, directions: np.ndarray
                     ) -> tuple[list[PlannedView], list[Dropped]]:
    """Each requested direction (gripper frame) seeded from the feasible sample (``q``, ``views``) looking from the
    nearest direction and solved by the view IK: (the views reached, the directions dropped with the reason)."""
    config = planner.config
    cosine = directions @ views.direction_gripper.T  # (targets, feasible)
    nearest = cosine.argmax(axis=1)
    within = cosine[np.arange(len(directions)), nearest] >= np.cos(np.radians(config.max_seed_angle_deg))
    dropped = [Dropped(directions[t], f"out of reach: no feasible configuration sees the object from within "
                                      f"{config.max_seed_angle_deg:g} deg of this direction")
               for t in np.flatnonzero(~within)]
    asked = np.flatnonzero(within)
    if not len(asked):
        return [], dropped
    reached, lost = planner.reach(q[nearest[asked]], _take(views, list(nearest[asked])), directions[asked])
    return reached, dropped + lost


def spread(pool: Sequence[PlannedView], count: int, directions: np.ndarray | None = None) -> list[int]:
    """Indices of ``count`` views of ``pool``: the best scored first, then each time the one whose viewing direction
    is furthest from those chosen, weighted by its score."""
    if not pool:
        return []
    d = np.stack([v.direction_gripper for v in pool]) if directions is None else directions
    score = np.array([v.quality.score for v in pool])
    chosen = [int(score.argmax())]
    nearest = np.arccos(np.clip(d @ d[chosen[0]], -1, 1))
    while len(chosen) < min(count, len(pool)):
        gain = nearest * (0.5 + 0.5 * score)
        gain[chosen] = -1
        best = int(gain.argmax())
        chosen.append(best)
        nearest = np.minimum(nearest, np.arccos(np.clip(d @ d[best], -1, 1)))
    return chosen


def order_for_path(views: Sequence[PlannedView]) -> list[PlannedView]:
    """``views`` in an order with a short joint-space path: nearest neighbour from the first, then 2-opt."""
    if len(views) <= 2:
        return list(views)
    q = np.stack([v.joints for v in views])
    cost = np.abs(q[:, None] - q[None]).sum(axis=2)
    order = [0]
    while len(order) < len(views):
        rest = [i for i in range(len(views)) if i not in order]
        order.append(min(rest, key=lambda i: cost[order[-1], i]))
    improved = True
    while improved:
        improved = False
        for i in range(1, len(order) - 1):
            for j in range(i + 1, len(order)):
                before = cost[order[i - 1], order[i]] + (cost[order[j], order[j + 1]] if j + 1 < len(order) else 0)
                after = cost[order[i - 1], order[j]] + (cost[order[i], order[j + 1]] if j + 1 < len(order) else 0)
                if after < before - 1e-9:
                    order[i:j + 1] = order[i:j + 1][::-1]
                    improved = True
    return [views[i] for i in order]


def fibonacci_sphere(count: int) -> np.ndarray:
    """(count, 3) unit vectors spread evenly over the sphere."""
    i = np.arange(count) + 0.5
    polar = np.arccos(1 - 2 * i / count)
    azimuth = np.pi * (1 + 5 ** 0.5) * i
    return np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)], axis=1)


def _take(views: Views, index: Sequence[int]) -> Views:
    index = list(index)
    return Views(views.object_camera_m[index], views.direction_gripper[index], views.T_base_gripper[index],
                 views.T_base_camera[index], {k: v[index] for k, v in views.T_base_link.items()})


def make_planner(robot: PlanRobot, config: PlanConfig, boxes: Sequence[Box] = ()) -> Planner:
    """The planner for ``robot``: its meshes and collision model (pairs always in contact found on random samples)."""
    from ..robot_render import robot_mesh
    from .collision import collision_model

    mesh = robot_mesh(robot.robot)
    collisions = None
    if mesh is not None:
        sample = robot.sample(config.collision_samples, np.random.default_rng(config.seed + 1))
        collisions = collision_model(robot.robot, mesh, robot.gripper_link, config, sample,
                                     robot.grasp_point_gripper_m)
    return Planner(robot, mesh, collisions, tuple(boxes), config)
