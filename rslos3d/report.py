"""``OUT/report.json``, collect's record of every frame: typed, written by one writer, read by one validating reader.

``collect`` builds a ``CollectReport`` and writes it with ``write_report``; the COCO export, the
viewer and ``evaluate`` read it back with ``read_report``, which checks the format and the parts
they rely on (sweeps, their folders, each frame's outcome) and raises ``InputError`` naming the
field otherwise. The per-stage sections (``srn``, ``metrics``, ``clouds``, ``coco``, ``pass2``,
``model_check``, ``calibration``, ``time_offset``) are the JSON objects of the modules that make
them (their formats are documented there) and are carried as they are.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from types import MappingProxyType

from .errors import InputError
from .imageio import read_json, write_json_atomic

REPORT_FORMAT = "rslos3d.report/1"
#: Reports of this family are read (a later minor version adds fields, never removes them).
REPORT_FORMAT_PREFIX = "rslos3d.report/"
REPORT_FILE = "report.json"
VIEW_PAGE = "view.html"
"""The 3D view page collect writes beside the report (report.md links it)."""
FRAME_STATUSES = ("labelled", "skipped")


@dataclass(frozen=True)
class FrameOutcome:
    """What happened to one frame: ``status`` 'labelled' or 'skipped' (then ``reason`` says why)."""

    sweep: str
    id: str
    status: str
    reason: str | None = None
    seeded_links: tuple[str, ...] = ()
    foreground_px: int = 0
    object_px: int = 0
    timings_ms: dict[str, float] = field(default_factory=dict)
    pass1: dict | None = None
    """Where pass 2 relabelled the frame: pass 1's ``status``, ``reason`` and ``object_px``."""
    pass2: dict | None = None
    """Pass 2's figures: ``depth_agreement`` (share of the visible model's pixels whose reading lies on it),
    ``pass1_iou`` (object IoU with pass 1), ``amodal_px``, ``unexplained_px`` (foreground neither model explains)."""
    model: dict | None = None
    """Where the robot's meshes checked the frame: ``ModelResiduals`` (silhouette IoU, median depth residual, m)."""
    predicted_iou: float | None = None
    """The object IoU predicted without gt (``quality``; object sweeps), 0 for a skipped frame."""
    predicted_iou_interval: tuple[float, float] | None = None
    """[low, high] around ``predicted_iou`` at the quality model's stated coverage."""

    @classmethod
    def from_dict(cls, data: object, source: str | Path | None = None, where: str = "outcome") -> FrameOutcome:
        """The outcome of a ``report.json`` / journal line; ``InputError`` naming ``where`` when it is not one."""
        if not isinstance(data, dict):
            raise InputError(source, where, "an object with 'sweep', 'id' and 'status'", type(data).__name__)
        for key in ("sweep", "id"):
            if not isinstance(data.get(key), str):
                raise InputError(source, f"{where}.{key}", "a string", data.get(key))
        if data.get("status") not in FRAME_STATUSES:
            raise InputError(source, f"{where}.status", " or ".join(FRAME_STATUSES), data.get("status"))
        known = {f.name for f in fields(cls)}
        values = {k: v for k, v in data.items() if k in known}
        values["seeded_links"] = tuple(values.get("seeded_links") or ())
        values["timings_ms"] = dict(values.get("timings_ms") or {})
        interval = values.get("predicted_iou_interval")
        values["predicted_iou_interval"] = tuple(interval) if isinstance(interval, list) and len(interval) == 2 \
            else None
        return cls(**values)


@dataclass(frozen=True)
class SrnRecord:
    """How the object sweeps' SRN came about: trained by this run (or an earlier one it resumed), or given.

    ``val_iou`` is the best validation IoU (against collect's arm labels) at ``epoch``; a given checkpoint has its
    ``kind``; a trained one its ``epochs_run``, ``minutes`` (NaN when an earlier run trained it and left no resume
    state), frames and per-epoch ``history``.
    """

    checkpoint: str
    given: bool
    val_iou: float
    epoch: int
    kind: str | None = None
    epochs_run: int | None = None
    minutes: float | None = None
    stopped_early: bool = False
    train_frames: int | None = None
    val_frames: int | None = None
    history: tuple[dict, ...] = ()

    def to_dict(self) -> dict:
        head = {"checkpoint": self.checkpoint, "given": self.given, "val_iou": self.val_iou, "epoch": self.epoch}
        if self.given:
            return {**head, "kind": self.kind}
        return {**head, "epochs_run": self.epochs_run, "minutes": self.minutes, "stopped_early": self.stopped_early,
                "train_frames": self.train_frames, "val_frames": self.val_frames, "history": list(self.history)}

    @classmethod
    def from_dict(cls, data: object, source: str | Path | None = None) -> SrnRecord:
        if not isinstance(data, dict) or not isinstance(data.get("checkpoint"), str):
            raise InputError(source, "srn", "an object with the SRN's 'checkpoint', 'given', 'val_iou', 'epoch'",
                             data if not isinstance(data, dict) else sorted(data))
        known = {f.name for f in fields(cls)}
        values = {k: v for k, v in data.items() if k in known}
        values["history"] = tuple(values.get("history") or ())
        return cls(**values)


