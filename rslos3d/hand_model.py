"""Stage: the robot's unmodelled hand (a tool, a flange adapter, a camera bracket) learned from its own arm sweeps.

A real robot's hand is rarely what its URDF says: the LBR Med7's frames show a 10 cm flange adapter the URDF does
not model. Depth finds it (it touches the arm), and subtraction then calls it the held object: it sits exactly where
objects are held, and it is rigid in the gripper frame, so pass 2's model keeps it too. The arm sweeps (nothing in the
hand) say what it is: every pixel they label robot near the hand that the URDF's render does not explain (no reading
within ``modelled_margin_m`` of it) belongs to the unmodelled hand or is noise. Fused in the gripper frame over the arm
sweeps' views (pass 2's TSDF, ``object_model.build_model``) and carved by the views that see through
it (``object_model.carve_model``), what stays is what several views agree on: the hand's unmodelled part, closed into a
solid hull a few mm wider than its readings (``solid_hull``: the tool's TSDF is patchy), a mesh in the gripper frame.
``with_hand`` appends it to the robot's meshes under the gripper link, so everything that renders the
robot (the model check, ``--arm-mask model``, pass 2's robot label, the fusion's robot test) knows it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .contract import LABEL_BACKGROUND, LABEL_OBJECT, LABEL_ROBOT
from .errors import check_number
from .fusion import FusionConfig
from .object_model import (
    ObjectModel,
    build_model,
    carve_model,
    carve_voxel,
    model_votes,
    model_voxel_m,
    pixel_footprint_m,
)
from .relabel_config import PassView, RelabelConfig
from .robot_render import RobotMesh


@dataclass(frozen=True)
class HandModelConfig:
    """How the unmodelled hand is learned from the arm sweeps (lengths in metres)."""

    enabled: bool = True
    """Learn it (``collect --no-hand-model``: the URDF's meshes as they are)."""
    modelled_margin_m: float = 0.02
    """A robot-labelled reading within this of the URDF's rendered surface is the modelled robot, m (the model
    check's ``agree_margin_m``)."""
    tool_radius_m: float = 0.06
    """The sensor's halo at the hand is measured without the readings within this of the gripper's z axis, m (an
    unmodelled tool there overhangs the URDF's outline: ``in_tool_cylinder``)."""
    tool_reach_m: float = 0.25
    """... out to this far along it, m."""
    radius_m: float = 0.30
    """Only pixels whose reading lies within this of the grasp point are looked at, m (the held-object sphere of
    ``ForegroundConfig.held_object_radius_m``: where it matters)."""
    min_views: int = 3
    """Fewer usable arm views than this learn no hand: two views cannot outvote each other's noise."""
    min_piece_views: int = 3
    """A piece of the hand must be confirmed by at least this many arm views (pass 2's object needs 2): a tool is seen
    in most views that look at the hand, a stray reading beside a link in few."""
    min_piece_view_share: float = 0.4
    """... and by at least this share of the arm views (10 views: 4): the panda_far development recording (4 mm / 0.3
    deg off, a 5 px halo at 2 m) kept a 4 cm piece of misfit readings beside its wrist with 3 of 10; the Med7's
    flange adapter is confirmed by every view that sees the hand."""
    view_weight: float = 1.5
    """TSDF voxels need an integration weight above this (views that saw them, 1 each) to be kept: at least two
    views agree."""
    solid_voxel_m: float = 0.004
    """The hand's hull is built on voxels of this edge, m."""
    solid_dilation_m: float = 0.004
    """... grown by this, m (one voxel): the depth and calibration error between the arm views and an object view, so
    a reading on the tool lies inside the hull; an object touching the tool loses its readings this close to it.
    Chosen on the Med7 development sets (scripts/bench_real.py, seeds 0-2): 8 mm gave object mIoU 0.934 / 0.812 /
    0.917, 4 mm 0.931 / 0.853 / 0.912 (a dice touching the adapter: 0.00 -> 0.45). Those composites reuse the arm
    sweep's own frames, so they cannot show the error between different poses: a real one may want more."""
    max_views: int = 40
    """At most this many arm frames (evenly spaced over the sweeps) are read: the hand does not change."""
    relabel: RelabelConfig = field(default_factory=RelabelConfig)
    """The TSDF and carving thresholds (pass 2's, with ``view_weight`` as the TSDF's weight threshold)."""

    def __post_init__(self) -> None:
        for name in ("modelled_margin_m", "radius_m", "solid_voxel_m", "tool_radius_m",
                     "tool_reach_m"):
            check_number(self, name, getattr(self, name), 0, low_open=True)
        check_number(self, "view_weight", self.view_weight, 0)
        check_number(self, "solid_dilation_m", self.solid_dilation_m, 0)
        check_number(self, "min_piece_view_share", self.min_piece_view_share, 0, 1)
        for name in ("min_views", "max_views", "min_piece_views"):
            check_number(self, name, getattr(self, name), 1, integer=True)

    @property
    def model_config(self) -> RelabelConfig:
        """Pass 2's config with the hand's TSDF weight threshold and view count."""
        fusion: FusionConfig = replace(self.relabel.model, weight_threshold=self.view_weight,
                                       min_views=self.min_views)
        return replace(self.relabel, model=fusion, model_source="object",
                       min_piece_views=self.min_piece_views)


def unmodelled_labels(labels: np.ndarray, depth_m: np.ndarray, urdf_depth_m: np.ndarray, points_near: np.ndarray,
                      config: HandModelConfig = HandModelConfig()) -> np.ndarray:
    """(H, W) uint8 an arm frame's labels with the unmodelled hand's candidates as 2: robot-labelled (1) readings near
    the grasp point (``points_near`` (H, W) bool) that the URDF does not explain; the rest of the robot stays 1,
    background 0. A reading is explained where it lies within ``modelled_margin_m`` of the URDF render's depth at
    its pixel (``urdf_depth_m``, NaN where no link is hit). The caller leaves the sensor's halo past the URDF's outline
    out of ``points_near`` (its readings take the depth of a link's front, centimetres off)."""
    explained = np.abs(depth_m - urdf_depth_m) <= config.modelled_margin_m  # NaN compares False
    candidates = (labels == LABEL_ROBOT) & np.isfinite(depth_m) & ~explained & points_near
    out = np.where(labels == LABEL_ROBOT, LABEL_ROBOT, LABEL_BACKGROUND).astype(np.uint8)
    out[candidates] = LABEL_OBJECT
    return out


def in_tool_cylinder(depth_m: np.ndarray, camera, T_camera_gripper: np.ndarray, radius_m: float,
                     reach_m: float) -> np.ndarray:
    """(H, W) bool: readings (``depth_m`` z-depth, m) inside the cylinder of ``radius_m`` around the gripper's z axis,
    from just behind the gripper origin (2 cm) out to ``reach_m``: where an unmodelled tool can be. Its readings
    overhang the URDF's outline for another reason than the sensor's halo, which is measured without them."""
    from .geometry import pixel_rays
    from .raycast import image_box
    from .transforms import apply_T, inv_T

    inside = np.zeros(depth_m.shape, bool)
    # Only the pixels the cylinder projects to (the box of its two end discs' bounding cubes) are looked at.
    ends = apply_T(T_camera_gripper, np.array([[0.0, 0.0, -0.02], [0.0, 0.0, reach_m]]))
    corners = np.array([end + [x, y, z] for end in ends for x in (-radius_m, radius_m) for y in (-radius_m, radius_m)
                        for z in (-radius_m, radius_m)])
    v0, v1, u0, u1 = image_box(corners, camera)  # the whole image where it reaches behind the camera
    if v1 <= v0 or u1 <= u0:
        return inside
    points = (pixel_rays(camera)[v0:v1, u0:u1] * depth_m[v0:v1, u0:u1, None]).reshape(-1, 3).astype(np.float64)
    T_gripper_camera = inv_T(T_camera_gripper)
    local = points @ T_gripper_camera[:3, :3].T + T_gripper_camera[:3, 3]
    with np.errstate(invalid="ignore"):
        near = (np.hypot(local[:, 0], local[:, 1]) <= radius_m) & (local[:, 2] > -0.02) & (local[:, 2] <= reach_m)
    inside[v0:v1, u0:u1] = near.reshape(v1 - v0, u1 - u0)
    return inside


def build_hand_model(views: list[PassView], config: HandModelConfig = HandModelConfig()) -> tuple[ObjectModel | None,
                                                                                                  str]:
    """The unmodelled hand from arm views whose labels are ``unmodelled_labels`` (2 = candidate), each view's
    ``robot_depth_m`` the URDF's render: (mesh in the gripper frame, "") or (None, why)."""
    model_config = replace(config.model_config, min_piece_views=max(
        config.min_piece_views, int(np.ceil(config.min_piece_view_share * len(views)))))
    footprint = pixel_footprint_m(views)
    model, reason = build_model(views, model_config, model_voxel_m(footprint, model_config),
                                "unmodelled pixels at the hand")
    if model is None:
        return None, reason
    carving = carve_voxel(footprint, model_config)
    model, _ = carve_model(model, (model_votes(model, view, carving) for view in views), carving)
    if len(model.triangles) == 0:
        return None, "the arm views' evidence carved every candidate away"
    surface = model.vertices_m[np.unique(model.triangles)]
    return solid_hull(surface, config.solid_voxel_m, config.solid_dilation_m, model.views), ""


def solid_hull(points_m: np.ndarray, voxel_m: float, dilation_m: float, views: tuple[str, ...] = ()) -> ObjectModel:
    """A closed mesh around ``points_m`` (N, 3): their voxels (edge ``voxel_m``) dilated by ``dilation_m`` and
    filled, its surface by marching cubes. The TSDF of a dark, shiny tool seen from a few views is patchy; as a mask
    its hull must have no holes, and a reading on the tool lies inside it or on it."""
    from scipy.ndimage import binary_dilation, binary_fill_holes, generate_binary_structure
    from skimage.measure import marching_cubes

    steps = max(0, int(np.ceil(dilation_m / voxel_m)))
    pad = steps + 2
    cells = np.floor(np.asarray(points_m, np.float64) / voxel_m).astype(np.int64)
    low = cells.min(axis=0) - pad
    grid = np.zeros(tuple(cells.max(axis=0) - low + pad + 1), bool)
    grid[tuple((cells - low).T)] = True
    if steps:
        grid = binary_dilation(grid, generate_binary_structure(3, 1), iterations=steps)
    grid = binary_fill_holes(grid)
    vertices, faces, _, _ = marching_cubes(grid.astype(np.float32), 0.5)
    vertices_m = ((vertices + low) * voxel_m + voxel_m / 2).astype(np.float32)
    return ObjectModel(vertices_m, faces.astype(np.uint32), views)


def with_hand(mesh: RobotMesh, hand: ObjectModel, gripper_link: str) -> RobotMesh:
    """``mesh`` with the learned hand (gripper-frame vertices) appended as part of ``gripper_link``."""
    links = mesh.links if gripper_link in mesh.links else mesh.links + (gripper_link,)
    index = links.index(gripper_link)
    vertices = np.concatenate([mesh.vertices_link, np.asarray(hand.vertices_m, np.float32)])
    owners = np.concatenate([mesh.vertex_link, np.full(len(hand.vertices_m), index, mesh.vertex_link.dtype)])
    triangles = np.concatenate([mesh.triangles, np.asarray(hand.triangles, np.uint32) + len(mesh.vertices_link)])
    return RobotMesh(links, vertices, owners, triangles.astype(np.uint32))
