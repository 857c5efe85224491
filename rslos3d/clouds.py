"""``OUT/clouds/``: each object sweep's labelled frames fused into a cloud and mesh in the gripper frame.

Reads what ``collect`` wrote (``labels/<sweep>/<id>.png``, object = 2) or, for measuring the
fusion stage alone, the sweeps' ground truth (``gt/``); poses come from forward kinematics at
each frame's joints (``T_gripper_camera = inv(T_base_gripper) @ T_base_camera``). Writes::

    clouds/<object>.ply         coloured point cloud, gripper frame, metres (FusionConfig.cloud_source)
    clouds/<object>_mesh.ply    the TSDF's triangle mesh
    clouds/fusion.json          per object: views used and skipped (with reasons), timings, and the
                                Chamfer / F-score against the true mesh where the sweep names one

A sweep whose object appears in no other sweep writes ``<object>.ply``; objects held in several
sweeps (another grasp each, so their gripper frames differ) write ``<object>-<sweep>.ply``.
An object with fewer than ``min_views`` usable views writes no cloud and says why.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from .contract import LABEL_OBJECT
from .errors import InputError
from .fusion import FusedObject, FusionConfig, View, fuse_views
from .imageio import read_json, read_label, write_bytes_atomic, write_json_atomic
from .metrics import surface_scores_on
from .robot import RobotModel
from .robot_render import render_robot, robot_mesh
from .sweep import Sweep, finite_joints
from .transforms import as_rigid_T, inv_T

MASK_SOURCES = ("labels", "gt")
FUSION_FORMAT = "rslos3d.fusion/1"
MESH_SUFFIX = "_mesh"
"""A fused object's triangle mesh is ``clouds/<object>_mesh.ply``, beside its cloud."""
SCORE_THRESHOLDS_M = (0.002, 0.005, 0.010)
"""Distances the fused clouds are scored at (the issue's target is at 5 mm)."""
SURFACE_SAMPLES = 100_000
"""Points spread over the true mesh to score recall on."""
OBSERVED_DEPTH_TOLERANCE_M = 0.005
"""A true-surface point counts as observed when some view's object pixel reads its depth to within this."""


def cloud_names(sweeps: Sequence[Sweep]) -> dict[str, str]:
    """Sweep name -> cloud file stem for the object sweeps (``<object>``, or ``<object>-<sweep>`` when shared)."""
    objects = [s.object for s in sweeps if s.kind == "object"]
    return {s.name: (s.object if objects.count(s.object) == 1 else f"{s.object}-{s.name}")
            for s in sweeps if s.kind == "object"}


HeldImages = Callable[[str], tuple[np.ndarray | None, np.ndarray | None]]
"""frame id -> (its label image, its depth (H, W) m) where the caller holds them (either None: read from the files)."""


