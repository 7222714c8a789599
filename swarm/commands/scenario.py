"""``swarm scenario [FILE] [--default]``: validate a scenario file, or print the embedded default."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", nargs="?", type=Path, help="scenario TOML to validate")
    parser.add_argument("--default", action="store_true", help="print the embedded default scenario TOML")


def run(args: argparse.Namespace) -> int:
    from importlib import resources

    from swarm.errors import SwarmInputError
    from swarm.scenario import Scenario

    if args.default:
        print(resources.files("swarm").joinpath("scenarios", "default.toml").read_text("utf-8"), end="")
        return 0
    if args.file is None:
        raise SwarmInputError("FILE", "no scenario given", "pass a scenario .toml or --default")
    sc = Scenario.from_file(args.file)
    print(f"{args.file}: ok: {sc.name}: {len(sc.drones)} drones, {len(sc.stations)} stations, "
          f"{len(sc.buildings)} buildings, {len(sc.requests)} requests")  # fmt: skip
    return 0
