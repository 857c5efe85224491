"""Pass 2 over an output folder: each object sweep relabelled from its object model (``relabel``), files written.

Reads an object sweep's frames (rgb, depth and pass 1's labels from ``OUT/pass1/<sweep>/``; FK at each
frame's joints), renders the robot's visual meshes at FK where the URDF has any, builds and carves the
sweep's object model and labels every frame again. Writes::

    labels/<sweep>/<id>.png    pass 2's labels (0 / 1 robot / 2 object): the final labels
    amodal/<sweep>/<id>.png    the whole model silhouette (2), also where the fingers hide it (optional output)
    overlays/<sweep>/<id>.png  pass 2's labels over RGB, for the sampled frames

A sweep whose pass-1 labels are too few for a model keeps them as its labels (copied), and says why.
Pass 2 is deterministic in the pass-1 files, so a resumed run simply runs it again.
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Generic, TypeVar

import numpy as np

from .contract import LABEL_BACKGROUND, LABEL_IGNORE, LABEL_OBJECT, REFERENCE_WIDTH_PX
from .engines import WorkerLost
from .errors import InputError
from .foreground import ForegroundConfig, held_object_region
from .fusion import View
from .geometry import pixel_rays
from .imageio import PNG_STRATEGY_LABELS, FileWriter, encode_png, read_label, write_bytes_atomic, write_png
from .object_model import (
    FreeSpace,
    ObjectModel,
    build_model,
    carve_model,
    carve_voxel,
    model_votes,
    model_voxel_m,
    pixel_footprint_m,
)
from .raycast import Box, grow_box, intersect_boxes, mask_box
from .relabel import relabel_frame
from .relabel_config import Boxed, PassView, RelabelConfig, boxed, boxed_change, unboxed, unboxed_change
from .robot import RobotModel
from .robot_render import RobotMesh, render_robot
from .static_scene import SceneChange, SceneColour, StaticSceneConfig, scene_change
from .sweep import FrameRecord, Sweep
from .timing import StageTimer
from .transforms import apply_T, inv_T
from .visualize import overlay_labels

PASS1_FOLDER = "pass1"
"""Where pass 1's labels of object sweeps go when pass 2 follows (``OUT/pass1/<sweep>/<id>.png``)."""
AMODAL_FOLDER = "amodal"
"""Pass 2's amodal masks: ``OUT/amodal/<sweep>/<id>.png`` (2 on the whole model silhouette, 0 elsewhere)."""
UNCERTAIN_FOLDER = "uncertain"
"""Pass 2's labels with the pixels colour decided (the outline band's GrabCut verdicts, parts added without a reading)
set to 255 (ignore): ``OUT/uncertain/<sweep>/<id>.png``, for trainers that can ignore pixels. ``labels/`` keeps every
pixel decided (DESIGN.md scores a 255 there as a miss)."""
WRITES_IN_FLIGHT = 4
"""Frames whose label, amodal and overlay files may wait for pass 2's writer thread (each holds its images)."""
RENDER_MARGIN_PX = 32
"""The robot's meshes are rendered in the box of pass 1's foreground inside the held region, grown by this (px at
640 wide: the outline band, the confirmation reach and the gap closing of ``relabel`` fit inside); outside it the
robot label is pass 1's. Frames pass 1 left without labels are rendered whole."""
CACHE_BYTES = 1 << 30
"""A sweep whose views (rgb, depth, labels, robot render) fit in this many bytes is read once for all three loops
of pass 2 (model, carving, relabelling); a longer one is read again for each, so memory stays flat."""


