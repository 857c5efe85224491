"""``collect``: the run over sweeps. Configuration errors first; then [calibration check, time offset] -> arm and
background sweeps -> the robot's hand -> the SRN (trained unless given) -> object sweeps, pass 1 on the engine's
workers and each sweep's pass 2 beside the next sweep's pass 1 (its model in a thread, its frames on the workers) ->
clouds, scores against gt, COCO export, view page and the reports (``report_markdown``)."""

from __future__ import annotations

import hashlib
import json
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np

from .. import IMPORTED_AT
from ..calibration_check import camera_source
from ..clouds import cloud_names, fuse_outputs, fuse_sweep
from ..coco import export_coco
from ..engines import Engine, input_digest, make_engine
from ..errors import InputError, cannot_write
from ..evaluation import evaluate
from ..fusion import View
from ..imageio import remove_temporaries, write_json_atomic
from ..lock import OutputLock
from ..pass2 import PASS1_FOLDER, FramePass2, Pass1Frame, relabel_and_encode, relabel_sweep
from ..report import REPORT_FORMAT, VIEW_PAGE, FrameOutcome, SrnRecord
from ..srn.model import Checkpoint, check_compatible, read_checkpoint
from ..srn.train import TrainSummary, train_from_sweeps
from ..static_scene import SceneColour
from ..sweep import Sweep
from ..timing import StageTimer
from .config import OUTPUT_ONLY_FIELDS, SRN_FILE, CollectConfig
from .frame import SweepContext, check_sweep
from .hands import hand_key, hand_report, learn_hands
from .journal import Journal
from .measures import CameraMeasures, camera_measures, camera_scene, keeps_pose
from .outputs import StreamedScores, has_gt
from .predicted import stamp_overlays, truth_of, with_predictions, write_retention
from .prepare import apply_time_offset, calibrate_cameras
from .report_markdown import write_reports
from .summary import CollectSummary
from .workers import FileCopy, label_sweep, pending_frames, robot_and_volumes, sweep_job, worker_mesh


def collect(sweeps: Sequence[Sweep], out: str | Path, config: CollectConfig = CollectConfig(),
            progress: Callable[[int], None] | None = None, force: bool = False, srn_checkpoint: Path | None = None,
            train_progress: Callable[[str, int, int], None] | None = None) -> CollectSummary:
    """Labels every frame of ``sweeps`` into ``out``; frames already in the journal are kept (resume).

    Arm and background sweeps first, then (for object sweeps, method ``rslos`` with the SRN) the
    SRN is trained into ``out/srn/srn.pt`` unless ``srn_checkpoint`` is given, then object sweeps.
    ``progress(n)`` counts frames; ``train_progress`` is passed to the SRN training. The run holds ``out``'s lock
    (``lock.OutputLock``: ``OutputLocked`` while another live run holds it; re-entrant, so the CLI's is kept).
    """
    with OutputLock(out, "rslos3d.pipeline.collect"):
        return _collect(sweeps, Path(out), config, progress, force, srn_checkpoint, train_progress)


