"""Stage: COCO instance annotations from label images (collect's labels, or the sweeps' ``gt/``).

One category per held object (the object sweeps' ``object`` names, sorted; ``robot`` last when
``include_robot``), one instance per labelled frame: the label-2 pixels of an object-sweep
frame, whatever their connected components. ``export_coco`` writes::

    OUT/coco/train.json, val.json   COCO instances (``file_name`` relative to the json's folder)
    OUT/coco/images/<sweep>/<id>.png the RGB frames they name, copied (default) or linked
    OUT/coco/export.json            what was exported, what was dropped and which frames were not, and why

(``OUT/coco_gt/`` for ``source="gt"``: the same frames and ids from the sweeps' ground truth.)

Masks are polygons (default) or COCO RLE (``coco_masks``: traced so that pycocotools gives back exactly
the mask). A COCO polygon cannot hold a hole (several polygons are a union), so an
instance whose mask has holes (a mug's handle, an object seen between fingers) is written as
RLE instead and counted (``holes="rle"``, the default), or its holes are filled
(``holes="fill"``); ``fill_holes_below_px`` fills only holes smaller than that first (most holes
in collect's labels are single pixels). Area and bbox come from pycocotools (``area`` /
``toBbox``) of the RLE of the annotation as written, so they describe what a reader decodes.
Scores of an export against ground truth: ``coco_eval``.
"""

from __future__ import annotations

import numbers
import os
import shutil
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from types import MappingProxyType

import cv2
import numpy as np
from pycocotools import mask as mask_utils

from .coco_masks import mask_polygons, polygons_to_rle, rle_encode
from .contract import LABEL_OBJECT, LABEL_ROBOT, REFERENCE_AREA_PX
from .errors import ConfigError, InputError, check_choice, check_number
from .evaluation import MIN_OBJECT_PX
from .imageio import read_label, read_rgb, write_json_atomic
from .report import REPORT_FILE, FrameOutcome, read_report
from .sweep import Sweep, read_sweep, sweeps_by_name

COCO_FORMAT = "rslos3d.coco/1"
EXPORT_FORMAT = "rslos3d.coco_export/1"
MASK_FORMATS = ("polygon", "rle")
SPLITS = ("frame", "sweep")
IMAGE_MODES = ("copy", "link")
SOURCES = ("labels", "pass1", "gt")
HOLE_MODES = ("rle", "fill")
ROBOT_CATEGORY = "robot"


@dataclass(frozen=True)
class CocoConfig:
    """What ``export_coco`` writes. Pixel counts are for 640x480 images and scale with the image area."""

    mask_format: str = "polygon"
    """``polygon`` (COCO's usual instance format) or ``rle`` (compressed RLE, exact by construction)."""
    holes: str = "rle"
    """Polygon mode, a mask with holes: ``rle`` writes that instance as RLE (counted), ``fill`` fills its holes."""
    split_by: str = "frame"
    """``frame``: frames drawn at random (by ``seed``) for val; ``sweep``: whole sweeps go to val."""
    val_fraction: float = 0.2
    """Fraction of the frames (or sweeps) that go to val.json, in [0, 1)."""
    seed: int = 0
    """Seed of the train/val draw."""
    images: str = "copy"
    """``copy`` the RGB frames under ``images/`` or ``link`` them (relative symbolic links)."""
    include_robot: bool = False
    """Also export the robot (label 1) as a category: one instance per object- and arm-sweep frame."""
    source: str = "labels"
    """``labels``: collect's ``OUT/labels``; ``pass1``: its first-pass labels ``OUT/pass1`` (written when pass 2 ran:
    the labels before the consistent-labels stage); ``gt``: the sweeps' ``gt/`` (the self-check, a test set)."""
    fill_holes_below_px: float = 0.0
    """Polygon mode: holes smaller than this (px at 640x480, scaled by area) are filled before tracing,
    larger ones follow ``holes``; 0 (default) fills none. Measured on a synth + collect run (docs/cli/export_coco.md):
    most holes in collect's object labels are single pixels."""
    min_area_px: float = MIN_OBJECT_PX
    """An instance smaller than this (px at 640x480, scaled by area) is dropped; the floor below which
    ``evaluate`` ignores a ground-truth object as all but hidden behind the arm (100 px)."""
    folder: str | None = None
    """Folder under OUT written to; default ``coco`` (labels), ``coco_pass1`` or ``coco_gt``."""
    min_predicted_iou: float = 0.0
    """Object frames whose predicted IoU (report.json's ``predicted_iou``, ``rslos3d.quality``) is below this are left
    out (counted in export.json's ``not_exported``); 0 keeps every frame. Labels only (gt needs no prediction)."""

    def __post_init__(self) -> None:
        for name, allowed in (("mask_format", MASK_FORMATS), ("holes", HOLE_MODES), ("split_by", SPLITS),
                              ("images", IMAGE_MODES), ("source", SOURCES)):
            check_choice(self, name, getattr(self, name), allowed)
        # [0, 1): check_number has no open upper bound (a val fraction of 1 leaves nothing to train on), so by hand;
        # NaN and inf fail the comparison, a bool is refused as check_number refuses it
        if (isinstance(self.val_fraction, bool) or not isinstance(self.val_fraction, numbers.Real)
                or not 0 <= self.val_fraction < 1):
            raise ConfigError(self, "val_fraction", "a finite number in [0, 1)", self.val_fraction)
        for name in ("fill_holes_below_px", "min_area_px"):  # areas scaled with the image: not whole pixels
            check_number(self, name, getattr(self, name), 0)
        check_number(self, "min_predicted_iou", self.min_predicted_iou, 0, 1)

    @property
    def folder_name(self) -> str:
        return self.folder or {"labels": "coco", "pass1": "coco_pass1", "gt": "coco_gt"}[self.source]


