"""``swarm plan INSTANCE.json``: solve a pickup-and-delivery instance and write the Plan JSON.

Exit status: 0 with a plan, 3 when the instance is infeasible, 1 when no plan was found in the time limit,
2 on bad input (one line naming the field).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from swarm.commands import _checks


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("instance", nargs="?", type=Path, help="instance JSON file")
    parser.add_argument(
        "--solver",
        default="auto",
        choices=("auto", "highs", "drake-bnb", "heuristic", "ortools"),
        help="backend (default auto: the MILP when small, else the heuristic or OR-Tools by size)",
    )
    parser.add_argument(
        "--formulation",
        default="strong",
        choices=("strong", "paper"),
        help="MILP: the paper's types 0-13 as written, or with the strengthenings (default strong)",
    )
    parser.add_argument("--seed", type=_checks.int_range(0, 2**32 - 1, "a seed"), default=0,
                        help="seed of the city example and the search")  # fmt: skip
    parser.add_argument(
        "--time-limit",
        type=_checks.float_range(0.0, 86_400.0, "a time limit in seconds", lo_open=True),
        default=60.0,
        metavar="S",
        help="time limit in seconds, (0, 86400] (default 60)",
    )
    parser.add_argument(
        "--mip-rel-gap",
        type=_checks.float_range(0.0, 1.0, "a relative gap"),
        default=1e-6,
        help="relative MIP gap, [0, 1] (default 1e-6)",
    )
    parser.add_argument("--out", help="write the plan JSON to this file (default stdout)")
    parser.add_argument(
        "--example",
        nargs="?",
        const="small",
        choices=("small", "city"),
        help="print an example instance and exit (city: 300 requests, 40 drones, 6 stations, seeded)",
    )


def run(args: argparse.Namespace) -> int:
    from importlib import resources

    from swarm.errors import SwarmInputError

    if args.example == "city":
        import numpy as np

        from swarm.planning.generate import city_instance

        data = city_instance(np.random.default_rng(args.seed)).to_dict()
        sys.stdout.write(json.dumps(data, indent=1) + "\n")
        return 0
    if args.example:
        sys.stdout.write(
            resources.files("swarm.planning").joinpath("examples/example.json").read_text("utf-8")
        )
        return 0
    if args.instance is None:
        raise SwarmInputError(
            "INSTANCE", "missing", "give an instance JSON file (see `swarm plan --example`)"
        )
    from swarm import io
    from swarm.planning import Instance, solve

    if args.out is not None:
        io.check_output_file(args.out, flag="--out")
    if not Path(args.instance).exists():
        raise SwarmInputError(
            "INSTANCE", f"cannot read {str(args.instance)!r} (no such file)", "check the path"
        )
    instance = Instance.from_dict(io.read_json(args.instance, field="INSTANCE", what="an instance .json"))
    import numpy as np

    with np.errstate(over="ignore", invalid="ignore"):
        finite = bool(np.isfinite(instance.distances()).all())
    if not finite:
        raise SwarmInputError("positions", "coordinates so large that distances overflow",
                              "give positions in metres (|x| well under 1e150)")  # fmt: skip
    plan = solve(
        instance,
        args.solver,
        time_limit_s=args.time_limit,
        mip_rel_gap=args.mip_rel_gap,
        seed=args.seed,
        formulation=args.formulation,
    )
    data = plan.to_dict()
    if args.out:
        io.write_json(args.out, data)
    else:
        sys.stdout.write(json.dumps(data, indent=2) + "\n")
    if plan.status == "infeasible":
        print(f"swarm plan: infeasible: {plan.reason}", file=sys.stderr)
        return 3
    if not plan.has_plan:
        print(f"swarm plan: no plan: {plan.reason}", file=sys.stderr)
        return 1
    return 0
