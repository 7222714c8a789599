"""Run a whole sweep: build the grid, skip the rows already in the journal, run the rest, write the results.

Outputs in the sweep directory:

* ``sweep.json`` - the settings (scenario, policy, solver, limits, seeds, axes) and their fingerprint; a resumed
  sweep must have the same fingerprint (the seeds and axes may change: finished keys are reused);
* ``journal.jsonl`` - one row per finished mission, appended and flushed as it finishes;
* ``results.parquet`` (pyarrow installed) or ``results.csv`` - one row per mission of this grid, grid order;
* ``aggregate.md``, ``aggregate.json``, ``sweep.png`` - mean and spread per variant (:mod:`swarm.sweep.report`).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarm import io
from swarm.errors import SwarmInputError
from swarm.sweep.grid import Axis, Fault, MissionTask, build_tasks, build_variants
from swarm.sweep.journal import JOURNAL, Journal, write_results
from swarm.sweep.report import write_report
from swarm.sweep.runners import Runner, make_runner


@dataclass(frozen=True)
class SweepConfig:
    """What to sweep and how.

    Attributes:
        scenario: Scenario TOML path, a Scenario, or ``None`` for the embedded default.
        seeds: Episode seeds.
        vary: The ``--vary`` axes (:func:`swarm.sweep.grid.parse_vary`).
        policy: ``scripted`` or ``random`` (a ``policy`` axis overrides it per variant).
        solver: Planner backend of the scripted policy.
        max_duration_s: Episode time limit (``None``: the scenario's).
        env_kwargs: Extra environment arguments for every mission.
        backend: ``auto`` (Ray with an ``address``, else local processes: a local Ray head would listen on every
            network interface), ``ray``, ``processes`` or ``serial``.
        workers: Worker processes / local Ray CPUs (``None``: the machine's cores).
        address: Ray cluster address (``auto``, ``ray://host:10001``); ``None`` starts a local Ray.
        max_retries: Reruns of a mission whose worker process died.
        retry_failed: Also rerun the keys whose journal row is a failure.
        progress: Show a progress bar.
        results_format: ``auto`` (Parquet with pyarrow, else CSV), ``parquet`` or ``csv``.
        plots: Write ``sweep.png``.
        faults: Injected faults (tests and fault drills).
    """

    scenario: Any = None
    seeds: tuple[int, ...] = tuple(range(10))
    vary: tuple[Axis, ...] = ()
    policy: str = "scripted"
    solver: str = "auto"
    max_duration_s: float | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    backend: str = "auto"
    workers: int | None = None
    address: str | None = None
    max_retries: int = 2
    retry_failed: bool = False
    progress: bool = True
    results_format: str = "auto"
    plots: bool = True
    faults: tuple[Fault, ...] = ()


@dataclass
class SweepResult:
    """What a sweep did: ``rows`` (one per grid mission, grid order), ``ran`` now, ``skipped`` from the journal."""

    out_dir: Path
    rows: list[dict[str, Any]]
    ran: int
    skipped: int
    failed: int
    backend: str
    wall_s: float
    results_path: Path
    report_paths: list[Path]
    journal_path: Path


def _fingerprint(settings: dict[str, Any]) -> str:
    text = json.dumps(settings, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _check_manifest(out_dir: Path, settings: dict[str, Any]) -> dict[str, Any]:
    """Refuse an ``out_dir`` that holds a sweep of other settings; return the manifest to write (not yet)."""
    path = out_dir / "sweep.json"
    fp = _fingerprint(settings)
    if path.is_file():
        try:
            old = json.loads(path.read_text("utf-8"))
        except (json.JSONDecodeError, OSError):
            old = {}
        if old.get("fingerprint") not in (None, fp):
            diff = [
                k
                for k in settings
                if old.get("settings", {}).get(k) != json.loads(json.dumps(settings[k], default=str))
            ]
            raise SwarmInputError("--out", f"{out_dir} holds a sweep with other settings ({', '.join(diff) or 'scenario'})",
                                  "give a new --out, or the same scenario, policy, solver and limits to resume")  # fmt: skip
    return {"fingerprint": fp, "settings": settings}


def run_sweep(config: SweepConfig, out_dir: str | Path, *, runner: Runner | None = None) -> SweepResult:
    """Run (or resume) the sweep ``config`` into ``out_dir``.

    Args:
        config: The sweep.
        out_dir: The sweep directory (created; an existing journal there is resumed).
        runner: A runner to use instead of the one ``config.backend`` names.

    Raises:
        SwarmInputError: a bad seed list, axis, worker count, backend or an ``out_dir`` of another sweep.
        KeyboardInterrupt: after the finished rows are in the journal (run again to resume).
    """
    from swarm.scenario import Scenario

    wall0 = time.perf_counter()
    out_dir = Path(out_dir)
    if not config.seeds:
        raise SwarmInputError("--seeds", "no seeds", "give e.g. --seeds 0:20")
    workers = config.workers if config.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise SwarmInputError("--workers", f"{workers} is not a worker count", "give an integer >= 1")
    if config.max_retries < 0:
        raise SwarmInputError("--retries", f"{config.max_retries} is negative", "give an integer >= 0")
    if config.policy not in ("scripted", "random"):
        raise SwarmInputError("--policy", f"unknown policy {config.policy!r}", "use scripted or random")
    env_kwargs = dict(config.env_kwargs)
    if config.max_duration_s is not None:
        if not config.max_duration_s > 0:
            raise SwarmInputError(
                "--max-duration", f"{config.max_duration_s} is not a duration", "give seconds > 0"
            )
        env_kwargs["max_duration_s"] = float(config.max_duration_s)
    scenario = Scenario.load(config.scenario)
    variants = build_variants(scenario, config.vary)
    tasks = build_tasks(variants, config.seeds, policy=config.policy, solver=config.solver,
                        env_kwargs=env_kwargs, faults=config.faults)  # fmt: skip
    runner = runner or make_runner(
        config.backend, workers, address=config.address, max_retries=config.max_retries
    )

    settings = {
        "scenario": scenario.to_dict(),
        "policy": config.policy,
        "solver": config.solver,
        "env_kwargs": env_kwargs,
    }
    manifest = _check_manifest(out_dir, settings)
    manifest.update({
        "seeds": list(config.seeds),
        "vary": {a.key: list(a.texts) for a in config.vary},
        "variants": [v.label for v in variants],
        "backend": runner.name,
        "workers": workers,
        "address": config.address,
    })  # fmt: skip

    journal = Journal(out_dir / JOURNAL)
    latest = journal.latest()

    def finished(task: MissionTask) -> bool:
        row = latest.get(task.key)
        return row is not None and not (config.retry_failed and row.get("status") != "ok")

    todo = [t for t in tasks if not finished(t)]
    skipped = len(tasks) - len(todo)
    ran = 0
    bar = None
    if config.progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), initial=skipped, unit="mission", desc=f"sweep ({runner.name})")
    failed_now = 0

    def write_manifest() -> None:  # only once a mission has finished: a sweep that never ran leaves nothing
        io.write_json(out_dir / "sweep.json", manifest)

    def on_row(task: MissionTask, row: dict[str, Any]) -> None:
        nonlocal ran, failed_now
        if ran == 0:
            write_manifest()
        journal.append(row)
        latest[task.key] = row
        ran += 1
        failed_now += row.get("status") != "ok"
        if bar is not None:
            bar.update(1)
            bar.set_postfix(failed=failed_now)

    try:
        if todo:
            runner.run(todo, on_row)
    finally:
        journal.close()
        if bar is not None:
            bar.close()

    rows = [latest[t.key] for t in tasks if t.key in latest]
    write_manifest()
    results_path = write_results(out_dir, rows, fmt=config.results_format)
    report_paths = write_report(out_dir, rows, [v.label for v in variants], plots=config.plots)
    return SweepResult(
        out_dir=out_dir,
        rows=rows,
        ran=ran,
        skipped=skipped,
        failed=sum(1 for r in rows if r.get("status") != "ok"),
        backend=runner.name,
        wall_s=time.perf_counter() - wall0,
        results_path=results_path,
        report_paths=report_paths,
        journal_path=journal.path,
    )