@dataclass(frozen=True, eq=False)
class Pass1Frame:
    """What pass 1 hands pass 2 for one frame, so pass 2 neither reads nor renders it again.

    rgb: (H, W, 3) uint8; depth_m: (H, W) float32 z-depth m (NaN = no reading); labels: (H, W) uint8 pass 1's
    labels or None; robot_box: the image box (v0, v1, u0, u1) pass 1 rendered the robot's meshes in (None: not
    rendered), robot_depth_box_m: that render's z-depth (m, camera frame, NaN = no robot) inside the box; reach:
    (H, W) bool where a held object can be (pass 1's ``Foreground.held_region``, pass 2's ``PassView.reach``) or
    None (made again); change: the frame against its fixed camera's static scene in that region, or None (none, or
    made again).
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    labels: np.ndarray | None
    robot_box: Box | None = None
    robot_depth_box_m: np.ndarray | None = None
    reach: np.ndarray | None = None
    change: SceneChange | None = None

    def __reduce__(self) -> tuple:
        """Pickled (handed from a pass-1 worker to pass 2) with its held region and scene change as their boxes."""
        return _unpickled_pass1_frame, (self.rgb, self.depth_m, self.labels, self.robot_box, self.robot_depth_box_m,
                                        boxed(self.reach, False), boxed_change(self.change))

    def robot_depth_within(self, within: Box | None) -> np.ndarray | None:
        """(H, W) float32: the robot's render inside ``within`` (NaN outside it), as rendering there would give;
        None where pass 1's box does not hold ``within`` (rays cast per pixel: the same pixel, the same hit)."""
        if self.robot_box is None or within is None or intersect_boxes(within, self.robot_box) != within:
            return None
        depth = np.full(self.depth_m.shape, np.nan, np.float32)
        v0, v1, u0, u1 = within
        b0, _, c0, _ = self.robot_box
        assert self.robot_depth_box_m is not None  # given with its box
        depth[v0:v1, u0:u1] = self.robot_depth_box_m[v0 - b0:v1 - b0, u0 - c0:u1 - c0]
        return depth


def _unpickled_pass1_frame(rgb: np.ndarray, depth_m: np.ndarray, labels: np.ndarray | None, robot_box: Box | None,
                           robot_depth_box_m: np.ndarray | None, reach: Boxed | np.ndarray | None,
                           change: tuple | None) -> Pass1Frame:
    """A ``Pass1Frame`` from what its ``__reduce__`` gave."""
    return Pass1Frame(rgb, depth_m, labels, robot_box, robot_depth_box_m, unboxed(reach), unboxed_change(change))


@dataclass(frozen=True)
class FramePass2:
    """Pass 2's outcome for one frame: ``status`` 'labelled' or 'skipped' (``reason``) and its figures; status None
    where the sweep has no model and pass 1's verdict stands (``reason`` says why)."""

    status: str | None
    reason: str | None = None
    object_px: int = 0
    amodal_px: int = 0
    depth_agreement: float | None = None
    pass1_iou: float | None = None
    unexplained_px: int = 0
    uncertain_px: int = 0
    no_depth_px: int = 0
    in_front_px: int = 0
    object_depth_m: float | None = None
    """The figures of ``relabel.Relabelled`` of the same names (``uncertain_px``: its ``uncertain`` pixels)."""


@dataclass(frozen=True)
class SweepPass2:
    """Pass 2 of one sweep: the model's figures (or why there is none) and every frame's outcome by id."""

    sweep: str
    model_views: int
    model_triangles: int
    carved_triangles: int
    frames: dict[str, FramePass2]
    reason: str | None = None
    """Why the sweep kept its pass-1 labels (no model), else None."""
    fusion: dict | None = None
    """The sweep's ``clouds/fusion.json`` entry, where ``relabel_sweep`` was given ``fuse``."""
    view_spread: float | None = None
    """How widely the views with an object label look at it (``view_spread``), None without any."""

    def summary(self) -> dict:
        """The report's entry: the model's figures, how many frames pass 2 labelled, newly or not at all, and how
        widely its views are spread."""
        return {"model_views": self.model_views, "model_triangles": self.model_triangles,
                "carved_triangles": self.carved_triangles, "reason": self.reason,
                "labelled": sum(f.status == "labelled" for f in self.frames.values()), "frames": len(self.frames),
                "view_spread": None if self.view_spread is None else round(self.view_spread, 4)}


@dataclass(frozen=True, eq=False)
class RelabelJob:
    """What relabelling one sweep's frames needs once its model is carved (picklable: an engine ships it to each
    worker once per sweep, ``engines``): the model, what the views saw through, the settings, and where the files go
    (paths relative to the output folder: the caller writes them)."""

    model: ObjectModel
    free_space: FreeSpace | None
    config: RelabelConfig
    sweep: str
    overlay_ids: frozenset[str] = frozenset()


