"""``swarm run SCENARIO.toml [--policy scripted|random] [--seed S] [--meshcat] [--out DIR] [--force]``.

Everything is checked before the world is built: the scenario, every flag, the output folder (created, and
probed for writing), and the size of the world (:mod:`swarm.sizing`; ``--force`` skips that guard). Exit 0,
2 on bad input, 130 after Ctrl-C and 143 after SIGTERM (both with the partial outputs written).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from swarm.commands import _checks

SOLVERS = ("auto", "highs", "heuristic", "drake-bnb")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario", type=Path, nargs="?", help="scenario TOML (default: the embedded city block)"
    )
    parser.add_argument("--policy", choices=("scripted", "random"), default="scripted")
    parser.add_argument("--seed", type=_checks.seed, default=0, help="episode seed, 0..2**63-1 (default 0)")
    add_view_arguments(parser)
    parser.add_argument(
        "--out", type=Path, default=Path("runs/run"), help="output directory (default runs/run)"
    )
    parser.add_argument("--num-drones", type=_checks.fleet_size, default=None, help="override the fleet size")
    parser.add_argument(
        "--max-duration", type=_checks.duration_s, default=None, help="episode time limit, (0, 86400] s"
    )
    parser.add_argument("--solver", default="auto", choices=SOLVERS, help="planner backend (default auto)")
    parser.add_argument("--no-replay", action="store_true", help="skip the meshcat recording")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def add_view_arguments(parser: argparse.ArgumentParser) -> None:
    """``--meshcat``, ``--meshcat-host`` and ``--force`` (shared with ``swarm demo``)."""
    parser.add_argument("--meshcat", action="store_true", help="keep a live meshcat view (prints its URL)")
    parser.add_argument(
        "--meshcat-host",
        default=None,
        metavar="HOST",
        help="interface the meshcat server listens on (default localhost; 0.0.0.0 exposes it to the network)",
    )
    parser.add_argument(
        "--force", action="store_true", help="fly even when the size guard estimates the world will not fit"
    )


def prepare(args: argparse.Namespace):
    """Check every input and the output folder; return the scenario. Nothing is built or flown."""
    import dataclasses
    import os

    from swarm import io
    from swarm.scenario import Scenario, with_num_drones
    from swarm.sizing import check_size

    io.check_output_dir(args.out, flag="--out")
    scenario = Scenario.load(args.scenario)
    timed = scenario
    if args.max_duration is not None:
        timed = dataclasses.replace(scenario, max_duration_s=float(args.max_duration))
    check_size(timed, "drake", force=args.force, num_drones=args.num_drones,
               flag="--num-drones" if args.num_drones else "scenario")  # fmt: skip
    with_num_drones(scenario, args.num_drones)  # the extra drones' parking spots (one line if none is free)
    if args.meshcat_host is not None:
        os.environ["SWARM_MESHCAT_HOST"] = args.meshcat_host
    io.prepare_output_dir(args.out, flag="--out")
    return scenario


def run(args: argparse.Namespace) -> int:
    from swarm.missions import run_mission
    from swarm.signals import exit_code

    scenario = prepare(args)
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
    except KeyboardInterrupt as exc:  # SIGINT or SIGTERM: the partial outputs are written
        print(f"interrupted: partial outputs in {args.out}")
        return exit_code(exc)
    print(
        f"{summary['scenario']}: served {summary['requests_served']}/{summary['requests_total']} requests in "
        f"{summary['sim_time_s']:.1f} s simulated ({summary['real_time_factor']:.1f}x real time); "
        f"crashes {len(summary['crashes'])}, collisions {summary['collisions']}; outputs in {args.out}"
    )
    return 0
