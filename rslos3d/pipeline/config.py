"""``CollectConfig``: every setting of ``collect`` that decides its outputs, validated where it is made; the names of
collect's folders and files in ``OUT``.

A resumed run must label with the same settings (``journal/settings.json`` holds them, ``CollectConfig.to_dict``
without ``OUTPUT_ONLY_FIELDS``); the fields in ``OUTPUT_ONLY_FIELDS`` shape only what is made from the labels."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from ..browatzki import BrowatzkiConfig
from ..coco import CocoConfig
from ..engines import EngineConfig
from ..errors import ConfigError, check_choice, check_number
from ..foreground import ForegroundConfig
from ..fusion import FusionConfig
from ..hand_model import HandModelConfig
from ..objectmask import ObjectConfig
from ..quality import QualityConfig
from ..refine import RefineConfig
from ..relabel_config import RelabelConfig
from ..robot_check import ModelCheckConfig
from ..srn.train import TrainConfig
from ..static_scene import StaticSceneConfig
from ..sweep import Sweep
from ..time_offset import TimeOffsetConfig

METHODS = ("rslos", "browatzki")
ARM_MASKS = ("srn", "model")
PASSES = (1, 2)
CALIBRATE = ("off", "auto")
CALIB_FOLDER = "calib"
"""``OUT/calib/``: the cameras ``--calibrate auto`` corrected (``<camera>.corrected.json``)."""
SRN_FILE = Path("srn") / "srn.pt"
"""``OUT/srn/srn.pt``: the SRN trained on the arm sweeps (and ``srn.pt.resume``, its training state)."""
HAND_FOLDER = "hand"
"""``OUT/hand/``: each robot's learned unmodelled hand (``<urdf>__<gripper>.ply``, gripper frame, m)."""
OUTPUT_ONLY_FIELDS = ("fusion", "coco", "view_page", "engine", "quality")
"""CollectConfig fields that shape what is made from the labels (or where the work runs), not the labels: a
resumed run may change them."""


