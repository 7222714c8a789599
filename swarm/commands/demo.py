"""``swarm demo [--out DIR] [--meshcat]``: the embedded default mission, scripted (the README's main command)."""

from __future__ import annotations

import argparse
from pathlib import Path

from swarm.commands import _checks


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from swarm.commands.run import add_view_arguments

    parser.add_argument(
        "--out", type=Path, default=Path("runs/demo"), help="output directory (default runs/demo)"
    )
    parser.add_argument("--seed", type=_checks.seed, default=0, help="episode seed, 0..2**63-1 (default 0)")
    add_view_arguments(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from swarm.commands import run as run_cmd

    ns = argparse.Namespace(
        scenario=None, policy="scripted", seed=args.seed, meshcat=args.meshcat, out=args.out, num_drones=None,
        max_duration=None, solver="auto", no_replay=False, quiet=args.quiet, force=args.force,
        meshcat_host=args.meshcat_host,
    )  # fmt: skip
    return run_cmd.run(ns)
