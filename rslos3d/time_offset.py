"""Stage: the offset between camera and joint clocks, found by aligning the robot model with the measurement.

An image stamped t shows the robot at joint time t + offset (a camera driver's latency, an unsynchronised
clock). For sweeps with increasing stamps, the joints are a trajectory in time; ``estimate_time_offset``
renders the robot's meshes at the joints interpolated at each sampled frame's stamp + offset, for offsets in
a window, and keeps the one whose silhouettes best overlap the measured depth foreground (mean IoU over the
frames; coarse steps, then fine ones around the best). ``shift_frames`` applies an offset: every frame's
joints become the trajectory's at its stamp + offset (linear interpolation per joint, held at the ends).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from types import MappingProxyType

import numpy as np

from .errors import ConfigError, check_number
from .sweep import FrameRecord, Sweep


@dataclass(frozen=True)
class TimeOffsetConfig:
    """The search for the camera-joint time offset (seconds)."""

    window_s: float = 0.15
    """Offsets from -window_s to +window_s are tried, s (camera drivers' latencies are tens of ms; 150 ms covers a
    frame or two of a 15-30 Hz camera)."""
    coarse_step_s: float = 0.025
    """First pass: offsets this far apart, s."""
    fine_step_s: float = 0.005
    """Second pass: around the best coarse offset, this far apart, s (a joint turning 1 rad/s moves 5 mrad)."""
    max_frames: int = 12
    """At most this many frames (evenly over the sweeps) are rendered per offset."""
    rounds: int = 3
    """Searches at most this many times, the measured foreground found again at the last estimate's joints each
    time (it leans towards the joints it was found with)."""
    min_gain: float = 0.002
    """An offset other than 0 is reported only when its mean silhouette IoU beats 0's by this (unitless): a sweep
    of a still robot, or one whose images do not pin the time, keeps 0."""

    def __post_init__(self) -> None:
        for name in ("window_s", "coarse_step_s", "fine_step_s"):
            check_number(self, name, getattr(self, name), 0, low_open=True)
        if not self.fine_step_s <= self.coarse_step_s <= self.window_s:  # relations of the fields: the bounds named
            raise ConfigError(self, "coarse_step_s", f"a finite number in [fine_step_s, window_s] "
                              f"([{self.fine_step_s:g}, {self.window_s:g}])", self.coarse_step_s)
        for name in ("max_frames", "rounds"):
            check_number(self, name, getattr(self, name), 1, integer=True)
        check_number(self, "min_gain", self.min_gain, 0)


@dataclass(frozen=True)
class TimeOffset:
    """offset_s: the estimate (0 when nothing beats it by ``min_gain``); iou_by_offset: mean silhouette IoU of every
    offset tried (s -> IoU); frames: the frames scored."""

    offset_s: float
    iou_by_offset: dict[float, float]
    frames: int

    @property
    def gain(self) -> float:
        """Mean silhouette IoU at the estimate minus at 0."""
        return self.iou_by_offset.get(round(self.offset_s, 6), 0.0) - self.iou_by_offset.get(0.0, 0.0)


def has_stamps(sweep: Sweep) -> bool:
    """Whether the sweep's frame stamps increase strictly (a trajectory in time; absent stamps all read 0)."""
    stamps = np.array([f.stamp_s for f in sweep.frames], float)
    return len(stamps) >= 2 and bool(np.all(np.diff(stamps) > 0))


def joints_at(frames: Sequence[FrameRecord], times_s: np.ndarray) -> list[dict[str, float]]:
    """The joint readings of ``frames`` (stamps increasing) interpolated linearly at ``times_s`` (N,), held at the
    ends."""
    stamps = np.array([f.stamp_s for f in frames], float)
    names = list(frames[0].joints)
    values = np.array([[f.joints[n] for n in names] for f in frames], float)  # (F, J)
    times = np.atleast_1d(np.asarray(times_s, float))
    columns = [np.interp(times, stamps, values[:, j]) for j in range(len(names))]
    return [{n: float(columns[j][i]) for j, n in enumerate(names)} for i in range(len(times))]


def shift_frames(sweep: Sweep, offset_s: float) -> Sweep:
    """``sweep`` with every frame's joints read at its stamp + ``offset_s`` (the sweep itself when it has no stamps)."""
    if offset_s == 0 or not has_stamps(sweep):
        return sweep
    shifted = joints_at(sweep.frames, np.array([f.stamp_s for f in sweep.frames]) + offset_s)
    frames = tuple(replace(f, joints=MappingProxyType(q)) for f, q in zip(sweep.frames, shifted))
    return replace(sweep, frames=frames)


#: Mean silhouette IoU of the sampled frames with the robot rendered at these joint readings (one dict per frame).
Scorer = Callable[[list[dict[str, float]]], float]


def estimate_time_offset(frames: Sequence[FrameRecord], trajectory: Sequence[Sequence[FrameRecord]],
                         score: Scorer, config: TimeOffsetConfig = TimeOffsetConfig()) -> TimeOffset:
    """The offset in ``config``'s window that maximises ``score``.

    Args:
        frames: the sampled frames (their stamps are the images' times).
        trajectory: per sampled frame, the frames of its sweep (the joint trajectory it is interpolated in).
        score: joint readings per sampled frame -> mean silhouette IoU (renders and compares; see module docstring).
    """
    stamps = np.array([f.stamp_s for f in frames], float)
    tried: dict[float, float] = {}

    def at(offset: float) -> float:
        key = round(float(offset), 6)
        if key not in tried:
            tried[key] = score([joints_at(sweep, np.array([t + offset]))[0] for t, sweep in zip(stamps, trajectory)])
        return tried[key]

    n = int(round(config.window_s / config.coarse_step_s))
    best = max((k * config.coarse_step_s for k in range(-n, n + 1)), key=at)
    m = int(round(config.coarse_step_s / config.fine_step_s))
    best = max((best + k * config.fine_step_s for k in range(-m, m + 1)
                if abs(best + k * config.fine_step_s) <= config.window_s + 1e-9), key=at)
    if at(best) < at(0.0) + config.min_gain:
        best = 0.0
    return TimeOffset(float(round(best, 6)), dict(sorted(tried.items())), len(frames))