@dataclass(frozen=True)
class Instance:
    """One COCO instance built from a mask, or why it was dropped.

    ``segmentation`` is a polygon list or an RLE dict (``counts`` as str); ``bbox`` is
    [x, y, w, h] px; ``area_px`` the pixels of the segmentation as written. ``dropped`` names the
    reason when the instance is not kept (then the other fields describe the mask as far as known).
    """

    segmentation: list | dict | None
    area_px: float
    bbox: tuple[float, float, float, float]
    rle_for_holes: bool = False
    dropped: str | None = None
    filled_hole_px: int = 0
    """Pixels of holes below ``fill_holes_below_px`` filled before tracing (polygon mode)."""


def mask_instance(mask: np.ndarray, config: CocoConfig) -> Instance:
    """The COCO instance of an (H, W) bool ``mask`` under ``config`` (format, holes, ``min_area_px``)."""
    height, width = mask.shape
    pixels = int(np.count_nonzero(mask))
    min_px = config.min_area_px * height * width / REFERENCE_AREA_PX
    if pixels == 0:
        return Instance(None, 0.0, (0.0, 0.0, 0.0, 0.0), dropped="empty mask")
    if pixels < min_px:
        return Instance(None, float(pixels), (0.0, 0.0, 0.0, 0.0),
                        dropped=f"below min_area_px ({pixels} < {min_px:.0f} px)")
    rle_for_holes, filled_px = False, 0
    if config.mask_format == "rle":
        segmentation: list | dict = rle_encode(mask)
        rle = dict(segmentation)
    else:
        if config.fill_holes_below_px > 0:
            filled = fill_small_holes(mask, config.fill_holes_below_px * height * width / REFERENCE_AREA_PX)
            filled_px, mask = int(np.count_nonzero(filled)) - pixels, filled
        polygons, holes = mask_polygons(mask)
        if holes and config.holes == "rle":
            segmentation, rle_for_holes = rle_encode(mask), True
            rle = dict(segmentation)
        else:
            if not polygons:
                return Instance(None, float(pixels), (0.0, 0.0, 0.0, 0.0), dropped="no polygon with >= 3 points")
            segmentation, rle = polygons, polygons_to_rle(polygons, height, width)
    area = float(mask_utils.area(rle))
    if area < min_px:  # e.g. filled holes cannot shrink it, but a degenerate polygon can
        return Instance(None, area, (0.0, 0.0, 0.0, 0.0), dropped=f"below min_area_px ({area:.0f} < {min_px:.0f} px)")
    bbox = tuple(float(v) for v in mask_utils.toBbox(rle))
    return Instance(segmentation, area, bbox, rle_for_holes, None, filled_px)