def _collect(sweeps: Sequence[Sweep], out: Path, config: CollectConfig, progress: Callable[[int], None] | None,
             force: bool, srn_checkpoint: Path | None,
             train_progress: Callable[[str, int, int], None] | None) -> CollectSummary:
    names = [s.name for s in sweeps]
    if len(set(names)) != len(names):
        duplicate = next(n for n in names if names.count(n) > 1)
        raise InputError(None, "sweeps", "sweep folders with distinct names", f"'{duplicate}' twice")
    for sweep in sweeps:  # configuration errors first, before any frame is touched
        robot, volumes = robot_and_volumes(sweep.robot.urdf, config.foreground)  # labelling in this process reuses them
        check_sweep(sweep, robot)
    calibration = None
    if config.calibrate == "auto":
        sweeps, calibration = calibrate_cameras(sweeps, Path(out))
    time_offset = None
    if config.time_offset != 0:
        sweeps, time_offset = apply_time_offset(sweeps, config)
    contexts = [SweepContext(sweep, *robot_and_volumes(sweep.robot.urdf, config.foreground)) for sweep in sweeps]
    object_sweeps = [c.sweep for c in contexts if c.sweep.kind == "object"]
    needs_srn = bool(object_sweeps) and config.method == "rslos" and config.arm_mask == "srn"
    checkpoint = None
    if needs_srn and srn_checkpoint is None and not any(s.kind == "arm" for s in sweeps):
        raise InputError(object_sweeps[0].json_path, "kind", "arm sweeps among the inputs to train the SRN on, "
                         "or a trained SRN (--srn CKPT)",
                         f"only object/background sweeps ({len(object_sweeps)} object)")
    if needs_srn and srn_checkpoint is not None:
        checkpoint, _ = read_checkpoint(srn_checkpoint)
        for sweep in object_sweeps:
            check_compatible(checkpoint, sweep.camera.size, sweep.json_path)
    elif needs_srn:
        arm_sizes = {s.camera.size for s in sweeps if s.kind == "arm"}
        for sweep in object_sweeps:
            if sweep.camera.size not in arm_sizes:
                raise InputError(sweep.camera.source or sweep.json_path, "width/height",
                                 "the image size of the arm sweeps the SRN is trained on (" +
                                 ", ".join(f"{w}x{h}" for w, h in sorted(arm_sizes)) + ")",
                                 f"{sweep.camera.width}x{sweep.camera.height}")
    if bool(object_sweeps) and config.method == "rslos" and config.arm_mask == "model":
        for context in contexts:
            if context.sweep.kind == "object" and not context.robot.visual_meshes:
                raise InputError(context.robot.urdf_path, "visual", "visual meshes (needed by --arm-mask model)",
                                 "none")

    out.mkdir(parents=True, exist_ok=True)
    remove_temporaries(out)  # what a killed run's writer left half-way (before any worker of this run starts)
    settings = {"format": REPORT_FORMAT, "config": config.to_dict(without=OUTPUT_ONLY_FIELDS),
                "srn_checkpoint": _file_digest(srn_checkpoint) if srn_checkpoint else None}
    settings_path = out / "journal" / "settings.json"
    journal = Journal(out)
    if force:
        for path in journal.folder.glob("*.jsonl"):
            path.unlink()
        for path in (out / SRN_FILE, out / SRN_FILE.with_name(SRN_FILE.name + ".resume")):
            path.unlink(missing_ok=True)
    elif settings_path.exists() and json.loads(settings_path.read_text()) != settings:
        raise InputError(out, "journal/settings.json", "the settings of the run being resumed (use --force "
                         "to relabel, or another --out)", "different settings")
    write_json_atomic(settings_path, settings)

    timer = StageTimer()
    outcomes: list[FrameOutcome] = []
    with StreamedScores(out) as streamed:  # the scores of each sweep made as it finishes (outputs)
        with make_engine(config.engine, engine_inputs(sweeps) if config.engine.engine == "ray" else ()) as engine:
            pass2: dict[str, dict] = {}
            fused: dict[str, dict] = {}
            hands: dict[tuple[str, str], dict] = {}
            cameras: dict[str, dict] = {}
            labelling_start = time.perf_counter()
            resumed, srn_report = _label_all(contexts, out, config, engine, journal, timer, outcomes, progress,
                                             needs_srn, checkpoint, srn_checkpoint, train_progress, pass2, fused, hands,
                                             cameras, streamed)
            labelling_end = time.perf_counter()
        processed = len(outcomes) - resumed
        clouds = None
        later = [c for c in contexts if c.sweep.kind == "object"]
        if later:  # recomputed from the label files on every run: a resumed run fuses what is there now
            with timer("fusion"):
                clouds = fuse_outputs(out, [c.sweep for c in later], config.fusion, fused=fused)
        with_gt = [s for s in sweeps if has_gt(s)]
        summary = CollectSummary(out, tuple(outcomes), timer.per_frame_ms(processed), resumed, srn_report, None,
                                 clouds, None, pass2=pass2 or None, calibration=calibration,
                                 time_offset=time_offset, hand=hand_report(hands, out), cameras=cameras or None,
                                 engine={"engine": config.engine.engine, "workers": config.engine.workers,
                                         **engine.events.to_dict()})
        summary = with_predictions(summary, sweeps, config.quality)  # before the COCO export, which scores by them
        stamp_overlays(out, summary)
        write_reports(summary, sweeps, config)  # first: the COCO export and the viewer read report.json's sweeps
        # The scores against gt (where there is any; most made already, sweep by sweep, beside the labelling), the COCO
        # export and the view page only read the outputs: they run side by side, the scores in threads of their own, and
        # the report is written again with all of them.
        with ThreadPoolExecutor(2, thread_name_prefix="scores") as pool:
            scores = _submit_scores(pool, out, with_gt, bool(pass2), streamed)
            if config.coco is not None and any(s.kind == "object" for s in sweeps):
                summary = replace(summary, coco=_coco_entry(out, config, sweeps))
            if config.view_page:
                summary = replace(summary, view_page=_view_page(out))
            metrics, cloud_scores, truth = _scores_result(scores)
        write_retention(out, summary, truth)
        end = time.perf_counter()
        wall = {"start_up": labelling_start - IMPORTED_AT, "labelling": labelling_end - labelling_start,
                "outputs": end - labelling_end, "total": end - IMPORTED_AT}
        summary = replace(summary, metrics=metrics, cloud_scores=cloud_scores,
                          wall_s={k: round(v, 3) for k, v in wall.items()})
        write_reports(summary, sweeps, config)
        return summary


