"""The outputs a run makes from its finished sweeps, streamed beside the labelling: each sweep's scores against gt
(its final labels and, where pass 2 relabelled it, pass 1's) and its cloud's scores against the true mesh, made in a
thread as soon as the sweep's files are final, so that after the last label only the last sweep's are left.

They read what the sweep wrote (the label files, the cloud) and its gt, and the images the caller still holds: the
figures are ``evaluation.score_sweep``'s and ``clouds.score_cloud``'s, the same as ``evaluate`` makes from the folder
afterwards."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..clouds import score_cloud
from ..errors import InputError
from ..evaluation import PASS1_FOLDER, score_sweep
from ..robot import RobotModel
from ..sweep import Sweep


class StreamedScores:
    """Scores of finished sweeps, made one sweep at a time in a thread of their own (``sweep_done``), collected by
    ``labels``, ``pass1`` and ``clouds`` for ``evaluate``'s ``scored`` and ``score_clouds``' ``scored``; ``close``
    (or leaving the ``with``) waits for them. A sweep whose scores fail (a broken gt/ file) is left for ``evaluate``,
    which reports the error as it would have: the scores never cost the labels."""

    def __init__(self, out: Path) -> None:
        self._out = out
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="scores")
        self._labels: dict[str, Future] = {}
        self._pass1: dict[str, Future] = {}
        self._clouds: dict[str, Future] = {}

    def sweep_done(self, sweep: Sweep, relabelled: bool, rgb_of: Callable[[str], np.ndarray | None] | None = None,
                   cloud: tuple[str, RobotModel] | None = None) -> None:
        """Scores ``sweep``, whose files are final: its labels, pass 1's where pass 2 ``relabelled`` it (else they are
        its labels), and (``cloud``: its cloud's name and the sweep's robot) its cloud where it was fused;
        ``rgb_of``: frame id -> its RGB where the caller still holds it."""
        if not any(sweep.gt_path(frame.id).exists() for frame in sweep.frames[:1]):
            return  # no gt: nothing to score (collect's own test for the sweeps it evaluates)
        labels = self._pool.submit(score_sweep, self._out, sweep, "labels", rgb_of)
        self._labels[sweep.name] = labels
        self._pass1[sweep.name] = (self._pool.submit(score_sweep, self._out, sweep, PASS1_FOLDER, rgb_of)
                                   if relabelled else labels)
        if cloud is not None:
            name, robot = cloud
            path = self._out / "clouds" / f"{name}.ply"
            if path.exists():
                self._clouds[name] = self._pool.submit(score_cloud, path, sweep, robot)

    def labels(self) -> dict[str, dict | None]:
        """Sweep name -> its final labels' entry (``evaluate``'s ``scored``), the failed ones left out."""
        return _results(self._labels)

    def pass1(self) -> dict[str, dict | None]:
        """Sweep name -> pass 1's labels' entry (``evaluate(..., "pass1", scored=...)``)."""
        return _results(self._pass1)

    def clouds(self) -> dict[str, dict]:
        """Cloud name -> its scores against the true mesh (``score_clouds``' ``scored``)."""
        return {name: scores for name, scores in _results(self._clouds).items() if scores is not None}

    def close(self, abort: bool = False) -> None:
        """Waits for the scores (``abort``: only for the one being made; the rest are dropped)."""
        self._pool.shutdown(wait=True, cancel_futures=abort)

    def __enter__(self) -> StreamedScores:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.close(abort=exc_type is not None)


def _results(futures: Mapping[str, Future]) -> dict:
    """The results of ``futures`` by name; one that raised a bad-input or unreadable-file error is left out."""
    results = {}
    for name, future in futures.items():
        try:
            results[name] = future.result()
        except (InputError, ValueError, OSError):
            continue
    return results