def fill_small_holes(mask: np.ndarray, below_px: float) -> np.ndarray:
    """(H, W) bool ``mask`` with its holes (4-connected background regions off the border) under ``below_px`` filled."""
    count, regions, stats, _ = cv2.connectedComponentsWithStats((~mask.astype(bool)).astype(np.uint8), connectivity=4)
    border = np.unique(np.concatenate([regions[0], regions[-1], regions[:, 0], regions[:, -1]]))
    small = np.zeros(count, bool)
    small[1:] = stats[1:, cv2.CC_STAT_AREA] < below_px
    small[border] = False
    small[0] = False  # label 0: the mask itself
    return mask.astype(bool) | small[regions]


def categories_for(object_names: Sequence[str], include_robot: bool = False) -> list[dict]:
    """COCO categories: the objects sorted by name (ids 1..K), then ``robot`` (K + 1) when asked."""
    names = sorted(set(object_names))
    if include_robot and ROBOT_CATEGORY in names:
        raise InputError(None, "object", f"object names other than '{ROBOT_CATEGORY}' with include_robot",
                         ROBOT_CATEGORY)
    categories = [{"id": i + 1, "name": name, "supercategory": "object"} for i, name in enumerate(names)]
    if include_robot:
        categories.append({"id": len(names) + 1, "name": ROBOT_CATEGORY, "supercategory": "robot"})
    return categories


def coco_document(images: Sequence[dict], annotations: Sequence[dict], categories: Sequence[dict],
                  description: str) -> dict:
    """A COCO instances JSON object."""
    return {"info": {"description": description, "version": COCO_FORMAT}, "licenses": [],
            "images": list(images), "annotations": list(annotations), "categories": list(categories)}


def annotation_entry(instance: Instance, annotation_id: int, image_id: int, category_id: int,
                     iscrowd: int = 0, score: float | None = None) -> dict:
    """The COCO annotation of a kept ``instance``; ``score``: the label's predicted IoU, where there is one."""
    entry = {"id": annotation_id, "image_id": image_id, "category_id": category_id,
             "segmentation": instance.segmentation, "area": instance.area_px, "bbox": list(instance.bbox),
             "iscrowd": iscrowd}
    if score is not None:
        entry["score"] = score
    return entry


def split_val(keys: Sequence[tuple[str, str]], config: CocoConfig) -> set[tuple[str, str]]:
    """The (sweep, frame id) keys that go to val, drawn by ``config.seed`` from all candidate frames.

    The draw is over every candidate frame, exported or not, so the labels and gt exports of one
    output folder split alike. ``frame``: round(val_fraction x frames) frames (at least one when
    the fraction is positive and there are two or more); ``sweep``: as many whole sweeps, at least
    one and never all of them when there are two or more.
    """
    if config.val_fraction <= 0 or len(keys) < 2:
        return set()
    rng = np.random.default_rng(config.seed)
    if config.split_by == "frame":
        ordered = sorted(keys)
        count = min(max(1, round(config.val_fraction * len(ordered))), len(ordered) - 1)
        return {ordered[i] for i in rng.permutation(len(ordered))[:count]}
    sweeps = sorted({sweep for sweep, _ in keys})
    if len(sweeps) < 2:
        return set()
    count = min(max(1, round(config.val_fraction * len(sweeps))), len(sweeps) - 1)
    chosen = {sweeps[i] for i in rng.permutation(len(sweeps))[:count]}
    return {key for key in keys if key[0] in chosen}


# --- the export of an output folder (reads and writes files) ------------------------------------

@dataclass(frozen=True)
class CocoSummary:
    """What ``export_coco`` wrote: paths, counts, and reasons counted (details in ``export_json``)."""

    folder: Path
    train_json: Path
    val_json: Path
    export_json: Path
    train_images: int
    val_images: int
    annotations: int
    categories: tuple[str, ...]
    rle_for_holes: int
    """Instances written as RLE in polygon mode because their masks have holes."""
    dropped: Mapping[str, int] = field(default_factory=lambda: MappingProxyType({}))
    """Instances dropped, by reason."""
    not_exported: Mapping[str, int] = field(default_factory=lambda: MappingProxyType({}))
    """Frames not exported, by reason."""


@dataclass
class SweepEntry:
    """A sweep as the export sees it: from report.json and / or its folder, or the problem finding it."""

    name: str
    kind: str | None
    object: str | None
    root: str | None
    sweep: Sweep | None = None
    problem: str | None = None
    outcomes: dict[str, FrameOutcome] = field(default_factory=dict)
    frame_ids: list[str] = field(default_factory=list)


