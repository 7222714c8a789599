"""Shared by the peer drivers (each runs inside its peer's own virtualenv, so only the standard library here).

A driver builds its peer's simulator for ``--drones N``, holds every drone at a fixed setpoint under the peer's
own controller for ``--seconds S`` simulated seconds or until ``--wall-cap C`` wall seconds have passed, and
prints one JSON object on its last stdout line (see :func:`emit`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    p.add_argument("--drones", type=int, required=True)
    p.add_argument("--seconds", type=float, required=True, help="simulated seconds to fly")
    p.add_argument("--wall-cap", type=float, default=60.0, help="stop stepping after this many wall seconds")
    p.add_argument("--spacing", type=float, default=1.0, help="grid spacing between drones (m)")
    return p.parse_args(argv)


def grid_xy(n: int, spacing_m: float) -> list[tuple[float, float]]:
    """``n`` points on a square grid, ``spacing_m`` apart, row by row."""
    side = max(1, int(-(-(n**0.5) // 1)))
    return [(spacing_m * (i % side), spacing_m * (i // side)) for i in range(n)]


class Clock:
    """Wall and process-CPU time of one phase."""

    def __init__(self) -> None:
        self.w0, self.c0 = time.perf_counter(), time.process_time()

    def wall(self) -> float:
        return time.perf_counter() - self.w0

    def cpu(self) -> float:
        return time.process_time() - self.c0


def emit(result: dict) -> None:
    """Print the result as the last line of stdout (the harness reads that line only)."""
    result.setdefault("python", sys.version.split()[0])
    result.setdefault("threads", {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")})
    sys.stdout.flush()
    print(json.dumps(result), flush=True)
