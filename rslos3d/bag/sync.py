"""Synchronisation: every depth stamp sampled against rgb and joint messages at or before it (pure)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from .topics import SyncConfig


@dataclass(frozen=True, eq=False)
class StampIndex:
    """The messages of one topic by stamp, for sampling at a query stamp.

    Attributes:
        stamps_ns: (n,) int64 message stamps in nanoseconds, ascending (equal stamps in bag order).
        order: (n,) int64 bag-order index of each entry of ``stamps_ns``.
    """

    stamps_ns: np.ndarray
    order: np.ndarray

    @classmethod
    def from_stamps(cls, stamps_ns: Sequence[int] | np.ndarray) -> StampIndex:
        """Builds the index from (n,) stamps in nanoseconds given in bag order."""
        stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        order = np.argsort(stamps, kind="stable")
        return cls(stamps[order], order.astype(np.int64))

    def __len__(self) -> int:
        return len(self.stamps_ns)

    def latest(self, query_ns: int) -> tuple[int, int] | None:
        """(bag index, age in ns) of the newest message stamped at or before ``query_ns``, or None.

        Among equal stamps the one recorded last wins (a republished message replaces the first).
        """
        i = int(np.searchsorted(self.stamps_ns, query_ns, side="right")) - 1
        if i < 0:
            return None
        return int(self.order[i]), int(query_ns - self.stamps_ns[i])


def sample_at(index: StampIndex, query_ns: int, max_age_s: float, kind: str,
              what: str) -> tuple[int | None, str | None]:
    """(bag index, None) of the message to use at ``query_ns``, or (None, reason).

    The reason reads ``'<kind>: ...'`` and names ``what`` (e.g. 'rgb', 'image').
    """
    found = index.latest(query_ns)
    if found is None:
        return None, f"{kind}: no {what} at or before the depth stamp"
    bag_index, age_ns = found
    if age_ns > round(max_age_s * 1e9):
        return None, (f"{kind}: the newest {what} at or before the depth stamp is {age_ns / 1e9:.3f} s older "
                      f"(max age {max_age_s:.3f} s)")
    return bag_index, None


@dataclass(frozen=True, eq=False)
class JointSeries:
    """The readings of one joint: ``index`` over their stamps, ``positions`` (n,) float64 in bag order (rad or m)."""

    index: StampIndex
    positions: np.ndarray


@dataclass(frozen=True)
class FramePlan:
    """What one depth message becomes.

    Attributes:
        id: the frame id (the depth message's index in the bag, 6 digits).
        depth_index: index of the depth message among the depth topic's messages, bag order.
        stamp_ns: the depth header stamp, nanoseconds.
        rgb_index: index of the rgb message sampled for it (bag order), None when dropped.
        joints: URDF joint name to reading (rad / m), None when dropped.
        reason: why the frame is dropped, None when it is kept (so far: decoding may still drop it).
    """

    id: str
    depth_index: int
    stamp_ns: int
    rgb_index: int | None
    joints: Mapping[str, float] | None
    reason: str | None


def frame_id(depth_index: int) -> str:
    """The frame id of the ``depth_index``-th depth message: file-name safe and sortable."""
    return f"{depth_index:06d}"


def plan_frames(
    depth_stamps_ns: Sequence[int] | np.ndarray,
    rgb: StampIndex,
    joints: Mapping[str, JointSeries],
    sync: SyncConfig,
) -> tuple[FramePlan, ...]:
    """Pairs every depth message with an rgb message and joint readings at or before its stamp.

    Args:
        depth_stamps_ns: (n,) depth header stamps in bag order, nanoseconds.
        rgb: the rgb topic's messages by stamp.
        joints: URDF joint name to its readings; every frame needs a recent reading of each
            (a joint missing from a frame would silently take the URDF zero).
        sync: the maximum ages.
    """
    plans = []
    first_with_stamp: dict[int, str] = {}
    for depth_index, stamp in enumerate(np.asarray(depth_stamps_ns, dtype=np.int64).tolist()):
        fid = frame_id(depth_index)
        reason = None
        rgb_index = None
        values: dict[str, float] | None = None
        if stamp in first_with_stamp:
            reason = f"duplicate: the same depth stamp as frame {first_with_stamp[stamp]}"
        else:
            first_with_stamp[stamp] = fid
            rgb_index, reason = sample_at(rgb, stamp, sync.rgb_max_age_s, "rgb", "image")
        if reason is None:
            values, reason = _sample_joints(joints, stamp, sync.joints_max_age_s)
        if reason is not None:
            rgb_index, values = None, None
        plans.append(FramePlan(fid, depth_index, stamp, rgb_index,
                               None if values is None else MappingProxyType(values), reason))
    return tuple(plans)


def _sample_joints(joints: Mapping[str, JointSeries], stamp_ns: int,
                   max_age_s: float) -> tuple[dict | None, str | None]:
    values: dict[str, float] = {}
    failures: list[str] = []
    for name, series in joints.items():
        index, reason = sample_at(series.index, stamp_ns, max_age_s, "joints", f"{name} reading")
        if reason is not None:
            failures.append(reason)
            continue
        value = float(series.positions[index])
        if not math.isfinite(value):
            failures.append(f"joints: the {name} reading at or before the depth stamp is {value}")
            continue
        values[name] = value
    if failures:
        more = f" (and {len(failures) - 1} more joints)" if len(failures) > 1 else ""
        return None, failures[0] + more
    return values, None
