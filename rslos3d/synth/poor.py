"""Sweeps made poor on purpose: a copy of a synthetic dataset whose chosen sweeps lose what labelling needs (depth
on the object, views), to check that the predicted IoU (``rslos3d.quality``) and its reasons to record again notice,
and that leaving their frames out helps a detector (``scripts/downstream.py --make-poor``)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import cv2
import numpy as np

from ..contract import LABEL_OBJECT
from ..errors import InputError
from ..imageio import read_depth_raw, read_json, read_label, write_json_atomic, write_png
from ..sweep import find_sweeps

POOR_KINDS = ("holes", "few")
"""The degradations of a sweep: ``holes`` (depth readings removed on most of the object: blobs of ``HOLE_SHARE`` of
its pixels in gt), ``few`` (only ``FEW_VIEWS`` frames kept, spread over the sweep)."""
HOLE_SHARE = 0.7
"""Share of each frame's object pixels (gt's) whose depth reading ``holes`` removes."""
HOLE_BLOB_SIGMA_PX = 4.0
"""The holes are blobs: uniform noise blurred by a Gaussian of this sigma (px), its lowest ``HOLE_SHARE`` removed."""
FEW_VIEWS = 4
"""Frames ``few`` keeps."""


def make_poor(dataset: Path, target: Path, poor: dict[str, str], seed: int = 0) -> None:
    """A copy of ``dataset`` in ``target`` (files hard-linked where unchanged) whose sweeps in ``poor`` (name -> one
    of ``POOR_KINDS``) are made poor on purpose: ``holes`` removes the depth readings of ``HOLE_SHARE`` of each
    frame's object pixels (gt's) in blobs, ``few`` keeps ``FEW_VIEWS`` frames."""
    if target.exists():
        shutil.rmtree(target)
    shutil.copytree(dataset, target, copy_function=os.link)
    sweeps = {s.name: s for s in find_sweeps([target])}
    rng = np.random.default_rng(seed)
    for name, kind in poor.items():
        if name not in sweeps or kind not in POOR_KINDS:
            raise InputError(target, f"poor.{name}",
                             f"a sweep of the dataset ({', '.join(sorted(sweeps))}) = {' or '.join(POOR_KINDS)}",
                             f"{name}={kind}")
        sweep = sweeps[name]
        if kind == "few":
            document = read_json(sweep.root / "sweep.json")
            keep = np.linspace(0, len(document["frames"]) - 1, FEW_VIEWS).round().astype(int)
            document["frames"] = [document["frames"][i] for i in sorted(set(keep))]
            write_json_atomic(sweep.root / "sweep.json", document)  # a new file renamed over the link: the source stays
            continue
        for frame in sweep.frames:
            depth = read_depth_raw(sweep.depth_path(frame.id))
            on_object = read_label(sweep.gt_path(frame.id)) == LABEL_OBJECT
            noise = cv2.GaussianBlur(rng.random(depth.shape).astype(np.float32), (0, 0), HOLE_BLOB_SIGMA_PX)
            blobs = on_object & (noise <= np.quantile(noise[on_object], HOLE_SHARE)) if on_object.any() else on_object
            depth[blobs] = 0
            write_png(sweep.depth_path(frame.id), depth)
