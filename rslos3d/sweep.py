"""``Sweep`` and ``FrameRecord``: the ``rslos3d.sweep/1`` folder and dataset layout, read lazily.

A sweep's metadata (frame ids, stamps, joint readings) is read once; images are read per frame
on demand, so a 10,000-frame sweep never sits in memory. Depth is converted from raw units to
metres exactly once, in ``Sweep.load_depth_m``.
"""

from __future__ import annotations

import builtins
import json
import math
import os
import re
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from .camera import Camera, camera_from_dict, read_camera
from .errors import InputError
from .geometry import depth_to_meters
from .imageio import read_depth_raw, read_json, read_label, read_rgb, write_json_atomic

SWEEP_FORMAT = "rslos3d.sweep/1"
SWEEP_KINDS = ("arm", "object", "background")
#: Frame ids become file names: letters, digits, '_', '-', '.' (no path separators); matched whole (``fullmatch``).
FRAME_ID_PATTERN = re.compile(r"[A-Za-z0-9_.-]+")
#: Longest frame id: ``<id>.png`` must fit the 255-byte file name limit of common file systems.
MAX_FRAME_ID_LENGTH = 255 - len(".png")
#: Order of a frame's keys in a written sweep.json: these (when present) first, then the rest of its extra
#: fields in their order. ``stamp_ns`` (a bag import's exact header stamp, an extra field) sits next to ``stamp_s``.
FRAME_KEY_ORDER = ("id", "stamp_s", "stamp_ns", "joints")


@dataclass(frozen=True)
class RobotRef:
    """The robot a sweep was recorded with: its URDF file and the link that holds objects."""

    urdf: Path
    gripper_link: str


@dataclass(frozen=True)
class FrameRecord:
    """One frame's metadata. ``joints`` maps URDF joint names to radians / metres (read-only)."""

    id: str
    stamp_s: float
    joints: Mapping[str, float]
    extra: Mapping[str, object] = field(default_factory=lambda: MappingProxyType({}))


@dataclass(frozen=True, eq=False)
class FrameData:
    """One frame's images, loaded.

    Attributes:
        record: the frame's metadata.
        rgb: (H, W, 3) uint8 RGB.
        depth_m: (H, W) float32 z-depth in metres, registered to ``rgb``; NaN = no reading.
        gt: (H, W) uint8 ground-truth labels (0 bg, 1 robot, 2 object, 255 ignore) or None.
    """

    record: FrameRecord
    rgb: np.ndarray
    depth_m: np.ndarray
    gt: np.ndarray | None


