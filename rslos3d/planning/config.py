"""``PlanConfig``: what a planned view must satisfy and how the planner searches. Lengths in metres, angles in
degrees, image sizes in pixels at the contract's 640 px reference width (``contract.REFERENCE_WIDTH_PX``)."""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ConfigError, check_number


@dataclass(frozen=True)
class PlanConfig:
    """The planner's settings; none is tuned on the sweeps the benchmark reports (bench_plan's check objects)."""

    views: int = 12
    """Views to plan (the default wrist sweep's length in bench_plan)."""
    object_size_m: float = 0.10
    """Diameter of the held object's bounding sphere: its extent in the image, what it may hit (a YCB object's
    typical size; give the real one with ``--object-size``)."""
    distance_m: tuple[float, float] = (0.45, 1.3)
    """Camera-to-object distance band. Far side: real stereo labels lost a third of their quality at 1.5-2 m
    (README, far D435 sets) and were good at ~1 m (the Med7's); near side: a typical RGB-D minimum range."""
    image_margin_px: float = 8.0
    """The object's disc stays this far inside the image border (px at 640): the held region in the image."""
    min_object_px: float = 400.0
    """Fewer object pixels than this (at 640) make no useful view: 4x the predicted-quality model's small-object
    reason (``QualityConfig.small_object_px`` 100), so a planned view never earns that reason."""
    target_object_px: float = 3000.0
    """The view score's size term saturates here (px at 640)."""
    max_occluded_share: float = 0.25
    """Most of the object's disc a link may hide (the grasp's fingers always hide some)."""
    max_in_front_share: float = 0.15
    """Most of the object's disc that may lie in front of a link (a link right behind it). The predicted-quality
    model's reason to record again is 1/3 (``QualityConfig.in_front_share``); the sphere is not the object, so the
    planner keeps a margin below it (chosen on bench_plan's development objects: at 1/3, a quarter of the mug's
    planned views had a third of its true pixels in front of links)."""
    candidates: int = 3000
    """Joint configurations sampled uniformly within the limits (arm and head joints) to seed the search."""
    score_width_px: int = 160
    """Candidates are rendered (links behind or before the object) at this image width."""
    targets_per_view: int = 3
    """Viewing directions requested per planned view (spread on the sphere around the object); the views are then
    chosen among those reached."""
    max_seed_angle_deg: float = 50.0
    """A requested direction whose nearest feasible sample looks from further than this is dropped as out of reach
    (reported), not moved."""
    ik_iterations: int = 80
    ik_restarts: int = 3
    """A target the IK misses is tried again from its seed moved at random (0.5 rad / m normal) this many times."""
    ik_damping: float = 0.05
    """Damped least squares' damping far from the target (residual in metres and unit-vector components); it falls in
    proportion to the residual below 1 cm."""
    ik_position_tolerance_m: float = 0.001
    """An IK solution puts the object within this of its target in the camera frame (the issue's 1 mm)."""
    ik_direction_tolerance_deg: float = 0.5
    """... and its viewing direction within this of the requested one (the issue's 0.5 deg)."""
    collision_clearance_m: float = 0.005
    """A link's surface point nearer than this to another link's surface is a collision."""
    surface_points_per_link: int = 200
    """Points sampled on each link's surface for the collision checks."""
    collision_samples: int = 60
    always_colliding_share: float = 0.9
    """Link pairs in contact in this share of ``collision_samples`` random configurations are never checked
    (MoveIt Setup Assistant's "always in collision"), as adjacent pairs are not."""
    path_step: float = 0.05
    """The path between consecutive views is checked every this much joint motion (rad or m, the largest joint)."""
    max_incidence_deg: float = 75.0
    """A surface point counts as observed from a camera within this angle of its normal (coverage, next best
    views)."""
    nbv_incidence_weight: float = 0.25
    """Next best views: the weight of how much better a view sees the points already observed, against the points it
    observes first (one each); chosen on bench_plan's development objects."""
    coverage_points: int = 1500
    """Points sampled on an object's surface (its model's convex hull) to count coverage."""
    seed: int = 0

    def __post_init__(self) -> None:
        check_number(self, "views", self.views, 1, integer=True)
        check_number(self, "object_size_m", self.object_size_m, 0, low_open=True)
        near, far = self.distance_m
        if not (0 < near < far):
            raise ConfigError(self, "distance_m", "(near, far) metres with 0 < near < far", self.distance_m)
        for name in ("image_margin_px", "min_object_px", "collision_clearance_m", "ik_damping", "nbv_incidence_weight"):
            check_number(self, name, getattr(self, name), 0)
        for name in ("max_occluded_share", "max_in_front_share"):
            check_number(self, name, getattr(self, name), 0, 1)
        check_number(self, "ik_restarts", self.ik_restarts, 0, integer=True)
        for name in ("candidates", "score_width_px", "targets_per_view", "ik_iterations", "surface_points_per_link",
                     "collision_samples", "coverage_points"):
            check_number(self, name, getattr(self, name), 1, integer=True)
        check_number(self, "always_colliding_share", self.always_colliding_share, 0, 1, low_open=True)
        check_number(self, "path_step", self.path_step, 0, low_open=True)
        for name in ("max_seed_angle_deg", "max_incidence_deg", "ik_direction_tolerance_deg"):
            check_number(self, name, getattr(self, name), 0, 180, low_open=True)
        check_number(self, "ik_position_tolerance_m", self.ik_position_tolerance_m, 0, low_open=True)
