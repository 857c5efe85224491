"""What a camera's arm sweeps measured, handed to its object sweeps: the sensor's halo at the hand, how near the empty
hand's readings come in front of its meshes (the occluder margin, whether depth may overrule the SRN there) and, for
a fixed camera, the static scene's colour (``static_scene``, written to ``OUT/scene/``)."""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..calibration_check import camera_source
from ..contract import LABEL_ROBOT
from ..errors import InputError
from ..imageio import read_label
from ..objectmask import occluder_margin_m, srn_overruled
from ..report import FrameOutcome
from ..robot import RobotModel
from ..static_scene import SceneColour, camera_is_static, read_scene, scene_colour, write_scene
from ..sweep import Sweep
from .config import CollectConfig

SCENE_FOLDER = "scene"
"""``OUT/scene/``: one static scene colour per fixed camera (``static_scene.write_scene``)."""


@dataclass(frozen=True)
class CameraMeasures:
    """One camera's arm-sweep measurements, as its object sweeps' frames take them.

    halo_px: the sensor's halo past outlines (median over the arm frames, at the hand), px; 0: none known.
    occluder_margin_m: a reading this much nearer than the rendered robot is in front of it (``objectmask.
    occluder_margin_m``), m; None: the config's fixed margin. srn_overruled: such a reading is not arm whatever the
    SRN says (``objectmask.srn_overruled``). scene_path: the fixed camera's static scene colour (``OUT/scene/*.png``),
    None for a moving camera or without arm frames enough.
    """

    halo_px: float = 0.0
    occluder_margin_m: float | None = None
    srn_overruled: bool = False
    scene_path: Path | None = None
    scene_colour: SceneColour | None = field(default=None, repr=False, compare=False)
    """The scene at ``scene_path`` as the run made it: shipped to the workers with the job (none reads OUT)."""

    def to_dict(self, out: Path) -> dict:
        """report.json's entry (the scene's path relative to ``out``)."""
        return {"halo_px": round(self.halo_px, 2),
                "occluder_margin_m": None if self.occluder_margin_m is None else round(self.occluder_margin_m, 4),
                "srn_overruled": self.srn_overruled,
                "scene": None if self.scene_path is None else str(self.scene_path.relative_to(out))}

    def scene(self) -> SceneColour | None:
        """The static scene colour, read once per process and file version (None without one)."""
        if self.scene_colour is not None or self.scene_path is None:
            return self.scene_colour
        stat = self.scene_path.stat()
        return _read_scene(self.scene_path, (stat.st_mtime_ns, stat.st_size))


@lru_cache(maxsize=2)
def _read_scene(path: Path, stamp: tuple[int, int]) -> SceneColour:
    return read_scene(path)


def camera_measures(arm_sweeps: Sequence[Sweep], outcomes: Sequence[FrameOutcome], config: CollectConfig,
                    ) -> dict[str, CameraMeasures]:
    """Per camera file (``calibration_check.camera_source``) of ``arm_sweeps``: their frames' halo and hand
    measurements (``FrameOutcome.model``) folded into ``CameraMeasures`` (no scene yet: ``camera_scene`` makes it)."""
    names = {s.name: camera_source(s) for s in arm_sweeps}
    halos: dict[str, list[float]] = {}
    nearer: dict[str, list[float]] = {}
    for outcome in outcomes:
        source = names.get(outcome.sweep)
        if source is None or not outcome.model:
            continue
        if "halo_px" in outcome.model:
            halos.setdefault(source, []).append(outcome.model["halo_px"])
        if outcome.model.get("hand_nearer_m") is not None:
            nearer.setdefault(source, []).append(outcome.model["hand_nearer_m"])
    measures = {}
    for source in set(names.values()):
        camera_halos, camera_nearer = halos.get(source, []), nearer.get(source, [])
        halo_px = float(np.median(camera_halos)) if camera_halos and config.objects.halo_by_colour else 0.0
        measures[source] = CameraMeasures(halo_px, occluder_margin_m(camera_nearer, config.objects),
                                          srn_overruled(camera_nearer, config.objects))
    return measures


def camera_poses(sweep: Sweep, robot: RobotModel) -> list[np.ndarray]:
    """``T_base_camera`` (4, 4) of every frame of ``sweep`` with finite joint readings."""
    poses = []
    for frame in sweep.frames:
        if all(math.isfinite(v) for v in frame.joints.values()):
            poses.append(robot.camera_pose(robot.forward_kinematics(robot.joint_vector(frame.joints)), sweep.camera))
    return poses


def camera_scene(source: str, arm_sweeps: Sequence[Sweep], robot: RobotModel, out: Path,
                 config: CollectConfig) -> tuple[Path, np.ndarray, SceneColour] | None:
    """The static scene colour of camera ``source`` from its arm sweeps' frames and their labels in ``out/labels``,
    written to ``out/scene/``: (its path, the camera's pose (4, 4) in the base frame, the scene), where the camera
    is fixed over those frames; None where it moves, the scene is off (``StaticSceneConfig.enabled``) or too few arm
    frames are labelled. An object sweep uses it where its own frames keep that pose (``keeps_pose``)."""
    if not config.static_scene.enabled:
        return None
    arms = [s for s in arm_sweeps if camera_source(s) == source]
    poses = [T for sweep in arms for T in camera_poses(sweep, robot)]
    if not poses or not camera_is_static(poses, config.static_scene):
        return None

    def frames():
        for sweep in arms:
            for frame in sweep.frames:
                label = out / "labels" / sweep.name / f"{frame.id}.png"
                if not label.exists():  # a skipped arm frame: no robot label to leave out
                    continue
                try:
                    rgb, robot = sweep.load_rgb(frame), read_label(label) == LABEL_ROBOT
                except InputError:
                    continue
                if rgb.shape[:2] == robot.shape == (sweep.camera.height, sweep.camera.width):  # else a bad frame
                    yield rgb, robot

    scene = scene_colour(frames(), config.static_scene)
    if scene is None:
        return None
    name = f"{Path(source).stem}_{hashlib.sha1(source.encode()).hexdigest()[:8]}"  # two cameras never share a file
    return write_scene(out / SCENE_FOLDER, name, scene, source), poses[0], scene


def keeps_pose(sweep: Sweep, robot: RobotModel, T_base_camera: np.ndarray, config: CollectConfig) -> bool:
    """Whether every frame of ``sweep`` sees from ``T_base_camera`` (4, 4), within the static scene's bounds."""
    return camera_is_static([T_base_camera, *camera_poses(sweep, robot)], config.static_scene)
