"""Mask R-CNN R50-FPN on COCO exports: a dataset class, partial weight loading, fine-tuning, COCO AP.

``CocoMaskDataset`` turns a COCO instances JSON (``export_coco``'s, or the synth scenes') into
what torchvision's detection models take: a (3, H, W) float image in [0, 1] and a target dict
of ``boxes`` (N, 4) float32 x0 y0 x1 y1 px, ``labels`` (N,) int64, ``masks`` (N, H, W) uint8.
Classes are mapped by category *name* (``categories``), never by id, so an export and a test
set written apart agree. Masks are decoded by ``coco_masks.annotation_mask`` (warning-free).

Weights come only from a file the user gives (a state_dict); tensors whose name and shape
match are loaded and the rest reported. Nothing is ever downloaded.
"""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torchvision.models.detection.transform import GeneralizedRCNNTransform, _resize_image_and_masks, resize_boxes

from .coco_eval import coco_eval, load_coco
from .coco_masks import annotation_mask, rle_encode
from .copy_paste import CopyPasteConfig, Instance, cut_instances, training_sample
from .errors import ConfigError, InputError, check_choice, check_number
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

    def sample(self, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Image ``index`` as arrays: rgb (H, W, 3) uint8, masks (N, H, W) bool, labels (N,) int64, boxes (N, 4)
        float32 x0 y0 x1 y1 px (the annotations' ``bbox``), areas (N,) float32."""
        info = self.images[index]
        path = self.image_path(index)
        rgb = read_rgb(path)
        height, width = int(info["height"]), int(info["width"])
        if rgb.shape[:2] != (height, width):
            raise InputError(self.json_path, f"images[id={info['id']}]",
                             f"{path} of {width}x{height} px as the entry says",
                             f"{rgb.shape[1]}x{rgb.shape[0]}")
        labels, masks, boxes, areas = [], [], [], []
        for annotation in self.annotations[info["id"]]:
            x, y, w, h = (float(v) for v in annotation["bbox"])
            if w < self.min_box_px or h < self.min_box_px:
                continue
            try:
                mask = annotation_mask(annotation, height, width)
            except ValueError as error:
                raise InputError(self.json_path, f"annotations[id={annotation.get('id')}].segmentation",
                                 "a valid polygon list or RLE of the image's size", str(error)) from None
            labels.append(self.label_of_category_id[annotation["category_id"]])
            masks.append(mask.astype(bool))
            boxes.append([x, y, x + w, y + h])
            areas.append(float(annotation.get("area", mask.sum())))
        masks_array = np.stack(masks) if masks else np.zeros((0, height, width), bool)
        return (rgb, masks_array, np.asarray(labels, np.int64), np.asarray(boxes, np.float32).reshape(-1, 4),
                np.asarray(areas, np.float32))

    def __getitem__(self, index: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        rgb, masks, labels, boxes, areas = self.sample(index)
        return to_sample(rgb, masks, labels, boxes, int(self.images[index]["id"]), areas)


def to_sample(rgb: np.ndarray, masks: np.ndarray, labels: np.ndarray, boxes: np.ndarray, image_id: int,
              areas: np.ndarray | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Arrays (rgb (H, W, 3) uint8, masks (N, H, W), labels (N,), boxes (N, 4) x0 y0 x1 y1 px) as a torchvision
    detection sample: a (3, H, W) float image in [0, 1] and its target dict."""
    height, width = rgb.shape[:2]
    image = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float().div_(255.0)
    if areas is None:
        areas = masks.sum(axis=(1, 2))
    target = {
        "boxes": torch.as_tensor(boxes, dtype=torch.float32).reshape(-1, 4),
        "labels": torch.as_tensor(labels, dtype=torch.int64),
        "masks": torch.from_numpy(np.ascontiguousarray(masks).astype(np.uint8)).reshape(-1, height, width),
        "image_id": torch.tensor(image_id, dtype=torch.int64),
        "area": torch.as_tensor(areas, dtype=torch.float32),
        "iscrowd": torch.zeros(len(labels), dtype=torch.int64),
    }
    return image, target


class CopyPasteDataset(torch.utils.data.Dataset):
    """``dataset``'s samples cropped and with instances of other frames pasted in (``copy_paste.training_sample``).

    The instance bank (every instance of ``dataset`` cut out with its mask) is built once; draws are seeded.
    """

    def __init__(self, dataset: CocoMaskDataset, config: CopyPasteConfig, seed: int = 0):
        self.dataset, self.config = dataset, config
        self.rng = np.random.default_rng(seed)
        self.bank: list[Instance] = []
        if config.paste_max:
            for index in range(len(dataset)):
                rgb, masks, labels, _, _ = dataset.sample(index)
                self.bank += cut_instances(rgb, masks, labels)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        rgb, masks, labels, _, _ = self.dataset.sample(index)
        rgb, masks, labels, boxes = training_sample(rgb, masks, labels, self.bank, self.config, self.rng)
        return to_sample(rgb, masks, labels, boxes, int(self.dataset.images[index]["id"]))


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
OPTIMIZERS = ("sgd", "adamw")
NORMS = ("auto", "frozen-bn", "group", "batch")
GROUPNORM_GROUPS = 32
"""GroupNorm groups (Wu and He 2018: 32 throughout)."""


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
    optimizer: str = "sgd"
    """``sgd`` (with ``momentum``: torchvision's reference, for fine-tuning) or ``adamw`` (what trains a detector from
    random weights fastest in a short schedule: Carion et al. 2020, DETR; Li et al. 2022, ViTDet)."""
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
    norm: str = "auto"
    """Backbone normalisation: ``frozen-bn`` (frozen batch norm, for starting from ``--weights``: torchvision's choice
    for trained backbones), ``group`` (GroupNorm, 32 groups: what trains a detector from random weights, He et al.
    2019, "Rethinking ImageNet Pre-training"), ``batch`` (trainable batch norm, torchvision's untrained default);
    ``auto``: ``frozen-bn`` when weights are given, else ``group``."""
    image_scale: float | None = None
    """Every image (training crop or test frame) is scaled by this one factor before the network (objects keep one
    size in crops and in full frames); None: torchvision's sizing by ``min_size_px`` / ``max_size_px``."""
    fpn_channels: int = 256
    """FPN, RPN and mask-head channels (torchvision's 256; fewer make a CPU-sized model)."""
    box_head_dim: int = 1024
    """Width of the box head's two fully connected layers (torchvision's 1024)."""
    augment: CopyPasteConfig = field(default_factory=CopyPasteConfig)
    """Training crops and copy-paste (``copy_paste``); the default does neither."""
    anchor_sizes_px: tuple[int, ...] = (32, 64, 128, 256, 512)
    """RPN anchor side per FPN level, px of the resized image (torchvision's default, made for COCO at 800 px; a
    small input wants them scaled with it so the smallest objects still meet an anchor)."""

    def __post_init__(self) -> None:
        check_choice(self, "backbone", self.backbone, BACKBONES)
        for name in ("epochs", "batch_size", "min_size_px", "max_size_px"):
            check_number(self, name, getattr(self, name), 1, integer=True)
        check_number(self, "lr", self.lr, 0, low_open=True)
        check_choice(self, "optimizer", self.optimizer, OPTIMIZERS)
        check_choice(self, "norm", self.norm, NORMS)
        if self.image_scale is not None:  # None: torchvision's sizing
            check_number(self, "image_scale", self.image_scale, 0, 4, low_open=True)
        for name in ("fpn_channels", "box_head_dim"):
            check_number(self, name, getattr(self, name), 8, integer=True)
        if self.norm in ("group", "auto") and self.fpn_channels % GROUPNORM_GROUPS:  # a relation of two fields
            raise ConfigError(self, "fpn_channels", f"an integer multiple of {GROUPNORM_GROUPS} with norm "
                              f"{self.norm!r} (GroupNorm's groups)", self.fpn_channels)
        # one size per FPN level: no field check takes a sequence, so by hand (NaN, inf and bools refused as
        # check_number refuses them)
        try:
            sizes = tuple(self.anchor_sizes_px)
        except TypeError:  # not a sequence
            sizes = ()
        if not (len(sizes) == 5 and all(isinstance(a, numbers.Real) and not isinstance(a, bool) and math.isfinite(a)
                                        and a > 0 for a in sizes)):
            raise ConfigError(self, "anchor_sizes_px", "5 finite numbers > 0 (one per FPN level)",
                              self.anchor_sizes_px)

    def with_weights(self, weights_given: bool) -> FinetuneConfig:
        """``norm`` resolved: ``auto`` becomes ``frozen-bn`` with starting weights, ``group`` without."""
        if self.norm != "auto":
            return self
        return replace(self, norm="frozen-bn" if weights_given else "group")


def build_maskrcnn(num_classes: int, config: FinetuneConfig = FinetuneConfig()) -> torch.nn.Module:
    """A torchvision Mask R-CNN with ``config.backbone``'s FPN and ``num_classes`` (background included), random
    weights, no download; backbone normalisation ``config.norm`` (``auto`` taken as ``group``: resolve it with
    ``FinetuneConfig.with_weights`` first when weights will be loaded). With frozen batch norm the first two ResNet
    stages stay frozen too (torchvision's 3 trainable layers for a trained backbone), otherwise all five train."""
    from functools import partial

    from torchvision.models import resnet
    from torchvision.models.detection import MaskRCNN
    from torchvision.models.detection.anchor_utils import AnchorGenerator
    from torchvision.models.detection.backbone_utils import BackboneWithFPN
    from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
    from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
    from torchvision.ops import misc as misc_nn_ops
    from torchvision.ops.feature_pyramid_network import LastLevelMaxPool

    norm = "group" if config.norm == "auto" else config.norm
    group_norm = partial(torch.nn.GroupNorm, GROUPNORM_GROUPS)
    norm_layer = {"frozen-bn": misc_nn_ops.FrozenBatchNorm2d, "batch": torch.nn.BatchNorm2d, "group": group_norm}[norm]
    body = getattr(resnet, config.backbone)(weights=None, norm_layer=norm_layer)
    trainable = ["layer4", "layer3", "layer2", "layer1", "conv1", "bn1"][:3 if norm == "frozen-bn" else 6]
    for name, parameter in body.named_parameters():
        if all(not name.startswith(layer) for layer in trainable):
            parameter.requires_grad_(False)
    width = body.inplanes // 8  # layer1's output channels (64 for ResNet-18, 256 for ResNet-50)
    channels = config.fpn_channels
    backbone = BackboneWithFPN(body, {"layer1": "0", "layer2": "1", "layer3": "2", "layer4": "3"},
                               [width, width * 2, width * 4, width * 8], channels, extra_blocks=LastLevelMaxPool(),
                               norm_layer=group_norm if norm == "group" else None)
    anchors = AnchorGenerator(tuple((size,) for size in config.anchor_sizes_px), ((0.5, 1.0, 2.0),) * 5)
    heads = {}
    if (channels, config.box_head_dim) != (256, 1024):  # torchvision's own heads otherwise (same tensor names)
        heads = dict(box_head=TwoMLPHead(channels * 7 * 7, config.box_head_dim),
                     box_predictor=FastRCNNPredictor(config.box_head_dim, num_classes),
                     mask_head=MaskRCNNHeads(channels, (channels,) * 4, 1),
                     mask_predictor=MaskRCNNPredictor(channels, channels, num_classes))
    model = MaskRCNN(
        backbone, num_classes=None if heads else num_classes, rpn_anchor_generator=anchors, **heads,
        min_size=config.min_size_px, max_size=config.max_size_px, box_score_thresh=config.score_threshold,
        box_detections_per_img=config.detections_per_image, rpn_batch_size_per_image=config.rpn_batch_size_per_image,
        box_batch_size_per_image=config.box_batch_size_per_image,
        rpn_pre_nms_top_n_train=config.rpn_proposals_train, rpn_post_nms_top_n_train=config.rpn_proposals_train,
        rpn_pre_nms_top_n_test=config.rpn_proposals_test, rpn_post_nms_top_n_test=config.rpn_proposals_test)
    if config.image_scale is not None:
        model.transform = FixedScaleTransform(config.image_scale, model.transform.image_mean, model.transform.image_std)
    return model


class FixedScaleTransform(GeneralizedRCNNTransform):
    """torchvision's detection transform (normalise, batch) with every image scaled by one factor, in training and
    inference, instead of to a short side: a training crop and a full test frame show an object at one size.
    Postprocessing maps the detections back to the input's pixels, as torchvision's does."""

    def __init__(self, scale: float, image_mean: list[float], image_std: list[float]):
        super().__init__(min_size=1, max_size=1, image_mean=image_mean, image_std=image_std)
        self.scale = scale

    def resize(self, image: torch.Tensor, target: dict[str, torch.Tensor] | None = None):
        height, width = image.shape[-2:]
        if self.scale == 1.0:
            return image, target
        size = (max(1, round(width * self.scale)), max(1, round(height * self.scale)))
        image, target = _resize_image_and_masks(image, 1, 1, target, fixed_size=size)
        if target is not None:
            target["boxes"] = resize_boxes(target["boxes"], (height, width), image.shape[-2:])
        return image, target


PRESETS: dict[str, FinetuneConfig] = {
    "cpu": FinetuneConfig(
        backbone="resnet18", norm="group", fpn_channels=64, box_head_dim=256, image_scale=0.5,
        anchor_sizes_px=(8, 16, 32, 64, 128), epochs=14, batch_size=4, optimizer="adamw", lr=1e-3, weight_decay=0.05,
        warmup_iterations=50, augment=CopyPasteConfig(crop_px=192, paste_max=3),
        rpn_batch_size_per_image=128, box_batch_size_per_image=128, rpn_proposals_train=600, rpn_proposals_test=300),
    "paper": FinetuneConfig(backbone="resnet50", image_scale=1.0, epochs=10, batch_size=2, lr=0.0025),
}
"""Schedules of the downstream experiment. ``cpu``: a detector that learns from random weights in about six
minutes on two cores: ResNet-18 FPN with GroupNorm, 64 FPN channels and a 256-wide box head, frames at half
size (anchors scaled alike: torchvision's 32-512 px are for 800-px COCO images; the scenes' objects are 12-60 px
at this size), 192-px training crops with up to 3 pasted instances, AdamW 1e-3 (weight decay 0.05), 14 epochs
(chosen on the ground-truth labels of the 12-YCB set, never on rslos3d's). ``paper``: the paper's R50-FPN at the
frames' 640x480 (frozen batch norm with ``--weights``), torchvision's SGD schedule scaled to 2 images a batch."""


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
            line += (f"; {len(self.shape_mismatch)} of another shape left fresh "
                     f"({', '.join(self.shape_mismatch[:4])}") + \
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
        raise InputError(path, None, "a torchvision Mask R-CNN R50-FPN state_dict",
                         "no tensor of matching name and shape")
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
    """Trains ``model`` on ``dataset``: SGD or AdamW (``config.optimizer``), linear warm-up then cosine decay,
    horizontal flips, crops and copy-paste when ``config.augment`` asks, seeded.

    ``progress(record)`` after each epoch, ``step_progress(iteration, total, loss)`` after each step.
    Raises ``NonFiniteLoss`` when the loss is not finite (lower ``lr``).
    """
    device = resolve_device(config.device)
    torch.manual_seed(config.seed)
    generator = torch.Generator().manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    source = CopyPasteDataset(dataset, config.augment, config.seed) if config.augment.active else dataset
    loader = torch.utils.data.DataLoader(source, batch_size=config.batch_size, shuffle=True, collate_fn=collate,
                                         generator=generator, num_workers=0, drop_last=False)
    model.to(device).train()
    parameters = [p for p in model.parameters() if p.requires_grad]
    if config.optimizer == "adamw":
        optimiser = torch.optim.AdamW(parameters, lr=config.lr, weight_decay=config.weight_decay)
    else:
        optimiser = torch.optim.SGD(parameters, lr=config.lr, momentum=config.momentum,
                                    weight_decay=config.weight_decay)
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
                pairs = [hflip(i, t) if rng.uniform() < config.hflip_probability else (i, t)
                         for i, t in zip(images, targets)]
                images, targets = [p[0] for p in pairs], [p[1] for p in pairs]
            images = [i.to(device) for i in images]
            targets = [{k: v.to(device) for k, v in t.items()} for t in targets]
            losses = model(images, targets)
            loss = sum(losses.values())
            value = float(loss.detach())
            if not math.isfinite(value):
                raise NonFiniteLoss(f"loss is {value} at iteration {iteration + 1} "
                                    f"({', '.join(f'{k} {float(v.detach()):.3g}' for k, v in losses.items())}); lower "
                                    "--lr")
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
    """COCO AP of a model on a test set: ``bbox`` and ``segm`` stats (``coco_eval.COCO_STATS`` -> value)."""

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
