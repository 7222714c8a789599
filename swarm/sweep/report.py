"""A sweep's aggregate: mean and spread of each metric per variant (``aggregate.md``, ``aggregate.json``) and
the plots (``sweep.png``): served requests, planned and flown makespan, energy, SLAM ATE and collisions, every
mission as a dot and the mean with one standard deviation per variant.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from swarm import io

#: (column, heading, unit scale, unit) of the aggregated metrics, in table order
AGGREGATED = (
    ("requests_served", "served", 1.0, ""),
    ("served_fraction", "served fraction", 1.0, ""),
    ("planned_makespan_m", "planned makespan", 1.0, "m"),
    ("flown_makespan_s", "flown makespan", 1.0, "s"),
    ("energy_j", "energy", 1e-3, "kJ"),
    ("mean_slam_ate_m", "SLAM ATE", 1.0, "m"),
    ("collisions", "collisions", 1.0, ""),
    ("crashes", "crashes", 1.0, ""),
)
#: the plotted metrics (column, title)
PLOTTED = (
    ("requests_served", "served requests"),
    ("planned_makespan_m", "planned makespan (m)"),
    ("flown_makespan_s", "flown makespan (s)"),
    ("energy_j", "energy, all drones (kJ)"),
    ("mean_slam_ate_m", "SLAM ATE, mean over drones (m)"),
    ("collisions", "collisions"),
)


def _numbers(rows: list[dict[str, Any]], column: str) -> np.ndarray:
    out = []
    for r in rows:
        v = r.get(column)
        if v is None or isinstance(v, str):
            continue
        v = float(v)
        if math.isfinite(v):
            out.append(v)
    return np.asarray(out, dtype=float)


def stats(values: np.ndarray) -> dict[str, Any]:
    """Count, mean, sample standard deviation (0 for one value), min and max (``None`` without values)."""
    if values.size == 0:
        return {"n": 0, "mean": None, "std": None, "min": None, "max": None}
    return {
        "n": int(values.size),
        "mean": float(values.mean()),
        "std": float(values.std(ddof=1)) if values.size > 1 else 0.0,
        "min": float(values.min()),
        "max": float(values.max()),
    }


def aggregate(rows: list[dict[str, Any]], variants: list[str] | None = None) -> list[dict[str, Any]]:
    """One entry per variant (in ``variants`` order, else first appearance): missions, failed, metric stats.

    Failed missions count in ``missions`` and ``failed``; the metric statistics are over the missions that ran.
    """
    order = list(variants) if variants is not None else list(dict.fromkeys(r["variant"] for r in rows))
    out = []
    for label in order:
        group = [r for r in rows if r["variant"] == label]
        ok = [r for r in group if r.get("status") == "ok"]
        entry: dict[str, Any] = {
            "variant": label,
            "values": {
                k[len("vary.") :]: v for k, v in (group[0] if group else {}).items() if k.startswith("vary.")
            },
            "missions": len(group),
            "failed": len(group) - len(ok),
            "errors": sorted({str(r.get("error")) for r in group if r.get("status") != "ok"}),
        }
        entry["metrics"] = {col: stats(_numbers(ok, col)) for col, *_ in AGGREGATED}
        out.append(entry)
    return out


def _cell(s: dict[str, Any], scale: float) -> str:
    if not s["n"]:
        return "-"
    mean, std = s["mean"] * scale, s["std"] * scale
    return f"{mean:.3g} ± {std:.2g}"


def markdown(agg: list[dict[str, Any]]) -> str:
    """The aggregate as a Markdown table (mean ± sample standard deviation over the missions that ran)."""
    heads = ["variant", "missions", "failed"] + [f"{h} ({u})" if u else h for _, h, _, u in AGGREGATED]
    lines = ["| " + " | ".join(heads) + " |", "|" + "|".join(["---"] + ["---:"] * (len(heads) - 1)) + "|"]
    for e in agg:
        cells = [f"`{e['variant']}`", str(e["missions"]), str(e["failed"])]
        cells += [_cell(e["metrics"][col], scale) for col, _, scale, _ in AGGREGATED]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict[str, Any]], variants: list[str], path: str | Path) -> Path:
    """Write the per-variant spread of each plotted metric as one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5), constrained_layout=True)
    x = np.arange(len(variants))
    for ax, (col, title) in zip(axes.ravel(), PLOTTED):
        scale = 1e-3 if col == "energy_j" else 1.0
        any_value = False
        for k, label in enumerate(variants):
            vals = (
                _numbers([r for r in rows if r["variant"] == label and r.get("status") == "ok"], col) * scale
            )
            if vals.size == 0:
                continue
            any_value = True
            jitter = np.linspace(-0.18, 0.18, vals.size) if vals.size > 1 else np.zeros(1)
            ax.scatter(k + jitter, vals, s=10, alpha=0.45, color="tab:blue", linewidths=0)
            s = stats(vals)
            ax.errorbar(k, s["mean"], yerr=s["std"], fmt="o", color="black", capsize=5, ms=6, zorder=3)
        if not any_value:
            ax.text(0.5, 0.5, "no values", transform=ax.transAxes, ha="center", va="center", color="gray")
        ax.set_title(title)
        ax.set_xticks(x)
        rot = len(variants) > 2
        ax.set_xticklabels(variants, rotation=20 if rot else 0, ha="right" if rot else "center", fontsize=8)
        ax.set_xlim(-0.6, len(variants) - 0.4)
        ax.grid(alpha=0.3, axis="y")
    n = len(rows)
    failed = sum(1 for r in rows if r.get("status") != "ok")
    fig.suptitle(f"sweep: {n} missions, {failed} failed (dots: missions; black: mean ± 1 std)")
    io.save_figure(fig, path, dpi=110)
    plt.close(fig)
    return Path(path)


def write_report(out_dir: str | Path, rows: list[dict[str, Any]], variants: list[str], *,
                 plots: bool = True) -> list[Path]:  # fmt: skip
    """Write ``aggregate.md``, ``aggregate.json`` and (with ``plots``) ``sweep.png``; return the paths."""
    out_dir = Path(out_dir)
    agg = aggregate(rows, variants)
    written = [
        io.write_text(out_dir / "aggregate.md", markdown(agg)),
        io.write_json(out_dir / "aggregate.json", {"variants": agg}),
    ]
    if plots:
        written.append(plot(rows, variants, out_dir / "sweep.png"))
    return written
