"""The viewer's scene: a collect output read into frozen numpy arrays in one frame, the robot's base frame.

Holds ``ViewConfig`` (layout and colours), the ``Cloud`` / ``FrameView`` / ``Scene`` dataclasses,
``build_scene`` (reads ``OUT/report.json``, ``OUT/labels``, ``OUT/clouds`` and the frame's sweep) and
the pure geometry behind it: labelled depth points and the camera frustum in the base frame,
even subsampling, the row layout of the clouds and the floor grid. Nothing here draws.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType

import numpy as np

from ..camera import Camera
from ..clouds import MESH_SUFFIX
from ..contract import LABEL_OBJECT, LABEL_ROBOT
from ..errors import InputError
from ..geometry import back_project
from ..imageio import read_label
from ..report import REPORT_FILE, CollectReport, read_report
from ..transforms import apply_T, make_T


@dataclass(frozen=True)
class ViewConfig:
    """How the scene is laid out and drawn. Every length is in metres."""

    cloud_gap_m: float = 0.10
    """Gap between neighbouring clouds' bounding boxes along the row (+x of the scene frame)."""
    cloud_row_gap_m: float = 0.30
    """Gap between the frame's geometry (robot, camera, points) and the row of clouds (along -y, towards the viewer)."""
    frustum_depth_m: float = 0.30
    """Distance from the camera centre at which the image corners are drawn (the frustum's far face)."""
    triad_length_m: float = 0.05
    """Length of each link frame's x / y / z axis lines."""
    max_frame_points: int = 20000
    """Most robot + object points of the frame drawn (evenly subsampled beyond it)."""
    max_cloud_points: int = 50000
    """Most points drawn per fused cloud (evenly subsampled beyond it)."""
    frame_point_size_m: float = 0.006
    """Drawn size of the frame's points (three.js PointsMaterial.size, world units)."""
    cloud_point_size_m: float = 0.003
    """Drawn size of the fused clouds' points."""
    label_size_m: float = 0.25
    """Width of a text label's square (the text fills its middle band)."""
    floor_step_m: float = 0.1
    """Spacing of the floor grid drawn on the base plane (z = 0) under the scene."""
    robot_rgb: tuple[int, int, int] = (40, 90, 200)
    """Colour of the frame's robot points (label 1)."""
    object_rgb: tuple[int, int, int] = (255, 120, 0)
    """Colour of the frame's object points (label 2)."""
    cloud_rgb: tuple[int, int, int] = (128, 128, 128)
    """Colour of a fused cloud whose PLY has no colours."""
    robot_mesh_rgb: tuple[int, int, int] = (175, 180, 190)
    """Colour of the robot's visual meshes where the URDF gives their link no material colour."""
    robot_mesh_opacity: float = 0.45
    """Opacity (0-1) of the robot's visual meshes: see-through, so the labelled points on them stay visible."""
    skeleton_rgb: tuple[int, int, int] = (60, 60, 60)
    """Colour of the lines joining each link's origin to its parent's."""
    frustum_rgb: tuple[int, int, int] = (20, 20, 20)
    """Colour of the camera frustum's lines."""
    floor_rgb: tuple[int, int, int] = (150, 155, 165)
    """Colour of the floor grid's lines."""
    background_top_rgb: tuple[int, int, int] = (236, 239, 243)
    background_bottom_rgb: tuple[int, int, int] = (178, 186, 199)
    """Meshcat's background gradient (light, so the labels' black text reads)."""
    view_margin: float = 1.15
    """The initial camera distance is this times the distance that fits the scene's bounding sphere."""
    view_ray_m: float = 0.15
    """Length of the line drawn from a cloud's centre towards each labelled frame's camera (its viewing direction)."""
    view_ray_rgb: tuple[int, int, int] = (90, 110, 150)
    planned_view_ray_rgb: tuple[int, int, int] = (20, 150, 60)
    """Colour of the viewing directions of a sweep that recorded a plan (``synth --plan``, sweep.json's ``plan``)."""

    def __post_init__(self) -> None:
        for name in ("cloud_gap_m", "cloud_row_gap_m", "frustum_depth_m", "triad_length_m", "frame_point_size_m",
                     "cloud_point_size_m", "label_size_m", "floor_step_m", "view_margin"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(None, name, "a positive number", value)
        for name in ("max_frame_points", "max_cloud_points"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) > 0):
                raise InputError(None, name, "a positive integer", getattr(self, name))


