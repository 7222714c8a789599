"""``swarm sweep [SCENARIO.toml] --seeds 0:200 [--vary KEY=V1,V2 ...] [--workers N] [--address ray://...|auto]
[--policy scripted|random] [--max-duration S] --out DIR``: seeded Monte Carlo missions on Ray or local processes.

Every (seed, variant) pair is one mission (variants: the cartesian product of the ``--vary`` axes). Rows are
appended to ``DIR/journal.jsonl`` as missions finish; running the same command again resumes (finished keys are
skipped). At the end: ``results.parquet`` (or ``results.csv`` without pyarrow), ``aggregate.md``,
``aggregate.json`` and ``sweep.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario", type=Path, nargs="?", help="scenario TOML (default: the embedded city block)"
    )
    parser.add_argument(
        "--seeds", default="0:10", help="seeds: A:B (half-open), N, or a comma list (default 0:10)"
    )
    parser.add_argument(
        "--vary",
        nargs="+",
        action="extend",
        default=[],
        metavar="KEY=V1,V2",
        help="an axis of variants: a scenario dotted key (wind.gust_std_m_s, drones.0.charge, num_drones), "
        "env.<DeliveryEnv argument> (env.slam=ekf,isam2), policy or solver; several axes form their product",
    )
    parser.add_argument(
        "--workers", type=int, default=None, help="worker processes / local Ray CPUs (default: cores)"
    )
    parser.add_argument(
        "--address", default=None, help="Ray cluster: auto or ray://HOST:10001 (default: local Ray)"
    )
    parser.add_argument(
        "--backend",
        choices=("auto", "ray", "processes", "serial"),
        default="auto",
        help="where missions run (auto: Ray when installed, else local processes)",
    )
    parser.add_argument("--policy", choices=("scripted", "random"), default="scripted")
    parser.add_argument(
        "--solver", default="auto", help="planner backend (auto, highs, heuristic, drake-bnb)"
    )
    parser.add_argument("--max-duration", type=float, default=None, help="episode time limit per mission (s)")
    parser.add_argument(
        "--retries", type=int, default=2, help="reruns of a mission whose worker died (default 2)"
    )
    parser.add_argument(
        "--retry-failed", action="store_true", help="on resume, also rerun the failed missions"
    )
    parser.add_argument(
        "--format", choices=("auto", "parquet", "csv"), default="auto", help="results table format"
    )
    parser.add_argument("--no-plots", action="store_true", help="skip sweep.png")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument(
        "--out", type=Path, default=Path("runs/sweep"), help="sweep directory (default runs/sweep)"
    )


def run(args: argparse.Namespace) -> int:
    from swarm.sweep import SweepConfig, parse_seeds, parse_vary, run_sweep

    config = SweepConfig(
        scenario=args.scenario,
        seeds=parse_seeds(args.seeds),
        vary=parse_vary(args.vary),
        policy=args.policy,
        solver=args.solver,
        max_duration_s=args.max_duration,
        backend=args.backend,
        workers=args.workers,
        address=args.address,
        max_retries=args.retries,
        retry_failed=args.retry_failed,
        progress=not args.quiet,
        results_format=args.format,
        plots=not args.no_plots,
    )
    try:
        result = run_sweep(config, args.out)
    except KeyboardInterrupt:
        print(
            f"interrupted: finished missions are in {args.out / 'journal.jsonl'}; run the same command to resume"
        )
        return 130
    print(
        f"sweep ({result.backend}): {len(result.rows)} missions, {result.ran} run now, {result.skipped} from the "
        f"journal, {result.failed} failed, {result.wall_s:.1f} s; results in {result.results_path}"
    )
    print((args.out / "aggregate.md").read_text("utf-8"), end="")
    return 0
