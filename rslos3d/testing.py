"""Helpers for the tests and the benchmarks (not a product feature): comparable outputs, the real Med7 frames as a
sweep.

``comparable_outputs``: a collect output folder's files by path, without what differs between equal
runs, for "identical outputs" checks. ``write_med7_sweep``: the real LBR Med7 / ZED 2i frames of
``../shared/assets`` written as a sweep folder. Conventions from ../shared/assets/README.md:
``HT_left_dr.npy`` is the pose, in the robot base frame ``lbr_link_0``, of a camera body frame
(x forward, y left, z up); the optical frame is ``R_opt @ body`` with ``R_opt = [[0,-1,0],[0,0,-1],[1,0,0]]``.
Depth is float metres (0 = none), written here as 16-bit millimetres. SAM2 masks (255 = robot)
become ``gt/`` labels (1 = robot).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np

from .camera import read_ros_camera_info, write_camera
from .contract import LABEL_BACKGROUND, LABEL_ROBOT
from .geometry import meters_to_depth_raw
from .imageio import write_png

NOT_COMPARED = {"journal", "report.json", "report.md", "view.html"}
"""Top-level entries that differ between equal runs: timings (journal, reports) and the viewer page's random ids."""


SRN_RESUME = "srn/srn.pt.resume"
"""The SRN's training state: its weights and history, and the training's wall time (``progress.seconds``)."""


def comparable_outputs(out: Path) -> dict[str, bytes]:
    """Every output file's bytes by path under ``out``, without ``NOT_COMPARED``; fusion.json without its
    per-view milliseconds; the SRN's training state as its contents without the training's wall time."""
    files = {str(p.relative_to(out)): p.read_bytes() for p in sorted(Path(out).rglob("*"))
             if p.is_file() and p.relative_to(out).parts[0] not in NOT_COMPARED}
    if "clouds/fusion.json" in files:
        fusion = json.loads(files["clouds/fusion.json"])
        for entry in fusion["objects"].values():
            entry.pop("stage_ms_per_view", None)
        files["clouds/fusion.json"] = json.dumps(fusion, sort_keys=True).encode()
    if SRN_RESUME in files:
        files[SRN_RESUME] = _checkpoint_contents(Path(out) / SRN_RESUME)
    return files


RUN_DEPENDENT_KEYS = ("timings_ms", "stage_ms_per_frame", "stage_ms_per_view", "resumed_frames", "wall_s", "engine")
"""Report fields that time the run, say how many frames it took over from an earlier one, or what befell its
workers: they differ between runs with the same outputs."""


def without_run_dependent(value: object) -> object:
    """``value`` (a report, parsed) without ``RUN_DEPENDENT_KEYS``, recursively."""
    if isinstance(value, dict):
        return {k: without_run_dependent(v) for k, v in value.items() if k not in RUN_DEPENDENT_KEYS}
    if isinstance(value, list):
        return [without_run_dependent(v) for v in value]
    return value


def cloud_points(path: Path) -> np.ndarray:
    """A PLY's vertices (n, 3), sorted: Open3D's multithreaded voxel hashing orders them differently each run."""
    import trimesh

    vertices = np.asarray(trimesh.load(path, process=False).vertices)
    return vertices[np.lexsort(vertices.T)]


def assert_same_outputs(out: Path, reference: Path, temporaries_allowed: bool = False) -> None:
    """Asserts that collect's output ``out`` holds the files of ``reference`` (an uninterrupted run), byte for byte,
    except what times the run (journal, reports: compared without ``RUN_DEPENDENT_KEYS``) and the clouds, which are
    compared as point sets (Open3D orders their points differently on every run). ``temporaries_allowed``: files of
    ``imageio.TEMP_NAME_PATTERN`` (a killed writer's) may be there besides."""
    from .imageio import TEMP_NAME_PATTERN

    def files(folder: Path) -> dict[str, bytes]:
        return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
                and not (temporaries_allowed and TEMP_NAME_PATTERN.match(p.name))}

    got, expected = files(out), files(reference)
    assert sorted(got) == sorted(expected)
    varying = ("journal/", "report.json", "report.md", "clouds/", "view.html")
    assert {p: b for p, b in got.items() if not p.startswith(varying)} == {
        p: b for p, b in expected.items() if not p.startswith(varying)}
    assert without_run_dependent(json.loads((out / "report.json").read_text())) == without_run_dependent(
        json.loads((reference / "report.json").read_text()))
    if (reference / "clouds" / "fusion.json").exists():
        assert without_run_dependent(json.loads((out / "clouds" / "fusion.json").read_text())) == \
            without_run_dependent(json.loads((reference / "clouds" / "fusion.json").read_text()))
    for ply in sorted(p for p in expected if p.endswith(".ply")):
        np.testing.assert_array_equal(cloud_points(out / ply), cloud_points(reference / ply))


def check_generated_section(page: Path, start: str, end: str, lines: list[str], out_of_date: str) -> None:
    """Asserts that ``page``'s text between the markers ``start`` and ``end`` is ``lines`` (a table a test generates);
    with ``RSLOS3D_WRITE_DOCS=1`` rewrites it instead. ``out_of_date``: the assertion's message."""
    import os

    section = "\n".join([start, *lines, end])
    text = page.read_text()
    assert start in text and end in text, f"{page} has no markers {start!r} ... {end!r}"
    current = text[text.index(start): text.index(end) + len(end)]
    if os.environ.get("RSLOS3D_WRITE_DOCS") == "1":
        page.write_text(text.replace(current, section))
        return
    assert current == section, out_of_date