@dataclass(frozen=True, eq=False)
class Cloud:
    """One fused object model, placed in the scene.

    Attributes:
        name: the object's name (``clouds/<name>.ply``).
        points_gripper: (N, 3) float32 points in the gripper frame, metres (N may be 0 when only a mesh exists).
        colors_rgb: (N, 3) uint8 RGB of the points.
        T_scene_gripper: (4, 4) float64 where the cloud is drawn: its slot in the row (a translation).
        mesh_vertices_gripper: (V, 3) float32 mesh vertices in the gripper frame, metres, or None.
        mesh_faces: (F, 3) int32 vertex indices of the mesh's triangles, or None.
        mesh_colors_rgb: (V, 3) uint8 per-vertex colours, or None.
        source: the PLY file the points came from (or the mesh file).
    """

    name: str
    points_gripper: np.ndarray
    colors_rgb: np.ndarray
    T_scene_gripper: np.ndarray
    mesh_vertices_gripper: np.ndarray | None = None
    mesh_faces: np.ndarray | None = None
    mesh_colors_rgb: np.ndarray | None = None
    source: Path | None = None
    view_rays_gripper: np.ndarray | None = None
    """(V, 2, 3) float64: from the cloud's centre towards the camera of each labelled frame of its sweep (gripper
    frame, ``ViewConfig.view_ray_m`` long): where the object was seen from; None where the sweep is not at hand."""
    planned: bool = False
    """Its sweep recorded a plan (``python -m rslos3d.plan``, then ``synth --plan`` or a robot)."""

    def __post_init__(self) -> None:
        _check_array(self.points_gripper, (None, 3), "points_gripper", self.source)
        _check_array(self.colors_rgb, (len(self.points_gripper), 3), "colors_rgb", self.source)
        _check_array(self.T_scene_gripper, (4, 4), "T_scene_gripper", self.source)
        if (self.mesh_vertices_gripper is None) != (self.mesh_faces is None):
            raise InputError(self.source, "mesh", "both vertices and faces, or neither", "one of them")
        if self.mesh_vertices_gripper is not None:
            _check_array(self.mesh_vertices_gripper, (None, 3), "mesh_vertices_gripper", self.source)
            _check_array(self.mesh_faces, (None, 3), "mesh_faces", self.source)
            if self.mesh_colors_rgb is not None:
                _check_array(self.mesh_colors_rgb, (len(self.mesh_vertices_gripper), 3), "mesh_colors_rgb", self.source)

    def bounds_gripper(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi), each (3,) float64 metres: the bounding box of the points and mesh, gripper frame."""
        parts = [p for p in (self.points_gripper, self.mesh_vertices_gripper) if p is not None and len(p)]
        return _bounds(np.concatenate(parts)) if parts else (np.zeros(3), np.zeros(3))

    def bounds_scene(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) of the drawn cloud in the scene frame (its slot is a pure translation)."""
        lo, hi = self.bounds_gripper()
        return lo + self.T_scene_gripper[:3, 3], hi + self.T_scene_gripper[:3, 3]


@dataclass(frozen=True, eq=False)
class RobotVisual:
    """One of the URDF's visual meshes, in its link's frame: drawn under the link's pose, as Meshcat users expect.

    Attributes:
        link: the link it belongs to (a key of ``FrameView.T_base_link``).
        vertices_link: (V, 3) float32 metres, link frame.
        faces: (F, 3) int32 vertex indices.
        rgb: the URDF material colour (0-255), or None.
    """

    link: str
    vertices_link: np.ndarray
    faces: np.ndarray
    rgb: tuple[int, int, int] | None = None

    def __post_init__(self) -> None:
        _check_array(self.vertices_link, (None, 3), "vertices_link")
        _check_array(self.faces, (None, 3), "faces")