def count_status(outcomes: Iterable[FrameOutcome], status: str) -> int:
    """How many of ``outcomes`` have ``status`` (one of ``FRAME_STATUSES``)."""
    return sum(o.status == status for o in outcomes)


@dataclass(frozen=True)
class SweepReport:
    """One sweep of the report: its folder (``root``; None in an older collect's report), kind and frame outcomes."""

    name: str
    root: str | None
    kind: str | None
    object: str | None
    frames: int
    outcomes: tuple[FrameOutcome, ...]
    quality: dict | None = None
    """An object sweep's predicted IoU (``quality.SweepQuality.to_dict``: ``predicted_iou``,
    ``predicted_iou_interval``, ``re_record``), None where none was predicted."""

    @property
    def labelled(self) -> int:
        return count_status(self.outcomes, "labelled")

    @property
    def skipped(self) -> int:
        return count_status(self.outcomes, "skipped")

    def outcome(self, frame_id: str) -> FrameOutcome | None:
        """The outcome of frame ``frame_id``, or None where the report has none."""
        return next((o for o in self.outcomes if o.id == frame_id), None)

    def to_dict(self) -> dict:
        return {"root": self.root, "kind": self.kind, "object": self.object, "frames": self.frames,
                "labelled": self.labelled, "skipped": self.skipped, **(self.quality or {}),
                "outcomes": [asdict(o) for o in self.outcomes]}


@dataclass(frozen=True)
class CollectReport:
    """The whole of ``report.json``."""

    sweeps: Mapping[str, SweepReport]
    stage_ms_per_frame: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    resumed_frames: int = 0
    srn: SrnRecord | None = None
    metrics: dict | None = None
    """``evaluation``'s overall figures, where the sweeps have ground truth, or ``{"error": why not}``."""
    clouds: dict | None = None
    """``clouds/fusion.json``: per object the views fused or why there is no cloud."""
    coco: dict | None = None
    """``coco/export.json``'s counts, or ``{"error": why not}``."""
    view_page: str | None = None
    cloud_scores: dict | None = None
    pass2: dict | None = None
    model_check: dict | None = None
    calibration: dict | None = None
    time_offset: dict | None = None
    notes: tuple[str, ...] = ()
    config: dict = field(default_factory=dict)
    """The collect configuration, as JSON."""
    hand: dict | None = None
    """Per robot, the unmodelled hand learned from the arm sweeps (``hand_model``) or why there is none."""
    cameras: dict | None = None
    """Per camera file of the object sweeps: what its arm sweeps measured (halo px, occluder margin m, whether depth
    overrules the SRN, the fixed camera's static scene image or null)."""
    wall_s: dict | None = None
    """Where the run's wall time went, s: ``start_up`` (from the package's import to the first frame's work),
    ``labelling`` (to the last final label), ``outputs`` (fusion, scores, COCO, view page, reports) and ``total``."""
    engine: dict | None = None
    """Where the frames ran and what befell the workers (``engines.EngineEvents``): the engine, workers lost and
    started again, frames run again or given up, Ray's nodes used or left out (and why)."""

    def labelled_frames(self) -> list[tuple[str, str]]:
        """(sweep, id) of every labelled frame in report order, object sweeps first."""
        ordered = sorted(self.sweeps.values(), key=lambda s: s.kind != "object")  # stable: report order kept
        return [(s.name, o.id) for s in ordered for o in s.outcomes if o.status == "labelled"]

    def to_dict(self) -> dict:
        return {
            "format": REPORT_FORMAT,
            "sweeps": {name: s.to_dict() for name, s in self.sweeps.items()},
            "stage_ms_per_frame": dict(self.stage_ms_per_frame),
            "resumed_frames": self.resumed_frames,
            "srn": None if self.srn is None else self.srn.to_dict(),
            "metrics": self.metrics,
            "clouds": self.clouds,
            "coco": self.coco,
            "view_page": self.view_page,
            "cloud_scores": self.cloud_scores,
            "pass2": self.pass2,
            "model_check": self.model_check,
            "calibration": self.calibration,
            "time_offset": self.time_offset,
            "hand": self.hand,
            "cameras": self.cameras,
            "wall_s": self.wall_s,
            "engine": self.engine,
            "notes": list(self.notes),
            "config": self.config,
        }


