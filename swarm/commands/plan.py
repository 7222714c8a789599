"""``swarm plan INSTANCE.json``: solve a pickup-and-delivery instance and write the Plan JSON.

Exit status: 0 with a plan, 3 when the instance is infeasible, 1 when no plan was found in the time limit,
2 on bad input (one line naming the field).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("instance", nargs="?", type=Path, help="instance JSON file")
    parser.add_argument(
        "--solver",
        default="auto",
        choices=("auto", "highs", "drake-bnb", "heuristic"),
        help="backend (default auto)",
    )
    parser.add_argument("--time-limit", type=float, default=60.0, metavar="S", help="time limit in seconds")
    parser.add_argument("--mip-rel-gap", type=float, default=1e-6, help="relative MIP gap (default 1e-6)")
    parser.add_argument("--out", type=Path, help="write the plan here (default stdout)")
    parser.add_argument("--example", action="store_true", help="print an example instance and exit")


def run(args: argparse.Namespace) -> int:
    from importlib import resources

    from swarm.errors import SwarmInputError

    if args.example:
        sys.stdout.write(
            resources.files("swarm.planning").joinpath("examples/example.json").read_text("utf-8")
        )
        return 0
    if args.instance is None:
        raise SwarmInputError(
            "INSTANCE", "missing", "give an instance JSON file (see `swarm plan --example`)"
        )
    from swarm.io import write_json
    from swarm.planning import Instance, solve

    instance = Instance.from_json(args.instance)
    plan = solve(instance, args.solver, time_limit_s=args.time_limit, mip_rel_gap=args.mip_rel_gap)
    data = plan.to_dict()
    if args.out:
        write_json(args.out, data)
    else:
        sys.stdout.write(json.dumps(data, indent=2) + "\n")
    if plan.status == "infeasible":
        print(f"swarm plan: infeasible: {plan.reason}", file=sys.stderr)
        return 3
    if not plan.has_plan:
        print(f"swarm plan: no plan: {plan.reason}", file=sys.stderr)
        return 1
    return 0