@dataclass(frozen=True, eq=False)
class Sweep:
    """A sweep folder: the robot turning its wrist through many poses, seen by one camera.

    Attributes:
        root: the sweep folder (holds sweep.json, rgb/, depth/, optional gt/).
        kind: 'arm', 'object' or 'background'.
        object: the held object's name for 'object' sweeps, else None.
        robot: URDF path (absolute) and gripper link.
        camera: the camera, with its mount.
        frames: frame metadata in file order.
        camera_ref: the camera path as sweep.json wrote it, or None when it was inline.
        extra: sweep.json fields this version does not interpret, kept for round trips.
    """

    root: Path
    kind: str
    object: str | None
    robot: RobotRef
    camera: Camera
    frames: tuple[FrameRecord, ...]
    camera_ref: str | None = None
    # builtins.object: in this class body a bare `object` is the field above, not the type
    extra: Mapping[str, builtins.object] = field(default_factory=lambda: MappingProxyType({}))

    @property
    def name(self) -> str:
        return self.root.name

    @property
    def json_path(self) -> Path:
        return self.root / "sweep.json"

    def rgb_path(self, frame_id: str) -> Path:
        return self.root / "rgb" / f"{frame_id}.png"

    def depth_path(self, frame_id: str) -> Path:
        return self.root / "depth" / f"{frame_id}.png"

    def gt_path(self, frame_id: str) -> Path:
        return self.root / "gt" / f"{frame_id}.png"

    def load_rgb(self, frame: FrameRecord) -> np.ndarray:
        """(H, W, 3) uint8 RGB of ``frame``; checked against the camera's size."""
        rgb = read_rgb(self.rgb_path(frame.id))
        self._check_size(rgb, self.rgb_path(frame.id))
        return rgb

    def load_depth_m(self, frame: FrameRecord) -> np.ndarray:
        """(H, W) float32 depth of ``frame`` in metres, NaN where the sensor gave no reading."""
        raw = read_depth_raw(self.depth_path(frame.id))
        self._check_size(raw, self.depth_path(frame.id))
        return depth_to_meters(raw, self.camera.depth_unit_m)

    def load_gt(self, frame: FrameRecord) -> np.ndarray | None:
        """(H, W) uint8 ground truth of ``frame``, or None when the sweep has none for it."""
        path = self.gt_path(frame.id)
        try:
            if not path.exists():
                return None
        except OSError:  # a path too long for the system: read_label names it
            pass
        gt = read_label(path)
        self._check_size(gt, path)
        return gt

    def load(self, frame: FrameRecord) -> FrameData:
        """Reads all images of ``frame``."""
        return FrameData(frame, self.load_rgb(frame), self.load_depth_m(frame), self.load_gt(frame))

    def iter_frames(self) -> Iterator[FrameData]:
        """Yields each frame's images in order, one at a time."""
        for frame in self.frames:
            yield self.load(frame)

    def _check_size(self, image: np.ndarray, path: Path) -> None:
        height, width = image.shape[:2]
        if (width, height) != self.camera.size:
            source = self.camera.source or f"{self.json_path} (inline camera)"
            raise InputError(
                path, None, f"{self.camera.width}x{self.camera.height} pixels as {source} says", f"{width}x{height}"
            )


def read_sweep(folder: str | Path) -> Sweep:
    """Reads ``folder/sweep.json`` (``rslos3d.sweep/1``) and its camera; images stay on disk."""
    root = Path(folder).resolve()
    path = root / "sweep.json"
    data = read_json(path)
    if not isinstance(data, dict):
        raise InputError(path, None, "a JSON object", type(data).__name__)
    if data.get("format") != SWEEP_FORMAT:
        raise InputError(path, "format", f"'{SWEEP_FORMAT}'", data.get("format"))
    kind = data.get("kind")
    if kind not in SWEEP_KINDS:
        raise InputError(path, "kind", f"one of {SWEEP_KINDS}", kind)
    obj = data.get("object")
    if kind == "object" and (not isinstance(obj, str) or not obj):
        raise InputError(path, "object", "the held object's name for an 'object' sweep", obj)
    if obj is not None and not isinstance(obj, str):
        raise InputError(path, "object", "a string or null", obj)

    robot = data.get("robot")
    if not isinstance(robot, dict) or not isinstance(robot.get("urdf"), str) or not isinstance(
        robot.get("gripper_link"), str
    ):
        raise InputError(path, "robot", "an object with strings 'urdf' and 'gripper_link'", robot)
    robot_ref = RobotRef(_resolve(root, robot["urdf"], path, "robot.urdf"), robot["gripper_link"])
    if _is_dir(robot_ref.urdf):
        raise InputError(path, "robot.urdf", "the path of a URDF file (relative to sweep.json)",
                         f"{robot['urdf']!r}, a folder")

    camera_field = data.get("camera")
    if isinstance(camera_field, str):
        camera_path = _resolve(root, camera_field, path, "camera")
        if not _is_file(camera_path):  # named here: the camera file's own errors would not say who points to it
            raise InputError(path, "camera", "the path of an existing camera file (relative to sweep.json)",
                             f"{camera_field!r} ({camera_path}: no such file)")
        camera = read_camera(camera_path)
        camera_ref = camera_field
    elif isinstance(camera_field, dict):
        camera = camera_from_dict(camera_field, f"{path} (field 'camera')")
        camera_ref = None
    else:
        raise InputError(path, "camera", "a camera file path or an inline camera object", camera_field)

    frames_field = data.get("frames")
    if not isinstance(frames_field, list):
        raise InputError(path, "frames", "a list of frame objects", type(frames_field).__name__)
    frames = tuple(_frame_record(item, path, i) for i, item in enumerate(frames_field))
    seen: dict[str, int] = {}
    for i, frame in enumerate(frames):
        if frame.id in seen:
            raise InputError(path, f"frames[{i}].id", "ids unique within the sweep",
                             f"{frame.id!r} again (first at frames[{seen[frame.id]}])")
        seen[frame.id] = i

    known = {"format", "kind", "object", "robot", "camera", "frames"}
    extra = MappingProxyType({k: v for k, v in data.items() if k not in known})
    return Sweep(root, kind, obj, robot_ref, camera, frames, camera_ref, extra)


