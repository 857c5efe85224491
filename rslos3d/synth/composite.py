"""Objects composited into a *recorded* arm sweep: the recording's sensor measured, the object placed, each frame
composited (``synth composite``; the dataset writer is ``composite_dataset``).

A recorded arm sweep (real RGB, real depth, joint readings, a URDF with meshes) shows everything a
synthetic sweep gets wrong: the real background, the real camera's noise, bias, holes and edge
artefacts, the real distances. An object mesh rendered rigidly at the gripper link and composited
into it gives a labelling benchmark with exact ground truth on real frames. Pure functions over arrays:

1. **Sensor** (``measure_frame``): on the robot near the hand, where the URDF render and a reading agree,
   the depth bias (median measured minus rendered), the noise (robust spread of the residual), the share of
   missing readings, the width of the halo the sensor spreads past the robot's outline (stereo foreground
   fattening), and the colour gain that maps the renderer's shading of the robot to how the camera saw it
   (exposure and white balance). Readings near the flange that the URDF does not explain (a tool, a flange
   adapter) tell how far the hand really reaches (``hand_reach_m``).
2. **Placement** (``place_object``): a random orientation (grasp roll and tilt), the object's nearest point a
   random gap beyond the hand along the gripper's z (touching it, or a few cm clear), a random lateral offset;
   a placement is kept when the object comes no closer than ``clearance_m`` to any link in any frame, no link
   vertex lies inside its convex hull, and it projects into most frames. ``placement="front"`` puts it between the
   hand and the camera instead (on the line from the hand's middle towards the camera, as seen in the gripper frame
   of the sweep's mean or of one frame, moved in from 50 cm out until its nearest link is the gap away; kept when it
   is nearer the camera than the hand in most frames): it hides part of the hand.
3. **Compositing** (``composite_frame``): the object rendered alone at the frame's FK; it is seen where no real
   reading is nearer than its biased depth and, where the recording has no reading, where the URDF render of the
   robot is not nearer. Its depth gets the bias, the measured noise (growing with z^2, partly correlated), holes
   at the measured rate, the measured halo onto the farther background and flying pixels on its outline; its
   colour the frame's gain, a slight blur and an anti-aliased edge. With a stereo hole profile (``sensor_holes``,
   ``synth composite --sensor-holes PROFILE``: ``noise.SENSOR_PROFILES``) the object also casts that sensor's
   occlusion band onto the background beside it (what the object hides from the second imager loses its reading;
   the halo spreads only onto the other side, where the registration share opens past it), its dark, shiny and
   grazing surfaces drop out, and a hole-filling profile fills those new holes with its (wrong) readings.
4. **Ground truth**: the recording's robot mask where it has one (gt/), else the URDF render with an ignore band
   (255) on its outline; the object (2) wherever it is seen.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import open3d as o3d
from scipy.spatial import ConvexHull

from ..camera import Camera
from ..contract import LABEL_BACKGROUND, LABEL_IGNORE, LABEL_OBJECT, LABEL_ROBOT, REFERENCE_WIDTH_PX
from ..errors import check_choice, check_number
from ..geometry import back_project, in_image, project
from ..hand_model import in_tool_cylinder
from ..robot_check import NO_DEPTH_M, halo_width_px
from ..robot_render import RobotMesh, posed_vertices, visible_silhouette
from ..transforms import apply_T, inv_T
from .noise import StereoHolesConfig, fill_holes, material_dropout, occlusion_bands
from .render import LightingConfig, Placed, render
from .surfaces import Surface

PLACEMENTS = ("beyond", "front")
"""``CompositeConfig.placement``: beyond the hand along the gripper's z, or between the hand and the camera."""