@dataclass(frozen=True)
class CollectConfig:
    """Everything that decides the outputs (a rerun resumes only with the same labelling settings)."""

    method: str = "rslos"
    """``rslos`` (foreground minus arm) or ``browatzki`` (the paper's baseline) for object sweeps."""
    arm_mask: str = "srn"
    """Marm from the ``srn`` (default) or the URDF's meshes rendered at FK (``model``)."""
    foreground: ForegroundConfig = field(default_factory=ForegroundConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    model_check: ModelCheckConfig = field(default_factory=ModelCheckConfig)
    """The refined foreground checked against the robot's rendered meshes, where the URDF has them (``robot_check``;
    ``enabled=False``: ``collect --no-model-prior``, the depth foreground as it is)."""
    hand: HandModelConfig = field(default_factory=HandModelConfig)
    """The robot's unmodelled hand (a tool on the flange) learned from the arm sweeps and added to its meshes for the
    object sweeps (``hand_model``; ``enabled=False``: ``collect --no-hand-model``)."""
    objects: ObjectConfig = field(default_factory=ObjectConfig)
    static_scene: StaticSceneConfig = field(default_factory=StaticSceneConfig)
    """Behind a fixed camera, the static scene's colour learned from the arm sweeps (``static_scene``): a pixel
    without a reading is object where its colour is not the scene's, and the object grows through such pixels in the
    held region (both passes; ``enabled=False``: neither)."""
    browatzki: BrowatzkiConfig = field(default_factory=BrowatzkiConfig)
    srn: TrainConfig = field(default_factory=TrainConfig)
    """How the SRN is trained when no checkpoint is given."""
    calibrate: str = "off"
    """``auto``: the calibration check (``calib check``) runs on each camera's arm and object sweeps first; a camera
    that fails it is replaced by its correction, written to ``OUT/calib/<camera>.corrected.json`` (the original file is
    never touched), and every sweep of that camera is labelled with it. ``off``: the cameras as recorded."""
    time_offset: float | str = 0.0
    """Camera-joint clock offset, s: an image stamped t shows the joints at t + offset (every frame's joints are
    interpolated there; sweeps with increasing stamps only). ``"auto"``: estimated by aligning the robot's rendered
    silhouette with the depth foreground over the sweeps (``time_offset``), reported, then applied."""
    time_search: TimeOffsetConfig = field(default_factory=TimeOffsetConfig)
    """How ``time_offset="auto"`` searches."""
    passes: int = 2
    """Object sweeps: 1 labels each frame on its own (the paper's subtraction); 2 (default) then labels every frame
    again from the sweep's object model and the robot's meshes (``relabel``), pass 1's labels kept in ``pass1/``."""
    relabel: RelabelConfig = field(default_factory=RelabelConfig)
    """Pass 2's model, carving and relabelling thresholds."""
    fusion: FusionConfig = field(default_factory=FusionConfig)
    """How each object sweep's labelled frames are fused into ``clouds/``."""
    coco: CocoConfig | None = field(default_factory=CocoConfig)
    """COCO export of the labels into ``OUT/coco`` (``rslos3d.coco``); None: no export."""
    quality: QualityConfig = field(default_factory=QualityConfig)
    """What report.md asks of the predicted IoU (``quality``): the sweeps to record again."""
    view_page: bool = True
    """Write ``view.html``: the Meshcat scene of the clouds and one frame, a self-contained page."""
    engine: EngineConfig = field(default_factory=EngineConfig)
    """Where the per-frame stages run (this process, local workers, Ray actors): never changes the outputs."""
    overlays_per_sweep: int = 6
    """Frames per sweep drawn as overlays (evenly spaced)."""
    joint_limit_tolerance: float = 1e-3
    """Joint readings this far outside the URDF limits are still accepted (rad or m)."""
    min_foreground_px: int = 50
    """A foreground smaller than this (px at 640x480, scaled by area) is reported, not labelled."""
    max_foreground_fraction: float = 0.98
    """A foreground covering more of the image than this is reported, not labelled (a wall at arm's length)."""

    def __post_init__(self) -> None:
        check_choice(self, "method", self.method, METHODS)
        check_choice(self, "arm_mask", self.arm_mask, ARM_MASKS)
        check_choice(self, "passes", self.passes, PASSES)
        # 'auto' or a finite number: no field check says both, so by hand
        if self.time_offset != "auto" and (isinstance(self.time_offset, bool)
                                            or not isinstance(self.time_offset, (int, float))
                                            or not math.isfinite(self.time_offset)):
            raise ConfigError(self, "time_offset", "'auto' or a number of seconds", self.time_offset)
        check_choice(self, "calibrate", self.calibrate, CALIBRATE)
        check_number(self, "overlays_per_sweep", self.overlays_per_sweep, 0, integer=True)
        check_number(self, "joint_limit_tolerance", self.joint_limit_tolerance, 0)
        check_number(self, "min_foreground_px", self.min_foreground_px, 0)
        check_number(self, "max_foreground_fraction", self.max_foreground_fraction, 0, 1, low_open=True)

    def pass1_foreground(self, sweep: Sweep) -> ForegroundConfig:
        """The foreground settings pass 1 labels ``sweep`` with: seeds along the approach axis too where pass 2
        follows (it carves away what they wrongly add); ``passes`` 1 keeps ``foreground`` as given (the paper's)."""
        if not self.relabels(sweep) or self.foreground.grasp_seed_radius_m > 0:
            return self.foreground
        return replace(self.foreground, grasp_seed_radius_m=self.relabel.grasp_seed_radius_m)

    def relabels(self, sweep: Sweep) -> bool:
        """Whether pass 2 relabels ``sweep`` (object sweeps labelled by subtraction, with ``passes`` 2)."""
        return self.passes == 2 and self.method == "rslos" and sweep.kind == "object"

    def to_dict(self, without: tuple[str, ...] = ()) -> dict:
        """The settings as JSON-ready nested dicts and lists (tuples as lists), less the fields named in ``without``
        (report.json's ``config``; ``journal/settings.json`` without ``OUTPUT_ONLY_FIELDS``)."""
        return {k: _jsonable(v) for k, v in asdict(self).items() if k not in without}


def _jsonable(value: object) -> object:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value