def _frame_record(item: object, path: Path, index: int) -> FrameRecord:
    where = f"frames[{index}]"
    if not isinstance(item, dict):
        raise InputError(path, where, "a frame object", item)
    frame_id = item.get("id")
    if not isinstance(frame_id, str) or not FRAME_ID_PATTERN.fullmatch(frame_id):
        raise InputError(path, f"{where}.id", "a string of letters, digits, '_', '-', '.'", frame_id)
    if len(frame_id) > MAX_FRAME_ID_LENGTH:
        raise InputError(path, f"{where}.id", f"at most {MAX_FRAME_ID_LENGTH} characters (it names files)",
                         f"{len(frame_id)} characters")
    stamp = _float(item.get("stamp_s", 0.0), path, f"{where}.stamp_s", "a number of seconds")
    joints = item.get("joints", {})
    if not isinstance(joints, dict):
        raise InputError(path, f"{where}.joints", "an object mapping joint names to numbers", joints)
    # NaN / Infinity are accepted here (Python's JSON reads them); a frame with one is skipped later with a reason.
    values = {name: _float(value, path, f"{where}.joints.{name}", "a number (radians or metres)")
              for name, value in joints.items()}
    extra = {k: v for k, v in item.items() if k not in ("id", "stamp_s", "joints")}
    return FrameRecord(frame_id, stamp, MappingProxyType(values), MappingProxyType(extra))