@dataclass(frozen=True)
class CompositeConfig:
    """How objects are composited into a recording; lengths in metres, pixel sizes at 640 px wide (scaled)."""

    gap_touching_m: tuple[float, float] = (0.0, 0.003)
    """Gap between the hand and the object when it touches the hand, m (a mesh's nearest point 0-3 mm off)."""
    gap_clear_m: tuple[float, float] = (0.01, 0.05)
    """... when it is held a few cm clear of the hand (on a stick, a suction cup, a thin handle), m."""
    touching_share: float = 0.5
    """Share of placements that touch the hand (the rest are held clear)."""
    lateral_offset_m: float = 0.02
    """The object's centre lies up to this far off the gripper's z axis, m (held off-centre)."""
    clearance_m: float = 0.001
    """No object point comes nearer than this to any link's visual mesh in any frame, m (no intersection)."""
    placement_tries: int = 200
    """Random placements tried per object before the best one seen is taken."""
    min_in_view_share: float = 0.8
    """A placement is taken at once when the object is in view in at least this share of the frames."""
    in_view_point_share: float = 0.5
    """A frame has the object in view when at least this share of its surface samples projects into the image."""
    surface_samples: int = 1500
    """Points sampled on the object's surface for the intersection and view tests."""
    hand_radius_m: float = 0.35
    """The sensor is measured on rendered robot pixels whose surface lies within this of the gripper's origin, m:
    the part of the image the object will be in (bias and noise change over the image)."""
    robot_agree_m: float = 0.05
    """A reading within this of the rendered robot lies on it (bias, noise, exposure are measured there), m:
    wider than a stereo camera's bias plus noise at 2 m, narrower than the arm's own thickness."""
    min_measure_px: int = 150
    """A frame with fewer such pixels (px at 640x480, scaled by area) takes the sweep's median sensor instead."""
    hand_reach_radius_m: float = 0.06
    """Readings within this of the gripper's z axis, beyond the hand and not on the URDF render, are an unmodelled
    tool (the Med7's flange adapter), m: the object goes beyond them."""
    hand_reach_max_m: float = 0.25
    """... looked for up to this far along the gripper's z, m."""
    hand_reach_min_px: int = 30
    """... when at least this many of them are seen in a frame (px at 640x480, scaled by area)."""
    halo_agree_m: float = 0.02
    """A reading past the robot's outline within this of the nearest rendered depth (after the bias) is halo, m (the
    model check's ``agree_margin_m``: what the labeller measures the same halo with)."""
    halo_search_px: int = 16
    """The halo past the robot's outline is measured up to this far out, px at 640 wide (the stereo halo is 1.5-10 px
    at 640 wide: ``noise.StereoNoiseConfig``)."""
    edge_jump_fraction: float = 0.04
    """The object's depth spreads (halo) only onto background farther than it by this fraction of its depth (the
    stereo model's value, ``noise.StereoNoiseConfig``)."""
    flying_share: float = 0.3
    """Share of the pixels just outside the object's outline (after the halo) that read a depth between the object's
    and the background's (mixed pixels of window matching / filtering)."""
    noise_correlated_share: float = 0.7
    """Share of the depth noise variance that is spatially correlated (stereo depth is aggregated over a window and
    post-filtered: its errors come in blobs, not per pixel)."""
    noise_blob_px: float = 4.0
    """Correlation length of that noise, px at 640 wide (a 7-11 px matching window)."""
    noise_trend_px: float = 8.0
    """The sensor's noise is measured about the residual's local trend over this Gaussian sigma, px at 640 wide: the
    mesh's and the calibration's misfit (1 cm on the Med7 frames) varies slowly, the sensor's noise does not."""
    hole_blob_px: float = 6.0
    """Size of the blobs missing readings come in on the object, px at 640 wide."""
    max_incidence_deg: float = 80.0
    """Object surfaces seen more obliquely than this read no depth, degrees (stereo: 85, structured light: 80)."""
    ignore_band_px: int = 3
    """Ground truth from the URDF render (no recorded robot mask): this wide a band each side of the robot's outline
    is ignore (255), px at 640 wide: the mesh and calibration error of the outline."""
    gain_range: tuple[float, float] = (0.25, 4.0)
    """The colour gain per channel (recorded robot / rendered robot near the hand) is clipped to this range."""
    blur_sigma_px: float = 0.5
    """The object's rendered colour is blurred by this Gaussian sigma, px at 640 wide (lens blur, demosaicing)."""
    edge_alpha_sigma_px: float = 0.6
    """The object's outline is blended over the recording with an alpha of its mask blurred by this, px at 640 wide."""
    lighting: LightingConfig = field(default_factory=LightingConfig)
    """The renderer's lights (world = the robot's base frame); the gain then maps them to the recording's exposure."""
    placement: str = "beyond"
    """Where the object is held (``PLACEMENTS``): beyond the hand along the gripper's z, or in front of the hand
    (between it and the camera)."""
    front_max_m: float = 0.5
    """A front placement starts this far from the hand's middle towards the camera and is moved in towards the hand
    until its nearest link is the gap away, m (from outside: it cannot end inside a link)."""
    front_tolerance_m: float = 0.001
    """... to within this of the gap, m."""
    front_steps: int = 40
    """... in at most this many steps (each as long as the clearance left: it never comes nearer than the gap)."""
    sensor_holes: StereoHolesConfig | None = None
    """The stereo sensor profile whose occlusion bands and dropout the object gets (``noise.SENSOR_PROFILES``;
    ``synth composite --sensor-holes``); None: the recording's measured halo and holes only."""

    def __post_init__(self) -> None:
        for name in ("gap_touching_m", "gap_clear_m", "gain_range"):
            low, high = getattr(self, name)
            check_number(self, f"{name}[0]", low, 0)
            check_number(self, f"{name}[1]", high, low)
        for name in ("touching_share", "min_in_view_share", "in_view_point_share", "flying_share",
                     "noise_correlated_share"):
            check_number(self, name, getattr(self, name), 0, 1)
        for name in ("lateral_offset_m", "clearance_m", "edge_jump_fraction", "blur_sigma_px", "edge_alpha_sigma_px",
                     "noise_blob_px", "hole_blob_px", "noise_trend_px"):
            check_number(self, name, getattr(self, name), 0)
        for name in ("hand_radius_m", "robot_agree_m", "hand_reach_radius_m", "hand_reach_max_m", "halo_agree_m"):
            check_number(self, name, getattr(self, name), 0, low_open=True)
        check_number(self, "max_incidence_deg", self.max_incidence_deg, 0, 90, low_open=True)
        for name in ("placement_tries", "surface_samples"):
            check_number(self, name, getattr(self, name), 1, integer=True)
        for name in ("min_measure_px", "hand_reach_min_px", "halo_search_px", "ignore_band_px"):
            check_number(self, name, getattr(self, name), 0, integer=True)
        check_choice(self, "placement", self.placement, PLACEMENTS)
        check_number(self, "front_max_m", self.front_max_m, 0, low_open=True)
        check_number(self, "front_tolerance_m", self.front_tolerance_m, 0, low_open=True)
        check_number(self, "front_steps", self.front_steps, 1, integer=True)


