"""Kinematics-based foreground in 3D: link origins seed a region grown over the organized point cloud.

1. Depth test (the paper's): each link origin, in the camera frame at depth z, is projected
   to pixel (u, v); it seeds where the measured depth in a small window around it satisfies
   ``D <= z + lambda`` (lambda 200 mm). Origins behind the camera or outside the image seed
   nothing. Points along each link's axis are tested the same way, so a link whose origin has
   no reading still seeds.
2. Candidates: valid 3D points inside the robot's volumes — a bounding cylinder per link,
   fitted to the URDF's visual geometry and posed by FK — plus a larger region at the gripper
   when it holds an object; points below the robot's base plane (table, mount plate, floor)
   are dropped.
3. Region growing: candidates join their 8-neighbours (and neighbours across one missing pixel)
   while the 3D distance stays below a threshold growing with depth; connected components
   (scipy.sparse.csgraph) that contain a seed are foreground.
4. The result, in image space, is ``M0``.

The paper's variant (``segmenter='felzenszwalb'``): Felzenszwalb's graph segmentation of the
depth image (sigma 0.5, k 800); segments containing a seed pixel are foreground.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .camera import Camera
from .contract import REFERENCE_WIDTH_PX
from .errors import check_choice, check_number
from .geometry import back_project, in_image, pixel_rays, project
from .robot import RobotModel
from .transforms import apply_T, inv_T

SEGMENTERS = ("region", "felzenszwalb")
"""``ForegroundConfig.segmenter``: 3D region growing, or the paper's Felzenszwalb segmentation of the depth image."""


@dataclass(frozen=True)
class ForegroundConfig:
    """Thresholds of the 3D foreground; units in the names, sources in the docstrings."""

    lambda_m: float = 0.200
    """Depth test margin: a link seeds where D <= z + lambda (paper: 200 mm)."""
    axis_seed_points: int = 5
    """Points along each link cylinder's axis that are depth-tested as seeds too (besides the link origins)."""
    seed_window_px: int = 7
    """Side of the window around a projected link origin whose readings decide the test, px at 640 wide."""
    seed_min_fraction: float = 0.5
    """Fraction of the window's valid readings that must pass the test (one noisy reading does not decide)."""
    link_radius_default_m: float = 0.08
    """Capsule radius of a link without geometry in the URDF, m."""
    link_radius_margin_m: float = 0.015
    """Added to each link's cylinder radius and length: calibration error and depth noise, m
    (measured on the real Med7 frames: 0.015 m gives IoU 0.900, 0.03 m 0.894, 0 m 0.85)."""
    link_radius_percentile: float = 95.0
    """Percentile of a link's surface distances to its axis taken as the cylinder radius (robust to odd vertices)."""
    held_object_radius_m: float = 0.30
    """Sphere around the grasp point that may hold an object (object sweeps), m: a YCB hammer or
    spatula held at its handle reaches 0.25 m from the grasp (0.2 m cut the hammer's head)."""
    grasp_offset_m: float = 0.08
    """Distance from the gripper link's origin along its z axis to the sphere's centre, m."""
    grasp_seed_radius_m: float = 0.0
    """Object sweeps: readings within this of the gripper's approach axis (its z), from the grasp point out to
    ``grasp_seed_reach_m`` beyond it, seed too, m: a held object need not touch the visible arm in depth (a thin
    handle without readings inside the fingers, fingertips hiding the contact, an object held a few cm clear).
    0 = link seeds only (the paper's); collect's pass 1 sets ``RelabelConfig.grasp_seed_radius_m`` when pass 2
    follows."""
    mesh_seed_margin_m: float = 0.02
    """Where no link origin or axis point seeds (all out of the image, or without readings) but the robot's link
    volumes project into the image, readings within this of its rendered meshes seed instead, m (the model check's
    ``agree_margin_m``: a reading that close lies on the robot); with no reading on them at all, an arm or background
    frame's robot is its rendered meshes where no reading lies farther off them than this (the demo's background
    frame 000019: 806 px of the robot 6 cm before the lens, nearer than the sensor reads, were all background).
    0: neither."""
    grasp_seed_reach_m: float = 0.25
    """How far beyond the grasp point along the approach axis readings may seed the held object, m: most of the
    held-object sphere (a spoon held 3 cm clear of the fingers has readings only on its bowl, 20 cm out; 0.10 m
    missed it on the synthetic held-clear sweeps, 0.25 m found it and changed nothing on the others)."""
    base_plane_margin_m: float = 0.01
    """Points lower than this above the robot's base plane (z = 0 of the root link) are not robot, m."""
    grow_step_base_m: float = 0.006
    """Region growing: largest 3D step between neighbouring pixels, constant part (depth noise), m."""
    grow_step_footprints: float = 7.0
    """Depth-proportional part of that step, in pixel footprints z / f (1.9 mm at 1 m for f = 525 px):
    a surface inclined up to ~80 degrees to the ray stays connected."""
    segmenter: str = "region"
    """One of ``SEGMENTERS``: 'region' (3D region growing) or 'felzenszwalb' (the paper's depth-image segmentation)."""
    felzenszwalb_sigma: float = 0.5
    """Gaussian pre-smoothing of the depth image, px (paper: 0.5)."""
    felzenszwalb_k: float = 800.0
    """Felzenszwalb's scale k (paper: 800), on depth in millimetres."""
    felzenszwalb_min_size_px: int = 50
    """Smallest Felzenszwalb segment, px."""

    def __post_init__(self) -> None:
        check_choice(self, "segmenter", self.segmenter, SEGMENTERS)
        for name in ("lambda_m", "link_radius_default_m", "held_object_radius_m", "felzenszwalb_k"):
            check_number(self, name, getattr(self, name), 0, low_open=True)
        for name in ("link_radius_margin_m", "grasp_seed_radius_m", "grasp_seed_reach_m", "mesh_seed_margin_m",
                     "grow_step_base_m", "grow_step_footprints", "felzenszwalb_sigma"):
            check_number(self, name, getattr(self, name), 0)
        for name in ("grasp_offset_m", "base_plane_margin_m"):  # signed: along the gripper's z, above the base plane
            check_number(self, name, getattr(self, name))
        check_number(self, "seed_min_fraction", self.seed_min_fraction, 0, 1)
        check_number(self, "link_radius_percentile", self.link_radius_percentile, 0, 100)
        check_number(self, "seed_window_px", self.seed_window_px, 1, integer=True)
        for name in ("axis_seed_points", "felzenszwalb_min_size_px"):
            check_number(self, name, getattr(self, name), 0, integer=True)


