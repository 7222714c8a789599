"""One sweep mission as a worker runs it: ``run_mission`` wrapped into one flat results row.

A mission that raises becomes a row with ``status = "failed"``, its ``error`` (``Type: message``) and the
traceback's tail; the sweep goes on. Only the process dying (killed, out of memory) escapes, and the runners
retry that.
"""

from __future__ import annotations

import json
import os
import socket
import time
import traceback
from pathlib import Path
from typing import Any

from swarm.sweep.grid import MissionTask

#: metric columns of a row (``None`` when the mission failed or the value does not exist)
METRICS = (
    "num_drones",
    "requests_total",
    "requests_served",
    "served_fraction",
    "all_served",
    "planned_makespan_m",
    "flown_makespan_s",
    "energy_j",
    "max_drone_energy_j",
    "mean_slam_ate_m",
    "max_slam_ate_m",
    "collisions",
    "crashes",
    "replans",
    "sim_time_s",
)
#: columns that depend on the machine and the moment, not on the seed and variant
NONDETERMINISTIC = ("wall_time_s", "worker", "traceback")
#: every fixed column in order (``vary.<key>`` columns follow ``variant``)
COLUMNS = ("seed", "variant", "status", "error", "policy", *METRICS, "crashed", "drones", *NONDETERMINISTIC)

_TRACEBACK_CHARS = 2000


def summary_row(summary: dict[str, Any]) -> dict[str, Any]:
    """The metric columns of a ``run_mission`` summary (a pure function of the summary)."""
    drones = summary.get("drones") or {}
    energies = [float(d["energy_j"]) for d in drones.values()]
    ates = [float(d["slam_ate_m"]) for d in drones.values() if d.get("slam_ate_m") is not None]
    total = int(summary["requests_total"])
    served = int(summary["requests_served"])
    crashes = summary.get("crashes") or {}
    return {
        "num_drones": int(summary["num_drones"]),
        "requests_total": total,
        "requests_served": served,
        "served_fraction": served / total if total else None,
        "all_served": bool(summary["all_served"]),
        "planned_makespan_m": summary.get("planned_makespan_m"),
        "flown_makespan_s": summary.get("flown_makespan_s"),
        "energy_j": sum(energies),
        "max_drone_energy_j": max(energies, default=None),
        "mean_slam_ate_m": summary.get("mean_slam_ate_m"),
        "max_slam_ate_m": max(ates, default=None),
        "collisions": int(summary.get("collisions", 0)),
        "crashes": len(crashes),
        "replans": int(summary.get("replans", 0)),
        "sim_time_s": float(summary["sim_time_s"]),
        "crashed": ",".join(f"{a}:{r}" for a, r in sorted(crashes.items())),
        "drones": json.dumps(drones, sort_keys=True),
    }


def _apply_fault(task: MissionTask) -> None:
    fault = task.fault
    if fault is None:
        return
    if fault.kind == "raise":
        raise RuntimeError(f"injected failure (seed {task.seed}, variant {task.variant})")
    if fault.kind == "exit":
        if fault.marker is None:
            os._exit(77)
        marker = Path(fault.marker)
        if not marker.exists():
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.write_text(f"{os.getpid()}\n")
            os._exit(77)
        return
    raise ValueError(f"unknown fault kind {fault.kind!r}")


def failed_row(task: MissionTask, error: str, tb: str = "", wall_s: float | None = None) -> dict[str, Any]:
    """The row of a mission that did not produce a summary."""
    row = base_row(task)
    row.update({m: None for m in METRICS})
    row.update(status="failed", error=error, crashed="", drones="{}", wall_time_s=wall_s,
               traceback=tb[-_TRACEBACK_CHARS:])  # fmt: skip
    return row


def base_row(task: MissionTask) -> dict[str, Any]:
    """The identifying columns (seed, variant, the variant's values, policy) and the worker."""
    row: dict[str, Any] = {"seed": task.seed, "variant": task.variant}
    row.update({f"vary.{k}": v if isinstance(v, int | float | str | bool) else json.dumps(v)
                for k, v in task.values.items()})  # fmt: skip
    row.update(status="ok", error=None, policy=task.policy, worker=f"{socket.gethostname()}:{os.getpid()}")
    return row


def run_task(task: MissionTask) -> dict[str, Any]:
    """Fly one mission and return its row (a failed row if it raised)."""
    wall0 = time.perf_counter()
    try:
        from swarm.missions import run_mission

        _apply_fault(task)
        summary = run_mission(
            task.scenario,
            policy=task.policy,
            seed=task.seed,
            out_dir=None,
            meshcat=False,
            replay=False,
            progress=False,
            solver=task.solver,
            env_kwargs=dict(task.env_kwargs),
        )
    except Exception as exc:  # noqa: BLE001 - every failure becomes a row; the sweep goes on
        error = " ".join(f"{type(exc).__name__}: {exc}".split())
        return failed_row(task, error, traceback.format_exc(), time.perf_counter() - wall0)
    row = base_row(task)
    row.update(summary_row(summary))
    row.update(wall_time_s=time.perf_counter() - wall0, traceback="")
    return row