# ---------------------------------------------------------------------------------------------------------------------
# 1. The recording's sensor


@dataclass(frozen=True)
class FrameSensor:
    """The recording's sensor near the hand in one frame.

    Attributes:
        bias_m: median of measured minus rendered z-depth on the robot near the hand, m (a stereo camera reads a few
            mm to cm farther or nearer than the surface).
        sigma_m: robust standard deviation of that residual (1.4826 MAD), m, at ``depth_m``.
        depth_m: median rendered z-depth of those pixels, m (the noise grows as z^2 from there).
        hole_share: share of the rendered robot pixels near the hand with no reading.
        halo_px: equivalent width of the readings on the robot's depth past its rendered outline, px (this image).
        gain_rgb: (3,) recorded colour / rendered colour of the robot near the hand, per channel.
        pixels: how many pixels measured it (0: the sweep's median was taken).
        hand_reach_m: how far along the gripper's z unmodelled readings reach beyond the gripper origin, m, or None
            where too few were seen.
    """

    bias_m: float
    sigma_m: float
    depth_m: float
    hole_share: float
    halo_px: float
    gain_rgb: tuple[float, float, float]
    pixels: int
    hand_reach_m: float | None = None

    def to_dict(self) -> dict:
        return {"bias_mm": round(self.bias_m * 1000, 2), "sigma_mm": round(self.sigma_m * 1000, 2),
                "depth_m": round(self.depth_m, 3), "hole_share": round(self.hole_share, 4),
                "halo_px": round(self.halo_px, 2), "gain_rgb": [round(g, 3) for g in self.gain_rgb],
                "pixels": self.pixels,
                "hand_reach_mm": None if self.hand_reach_m is None else round(self.hand_reach_m * 1000, 1)}


def robot_near_hand(robot_depth_m: np.ndarray, camera: Camera, T_camera_gripper: np.ndarray,
                    radius_m: float) -> np.ndarray:
    """(H, W) bool: rendered robot pixels (``robot_depth_m`` finite, z-depth m) whose surface point lies within
    ``radius_m`` of the gripper's origin (``T_camera_gripper`` (4, 4))."""
    points = back_project(robot_depth_m, camera)
    center = T_camera_gripper[:3, 3].astype(np.float32)
    with np.errstate(invalid="ignore"):
        return np.sum((points - center) ** 2, axis=-1) < np.float32(radius_m ** 2)


def measure_frame(rgb: np.ndarray, depth_m: np.ndarray, robot_depth_m: np.ndarray, robot_rgb: np.ndarray,
                  camera: Camera, T_camera_gripper: np.ndarray,
                  config: CompositeConfig = CompositeConfig()) -> FrameSensor:
    """The sensor near the hand in one recorded frame (``FrameSensor``).

    Args:
        rgb: (H, W, 3) uint8 the recorded image; depth_m: (H, W) float32 recorded z-depth, m, NaN = no reading.
        robot_depth_m: (H, W) float32 z-depth of the URDF's meshes rendered at FK, NaN where no link is hit.
        robot_rgb: (H, W, 3) uint8 the renderer's shading of those meshes (``CompositeConfig.lighting``).
        T_camera_gripper: (4, 4) the gripper link in the camera frame.
    """
    scale = camera.width / REFERENCE_WIDTH_PX
    near_hand = robot_near_hand(robot_depth_m, camera, T_camera_gripper, config.hand_radius_m)
    residual = depth_m - robot_depth_m
    on_robot = near_hand & (np.abs(residual) <= config.robot_agree_m)  # NaN compares False
    pixels = int(on_robot.sum())
    reach = hand_reach_m(depth_m, robot_depth_m, camera, T_camera_gripper, config)
    if pixels < max(1, round(config.min_measure_px * camera.area_scale)):
        return FrameSensor(float("nan"), float("nan"), float("nan"), float("nan"), float("nan"),
                           (float("nan"),) * 3, 0, reach)
    values = residual[on_robot]
    bias = float(np.median(values))
    sigma = _local_noise_m(residual, on_robot, config.noise_trend_px * scale)
    hole_share = float(np.mean(~np.isfinite(depth_m[near_hand])))
    recorded = rgb[on_robot].astype(np.float64)
    rendered = robot_rgb[on_robot].astype(np.float64)
    low, high = config.gain_range
    gain = tuple(float(np.clip(np.median(recorded[:, c]) / max(np.median(rendered[:, c]), 1.0), low, high))
                 for c in range(3))
    # The halo is measured off the unmodelled tool (readings there overhang the URDF's outline for another reason).
    tool = in_tool_cylinder(depth_m, camera, T_camera_gripper, config.hand_reach_radius_m, config.hand_reach_max_m)
    halo = halo_width_px(np.where(tool, np.nan, depth_m).astype(np.float32), robot_depth_m, near_hand, bias,
                         max(1, round(config.halo_search_px * scale)), config.halo_agree_m)
    return FrameSensor(bias, sigma, float(np.median(robot_depth_m[on_robot])), hole_share, halo, gain, pixels, reach)