def engine_inputs(sweeps: Sequence[Sweep]) -> list[tuple[str, str | None]]:
    """What every Ray node must read as the driver does (``engines.check_inputs``): per sweep its sweep.json, camera
    file and URDF byte for byte, its first and last frames' images by their presence."""
    inputs: dict[str, str | None] = {}
    for sweep in sweeps:
        for path in (sweep.json_path, sweep.camera.source, sweep.robot.urdf):
            if path is not None and str(path) not in inputs and Path(path).is_file():
                inputs.update([input_digest(path)])
        for frame in (sweep.frames[:1] + sweep.frames[-1:]) if sweep.frames else ():
            inputs.setdefault(str(sweep.rgb_path(frame.id)), None)
            inputs.setdefault(str(sweep.depth_path(frame.id)), None)
    return list(inputs.items())


def _submit_scores(pool: ThreadPoolExecutor, out: Path, with_gt: list[Sweep], pass1_too: bool,
                   streamed: StreamedScores) -> tuple | None:
    """The scores against gt of ``with_gt``'s sweeps submitted to ``pool``: the labels' (with the clouds') and, where
    pass 2 relabelled, pass 1's (for the side-by-side table); None without gt. What ``streamed`` scored already is
    taken as it is."""
    if not with_gt:
        return None
    return (pool.submit(lambda: evaluate(out, with_gt, "labels", streamed.labels(), streamed.clouds())),
            pool.submit(lambda: evaluate(out, with_gt, PASS1_FOLDER, streamed.pass1())) if pass1_too else None)


def _scores_result(scores: tuple | None) -> tuple[dict | None, dict | None, dict | None]:
    """(metrics, cloud scores, each object frame's IoU by (sweep, id)) of ``_submit_scores``; a broken gt/ file costs
    the metrics, never the labels."""
    if scores is None:
        return None, None, None
    labels, pass1 = scores
    try:
        evaluation = labels.result()
        metrics, cloud_scores = dict(evaluation["overall"]), evaluation.get("clouds")
        if pass1 is not None:
            metrics["pass1"] = dict(pass1.result()["overall"])
    except (InputError, ValueError) as error:
        return {"error": str(error)}, None, None
    return metrics, cloud_scores, truth_of(evaluation.get("sweeps"))


