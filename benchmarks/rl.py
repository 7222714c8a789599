"""RL benchmark: parameter-shared PPO on the two-drone delivery task against the random policies.

Run: ``.venv/bin/python benchmarks/rl.py [--steps N] [--seed S]`` (needs the ``rl`` extra). It is
``examples/train_ppo.py --benchmark``: trains for a fixed number of agent steps with a fixed seed, evaluates
the deterministic policy and two random policies on the same episode seeds, writes
``benchmarks/results/rl.json`` and ``benchmarks/results/rl_learning_curve.png`` and prints a table.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "train_ppo.py"


def main(argv: list[str] | None = None) -> int:
    spec = importlib.util.spec_from_file_location("train_ppo", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    args = list(sys.argv[1:] if argv is None else argv)
    return module.main(["--benchmark", *args])


if __name__ == "__main__":
    raise SystemExit(main())
