"""SRN models and their checkpoint: a compact fully-convolutional network (default) or Mask R-CNN R50-FPN.

Both map an RGB image to a robot mask. The compact FCN (pure torch, about 0.3 M parameters) runs at
a reduced input size (default 320x240 for 640x480 images) and its logits are upsampled to the
image; Mask R-CNN (the paper's SRN, torchvision, random or user-given weights, never downloaded)
runs on the full image and the highest-scoring robot instance is the arm.

One checkpoint format (``rslos3d.srn/1``, a ``torch.save`` dict readable with ``weights_only``)
holds the weights, the model kind, the network input size, the image size it was trained for,
the class names and the training configuration.
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..errors import InputError
from ..imageio import write_bytes_atomic

SRN_FORMAT = "rslos3d.srn/1"
MODEL_KINDS = ("fcn", "maskrcnn")
CLASSES = ("background", "robot")
IMAGE_MEAN = (0.485, 0.456, 0.406)
IMAGE_STD = (0.229, 0.224, 0.225)


def _block(c_in: int, c_out: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, padding=dilation, dilation=dilation, bias=False),
                         nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class CompactFCN(nn.Module):
    """A small encoder-decoder: four stride-2 stages (the last dilated for context), additive skips.

    The decoder adds 1x1-projected coarse features to each finer stage (as a feature pyramid
    does) and refines with one 3x3 convolution, so most of the work runs at 1/8 and 1/16 of
    the input. Input (B, 3, H, W) normalised RGB, H and W multiples of 16; output (B, 1, H, W)
    robot logits.
    """

    def __init__(self, width: int = 16):
        super().__init__()
        w = width
        self.enc1 = _block(3, w, 2)
        self.enc2 = nn.Sequential(_block(w, 2 * w, 2), _block(2 * w, 2 * w))
        self.enc3 = nn.Sequential(_block(2 * w, 4 * w, 2), _block(4 * w, 4 * w))
        self.enc4 = nn.Sequential(_block(4 * w, 6 * w, 2), _block(6 * w, 6 * w, dilation=2),
                                  _block(6 * w, 6 * w, dilation=4))
        self.lat3 = nn.Conv2d(6 * w, 4 * w, 1)
        self.dec3 = _block(4 * w, 4 * w)
        self.lat2 = nn.Conv2d(4 * w, 2 * w, 1)
        self.dec2 = _block(2 * w, 2 * w)
        self.lat1 = nn.Conv2d(2 * w, w, 1)
        self.dec1 = _block(w, w)
        self.head = nn.Conv2d(w, 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        e1 = self.enc1(x)
        e2 = self.enc2(e1)
        e3 = self.enc3(e2)
        e4 = self.enc4(e3)
        up = lambda a, b: F.interpolate(a, size=b.shape[-2:], mode="bilinear", align_corners=False)  # noqa: E731
        d3 = self.dec3(up(self.lat3(e4), e3) + e3)
        d2 = self.dec2(up(self.lat2(d3), e2) + e2)
        d1 = self.dec1(up(self.lat1(d2), e1) + e1)
        return F.interpolate(self.head(d1), size=x.shape[-2:], mode="bilinear", align_corners=False)


def build_model(kind: str, input_size: tuple[int, int], fcn_width: int = 16,
                weights_path: Path | None = None) -> nn.Module:
    """A fresh model of ``kind``; for Mask R-CNN optionally initialised from a user's weights file.

    ``input_size`` is the network's (width, height): the FCN's input, Mask R-CNN's resize target.
    ``weights_path``: a torchvision Mask R-CNN ``state_dict`` (e.g. COCO-pretrained, saved by the
    user); heads whose shape differs (COCO's 91 classes) are left at their fresh initialisation.
    """
    if kind == "fcn":
        width, height = input_size
        if width % 16 or height % 16:
            raise ValueError(f"fcn input size: expected multiples of 16, got {width}x{height}")
        return CompactFCN(fcn_width)
    if kind == "maskrcnn":
        from torchvision.models.detection import maskrcnn_resnet50_fpn

        side = min(input_size)
        model = maskrcnn_resnet50_fpn(weights=None, weights_backbone=None, num_classes=len(CLASSES),
                                      min_size=side, max_size=max(input_size))
        if weights_path is not None:
            state = _read_state(weights_path)
            own = model.state_dict()
            compatible = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
            if not compatible:
                raise InputError(weights_path, None, "a torchvision Mask R-CNN R50-FPN state_dict",
                                 "no matching weights")
            model.load_state_dict(compatible, strict=False)
        return model
    raise ValueError(f"model kind: expected one of {MODEL_KINDS}, got {kind!r}")


def _read_state(path: Path) -> Mapping[str, torch.Tensor]:
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 - any unreadable file is the user's input problem
        raise InputError(path, None, "a torch state_dict file", f"unreadable ({type(error).__name__})") from None
    if isinstance(state, dict) and "model" in state and isinstance(state["model"], dict):
        state = state["model"]
    if not isinstance(state, dict):
        raise InputError(path, None, "a dict of tensors", type(state).__name__)
    return state


@dataclass(frozen=True, eq=False)
class Checkpoint:
    """A trained SRN: weights and everything needed to run it."""

    kind: str
    input_size: tuple[int, int]
    """Network input (width, height), px."""
    image_size: tuple[int, int]
    """Size (width, height) of the camera images it was trained on, px."""
    classes: tuple[str, ...]
    state_dict: Mapping[str, torch.Tensor]
    train_config: Mapping[str, object]
    epoch: int
    val_iou: float
    source: Path | None = None

    def build(self) -> nn.Module:
        model = build_model(self.kind, self.input_size, int(self.train_config.get("fcn_width", 16)))
        model.load_state_dict(self.state_dict)
        return model.eval()


def save_checkpoint(path: str | Path, checkpoint: Checkpoint, extra: Mapping[str, object] | None = None) -> None:
    """Writes ``checkpoint`` atomically (temporary file, then rename); ``extra`` adds resume state."""
    payload = {
        "format": SRN_FORMAT, "kind": checkpoint.kind, "input_size": list(checkpoint.input_size),
        "image_size": list(checkpoint.image_size), "classes": list(checkpoint.classes),
        "train_config": json.dumps(dict(checkpoint.train_config)), "epoch": checkpoint.epoch,
        "val_iou": float(checkpoint.val_iou), "state_dict": dict(checkpoint.state_dict), **(extra or {}),
    }
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    write_bytes_atomic(path, buffer.getvalue())


def read_checkpoint(path: str | Path, data: bytes | None = None) -> tuple[Checkpoint, dict]:
    """The checkpoint at ``path`` (or in ``data``, the bytes of that file, as a worker on another node gets them) and
    the rest of its payload (resume state); ``InputError`` if it is not one."""
    path = Path(path)
    if data is None and not path.is_file():
        raise InputError(path, None, "an SRN checkpoint file (train_srn --out)", "no such file")
    try:
        payload = torch.load(path if data is None else io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001
        raise InputError(path, None, f"an SRN checkpoint ({SRN_FORMAT})",
                         f"unreadable ({type(error).__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != SRN_FORMAT:
        got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise InputError(path, "format", SRN_FORMAT, got)
    for key in ("kind", "input_size", "image_size", "classes", "state_dict", "train_config"):
        if key not in payload:
            raise InputError(path, key, "present in an SRN checkpoint", "missing")
    if payload["kind"] not in MODEL_KINDS:
        raise InputError(path, "kind", f"one of {MODEL_KINDS}", payload["kind"])
    checkpoint = Checkpoint(payload["kind"], tuple(payload["input_size"]), tuple(payload["image_size"]),
                            tuple(payload["classes"]), payload["state_dict"], json.loads(payload["train_config"]),
                            int(payload.get("epoch", 0)), float(payload.get("val_iou", float("nan"))), path)
    rest = {k: v for k, v in payload.items() if k not in ("state_dict",)}
    return checkpoint, rest


def check_compatible(checkpoint: Checkpoint, image_size: tuple[int, int], source: Path | None) -> None:
    """``InputError`` unless ``checkpoint`` segments robot vs background in images of ``image_size``."""
    if tuple(checkpoint.classes) != CLASSES:
        raise InputError(checkpoint.source, "classes", f"{len(CLASSES)} classes {list(CLASSES)}",
                         f"{len(checkpoint.classes)} classes {list(checkpoint.classes)}")
    if tuple(checkpoint.image_size) != tuple(image_size):
        raise InputError(checkpoint.source, "image_size",
                         f"the size of the sweep's images {image_size[0]}x{image_size[1]} ({source})",
                         f"{checkpoint.image_size[0]}x{checkpoint.image_size[1]}")


def to_input(rgb: np.ndarray | torch.Tensor) -> torch.Tensor:
    """(B, H, W, 3) or (H, W, 3) uint8 RGB → (B, 3, H, W) float normalised as the networks expect."""
    x = torch.as_tensor(rgb)
    if x.ndim == 3:
        x = x[None]
    x = x.permute(0, 3, 1, 2).float().div_(255.0)
    mean = torch.tensor(IMAGE_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGE_STD).view(1, 3, 1, 1)
    return (x - mean) / std


MASKRCNN_SCORE_THRESHOLD = 0.5
"""Mask R-CNN robot instances scoring below this are ignored (torchvision's usual display threshold)."""
MASKRCNN_MASK_THRESHOLD = 0.5
"""Mask R-CNN's soft masks are cut at this probability."""


def image_tensor(rgb: np.ndarray, device: torch.device | str = "cpu") -> torch.Tensor:
    """(H, W, 3) uint8 RGB → (3, H, W) float in [0, 1], as torchvision's detection models take it."""
    return torch.as_tensor(np.ascontiguousarray(rgb)).permute(2, 0, 1).float().div(255.0).to(device)


def robot_instance_mask(result: Mapping[str, torch.Tensor], shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool mask of Mask R-CNN's highest-scoring robot instance (score >= threshold); empty if none."""
    keep = (result["labels"] == CLASSES.index("robot")) & (result["scores"] >= MASKRCNN_SCORE_THRESHOLD)
    if not bool(keep.any()):
        return np.zeros(shape, bool)
    best = int(torch.argmax(torch.where(keep, result["scores"], torch.zeros_like(result["scores"]))))
    return (result["masks"][best, 0] > MASKRCNN_MASK_THRESHOLD).cpu().numpy()


class ArmSegmenter:
    """Runs a checkpoint on full-size RGB frames: ``segmenter(rgb)`` → (H, W) bool robot mask.

    Raises ``InputError`` when the checkpoint's weights do not fit its model (another width or
    torchvision version).
    """

    def __init__(self, checkpoint: Checkpoint, device: str = "cpu"):
        self.checkpoint = checkpoint
        self.device = torch.device(device)
        try:
            self.model = checkpoint.build().to(self.device)
        except (RuntimeError, KeyError, ValueError) as error:
            first = str(error).strip().splitlines()[0][:200]
            raise InputError(checkpoint.source, "state_dict", f"weights of a {checkpoint.kind} SRN", first) from None

    @torch.inference_mode()
    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        import cv2

        height, width = rgb.shape[:2]
        if self.checkpoint.kind == "fcn":
            small = cv2.resize(rgb, self.checkpoint.input_size, interpolation=cv2.INTER_AREA)
            logits = self.model(to_input(small).to(self.device))
            logits = F.interpolate(logits, size=(height, width), mode="bilinear", align_corners=False)
            return (logits[0, 0] > 0).cpu().numpy()
        result = self.model([image_tensor(rgb, self.device)])[0]
        return robot_instance_mask(result, (height, width))
