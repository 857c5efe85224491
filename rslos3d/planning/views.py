"""A view's geometric quality: what a planned configuration shows of the held object, before anything is recorded.

The object is its bounding sphere (``PlanConfig.object_size_m``) at the grasp point. Its disc in the image (radius
``f r / z``) must lie inside the image (``image_margin_px``), be large enough (``min_object_px`` at 640 px) and lie
within the distance band. The robot's meshes are ray cast into the disc's box at ``score_width_px``: a disc pixel
whose link lies nearer than the sphere's front hides the object (``occluded_share``); one whose link lies beyond the
sphere's centre has the object in front of that link (``in_front_share``: labels fail there, the object has no
static background behind it: the palm right behind it counts, as it does in the labels); disc pixels without a
link are background (``background_share``; a link between the front and the centre is the hand holding it). The
score, in [0, 1]::

    score = min(1, object_px / target_object_px) ** 0.5 * (1 - occluded_share) * (1 - in_front_share)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..camera import Camera
from ..contract import REFERENCE_WIDTH_PX
from ..robot_render import RobotMesh, render_robot
from .config import PlanConfig
from .kinematics import Views


@dataclass(frozen=True)
class ViewQuality:
    """One view's geometry and score (see the module docstring); ``reason``: why it is not a usable view (None: it
    is)."""

    object_px: float
    """The object's disc area, px at 640 wide."""
    distance_m: float
    occluded_share: float
    in_front_share: float
    background_share: float
    score: float
    reason: str | None = None

    def to_dict(self) -> dict:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in asdict(self).items()}


def scoring_camera(camera: Camera, config: PlanConfig) -> Camera:
    """``camera`` at ``config.score_width_px`` wide (its aspect kept): where views are rendered and scored."""
    width = config.score_width_px
    return camera.resized(width, max(1, round(camera.height * width / camera.width)))


def disc(views: Views, camera: Camera, radius_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, v) (B, 2) px of the object's centre, its disc radius (B,) px in ``camera`` and its depth (B,) m."""
    p = views.object_camera_m
    z = np.maximum(p[:, 2], 1e-6)
    uv = np.stack([camera.K[0, 0] * p[:, 0] / z + camera.K[0, 2], camera.K[1, 1] * p[:, 1] / z + camera.K[1, 2]],
                  axis=1)
    return uv, camera.K[0, 0] * radius_m / z, p[:, 2]


def quick_reasons(views: Views, camera: Camera, config: PlanConfig) -> list[str | None]:
    """Per configuration, why its view is unusable from geometry alone (behind the camera, outside the image or the
    distance band, too small), or None: the checks before any collision test or render."""
    uv, radius_px, z = disc(views, camera, config.object_size_m / 2)
    scale = REFERENCE_WIDTH_PX / camera.width
    margin = config.image_margin_px / scale
    near, far = config.distance_m
    reasons: list[str | None] = []
    for (u, v), r, depth, distance in zip(uv, radius_px, z, views.distance_m):
        if depth <= 0:
            reasons.append("the object is behind the camera")
        elif not (near <= distance <= far):
            reasons.append(f"the object is {distance:.2f} m from the camera, outside [{near:g}, {far:g}] m")
        elif u - r < margin or v - r < margin or u + r > camera.width - margin or v + r > camera.height - margin:
            reasons.append("the object leaves the image")
        elif np.pi * (r * scale) ** 2 < config.min_object_px:
            reasons.append(f"the object is {np.pi * (r * scale) ** 2:.0f} px at 640 wide, under "
                           f"{config.min_object_px:g}")
        else:
            reasons.append(None)
    return reasons


def view_quality(views: Views, b: int, mesh: RobotMesh | None, camera: Camera, config: PlanConfig) -> ViewQuality:
    """The quality of configuration ``b`` of ``views`` (rendered at ``config.score_width_px``)."""
    low = scoring_camera(camera, config)
    radius_m = config.object_size_m / 2
    one = Views(views.object_camera_m[b:b + 1], views.direction_gripper[b:b + 1], views.T_base_gripper[b:b + 1],
                views.T_base_camera[b:b + 1], {k: v[b:b + 1] for k, v in views.T_base_link.items()})
    reason = quick_reasons(one, camera, config)[0]
    (u, v), r, z = (x[0] for x in disc(one, low, radius_m))
    scale = REFERENCE_WIDTH_PX / low.width
    object_px = float(np.pi * (r * scale) ** 2)
    distance = float(one.distance_m[0])
    if reason is not None:
        return ViewQuality(object_px, distance, 0.0, 0.0, 0.0, 0.0, reason)
    v0, v1 = max(0, int(np.floor(v - r))), min(low.height, int(np.ceil(v + r)) + 1)
    u0, u1 = max(0, int(np.floor(u - r))), min(low.width, int(np.ceil(u + r)) + 1)
    vv, uu = np.mgrid[v0:v1, u0:u1]
    inside = (uu + 0.5 - u) ** 2 + (vv + 0.5 - v) ** 2 <= r ** 2
    if not inside.any():
        inside[min(max(int(v) - v0, 0), v1 - v0 - 1), min(max(int(u) - u0, 0), u1 - u0 - 1)] = True
    occluded = in_front = 0.0
    background = 1.0
    if mesh is not None:
        render = render_robot(mesh, {k: t[b] for k, t in views.T_base_link.items()}, views.T_base_camera[b], low,
                              within=(v0, v1, u0, u1))
        depth = render.depth_m[v0:v1, u0:u1][inside]
        hit = np.isfinite(depth)
        occluded = float(np.mean(hit & (depth < z - radius_m)))
        in_front = float(np.mean(hit & (depth > z)))  # behind the object's centre: the palm behind it counts
        background = float(np.mean(~hit))  # the rest: the hand holding it, within the sphere's depth
    score = min(1.0, object_px / config.target_object_px) ** 0.5 * (1 - occluded) * (1 - in_front)
    reason = None
    if occluded > config.max_occluded_share:
        reason = f"links hide {occluded:.0%} of the object"
    elif in_front > config.max_in_front_share:
        reason = f"{in_front:.0%} of the object lies in front of the robot's links"
    return ViewQuality(object_px, distance, occluded, in_front, background, score, reason)