@dataclass(frozen=True, eq=False)
class LinkVolumes:
    """The robot as one bounding cylinder per link, in the link's own frame.

    Cylinder i belongs to ``links[i]``: axis from ``starts_link[i]`` to ``ends_link[i]`` (3,) m,
    radius ``radii_m[i]`` and flat caps (a point within the radius of the axis *segment*).
    """

    links: tuple[str, ...]
    starts_link: np.ndarray
    ends_link: np.ndarray
    radii_m: np.ndarray


@dataclass(frozen=True, eq=False)
class Foreground:
    """The foreground of one frame.

    Attributes:
        mask: (H, W) bool, M0.
        seeded_links: links whose origin passed the depth test (and seeded a region).
        tested_links: links whose origin projected into the image in front of the camera.
        seed_pixels: (K, 2) int (v, u) pixels that seeded.
        held_region: (H, W) bool where a held object can be (object sweeps): points inside the
            held-object sphere, and pixels without a reading inside its image disk; None otherwise.
    """

    mask: np.ndarray
    seeded_links: tuple[str, ...]
    tested_links: tuple[str, ...]
    seed_pixels: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), int))
    held_region: np.ndarray | None = None


def link_volumes(robot: RobotModel, config: ForegroundConfig = ForegroundConfig()) -> LinkVolumes:
    """A bounding cylinder per link fitted to its visual geometry (principal axis, extent, radius).

    The axis is the principal direction of the link's surface points; the cylinder spans their
    extent along it and its radius is the ``link_radius_percentile`` of their distances to it,
    both widened by ``link_radius_margin_m``. Flat caps keep it from reaching past the link's
    end (a tool on the flange that the URDF does not model stays out). A link without geometry
    gets capsule-like cylinders of the default radius from its origin to each child's origin.
    """
    surface: dict[str, list[np.ndarray]] = {}
    for visual in robot.visual_meshes:
        surface.setdefault(visual.link, []).append(np.asarray(visual.mesh.vertices))
    T = robot.forward_kinematics(robot.joint_vector({}))
    margin = config.link_radius_margin_m
    links, starts, ends, radii = [], [], [], []
    for link in robot.link_names:
        if link in surface:
            points = np.concatenate(surface[link])
            center = points.mean(axis=0)
            axis = np.linalg.svd(points - center, full_matrices=False)[2][0]
            t = (points - center) @ axis
            perpendicular = np.linalg.norm((points - center) - t[:, None] * axis, axis=1)
            links.append(link)
            starts.append(center + (t.min() - margin) * axis)
            ends.append(center + (t.max() + margin) * axis)
            radii.append(float(np.percentile(perpendicular, config.link_radius_percentile)) + margin)
        else:
            T_link_base = inv_T(T[link])
            for child in robot.children[link]:
                links.append(link)
                starts.append(np.zeros(3))
                ends.append(apply_T(T_link_base, T[child][:3, 3]))
                radii.append(config.link_radius_default_m)
    return LinkVolumes(tuple(links), np.array(starts), np.array(ends), np.array(radii))