@dataclass(frozen=True, eq=False)
class FrameView:
    """One labelled frame in 3D, everything in the robot's base frame (the scene frame), metres.

    Attributes:
        sweep, id: the frame (``SWEEP/ID``).
        object: the held object's name (object sweeps) or None.
        T_base_link: link name -> (4, 4) float64 pose from forward kinematics at the frame's joints.
        link_pairs: (parent, child) link names: the lines of the robot's skeleton.
        T_base_camera: (4, 4) float64 camera pose (OpenCV optical frame).
        gripper_link: the sweep's gripper link (``T_base_link[gripper_link]`` holds the object).
        frustum_base: (8, 2, 3) float64 line segments: centre to each image corner, then the far rectangle.
        robot_points_base: (N, 3) float32 depth points labelled robot (1), subsampled.
        object_points_base: (M, 3) float32 depth points labelled object (2), subsampled.
        labelled_points: (robot, object) counts before subsampling.
    """

    sweep: str
    id: str
    object: str | None
    T_base_link: Mapping[str, np.ndarray]
    link_pairs: tuple[tuple[str, str], ...]
    T_base_camera: np.ndarray
    gripper_link: str
    frustum_base: np.ndarray
    robot_points_base: np.ndarray
    object_points_base: np.ndarray
    labelled_points: tuple[int, int]
    robot_visuals: tuple[RobotVisual, ...] = ()
    """The URDF's visual meshes (none when it has none), each drawn at ``T_base_link[visual.link]``."""

    def __post_init__(self) -> None:
        _check_array(self.T_base_camera, (4, 4), "T_base_camera")
        _check_array(self.frustum_base, (8, 2, 3), "frustum_base")
        _check_array(self.robot_points_base, (None, 3), "robot_points_base")
        _check_array(self.object_points_base, (None, 3), "object_points_base")
        if self.gripper_link not in self.T_base_link:
            raise InputError(None, "gripper_link", "a link with a pose in T_base_link", self.gripper_link)
        for parent, child in self.link_pairs:
            if parent not in self.T_base_link or child not in self.T_base_link:
                raise InputError(None, "link_pairs", "links with a pose in T_base_link", (parent, child))
        for visual in self.robot_visuals:
            if visual.link not in self.T_base_link:
                raise InputError(None, "robot_visuals", "visuals of links with a pose in T_base_link", visual.link)

    @property
    def name(self) -> str:
        return f"{self.sweep}/{self.id}"

    def bounds_base(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi), each (3,) float64 metres, of every drawn element of the frame, base frame."""
        parts = [np.stack([T[:3, 3] for T in self.T_base_link.values()]), self.frustum_base.reshape(-1, 3),
                 self.robot_points_base, self.object_points_base]
        return _bounds(np.concatenate([np.asarray(p, dtype=np.float64) for p in parts if len(p)]))


@dataclass(frozen=True, eq=False)
class Scene:
    """What ``show`` draws: the clouds, one frame (or None) and notes for the user (what was left out and why)."""

    clouds: tuple[Cloud, ...]
    frame: FrameView | None
    notes: tuple[str, ...] = ()
    config: ViewConfig = field(default_factory=ViewConfig)

    def cloud(self, name: str) -> Cloud | None:
        return next((c for c in self.clouds if c.name == name), None)

    def bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(lo, hi) of everything drawn, scene frame, metres; None for an empty scene."""
        boxes = [c.bounds_scene() for c in self.clouds]
        if self.frame is not None:
            boxes.append(self.frame.bounds_base())
        if not boxes:
            return None
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)


# ---------------------------------------------------------------------------------------------- building


