"""What a worker runs: ``SweepJob`` (one sweep's settings, picklable), the per-process caches of the robot, its meshes
(with the learned hand) and the SRN, and ``label_and_write``, the unit of work every engine runs; ``label_sweep``
feeds a sweep's pending frames to an engine and keeps the journal."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..foreground import ForegroundConfig, LinkVolumes, link_volumes
from ..hand_model import with_hand
from ..imageio import PNG_STRATEGY_LABELS, write_png
from ..object_model import ObjectModel
from ..pass2 import PASS1_FOLDER, Pass1Frame, fits_in_memory
from ..report import FrameOutcome
from ..robot import RobotModel
from ..robot_render import RobotMesh, robot_mesh
from ..srn.model import ArmSegmenter, read_checkpoint
from ..srn.train import resolve_device
from ..sweep import FrameRecord, Sweep
from ..timing import StageTimer
from ..visualize import overlay_labels
from .config import CollectConfig
from .frame import FrameLabels, SweepContext, label_frame, model_arm_mask, srn_arm_mask
from .journal import Journal, is_finished
from .measures import CameraMeasures

if TYPE_CHECKING:  # the engine is made by the caller (run)
    from ..engines import Engine


@dataclass(frozen=True)
class SweepJob:
    """What a worker needs to label frames of one sweep (picklable: sent to worker processes and Ray actors).

    sweep: the sweep without its frame list (frames travel one by one); arm: how object frames subtract
    the arm, ``none`` (arm / background sweeps, the baseline), ``srn`` (the checkpoint at ``srn_checkpoint``)
    or ``model``; overlay_ids: frames also drawn as overlays.
    """

    sweep: Sweep
    config: CollectConfig
    out: Path
    arm: str = "none"
    srn_checkpoint: Path | None = None
    device: str = "cpu"
    overlay_ids: frozenset[str] = frozenset()
    labels_folder: str = "labels"
    """Where the frames' labels go: ``labels`` (final), or ``pass1`` when pass 2 relabels the sweep afterwards
    (then a frame left without object keeps its labels too, for pass 2's model, and pass 2 draws the overlays)."""
    hand_over: bool = False
    """Return each frame's rgb, depth and labels to the caller (pass 2 follows and the sweep fits in memory)."""
    hand_mesh: Path | None = None
    """The robot's learned unmodelled hand (``OUT/hand/*.ply``, gripper frame), added to its meshes; None: none."""
    measures: CameraMeasures = CameraMeasures()
    """What the camera's arm sweeps measured (halo, occluder margin, static scene); the defaults: nothing known."""

    def label_path(self, frame_id: str) -> Path:
        return self.out / self.labels_folder / self.sweep.name / f"{frame_id}.png"


def robot_and_volumes(urdf: Path, foreground: ForegroundConfig) -> tuple[RobotModel, LinkVolumes]:
    """The robot model and link volumes of a URDF, built once per process and file version (collect's checks
    and every worker's sweeps share them)."""
    stat = Path(urdf).stat() if Path(urdf).is_file() else None  # a missing file: RobotModel says so
    return _robot_and_volumes(urdf, (stat.st_mtime_ns, stat.st_size) if stat else None, foreground)


@lru_cache(maxsize=4)
def _robot_and_volumes(urdf: Path, stamp: tuple[int, int] | None,
                       foreground: ForegroundConfig) -> tuple[RobotModel, LinkVolumes]:
    robot = RobotModel(urdf)
    return robot, link_volumes(robot, foreground)


def worker_mesh(robot: RobotModel, hand_mesh: Path | None = None, gripper_link: str | None = None) -> RobotMesh | None:
    """A worker's concatenated visual meshes of the robot, with the learned hand (``hand_mesh``, a PLY in the frame
    of ``gripper_link``) where there is one; once per robot model and hand file version."""
    stat = hand_mesh.stat() if hand_mesh is not None and hand_mesh.is_file() else None
    return _robot_mesh_with_hand(robot, hand_mesh if stat else None, (stat.st_mtime_ns, stat.st_size) if stat else None,
                                 gripper_link)


@lru_cache(maxsize=4)
def _robot_mesh_with_hand(robot: RobotModel, hand_mesh: Path | None, stamp: tuple[int, int] | None,
                          gripper_link: str | None) -> RobotMesh | None:
    mesh = robot_mesh(robot)
    if mesh is None or hand_mesh is None:
        return mesh
    import trimesh

    hand = trimesh.load(hand_mesh, process=False)
    assert isinstance(hand, trimesh.Trimesh)  # learn_hands writes a mesh (trimesh.load is typed for any file)
    assert gripper_link is not None  # every caller that gives a hand gives its gripper link
    return with_hand(mesh, ObjectModel(np.asarray(hand.vertices, np.float32), np.asarray(hand.faces, np.uint32), ()),
                     gripper_link)


@lru_cache(maxsize=2)
def _worker_segmenter(checkpoint: Path, stamp: tuple[int, int], device: str) -> ArmSegmenter:
    """A worker's SRN, loaded once per checkpoint file version (``stamp``: mtime, size; a retrained SRN anew)."""
    return ArmSegmenter(read_checkpoint(checkpoint)[0], device)


def _worker_context(job: SweepJob) -> SweepContext:
    """The sweep's context in this worker: the robot, its volumes and (object sweeps) the arm mask."""
    robot, volumes = robot_and_volumes(job.sweep.robot.urdf, job.config.foreground)
    arm = None
    if job.arm == "srn":
        assert job.srn_checkpoint is not None  # sweep_job's callers give the checkpoint with arm 'srn'
        stat = job.srn_checkpoint.stat()
        arm = srn_arm_mask(_worker_segmenter(job.srn_checkpoint, (stat.st_mtime_ns, stat.st_size), job.device))
    elif job.arm == "model":
        arm = model_arm_mask(robot, job.sweep.camera, job.config.objects,
                             worker_mesh(robot, job.hand_mesh, job.sweep.robot.gripper_link))
    mesh = worker_mesh(robot, job.hand_mesh, job.sweep.robot.gripper_link) if job.config.model_check.enabled else None
    return SweepContext(job.sweep, robot, volumes, arm, mesh)


def label_and_write(job: SweepJob, frame: FrameRecord) -> tuple[FrameOutcome, dict[str, float], Pass1Frame | None]:
    """Labels one frame and writes its label (and overlay) file atomically: (outcome, seconds per stage, and for a
    sweep pass 2 relabels, the frame's rgb, depth and labels so pass 2 need not read them again).

    The unit of work every engine runs; it depends on nothing but its inputs (no state carried from the
    frames a worker labelled before), so every engine writes the same files.
    """
    timer = StageTimer()
    start = time.perf_counter()
    sweep = job.sweep
    try:
        result = label_frame(_worker_context(job), frame, job.config, timer, job.measures)
    except Exception as error:  # one bad frame never stops a sweep: it is reported instead
        result = FrameLabels(FrameOutcome(sweep.name, frame.id, "skipped", f"failed: {type(error).__name__}: {error}"),
                             None, None)
    outcome, labels, data = result.outcome, result.labels, result.data
    if labels is not None and (outcome.status == "labelled" or job.labels_folder == PASS1_FOLDER):
        with timer("write"):
            write_png(job.label_path(frame.id), labels, PNG_STRATEGY_LABELS)
            if frame.id in job.overlay_ids and job.labels_folder == "labels":
                assert data is not None  # label_frame gives labels with the frame's images
                write_png(job.out / "overlays" / sweep.name / f"{frame.id}.png", overlay_labels(data.rgb, labels))
    outcome = replace(outcome, timings_ms={"total": 1000 * (time.perf_counter() - start)})
    handed = None
    if job.hand_over and data is not None:
        box, robot_depth = result.robot_render if result.robot_render is not None else (None, None)
        handed = Pass1Frame(data.rgb, data.depth_m, labels, box, robot_depth, result.held_region, result.change)
    return outcome, dict(timer.seconds), handed


def label_sweep(job: SweepJob, engine: Engine, journal: Journal, timer: StageTimer, outcomes: list[FrameOutcome],
                progress: Callable[[int], None] | None, frames: Sequence[FrameRecord],
                handed: dict[str, Pass1Frame] | None = None) -> int:
    """Labels the sweep's ``frames`` not yet in the journal on ``engine``; appends every outcome in frame order;
    returns how many were resumed. Workers write the label files; only this process writes the journal.
    ``handed`` collects what the workers hand over for pass 2 (``SweepJob.hand_over``), by frame id."""
    sweep = job.sweep
    done = journal.read(sweep.name)
    finished = {f.id for f in frames if is_finished(done.get(f.id), job.label_path(f.id))}
    # Frames travel with plain dicts (a FrameRecord's read-only mappings do not pickle).
    results = engine.map(label_and_write, job, (replace(f, joints=dict(f.joints), extra=dict(f.extra))
                                                for f in frames if f.id not in finished))
    for frame in frames:
        if frame.id in finished:
            record = done[frame.id]
            outcome = FrameOutcome.from_dict(record, journal.folder, "journal")
        else:
            outcome, seconds, frame_images = next(results)
            if handed is not None and frame_images is not None:
                handed[frame.id] = frame_images
            for stage, value in seconds.items():
                timer.seconds[stage] += value
            if not (outcome.reason or "").startswith("failed:"):  # an unexpected error may pass: a rerun retries it
                journal.append(outcome)  # after the label file: a journal line means the frame is finished
        outcomes.append(outcome)
        if progress:
            progress(1)
    return len(finished)


def sweep_job(context: SweepContext, out: Path, config: CollectConfig, arm: str = "none",
              srn_checkpoint: Path | None = None, hand_mesh: Path | None = None,
              measures: CameraMeasures = CameraMeasures()) -> SweepJob:
    """The job of one sweep: its settings without its frames, the overlay frames (evenly spaced), where its labels
    go (``pass1/`` when pass 2 follows) and whether the workers hand the frames over to pass 2."""
    sweep = context.sweep
    ids = ([sweep.frames[i].id for i in np.linspace(0, len(sweep.frames) - 1,
                                                    min(config.overlays_per_sweep, len(sweep.frames))).astype(int)]
           if sweep.frames else [])
    relabels = config.relabels(sweep)
    return SweepJob(replace(sweep, frames=(), extra={}), config, out, arm, srn_checkpoint,
                    str(resolve_device(config.srn.device)), frozenset(ids),
                    PASS1_FOLDER if relabels else "labels", relabels and fits_in_memory(sweep), hand_mesh, measures)


def pending_frames(context: SweepContext, out: Path, journal: Journal, config: CollectConfig) -> list[FrameRecord]:
    """Frames of the sweep not finished by an earlier run (no journal line, or a label file lost since)."""
    done = journal.read(context.sweep.name)
    job = sweep_job(context, out, config)
    return [f for f in context.sweep.frames if not is_finished(done.get(f.id), job.label_path(f.id))]