def seed_links(depth_m: np.ndarray, origins_camera: np.ndarray, camera: Camera,
               config: ForegroundConfig = ForegroundConfig()) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """The paper's depth test for each link origin (L, 3) in the camera frame.

    Returns (tested (L,) bool — projected into the image in front of the camera; seeded (L,) bool;
    per link the (k, 2) (v, u) window pixels whose readings passed).
    """
    uv, z = project(origins_camera, camera)
    half = max(1, round(config.seed_window_px * camera.width / REFERENCE_WIDTH_PX) // 2)
    tested = np.zeros(len(origins_camera), bool)
    seeded = np.zeros(len(origins_camera), bool)
    pixels: list[np.ndarray] = []
    for i, ((u, v), depth) in enumerate(zip(uv, z)):
        if not (depth > 0 and np.isfinite(u)):
            pixels.append(np.zeros((0, 2), int))
            continue
        u, v = int(round(u)), int(round(v))
        if not (0 <= u < camera.width and 0 <= v < camera.height):
            pixels.append(np.zeros((0, 2), int))
            continue
        tested[i] = True
        v0, v1, u0, u1 = (max(v - half, 0), min(v + half + 1, camera.height), max(u - half, 0),
                          min(u + half + 1, camera.width))
        window = depth_m[v0:v1, u0:u1]
        valid = np.isfinite(window)
        passing = valid & (window <= depth + config.lambda_m)
        if valid.any() and passing.sum() >= config.seed_min_fraction * valid.sum():
            seeded[i] = True
            vv, uu = np.nonzero(passing)
            pixels.append(np.stack([vv + v0, uu + u0], axis=1))
        else:
            pixels.append(np.zeros((0, 2), int))
    return tested, seeded, pixels


def candidate_mask(points_camera: np.ndarray, T_camera_base: np.ndarray, segments_a: np.ndarray, segments_b: np.ndarray,
                   radii_m: np.ndarray, camera: Camera, config: ForegroundConfig = ForegroundConfig()) -> np.ndarray:
    """(H, W) bool: valid points inside a cylinder of the robot's volumes and above the base plane.

    ``points_camera`` (H, W, 3) organized cloud; cylinder axes (S, 3) -> (S, 3) in the camera
    frame with radii (S,), flat caps. Each cylinder examines only the pixels it can project to;
    cylinders nearer than every reading (the camera's own head) are skipped.
    """
    H, W = points_camera.shape[:2]
    z = points_camera[..., 2]
    valid = np.isfinite(z)
    mask = np.zeros((H, W), bool)
    if not valid.any():
        return mask
    z_min = float(np.min(z[valid]))
    T_base_camera = inv_T(T_camera_base)
    for a, b, r in zip(segments_a, segments_b, radii_m):
        if max(a[2], b[2]) + r < z_min:
            continue  # wholly nearer than the nearest reading
        v0, v1, u0, u1 = _cylinder_roi(a, b, r, camera, z_floor_m=z_min)
        if v0 >= v1 or u0 >= u1:
            continue
        ok = valid[v0:v1, u0:u1] & ~mask[v0:v1, u0:u1]
        points = points_camera[v0:v1, u0:u1][ok]
        if len(points) == 0:
            continue
        a32, ab = a.astype(np.float32), (b - a).astype(np.float32)
        relative = points - a32
        t = (relative @ ab) / np.float32(max(float(ab @ ab), 1e-12))
        offset = relative - t[:, None] * ab
        inside = (np.einsum("nk,nk->n", offset, offset) <= np.float32(r * r)) & (t >= 0.0) & (t <= 1.0)
        # Above the robot's base plane: z in the base frame.
        height = points @ T_base_camera[2, :3].astype(np.float32) + np.float32(T_base_camera[2, 3])
        inside &= height >= np.float32(config.base_plane_margin_m)
        block = mask[v0:v1, u0:u1]
        block[ok] = inside
    return mask


def _cylinder_roi(a: np.ndarray, b: np.ndarray, r: float, camera: Camera,
                  z_floor_m: float = 0.0) -> tuple[int, int, int, int]:
    """Image rows/columns (v0, v1, u0, u1) a cylinder a->b of radius r can cover (whole image if it reaches behind).

    ``z_floor_m``: only points at this depth or farther matter (the nearest reading of the frame): a cylinder that
    reaches behind the camera is cut there first, so its box stays bounded (the same points, fewer pixels examined).
    Without distortion only: the cut box's corners bound its image under a pinhole projection.
    """
    corners = np.array([[x, y, zz] for x in (-r, r) for y in (-r, r) for zz in (-r, r)])
    box = np.concatenate([a + corners, b + corners])
    if np.any(box[:, 2] <= 0.01):
        if z_floor_m <= 0.01 or camera.has_distortion:
            return 0, camera.height, 0, camera.width
        low, high = box.min(axis=0), box.max(axis=0)
        low[2] = max(low[2], z_floor_m)
        if low[2] > high[2]:
            return 0, 0, 0, 0
        box = np.array([[x, y, zz] for x in (low[0], high[0]) for y in (low[1], high[1]) for zz in (low[2], high[2])])
    uv, _ = project(box, camera)
    u0 = int(np.clip(np.floor(uv[:, 0].min()), 0, camera.width))
    u1 = int(np.clip(np.ceil(uv[:, 0].max()) + 1, 0, camera.width))
    v0 = int(np.clip(np.floor(uv[:, 1].min()), 0, camera.height))
    v1 = int(np.clip(np.ceil(uv[:, 1].max()) + 1, 0, camera.height))
    return v0, v1, u0, u1


#: Neighbour offsets (dv, du) of region growing: 8-connectivity, plus steps over one missing pixel.
GROW_OFFSETS = ((0, 1), (1, 0), (1, 1), (1, -1), (0, 2), (2, 0))


def grow_regions(points_camera: np.ndarray, candidates: np.ndarray, seeds: np.ndarray, focal_px: float,
                 config: ForegroundConfig = ForegroundConfig()) -> np.ndarray:
    """(H, W) bool: candidate pixels connected to a seed pixel through small 3D steps.

    ``seeds`` (K, 2) (v, u); ``focal_px`` the camera's focal length. Two candidates are linked
    when their 3D distance is below ``grow_step_base_m + grow_step_footprints * z / focal_px``
    (times the pixel offset's length).
    """
    full_shape = candidates.shape
    if not candidates.any() or len(seeds) == 0:
        return np.zeros(full_shape, bool)
    rows_any, cols_any = np.flatnonzero(candidates.any(axis=1)), np.flatnonzero(candidates.any(axis=0))
    v0, v1, u0, u1 = rows_any[0], rows_any[-1] + 1, cols_any[0], cols_any[-1] + 1
    candidates, points_camera = candidates[v0:v1, u0:u1], points_camera[v0:v1, u0:u1]
    seeds = seeds - [v0, u0]
    seeds = seeds[(seeds[:, 0] >= 0) & (seeds[:, 0] < v1 - v0) & (seeds[:, 1] >= 0) & (seeds[:, 1] < u1 - u0)]
    H, W = candidates.shape
    index = np.full((H, W), -1, np.int64)
    nodes = np.flatnonzero(candidates.ravel())
    index.ravel()[nodes] = np.arange(len(nodes))
    z = points_camera[..., 2]
    rows, cols = [], []
    for dv, du in GROW_OFFSETS:
        a = (slice(0, H - dv), slice(max(0, -du), W - max(0, du)))
        b = (slice(dv, H), slice(max(0, du), W - max(0, -du)))
        both = candidates[a] & candidates[b]
        step = points_camera[a] - points_camera[b]
        distance2 = np.einsum("hwk,hwk->hw", step, step)
        limit = (config.grow_step_base_m + config.grow_step_footprints / focal_px * z[a]) * np.hypot(dv, du)
        linked = both & (distance2 <= limit**2)
        rows.append(index[a][linked])
        cols.append(index[b][linked])
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(len(nodes), len(nodes)))
    _, component = connected_components(graph, directed=False)
    seed_nodes = index[seeds[:, 0], seeds[:, 1]]
    seed_nodes = seed_nodes[seed_nodes >= 0]
    keep = np.zeros(component.max() + 1, bool)
    keep[component[seed_nodes]] = True
    mask = np.zeros(H * W, bool)
    mask[nodes[keep[component]]] = True
    out = np.zeros(full_shape, bool)
    out[v0:v1, u0:u1] = mask.reshape(H, W)
    return out