def _local_noise_m(residual_m: np.ndarray, on_robot: np.ndarray, trend_px: float) -> float:
    """Robust standard deviation (1.4826 MAD, m) of the measured-minus-rendered residual about its local trend (a
    Gaussian of ``trend_px`` over ``on_robot`` pixels): the sensor's noise without the smooth misfit of mesh and
    calibration, which the object does not share."""
    weight = cv2.GaussianBlur(on_robot.astype(np.float32), (0, 0), trend_px)
    values = np.where(on_robot, residual_m, 0.0).astype(np.float32)
    trend = cv2.GaussianBlur(values, (0, 0), trend_px) / np.maximum(weight, 1e-6)
    detail = (residual_m - trend)[on_robot]
    return float(1.4826 * np.median(np.abs(detail - np.median(detail))))


def hand_reach_m(depth_m: np.ndarray, robot_depth_m: np.ndarray, camera: Camera, T_camera_gripper: np.ndarray,
                 config: CompositeConfig = CompositeConfig()) -> float | None:
    """How far (m, along the gripper's z from its origin) readings the URDF does not explain reach inside a cylinder
    of ``hand_reach_radius_m`` around the gripper's z axis (an unmodelled tool), or None where fewer than
    ``hand_reach_min_px`` such readings are seen (their 95th percentile: a stray reading does not decide)."""
    points_camera = back_project(depth_m, camera)
    valid = np.isfinite(depth_m)
    unexplained = valid & ~(np.abs(depth_m - robot_depth_m) <= config.robot_agree_m)
    points = points_camera[unexplained]
    if len(points) == 0:
        return None
    points_gripper = apply_T(inv_T(T_camera_gripper), points.astype(np.float64))
    lateral = np.hypot(points_gripper[:, 0], points_gripper[:, 1])
    inside = (lateral <= config.hand_reach_radius_m) & (points_gripper[:, 2] > 0) & \
        (points_gripper[:, 2] <= config.hand_reach_max_m)
    if inside.sum() < max(1, round(config.hand_reach_min_px * camera.area_scale)):
        return None
    return float(np.percentile(points_gripper[inside, 2], 95))


def sweep_sensor(frames: list[FrameSensor]) -> FrameSensor:
    """The median sensor over the frames that measured one (each field on its own); what a frame with too few robot
    pixels near the hand takes. Hand reach: the median over the frames that saw one, when at least a third did."""
    measured = [f for f in frames if f.pixels > 0]
    reaches = [f.hand_reach_m for f in frames if f.hand_reach_m is not None]
    reach = float(np.median(reaches)) if reaches and 3 * len(reaches) >= len(frames) else None
    if not measured:
        return FrameSensor(0.0, 0.0, 1.0, 0.0, 0.0, (1.0, 1.0, 1.0), 0, reach)

    def median(name: str) -> float:
        return float(np.median([getattr(f, name) for f in measured]))
    gain = tuple(float(np.median([f.gain_rgb[c] for f in measured])) for c in range(3))
    return FrameSensor(median("bias_m"), median("sigma_m"), median("depth_m"), median("hole_share"),
                       median("halo_px"), gain, int(np.median([f.pixels for f in measured])), reach)


# ---------------------------------------------------------------------------------------------------------------------
# 2. Placement


@dataclass(frozen=True)
class Placement:
    """Where an object is held: ``T_gripper_object`` (4, 4), the gap to the hand (m), whether it touches the hand, the
    frames it is in view (by index) and its nearest distance to any link over the sweep (m)."""

    T_gripper_object: np.ndarray
    gap_m: float
    touching: bool
    in_view: tuple[int, ...]
    min_link_distance_m: float
    placement: str = "beyond"

    def to_dict(self) -> dict:
        out = {"T_gripper_object": np.round(self.T_gripper_object, 6).tolist(), "gap_mm": round(self.gap_m * 1000, 2),
               "touching": self.touching, "frames_in_view": list(self.in_view),
               "min_link_distance_mm": round(self.min_link_distance_m * 1000, 2)}
        if self.placement != "beyond":  # the field is new: beyond placements' provenance reads as it did
            out["placement"] = self.placement
        return out


@dataclass(frozen=True, eq=False)
class HandGeometry:
    """The robot as the placement sees it, in the gripper frame of every frame.

    scenes: per frame an Open3D ray casting scene of every link's mesh (closest-point queries);
    vertices_gripper: per frame (V, 3) float32 the mesh vertices; hand_z_m: how far along +z the hand reaches
    near the axis (the links that never move against the gripper, and the recording's unmodelled tool).
    """

    scenes: tuple[o3d.t.geometry.RaycastingScene, ...]
    vertices_gripper: tuple[np.ndarray, ...]
    hand_z_m: float