@dataclass(frozen=True, eq=False)
class RelabelledFrame:
    """One frame relabelled by ``relabel_and_encode``: its outcome, its labels (H, W) uint8 (for the fusion), its
    files encoded (path relative to the output folder -> PNG bytes) and the seconds of its stages."""

    frame: FramePass2
    labels: np.ndarray
    files: dict[str, bytes]
    seconds: dict[str, float]


class Stopped(RuntimeError):
    """Pass 2 of a sweep left off because the run is stopping (``relabel_sweep``'s ``stop``)."""


def relabel_and_encode(job: RelabelJob, view: PassView) -> RelabelledFrame:
    """Pass 2 of one frame (``relabel.relabel_frame``) and its label, amodal and (a sampled frame) overlay PNGs
    encoded: the unit of pass 2 every engine runs. It depends on nothing but its inputs, so every engine and worker
    count gives the same frames."""
    timer = StageTimer()
    frame_id = view.key.split("/", 1)[1]
    with timer("pass2_relabel"):
        result = relabel_frame(job.model, view, job.config, job.free_space)
    with timer("pass2_write"):  # the encoding; the caller's writer thread writes the bytes
        files = {f"labels/{job.sweep}/{frame_id}.png": encode_png(result.labels, PNG_STRATEGY_LABELS),
                 f"{AMODAL_FOLDER}/{job.sweep}/{frame_id}.png":
                     encode_png(np.where(result.amodal, LABEL_OBJECT, LABEL_BACKGROUND).astype(np.uint8),
                                PNG_STRATEGY_LABELS)}
        files[f"{UNCERTAIN_FOLDER}/{job.sweep}/{frame_id}.png"] = encode_png(
            np.where(result.uncertain, LABEL_IGNORE, result.labels).astype(np.uint8), PNG_STRATEGY_LABELS)
        if frame_id in job.overlay_ids:
            files[f"overlays/{job.sweep}/{frame_id}.png"] = encode_png(overlay_labels(view.rgb, result.labels))
    outcome = FramePass2("labelled", None, result.object_px, int(result.amodal.sum()), result.depth_agreement,
                         result.pass1_iou, result.unexplained_px, int(result.uncertain.sum()), result.no_depth_px,
                         result.in_front_px, result.object_depth_m)
    return RelabelledFrame(outcome, result.labels, files, dict(timer.seconds))


#: Runs ``relabel_and_encode`` over a sweep's views, results in the views' order (``engines.Engine.map``'s contract).
RelabelMap = Callable[[RelabelJob, Iterable[PassView]], Iterator[RelabelledFrame | WorkerLost]]


def relabel_here(job: RelabelJob, views: Iterable[PassView]) -> Iterator[RelabelledFrame | WorkerLost]:
    """``RelabelMap`` in the calling thread (no engine)."""
    return (relabel_and_encode(job, view) for view in views)


def fits_in_memory(sweep: Sweep, with_robot_render: bool = True) -> bool:
    """Whether the sweep's views (rgb, depth, labels, robot render) fit in ``CACHE_BYTES``: then pass 1 hands its
    frames over and pass 2 reads nothing again; a longer sweep is read again in each of pass 2's loops."""
    camera = sweep.camera
    bytes_per_view = camera.width * camera.height * (3 + 4 + 1 + (4 if with_robot_render else 0))
    return len(sweep.frames) * bytes_per_view <= CACHE_BYTES


#: Fuses one sweep's final views into its cloud: (View or (key, reason) per frame) -> its ``fusion.json`` entry.
Fuse = Callable[[Iterable[View | tuple[str, str]]], dict]