def felzenszwalb_foreground(depth_m: np.ndarray, seeds: np.ndarray,
                            config: ForegroundConfig = ForegroundConfig()) -> np.ndarray:
    """The paper's variant: Felzenszwalb segments of the depth image (mm, missing = 0) that contain a seed."""
    from skimage.segmentation import felzenszwalb

    depth_mm = np.nan_to_num(depth_m, nan=0.0) * 1000.0
    segments = felzenszwalb(depth_mm, scale=config.felzenszwalb_k, sigma=config.felzenszwalb_sigma,
                            min_size=config.felzenszwalb_min_size_px, channel_axis=None)
    if len(seeds) == 0:
        return np.zeros(depth_m.shape, bool)
    chosen = np.unique(segments[seeds[:, 0], seeds[:, 1]])
    return np.isin(segments, chosen) & np.isfinite(depth_m)


def segment_foreground(depth_m: np.ndarray, T_base_link: dict[str, np.ndarray], T_base_camera: np.ndarray,
                       robot: RobotModel, volumes: LinkVolumes, camera: Camera, gripper_link: str, holding: bool,
                       config: ForegroundConfig = ForegroundConfig(),
                       extra_seeds: np.ndarray | None = None) -> Foreground:
    """M0 for one frame.

    Args:
        depth_m: (H, W) float32 depth in metres, NaN = no reading.
        T_base_link: FK of every link, (4, 4) each; T_base_camera: (4, 4) the camera pose.
        volumes: from ``link_volumes``; gripper_link: the link that holds objects.
        holding: add the held-object sphere at the gripper (object sweeps).
        extra_seeds: (K, 2) (v, u) pixels that seed too (``mesh_seeds``: where no link origin or axis point does).
    """
    T_camera_base = inv_T(T_base_camera)
    links = robot.link_names
    origins = robot.link_origins_camera(T_base_link, T_base_camera, links)
    tested, seeded, windows = seed_links(depth_m, origins, camera, config)
    # Beyond the paper's link origins, points along each link's axis are tested the same way, so a
    # link whose origin reading is missing or occluded (an elbow nearer than the sensor's range) still seeds.
    T_camera_link = np.stack([T_camera_base @ T_base_link[link] for link in volumes.links])
    fractions = np.linspace(0.0, 1.0, config.axis_seed_points)
    axis_link = (volumes.starts_link[:, None]
                 + fractions[None, :, None] * (volumes.ends_link - volumes.starts_link)[:, None])
    axis_camera = np.einsum("sij,snj->sni", T_camera_link[:, :3, :3], axis_link) + T_camera_link[:, None, :3, 3]
    _, _, axis_windows = seed_links(depth_m, axis_camera.reshape(-1, 3), camera, config)
    windows = windows + axis_windows
    seed_pixels = np.concatenate(windows) if any(len(w) for w in windows) else np.zeros((0, 2), int)
    if extra_seeds is not None and len(extra_seeds):
        seed_pixels = np.concatenate([seed_pixels, np.asarray(extra_seeds, int).reshape(-1, 2)])
    held_region = None
    if holding:
        T_camera_gripper = T_camera_base @ T_base_link[gripper_link]
        held_center = apply_T(T_camera_gripper, np.array([0.0, 0.0, config.grasp_offset_m]))
        held_region = held_object_region(depth_m, camera, held_center, config.held_object_radius_m)
        if config.grasp_seed_radius_m > 0:
            reach = apply_T(T_camera_gripper, np.array([0.0, 0.0, config.grasp_offset_m + config.grasp_seed_reach_m]))
            seed_pixels = np.concatenate([seed_pixels, grasp_seeds(depth_m, camera, held_center, reach,
                                                                   config.grasp_seed_radius_m)])
    if config.segmenter == "felzenszwalb":
        mask = felzenszwalb_foreground(depth_m, seed_pixels, config)
    else:  # "region": ForegroundConfig accepts no other segmenter
        points = back_project(depth_m, camera)
        a = np.einsum("sij,sj->si", T_camera_link[:, :3, :3], volumes.starts_link) + T_camera_link[:, :3, 3]
        b = np.einsum("sij,sj->si", T_camera_link[:, :3, :3], volumes.ends_link) + T_camera_link[:, :3, 3]
        radii = volumes.radii_m
        if holding:  # a sphere: a cylinder of zero length would be empty, so one of length 2r along z
            r = config.held_object_radius_m
            axis = T_camera_gripper[:3, 2] * r
            a, b = np.vstack([a, held_center - axis]), np.vstack([b, held_center + axis])
            radii = np.append(radii, r)
        candidates = candidate_mask(points, T_camera_base, a, b, radii, camera, config)
        mask = grow_regions(points, candidates, seed_pixels, camera.fx, config)
    seeded_links = tuple(link for link, s in zip(links, seeded) if s)
    tested_links = tuple(link for link, t in zip(links, tested) if t)
    return Foreground(mask, seeded_links, tested_links, seed_pixels, held_region)


