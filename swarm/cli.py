"""The ``swarm`` command line.

Each subcommand lives in its own module under :mod:`swarm.commands` and provides two functions:

* ``add_arguments(parser: argparse.ArgumentParser) -> None`` (cheap; no heavy imports), and
* ``run(args: argparse.Namespace) -> int`` (the exit status).

Exit statuses: 0 success, 1 a check failed (``verify``), 2 bad input (one line on stderr naming the field or
flag and the fix, before any work starts), 3 an infeasible planning instance, 130 interrupted by SIGINT
(Ctrl-C), 143 stopped by SIGTERM (both after writing the partial outputs).
"""

from __future__ import annotations

import argparse
import functools
import importlib
import sys
from collections.abc import Sequence

from swarm.errors import SwarmInputError

#: subcommand -> (module under swarm.commands, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("demo", "fly the embedded default delivery mission (scripted) and write its outputs"),
    "run": ("run", "fly a scenario TOML with a scripted or random policy"),
    "plan": ("plan", "solve a pickup-and-delivery instance (the paper's MILP) and print the plan"),
    "slam": ("slam", "run EKF-SLAM or iSAM2 on a dataset (.npz or Victoria Park)"),
    "verify": ("verify", "verify the closed loop's stability with Drake and write a report"),
    "figures": ("figures", "reproduce the paper's figures (control, vision, SLAM)"),
    "sweep": ("sweep", "run seeded Monte Carlo missions (Ray or local processes)"),
    "sdf": ("sdf", "print the generated SDF of an airframe"),
    "airframe": ("airframe", "print an airframe's mass properties, propulsion and section 2 requirements"),
    "scenario": ("scenario", "validate a scenario TOML file, or print the embedded default"),
}


class _UsageError(Exception):
    """A bad command line, reported as one line like every other bad input."""

    def __init__(self, prog: str, message: str) -> None:
        self.prog = prog
        super().__init__(message)

    def line(self) -> str:
        text = " ".join(str(self).split())
        if text.startswith("argument "):  # "argument --seed: invalid int value: 'x'" -> "--seed: ..."
            text = text[len("argument ") :]
        return f"{text}; see `{self.prog} --help`"


class _Parser(argparse.ArgumentParser):
    """An argparse parser whose errors are one line (``swarm: error: --flag: problem; see ...``), exit 2."""

    def error(self, message: str):  # type: ignore[override]
        raise _UsageError(self.prog, message)


def _load(name: str):
    module_name, _ = COMMANDS[name]
    return importlib.import_module(f"swarm.commands.{module_name}")


@functools.cache
def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """Build the parser; with ``only``, import just that subcommand's module (fast start-up)."""
    parser = _Parser(prog="swarm", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if only is None or only == name:
            try:
                _load(name).add_arguments(p)
            except ModuleNotFoundError as exc:  # a room not built yet
                p.set_defaults(_missing=str(exc))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``swarm`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    only = argv[0] if argv and argv[0] in COMMANDS else None
    parser = build_parser(only)
    try:
        args = parser.parse_args(argv)
    except _UsageError as exc:
        if exc.prog == "swarm" and only:  # e.g. unrecognized arguments after a subcommand
            exc.prog = f"swarm {only}"
        print(f"swarm: error: {exc.line()}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return exc.code if isinstance(exc.code, int) else 0
    if not args.command:
        parser.print_help()
        return 2
    if getattr(args, "_missing", None):
        print(f"swarm: error: '{args.command}' is not available: {args._missing}", file=sys.stderr)
        return 2
    try:
        return int(_load(args.command).run(args) or 0)
    except SwarmInputError as exc:
        print(f"swarm: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # SIGINT, or SIGTERM as swarm.signals.Interrupted
        from swarm.signals import exit_code

        print("swarm: interrupted", file=sys.stderr)
        return exit_code(exc)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
