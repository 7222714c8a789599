"""``swarm verify``: verify the closed loop's stability with Drake and write a report (exit 1 if a check fails)."""

from __future__ import annotations

import argparse
from pathlib import Path

from swarm.commands import _checks


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--airframe", default="seed", help="airframe preset or TOML file (default seed)")
    parser.add_argument("--gains-file", type=Path, help="controller gains TOML (default: the preset's gains)")
    parser.add_argument(
        "--gain-scale",
        type=float,
        default=1.0,
        help="multiply every feedback gain (robustness checks; default 1)",
    )
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument(
        "--seed", type=_checks.seed, default=0, help="seed of the region-of-attraction samples"
    )
    parser.add_argument("--no-roa", action="store_true", help="skip the region-of-attraction simulations")
    parser.add_argument(
        "--strict-requirements", action="store_true", help="also fail when a section 2 requirement row fails"
    )


def run(args: argparse.Namespace) -> int:
    import math

    from swarm.agents.control import ControlGains
    from swarm.errors import SwarmInputError
    from swarm.io import check_output_dir
    from verification.report import analyse, write_report

    check_output_dir(args.out, flag="--out")
    airframe = _checks.load_airframe(args.airframe)
    if args.gains_file:
        gains = ControlGains.from_file(args.gains_file)
    else:
        try:
            gains = ControlGains.preset(airframe.name)
        except SwarmInputError:
            raise SwarmInputError(
                "--gains-file", f"airframe {airframe.name!r} has no preset gains", "give --gains-file"
            ) from None
    if not math.isfinite(args.gain_scale) or args.gain_scale <= 0:
        raise SwarmInputError(
            "--gain-scale", f"must be a positive number, got {args.gain_scale}", "e.g. 1 or 10"
        )
    if args.gain_scale != 1.0:
        gains = gains.scaled(args.gain_scale)
    result = analyse(
        airframe, gains, seed=args.seed, roa=not args.no_roa, strict_requirements=args.strict_requirements
    )
    for path in write_report(result, args.out):
        print(path)
    failed = [c for c in result["checks"] if not c["pass"]]
    for c in result["checks"]:
        print(f"{'PASS' if c['pass'] else 'FAIL'}  {c['name']}: {c['detail']}")
    print(
        f"verdict: {'PASS' if not failed else 'FAIL'} ({len(failed)} of {len(result['checks'])} checks failed)"
    )
    return 1 if failed else 0
