"""The fast physics path (:mod:`swarm.world.fleet_physics`) in a city: cost per drone-step against the box count.

Run: ``.venv/bin/python benchmarks/fast_physics_city.py`` (writes ``benchmarks/results/fast_physics_city.json``).
Compare two checkouts with ``PYTHONPATH=<checkout>`` on the same command.

A square grid of ``side x side`` buildings (8 m x 8 m x 10 m, on a 12 m pitch) with 1000 ``seed`` drones in
the streets: every other drone hovers at 2 m on its hover rotor speeds, the rest rest on the ground with
their rotors off (their legs in contact). The physics advances in 10 ms calls (as the env's Python loop calls
it; the fused loop of :mod:`swarm.env.fleet_loop` takes its broad phase once per 0.1 s step instead). Reported:
process CPU time per drone per 0.1 s of simulated time (``us/drone-step``), best of ``--repeats``, and the
1-minute load average (the machine is shared).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def run(side: int, n: int, repeats: int) -> dict:
    from swarm.world.airframe import Airframe
    from swarm.world.fleet_physics import FleetPhysics
    from swarm.world.plant import BoxObstacle

    af = Airframe.preset("seed")
    pitch = 12.0
    boxes = [
        BoxObstacle((pitch * i, pitch * j, 5.0), (8.0, 8.0, 10.0)) for i in range(side) for j in range(side)
    ]
    rng = np.random.default_rng(0)
    poses = [(pitch * rng.integers(side) + 6.0, rng.uniform(0, pitch * side), 2.0 if k % 2 else 0.1, 0.0)
             for k in range(n)]  # fmt: skip
    fp = FleetPhysics([af] * n, poses, buildings=boxes)
    fp.reset(0)
    cmd = np.tile(af.hover_rotor_speeds_rad_s(), (n, 1)) * (np.arange(n) % 2)[:, None]
    fp.set_rotor_speeds(cmd)
    fp.advance(0.01, cmd)  # compile / load outside the timing
    best = np.inf
    for _ in range(repeats):
        t = time.process_time()
        for _ in range(10):
            fp.advance(round(fp.time_s + 0.01, 10), cmd)
        best = min(best, time.process_time() - t)
    return {"boxes": len(boxes), "drones": n, "us_per_drone_step_cpu": 1e6 * best / n,
            "load_average_1min": os.getloadavg()[0]}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Fast physics cost per drone-step against the city's box count")
    p.add_argument("--sides", type=int, nargs="+", default=[2, 10, 20], help="buildings per side of the grid")
    p.add_argument("--drones", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", type=Path, default=RESULTS / "fast_physics_city.json")
    a = p.parse_args(argv)
    rows = [run(s, a.drones, a.repeats) for s in a.sides]
    print("| boxes | drones | us/drone-step (cpu) |")
    print("|---|---|---|")
    for r in rows:
        print(f"| {r['boxes']} | {r['drones']} | {r['us_per_drone_step_cpu']:.1f} |")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(rows, indent=2))
    tmp.replace(a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
