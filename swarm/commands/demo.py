"""``swarm demo [--out DIR] [--meshcat]``: the embedded default mission, scripted (the README's main command)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, default=Path("runs/demo"), help="output directory (default runs/demo)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--meshcat", action="store_true", help="keep a live meshcat view (prints its URL)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from swarm.commands import run as run_cmd

    ns = argparse.Namespace(
        scenario=None, policy="scripted", seed=args.seed, meshcat=args.meshcat, out=args.out, num_drones=None,
        max_duration=None, solver="auto", no_replay=False, quiet=args.quiet,
    )  # fmt: skip
    return run_cmd.run(ns)
