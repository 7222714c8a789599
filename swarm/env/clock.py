"""Wall time per pipeline stage (``env.stage_clock``): what the env benchmark's breakdown reads."""

from __future__ import annotations

import time
from collections import defaultdict


class StageClock:
    """Attributes the wall time since the previous lap to the named stage (about 0.1 us per lap)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self._t = time.perf_counter()

    def start(self) -> None:
        self._t = time.perf_counter()

    def lap(self, stage: str) -> None:
        t = time.perf_counter()
        self.seconds[stage] += t - self._t
        self._t = t

    def reset(self) -> None:
        self.seconds.clear()
        self._t = time.perf_counter()