def export_coco(out: str | Path, config: CocoConfig = CocoConfig(),
                sweeps: Sequence[Sweep | str | Path] | None = None) -> CocoSummary:
    """Exports a collect output folder ``out`` (or its sweeps' gt/) as COCO into ``out/<config.folder_name>``.

    Reads ``out/report.json`` for the sweeps, their folders (``root``) and each frame's status.
    ``sweeps`` (Sweep objects, sweep or dataset folders) locates sweeps by name where the
    report names no folder (an older collect) or one that moved, and stands in for a missing
    report. What cannot be exported (a sweep folder missing, a frame skipped by collect, a missing,
    unreadable or wrong-size label, an unreadable RGB frame) is listed in ``export.json``; only a
    missing report with no ``sweeps`` is an ``InputError``.
    """
    out = Path(out)
    given = sweeps_by_name(sweeps)
    notes: list[str] = []
    entries = sweep_entries(out, given, notes)
    kinds = ("object", "arm") if config.include_robot else ("object",)
    names_of_objects = sorted({e.object for e in entries if e.kind == "object" and e.object})
    categories = categories_for(names_of_objects, config.include_robot)
    category_id = {c["name"]: c["id"] for c in categories}
    folder = out / config.folder_name
    exported = [e for e in entries if e.kind in kinds]
    keys = [(e.name, frame_id) for e in exported for frame_id in e.frame_ids]
    val = split_val(keys, config)
    image_id = {key: i + 1 for i, key in enumerate(sorted(keys))}

    documents = {"train": ([], []), "val": ([], [])}
    not_exported: list[dict] = []
    dropped: list[dict] = []
    rle_holes: list[dict] = []
    filled_holes: list[dict] = []
    written: set[Path] = set()
    sweep_report: dict[str, dict] = {}
    next_annotation = 1
    for entry in entries:
        sweep_report[entry.name] = {"kind": entry.kind, "object": entry.object, "root": entry.root,
                                    "exported": entry.kind in kinds, "problem": entry.problem,
                                    "images": 0, "annotations": 0}
        if entry.kind not in kinds:
            continue
        for frame_id in entry.frame_ids:
            key = (entry.name, frame_id)
            where = {"sweep": entry.name, "id": frame_id}
            labels, reason, detail = _frame_labels(out, entry, frame_id, config)
            rgb_path = entry.sweep.rgb_path(frame_id) if entry.sweep is not None else None
            if labels is not None:
                reason, detail = _check_rgb(rgb_path, labels.shape)
            predicted = _predicted_iou(entry, frame_id, config)
            if reason is None and entry.kind == "object" and config.min_predicted_iou > 0:
                if predicted is None:
                    reason, detail = "no predicted IoU", "report.json has no predicted_iou for it (an older collect)"
                elif predicted < config.min_predicted_iou:
                    reason, detail = "below min_predicted_iou", f"predicted IoU {predicted:.3f}"
            if reason is not None:
                not_exported.append({**where, "reason": reason, "detail": detail})
                continue
            wanted = []
            if entry.kind == "object":
                wanted.append((entry.object, labels == LABEL_OBJECT))
            if config.include_robot:
                wanted.append((ROBOT_CATEGORY, labels == LABEL_ROBOT))
            annotations = []
            for name, mask in wanted:
                instance = mask_instance(mask, config)
                if instance.dropped:
                    dropped.append({**where, "category": name, "reason": instance.dropped.split(" (")[0],
                                    "detail": instance.dropped})
                    continue
                if instance.rle_for_holes:
                    rle_holes.append({**where, "category": name})
                if instance.filled_hole_px:
                    filled_holes.append({**where, "category": name, "px": instance.filled_hole_px})
                score = predicted if name != ROBOT_CATEGORY else None
                annotations.append(annotation_entry(instance, next_annotation, image_id[key], category_id[name],
                                                    score=score))
                next_annotation += 1
            if not annotations:
                not_exported.append({**where, "reason": "no instance kept",
                                     "detail": "; ".join(d["detail"] for d in dropped if d["sweep"] == entry.name
                                                         and d["id"] == frame_id)})
                continue
            target = folder / "images" / entry.name / f"{frame_id}.png"
            _place_image(rgb_path, target, config.images)
            written.add(target)
            images, anns = documents["val" if key in val else "train"]
            images.append({"id": image_id[key], "file_name": target.relative_to(folder).as_posix(),
                           "width": int(labels.shape[1]), "height": int(labels.shape[0]),
                           "sweep": entry.name, "frame_id": frame_id})
            anns.extend(annotations)
            sweep_report[entry.name]["images"] += 1
            sweep_report[entry.name]["annotations"] += len(annotations)
    _remove_stale_images(folder / "images", written)

    if config.split_by == "sweep" and config.val_fraction > 0 and len({k[0] for k in keys}) < 2:
        notes.append("split by sweep with fewer than two sweeps: everything is in train.json")
    source = {"labels": "collect's labels", "pass1": "collect's first-pass labels (pass1/)",
              "gt": "the sweeps' ground truth (gt/)"}[config.source]
    paths = {}
    for split, (images, anns) in documents.items():
        paths[split] = folder / f"{split}.json"
        write_json_atomic(paths[split], coco_document(images, anns, categories,
                                                      f"rslos3d COCO export ({split}) of {source}"))
    dropped_counts = Counter(d["reason"] for d in dropped)
    skipped_counts = Counter(d["reason"] for d in not_exported)
    for entry in exported:
        sweep_report[entry.name]["split"] = sorted({"val" if (entry.name, f) in val else "train"
                                                    for f in entry.frame_ids})
    report = {
        "format": EXPORT_FORMAT, "source": config.source, "config": asdict(config),
        "categories": categories,
        "files": {"train": "train.json", "val": "val.json", "images": "images/"},
        "counts": {"train_images": len(documents["train"][0]), "val_images": len(documents["val"][0]),
                   "annotations": next_annotation - 1, "rle_for_holes": len(rle_holes),
                   "holes_filled": len(filled_holes), "holes_filled_px": sum(d["px"] for d in filled_holes),
                   "dropped": dict(dropped_counts), "not_exported": dict(skipped_counts)},
        "sweeps": sweep_report, "dropped": dropped, "not_exported": not_exported, "rle_for_holes": rle_holes,
        "holes_filled": filled_holes,
        "notes": notes,
    }
    export_json = folder / "export.json"
    write_json_atomic(export_json, report)
    return CocoSummary(folder, paths["train"], paths["val"], export_json, len(documents["train"][0]),
                       len(documents["val"][0]), next_annotation - 1, tuple(c["name"] for c in categories),
                       len(rle_holes), MappingProxyType(dict(dropped_counts)), MappingProxyType(dict(skipped_counts)))


