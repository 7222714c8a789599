"""Search seeded random tiny instances for one per restriction group whose removal changes the MILP's answer.

Run from the repository root: ``.venv/bin/python tests/data/planning/make_type_instances.py``. For each group
it draws instances from ``numpy.random.default_rng(seed)`` (seed 0, 1, ...) with varied ranges, capacities and
item mixes, solves the paper's model (no extra cuts) with and without the group, and writes the first instance
where the optimum drops (or an infeasible instance becomes feasible) to ``types/<group>.json``, recording the
seed and both answers under ``_found``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from swarm.io import write_json
from swarm.planning.backends import solve_highs
from swarm.planning.instance import Instance
from swarm.planning.milp import RESTRICTIONS, build_model

OUT = Path(__file__).parent / "types"


def draw(rng: np.random.Generator) -> Instance:
    n_r = int(rng.integers(1, 4))
    n_h = int(rng.integers(1, 3))
    n_v = int(rng.integers(1, 4))
    side = 100.0
    pts = rng.uniform(0, side, size=(n_r + n_h + n_v, 2)).round(0)
    rng_m = float(rng.choice([80.0, 120.0, 200.0, 400.0]))
    cap = float(rng.choice([0.5, 1.0, 1.5, 3.0]))
    kinds = [{}, {"medkit": 1}, {"medkit": 2}, {"water": 1}, {"water": -1}, {"medkit": 1, "water": -1}]
    return Instance.from_dict(
        {
            "name": "type-search",
            "items": {"medkit": {"weight": 0.5}, "water": {"weight": 1.0}},
            "drones": [
                {
                    "name": f"q{h + 1}",
                    "start": pts[n_r + h].tolist(),
                    "capacity": cap,
                    "max_range": rng_m,
                    "charge": float(rng.choice([0.3, 0.6, 1.0])),
                    "load": {"medkit": int(rng.integers(0, 3))} if cap >= 1.0 else {},
                }
                for h in range(n_h)
            ],
            "stations": [{"name": f"v{k + 1}", "position": pts[n_r + n_h + k].tolist()} for k in range(n_v)],
            "requests": [
                {
                    "name": f"r{i + 1}",
                    "position": pts[i].tolist(),
                    "items": kinds[int(rng.integers(len(kinds)))],
                }
                for i in range(n_r)
            ],
        }
    )


def answer(inst: Instance, skip: set[str]) -> float | None:
    res = solve_highs(build_model(inst, skip=skip), time_limit_s=20)
    return res.objective if res.status == "optimal" else None if res.status == "infeasible" else float("nan")


def main(groups: list[str]) -> None:
    for group in groups:
        for seed in range(400):
            inst = draw(np.random.default_rng(seed))
            full = answer(inst, {"extra_cuts"})
            if full is not None and np.isnan(full):
                continue
            relaxed = answer(inst, {"extra_cuts", group})
            if relaxed is None or np.isnan(relaxed):
                continue
            if full is None or relaxed < full - 1e-3:
                data = inst.to_dict()
                data["_found"] = {"seed": seed, "optimum": full, "without_" + group: relaxed}
                write_json(OUT / f"{group}.json", data)
                print(group, seed, full, relaxed, flush=True)
                break
        else:
            print(group, "none found", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:] or [g for g in RESTRICTIONS if g not in ("bounds", "extra_cuts", "additional_limits")])