def volumes_box(T_base_link: dict[str, np.ndarray], T_base_camera: np.ndarray, volumes: LinkVolumes,
                camera: Camera, z_floor_m: float = 0.0) -> tuple[int, int, int, int] | None:
    """(v0, v1, u0, u1): the image box the robot's link volumes (which bound its meshes) project to, clipped to the
    image, or None when none does (the robot is out of view). Links whose origins all lie outside the image can
    still enter it (an arm reaching in from the edge); this tells where, from the meshes' extent, not the origins.
    ``z_floor_m``: only what lies at least this far matters (``_cylinder_roi``)."""
    T_camera_base = inv_T(T_base_camera)
    boxes = []
    for link, a_link, b_link, r in zip(volumes.links, volumes.starts_link, volumes.ends_link, volumes.radii_m):
        T_camera_link = T_camera_base @ T_base_link[link]
        a, b = apply_T(T_camera_link, a_link), apply_T(T_camera_link, b_link)
        if max(a[2], b[2]) + r <= 0:
            continue  # wholly behind the camera
        v0, v1, u0, u1 = _cylinder_roi(a, b, float(r), camera, z_floor_m=z_floor_m)
        if v1 > v0 and u1 > u0:
            boxes.append((v0, v1, u0, u1))
    if not boxes:
        return None
    box = np.array(boxes)
    return int(box[:, 0].min()), int(box[:, 1].max()), int(box[:, 2].min()), int(box[:, 3].max())