def hand_geometry(mesh: RobotMesh, T_base_links: list[dict[str, np.ndarray]], gripper_link: str,
                  hand_links: set[str], measured_reach_m: float | None, radius_m: float) -> HandGeometry:
    """``HandGeometry`` of a sweep: the meshes posed per frame (``T_base_links``: FK per frame) in the gripper frame;
    the hand's reach is the farthest +z, over the frames, of the vertices within ``radius_m`` of the axis on the
    ``hand_links`` (the gripper link and its descendants: fingers) and on links that never move against the gripper,
    or the recording's measured reach where that is farther."""
    scenes, vertices = [], []
    rigid = {link: True for link in mesh.links}
    first = None
    for T_base_link in T_base_links:
        T_gripper_base = inv_T(T_base_link[gripper_link])
        T_gripper_link = {link: T_gripper_base @ T_base_link[link] for link in mesh.links}
        posed = posed_vertices(mesh, T_gripper_link)
        vertices.append(posed)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor.from_numpy(np.ascontiguousarray(posed)),
                            o3d.core.Tensor.from_numpy(np.ascontiguousarray(mesh.triangles)))
        scenes.append(scene)
        if first is None:
            first = T_gripper_link
        for link in mesh.links:
            rigid[link] &= bool(np.allclose(T_gripper_link[link], first[link], atol=1e-6))
    hand = np.array([rigid[link] or link in hand_links for link in mesh.links])[mesh.vertex_link]
    hand_z = 0.0
    for posed in vertices:
        chosen = posed[hand & (np.hypot(posed[:, 0], posed[:, 1]) <= radius_m), 2]
        if len(chosen):
            hand_z = max(hand_z, float(chosen.max()))
    if measured_reach_m is not None:
        hand_z = max(hand_z, measured_reach_m)
    return HandGeometry(tuple(scenes), tuple(vertices), hand_z)


def surface_samples(surface: Surface, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count + V', 3) points on ``surface`` (its frame, m): area-weighted random samples plus its vertices (up to
    ``count`` of them), so thin parts are sampled too."""
    vertices, faces = surface.vertices, surface.faces
    corners = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    chosen = rng.choice(len(faces), size=count, p=area / area.sum())
    r1, r2 = rng.random((2, count))
    flip = r1 + r2 > 1
    r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
    a, b, c = corners[chosen, 0], corners[chosen, 1], corners[chosen, 2]
    samples = a + r1[:, None] * (b - a) + r2[:, None] * (c - a)
    step = max(1, len(vertices) // count)
    return np.concatenate([samples, vertices[::step]])


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """(3, 3) a rotation drawn uniformly (a normalised Gaussian quaternion)."""
    x, y, z, w = rng.standard_normal(4) / 1.0
    norm = np.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def place_object(surface: Surface, hand: HandGeometry, T_camera_grippers: list[np.ndarray], camera: Camera,
                 rng: np.random.Generator, config: CompositeConfig = CompositeConfig()) -> Placement | None:
    """A placement of ``surface`` at the hand (module docstring, 2): the first of ``placement_tries`` random ones that
    intersects no link and is in view in ``min_in_view_share`` of the frames, else the one in view in most frames
    among those that intersect nothing; None when every try intersects a link. A front placement counts the frames it
    is in view and nearer the camera than the hand's middle.

    ``T_camera_grippers``: per frame (4, 4) the gripper in the camera frame (the view test).
    """
    samples = surface_samples(surface, config.surface_samples, rng)
    hull = ConvexHull(surface.vertices)
    best: Placement | None = None
    need = config.min_in_view_share * len(T_camera_grippers)
    cameras = _cameras_in_gripper(T_camera_grippers) if config.placement == "front" else None
    middle = np.array([0.0, 0.0, hand.hand_z_m / 2])
    best_score = -1
    for index in range(config.placement_tries):
        R = random_rotation(rng)
        rotated = samples @ R.T
        touching = bool(rng.random() < config.touching_share)
        gap = float(rng.uniform(*(config.gap_touching_m if touching else config.gap_clear_m)))
        angle, radius = rng.uniform(0, 2 * np.pi), config.lateral_offset_m * np.sqrt(rng.random())
        if cameras is None:
            center_xy = (rotated[:, :2].max(axis=0) + rotated[:, :2].min(axis=0)) / 2
            t = np.array([radius * np.cos(angle) - center_xy[0], radius * np.sin(angle) - center_xy[1],
                          hand.hand_z_m + gap - rotated[:, 2].min()])
        else:
            # Towards the camera: its mean direction first, then its direction in a frame drawn at random (a wrist
            # that turns puts the camera on another side of the hand in each frame).
            towards = cameras.mean(axis=0) if index == 0 else cameras[rng.integers(len(cameras))]
            direction = (towards - middle) / max(np.linalg.norm(towards - middle), 1e-9)
            t = _front_offset(rotated, hand, hull, R, direction, angle, radius, max(gap, config.clearance_m), config)
            if t is None:
                continue
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        points = (rotated + t).astype(np.float32)
        distance = _min_link_distance(points, hand, T, hull)
        if distance < config.clearance_m:
            continue
        in_view = tuple(i for i, T_camera_gripper in enumerate(T_camera_grippers)
                        if _in_view_share(apply_T(T_camera_gripper, points.astype(np.float64)), camera)
                        >= config.in_view_point_share)
        if cameras is not None:  # where the march stopped decides (a link inside its hull stops it early)
            touching = distance <= config.gap_touching_m[1] + config.front_tolerance_m
        placement = Placement(T, gap if cameras is None else distance, touching, in_view, distance,
                              config.placement)
        score = len(in_view)
        if cameras is not None:  # front: the frames it is in view *and* nearer the camera than the hand's middle
            center = (rotated.max(axis=0) + rotated.min(axis=0)) / 2 + t
            nearer = np.linalg.norm(cameras - center, axis=1) < np.linalg.norm(cameras - middle, axis=1)
            score = sum(1 for i in in_view if nearer[i])
        if score >= need:
            return placement
        if score > best_score:
            best, best_score = placement, score
    return best


def _cameras_in_gripper(T_camera_grippers: list[np.ndarray]) -> np.ndarray:
    """(F, 3) the camera's origin in the gripper frame in each frame, m."""
    return np.array([inv_T(T_camera_gripper)[:3, 3] for T_camera_gripper in T_camera_grippers])