def _coco_entry(out: Path, config: CollectConfig, sweeps: Sequence[Sweep]) -> dict:
    """The COCO export of the labels and the report's entry for it (or the error: made from the labels, never worth
    them)."""
    assert config.coco is not None  # collect asks for the entry only with a COCO config
    try:
        export = export_coco(out, config.coco, sweeps)
    except (InputError, OSError) as error:
        if cannot_write(error):  # a full disk stops the run (it resumes), not just the export
            raise
        return {"error": str(error)}
    return {"folder": str(export.folder.relative_to(out)), "train_images": export.train_images,
            "val_images": export.val_images, "annotations": export.annotations,
            "categories": list(export.categories), "rle_for_holes": export.rle_for_holes,
            "dropped": dict(export.dropped), "not_exported": dict(export.not_exported)}


def _view_page(out: Path) -> str:
    """Writes the 3D view page; the report's entry (its name, or why not: a picture of the results, never worth
    them)."""
    from ..viewer.meshcat_scene import write_static_html

    try:
        write_static_html(out, out / VIEW_PAGE)
    except (InputError, OSError, RuntimeError) as error:
        if cannot_write(error):
            raise
        return f"not written: {error}"
    return VIEW_PAGE


def _label_all(contexts: list[SweepContext], out: Path, config: CollectConfig, engine: Engine, journal: Journal,
               timer: StageTimer, outcomes: list[FrameOutcome], progress: Callable[[int], None] | None,
               needs_srn: bool, checkpoint: Checkpoint | None, srn_checkpoint: Path | None,
               train_progress: Callable[[str, int, int], None] | None, pass2: dict[str, dict],
               fused: dict[str, dict], hands: dict[tuple[str, str], dict],
               cameras: dict[str, dict], streamed: StreamedScores) -> tuple[int, SrnRecord | None]:
    """Arm and background sweeps, the learned hand of each robot (``hands``, by ``hand_key``), the SRN (trained
    here unless given), then object sweeps, each relabelled by pass 2 after its pass 1 when ``config.passes`` is 2
    (``pass2`` gets each sweep's summary, ``fused`` its cloud's ``fusion.json`` entry, fused from the views pass 2
    holds, ``cameras`` what the arm sweeps measured of each object sweep's camera): (resumed, SRN report). Each sweep
    is handed to ``streamed`` to be scored once its files are final.

    A sweep's pass 2 runs in a thread of this process while the workers label the next sweep's pass 1 (one pass 2
    at a time, so at most two sweeps' frames are held): the thread builds and carves the sweep's model, the
    engine's workers relabel its frames (``pass2.relabel_and_encode``, the model shipped to each once) beside the
    next sweep's pass 1, and the thread writes and fuses what they return, in the frames' order; its outcomes are
    folded in when it ends. Neither pass depends on the other's timing: the files are those of one pass after the
    other."""
    resumed = 0
    first = [c for c in contexts if c.sweep.kind != "object"]
    later = [c for c in contexts if c.sweep.kind == "object"]
    names = cloud_names([c.sweep for c in later])
    for context in first:
        resumed += label_sweep(sweep_job(context, out, config), engine, journal, timer, outcomes, progress,
                               context.sweep.frames)
        streamed.sweep_done(context.sweep, False)
    arm_sweeps = [c.sweep for c in first if c.sweep.kind == "arm"]
    measures = camera_measures(arm_sweeps, outcomes, config)  # per camera file: halo, occluder margin
    # per camera file: its static scene (path, camera pose, colour), where the camera is fixed
    scenes: dict[str, tuple[Path, np.ndarray, SceneColour] | None] = {}
    if later and config.hand.enabled and config.method == "rslos":
        with timer("hand_model"):
            hands.update(learn_hands([c for c in first if c.sweep.kind == "arm"], out, config))
    srn_report = None
    if later:
        no_srn = None
        pending = any(pending_frames(c, out, journal, config) for c in later)
        if needs_srn and checkpoint is None and not pending and (out / SRN_FILE).exists():
            # A resumed run whose object frames are all done: the trained SRN is reported, not retrained.
            checkpoint, _ = read_checkpoint(out / SRN_FILE)
            srn_report = _trained_report(out, checkpoint)
        elif needs_srn and checkpoint is None:
            try:
                training = train_from_sweeps([c.sweep for c in first], out / "labels", out / SRN_FILE, config.srn,
                                             train_progress, config.foreground.grasp_offset_m)
            except InputError as error:  # e.g. every arm frame was skipped: the object frames say so, the run ends
                no_srn = f"no SRN to subtract the arm: {error}"
            else:
                srn_report = _training_report(training, out)
        elif checkpoint is not None:
            srn_report = SrnRecord(str(srn_checkpoint), True, checkpoint.val_iou, checkpoint.epoch, checkpoint.kind)
        # the sweep whose pass 2 runs: its future, context, first outcome's index and pass 1's frames (its images)
        running: tuple[Future, SweepContext, int, dict[str, Pass1Frame]] | None = None
        stop = threading.Event()  # set when the run stops (Ctrl-C, SIGTERM, an error): pass 2's thread leaves off
        with ThreadPoolExecutor(1, thread_name_prefix="pass2") as pass2_thread, _stopping(stop):
            for context in later:
                if no_srn:
                    for frame in context.sweep.frames:  # not journaled: a rerun with usable arm sweeps labels them
                        outcomes.append(FrameOutcome(context.sweep.name, frame.id, "skipped", no_srn))
                        if progress:
                            progress(1)
                    continue
                arm = config.arm_mask if config.method == "rslos" else "none"
                hand_path = hands.get(hand_key(context.sweep), {}).get("path")
                hand_mesh = FileCopy.of(hand_path) if hand_path else None  # shipped: no worker reads OUT
                srn = FileCopy.of(srn_checkpoint or out / SRN_FILE) if arm == "srn" else None
                source = camera_source(context.sweep)
                camera = measures.get(source, CameraMeasures())
                if source not in scenes and config.method == "rslos":
                    with timer("static_scene"):
                        scenes[source] = camera_scene(source, arm_sweeps, context.robot, out, config)
                scene = scenes.get(source)
                if scene is not None and keeps_pose(context.sweep, context.robot, scene[1], config):
                    camera = replace(camera, scene_path=scene[0], scene_colour=scene[2])
                cameras.setdefault(source, camera.to_dict(out))
                job = sweep_job(context, out, config, arm, srn, hand_mesh, camera)
                handed: dict[str, Pass1Frame] = {}
                resumed += label_sweep(job, engine, journal, timer, outcomes, progress, context.sweep.frames, handed)
                if not config.relabels(context.sweep):
                    streamed.sweep_done(context.sweep, False)
                else:
                    first_of_sweep = len(outcomes) - len(context.sweep.frames)
                    pass1_labelled = frozenset(o.id for o in outcomes[first_of_sweep:] if o.status == "labelled")
                    if running is not None:  # one pass 2 at a time: the previous sweep's ends first
                        _fold_pass2(*running, outcomes, pass2, fused, streamed, names)

                    # a def, not a lambda: mypy cannot infer a lambda with a default argument as relabel_sweep's Fuse
                    def fuse(views: Iterable[View | tuple[str, str]], context: SweepContext = context) -> dict:
                        return fuse_sweep(out, context.sweep, views, config.fusion, names[context.sweep.name])

                    future = pass2_thread.submit(
                        relabel_sweep, context.sweep, context.robot,
                        worker_mesh(context.robot, hand_mesh, context.sweep.robot.gripper_link), out, config.relabel,
                        config.foreground, job.overlay_ids, progress, timer, pass1_labelled, handed, fuse,
                        camera.halo_px, camera.scene() if config.static_scene.enabled else None, config.static_scene,
                        partial(engine.map, relabel_and_encode), stop)
                    running = (future, context, first_of_sweep, handed)
            if running is not None:
                _fold_pass2(*running, outcomes, pass2, fused, streamed, names)
    return resumed, srn_report


