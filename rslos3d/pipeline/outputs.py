"""The outputs a run makes from its finished sweeps, streamed beside the labelling: each sweep's scores against gt
(its final labels and, where pass 2 relabelled it, pass 1's) and its cloud's scores against the true mesh, made in a
thread as soon as the sweep's files are final, so that after the last label only the last sweep's are left.

They read what the sweep wrote (the label files, the cloud) and its gt, and the images the caller still holds: the
figures are ``evaluation.score_sweep``'s and ``clouds.score_cloud``'s, the same as ``evaluate`` makes from the folder
afterwards."""

from __future__ import annotations

from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..clouds import score_cloud
from ..errors import InputError
from ..evaluation import PASS1_FOLDER, score_sweep
from ..pass2 import Pass1Frame
from ..robot import RobotModel
from ..sweep import FrameRecord, Sweep


class StreamedScores:
    """Scores of finished sweeps, made one sweep at a time in a thread of their own (``sweep_done``), collected by
    ``labels``, ``pass1`` and ``clouds`` for ``evaluate``'s ``scored`` and ``score_clouds``' ``scored``; ``close``
    (or leaving the ``with``) waits for them. A sweep whose scores fail (a broken gt/ file) is left for ``evaluate``,
    which reports the error as it would have: the scores never cost the labels."""

    def __init__(self, out: Path) -> None:
        self._out = out
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="scores")
        self._sweeps: dict[str, Future] = {}
        self._cloud_names: dict[str, str] = {}

    def sweep_done(self, sweep: Sweep, relabelled: bool, held: Mapping[str, Pass1Frame] | None = None,
                   cloud: tuple[str, RobotModel] | None = None) -> None:
        """Scores ``sweep``, whose files are final: its labels, pass 1's where pass 2 ``relabelled`` it (else they are
        its labels), and (``cloud``: its cloud's name and the sweep's robot) its cloud where it was fused. ``held``:
        frame id -> what pass 1 handed over (its RGB and depth are not read again); each gt file is read once."""
        if not has_gt(sweep):
            return
        self._sweeps[sweep.name] = self._pool.submit(_score, self._out, sweep, relabelled, dict(held or {}), cloud)
        if cloud is not None:
            self._cloud_names[sweep.name] = cloud[0]

    def labels(self) -> dict[str, dict | None]:
        """Sweep name -> its final labels' entry (``evaluate``'s ``scored``), the failed ones left out."""
        return {name: scores[0] for name, scores in _results(self._sweeps).items()}

    def pass1(self) -> dict[str, dict | None]:
        """Sweep name -> pass 1's labels' entry (``evaluate(..., "pass1", scored=...)``)."""
        return {name: scores[1] for name, scores in _results(self._sweeps).items()}

    def clouds(self) -> dict[str, dict]:
        """Cloud name -> its scores against the true mesh (``score_clouds``' ``scored``)."""
        return {self._cloud_names[name]: scores[2] for name, scores in _results(self._sweeps).items()
                if scores[2] is not None}

    def close(self, abort: bool = False) -> None:
        """Waits for the scores (``abort``: only for the one being made; the rest are dropped)."""
        self._pool.shutdown(wait=True, cancel_futures=abort)

    def __enter__(self) -> StreamedScores:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.close(abort=exc_type is not None)


def _score(out: Path, sweep: Sweep, relabelled: bool, held: Mapping[str, Pass1Frame],
           cloud: tuple[str, RobotModel] | None) -> tuple[dict | None, dict | None, dict | None]:
    """(the final labels' entry, pass 1's, the cloud's scores or None) of one sweep, each gt file read once (kept
    while the sweep is scored, where it fits in ``GT_CACHE_BYTES``)."""
    camera = sweep.camera
    keep = len(sweep.frames) * camera.width * camera.height <= GT_CACHE_BYTES
    gts: dict[str, np.ndarray | None] = {}

    def gt_of(frame: FrameRecord) -> np.ndarray | None:
        if frame.id in gts:
            return gts[frame.id]
        gt = sweep.load_gt(frame)
        if keep:
            gts[frame.id] = gt
        return gt

    def rgb_of(frame_id: str) -> np.ndarray | None:
        return held[frame_id].rgb if frame_id in held else None

    labels = score_sweep(out, sweep, "labels", rgb_of, gt_of)
    pass1 = score_sweep(out, sweep, PASS1_FOLDER, rgb_of, gt_of) if relabelled else labels
    cloud_scores = None
    if cloud is not None and (out / "clouds" / f"{cloud[0]}.ply").exists():
        frames = {frame.id: frame for frame in sweep.frames}

        def gt_and_depth(frame_id: str) -> tuple[np.ndarray | None, np.ndarray | None]:
            return gt_of(frames[frame_id]), held[frame_id].depth_m if frame_id in held else None

        cloud_scores = score_cloud(out / "clouds" / f"{cloud[0]}.ply", sweep, cloud[1], gt_and_depth)
    return labels, pass1, cloud_scores


GT_CACHE_BYTES = 256 << 20
"""A sweep's gt images are kept while it is scored (its labels, pass 1's, its cloud's observed surface) when they fit
in this; a longer sweep's are read again for each."""


def _results(futures: Mapping[str, Future]) -> dict:
    """The results of ``futures`` by name; one that raised a bad-input or unreadable-file error is left out."""
    results = {}
    for name, future in futures.items():
        try:
            results[name] = future.result()
        except (InputError, ValueError, OSError):
            continue
    return results


def has_gt(sweep: Sweep) -> bool:
    """Whether ``sweep`` has ground truth to score against (its first frame's gt/ file: collect's test)."""
    return any(sweep.gt_path(frame.id).exists() for frame in sweep.frames[:1])