def mesh_seeds(depth_m: np.ndarray, robot_depth_m: np.ndarray, margin_m: float) -> np.ndarray:
    """(K, 2) (v, u) pixels whose reading lies within ``margin_m`` of the robot's rendered meshes (``robot_depth_m``
    (H, W) z-depth, NaN where no mesh): seeds for a frame where no link origin or axis point seeds (the arm enters the
    image from its edge)."""
    on_mesh = np.abs(depth_m - robot_depth_m) <= margin_m  # NaN (no reading or no mesh) compares False
    vv, uu = np.nonzero(on_mesh)
    return np.stack([vv, uu], axis=1)


def grasp_seeds(depth_m: np.ndarray, camera: Camera, start_camera: np.ndarray, end_camera: np.ndarray,
                radius_m: float) -> np.ndarray:
    """(K, 2) (v, u) pixels whose reading lies within ``radius_m`` of the segment ``start_camera`` -> ``end_camera``
    ((3,) each, camera frame, m): the held object's seeds along the approach axis beyond the grasp point."""
    v0, v1, u0, u1 = _cylinder_roi(start_camera, end_camera, radius_m, camera)
    if v0 >= v1 or u0 >= u1:
        return np.zeros((0, 2), int)
    points = pixel_rays(camera)[v0:v1, u0:u1] * depth_m[v0:v1, u0:u1, None]
    axis = (end_camera - start_camera).astype(np.float32)
    relative = points - start_camera.astype(np.float32)
    t = np.clip((relative @ axis) / max(float(axis @ axis), 1e-12), 0.0, 1.0)
    offset = relative - t[..., None] * axis
    near = np.einsum("hwk,hwk->hw", offset, offset) <= radius_m ** 2  # NaN (no reading) compares False
    vv, uu = np.nonzero(near)
    return np.stack([vv + v0, uu + u0], axis=1)