@contextmanager
def _stopping(stop: threading.Event) -> Iterator[None]:
    """Sets ``stop`` when the block leaves on an exception (before the pass-2 thread is waited for)."""
    try:
        yield
    except BaseException:
        stop.set()
        raise


def _fold_pass2(future: Future, context: SweepContext, first_of_sweep: int, handed: dict[str, Pass1Frame],
                outcomes: list[FrameOutcome], pass2: dict[str, dict], fused: dict[str, dict],
                streamed: StreamedScores, names: dict[str, str]) -> None:
    """A sweep's pass 2 (``future`` of ``relabel_sweep``), once it ends, folded into the run's records: its frames'
    outcomes (from index ``first_of_sweep``), its summary and its cloud's entry; then the sweep is scored
    (``streamed``, with pass 1's images ``handed`` over; its cloud by its name in ``names``)."""
    result = future.result()
    fused[context.sweep.name] = result.fusion
    end = first_of_sweep + len(context.sweep.frames)
    outcomes[first_of_sweep:end] = [_with_pass2(o, result.frames[o.id]) for o in outcomes[first_of_sweep:end]]
    pass2[context.sweep.name] = result.summary()

    streamed.sweep_done(context.sweep, True, handed, (names[context.sweep.name], context.robot))


def _with_pass2(outcome: FrameOutcome, frame: FramePass2) -> FrameOutcome:
    """A frame's pass-1 outcome with pass 2's verdict on top (pass 1's kept under ``pass1``)."""
    if frame.status is None:  # no model: pass 1's verdict stands
        return replace(outcome, pass2={"note": frame.reason})
    return replace(outcome, status=frame.status, reason=frame.reason, object_px=frame.object_px,
                   pass1={"status": outcome.status, "reason": outcome.reason, "object_px": outcome.object_px},
                   pass2={"depth_agreement": frame.depth_agreement, "pass1_iou": frame.pass1_iou,
                          "amodal_px": frame.amodal_px, "unexplained_px": frame.unexplained_px,
                          "uncertain_px": frame.uncertain_px, "no_depth_px": frame.no_depth_px,
                          "in_front_px": frame.in_front_px, "object_depth_m": frame.object_depth_m})


