"""Step-response metrics: settling time, overshoot, steady-state error (pure functions of sampled signals).

Conventions: a response ``y(t)`` moves from ``initial`` to ``setpoint``; the step size is
``|setpoint - initial|``. Settling time is the time after ``t[0]`` from which ``y`` stays within
``band`` (default 2 %) of the step size around the setpoint; overshoot is the largest excursion past the
setpoint, in percent of the step size; steady-state error is the mean of ``|y - setpoint|`` over the last
``tail`` fraction of the window.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class StepMetrics:
    """Metrics of one response (NaN settling time: never settled within the window)."""

    signal: str
    unit: str
    initial: float
    setpoint: float
    settling_time_s: float
    overshoot_pct: float
    steady_state_error: float
    band: float

    def to_dict(self) -> dict:
        return asdict(self)


def settling_time(t: np.ndarray, y: np.ndarray, setpoint: float, initial: float, band: float = 0.02) -> float:
    """Time from ``t[0]`` after which ``|y - setpoint| <= band * |setpoint - initial|`` holds to the end."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    tol = band * abs(setpoint - initial)
    outside = np.abs(y - setpoint) > tol
    if not outside.any():
        return 0.0
    last = int(np.nonzero(outside)[0][-1])
    if last == len(t) - 1:
        return math.nan
    return float(t[last + 1] - t[0])


def overshoot_pct(y: np.ndarray, setpoint: float, initial: float) -> float:
    """Largest excursion beyond the setpoint in the step's direction, percent of the step size (>= 0)."""
    step = setpoint - initial
    if step == 0:
        return 0.0
    beyond = (np.asarray(y, dtype=float) - setpoint) * np.sign(step)
    return float(max(0.0, beyond.max()) / abs(step) * 100.0)


def steady_state_error(y: np.ndarray, setpoint: float, tail: float = 0.05) -> float:
    """Mean absolute error over the last ``tail`` fraction of the samples."""
    y = np.asarray(y, dtype=float)
    k = max(1, int(round(tail * len(y))))
    return float(np.mean(np.abs(y[-k:] - setpoint)))


def step_metrics(
    t: np.ndarray,
    y: np.ndarray,
    setpoint: float,
    *,
    signal: str,
    unit: str,
    band: float = 0.02,
    initial: float | None = None,
) -> StepMetrics:
    """All three metrics of a response (``initial`` defaults to ``y[0]``)."""
    y0 = float(y[0]) if initial is None else float(initial)
    return StepMetrics(
        signal,
        unit,
        y0,
        float(setpoint),
        settling_time(t, y, setpoint, y0, band),
        overshoot_pct(y, setpoint, y0),
        steady_state_error(y, setpoint),
        band,
    )


def metrics_markdown(rows: list[StepMetrics], title: str = "") -> str:
    """A Markdown table of metrics."""
    lines = [f"### {title}", ""] if title else []
    lines += [
        "| signal | from | to | settling time (2 %) | overshoot | steady-state error |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        ts = "not settled" if math.isnan(r.settling_time_s) else f"{r.settling_time_s:.2f} s"
        lines.append(
            f"| {r.signal} | {r.initial:.3g} {r.unit} | {r.setpoint:.3g} {r.unit} | {ts} | {r.overshoot_pct:.1f} % "
            f"| {r.steady_state_error:.3g} {r.unit} |"
        )
    return "\n".join(lines) + "\n"
