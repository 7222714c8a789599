"""Argparse ``type=`` functions: a flag's value is checked when the command line is parsed, before any work.

A bad value stops as one line naming the flag (``swarm: error: --seed: -1 is not a seed; give an integer
0..9223372036854775807; see `swarm run --help```), like a bad field in a file.
"""

from __future__ import annotations

import argparse
import math

MAX_SEED = 2**63 - 1  # swarm.scenario.MAX_SEED (not imported: parsers stay cheap)
MAX_DURATION_S = 86_400.0  # swarm.scenario.MAX_DURATION_S
MAX_DRONES = 100_000  # swarm.scenario.MAX_DRONES


def _int(text: str) -> int:
    try:
        return int(str(text).strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def _float(text: str) -> float:
    try:
        value = float(str(text).strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def int_range(lo: int, hi: int, what: str = "a value"):
    """An integer in ``lo..hi``."""

    def parse(text: str) -> int:
        value = _int(text)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{value} is not {what}; give an integer {lo}..{hi}")
        return value

    parse.__name__ = what
    return parse


def float_range(lo: float, hi: float, what: str = "a value", *, lo_open: bool = False, hi_open: bool = False):
    """A finite number in ``[lo, hi]`` (open ends with ``lo_open`` / ``hi_open``)."""

    def parse(text: str) -> float:
        value = _float(text)
        if (value <= lo if lo_open else value < lo) or (value >= hi if hi_open else value > hi):
            left, right = "(" if lo_open else "[", ")" if hi_open else "]"
            raise argparse.ArgumentTypeError(
                f"{value:g} is not {what}; give a number in {left}{lo:g}, {hi:g}{right}"
            )
        return value

    parse.__name__ = what
    return parse


seed = int_range(0, MAX_SEED, "a seed")
fleet_size = int_range(1, MAX_DRONES, "a fleet size")
duration_s = float_range(0.0, MAX_DURATION_S, "a duration in seconds", lo_open=True)


def load_airframe(name: str, flag: str = "--airframe"):
    """``Airframe.load(name)``, with a problem of the file reported under the flag's name."""
    from swarm.errors import SwarmInputError
    from swarm.world.airframe import Airframe

    try:
        return Airframe.load(name)
    except SwarmInputError as exc:
        if exc.field in ("airframe", "name_or_path"):
            raise SwarmInputError(flag, exc.problem, exc.fix) from None
        raise
