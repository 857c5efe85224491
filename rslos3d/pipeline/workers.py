"""What a worker runs: ``SweepJob`` (one sweep's settings, picklable), the per-process caches of the robot, its meshes
(with the learned hand) and the SRN, and ``label_and_encode``, the unit of work every engine runs; ``label_sweep``
feeds a sweep's pending frames to an engine, writes what the workers return and keeps the journal."""

from __future__ import annotations

import hashlib
import io
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..engines import WorkerLost
from ..foreground import ForegroundConfig, LinkVolumes, link_volumes
from ..hand_model import with_hand
from ..imageio import PNG_STRATEGY_LABELS, encode_png, write_bytes_atomic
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
    the arm, ``none`` (arm / background sweeps, the baseline), ``srn`` (the checkpoint ``srn_checkpoint``)
    or ``model``; overlay_ids: frames also drawn as overlays. What the run made and a worker reads (the SRN, the
    hand) travels in the job as bytes (``FileCopy``): no worker reads the output folder.
    """

    sweep: Sweep
    config: CollectConfig
    out: Path
    arm: str = "none"
    srn_checkpoint: FileCopy | None = None
    device: str = "cpu"
    overlay_ids: frozenset[str] = frozenset()
    labels_folder: str = "labels"
    """Where the frames' labels go: ``labels`` (final), or ``pass1`` when pass 2 relabels the sweep afterwards
    (then a frame left without object keeps its labels too, for pass 2's model, and pass 2 draws the overlays)."""
    hand_over: bool = False
    """Return each frame's rgb, depth and labels to the caller (pass 2 follows and the sweep fits in memory)."""
    hand_mesh: FileCopy | None = None
    """The robot's learned unmodelled hand (``OUT/hand/*.ply``, gripper frame), added to its meshes; None: none."""
    measures: CameraMeasures = CameraMeasures()
    """What the camera's arm sweeps measured (halo, occluder margin, static scene); the defaults: nothing known."""

    def label_path(self, frame_id: str) -> Path:
        return self.out / self.labels_folder / self.sweep.name / f"{frame_id}.png"


@dataclass(frozen=True)
class FileCopy:
    """A file's bytes, shipped to workers with a job (a node without the output folder reads them from here);
    compared and hashed by path and digest, so a worker's caches load it once."""

    path: Path
    sha256: str
    data: bytes = field(repr=False, compare=False)

    @classmethod
    def of(cls, path: Path) -> FileCopy:
        data = Path(path).read_bytes()
        return cls(Path(path), hashlib.sha256(data).hexdigest(), data)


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


def worker_mesh(robot: RobotModel, hand_mesh: FileCopy | None = None,
                gripper_link: str | None = None) -> RobotMesh | None:
    """A worker's concatenated visual meshes of the robot, with the learned hand (``hand_mesh``, a PLY in the frame
    of ``gripper_link``) where there is one; once per robot model and hand file."""
    return _robot_mesh_with_hand(robot, hand_mesh, gripper_link)


@lru_cache(maxsize=4)
def _robot_mesh_with_hand(robot: RobotModel, hand_mesh: FileCopy | None,
                          gripper_link: str | None) -> RobotMesh | None:
    mesh = robot_mesh(robot)
    if mesh is None or hand_mesh is None:
        return mesh
    import trimesh

    hand = trimesh.load(io.BytesIO(hand_mesh.data), file_type="ply", process=False)
    assert isinstance(hand, trimesh.Trimesh)  # learn_hands writes a mesh (trimesh.load is typed for any file)
    assert gripper_link is not None  # every caller that gives a hand gives its gripper link
    return with_hand(mesh, ObjectModel(np.asarray(hand.vertices, np.float32), np.asarray(hand.faces, np.uint32), ()),
                     gripper_link)


@lru_cache(maxsize=2)
def _worker_segmenter(checkpoint: FileCopy, device: str) -> ArmSegmenter:
    """A worker's SRN, loaded once per checkpoint version (a retrained SRN has another digest)."""
    return ArmSegmenter(read_checkpoint(checkpoint.path, checkpoint.data)[0], device)


def _worker_context(job: SweepJob) -> SweepContext:
    """The sweep's context in this worker: the robot, its volumes and (object sweeps) the arm mask."""
    robot, volumes = robot_and_volumes(job.sweep.robot.urdf, job.config.foreground)
    arm = None
    if job.arm == "srn":
        assert job.srn_checkpoint is not None  # sweep_job's callers give the checkpoint with arm 'srn'
        arm = srn_arm_mask(_worker_segmenter(job.srn_checkpoint, job.device))
    elif job.arm == "model":
        arm = model_arm_mask(robot, job.sweep.camera, job.config.objects,
                             worker_mesh(robot, job.hand_mesh, job.sweep.robot.gripper_link))
    mesh = worker_mesh(robot, job.hand_mesh, job.sweep.robot.gripper_link) if job.config.model_check.enabled else None
    return SweepContext(job.sweep, robot, volumes, arm, mesh)


def label_and_encode(job: SweepJob, frame: FrameRecord) -> LabelledFrame:
    """Labels one frame and encodes its label (and overlay) PNGs: the unit of pass 1 every engine runs. The caller
    writes the files (``write_frame``): a worker on another node needs no access to the output folder.

    It depends on nothing but its inputs (no state carried from the frames a worker labelled before), so every
    engine, every worker and every retry of the frame on a new worker gives the same bytes.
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
    files: dict[str, bytes] = {}
    if labels is not None and (outcome.status == "labelled" or job.labels_folder == PASS1_FOLDER):
        with timer("write"):  # the encoding; the caller writes the bytes
            files[f"{job.labels_folder}/{sweep.name}/{frame.id}.png"] = encode_png(labels, PNG_STRATEGY_LABELS)
            if frame.id in job.overlay_ids and job.labels_folder == "labels":
                assert data is not None  # label_frame gives labels with the frame's images
                files[f"overlays/{sweep.name}/{frame.id}.png"] = encode_png(overlay_labels(data.rgb, labels))
    outcome = replace(outcome, timings_ms={"total": 1000 * (time.perf_counter() - start)})
    handed = None
    if job.hand_over and data is not None:
        box, robot_depth = result.robot_render if result.robot_render is not None else (None, None)
        handed = Pass1Frame(data.rgb, data.depth_m, labels, box, robot_depth, result.held_region, result.change)
    return LabelledFrame(outcome, files, dict(timer.seconds), handed)


@dataclass(frozen=True)
class LabelledFrame:
    """What a worker returns for one frame: its outcome, its files (path relative to OUT -> PNG bytes), seconds per
    stage, and for a sweep pass 2 relabels, the frame's images (``Pass1Frame``) so pass 2 need not read them again."""

    outcome: FrameOutcome
    files: dict[str, bytes]
    seconds: dict[str, float]
    handed: Pass1Frame | None = None


def write_frame(out: Path, files: dict[str, bytes]) -> None:
    """Writes a frame's files (``LabelledFrame.files``) under ``out``, each atomically, in the order given (the label
    first: a frame's label is what the journal vouches for). Pass 2 hands each of its files to its writer thread
    instead (``pass2.relabel_sweep``)."""
    for name, data in files.items():
        write_bytes_atomic(out / name, data)


def label_sweep(job: SweepJob, engine: Engine, journal: Journal, timer: StageTimer, outcomes: list[FrameOutcome],
                progress: Callable[[int], None] | None, frames: Sequence[FrameRecord],
                handed: dict[str, Pass1Frame] | None = None) -> int:
    """Labels the sweep's ``frames`` not yet in the journal on ``engine``; appends every outcome in frame order;
    returns how many were resumed. The workers encode, this process writes every file and then the journal line.
    A frame whose worker was lost more often than the engine retries (``engines.WorkerLost``) is skipped with the
    reason and not journaled: a rerun labels it. ``handed`` collects what the workers hand over for pass 2
    (``SweepJob.hand_over``), by frame id."""
    sweep = job.sweep
    done = journal.read(sweep.name)
    finished = {f.id for f in frames if is_finished(done.get(f.id), job.label_path(f.id))}
    # Frames travel with plain dicts (a FrameRecord's read-only mappings do not pickle).
    results = engine.map(label_and_encode, job, (replace(f, joints=dict(f.joints), extra=dict(f.extra))
                                                 for f in frames if f.id not in finished))
    for frame in frames:
        if frame.id in finished:
            record = done[frame.id]
            outcome = FrameOutcome.from_dict(record, journal.folder, "journal")
        else:
            result = next(results)
            if isinstance(result, WorkerLost):
                outcome = FrameOutcome(sweep.name, frame.id, "skipped", f"failed: {result.reason}")
            else:
                outcome = result.outcome
                if handed is not None and result.handed is not None:
                    handed[frame.id] = result.handed
                for stage, value in result.seconds.items():
                    timer.seconds[stage] += value
                with timer("write"):
                    write_frame(job.out, result.files)
            if not (outcome.reason or "").startswith("failed:"):  # an unexpected error may pass: a rerun retries it
                journal.append(outcome)  # after the label file: a journal line means the frame is finished
        outcomes.append(outcome)
        if progress:
            progress(1)
    return len(finished)


def sweep_job(context: SweepContext, out: Path, config: CollectConfig, arm: str = "none",
              srn_checkpoint: FileCopy | None = None, hand_mesh: FileCopy | None = None,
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
