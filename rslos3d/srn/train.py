"""SRN training: augmented arm frames → robot mask, per-epoch validation IoU, best checkpoint, resumable.

An epoch is ``samples_per_epoch`` augmented samples drawn from the training frames (so epochs
mean the same work whatever the sweep length). Every random draw of epoch ``e`` comes from a
generator seeded by ``(seed, e)``, and torch runs deterministic kernels, so a run killed after
epoch ``e`` and resumed gives the weights an uninterrupted run gives — on the CPU; CUDA
kernels (bilinear upsampling's backward) are not bit-deterministic, so on a GPU a resumed run is
equivalent, not identical. ``max_minutes`` stops
training early (then the result depends on the machine's speed; the report says when it did).

Files: ``CKPT`` is the best checkpoint (highest validation IoU); ``CKPT.resume`` the latest
state (weights, optimiser, schedule, history) a rerun continues from.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ..errors import InputError, check_number
from ..foreground import ForegroundConfig
from ..imageio import write_figure, write_png
from ..sweep import Sweep
from .augment import AugmentConfig, Crop, augment, coco_crops, preview, procedural_crops, rendered_crops
from .data import TrainingSet, load_arm_frames, load_backgrounds, split_by_frame
from .model import (
    CLASSES,
    Checkpoint,
    build_model,
    image_tensor,
    read_checkpoint,
    robot_instance_mask,
    save_checkpoint,
    to_input,
)

#: Seeds of the crop generators and of torch per epoch derive from ``TrainConfig.seed`` with these
#: fixed offsets, so each stream is distinct and reproducible.
CROPS_2D_SEED, CROPS_3D_SEED, EPOCH_SEED_STRIDE = 7919, 7920, 100003


@dataclass(frozen=True)
class TrainConfig:
    """SRN training settings (stored in the checkpoint)."""

    model: str = "fcn"
    """``fcn`` (compact, default) or ``maskrcnn`` (torchvision Mask R-CNN R50-FPN, the paper's SRN)."""
    input_width_px: int = 320
    """Network input width, px; frames are resized to it, the height following their aspect ratio
    rounded to a multiple of 16 (640x480 frames -> 320x240)."""
    fcn_width: int = 16
    """Channels of the FCN's first stage (later stages 2x, 4x, 6x)."""
    epochs: int = 12
    """One-cycle schedule length. 12: chosen on the 12-YCB HSR set of the downstream experiment (synth seed 4, 64
    training frames), not on the demo: best validation IoU 0.970 in 1.6 min on 2 cores, against 0.981 in 10 min
    with 40 epochs (docs/benchmarks/bench_srn.md)."""
    samples_per_epoch: int = 256
    batch_size: int = 8
    learning_rate: float = 3e-3
    """Peak learning rate of the one-cycle schedule (AdamW; Mask R-CNN uses SGD at a tenth of it)."""
    weight_decay: float = 1e-4
    dice_weight: float = 1.0
    """Weight of the soft-Dice term added to binary cross-entropy (FCN): it optimises overlap directly."""
    val_fraction: float = 0.2
    """Fraction of arm frames held out for validation (split by frame, seeded)."""
    seed: int = 0
    max_minutes: float | None = 15.0
    """Stop after this much training time (None: run every epoch)."""
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    procedural_crops: int = 200
    """2D procedural crops (random shapes and textures) for foreground superposition, when no COCO crops are given."""
    rendered_crops: int = 200
    """Crops of 3D procedural shapes ray cast with shading (``augment.rendered_crops``), besides the 2D ones."""
    coco_annotations: str | None = None
    """A COCO instances JSON whose masked instances are the superposed crops (instead of procedural ones)."""
    coco_images: str | None = None
    """Folder the COCO ``file_name`` paths are relative to (default: the JSON's folder)."""
    background_folders: tuple[str, ...] = ()
    """Folders of images used for background substitution besides the robot's ``background`` sweeps."""
    maskrcnn_weights: str | None = None
    """A torchvision Mask R-CNN state_dict to start from (no downloads); None: random weights."""
    device: str = "auto"
    """``auto`` (a GPU when present), ``cpu`` or ``cuda``."""

    def __post_init__(self) -> None:
        for name in ("epochs", "samples_per_epoch", "batch_size", "input_width_px", "fcn_width"):
            check_number(self, name, getattr(self, name), 1, integer=True)


@dataclass(frozen=True)
class TrainSummary:
    """What training did."""

    checkpoint: Path
    best_val_iou: float
    best_epoch: int
    epochs_run: int
    history: tuple[dict, ...]
    seconds: float
    stopped_early: bool
    train_frames: int
    val_frames: int

    def describe(self) -> str:
        """One line: best validation IoU, epochs, frames, minutes, last loss."""
        last = self.history[-1] if self.history else {}
        return (f"SRN: best validation IoU {self.best_val_iou:.3f} at epoch {self.best_epoch} of {self.epochs_run}"
                f" ({self.train_frames} train / {self.val_frames} validation frames, {self.seconds / 60:.1f} min"
                f"{', stopped by --max-minutes' if self.stopped_early else ''}; last loss "
                f"{last.get('loss', float('nan')):.3f})")


def train_from_sweeps(sweeps: Sequence[Sweep], labels_dir: Path, out: Path, config: TrainConfig = TrainConfig(),
                      progress: Callable[..., None] | None = None,
                      grasp_offset_m: float = ForegroundConfig().grasp_offset_m) -> TrainSummary:
    """The whole SRN step: arm frames + collect labels → split → augmentation pools → ``train_srn``.

    ``grasp_offset_m``: where a held object sits along the gripper link's z (the foreground's value).
    """
    set_threads(None)
    frames = sum(len(s.frames) for s in sweeps if s.kind == "arm")
    counter = [0]

    def loaded(n: int) -> None:
        counter[0] += n
        if progress:
            progress("load", counter[0], frames, None)

    arm = [s for s in sweeps if s.kind == "arm"]
    if not arm:
        raise InputError(None, "sweeps", "at least one arm sweep (the SRN's training data)", "none")
    size = input_size(config.input_width_px, arm[0].camera.size)
    data = load_arm_frames(sweeps, labels_dir, size, grasp_offset_m, loaded)
    train_index, val_index = split_by_frame(len(data), config.val_fraction, config.seed)
    backgrounds = load_backgrounds(sweeps, [Path(f) for f in config.background_folders], size,
                                   seed=config.seed)
    crops = superposition_crops(config)
    train = data.subset(train_index)
    write_png(Path(out).with_name(Path(out).stem + "_augment.png"),
              preview(train.images, train.robot, train.gripper_uv, backgrounds, crops, config.augment, config.seed))
    summary = train_srn(train, data.subset(val_index), backgrounds, crops, out, config, progress)
    write_training_curve(summary, Path(out).with_name(Path(out).stem + "_curve.png"))
    return summary


def superposition_crops(config: TrainConfig) -> list[Crop]:
    """The crops foreground superposition lays over the gripper: the COCO instances of ``config.coco_annotations``,
    else ``procedural_crops`` 2D and ``rendered_crops`` 3D ones, seeded by ``config.seed``."""
    if config.coco_annotations:
        return coco_crops(Path(config.coco_annotations), Path(config.coco_images) if config.coco_images else None,
                          seed=config.seed)
    return (procedural_crops(config.procedural_crops, np.random.default_rng([config.seed, CROPS_2D_SEED]))
            + rendered_crops(config.rendered_crops, np.random.default_rng([config.seed, CROPS_3D_SEED])))


def write_training_curve(summary: TrainSummary, path: Path) -> None:
    """PNG of training loss and validation IoU per epoch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [h["epoch"] for h in summary.history]
    figure, left = plt.subplots(figsize=(6, 3.5), dpi=110)
    left.plot(epochs, [h["loss"] for h in summary.history], color="tab:red", label="training loss")
    left.set_xlabel("epoch")
    left.set_ylabel("loss", color="tab:red")
    right = left.twinx()
    right.plot(epochs, [h["val_iou"] for h in summary.history], color="tab:blue", label="validation IoU")
    right.set_ylabel("validation IoU (robot)", color="tab:blue")
    right.set_ylim(0, 1)
    left.set_title(f"SRN: best validation IoU {summary.best_val_iou:.3f} (epoch {summary.best_epoch})")
    figure.tight_layout()
    write_figure(path, figure)


def input_size(width_px: int, image_size: tuple[int, int]) -> tuple[int, int]:
    """Network (width, height) for images of ``image_size``: ``width_px`` wide (a multiple of 16), height by aspect."""
    width = max(16, int(round(width_px / 16)) * 16)
    height = max(16, int(round(width * image_size[1] / image_size[0] / 16)) * 16)
    return width, height


def resolve_device(name: str) -> torch.device:
    """``auto`` -> cuda when available, else cpu; otherwise the named device."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def fingerprint(config: TrainConfig, train: TrainingSet, val: TrainingSet, backgrounds: list[np.ndarray],
                crops: list[Crop]) -> str:
    """A hash of the settings and the data: a resume state is used only when it matches.

    ``max_minutes`` and ``device`` are left out: they decide when and where training runs, not
    what an epoch computes, so a run stopped by its time limit continues under a larger one.
    """
    settings = {k: v for k, v in asdict(config).items() if k not in ("max_minutes", "device")}
    digest = hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode())
    for array in (train.images, train.robot, val.images, val.robot):
        digest.update(hashlib.sha256(np.ascontiguousarray(array)).digest())
    digest.update(f"{len(backgrounds)} backgrounds {len(crops)} crops".encode())
    for image in backgrounds[:: max(1, len(backgrounds) // 16)]:
        digest.update(hashlib.sha256(image).digest())
    return digest.hexdigest()


def train_srn(train: TrainingSet, val: TrainingSet, backgrounds: list[np.ndarray], crops: list[Crop], out: Path,
              config: TrainConfig = TrainConfig(), progress: Callable[..., None] | None = None) -> TrainSummary:
    """Trains the SRN and writes the best checkpoint to ``out`` (and the resume state beside it).

    Args:
        train, val: arm frames at the network input size (``data.load_arm_frames``, ``split_by_frame``).
        backgrounds: (h, w, 3) uint8 images for background substitution; crops: for superposition.
        progress: called as ``progress(stage, done, total, info)`` per batch ('train', info None) and per
            epoch ('epoch', info the epoch's {'epoch', 'loss', 'val_iou'}).
    """
    out = Path(out)
    resume_path = out.with_name(out.name + ".resume")
    device = resolve_device(config.device)
    torch.manual_seed(config.seed)
    torch.use_deterministic_algorithms(True, warn_only=True)
    size = (train.images.shape[2], train.images.shape[1])
    model = build_model(config.model, size, config.fcn_width,
                        Path(config.maskrcnn_weights) if config.maskrcnn_weights else None).to(device)
    steps_per_epoch = max(1, math.ceil(config.samples_per_epoch / config.batch_size))
    if config.model == "fcn":
        optimizer = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    else:
        optimizer = torch.optim.SGD(model.parameters(), lr=config.learning_rate / 10, momentum=0.9,
                                    weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimizer, max_lr=optimizer.param_groups[0]["lr"],
                                                   total_steps=config.epochs * steps_per_epoch, pct_start=0.15)
    key = fingerprint(config, train, val, backgrounds, crops)
    state = {"epoch": 0, "best_val_iou": -1.0, "best_epoch": 0, "history": [], "seconds": 0.0, "finished": False}
    if resume_path.exists():
        saved_checkpoint, saved = read_checkpoint(resume_path)
        if saved.get("fingerprint") == key:
            model.load_state_dict(saved_checkpoint.state_dict)
            optimizer.load_state_dict(saved["optimizer"])
            schedule.load_state_dict(saved["schedule"])
            state = json.loads(saved["progress"])
            # Finished is decided again under this run's limits (a larger --max-minutes continues).
            state["finished"] = state["epoch"] >= config.epochs or _over_time(state["seconds"], config)
    image_size = train.image_size
    stopped_early = state.get("stopped_early", False)
    start = time.perf_counter() - state["seconds"]
    while not state["finished"]:
        epoch = state["epoch"]
        rng = np.random.default_rng([config.seed, epoch])
        torch.manual_seed(config.seed * EPOCH_SEED_STRIDE + epoch)
        model.train()
        losses = []
        for step, samples in enumerate(_augmented_batches(train, rng, backgrounds, crops, config, steps_per_epoch)):
            loss = _loss(model, samples, config, device)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            schedule.step()
            losses.append(float(loss.detach()))
            if progress:
                progress("train", step + 1, steps_per_epoch, None)
        val_iou = evaluate_iou(model, val, config.model, device) if len(val) else float("nan")
        state["epoch"] = epoch + 1
        state["history"].append({"epoch": epoch + 1, "loss": float(np.mean(losses)), "val_iou": val_iou})
        state["seconds"] = time.perf_counter() - start
        checkpoint = Checkpoint(config.model, size, image_size, CLASSES, model.state_dict(),
                                _config_dict(config), epoch + 1, val_iou)
        if not (val_iou <= state["best_val_iou"]):  # also when NaN (no validation frames): keep the latest
            state["best_val_iou"], state["best_epoch"] = val_iou, epoch + 1
            save_checkpoint(out, checkpoint, {"val_keys": list(val.keys)})
        over_time = _over_time(state["seconds"], config)
        stopped_early = stopped_early or (over_time and epoch + 1 < config.epochs)
        state["stopped_early"] = stopped_early
        state["finished"] = epoch + 1 >= config.epochs or over_time
        save_checkpoint(resume_path, checkpoint,
                        {"fingerprint": key, "val_keys": list(val.keys), "optimizer": optimizer.state_dict(),
                                                  "schedule": schedule.state_dict(), "progress": json.dumps(state)})
        if progress:
            progress("epoch", epoch + 1, config.epochs, state["history"][-1])
    return TrainSummary(out, state["best_val_iou"], state["best_epoch"], state["epoch"], tuple(state["history"]),
                        state["seconds"], stopped_early, len(train), len(val))


def _augmented_batches(train: TrainingSet, rng: np.random.Generator, backgrounds: list[np.ndarray], crops: list[Crop],
                       config: TrainConfig, steps: int) -> Iterator[list[tuple[np.ndarray, np.ndarray]]]:
    """The epoch's ``steps`` batches of augmented samples, each made in a background thread while the previous one
    trains (numpy and OpenCV release the GIL: a quarter of an epoch's time hidden on two cores, ``bench_srn.py``).

    One thread draws from ``rng`` in batch order, so the batches are those a plain loop makes: same seed, same weights.
    """

    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="srn-augment") as pool:
        pending = pool.submit(augmented_batch, train, rng, backgrounds, crops, config)
        for step in range(steps):
            samples = pending.result()
            if step + 1 < steps:
                pending = pool.submit(augmented_batch, train, rng, backgrounds, crops, config)
            yield samples


def augmented_batch(train: TrainingSet, rng: np.random.Generator, backgrounds: list[np.ndarray], crops: list[Crop],
                    config: TrainConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """``config.batch_size`` training frames drawn from ``rng``, each augmented (``augment.augment``): (image,
    robot)."""
    index = rng.integers(0, len(train), config.batch_size)
    return [augment(train.images[i], train.robot[i], _uv(train.gripper_uv[i]), rng, backgrounds, crops, config.augment)
            for i in index]


def _over_time(seconds: float, config: TrainConfig) -> bool:
    return config.max_minutes is not None and seconds > 60 * config.max_minutes


def _config_dict(config: TrainConfig) -> dict:
    return json.loads(json.dumps(asdict(config), default=str))


def _uv(uv: np.ndarray) -> tuple[float, float] | None:
    return None if not np.all(np.isfinite(uv)) else (float(uv[0]), float(uv[1]))


def _loss(model: torch.nn.Module, samples: list[tuple[np.ndarray, np.ndarray]], config: TrainConfig,
          device: torch.device) -> torch.Tensor:
    images = np.stack([s[0] for s in samples])
    robot = torch.as_tensor(np.stack([s[1] for s in samples]), dtype=torch.float32, device=device)[:, None]
    if config.model == "fcn":
        logits = model(to_input(images).to(device))
        bce = F.binary_cross_entropy_with_logits(logits, robot)
        p = torch.sigmoid(logits)
        dice = 1 - (2 * (p * robot).sum((1, 2, 3)) + 1) / (p.sum((1, 2, 3)) + robot.sum((1, 2, 3)) + 1)
        return bce + config.dice_weight * dice.mean()
    inputs, targets = [], []
    for image, mask in samples:
        inputs.append(image_tensor(image, device))
        ys, xs = np.nonzero(mask)
        if len(ys) == 0:
            targets.append({"boxes": torch.zeros((0, 4), device=device),
                            "labels": torch.zeros(0, dtype=torch.int64, device=device),
                            "masks": torch.zeros((0, *mask.shape), dtype=torch.uint8, device=device)})
            continue
        box = torch.tensor([[xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]], dtype=torch.float32, device=device)
        targets.append({"boxes": box, "labels": torch.ones(1, dtype=torch.int64, device=device),
                        "masks": torch.as_tensor(mask[None], dtype=torch.uint8, device=device)})
    return sum(model(inputs, targets).values())


@torch.inference_mode()
def predict_masks(model: torch.nn.Module, images: np.ndarray, kind: str, device: torch.device,
                  batch_size: int = 8) -> np.ndarray:
    """(N, h, w) bool robot masks of (N, h, w, 3) uint8 images at the network input size."""
    model.eval()
    out = []
    for i in range(0, len(images), batch_size):
        chunk = images[i:i + batch_size]
        if kind == "fcn":
            out.append((model(to_input(chunk).to(device))[:, 0] > 0).cpu().numpy())
            continue
        results = model([image_tensor(im, device) for im in chunk])
        out.extend(robot_instance_mask(result, im.shape[:2])[None] for im, result in zip(chunk, results))
    return np.concatenate(out)


def evaluate_iou(model: torch.nn.Module, val: TrainingSet, kind: str, device: torch.device) -> float:
    """Mean per-frame IoU of the predicted robot masks against ``val``'s (collect) labels."""
    predicted = predict_masks(model, val.images, kind, device)
    inter = (predicted & val.robot).sum((1, 2))
    union = (predicted | val.robot).sum((1, 2))
    return float(np.mean(np.where(union > 0, inter / np.maximum(union, 1), 1.0)))


def set_threads(threads: int | None) -> None:
    """Use ``threads`` CPU threads for torch (default: every core)."""
    torch.set_num_threads(threads or os.cpu_count() or 1)
