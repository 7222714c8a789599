"""Monte Carlo sweeps: many seeded missions over a grid of variants, on Ray or local processes.

.. code-block:: python

    from swarm.sweep import SweepConfig, parse_seeds, parse_vary, run_sweep

    config = SweepConfig(
        scenario="city.toml",
        seeds=parse_seeds("0:200"),
        vary=parse_vary(["wind.gust_std_m_s=0.0,0.5,1.0", "env.slam=ekf,isam2"]),
        max_duration_s=120.0,
    )
    result = run_sweep(config, "runs/sweep")  # results.parquet|csv, aggregate.md/json, sweep.png

Modules: :mod:`~swarm.sweep.grid` (seeds, axes, variants, tasks), :mod:`~swarm.sweep.task` (one mission as a
row), :mod:`~swarm.sweep.runners` (serial, processes, Ray), :mod:`~swarm.sweep.journal` (resumable journal and
results table), :mod:`~swarm.sweep.report` (aggregate and plots), :mod:`~swarm.sweep.driver` (the whole sweep).
The command line is ``swarm sweep`` (:mod:`swarm.commands.sweep`).
"""

from __future__ import annotations

from swarm.sweep.driver import SweepConfig, SweepResult, run_sweep
from swarm.sweep.grid import Axis, Fault, MissionTask, parse_seeds, parse_vary

__all__ = [
    "Axis",
    "Fault",
    "MissionTask",
    "SweepConfig",
    "SweepResult",
    "parse_seeds",
    "parse_vary",
    "run_sweep",
]