def sweep_views(sweep: Sweep, robot: RobotModel, out: Path, source: str = "labels",
                render_robot_model: bool = False, with_rgb: bool = True,
                held: HeldImages | None = None) -> Iterator[View | tuple[str, str]]:
    """The sweep's frames as ``View``s (object mask from ``out/labels`` or ``gt/``), or (key, reason) when unusable.

    ``render_robot_model``: each view also carries the robot's visual meshes rendered at its FK
    (``View.robot_depth_m``), when the URDF has any; ``with_rgb`` False: the rgb is not read (a black image stands
    in, for uses that look at masks and depth only); ``held``: frame id -> (its label image, its depth) where the
    caller holds them (either None: read), the same arrays reading would give.
    """
    if source not in MASK_SOURCES:
        raise ValueError(f"source: expected one of {MASK_SOURCES}, got {source!r}")
    gripper = sweep.robot.gripper_link
    mesh = robot_mesh(robot) if render_robot_model else None
    for frame in sweep.frames:
        key = f"{sweep.name}/{frame.id}"
        path = out / "labels" / sweep.name / f"{frame.id}.png" if source == "labels" else sweep.gt_path(frame.id)
        if not path.exists():
            yield key, f"no {'label' if source == 'labels' else 'ground truth'} file {path.name}"
            continue
        if not finite_joints(frame):
            yield key, "joint readings not finite"
            continue
        labels, depth_m = held(frame.id) if held is not None else (None, None)
        try:
            labels = read_label(path) if labels is None else labels
            depth_m = sweep.load_depth_m(frame) if depth_m is None else depth_m
            rgb = sweep.load_rgb(frame) if with_rgb else np.zeros((*depth_m.shape, 3), np.uint8)
            if labels.shape != depth_m.shape:
                raise InputError(path, "size", f"{depth_m.shape[1]}x{depth_m.shape[0]} like the depth image",
                                 f"{labels.shape[1]}x{labels.shape[0]}")
        except InputError as error:
            yield key, str(error)
            continue
        T_base_link = robot.forward_kinematics(robot.joint_vector(frame.joints, sweep.json_path))
        T_base_camera = robot.camera_pose(T_base_link, sweep.camera)
        robot_depth_m = render_robot(mesh, T_base_link, T_base_camera, sweep.camera).depth_m if mesh else None
        yield View(depth_m, rgb, labels == LABEL_OBJECT, inv_T(T_base_link[gripper]) @ T_base_camera,
                   sweep.camera, key, robot_depth_m)


def true_surface(sweep: Sweep) -> tuple[np.ndarray, np.ndarray] | None:
    """The object's true mesh in the gripper frame, (V, 3) m and (F, 3), from the optional ``synth`` field, or None.

    ``synth.object_mesh`` (a path relative to sweep.json) and ``synth.T_gripper_object`` (4x4) are
    written by ``rslos3d.synth``; recorded sweeps have no such field.
    """
    import trimesh

    synth = sweep.extra.get("synth")
    if not isinstance(synth, dict) or "object_mesh" not in synth or "T_gripper_object" not in synth:
        return None
    path = (sweep.root / synth["object_mesh"]).resolve()
    if not path.exists():
        raise InputError(sweep.json_path, "synth.object_mesh", "an existing mesh file", str(path))
    T_gripper_object = as_rigid_T(synth["T_gripper_object"], sweep.json_path, "synth.T_gripper_object")
    mesh = trimesh.load(path, force="mesh", process=False)
    vertices = np.asarray(mesh.vertices) @ T_gripper_object[:3, :3].T + T_gripper_object[:3, 3]
    return vertices, np.asarray(mesh.faces)


def fuse_outputs(out: str | Path, sweeps: Sequence[Sweep], config: FusionConfig = FusionConfig(),
                 source: str = "labels",
                 progress: Callable[[int], None] | None = None, folder: str = "clouds",
                 fused: Mapping[str, dict] | None = None) -> dict:
    """Fuses every object sweep into ``out/<folder>/``; returns (and writes as ``fusion.json``) the report.

    ``fused``: entries of sweeps already fused by the caller (``fuse_sweep``, e.g. by pass 2 from the views it
    holds), by sweep name; those sweeps are not read again.
    """
    out = Path(out)
    models: dict[Path, RobotModel] = {}
    names = cloud_names(sweeps)
    report = {"format": FUSION_FORMAT, "source": source, "config": asdict(config), "objects": {}}
    for sweep in sweeps:
        if sweep.kind != "object":
            continue
        if fused and sweep.name in fused:
            entry = fused[sweep.name]
        else:
            views = sweep_views(sweep, _robot(models, sweep), out, source, config.use_robot_model)
            entry = fuse_sweep(out, sweep, views, config, names[sweep.name], folder, progress)
        report["objects"][names[sweep.name]] = entry
    write_json_atomic(out / folder / "fusion.json", report)
    return report