def _float(value: object, path: Path, field_name: str, expected: str) -> float:
    """``value`` as a float; a bool, a non-number or an integer beyond float range is an ``InputError``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(path, field_name, expected, _json_spelling(value))
    try:
        return float(value)
    except OverflowError:  # JSON integers are unbounded: 1 followed by 400 zeros parses, but is no float
        raise InputError(path, field_name, f"{expected} within float range (|x| < 1.8e308)",
                         f"an integer of {len(str(abs(value)))} digits") from None


def _is_file(path: Path) -> bool:
    try:  # pathlib lets some errors through (a name too long): such a path names no file
        return path.is_file()
    except OSError:
        return False


def _is_dir(path: Path) -> bool:
    try:
        return path.is_dir()
    except OSError:
        return False


def _json_spelling(value: object) -> str:
    """``value`` as the file spells it (``null``, ``"1.2"``, ``true``): a string and a number look different."""
    try:
        return json.dumps(value, ensure_ascii=False)
    except (TypeError, ValueError):
        return repr(value)


def _resolve(root: Path, reference: str, path: Path, field_name: str) -> Path:
    """``reference`` (relative to ``root`` unless absolute) as an absolute path; a malformed one is an
    ``InputError``."""
    if not reference or "\x00" in reference:
        raise InputError(path, field_name, "a non-empty file path without NUL characters", reference)
    try:
        return (root / reference).resolve() if not os.path.isabs(reference) else Path(reference)
    except (OSError, ValueError, RuntimeError) as error:  # a name too long, a symlink loop
        raise InputError(path, field_name, "a file path the system can resolve", f"{reference!r}: {error}") from None


def sweep_to_dict(sweep: Sweep) -> dict:
    """The ``rslos3d.sweep/1`` JSON object of ``sweep``; paths are written relative to its folder."""
    camera: object
    if sweep.camera_ref is not None:
        camera = sweep.camera_ref
    else:
        camera = sweep.camera.to_dict()
    frames = []
    for frame in sweep.frames:
        entry = {"id": frame.id, "stamp_s": frame.stamp_s, "joints": dict(frame.joints)}
        entry.update(frame.extra)
        ordered = {key: entry[key] for key in FRAME_KEY_ORDER if key in entry}
        ordered.update((key, value) for key, value in entry.items() if key not in ordered)
        frames.append(ordered)
    data: dict[str, object] = {
        "format": SWEEP_FORMAT,
        "kind": sweep.kind,
        "object": sweep.object,
        "robot": {"urdf": _relative(sweep.robot.urdf, sweep.root), "gripper_link": sweep.robot.gripper_link},
        "camera": camera,
        "frames": frames,
    }
    data.update(sweep.extra)
    return data


def write_sweep_json(sweep: Sweep) -> None:
    """Writes ``sweep.root/sweep.json`` atomically (images are written separately)."""
    write_json_atomic(sweep.json_path, sweep_to_dict(sweep))


def _relative(target: Path, root: Path) -> str:
    return os.path.relpath(Path(target).resolve(), Path(root).resolve())


@dataclass(frozen=True, eq=False)
class Dataset:
    """A dataset folder: ``calib/``, ``robots/`` and ``sweeps/<name>/``; sweeps sorted by name."""

    root: Path
    sweeps: tuple[Sweep, ...]

    def by_kind(self, kind: str) -> tuple[Sweep, ...]:
        return tuple(s for s in self.sweeps if s.kind == kind)


def read_dataset(folder: str | Path) -> Dataset:
    """Reads every ``sweeps/*/sweep.json`` of a dataset folder."""
    root = Path(folder).resolve()
    sweeps_dir = root / "sweeps"
    if not sweeps_dir.is_dir():
        raise InputError(root, None, "a dataset folder with a 'sweeps/' subfolder", "no sweeps/ folder")
    sweep_dirs = sorted(p for p in sweeps_dir.iterdir() if (p / "sweep.json").is_file())
    if not sweep_dirs:
        raise InputError(sweeps_dir, None, "at least one <sweep>/sweep.json", "none")
    return Dataset(root, tuple(read_sweep(p) for p in sweep_dirs))


def find_sweeps(paths: Iterable[str | Path]) -> tuple[Sweep, ...]:
    """Sweeps named by ``paths``: each a dataset folder (all its sweeps) or a sweep folder."""
    sweeps: list[Sweep] = []
    for path in map(Path, paths):
        if (path / "sweep.json").is_file():
            sweeps.append(read_sweep(path))
        elif (path / "sweeps").is_dir():
            sweeps.extend(read_dataset(path).sweeps)
        else:
            raise InputError(path, None, "a sweep folder (with sweep.json) or a dataset folder (with sweeps/)",
                             "neither")
    return tuple(sweeps)


def sweeps_by_name(sweeps: Iterable[Sweep | str | Path] | None) -> dict[str, Sweep]:
    """Sweep name -> sweep of ``sweeps``: Sweep objects as they are, sweep and dataset folders found by
    ``find_sweeps``; {} for None (an exporter's ``--sweeps``, which locates sweeps report.json names no folder for)."""
    sweeps = list(sweeps or ())
    paths = [s for s in sweeps if not isinstance(s, Sweep)]
    found = [s for s in sweeps if isinstance(s, Sweep)] + list(find_sweeps(paths) if paths else ())
    return {sweep.name: sweep for sweep in found}


def finite_joints(frame: FrameRecord) -> bool:
    """True when every joint reading of ``frame`` is a finite number."""
    return all(math.isfinite(v) for v in frame.joints.values())
