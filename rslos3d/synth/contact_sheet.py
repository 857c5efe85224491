"""A contact sheet PNG of a dataset: RGB | depth (colour-mapped) | ground truth over RGB, a row per frame."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..imageio import write_png
from ..sweep import read_dataset
from ..visualize import colorize_depth, overlay_labels


def write_contact_sheet(dataset: Path, path: Path, per_sweep: int = 2, tile_width: int = 320) -> Path:
    """Writes ``path``: ``per_sweep`` frames of every sweep (first and middle), three tiles a row."""
    rows = []
    for sweep in read_dataset(dataset).sweeps:
        picks = sorted({0, len(sweep.frames) // 2})[:per_sweep]
        for index in picks:
            frame = sweep.load(sweep.frames[index])
            tiles = [frame.rgb, colorize_depth(frame.depth_m)]
            if frame.gt is not None:
                tiles.append(overlay_labels(frame.rgb, frame.gt))
            height = round(frame.rgb.shape[0] * tile_width / frame.rgb.shape[1])
            tiles = [cv2.resize(t, (tile_width, height), interpolation=cv2.INTER_AREA) for t in tiles]
            row = np.concatenate(tiles, axis=1)
            cv2.putText(row, f"{sweep.name}/{frame.record.id}", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255),
                        2)
            cv2.putText(row, f"{sweep.name}/{frame.record.id}", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
            rows.append(row)
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 2), (0, width - r.shape[1]), (0, 0))) for r in rows]
    write_png(path, np.concatenate(rows, axis=0))
    return path
