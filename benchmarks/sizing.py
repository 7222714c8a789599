"""Cost of building and flying the Drake delivery world, to fit the size guard (:mod:`swarm.sizing`).

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/sizing.py [--sizes 10 30 100] [--sim-s 0.5]``
(writes ``benchmarks/results/sizing.json``). Each fleet size runs in a fresh subprocess (so the peak resident
memory is that size's alone): the embedded default scenario resized with ``num_drones``, ``DeliveryEnv`` built
and reset (the Drake diagram), then ``sim_s`` simulated seconds of hover steps (empty action dicts). Reported:
peak RSS (MiB), build wall and CPU time (s), wall and CPU time per simulated second (the CPU times are what
the constants are fitted to: on a shared machine the wall times grow with the load), and the estimate of :func:`swarm.sizing.estimate`
for the same scenario beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def _one(n: int, sim_s: float) -> dict:
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    from swarm.env.delivery import DeliveryEnv

    imported = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t0, c0 = time.perf_counter(), time.process_time()
    env = DeliveryEnv(None, num_drones=n, record=False)
    env.reset(seed=0)
    build_s, build_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    built = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    steps = max(1, int(round(sim_s / env.dt_s)))
    t1, c1 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        env.step({})
    step_s, step_cpu_s = time.perf_counter() - t1, time.process_time() - c1
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {
        "num_drones": n,
        "rss_start_bytes": base,
        "rss_after_import_bytes": imported,
        "rss_after_build_bytes": built,
        "rss_peak_bytes": peak,
        "build_wall_s": build_s,
        "build_cpu_s": build_cpu_s,
        "cpu_per_sim_s": step_cpu_s / (steps * env.dt_s),
        "sim_s": steps * env.dt_s,
        "wall_per_sim_s": step_s / (steps * env.dt_s),
        "load_avg_1min": os.getloadavg()[0],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 30, 100])
    parser.add_argument("--sim-s", type=float, default=0.5)
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one is not None:
        print(json.dumps(_one(args.one, args.sim_s)))
        return
    from swarm.scenario import Scenario, with_num_drones
    from swarm.sizing import estimate

    rows = []
    print(
        "| drones | peak RSS MiB | est. MiB | build CPU s (wall) | est. build s | CPU s per sim s (wall) | est. |"
    )
    print("|---|---|---|---|---|---|---|")
    for n in args.sizes:
        out = subprocess.run(
            [sys.executable, __file__, "--one", str(n), "--sim-s", str(args.sim_s)],
            check=True, capture_output=True, text=True,
        )  # fmt: skip
        row = json.loads(out.stdout.strip().splitlines()[-1])
        est = estimate(with_num_drones(Scenario.default(), n), backend="drake")
        row["estimate"] = est.to_dict()
        rows.append(row)
        print(
            f"| {n} | {row['rss_peak_bytes'] / 2**20:.0f} | {est.memory_bytes / 2**20:.0f} | "
            f"{row['build_cpu_s']:.2f} ({row['build_wall_s']:.2f}) | {est.build_wall_s:.2f} | "
            f"{row['cpu_per_sim_s']:.2f} ({row['wall_per_sim_s']:.2f}) | {est.wall_per_sim_s:.2f} |",
            flush=True,
        )
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "sizing.json").write_text(json.dumps({"rows": rows}, indent=2) + "\n", "utf-8")


if __name__ == "__main__":
    main()
