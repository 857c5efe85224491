"""The labelling pipeline over sweeps: per frame FK, 3D foreground, refinement, label PNG; journal, report.

``collect`` writes the contract's output folder::

    OUT/labels/<sweep>/<id>.png   0 background, 1 robot (arm sweeps; arm + held object until the SRN exists)
    OUT/overlays/<sweep>/<id>.png mask outline over RGB for a sample of frames
    OUT/journal/<sweep>.jsonl     one line per finished frame (what makes a rerun resume)
    OUT/report.json, report.md    per-frame status and reasons, per-stage timings

A frame that cannot be labelled (no valid depth, joints outside limits or NaN, robot out of
view, nothing seeded, empty foreground, an unreadable image) is skipped with its reason; the
run goes on. Errors that would hit every frame (unknown joint names, a camera whose size
disagrees with the images, a mount link the URDF lacks) stop the run before any work.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .foreground import ForegroundConfig, LinkVolumes, link_volumes, segment_foreground
from .imageio import (
    PNG_STRATEGY_LABELS,
    read_rgb,
    write_json_atomic,
    write_png,
    write_text_atomic,
)
from .refine import RefineConfig, refine
from .robot import RobotModel
from .sweep import FrameRecord, Sweep
from .timing import StageTimer
from .visualize import overlay_labels

LABEL_ROBOT = 1
REPORT_FORMAT = "rslos3d.report/1"


@dataclass(frozen=True)
class CollectConfig:
    """Everything that decides the labels (a rerun resumes only with the same settings)."""

    foreground: ForegroundConfig = field(default_factory=ForegroundConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    overlays_per_sweep: int = 6
    """Frames per sweep drawn as overlays (evenly spaced)."""
    joint_limit_tolerance: float = 1e-3
    """Joint readings this far outside the URDF limits are still accepted (rad or m)."""
    min_foreground_px: int = 50
    """A foreground smaller than this (px at 640x480, scaled by area) is reported, not labelled."""


@dataclass(frozen=True)
class FrameOutcome:
    """What happened to one frame: ``status`` 'labelled' or 'skipped' (then ``reason`` says why)."""

    sweep: str
    id: str
    status: str
    reason: str | None = None
    seeded_links: tuple[str, ...] = ()
    foreground_px: int = 0
    timings_ms: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class SweepContext:
    """What every frame of a sweep shares: the robot, its volumes and the sweep."""

    sweep: Sweep
    robot: RobotModel
    volumes: LinkVolumes


def check_sweep(sweep: Sweep, robot: RobotModel) -> None:
    """Configuration errors that would hit every frame, raised before any work (``InputError``)."""
    if sweep.camera.mount_link not in robot.link_names:
        raise InputError(sweep.camera.source or sweep.json_path, "mount.link",
                         f"a link of {robot.urdf_path.name}", sweep.camera.mount_link)
    if sweep.robot.gripper_link not in robot.link_names:
        raise InputError(sweep.json_path, "robot.gripper_link", f"a link of {robot.urdf_path.name}", sweep.robot.gripper_link)
    for index, frame in enumerate(sweep.frames):
        robot.joint_vector(frame.joints, sweep.json_path, f"frames[{index}].joints")
    for frame in sweep.frames:  # the first readable image tells the sweep's size; a broken one is a frame's problem
        try:
            height, width = read_rgb(sweep.rgb_path(frame.id)).shape[:2]
        except InputError:
            continue
        if (width, height) != sweep.camera.size:
            raise InputError(sweep.camera.source or sweep.json_path, "width/height",
                             f"the size of the sweep's images ({width}x{height}, {sweep.rgb_path(frame.id).name})",
                             f"{sweep.camera.width}x{sweep.camera.height}")
        break


def label_frame(context: SweepContext, frame: FrameRecord, config: CollectConfig,
                timer: StageTimer) -> tuple[FrameOutcome, np.ndarray | None, np.ndarray | None]:
    """Labels one frame: (outcome, label image (H, W) uint8 or None, rgb for overlays or None)."""
    sweep, robot = context.sweep, context.robot
    skip = lambda reason: (FrameOutcome(sweep.name, frame.id, "skipped", reason), None, None)  # noqa: E731
    if not all(math.isfinite(v) for v in frame.joints.values()):
        bad = sorted(k for k, v in frame.joints.items() if not math.isfinite(v))
        return skip(f"non-finite joint reading: {', '.join(bad)}")
    q = robot.joint_vector(frame.joints)
    outside = robot.joints_outside_limits(q, config.joint_limit_tolerance)
    if outside:
        return skip(f"joints outside their URDF limits: {', '.join(outside)}")
    with timer("read"):
        try:
            data = sweep.load(frame)
        except InputError as error:
            return skip(f"unreadable input: {error}")
    if not np.isfinite(data.depth_m).any():
        return skip("no valid depth (every pixel is 0)")
    with timer("kinematics"):
        T_base_link = robot.forward_kinematics(q)
        T_base_camera = robot.camera_pose(T_base_link, sweep.camera)
    with timer("foreground"):
        foreground = segment_foreground(data.depth_m, T_base_link, T_base_camera, robot, context.volumes, sweep.camera,
                                        sweep.robot.gripper_link, sweep.kind == "object", config.foreground)
    if sweep.kind == "background" and (not foreground.tested_links or len(foreground.seed_pixels) == 0):
        # The robot's view with the arm out of sight: all background, as it should be.
        empty = np.zeros(data.depth_m.shape, np.uint8)
        return FrameOutcome(sweep.name, frame.id, "labelled", None, (), 0), empty, data.rgb
    if not foreground.tested_links:
        return skip("robot out of view: no link origin projects into the image")
    if len(foreground.seed_pixels) == 0:
        return skip("nothing seeded: no link passed the depth test D <= z + lambda")
    with timer("refine"):
        mask = refine(foreground.mask, data.rgb, data.depth_m, config.refine)
    area_scale = sweep.camera.width * sweep.camera.height / (640 * 480)
    pixels = int(mask.sum())
    if pixels < config.min_foreground_px * area_scale:
        return skip(f"empty foreground ({pixels} px)")
    if pixels >= mask.size * 0.98:
        return skip("foreground covers the whole image")
    labels = np.where(mask, LABEL_ROBOT, 0).astype(np.uint8)
    outcome = FrameOutcome(sweep.name, frame.id, "labelled", None, foreground.seeded_links, pixels)
    return outcome, labels, data.rgb


class Journal:
    """Append-only record of finished frames per sweep; a torn last line (a killed run) is ignored."""

    def __init__(self, out: Path):
        self.folder = out / "journal"
        self.folder.mkdir(parents=True, exist_ok=True)

    def read(self, sweep: str) -> dict[str, dict]:
        path = self.folder / f"{sweep}.jsonl"
        done: dict[str, dict] = {}
        if not path.exists():
            return done
        for line in path.read_text().splitlines():
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue  # the line a killed run left half-written
            done[record["id"]] = record
        return done

    def append(self, outcome: FrameOutcome) -> None:
        line = json.dumps(asdict(outcome)) + "\n"
        with open(self.folder / f"{outcome.sweep}.jsonl", "a") as handle:
            handle.write(line)
            handle.flush()


@dataclass(frozen=True)
class CollectSummary:
    """What ``collect`` did: outcomes of every frame and per-stage milliseconds per frame."""

    out: Path
    outcomes: tuple[FrameOutcome, ...]
    stage_ms: dict[str, float]
    resumed: int

    @property
    def labelled(self) -> int:
        return sum(o.status == "labelled" for o in self.outcomes)

    @property
    def skipped(self) -> int:
        return sum(o.status == "skipped" for o in self.outcomes)


def collect(sweeps: Sequence[Sweep], out: str | Path, config: CollectConfig = CollectConfig(),
            progress: Callable[[int], None] | None = None, force: bool = False) -> CollectSummary:
    """Labels every frame of ``sweeps`` into ``out``; frames already in the journal are kept (resume)."""
    out = Path(out)
    names = [s.name for s in sweeps]
    if len(set(names)) != len(names):
        duplicate = next(n for n in names if names.count(n) > 1)
        raise InputError(None, "sweeps", "sweep folders with distinct names", f"'{duplicate}' twice")
    models: dict[Path, tuple[RobotModel, LinkVolumes]] = {}
    contexts = []
    for sweep in sweeps:  # configuration errors first, before any frame is touched
        if sweep.robot.urdf not in models:
            robot = RobotModel(sweep.robot.urdf)
            models[sweep.robot.urdf] = (robot, link_volumes(robot, config.foreground))
        robot, volumes = models[sweep.robot.urdf]
        check_sweep(sweep, robot)
        contexts.append(SweepContext(sweep, robot, volumes))

    out.mkdir(parents=True, exist_ok=True)
    settings = {"format": REPORT_FORMAT, "config": _jsonable(asdict(config))}
    settings_path = out / "journal" / "settings.json"
    journal = Journal(out)
    if force:
        for path in journal.folder.glob("*.jsonl"):
            path.unlink()
    elif settings_path.exists() and json.loads(settings_path.read_text()) != settings:
        raise InputError(out, "journal/settings.json", "the settings of the run being resumed (use --force "
                         "to relabel, or another --out)", "different settings")
    write_json_atomic(settings_path, settings)

    timer = StageTimer()
    outcomes: list[FrameOutcome] = []
    resumed = 0
    for context in contexts:
        sweep = context.sweep
        done = journal.read(sweep.name)
        overlay_ids = {sweep.frames[i].id for i in np.linspace(0, len(sweep.frames) - 1,
                                                                  min(config.overlays_per_sweep, len(sweep.frames))).astype(int)} if sweep.frames else set()
        for frame in sweep.frames:
            label_path = out / "labels" / sweep.name / f"{frame.id}.png"
            record = done.get(frame.id)
            if record is not None and (record["status"] == "skipped" or label_path.exists()):
                outcomes.append(FrameOutcome(**{**record, "seeded_links": tuple(record["seeded_links"])}))
                resumed += 1
                if progress:
                    progress(1)
                continue
            start = time.perf_counter()
            try:
                outcome, labels, rgb = label_frame(context, frame, config, timer)
            except Exception as error:  # one bad frame never stops a sweep: it is reported instead
                outcome, labels, rgb = FrameOutcome(sweep.name, frame.id, "skipped",
                                                    f"failed: {type(error).__name__}: {error}"), None, None
            if labels is not None:
                with timer("write"):
                    write_png(label_path, labels, PNG_STRATEGY_LABELS)
                    if frame.id in overlay_ids:
                        write_png(out / "overlays" / sweep.name / f"{frame.id}.png", overlay_labels(rgb, labels))
            outcome = FrameOutcome(outcome.sweep, outcome.id, outcome.status, outcome.reason, outcome.seeded_links,
                                   outcome.foreground_px, {"total": 1000 * (time.perf_counter() - start)})
            journal.append(outcome)  # after the label file: a journal line means the frame is finished
            outcomes.append(outcome)
            if progress:
                progress(1)
    processed = len(outcomes) - resumed
    summary = CollectSummary(out, tuple(outcomes), timer.per_frame_ms(processed), resumed)
    write_reports(summary, sweeps, config)
    return summary


def write_reports(summary: CollectSummary, sweeps: Sequence[Sweep], config: CollectConfig) -> None:
    """``report.json`` (every frame's status) and ``report.md`` (a summary a person reads)."""
    by_sweep: dict[str, list[FrameOutcome]] = {}
    for outcome in summary.outcomes:
        by_sweep.setdefault(outcome.sweep, []).append(outcome)
    notes = [
        f"Foreground: 3D ({config.foreground.segmenter} segmenter), refinement mode '{config.refine.mode}' "
        "(the default: best on both the synthetic structured-light demo and the real stereo Med7 frames).",
    ]
    if any(s.kind == "object" for s in sweeps):
        notes.append("Object sweeps are labelled with the arm + object foreground as robot (1): the SRN that "
                     "separates the object from the arm is not part of this version yet.")
    report = {
        "format": REPORT_FORMAT,
        "sweeps": {
            s.name: {
                "kind": s.kind, "object": s.object, "frames": len(s.frames),
                "labelled": sum(o.status == "labelled" for o in by_sweep.get(s.name, [])),
                "skipped": sum(o.status == "skipped" for o in by_sweep.get(s.name, [])),
                "outcomes": [asdict(o) for o in by_sweep.get(s.name, [])],
            }
            for s in sweeps
        },
        "stage_ms_per_frame": summary.stage_ms,
        "resumed_frames": summary.resumed,
        "notes": notes,
        "config": _jsonable(asdict(config)),
    }
    write_json_atomic(summary.out / "report.json", report)
    lines = ["# rslos3d collect report", "", f"{summary.labelled} frames labelled, {summary.skipped} skipped"
             f" ({summary.resumed} taken from an earlier run).", "", "| sweep | kind | object | frames | labelled | skipped |",
             "|---|---|---|---|---|---|"]
    for name, entry in report["sweeps"].items():
        lines.append(f"| {name} | {entry['kind']} | {entry['object'] or ''} | {entry['frames']} | {entry['labelled']} | {entry['skipped']} |")
    skipped = [o for o in summary.outcomes if o.status == "skipped"]
    if skipped:
        lines += ["", "## Skipped frames", "", "| sweep | frame | reason |", "|---|---|---|"]
        lines += [f"| {o.sweep} | {o.id} | {o.reason} |" for o in skipped]
    if summary.stage_ms:
        lines += ["", "## Time per frame (ms)", "", "| " + " | ".join(summary.stage_ms) + " |",
                  "|" + "---|" * len(summary.stage_ms), "| " + " | ".join(f"{v:.1f}" for v in summary.stage_ms.values()) + " |"]
    lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    write_text_atomic(summary.out / "report.md", "\n".join(lines) + "\n")


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value
