"""Mask R-CNN R50-FPN on COCO exports: a dataset class, partial weight loading, fine-tuning, COCO AP.

``CocoMaskDataset`` turns a COCO instances JSON (``export_coco``'s, or the synth scenes') into
what torchvision's detection models take: a (3, H, W) float image in [0, 1] and a target dict
of ``boxes`` (N, 4) float32 x0 y0 x1 y1 px, ``labels`` (N,) int64, ``masks`` (N, H, W) uint8.
Classes are mapped by category *name* (``categories``), never by id, so an export and a test
set written apart agree. Masks are decoded by ``coco.annotation_mask`` (warning-free).

Weights come only from a file the user gives (a state_dict); tensors whose name and shape
match are loaded and the rest reported. Nothing is ever downloaded.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .coco import annotation_mask, coco_eval, load_coco, rle_encode
from .errors import InputError
from .imageio import read_json, read_rgb
from .srn.train import resolve_device


class CocoMaskDataset(torch.utils.data.Dataset):
    """A COCO instances JSON as torchvision detection samples: ``dataset[i]`` -> (image, target).

    Args:
        json_path: the COCO file; ``file_name`` paths are relative to ``image_root`` (default its folder).
        categories: class names, label i + 1 = ``categories[i]`` (0 is background); default the
            file's categories in id order. Instances of other categories are left out
            (``unmapped`` counts them).
        min_box_px: boxes narrower or lower than this (px) are left out (torchvision needs w, h > 0).

    Crowd annotations (``iscrowd`` 1: regions to ignore) are left out of the targets; images
    without instances are kept (negatives).
    """

    def __init__(self, json_path: str | Path, categories: Sequence[str] | None = None,
                 image_root: str | Path | None = None, min_box_px: float = 1.0):
        self.json_path = Path(json_path)
        data = read_json(self.json_path)
        for key in ("images", "annotations", "categories"):
            if not isinstance(data, dict) or not isinstance(data.get(key), list):
                raise InputError(self.json_path, key, "a list (COCO instances format)", "missing")
        self.data = data
        self.image_root = Path(image_root) if image_root is not None else self.json_path.parent
        by_id = {c["id"]: c["name"] for c in data["categories"]}
        self.categories = tuple(categories) if categories is not None else tuple(by_id[i] for i in sorted(by_id))
        label_of_name = {name: i + 1 for i, name in enumerate(self.categories)}
        self.label_of_category_id = {cid: label_of_name[name] for cid, name in by_id.items() if name in label_of_name}
        self.category_id_of_label = {label: cid for cid, label in self.label_of_category_id.items()}
        self.images = sorted(data["images"], key=lambda image: image["id"])
        self.annotations: dict[int, list[dict]] = {image["id"]: [] for image in self.images}
        self.unmapped = 0
        self.min_box_px = min_box_px
        for annotation in data["annotations"]:
            if annotation["image_id"] not in self.annotations:
                raise InputError(self.json_path, f"annotations[id={annotation.get('id')}].image_id",
                                 "the id of an image in 'images'", annotation["image_id"])
            if annotation.get("iscrowd", 0):
                continue
            if annotation["category_id"] not in self.label_of_category_id:
                self.unmapped += 1
                continue
            self.annotations[annotation["image_id"]].append(annotation)

    def __len__(self) -> int:
        return len(self.images)

    def image_path(self, index: int) -> Path:
        return self.image_root / self.images[index]["file_name"]

    def __getitem__(self, index: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        info = self.images[index]
        path = self.image_path(index)
        rgb = read_rgb(path)
        height, width = int(info["height"]), int(info["width"])
        if rgb.shape[:2] != (height, width):
            raise InputError(self.json_path, f"images[id={info['id']}]", f"{path} of {width}x{height} px as the entry says",
                             f"{rgb.shape[1]}x{rgb.shape[0]}")
        boxes, labels, masks, areas = [], [], [], []
        for annotation in self.annotations[info["id"]]:
            x, y, w, h = (float(v) for v in annotation["bbox"])
            if w < self.min_box_px or h < self.min_box_px:
                continue
            try:
                mask = annotation_mask(annotation, height, width)
            except ValueError as error:
                raise InputError(self.json_path, f"annotations[id={annotation.get('id')}].segmentation",
                                 "a valid polygon list or RLE of the image's size", str(error)) from None
            boxes.append([x, y, x + w, y + h])
            labels.append(self.label_of_category_id[annotation["category_id"]])
            masks.append(mask)
            areas.append(float(annotation.get("area", mask.sum())))
        image = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float().div_(255.0)
        target = {
            "boxes": torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4),
            "labels": torch.tensor(labels, dtype=torch.int64),
            "masks": torch.from_numpy(np.stack(masks).astype(np.uint8)) if masks
            else torch.zeros((0, height, width), dtype=torch.uint8),
            "image_id": torch.tensor(int(info["id"]), dtype=torch.int64),
            "area": torch.tensor(areas, dtype=torch.float32),
            "iscrowd": torch.zeros(len(boxes), dtype=torch.int64),
        }
        return image, target


def collate(batch: Sequence[tuple[torch.Tensor, dict]]) -> tuple[list[torch.Tensor], list[dict]]:
    """Detection batches are lists (images differ in size)."""
    return [image for image, _ in batch], [target for _, target in batch]


def hflip(image: torch.Tensor, target: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """A (3, H, W) image and its target mirrored left-right (boxes x0 x1 swapped about the width)."""
    width = image.shape[-1]
    flipped = dict(target)
    boxes = target["boxes"].clone()
    boxes[:, [0, 2]] = width - target["boxes"][:, [2, 0]]
    flipped["boxes"] = boxes
    flipped["masks"] = target["masks"].flip(-1)
    return image.flip(-1), flipped


BACKBONES = ("resnet50", "resnet18")


@dataclass(frozen=True)
class FinetuneConfig:
    """Mask R-CNN fine-tuning and evaluation settings (torchvision's detection reference where noted)."""

    backbone: str = "resnet50"
    """FPN backbone, random weights: ``resnet50`` (the paper's R50-FPN, torchvision's ``maskrcnn_resnet50_fpn``) or
    ``resnet18`` (a CPU-sized one: about a third of the compute, the same heads)."""
    epochs: int = 10
    batch_size: int = 2
    lr: float = 0.0025
    """SGD learning rate: the reference's 0.02 for 16 images a batch, scaled to 2 (linear scaling rule)."""
    momentum: float = 0.9
    weight_decay: float = 1e-4
    """As torchvision's reference."""
    warmup_iterations: int = 100
    """Linear warm-up from 0.1 % of ``lr`` over this many iterations (the reference: 1000 at batch 16)."""
    clip_grad_norm: float = 10.0
    """Gradients are clipped to this total norm: random starting weights can blow up otherwise."""
    min_size_px: int = 480
    """Images are resized so their short side is this (torchvision's default 800; our frames are 480 high)."""
    max_size_px: int = 640
    """... and their long side at most this, px."""
    hflip_probability: float = 0.5
    """Training images are mirrored with this probability."""
    max_minutes: float = 60.0
    """Training stops after this many minutes (the evaluation still runs)."""
    max_iterations: int | None = None
    """Stop after this many optimiser steps in all (tests, quick checks)."""
    device: str = "auto"
    seed: int = 0
    score_threshold: float = 0.05
    """Detections scoring below this are not kept (torchvision's ``box_score_thresh``)."""
    mask_threshold: float = 0.5
    """Soft masks are cut at this probability for the segm results (torchvision's ``paste_masks``)."""
    detections_per_image: int = 100
    """At most this many detections per image (COCO's maxDets 100)."""
    rpn_batch_size_per_image: int = 256
    """Anchors sampled per image for the RPN loss (torchvision's default)."""
    box_batch_size_per_image: int = 512
    """Proposals sampled per image for the box/mask heads (torchvision's default; tests use fewer)."""
    rpn_proposals_train: int = 2000
    rpn_proposals_test: int = 1000
    """RPN proposals kept before and after NMS per image, training / inference (torchvision's defaults)."""

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "min_size_px", "max_size_px"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected at least 1, got {getattr(self, name)!r}")
        if self.lr <= 0:
            raise ValueError(f"lr: expected > 0, got {self.lr!r}")
        if self.backbone not in BACKBONES:
            raise ValueError(f"backbone: expected one of {BACKBONES}, got {self.backbone!r}")


def build_maskrcnn(num_classes: int, config: FinetuneConfig = FinetuneConfig()) -> torch.nn.Module:
    """A torchvision Mask R-CNN with ``config.backbone``'s FPN and ``num_classes`` (background included), random
    weights, no download."""
    from torchvision.models.detection import MaskRCNN, maskrcnn_resnet50_fpn
    from torchvision.models.detection.backbone_utils import resnet_fpn_backbone

    settings = dict(
        min_size=config.min_size_px, max_size=config.max_size_px, box_score_thresh=config.score_threshold,
        box_detections_per_img=config.detections_per_image, rpn_batch_size_per_image=config.rpn_batch_size_per_image,
        box_batch_size_per_image=config.box_batch_size_per_image,
        rpn_pre_nms_top_n_train=config.rpn_proposals_train, rpn_post_nms_top_n_train=config.rpn_proposals_train,
        rpn_pre_nms_top_n_test=config.rpn_proposals_test, rpn_post_nms_top_n_test=config.rpn_proposals_test)
    if config.backbone == "resnet50":
        return maskrcnn_resnet50_fpn(weights=None, weights_backbone=None, num_classes=num_classes, **settings)
    backbone = resnet_fpn_backbone(backbone_name=config.backbone, weights=None, trainable_layers=5)
    return MaskRCNN(backbone, num_classes=num_classes, **settings)


@dataclass(frozen=True)
class WeightsLoad:
    """What a partial load took from a weights file."""

    path: Path
    loaded: tuple[str, ...]
    """Tensors of the model set from the file (same name and shape)."""
    shape_mismatch: tuple[str, ...]
    """Named in both but shaped differently (e.g. COCO's 91-class heads): left at their fresh values."""
    missing: tuple[str, ...]
    """Tensors of the model the file lacks."""
    unused: tuple[str, ...]
    """Tensors of the file the model lacks."""

    def summary(self) -> str:
        total = len(self.loaded) + len(self.shape_mismatch) + len(self.missing)
        line = f"{self.path}: loaded {len(self.loaded)} of {total} tensors"
        if self.shape_mismatch:
            line += f"; {len(self.shape_mismatch)} of another shape left fresh ({', '.join(self.shape_mismatch[:4])}" + \
                    (", ..." if len(self.shape_mismatch) > 4 else "") + ")"
        if self.missing:
            line += f"; {len(self.missing)} not in the file"
        if self.unused:
            line += f"; {len(self.unused)} of the file unused"
        return line


def load_matching_weights(model: torch.nn.Module, path: str | Path) -> WeightsLoad:
    """Sets the tensors of ``model`` that a state_dict file holds under the same name and shape.

    Accepts a plain state_dict or a dict with it under ``model`` / ``state_dict`` (checkpoints);
    read with ``weights_only`` (no code runs). ``InputError`` when unreadable or nothing matches.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "a Mask R-CNN state_dict file (--weights)", "no such file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 - any unreadable file is the user's input problem
        raise InputError(path, None, "a torch state_dict file", f"unreadable ({type(error).__name__})") from None
    for key in ("model", "state_dict"):
        if isinstance(state, dict) and isinstance(state.get(key), dict):
            state = state[key]
    if not isinstance(state, dict):
        raise InputError(path, None, "a dict of tensors (a state_dict)", type(state).__name__)
    own = model.state_dict()
    loaded = tuple(k for k, v in state.items() if k in own and torch.is_tensor(v) and own[k].shape == v.shape)
    mismatch = tuple(k for k, v in state.items() if k in own and torch.is_tensor(v) and own[k].shape != v.shape)
    if not loaded:
        raise InputError(path, None, "a torchvision Mask R-CNN R50-FPN state_dict", "no tensor of matching name and shape")
    model.load_state_dict({k: state[k] for k in loaded}, strict=False)
    return WeightsLoad(path, loaded, mismatch, tuple(k for k in own if k not in state),
                       tuple(k for k in state if k not in own))


@dataclass(frozen=True)
class EpochRecord:
    """One epoch of training: mean losses, iterations, seconds."""

    epoch: int
    iterations: int
    loss: float
    losses: Mapping[str, float]
    seconds: float
    lr: float


@dataclass(frozen=True)
class FinetuneResult:
    """What ``finetune`` did."""

    history: tuple[EpochRecord, ...]
    iterations: int
    seconds: float
    stopped: str | None = None
    """Why training ended early (time limit, iteration limit), or None."""


class NonFiniteLoss(RuntimeError):
    """Training diverged (a NaN or infinite loss)."""


def finetune(model: torch.nn.Module, dataset: CocoMaskDataset, config: FinetuneConfig,
             progress: Callable[[EpochRecord], None] | None = None,
             step_progress: Callable[[int, int, float], None] | None = None) -> FinetuneResult:
    """Trains ``model`` on ``dataset``: SGD, linear warm-up then cosine decay, horizontal flips, seeded.

    ``progress(record)`` after each epoch, ``step_progress(iteration, total, loss)`` after each step.
    Raises ``NonFiniteLoss`` when the loss is not finite (lower ``lr``).
    """
    device = resolve_device(config.device)
    torch.manual_seed(config.seed)
    generator = torch.Generator().manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    loader = torch.utils.data.DataLoader(dataset, batch_size=config.batch_size, shuffle=True, collate_fn=collate,
                                         generator=generator, num_workers=0, drop_last=False)
    model.to(device).train()
    parameters = [p for p in model.parameters() if p.requires_grad]
    optimiser = torch.optim.SGD(parameters, lr=config.lr, momentum=config.momentum, weight_decay=config.weight_decay)
    total = config.epochs * len(loader)
    if config.max_iterations is not None:
        total = min(total, config.max_iterations)

    def lr_factor(step: int) -> float:
        if step < config.warmup_iterations:
            alpha = step / max(config.warmup_iterations, 1)
            return 0.001 * (1 - alpha) + alpha
        return 0.5 * (1 + math.cos(math.pi * min(step, total) / max(total, 1)))

    scheduler = torch.optim.lr_scheduler.LambdaLR(optimiser, lr_factor)
    start = time.perf_counter()
    history: list[EpochRecord] = []
    iteration, stopped = 0, None
    for epoch in range(1, config.epochs + 1):
        epoch_start = time.perf_counter()
        sums: dict[str, float] = {}
        steps = 0
        for images, targets in loader:
            if config.hflip_probability > 0:
                pairs = [hflip(i, t) if rng.uniform() < config.hflip_probability else (i, t) for i, t in zip(images, targets)]
                images, targets = [p[0] for p in pairs], [p[1] for p in pairs]
            images = [i.to(device) for i in images]
            targets = [{k: v.to(device) for k, v in t.items()} for t in targets]
            losses = model(images, targets)
            loss = sum(losses.values())
            value = float(loss.detach())
            if not math.isfinite(value):
                raise NonFiniteLoss(f"loss is {value} at iteration {iteration + 1} "
                                    f"({', '.join(f'{k} {float(v.detach()):.3g}' for k, v in losses.items())}); lower --lr")
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            if config.clip_grad_norm > 0:
                torch.nn.utils.clip_grad_norm_(parameters, config.clip_grad_norm)
            optimiser.step()
            scheduler.step()
            iteration += 1
            steps += 1
            for k, v in losses.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
            sums["loss"] = sums.get("loss", 0.0) + value
            if step_progress:
                step_progress(iteration, total, value)
            if config.max_iterations is not None and iteration >= config.max_iterations:
                stopped = f"iteration limit ({config.max_iterations})"
                break
            if time.perf_counter() - start > config.max_minutes * 60:
                stopped = f"time limit ({config.max_minutes} min)"
                break
        if steps:
            record = EpochRecord(epoch, steps, sums.pop("loss") / steps, {k: v / steps for k, v in sums.items()},
                                 time.perf_counter() - epoch_start, float(optimiser.param_groups[0]["lr"]))
            history.append(record)
            if progress:
                progress(record)
        if stopped:
            break
    return FinetuneResult(tuple(history), iteration, time.perf_counter() - start, stopped)


@torch.inference_mode()
def predict(model: torch.nn.Module, dataset: CocoMaskDataset, config: FinetuneConfig,
            progress: Callable[[int], None] | None = None) -> list[dict]:
    """COCO result dicts (bbox xywh, RLE segmentation with str counts, score) of ``model`` on ``dataset``.

    Labels map back to the dataset file's category ids by name; labels the file lacks are dropped.
    """
    device = resolve_device(config.device)
    model.to(device).eval()
    results = []
    for start in range(0, len(dataset), config.batch_size):
        indices = range(start, min(start + config.batch_size, len(dataset)))
        images = [dataset[i][0].to(device) for i in indices]
        outputs = model(images)
        for index, output in zip(indices, outputs):
            image_id = int(dataset.images[index]["id"])
            masks = (output["masks"][:, 0] > config.mask_threshold).cpu().numpy()
            for box, label, score, mask in zip(output["boxes"].cpu().numpy(), output["labels"].cpu().numpy(),
                                               output["scores"].cpu().numpy(), masks):
                category = dataset.category_id_of_label.get(int(label))
                if category is None:
                    continue
                x0, y0, x1, y1 = (float(v) for v in box)
                results.append({"image_id": image_id, "category_id": int(category), "bbox": [x0, y0, x1 - x0, y1 - y0],
                                "score": float(score), "segmentation": rle_encode(mask)})
            if progress:
                progress(1)
    return results


@dataclass(frozen=True)
class Evaluation:
    """COCO AP of a model on a test set: ``bbox`` and ``segm`` stats (``coco.COCO_STATS`` -> value)."""

    bbox: Mapping[str, float]
    segm: Mapping[str, float]
    images: int
    detections: int
    categories: tuple[str, ...]
    """Test categories evaluated: those the model knows (by name) and the test set annotates."""
    unknown_categories: tuple[str, ...] = field(default=())
    """Test categories the model has no class for (not evaluated)."""


def evaluate_model(model: torch.nn.Module, test_json: str | Path, classes: Sequence[str], config: FinetuneConfig,
                   image_root: str | Path | None = None, progress: Callable[[int], None] | None = None) -> Evaluation:
    """Box and mask AP (pycocotools COCOeval) of ``model`` (labels 1.. = ``classes``) on the COCO file ``test_json``."""
    dataset = CocoMaskDataset(test_json, categories=classes, image_root=image_root)
    results = predict(model, dataset, config, progress)
    gt = load_coco(dataset.data)
    annotated = {a["category_id"] for a in dataset.data["annotations"]}
    names = {c["id"]: c["name"] for c in dataset.data["categories"]}
    evaluated = sorted(cid for cid in annotated if cid in dataset.label_of_category_id)
    unknown = tuple(sorted(names[cid] for cid in annotated if cid not in dataset.label_of_category_id))
    if not evaluated:
        raise InputError(test_json, "categories", f"categories named as the model's classes ({', '.join(classes)})",
                         ", ".join(sorted(names[c] for c in annotated)) or "no annotations")
    return Evaluation(coco_eval(gt, results, "bbox", evaluated), coco_eval(gt, results, "segm", evaluated),
                      len(dataset), len(results), tuple(names[c] for c in evaluated), unknown)