def lengthen_sweep(sweep: Path, repeats: int) -> None:
    """Repeats the sweep's frames ``repeats`` times under new ids (``<r:02d><id>``), images copied (a longer sweep
    from a short synthetic one, for runs long enough to disturb)."""
    data = json.loads((sweep / "sweep.json").read_text())
    frames = []
    for r in range(repeats):
        for frame in data["frames"]:
            frames.append(dict(frame, id=f"{r:02d}{frame['id']}"))
            for folder in ("rgb", "depth", "gt"):
                shutil.copyfile(sweep / folder / f"{frame['id']}.png", sweep / folder / f"{frames[-1]['id']}.png")
    for frame in data["frames"]:
        for folder in ("rgb", "depth", "gt"):
            (sweep / folder / f"{frame['id']}.png").unlink()
    data["frames"] = frames
    (sweep / "sweep.json").write_text(json.dumps(data))


def _checkpoint_contents(path: Path) -> bytes:
    """A torch checkpoint's entries as bytes (tensors by dtype, shape and data; the rest as JSON), its
    ``progress.seconds`` left out: what equal trainings write the same."""
    import torch

    payload = torch.load(path, map_location="cpu", weights_only=True)
    progress = json.loads(payload.get("progress", "{}"))
    progress.pop("seconds", None)
    parts = [json.dumps(progress, sort_keys=True).encode()]

    def walk(value, key: str) -> None:
        if isinstance(value, dict):
            for name in sorted(value, key=str):
                walk(value[name], f"{key}/{name}")
        elif isinstance(value, (list, tuple)):
            for index, item in enumerate(value):
                walk(item, f"{key}/{index}")
        elif isinstance(value, torch.Tensor):
            parts.append(f"{key} {value.dtype} {tuple(value.shape)}".encode() + value.numpy().tobytes())
        elif key != "/progress":
            parts.append(f"{key} ".encode() + json.dumps(value, sort_keys=True, default=str).encode())
    walk(payload, "")
    return b"\n".join(parts)


R_OPT = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=float)
FRAMES = range(5)


def random_box_mask(rng: np.random.Generator, shape: tuple[int, int], max_height: int, max_width: int) -> np.ndarray:
    """(H, W) bool: up to 3 axis-aligned boxes (none to three), each under ``max_height`` x ``max_width`` px, placed
    anywhere (cut by the image's edges and corners) — the masks the box-cropped mask operations are tested on."""
    mask = np.zeros(shape, bool)
    for _ in range(int(rng.integers(0, 4))):
        v, u = rng.integers(0, shape[0]), rng.integers(0, shape[1])
        mask[v:v + rng.integers(1, max_height), u:u + rng.integers(1, max_width)] = True
    return mask


def T_base_optical(HT_base_body: np.ndarray) -> np.ndarray:
    """The optical camera frame's pose in the base frame from the README's body-frame pose."""
    T_body_optical = np.eye(4)
    T_body_optical[:3, :3] = R_OPT.T
    return np.asarray(HT_base_body, dtype=float).reshape(4, 4) @ T_body_optical


def write_med7_sweep(assets: Path, out: Path, extrinsic: str = "HT_left_dr.npy",
                     T_correction: np.ndarray | None = None) -> Path:
    """Writes the 5 real frames as ``out/sweeps/med7_real`` and returns the sweep folder."""
    real = assets / "real" / "lbr_med7_zed2i"
    T_base_camera = T_base_optical(np.load(real / extrinsic))
    if T_correction is not None:
        T_base_camera = T_base_camera @ T_correction
    camera = read_ros_camera_info(real / "left_camera_info.yaml", "lbr_link_0", T_base_camera, depth_unit_m=0.001)
    write_camera(out / "calib" / "zed2i_left.json", camera)
    sweep = out / "sweeps" / "med7_real"
    frames = []
    for i in FRAMES:
        frame_id = f"{i:06d}"
        rgb = cv2.cvtColor(cv2.imread(str(real / f"left_image_{i}.png"), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        write_png(sweep / "rgb" / f"{frame_id}.png", rgb)
        depth_m = np.load(real / f"depth_{i}.npy").astype(np.float32)
        write_png(sweep / "depth" / f"{frame_id}.png",
                  meters_to_depth_raw(np.where(depth_m > 0, depth_m, np.nan), 0.001))
        mask = cv2.imread(str(real / f"mask_sam2_left_image_{i}.png"), cv2.IMREAD_GRAYSCALE)
        write_png(sweep / "gt" / f"{frame_id}.png",
                  np.where(mask > 127, LABEL_ROBOT, LABEL_BACKGROUND).astype(np.uint8))
        joints = np.load(real / f"joint_states_{i}.npy")
        frames.append({"id": frame_id, "stamp_s": float(i),
                       "joints": {f"lbr_A{j + 1}": float(v) for j, v in enumerate(joints)}})
    data = {
        "format": "rslos3d.sweep/1", "kind": "arm", "object": None,
        "robot": {"urdf": str((assets / "robots" / "lbr_med7" / "med7.urdf").resolve()), "gripper_link": "lbr_link_ee"},
        "camera": "../../calib/zed2i_left.json", "frames": frames,
    }
    (sweep / "sweep.json").write_text(json.dumps(data, indent=2))
    return sweep


def double_or_die(doomed: frozenset[int], item: int) -> int:
    """``item * 2``, except that the worker running a ``doomed`` item kills itself (SIGKILL) first: a frame that takes
    its worker down with it, for the engines' tests (picklable: a module function)."""
    import os
    import signal

    if item in doomed:
        os.kill(os.getpid(), signal.SIGKILL)
    return item * 2