def gt_coco(out: str | Path, sweeps: Sequence[Sweep | str | Path] | None = None,
            config: CocoConfig = CocoConfig()) -> CocoSummary:
    """``export_coco`` from the sweeps' ``gt/`` (label 2; 255 ignored) into ``out/coco_gt``: same frames, ids and
    split."""
    return export_coco(out, replace(config, source="gt"), sweeps)


def sweep_entries(out: Path, given: dict[str, Sweep], notes: list[str]) -> list[SweepEntry]:
    """The sweeps to consider, from report.json and ``given``, each with its folder or the problem finding it."""
    report_path = out / REPORT_FILE
    report = None
    if report_path.exists() or not given:
        try:
            report = read_report(report_path)
        except InputError as error:
            if not given:
                raise
            notes.append(f"report.json not used: {error}")
    if report is None and not notes:
        notes.append("no report.json: frames of the given sweeps are exported where label files exist")
    entries: dict[str, SweepEntry] = {}
    for name, item in (report.sweeps if report is not None else {}).items():
        entry = SweepEntry(name, item.kind, item.object, item.root)
        entry.outcomes = {o.id: o for o in item.outcomes}
        if name in given:
            entry.sweep = given[name]
        elif isinstance(entry.root, str):
            try:
                entry.sweep = read_sweep(entry.root)
            except InputError as error:
                moved = not (Path(entry.root) / "sweep.json").exists()
                entry.problem = (f"sweep folder missing: {entry.root} (moved? pass --sweeps)" if moved
                                 else f"sweep folder unreadable: {error}")
        else:
            entry.problem = "sweep folder unknown: report.json names no 'root' (an older collect); pass --sweeps"
        entries[name] = entry
    for name, sweep in given.items():
        if name not in entries:
            entries[name] = SweepEntry(name, sweep.kind, sweep.object, str(sweep.root), sweep)
            if report is not None:
                notes.append(f"sweep {name} is not in report.json: its frames are exported where label files exist")
    for entry in entries.values():
        if entry.sweep is not None:
            if entry.kind is not None and entry.sweep.kind != entry.kind:
                entry.problem = (f"sweep folder {entry.sweep.root} is a '{entry.sweep.kind}' sweep, report.json "
                                 f"says '{entry.kind}'")
            entry.kind, entry.object, entry.root = entry.sweep.kind, entry.sweep.object, str(entry.sweep.root)
            entry.frame_ids = [f.id for f in entry.sweep.frames]
        else:
            entry.frame_ids = list(entry.outcomes)
    return [entries[name] for name in sorted(entries)]


