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

from swarm.commands import _checks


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
        "--workers",
        type=_checks.int_range(1, 4096, "a worker count"),
        default=None,
        help="worker processes / local Ray CPUs (default: cores)",
    )
    parser.add_argument(
        "--address", default=None, help="Ray cluster: auto or ray://HOST:10001 (default: none; see --backend)"
    )
    parser.add_argument(
        "--backend",
        choices=("auto", "ray", "processes", "serial"),
        default="auto",
        help="where missions run (auto: the Ray cluster of --address, else local processes, which open no network "
        "port; ray without --address starts a local Ray head, which listens on every interface)",
    )
    parser.add_argument("--policy", choices=("scripted", "random"), default="scripted")
    parser.add_argument(
        "--solver", default="auto", help="planner backend (auto, highs, heuristic, drake-bnb)"
    )
    parser.add_argument(
        "--max-duration",
        type=_checks.duration_s,
        default=None,
        help="episode time limit per mission, (0, 86400] s",
    )
    parser.add_argument(
        "--retries",
        type=_checks.int_range(0, 100, "a retry count"),
        default=2,
        help="reruns of a mission whose worker died (default 2)",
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
    from swarm.io import check_output_dir
    from swarm.sweep import SweepConfig, parse_seeds, parse_vary, run_sweep

    check_output_dir(args.out, flag="--out")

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