def fuse_sweep(out: Path, sweep: Sweep, views: Iterable[View | tuple[str, str]], config: FusionConfig, name: str,
               folder: str = "clouds", progress: Callable[[int], None] | None = None) -> dict:
    """Fuses one object sweep's ``views`` (``View``s, or (key, reason) for frames that cannot be used) into
    ``out/<folder>/<name>.ply`` (+ mesh); returns its ``fusion.json`` entry. Without ``config.use_robot_model``
    the views' robot renders are not used."""
    skipped: dict[str, str] = {}

    def usable() -> Iterator[View]:
        for item in views:
            if isinstance(item, View):
                yield item if config.use_robot_model else replace(item, robot_depth_m=None)
            else:
                skipped[item[0]] = item[1]
                if progress:
                    progress(1)

    fused, unusable = fuse_views(usable(), config, progress)
    skipped.update(unusable)
    reason = skipped.pop("", None)
    entry = {"sweep": sweep.name, "object": sweep.object, "frames": len(sweep.frames),
             "views_skipped": skipped, "cloud": None, "mesh": None, "reason": reason}
    if fused is not None:
        entry.update(_write_fused(Path(out) / folder, name, fused))
    else:  # a cloud from an earlier run must not outlive the views it was fused from
        for suffix in ("", MESH_SUFFIX):
            (Path(out) / folder / f"{name}{suffix}.ply").unlink(missing_ok=True)
    return entry


def observed_surface(samples_gripper_m: np.ndarray, views) -> np.ndarray:
    """(M,) bool: which true-surface samples (gripper frame, m) some view saw as object at their depth.

    ``views`` carry ground-truth object masks; a sample is observed in a view when it projects onto
    an object pixel whose depth reading is within ``OBSERVED_DEPTH_TOLERANCE_M`` of its own depth
    (so the far side, the inside of a mug and what the fingers cover are not).
    """
    from .geometry import in_image, project

    seen = np.zeros(len(samples_gripper_m), dtype=bool)
    for view in views:
        T_camera_gripper = inv_T(view.T_gripper_camera)
        points_camera = samples_gripper_m @ T_camera_gripper[:3, :3].T + T_camera_gripper[:3, 3]
        uv, z = project(points_camera, view.camera)
        inside = in_image(uv, view.camera) & (z > 0)
        u, v = np.rint(uv[inside]).astype(int).T
        depth = np.nan_to_num(view.depth_m[v, u], nan=0.0)
        hit = view.mask[v, u] & (np.abs(depth - z[inside]) < OBSERVED_DEPTH_TOLERANCE_M)
        seen[np.flatnonzero(inside)[hit]] = True
    return seen


@dataclass(frozen=True, eq=False)
class SurfaceTruth:
    """A sweep's true object surface in the gripper frame, prepared once to score clouds against.

    vertices_m (V, 3), faces (F, 3): the mesh; samples_m (M, 3): points spread over it;
    observed: (M,) bool, those some view saw (``observed_surface`` with the sweep's ground-truth masks).
    """

    vertices_m: np.ndarray
    faces: np.ndarray
    samples_m: np.ndarray
    observed: np.ndarray

    @property
    def observed_m(self) -> np.ndarray:
        return self.samples_m[self.observed]

    @property
    def observed_fraction(self) -> float:
        return float(self.observed.mean())


def surface_truth(sweep: Sweep, robot: RobotModel, held: HeldImages | None = None) -> SurfaceTruth | None:
    """The sweep's ``SurfaceTruth``, or None when it names no true mesh (recorded data); ``held``: frame id -> (its gt
    label image, its depth) where the caller holds them (``sweep_views``)."""
    import trimesh

    truth = true_surface(sweep)
    if truth is None:
        return None
    samples = np.asarray(trimesh.Trimesh(*truth, process=False).sample(SURFACE_SAMPLES, seed=0))
    # streamed: one view at a time, without its colour (only the object's gt mask and the depth are looked at)
    gt_views = (v for v in sweep_views(sweep, robot, Path(), "gt", with_rgb=False, held=held) if isinstance(v, View))
    return SurfaceTruth(*truth, samples, observed_surface(samples, gt_views))