def _frame_labels(out: Path, entry: SweepEntry, frame_id: str,
                  config: CocoConfig) -> tuple[np.ndarray | None, str | None, str | None]:
    """The frame's (H, W) uint8 labels (collect's or gt), or (None, reason, detail)."""
    if entry.problem:
        return None, entry.problem.split(":")[0], entry.problem
    sweep = entry.sweep
    if config.source == "gt":
        path = sweep.gt_path(frame_id)
        if not path.exists():
            return None, "missing gt file", str(path)
    else:
        outcome = entry.outcomes.get(frame_id)
        if outcome is not None and outcome.status == "skipped":
            return None, "skipped by collect", str(outcome.reason)
        path = out / config.source / entry.name / f"{frame_id}.png"
        if not path.exists():
            detail = "collect labelled it" if outcome is not None else "no outcome in report.json"
            return None, "missing label file", f"{path} ({detail})"
    try:
        labels = read_label(path)
    except InputError as error:
        return None, "unreadable label", str(error)
    if (labels.shape[1], labels.shape[0]) != sweep.camera.size:
        return None, "wrong-size label", (f"{path}: {labels.shape[1]}x{labels.shape[0]}, the sweep's camera is "
                                          f"{sweep.camera.width}x{sweep.camera.height}")
    return labels, None, None


def _predicted_iou(entry: SweepEntry, frame_id: str, config: CocoConfig) -> float | None:
    """The frame's predicted object IoU from report.json (collect's labels only), None where there is none."""
    if config.source != "labels":
        return None
    outcome = entry.outcomes.get(frame_id)
    return None if outcome is None else outcome.predicted_iou


def _check_rgb(path: Path | None, shape: tuple[int, int]) -> tuple[str | None, str | None]:
    """(None, None) when the RGB frame reads and has the label's size, else (reason, detail)."""
    try:
        rgb = read_rgb(path)
    except InputError as error:
        return ("missing rgb image" if not path.exists() else "unreadable rgb image"), str(error)
    if rgb.shape[:2] != shape:
        return "wrong-size rgb image", f"{path}: {rgb.shape[1]}x{rgb.shape[0]}, the label is {shape[1]}x{shape[0]}"
    return None, None


def _place_image(source: Path, target: Path, mode: str) -> None:
    """Copies ``source`` to ``target`` (skipped when an identical copy is there) or links it, relatively, atomically."""
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = target.with_name(f".{target.name}.tmp")
    if mode == "link":
        relative = os.path.relpath(source.resolve(), target.parent.resolve())
        if target.is_symlink() and os.readlink(target) == relative:
            return
        temporary.unlink(missing_ok=True)
        os.symlink(relative, temporary)
    else:
        if target.is_file() and not target.is_symlink():
            a, b = source.stat(), target.stat()
            if a.st_size == b.st_size and a.st_mtime_ns == b.st_mtime_ns:
                return
        shutil.copyfile(source, temporary)  # the usual mode of a new file, and the source's time (the skip above)
        stat = source.stat()
        os.utime(temporary, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    os.replace(temporary, target)


def _remove_stale_images(folder: Path, keep: set[Path]) -> None:
    """Removes images an earlier export left under ``folder`` that this one does not name, and empty folders."""
    if not folder.is_dir():
        return
    for path in sorted(folder.rglob("*.png")) + sorted(folder.rglob(".*.png.tmp")):  # (.tmp: a killed export's)
        if path not in keep and (path.is_file() or path.is_symlink()):
            path.unlink()
    for path in sorted((p for p in folder.rglob("*") if p.is_dir()), reverse=True):
        if not any(path.iterdir()):
            path.rmdir()