def held_object_region(depth_m: np.ndarray, camera: Camera, center_camera: np.ndarray, radius_m: float) -> np.ndarray:
    """(H, W) bool: pixels whose point lies within ``radius_m`` of ``center_camera`` (3,), camera frame, m;
    pixels without a reading count when their ray passes within ``radius_m`` of the centre.

    Both tests need the pixel's ray to pass within ``radius_m`` of the centre, so only the pixels the sphere's
    bounding cube projects to are examined (``sphere_roi``); the result is the same as over the whole frame.
    """
    region = np.zeros(depth_m.shape, bool)
    v0, v1, u0, u1 = sphere_roi(center_camera, radius_m, camera)
    if v0 >= v1 or u0 >= u1:
        return region
    rays = pixel_rays(camera)[v0:v1, u0:u1]
    depth = depth_m[v0:v1, u0:u1]
    points = rays * depth[..., None]
    inside = np.sum((points - center_camera) ** 2, axis=-1) < radius_m ** 2
    # Distance from the centre to each pixel's ray (through the origin): |c x r| / |r|.
    cross = np.cross(rays, center_camera.astype(np.float32))
    near_ray = np.sum(cross ** 2, axis=-1) < (radius_m ** 2) * np.sum(rays ** 2, axis=-1)
    region[v0:v1, u0:u1] = np.where(np.isfinite(depth), inside, near_ray & (center_camera[2] > 0))
    return region


def sphere_roi(center_camera: np.ndarray, radius_m: float, camera: Camera) -> tuple[int, int, int, int]:
    """Image rows/columns (v0, v1, u0, u1) holding every pixel whose ray passes within ``radius_m`` of
    ``center_camera``: the box of the sphere's bounding cube projected (a pinhole camera maps the cube's hull to
    the hull of its corners); the whole image when the cube reaches behind the camera or the lens distorts."""
    if camera.has_distortion:
        return 0, camera.height, 0, camera.width
    center = np.asarray(center_camera, float)
    return _cylinder_roi(center, center, radius_m, camera)


def grasp_pixel(T_base_link: dict[str, np.ndarray], T_base_camera: np.ndarray, gripper_link: str, camera: Camera,
                grasp_offset_m: float) -> np.ndarray | None:
    """(2,) pixel (u, v) where a held object sits (``grasp_offset_m`` along the gripper's z); None when out of view."""
    point = apply_T(inv_T(T_base_camera) @ T_base_link[gripper_link], np.array([0.0, 0.0, grasp_offset_m]))
    uv, z = project(point[None], camera)
    if z[0] <= 0 or not in_image(uv, camera)[0]:
        return None
    return uv[0]
