"""``swarm sdf --airframe seed|quad_sim|PATH``: print the generated SDF of an airframe."""

from __future__ import annotations

import argparse
import sys

from swarm.commands import _checks


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--airframe",
        default="seed",
        help="preset name (seed, quad_sim) or path to an airframe .toml (default seed)",
    )
    parser.add_argument(
        "--model-name", default="quadrotor", help="name of the SDF <model> (default quadrotor)"
    )


def run(args: argparse.Namespace) -> int:

    airframe = _checks.load_airframe(args.airframe)
    sys.stdout.write(airframe.to_sdf(model_name=args.model_name))
    return 0