def build_scene(out: str | Path, frame: str | None = None, config: ViewConfig = ViewConfig()) -> Scene:
    """The scene of the collect output folder ``out``.

    ``frame`` is ``SWEEP/ID`` of a labelled frame (default: the first labelled frame of the first
    object sweep, else of any sweep). Raises ``InputError`` when ``out/report.json`` is missing or
    malformed, or ``frame`` is not a labelled frame of the report. A frame whose sweep folder moved
    (or whose images, URDF or label cannot be read) is left out with a note; so are unreadable clouds.
    """
    out = Path(out)
    report_path = out / REPORT_FILE
    report = read_report(report_path)
    notes: list[str] = []
    chosen = _choose_frame(report, frame, report_path)
    frame_view = None
    if chosen is None:
        notes.append(f"no labelled frame in {report_path}: only the clouds are shown")
    else:
        name, frame_id = chosen
        try:
            root = report.sweeps[name].root
            if root is None:
                raise InputError(report_path, f"sweeps.{name}.root", "the sweep's folder (an older collect wrote none)",
                                 None)
            frame_view = frame_view_of(out, name, frame_id, Path(root), config)
        except InputError as error:
            notes.append(f"frame {name}/{frame_id} left out: {error}")
    clouds, cloud_notes = read_clouds(out / "clouds", config)
    clouds = [with_view_rays(out, report, cloud, config) for cloud in clouds]
    notes += cloud_notes
    if not clouds and not cloud_notes:
        notes.append(f"no fused clouds in {out / 'clouds'} (fusion has not run): only the frame is shown")
    frame_box = frame_view.bounds_base() if frame_view is not None else None
    return Scene(layout_clouds(clouds, frame_box, config), frame_view, tuple(notes), config)


def with_view_rays(out: Path, report: CollectReport, cloud: Cloud, config: ViewConfig) -> Cloud:
    """``cloud`` with the viewing directions of its sweep's labelled frames (``Cloud.view_rays_gripper``: FK of each
    frame's joints), and whether the sweep recorded a plan; as it is where the sweep or its fusion entry is not at
    hand."""
    from ..imageio import read_json
    from ..robot import RobotModel
    from ..sweep import read_sweep
    from ..transforms import inv_T

    try:
        fusion = read_json(out / "clouds" / "fusion.json")
        entry = next(e for e in fusion["objects"].values() if str(e.get("cloud", "")).removesuffix(".ply") ==
                     cloud.name)
        sweep_report = report.sweeps[entry["sweep"]]
        sweep = read_sweep(sweep_report.root)
        robot = RobotModel(sweep.robot.urdf)
    except (InputError, OSError, KeyError, StopIteration, TypeError, AttributeError):
        return cloud
    labelled = {o.id for o in sweep_report.outcomes if o.status == "labelled"}
    frames = [f for f in sweep.frames if f.id in labelled]
    if not frames:
        return cloud
    T = robot.forward_kinematics(np.array([robot.joint_vector(f.joints) for f in frames]))
    T_gripper_camera = inv_T(T[sweep.robot.gripper_link]) @ robot.camera_pose(T, sweep.camera)
    lo, hi = cloud.bounds_gripper()
    centre = (lo + hi) / 2
    towards = T_gripper_camera[:, :3, 3] - centre
    towards /= np.maximum(np.linalg.norm(towards, axis=1, keepdims=True), 1e-9)
    rays = np.stack([np.repeat(centre[None], len(towards), 0), centre + config.view_ray_m * towards], axis=1)
    return replace(cloud, view_rays_gripper=_frozen(rays), planned="plan" in sweep.extra)


def _choose_frame(report: CollectReport, frame: str | None, report_path: Path) -> tuple[str, str] | None:
    valid = report.labelled_frames()
    if frame is None:
        return valid[0] if valid else None
    parts = frame.split("/")
    if len(parts) != 2 or not all(parts):
        raise InputError(None, "--frame", "SWEEP/ID, e.g. " + ("/".join(valid[0]) if valid else "object_mug/000000"),
                         frame)
    if tuple(parts) not in valid:
        shown = ", ".join("/".join(v) for v in valid[:5]) + (f" (and {len(valid) - 5} more)" if len(valid) > 5 else "")
        sweep = report.sweeps.get(parts[0])
        skipped = sweep.outcome(parts[1]) if sweep is not None else None
        got = frame if skipped is None else f"{frame} (skipped: {skipped.reason})"
        raise InputError(report_path, "--frame", f"a labelled frame of the report: {shown or 'none is labelled'}", got)
    return parts[0], parts[1]


