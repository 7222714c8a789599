"""``swarm figures --out DIR``: reproduce the paper's figures.

Each room registers a producer ``"module:function"`` below; a producer has the signature
``write_figures(out_dir: Path, *, airframe: str, seed: int) -> list[Path]`` and writes PNGs (plus any tables)
atomically into ``out_dir``.
"""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path

from swarm.commands import _checks

#: group name -> "module:function". Groups: control (Figs 12-15), vision (Fig 16), slam (Figs 19-20).
PRODUCERS: dict[str, str] = {
    "control": "swarm.figures.control:write_figures",
    "vision": "swarm.figures.vision:write_figures",
    "slam": "swarm.figures.slam:write_figures",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument(
        "--only", choices=sorted(PRODUCERS), action="append", help="produce only this group (repeatable)"
    )
    parser.add_argument(
        "--airframe",
        action="append",
        help="airframe preset(s) for the control figures (default: seed and quad_sim)",
    )
    parser.add_argument("--seed", type=_checks.seed, default=0, help="random seed (default 0)")


def run(args: argparse.Namespace) -> int:
    from swarm.io import check_output_dir

    check_output_dir(args.out, flag="--out")
    groups = args.only or list(PRODUCERS)
    airframes = args.airframe or ["seed", "quad_sim"]
    for name in airframes:
        _checks.load_airframe(name)  # a bad --airframe stops here, before any figure
    written: list[Path] = []
    for group in groups:
        module_name, func_name = PRODUCERS[group].split(":")
        func = getattr(importlib.import_module(module_name), func_name)
        for airframe in airframes if group == "control" else airframes[:1]:
            out = Path(args.out) / group / (airframe if group == "control" else "")
            written += func(out, airframe=airframe, seed=args.seed)
    for path in written:
        print(path)
    return 0