def relabel_sweep(sweep: Sweep, robot: RobotModel, mesh: RobotMesh | None, out: Path, config: RelabelConfig,
                  foreground: ForegroundConfig = ForegroundConfig(), overlay_ids: frozenset[str] = frozenset(),
                  progress: Callable[[int], None] | None = None, timer: StageTimer | None = None,
                  pass1_labelled: frozenset[str] = frozenset(), handed: Mapping[str, Pass1Frame] | None = None,
                  fuse: Fuse | None = None, halo_px: float = 0.0, scene: SceneColour | None = None,
                  scene_config: StaticSceneConfig = StaticSceneConfig(),
                  relabel_map: RelabelMap = relabel_here, stop: threading.Event | None = None) -> SweepPass2:
    """Pass 2 of ``sweep`` from its pass-1 labels in ``out/pass1``: writes labels/, amodal/, overlays/ (see above).

    ``mesh``: the robot's visual meshes (None without any); ``foreground``: pass 1's settings (the held region);
    ``pass1_labelled``: the frames pass 1 labelled (without a model, their pass-1 labels become the labels);
    ``handed``: frame id -> what pass 1 kept in memory (those frames are not read, nor their robot rendered again);
    ``fuse``: fuses the final views into the sweep's cloud as they are relabelled (``SweepPass2.fusion``);
    ``halo_px``: the sweep's sensor halo past outlines (pass 1's median measurement on the robot's outline), px;
    ``scene``: the fixed camera's static scene colour (``static_scene``; each view's ``PassView.change``), or None;
    ``relabel_map``: where the frames are relabelled once the model is carved (``RelabelMap``: an engine's workers,
    or this thread); their files are written by this thread's writer as they come back, in the frames' order (a
    frame whose worker was lost on every try, ``engines.WorkerLost``, is skipped with the reason); ``stop``: set by
    the run when it stops (Ctrl-C, SIGTERM, an error elsewhere): pass 2 raises ``Stopped`` at its next frame.
    ``timer`` accumulates seconds under ``pass2_read`` (images, FK, robot render), ``pass2_model``, ``pass2_carve``,
    ``pass2_relabel``, ``pass2_write`` and ``pass2_fusion``; a sweep too long to hold in memory counts its re-reads
    in the stages.
    """
    timer = timer if timer is not None else StageTimer()
    handed = handed or {}
    unreadable: dict[str, str] = {}

    def read() -> Iterator[PassView]:
        for frame in sweep.frames:
            if stop is not None and stop.is_set():
                raise Stopped(f"pass 2 of {sweep.name} stopped: the run is stopping")
            view = _read_view(sweep, frame, robot, mesh, out, foreground, unreadable, handed.get(frame.id))
            if view is not None:
                change = None
                if scene is not None:  # pass 1's, where it handed the frame over
                    change = view.change if view.change is not None else \
                        scene_change(view.rgb, scene, scene_config, view.reach)
                yield replace(view, halo_px=halo_px, change=change)

    views: Callable[[], Iterable[PassView]] = read
    if fits_in_memory(sweep, mesh is not None):
        with timer("pass2_read"):
            cached = list(read())
        views = lambda: cached  # noqa: E731
    with timer("pass2_model"):
        footprint_m = pixel_footprint_m(views())  # the model's and the carving's voxels scale with it
        model, reason = build_model(views(), config, model_voxel_m(footprint_m, config))
    carved = 0
    if model is not None and config.carve:
        with timer("pass2_carve"):
            carving = carve_voxel(footprint_m, config)
            model, stats = carve_model(model, (model_votes(model, v, carving) for v in views()), carving)
        carved = stats.triangles_carved + stats.triangles_unconfirmed
        if len(model.triangles) == 0:
            model, reason = None, f"the views' evidence carved the whole model away ({carved} triangles)"
    frames: dict[str, FramePass2] = {}
    free_space = None
    if model is not None and config.no_depth_reach_px > 0:
        with timer("pass2_relabel"):  # the views' depths kept (a sweep not held in memory is read once more for it)
            free_space = FreeSpace.of(views(), config.free_space_views, len(sweep.frames))

    writer = FileWriter(WRITES_IN_FLIGHT)
    job = RelabelJob(model, free_space, config, sweep.name, overlay_ids) if model is not None else None

    def relabelled() -> Iterator[tuple[PassView, RelabelledFrame | WorkerLost | None]]:
        """Every view with its relabelled frame (None without a model), in the views' order."""
        if job is None:
            yield from ((view, None) for view in views())
            return
        submitted, pending = itertools.tee(views())  # the views in flight on the workers, kept for the fusion
        for frame in relabel_map(job, submitted):
            yield next(pending), frame

    centre_m = model.vertices_m.mean(0) if model is not None and len(model.vertices_m) else np.zeros(3)
    directions: list[np.ndarray] = []  # gripper frame, from the object to each camera that saw it

    def final_views() -> Iterator[View | tuple[str, str]]:
        """Every frame relabelled (or its pass-1 verdict kept), its files handed to the writer, as fusion takes it."""
        for view, relabelled_frame in relabelled():
            frame_id = view.key.split("/", 1)[1]
            if stop is not None and stop.is_set():
                raise Stopped(f"pass 2 of {sweep.name} stopped: the run is stopping")
            if relabelled_frame is None:
                frames[frame_id] = _keep_pass1(sweep, frame_id, out, overlay_ids, frame_id in pass1_labelled,
                                               f"pass 1's verdict kept: no object model ({reason})", view)
                labels = view.labels if frame_id in pass1_labelled else None
            elif isinstance(relabelled_frame, WorkerLost):  # skipped, not written: the next run relabels it
                frames[frame_id] = FramePass2("skipped", f"failed: {relabelled_frame.reason}")
                for folder in ("labels", AMODAL_FOLDER, UNCERTAIN_FOLDER, "overlays"):
                    (out / folder / sweep.name / f"{frame_id}.png").unlink(missing_ok=True)
                labels = None
            else:
                for stage, seconds in relabelled_frame.seconds.items():
                    timer.seconds[stage] += seconds
                for name, data in relabelled_frame.files.items():
                    writer.submit(write_bytes_atomic, out / name, data)
                frames[frame_id] = relabelled_frame.frame
                labels = relabelled_frame.labels
            if progress:
                progress(1)
            if labels is None:
                yield view.key, "no label"
            else:
                if (labels == LABEL_OBJECT).any():
                    directions.append(view.T_gripper_camera[:3, 3] - centre_m)
                yield View(view.depth_m, view.rgb, labels == LABEL_OBJECT, view.T_gripper_camera, view.camera,
                           view.key, view.robot_depth_m)
        for frame in sweep.frames:
            if frame.id not in frames:
                frames[frame.id] = FramePass2("skipped", unreadable.get(frame.id, "not read"))
                # a file of an earlier run must not outlive the frame
                for folder in ("labels", AMODAL_FOLDER, UNCERTAIN_FOLDER):
                    (out / folder / sweep.name / f"{frame.id}.png").unlink(missing_ok=True)
                if progress:
                    progress(1)
                yield f"{sweep.name}/{frame.id}", frames[frame.id].reason or "not read"

    fusion = None
    with writer:  # every file written (or the first write's error raised) before pass 2 reports the sweep
        if fuse is not None:
            pulled = _Pulled(final_views())
            with timer("pass2_fusion"):
                fusion = fuse(pulled)
            # The fusion's own time: not the frames' relabelling (or the wait for it) while fusion pulled them.
            timer.seconds["pass2_fusion"] -= pulled.seconds
        else:
            for _ in final_views():
                pass
    timer.seconds["pass2_write"] += writer.seconds  # the writer thread's time: off this thread's path
    ordered = {frame.id: frames[frame.id] for frame in sweep.frames}
    return SweepPass2(sweep.name, len(model.views) if model else 0, len(model.triangles) if model else 0, carved,
                      ordered, reason if model is None else None, fusion, view_spread(directions))