def frame_view_of(out: Path, sweep_name: str, frame_id: str, sweep_root: Path,
                  config: ViewConfig = ViewConfig()) -> FrameView:
    """The frame ``sweep_name/frame_id`` of collect output ``out`` in 3D (sweep read from ``sweep_root``).

    Raises ``InputError`` when the sweep folder, its images or URDF, or the label file cannot be read.
    """
    from ..robot import RobotModel
    from ..sweep import read_sweep

    if not (sweep_root / "sweep.json").is_file():
        raise InputError(sweep_root, None, "the sweep folder report.json names (moved or deleted?)", "no sweep.json")
    sweep = read_sweep(sweep_root)
    index = next((i for i, f in enumerate(sweep.frames) if f.id == frame_id), None)
    if index is None:
        raise InputError(sweep.json_path, "frames", f"a frame with id '{frame_id}' (the report's)", "none")
    record = sweep.frames[index]
    robot = RobotModel(sweep.robot.urdf)
    q = robot.joint_vector(record.joints, sweep.json_path, f"frames[{index}].joints")
    T_base_link = robot.forward_kinematics(q)
    if sweep.robot.gripper_link not in T_base_link:
        raise InputError(sweep.json_path, "robot.gripper_link", f"a link of {robot.urdf_path.name}",
                         sweep.robot.gripper_link)
    T_base_camera = robot.camera_pose(T_base_link, sweep.camera)
    labels = read_label(out / "labels" / sweep_name / f"{frame_id}.png")
    if labels.shape != (sweep.camera.height, sweep.camera.width):
        raise InputError(out / "labels" / sweep_name / f"{frame_id}.png", None,
                         f"{sweep.camera.width}x{sweep.camera.height} labels (the camera's size)",
                         f"{labels.shape[1]}x{labels.shape[0]}")
    robot_base, object_base = labelled_points_base(sweep.load_depth_m(record), labels, sweep.camera, T_base_camera)
    pairs = tuple((parent, child) for parent, children in robot.children.items() for child in children
                  if parent in T_base_link and child in T_base_link)
    return FrameView(
        sweep=sweep_name, id=frame_id, object=sweep.object,
        T_base_link=MappingProxyType({k: _frozen(v) for k, v in T_base_link.items()}), link_pairs=pairs,
        T_base_camera=_frozen(T_base_camera), gripper_link=sweep.robot.gripper_link,
        frustum_base=_frozen(frustum_lines_base(sweep.camera, T_base_camera, config.frustum_depth_m)),
        robot_points_base=_frozen(subsample(robot_base,
                                            _share(len(robot_base), len(object_base), config.max_frame_points))),
        object_points_base=_frozen(subsample(object_base,
                                             _share(len(object_base), len(robot_base), config.max_frame_points))),
        labelled_points=(len(robot_base), len(object_base)),
        robot_visuals=robot_visuals(robot, T_base_link),
    )


def robot_visuals(robot, T_base_link: Mapping[str, np.ndarray]) -> tuple[RobotVisual, ...]:
    """The visual meshes of ``robot`` (a ``RobotModel``) whose links have a pose in ``T_base_link``, link frames."""
    visuals = []
    for visual in robot.visual_meshes:
        if visual.link in T_base_link:
            rgb = None if visual.rgba is None else tuple(int(round(255 * c)) for c in np.asarray(visual.rgba)[:3])
            visuals.append(RobotVisual(visual.link, _frozen(np.asarray(visual.mesh.vertices, np.float32)),
                                       _frozen(np.asarray(visual.mesh.faces, np.int32)), rgb))
    return tuple(visuals)