def _front_offset(rotated: np.ndarray, hand: HandGeometry, hull: ConvexHull, R: np.ndarray, direction: np.ndarray,
                  angle: float, radius: float, gap_m: float, config: CompositeConfig) -> np.ndarray | None:
    """(3,) the translation that puts the rotated samples (``rotated`` (N, 3), gripper frame, m) between the hand and
    the camera: their centre ``radius`` off the line from the hand's middle along ``direction`` (at ``angle`` about
    it), started ``front_max_m`` out along it and moved in by the clearance left over ``gap_m`` each step (the samples'
    distance changes no faster than they move, so no step comes nearer than the gap) until within
    ``front_tolerance_m`` of it or at the hand's middle; None where the start is already nearer than the gap."""
    center = (rotated.max(axis=0) + rotated.min(axis=0)) / 2
    helper = np.array([1.0, 0.0, 0.0]) if abs(direction[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    side = np.cross(direction, helper)
    side /= np.linalg.norm(side)
    lateral = radius * (np.cos(angle) * side + np.sin(angle) * np.cross(direction, side))
    start = np.array([0.0, 0.0, hand.hand_z_m / 2]) + lateral - center

    def distance(s: float) -> float:
        t = start + s * direction
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        return _min_link_distance((rotated + t).astype(np.float32), hand, T, hull)

    s = config.front_max_m
    clearance = distance(s)
    if clearance < gap_m:
        return None
    for _ in range(config.front_steps):
        if clearance - gap_m <= config.front_tolerance_m or s <= 0:
            break
        nearer = max(s - (clearance - gap_m), 0.0)
        next_clearance = distance(nearer)
        if next_clearance < gap_m:  # a link inside the object's hull (-1): stay where it was clear
            break
        s, clearance = nearer, next_clearance
    return start + s * direction


def _min_link_distance(points_gripper: np.ndarray, hand: HandGeometry, T_gripper_object: np.ndarray,
                       hull: ConvexHull) -> float:
    """The nearest distance (m) of the object's samples to any link over the frames; -1 where a link vertex lies
    inside the object's convex hull (a link through a hollow object leaves its surface clear)."""
    query = o3d.core.Tensor.from_numpy(np.ascontiguousarray(points_gripper, np.float32))
    T_object_gripper = inv_T(T_gripper_object)
    nearest = np.inf
    lo, hi = points_gripper.min(axis=0), points_gripper.max(axis=0)
    for scene, vertices in zip(hand.scenes, hand.vertices_gripper):
        nearest = min(nearest, float(scene.compute_distance(query).numpy().min()))
        near_box = np.all((vertices >= lo) & (vertices <= hi), axis=1)
        if near_box.any():
            local = apply_T(T_object_gripper, vertices[near_box].astype(np.float64))
            inside = np.all(local @ hull.equations[:, :3].T + hull.equations[:, 3] <= 0, axis=1)
            if inside.any():
                return -1.0
    return nearest


def _in_view_share(points_camera: np.ndarray, camera: Camera) -> float:
    uv, z = project(points_camera, camera)
    return float(np.mean(in_image(uv, camera) & (z > 0)))


# ---------------------------------------------------------------------------------------------------------------------
# 3. Compositing


@dataclass(frozen=True, eq=False)
class Composite:
    """One composited frame: rgb (H, W, 3) uint8, depth_m (H, W) float32 (NaN = no reading), gt (H, W) uint8
    (0 / 1 robot / 2 object / 255 ignore), visible (H, W) bool the object's pixels, object_depth_m (H, W) float32 the
    object's exact rendered z-depth (NaN off it)."""

    rgb: np.ndarray
    depth_m: np.ndarray
    gt: np.ndarray
    visible: np.ndarray
    object_depth_m: np.ndarray


def render_object(surface: Surface, T_base_object: np.ndarray, camera: Camera, T_base_camera: np.ndarray,
                  rng: np.random.Generator, config: CompositeConfig = CompositeConfig()):
    """The object alone rendered into ``camera`` (``render.Render``: shaded rgb, exact z-depth, incidence)."""
    return render([Placed(surface, T_base_object)], camera, T_base_camera, rng, config.lighting, 0.0)


def robot_gt(robot_depth_m: np.ndarray, depth_m: np.ndarray, recorded_gt: np.ndarray | None,
             config: CompositeConfig = CompositeConfig()) -> np.ndarray:
    """(H, W) uint8 robot ground truth of a recorded frame: its own mask where it has one (values kept), else the URDF
    render not hidden by a nearer reading (``robot_agree_m``) with ``ignore_band_px`` each side of its outline 255."""
    if recorded_gt is not None:
        return recorded_gt.copy()
    robot = visible_silhouette(robot_depth_m, depth_m, 0.02)
    gt = np.where(robot, LABEL_ROBOT, LABEL_BACKGROUND).astype(np.uint8)
    band_px = round(config.ignore_band_px * robot.shape[1] / REFERENCE_WIDTH_PX)
    if band_px > 0 and robot.any():
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * band_px + 1, 2 * band_px + 1))
        grown = cv2.dilate(robot.astype(np.uint8), kernel).astype(bool)
        shrunk = cv2.erode(robot.astype(np.uint8), kernel).astype(bool)
        gt[grown & ~shrunk] = LABEL_IGNORE
    return gt