def cloud_scores(points_gripper_m: np.ndarray, truth: SurfaceTruth) -> dict:
    """A fused cloud (N, 3), gripper frame, against the true surface: on the whole of it and on its observed part."""
    surface, observed = surface_scores_on(points_gripper_m, truth.vertices_m, truth.faces, truth.samples_m,
                                          [None, truth.observed], SCORE_THRESHOLDS_M)
    return {"surface": surface, "observed": observed, "observed_fraction": truth.observed_fraction}


def score_clouds(out: str | Path, sweeps: Sequence[Sweep], folder: str = "clouds",
                 scored: Mapping[str, dict] | None = None) -> dict[str, dict]:
    """Scores of every ``out/<folder>/<object>.ply`` whose sweep names its true mesh, by cloud name.

    An object without a cloud gets ``{"reason": ...}`` (from fusion.json when it says why). ``scored``: cloud name ->
    its scores from ``score_cloud`` made earlier (by ``collect`` as each sweep's cloud was fused), not made again.
    """
    out = Path(out)
    report_path = out / folder / "fusion.json"
    reasons = {}
    if report_path.exists():
        reasons = {name: entry.get("reason") for name, entry in read_json(report_path).get("objects", {}).items()}
    models: dict[Path, RobotModel] = {}
    names = cloud_names(sweeps)
    results = {}
    for sweep in sweeps:
        if sweep.name not in names:
            continue
        name = names[sweep.name]
        path = out / folder / f"{name}.ply"
        if scored and name in scored:
            results[name] = scored[name]
        elif path.exists():
            scores = score_cloud(path, sweep, _robot(models, sweep))
            if scores is not None:
                results[name] = scores
        elif true_surface(sweep) is not None:
            results[name] = {"reason": reasons.get(name) or f"no {path.name} (fusion not run)"}
    return results


def score_cloud(path: Path, sweep: Sweep, robot: RobotModel, held: HeldImages | None = None) -> dict | None:
    """The cloud at ``path`` (a PLY, gripper frame) of ``sweep`` against its true surface (``cloud_scores``), or None
    when the sweep names no true mesh; ``held``: as ``surface_truth``'s."""
    import open3d as o3d

    truth = surface_truth(sweep, robot, held)
    if truth is None:
        return None
    return cloud_scores(np.asarray(o3d.io.read_point_cloud(str(path)).points), truth)


def _robot(models: dict[Path, RobotModel], sweep: Sweep) -> RobotModel:
    """The sweep's robot model, built once per URDF."""
    if sweep.robot.urdf not in models:
        models[sweep.robot.urdf] = RobotModel(sweep.robot.urdf)
    return models[sweep.robot.urdf]


def _write_fused(folder: Path, stem: str, fused: FusedObject) -> dict:
    import trimesh

    cloud = trimesh.PointCloud(fused.points_m, colors=np.round(255 * fused.colors).astype(np.uint8))
    write_bytes_atomic(folder / f"{stem}.ply", cloud.export(file_type="ply"))
    entry = {"cloud": f"{stem}.ply", "points": int(len(fused.points_m)), "views_used": len(fused.views),
             "stage_ms_per_view": fused.stage_ms}
    if len(fused.mesh_faces):
        mesh = trimesh.Trimesh(fused.mesh_vertices_m, fused.mesh_faces,
                               vertex_colors=np.round(255 * fused.mesh_colors).astype(np.uint8), process=False)
        write_bytes_atomic(folder / f"{stem}{MESH_SUFFIX}.ply", mesh.export(file_type="ply"))
        entry.update(mesh=f"{stem}{MESH_SUFFIX}.ply", mesh_triangles=int(len(fused.mesh_faces)))
    return entry