def labelled_points_base(depth_m: np.ndarray, labels: np.ndarray, camera: Camera,
                         T_base_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Depth points labelled robot and object, in the base frame.

    Args:
        depth_m: (H, W) float z-depth, metres, NaN = no reading.
        labels: (H, W) uint8 labels (1 robot, 2 object).
        camera: the camera the depth is registered to.
        T_base_camera: (4, 4) camera pose in the base frame.
    Returns:
        (robot (N, 3), object (M, 3)) float32 points in the base frame, metres, in pixel order.
    """
    points_camera = back_project(depth_m, camera)
    valid = np.all(np.isfinite(points_camera), axis=-1)
    return tuple(apply_T(T_base_camera, points_camera[valid & (labels == value)].astype(np.float64)).astype(np.float32)
                 for value in (LABEL_ROBOT, LABEL_OBJECT))


def frustum_lines_base(camera: Camera, T_base_camera: np.ndarray, depth_m: float) -> np.ndarray:
    """The camera's viewing pyramid as (8, 2, 3) float64 line segments in the base frame, metres.

    Four lines from the camera centre to the image corners (the outer pixel edges) at z =
    ``depth_m``, then the four edges of that rectangle. Pinhole model: distortion is not drawn.
    """
    corners_px = np.array([[-0.5, -0.5], [camera.width - 0.5, -0.5], [camera.width - 0.5, camera.height - 0.5],
                           [-0.5, camera.height - 0.5]])
    rays = np.linalg.solve(camera.K, np.column_stack([corners_px, np.ones(4)]).T).T  # z = 1
    corners_base = apply_T(T_base_camera, rays * depth_m)
    centre_base = T_base_camera[:3, 3]
    spokes = [(centre_base, c) for c in corners_base]
    rim = [(corners_base[i], corners_base[(i + 1) % 4]) for i in range(4)]
    return np.array(spokes + rim, dtype=np.float64)


def subsample(points: np.ndarray, max_points: int) -> np.ndarray:
    """At most ``max_points`` rows of ``points`` (N, ...), evenly spaced in order (deterministic)."""
    if len(points) <= max_points:
        return points
    return points[np.linspace(0, len(points) - 1, max_points).round().astype(np.int64)]


def _share(n: int, other: int, total: int) -> int:
    """This set's part of ``total`` points when ``n`` and ``other`` points share it in proportion (>= 1 each)."""
    if n + other <= total:
        return max(n, 1)
    return max(1, int(total * n / (n + other)))


def read_clouds(folder: Path, config: ViewConfig = ViewConfig()) -> tuple[list[Cloud], list[str]]:
    """The fused clouds (and meshes) of ``folder`` (``<object>.ply``, ``<object>_mesh.ply``), by name, unplaced.

    Returns (clouds, notes): a file Open3D cannot read, or one with no points, is left out with a note.
    """
    import open3d as o3d

    if not folder.is_dir():
        return [], []
    files = sorted(p for p in folder.glob("*.ply") if p.is_file())
    names = sorted({p.stem.removesuffix(MESH_SUFFIX) for p in files})
    clouds, notes = [], []
    for name in names:
        cloud_path, mesh_path = folder / f"{name}.ply", folder / f"{name}{MESH_SUFFIX}.ply"
        points = np.zeros((0, 3), np.float32)
        colors = np.zeros((0, 3), np.uint8)
        if cloud_path.is_file():
            cloud = o3d.io.read_point_cloud(str(cloud_path))
            points = np.asarray(cloud.points, dtype=np.float32)
            keep = np.all(np.isfinite(points), axis=1)
            if cloud.has_colors():
                colors = _to_uint8(np.asarray(cloud.colors)[keep])
            else:
                colors = np.tile(np.array(config.cloud_rgb, np.uint8), (int(keep.sum()), 1))
            points = points[keep]
            keep_sub = subsample(np.arange(len(points)), config.max_cloud_points)
            points, colors = points[keep_sub], colors[keep_sub]
            if not len(points):
                notes.append(f"{cloud_path}: no points Open3D could read; cloud '{name}' not shown")
        vertices = faces = mesh_colors = None
        if mesh_path.is_file():
            mesh = o3d.io.read_triangle_mesh(str(mesh_path))
            if len(mesh.triangles) and np.all(np.isfinite(np.asarray(mesh.vertices))):
                vertices = np.asarray(mesh.vertices, dtype=np.float32)
                faces = np.asarray(mesh.triangles, dtype=np.int32)
                mesh_colors = _to_uint8(np.asarray(mesh.vertex_colors)) if mesh.has_vertex_colors() else None
            else:
                notes.append(f"{mesh_path}: no triangles Open3D could read; mesh of '{name}' not shown")
        if len(points) or vertices is not None:
            source = cloud_path if len(points) else mesh_path
            clouds.append(Cloud(name, _frozen(points), _frozen(colors), np.eye(4), _frozen(vertices), _frozen(faces),
                                _frozen(mesh_colors), source))
    return clouds, notes


def layout_clouds(clouds: list[Cloud] | tuple[Cloud, ...], frame_box: tuple[np.ndarray, np.ndarray] | None,
                  config: ViewConfig = ViewConfig()) -> tuple[Cloud, ...]:
    """Places ``clouds`` side by side along the scene's +x, ``config.cloud_gap_m`` between bounding boxes.

    The row starts at x = the frame's lowest x (0 without a frame), stands on z = 0 (the base
    plane), and lies ``config.cloud_row_gap_m`` beyond the frame's smallest y, on the side the
    initial view looks from (centred on y = 0 without a frame). Only ``T_scene_gripper`` (a
    translation) changes.
    """
    if not clouds:
        return ()
    boxes = [c.bounds_gripper() for c in clouds]
    depth_y = max(hi[1] - lo[1] for lo, hi in boxes)
    x = frame_box[0][0] if frame_box is not None else 0.0
    y_centre = frame_box[0][1] - config.cloud_row_gap_m - depth_y / 2 if frame_box is not None else 0.0
    placed = []
    for cloud, (lo, hi) in zip(clouds, boxes, strict=True):
        t = np.array([x - lo[0], y_centre - (lo[1] + hi[1]) / 2, -lo[2]])
        placed.append(replace(cloud, T_scene_gripper=_frozen(make_T(t=t))))
        x += (hi[0] - lo[0]) + config.cloud_gap_m
    return tuple(placed)


def floor_grid_lines(bounds: tuple[np.ndarray, np.ndarray], step_m: float) -> np.ndarray:
    """(S, 2, 3) float64 line segments of a square-celled grid on z = 0 covering ``bounds`` (lo, hi) in x and y,
    widened to whole ``step_m`` cells with one cell of margin."""
    lo = np.floor(np.asarray(bounds[0][:2]) / step_m - 1) * step_m
    hi = np.ceil(np.asarray(bounds[1][:2]) / step_m + 1) * step_m
    xs = np.arange(round((hi[0] - lo[0]) / step_m) + 1) * step_m + lo[0]
    ys = np.arange(round((hi[1] - lo[1]) / step_m) + 1) * step_m + lo[1]
    along_y = [((x, lo[1], 0.0), (x, hi[1], 0.0)) for x in xs]
    along_x = [((lo[0], y, 0.0), (hi[0], y, 0.0)) for y in ys]
    return np.array(along_y + along_x, dtype=np.float64)


def _to_uint8(colors: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(np.asarray(colors, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)


def _frozen(array: np.ndarray | None) -> np.ndarray | None:
    if array is None:
        return None
    array = np.array(array)  # a copy the caller cannot change
    array.setflags(write=False)
    return array


def _bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return points.min(axis=0), points.max(axis=0)


def _check_array(array: object, shape: tuple, name: str, source: object = None) -> None:
    if not isinstance(array, np.ndarray) or array.ndim != len(shape) or any(
            want is not None and got != want for want, got in zip(shape, array.shape, strict=True)):
        described = f"an array of shape {array.shape}" if isinstance(array, np.ndarray) else type(array).__name__
        raise InputError(source, name, f"an array of shape {tuple('N' if s is None else s for s in shape)}", described)