def composite_frame(rgb: np.ndarray, depth_m: np.ndarray, robot_depth_m: np.ndarray, gt_robot: np.ndarray,
                    view, sensor: FrameSensor, camera: Camera, rng: np.random.Generator,
                    config: CompositeConfig = CompositeConfig()) -> Composite:
    """The object's render ``view`` (``render_object``) composited into one recorded frame (module docstring, 3-4).

    Args:
        rgb, depth_m: the recorded (H, W, 3) uint8 image and (H, W) float32 z-depth, m, NaN = no reading.
        robot_depth_m: (H, W) float32 the URDF render's z-depth (NaN off the robot): decides occlusion where the
            recording has no reading.
        gt_robot: (H, W) uint8 the frame's robot ground truth (``robot_gt``).
        sensor: the frame's ``FrameSensor`` (the sweep's median where it measured none).
    """
    scale = camera.width / REFERENCE_WIDTH_PX
    z_object = view.depth_m  # exact, NaN off the object
    z_sensor = z_object + np.float32(sensor.bias_m)  # what the sensor would read there, before noise
    hit = np.isfinite(z_object)
    real_nearer = depth_m < z_sensor  # NaN compares False
    robot_nearer = ~np.isfinite(depth_m) & (robot_depth_m < z_object)
    visible = hit & ~real_nearer & ~robot_nearer

    depth = depth_m.copy()
    noisy = _object_depth(z_sensor, visible, view.incidence_rad, view.rgb, sensor, scale, rng, config)
    profile = config.sensor_holes
    dropout = np.zeros(visible.shape, bool)
    if profile is not None:
        dropout = visible & material_dropout(view.albedo_luma, getattr(view, "shiny", None), view.incidence_rad, rng,
                                             profile)
        noisy[dropout] = np.nan
    depth[visible] = noisy[visible]
    depth = _halo_and_flying(depth, np.where(visible, z_sensor, np.nan).astype(np.float32), visible,
                             sensor.halo_px, rng, config, one_sided=profile is not None)
    if profile is not None:
        depth = _sensor_holes(depth, depth_m, z_sensor, visible, dropout, camera.fx, profile)

    out_rgb = _blend_colour(rgb, view.rgb, visible, sensor.gain_rgb, scale, config)
    gt = gt_robot.copy()
    gt[visible] = LABEL_OBJECT
    return Composite(out_rgb, depth, gt, visible, np.where(hit, z_object, np.nan).astype(np.float32))


def _sensor_holes(depth_m: np.ndarray, recorded_m: np.ndarray, z_sensor: np.ndarray, visible: np.ndarray,
                  dropout: np.ndarray, focal_px: float, profile: StereoHolesConfig) -> np.ndarray:
    """The composited ``depth_m`` (H, W) float32, m, NaN = no reading, with the holes the object makes in
    ``profile``'s sensor (module docstring, 3): the background the object (``z_sensor`` over ``visible``) hides from
    the second imager and, past the object and its halo, from the reference imager (the registration share), where
    the recording (``recorded_m``) had them seen; ``dropout`` (the object's own lost readings) and the second
    imager's band filled by a hole-filling profile, the registration share left empty (the filter runs before
    registration)."""
    out = depth_m.copy()
    second_before, reference_before = occlusion_bands(recorded_m, focal_px, profile)
    second_after, _ = occlusion_bands(np.where(visible, z_sensor, recorded_m).astype(np.float32), focal_px, profile)
    # New holes only: on the object wherever an imager does not see it (its own parts or a nearer reading hide it),
    # off it where the recording's own surfaces did not already hide the pixel.
    band = second_after & ~(second_before & ~visible)
    reached = visible | (np.isfinite(depth_m) & ~(depth_m == recorded_m))  # the object and its halo / flying pixels
    _, reference_after = occlusion_bands(np.where(reached, depth_m, recorded_m).astype(np.float32), focal_px, profile)
    share = reference_after & ~(reference_before & ~reached)
    out[band] = np.nan
    if profile.hole_fill != "none":
        holes = band | dropout
        out[holes] = fill_holes(out, profile.hole_fill)[holes]
    out[share] = np.nan
    return out