def _trained_report(out: Path, checkpoint: Checkpoint) -> SrnRecord:
    """The record of an SRN trained by an earlier run (from its resume state when present)."""
    record = SrnRecord(str(SRN_FILE), False, checkpoint.val_iou, checkpoint.epoch, epochs_run=checkpoint.epoch,
                       minutes=float("nan"))
    resume = out / SRN_FILE.with_name(SRN_FILE.name + ".resume")
    if resume.exists():
        state = json.loads(read_checkpoint(resume)[1]["progress"])
        record = replace(record, epochs_run=state["epoch"], minutes=state["seconds"] / 60,
                         history=tuple(state["history"]), stopped_early=state.get("stopped_early", False))
    return record


def _training_report(training: TrainSummary, out: Path) -> SrnRecord:
    return SrnRecord(str((out / SRN_FILE).relative_to(out)), False, training.best_val_iou, training.best_epoch,
                     epochs_run=training.epochs_run, minutes=training.seconds / 60,
                     stopped_early=training.stopped_early, train_frames=training.train_frames,
                     val_frames=training.val_frames, history=tuple(training.history))


def _file_digest(path: Path) -> dict:
    return {"path": str(Path(path).resolve()), "sha256": hashlib.sha256(Path(path).read_bytes()).hexdigest()}