def write_report(out: str | Path, report: CollectReport) -> Path:
    """Writes ``out/report.json`` atomically; returns its path."""
    path = Path(out) / REPORT_FILE
    write_json_atomic(path, report.to_dict())
    return path


def read_report(path: str | Path) -> CollectReport:
    """Reads and checks a ``report.json`` (a file, or the collect output folder holding it).

    Raises ``InputError`` naming the file and field when it is missing, not JSON, of another format,
    or its ``sweeps`` / outcomes are not what collect writes. A sweep without ``root`` (a report of an
    older collect) reads with ``root=None``; fields unknown to this version are ignored.
    """
    path = Path(path)
    if path.is_dir():
        path = path / REPORT_FILE
    if not path.exists():
        raise InputError(path, None, "a collect report (python -m rslos3d.collect --out OUT)", "no such file")
    data = read_json(path)
    if not isinstance(data, dict):
        raise InputError(path, None, "a JSON object (collect's report)", type(data).__name__)
    fmt = data.get("format")
    if not (isinstance(fmt, str) and fmt.startswith(REPORT_FORMAT_PREFIX)):
        raise InputError(path, "format", f"'{REPORT_FORMAT}' (a collect report)", fmt)
    raw_sweeps = data.get("sweeps")
    if not isinstance(raw_sweeps, dict):
        raise InputError(path, "sweeps", "an object of sweeps by name", type(raw_sweeps).__name__)
    sweeps = {name: _read_sweep_entry(path, name, entry) for name, entry in raw_sweeps.items()}
    sections = {}
    for key in ("metrics", "clouds", "coco", "cloud_scores", "pass2", "model_check", "calibration", "time_offset",
                "hand", "cameras", "wall_s", "engine"):
        value = data.get(key)
        if value is not None and not isinstance(value, dict):
            raise InputError(path, key, "an object or null", type(value).__name__)
        sections[key] = value
    stage_ms = data.get("stage_ms_per_frame") or {}
    if not isinstance(stage_ms, dict):
        raise InputError(path, "stage_ms_per_frame", "an object of milliseconds by stage", type(stage_ms).__name__)
    view_page = data.get("view_page")
    srn = None if data.get("srn") is None else SrnRecord.from_dict(data["srn"], path)
    config = data.get("config")
    return CollectReport(MappingProxyType(sweeps), MappingProxyType(dict(stage_ms)),
                         int(data.get("resumed_frames") or 0), srn=srn,
                         view_page=view_page if isinstance(view_page, str) else None,
                         notes=tuple(str(n) for n in data.get("notes") or ()),
                         config=config if isinstance(config, dict) else {}, **sections)


def _read_sweep_entry(path: Path, name: str, entry: object) -> SweepReport:
    where = f"sweeps.{name}"
    if not isinstance(entry, dict):
        raise InputError(path, where, "an object with 'root' (the sweep folder), 'kind' and 'outcomes'",
                         type(entry).__name__)
    root = entry.get("root")
    if root is not None and not isinstance(root, str):
        raise InputError(path, f"{where}.root", "the sweep folder (a string)", root)
    outcomes = entry.get("outcomes")
    if not isinstance(outcomes, list):
        raise InputError(path, f"{where}.outcomes", "a list of frame outcomes", type(outcomes).__name__)
    read = tuple(FrameOutcome.from_dict({"sweep": name, **o} if isinstance(o, dict) else o, path,
                                        f"{where}.outcomes[{i}]") for i, o in enumerate(outcomes))
    kind, object_name = entry.get("kind"), entry.get("object")
    for key, value in (("kind", kind), ("object", object_name)):
        if value is not None and not isinstance(value, str):
            raise InputError(path, f"{where}.{key}", "a string or null", value)
    frames = entry.get("frames")
    quality = {key: entry[key] for key in ("predicted_iou", "predicted_iou_interval", "re_record") if key in entry}
    return SweepReport(name, root, kind, object_name, frames if isinstance(frames, int) else len(read), read,
                       quality or None)