def _correlated_noise(shape: tuple[int, int], blob_px: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float32 zero-mean, unit-variance noise smoothed over ``blob_px`` (a Gaussian of that sigma)."""
    white = rng.standard_normal(shape).astype(np.float32)
    if blob_px <= 0:
        return white
    smooth = cv2.GaussianBlur(white, (0, 0), blob_px)
    std = float(smooth.std())
    return smooth / std if std > 0 else white


def _object_depth(z_sensor: np.ndarray, visible: np.ndarray, incidence_rad: np.ndarray, object_rgb: np.ndarray,
                  sensor: FrameSensor, scale: float, rng: np.random.Generator, config: CompositeConfig) -> np.ndarray:
    """(H, W) float32 the object's sensor reading: ``z_sensor`` plus the measured noise (z^2 law, partly correlated),
    NaN in holes (the measured share, in blobs, the least textured object pixels first) and beyond
    ``max_incidence_deg``."""
    out = np.full(z_sensor.shape, np.nan, np.float32)
    if not visible.any():
        return out
    v0, v1, u0, u1 = _box(visible, round(8 * config.noise_blob_px * scale) + 2)
    crop = (slice(v0, v1), slice(u0, u1))
    z = z_sensor[crop]
    reference = sensor.depth_m if sensor.depth_m > 0 else float(np.nanmedian(z))
    sigma = np.float32(sensor.sigma_m) * (z / np.float32(reference)) ** 2
    share = config.noise_correlated_share
    noise = (np.sqrt(share) * _correlated_noise(z.shape, config.noise_blob_px * scale, rng)
             + np.sqrt(1 - share) * rng.standard_normal(z.shape).astype(np.float32))
    reading = z + sigma * noise
    keep = visible[crop] & (incidence_rad[crop] < np.deg2rad(config.max_incidence_deg))
    if sensor.hole_share > 0 and keep.any():
        # Holes where stereo matching finds no peak: textureless parts first, in blobs.
        luma = cv2.cvtColor(object_rgb[crop], cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
        window = max(3, round(9 * scale) | 1)
        mean = cv2.blur(luma, (window, window))
        contrast = np.sqrt(np.maximum(cv2.blur(luma * luma, (window, window)) - mean * mean, 0.0))
        score = _correlated_noise(z.shape, config.hole_blob_px * scale, rng) + 4.0 * contrast
        threshold = np.quantile(score[keep], min(sensor.hole_share, 1.0))
        keep &= score > threshold
    out[crop] = np.where(keep, reading, np.nan)
    return out


def _halo_and_flying(depth_m: np.ndarray, object_sensor_m: np.ndarray, visible: np.ndarray, halo_px: float,
                     rng: np.random.Generator, config: CompositeConfig, one_sided: bool = False) -> np.ndarray:
    """``depth_m`` with the object's depth spread ``halo_px`` onto farther background (foreground fattening, the
    recording's own width) and ``flying_share`` of the pixels just past that read between object and background.
    ``one_sided``: the halo spreads right, up and down only, not onto the second imager's side (a stereo hole
    profile: that side is the occlusion band)."""
    if not visible.any():
        return depth_m
    radius = int(round(halo_px))
    out = depth_m.copy()
    near = np.where(visible, object_sensor_m, NO_DEPTH_M).astype(np.float32)
    spread = np.zeros(visible.shape, bool)
    if radius >= 1:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
        if one_sided:
            kernel[:, radius + 1:] = 0  # a pixel takes the object's reading to its left (or above / below) only
        nearest = cv2.erode(near, kernel)
        nearest[nearest >= NO_DEPTH_M] = np.nan
        # Onto readings clearly farther than the object only (NaN compares False): the matcher spreads the nearer,
        # textured surface over the background it straddles.
        spread = ~visible & np.isfinite(nearest) & (depth_m > nearest * (1 + config.edge_jump_fraction))
        out[spread] = nearest[spread]
    reached = visible | spread
    ring = cv2.dilate(reached.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & ~reached
    nearest1 = cv2.erode(np.where(reached, out, NO_DEPTH_M).astype(np.float32), np.ones((3, 3), np.uint8))
    nearest1[nearest1 >= NO_DEPTH_M] = np.nan
    farther = ring & np.isfinite(depth_m) & (depth_m > nearest1 * (1 + config.edge_jump_fraction))
    flying = farther & (rng.random(visible.shape) < config.flying_share)
    mix = rng.random(visible.shape).astype(np.float32)
    out[flying] = nearest1[flying] + mix[flying] * (depth_m[flying] - nearest1[flying])
    return out


def _blend_colour(rgb: np.ndarray, object_rgb: np.ndarray, visible: np.ndarray, gain_rgb: tuple[float, float, float],
                  scale: float, config: CompositeConfig) -> np.ndarray:
    """The recorded ``rgb`` with the object's colour (times the frame's gain, blurred) blended in over ``visible``
    with an anti-aliased edge."""
    if not visible.any():
        return rgb.copy()
    v0, v1, u0, u1 = _box(visible, 6)
    crop = (slice(v0, v1), slice(u0, u1))
    colour = object_rgb[crop].astype(np.float32) * np.asarray(gain_rgb, np.float32)
    mask = visible[crop]
    if config.blur_sigma_px > 0:
        # Blur the object's colour with itself only (normalised convolution): no black from outside it bleeds in.
        weight = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), config.blur_sigma_px * scale)
        colour = cv2.GaussianBlur(colour * mask[..., None], (0, 0), config.blur_sigma_px * scale)
        colour = np.where(weight[..., None] > 1e-3, colour / np.maximum(weight, 1e-3)[..., None], 0.0)
    alpha = mask.astype(np.float32)
    if config.edge_alpha_sigma_px > 0:
        alpha = cv2.GaussianBlur(alpha, (0, 0), config.edge_alpha_sigma_px * scale)
        alpha = np.where(mask, np.maximum(alpha, 0.5), np.minimum(alpha, 0.5))  # the gt pixels stay mostly object
    out = rgb.copy()
    base = rgb[crop].astype(np.float32)
    blended = base + alpha[..., None] * (np.clip(colour, 0, 255) - base)
    out[crop] = np.clip(blended + 0.5, 0, 255).astype(np.uint8)
    return out


def _box(mask: np.ndarray, pad: int) -> tuple[int, int, int, int]:
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    H, W = mask.shape
    return (max(rows[0] - pad, 0), min(rows[-1] + 1 + pad, H), max(cols[0] - pad, 0), min(cols[-1] + 1 + pad, W))
