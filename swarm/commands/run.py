"""``swarm run SCENARIO.toml [--policy scripted|random] [--seed S] [--meshcat] [--out DIR]``."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario", type=Path, nargs="?", help="scenario TOML (default: the embedded city block)"
    )
    parser.add_argument("--policy", choices=("scripted", "random"), default="scripted")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--meshcat", action="store_true", help="keep a live meshcat view (prints its URL)")
    parser.add_argument(
        "--out", type=Path, default=Path("runs/run"), help="output directory (default runs/run)"
    )
    parser.add_argument("--num-drones", type=int, default=None, help="override the fleet size")
    parser.add_argument("--max-duration", type=float, default=None, help="episode time limit (s)")
    parser.add_argument(
        "--solver", default="auto", help="planner backend (auto, highs, heuristic, drake-bnb)"
    )
    parser.add_argument("--no-replay", action="store_true", help="skip the meshcat recording")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from swarm.missions import run_mission
    from swarm.scenario import Scenario

    scenario = Scenario.load(args.scenario)
    kwargs = {"num_drones": args.num_drones, "max_duration_s": args.max_duration}
    try:
        summary = run_mission(
            scenario,
            policy=args.policy,
            seed=args.seed,
            out_dir=args.out,
            meshcat=args.meshcat,
            replay=not args.no_replay,
            progress=not args.quiet,
            solver=args.solver,
            env_kwargs=kwargs,
        )
    except KeyboardInterrupt:
        print(f"interrupted: partial outputs in {args.out}")
        return 130
    print(
        f"{summary['scenario']}: served {summary['requests_served']}/{summary['requests_total']} requests in "
        f"{summary['sim_time_s']:.1f} s simulated ({summary['real_time_factor']:.1f}x real time); "
        f"crashes {len(summary['crashes'])}, collisions {summary['collisions']}; outputs in {args.out}"
    )
    return 0
