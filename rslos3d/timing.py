"""``StageTimer``: wall-clock seconds per named pipeline stage, accumulated over frames (for reports and benchmarks)."""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager


class StageTimer:
    """Accumulates seconds per stage: ``with timer("render"): ...``; ``timer.per_frame_ms(n)`` summarises."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] += time.perf_counter() - start

    def per_frame_ms(self, frames: int) -> dict[str, float]:
        """Milliseconds per frame of each stage, in the order stages first ran."""
        return {stage: 1000.0 * s / max(frames, 1) for stage, s in self.seconds.items()}