def view_spread(directions: Sequence[np.ndarray]) -> float | None:
    """How widely views look at an object: 1 minus the length of the mean of their unit viewing directions (each
    (3,), from the object to the camera, any frame fixed to the object): 0 for views from one direction, 1 for
    directions spread evenly around it; None without any."""
    units = [d / np.linalg.norm(d) for d in directions if np.linalg.norm(d) > 0]
    if not units:
        return None
    return float(1.0 - np.linalg.norm(np.mean(units, axis=0)))


def _read_view(sweep: Sweep, frame: FrameRecord, robot: RobotModel, mesh: RobotMesh | None, out: Path,
               foreground: ForegroundConfig, unreadable: dict[str, str],
               handed: Pass1Frame | None = None) -> PassView | None:
    """The frame as pass 2 needs it, or None (its reason in ``unreadable``) when it cannot be used.

    ``handed``: what pass 1 kept in memory (images, labels, its robot render); else the images and pass 1's label
    are read and the robot rendered.
    """
    if not all(math.isfinite(v) for v in frame.joints.values()):
        unreadable[frame.id] = "non-finite joint reading"
        return None
    if handed is not None:
        rgb, depth_m, labels = handed.rgb, handed.depth_m, handed.labels
    else:
        try:
            rgb, depth_m = sweep.load_rgb(frame), sweep.load_depth_m(frame)
        except InputError as error:
            unreadable[frame.id] = f"unreadable input: {error}"
            return None
        labels = _pass1_labels(out / PASS1_FOLDER / sweep.name / f"{frame.id}.png", depth_m.shape)
    if not np.isfinite(depth_m).any():
        unreadable[frame.id] = "no valid depth (every pixel is 0)"
        return None
    T_base_link = robot.forward_kinematics(robot.joint_vector(frame.joints))
    T_base_camera = robot.camera_pose(T_base_link, sweep.camera)
    T_gripper_camera = inv_T(T_base_link[sweep.robot.gripper_link]) @ T_base_camera
    held, within, reach = None, None, None
    if labels is not None:  # where a held object can be, among pass 1's foreground (the model's source)
        center = apply_T(inv_T(T_gripper_camera), np.array([0.0, 0.0, foreground.grasp_offset_m]))
        reach = handed.reach if handed is not None and handed.reach is not None else \
            held_object_region(depth_m, sweep.camera, center, foreground.held_object_radius_m)
        held = labels != LABEL_BACKGROUND
        points = pixel_rays(sweep.camera)[held] * depth_m[held][:, None]
        held[held] = np.sum((points - center) ** 2, axis=1) < foreground.held_object_radius_m ** 2
        # Pass 2 works where the held object is: the robot is rendered there (and a margin for the outline band).
        within = grow_box(mask_box(held), round(RENDER_MARGIN_PX * sweep.camera.width / REFERENCE_WIDTH_PX),
                          sweep.camera)
    robot_depth = None
    if mesh is not None:
        robot_depth = handed.robot_depth_within(within) if handed is not None else None
        if robot_depth is None:
            robot_depth = render_robot(mesh, T_base_link, T_base_camera, sweep.camera, within=within).depth_m
    return PassView(depth_m, rgb, labels, T_gripper_camera, sweep.camera, robot_depth, f"{sweep.name}/{frame.id}", held,
                    reach=reach, change=handed.change if handed is not None else None)


def _pass1_labels(path: Path, shape: tuple[int, int]) -> np.ndarray | None:
    """Pass 1's labels of a frame, or None where it wrote none (or the file is broken: the model alone labels it)."""
    if not path.exists():
        return None
    try:
        labels = read_label(path)
    except InputError:
        return None
    return labels if labels.shape == shape else None


def _keep_pass1(sweep: Sweep, frame_id: str, out: Path, overlay_ids: frozenset[str], labelled: bool, reason: str,
                view: PassView) -> FramePass2:
    """Pass 1's verdict on the frame stands (no model for the sweep): its label copied into labels/ if it had one."""
    target = out / "labels" / sweep.name / f"{frame_id}.png"
    for folder in (AMODAL_FOLDER, UNCERTAIN_FOLDER):
        (out / folder / sweep.name / f"{frame_id}.png").unlink(missing_ok=True)
    if not labelled or view.labels is None:
        target.unlink(missing_ok=True)
        return FramePass2(None, reason)
    write_png(target, view.labels, PNG_STRATEGY_LABELS)
    if frame_id in overlay_ids:
        write_png(out / "overlays" / sweep.name / f"{frame_id}.png", overlay_labels(view.rgb, view.labels))
    return FramePass2(None, reason, int((view.labels == LABEL_OBJECT).sum()))


Item = TypeVar("Item")


class _Pulled(Generic[Item]):
    """An iterator that counts the seconds spent producing its items (``seconds``), so a consumer's own time can be
    told from its producer's."""

    def __init__(self, items: Iterator[Item]) -> None:
        self._items, self.seconds = items, 0.0

    def __iter__(self) -> _Pulled[Item]:
        return self

    def __next__(self) -> Item:
        start = time.perf_counter()
        try:
            return next(self._items)
        finally:
            self.seconds += time.perf_counter() - start
