"""Planning benchmark: the paper's MILP with HiGHS and Drake's branch-and-bound, and the heuristic.

Usage: ``.venv/bin/python benchmarks/planning.py [--quick] [--seeds N]``

Part 1: seeded random instances (3-12 requests, 1-4 drones, 1-3 stations; 1 km square, 1.8 km range):
time to proven optimum and final gap with ``highs`` (warm-started by the heuristic) and ``drake-bnb``
(small instances only), and the heuristic's makespan over the optimum.
Part 2: 25, 50 and 100 requests with the heuristic (``auto``: heuristic plus HiGHS polish when the model
is small enough) within 60 s: makespan and the best dual bound.
Aims (issue 7): every instance up to 6 requests optimal within 10 s with ``highs``; 8 requests, 3 drones,
2 stations within 30 s; 100 requests planned within 60 s.
Prints a table and writes ``benchmarks/results/planning.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from swarm.io import write_json
from swarm.planning import solve
from swarm.planning.generate import random_instance
from swarm.planning.heuristic import solve_heuristic

SMALL = [(3, 1, 1), (4, 2, 1), (5, 2, 2), (6, 2, 2), (6, 3, 2), (6, 4, 3), (8, 3, 2), (10, 3, 3), (12, 4, 3)]
LARGE = [(25, 3, 2), (50, 4, 3), (100, 4, 3)]
BNB_MAX_REQUESTS = 5


def run(seeds: int, quick: bool, large_only: bool = False, previous: dict | None = None) -> dict:
    rows = list(previous["small"]) if large_only and previous else []
    small = [] if large_only else SMALL[:5] if quick else SMALL
    for n_r, n_h, n_v in small:
        for seed in range(seeds):
            rng = np.random.default_rng(1000 * n_r + 100 * n_h + 10 * n_v + seed)
            inst = random_instance(rng, n_r, n_h, n_v)
            limit = 10.0 if n_r <= 6 else 30.0 if n_r <= 8 else 60.0
            t0 = time.perf_counter()
            heur = solve_heuristic(inst, time_limit_s=5.0, rounds=20)
            heur_s = time.perf_counter() - t0
            hp = solve(inst, "highs", time_limit_s=limit)
            row = {
                "requests": n_r,
                "drones": n_h,
                "stations": n_v,
                "seed": seed,
                "time_limit_s": limit,
                "highs_status": hp.status,
                "highs_seconds": hp.solve_seconds,
                "highs_makespan_m": hp.makespan,
                "highs_gap": hp.gap,
                "highs_nodes": hp.nodes,
                "highs_dual_bound_m": hp.dual_bound,
                "heuristic_makespan_m": None if heur is None else heur.makespan,
                "heuristic_seconds": heur_s,
                "heuristic_over_best": None
                if heur is None or not hp.makespan
                else heur.makespan / hp.makespan,
            }
            if n_r <= BNB_MAX_REQUESTS:
                bp = solve(inst, "drake-bnb", time_limit_s=limit)
                row.update(
                    bnb_status=bp.status,
                    bnb_seconds=bp.solve_seconds,
                    bnb_makespan_m=bp.makespan,
                    bnb_gap=bp.gap,
                )
            rows.append(row)
            print(_fmt(row), flush=True)
    large = []
    for n_r, n_h, n_v in LARGE[:1] if quick else LARGE:
        rng = np.random.default_rng(7 + n_r)
        inst = random_instance(
            rng, n_r, n_h, n_v, side_m=2000.0, max_range_m=3000.0, serviceable=True, max_tries=1000
        )
        plan = solve(inst, "auto", time_limit_s=60.0)
        entry = {
            "requests": n_r,
            "drones": n_h,
            "stations": n_v,
            "solver": plan.solver,
            "status": plan.status,
            "seconds": plan.solve_seconds,
            "makespan_m": plan.makespan,
            "dual_bound_m": plan.dual_bound,
            "gap": plan.gap,
        }
        large.append(entry)
        print(
            f"large R={n_r:3d} H={n_h} V={n_v}: {plan.solver:16s} {plan.status:9s} {plan.solve_seconds:6.1f} s "
            f"makespan {plan.makespan or float('nan'):8.1f} m  bound {plan.dual_bound or float('nan'):8.1f} m  "
            f"gap {plan.gap if plan.gap is not None else float('nan'):.3f}",
            flush=True,
        )
    summary = _summary(rows, large)
    return {
        "machine": platform.processor() or platform.machine(),
        "small": rows,
        "large": large,
        "summary": summary,
    }


def _fmt(row: dict) -> str:
    text = (
        f"R={row['requests']:2d} H={row['drones']} V={row['stations']} s={row['seed']}: "
        f"highs {row['highs_status']:9s} {row['highs_seconds']:6.2f} s gap {row['highs_gap'] or 0:.4f} "
        f"nodes {row['highs_nodes'] if row['highs_nodes'] is not None else '-':>6}"
    )
    if row.get("heuristic_over_best"):
        text += f" | heur/best {row['heuristic_over_best']:.3f}"
    if "bnb_status" in row:
        text += f" | drake-bnb {row['bnb_status']:9s} {row['bnb_seconds']:6.2f} s"
    return text


def _summary(rows: list[dict], large: list[dict]) -> dict:
    def ok(r):
        return r["highs_status"] == "optimal"

    upto6 = [r for r in rows if r["requests"] <= 6]
    at8 = [r for r in rows if r["requests"] == 8 and r["drones"] == 3 and r["stations"] == 2]
    ratio = [r["heuristic_over_best"] for r in rows if r["heuristic_over_best"]]
    return {
        "upto6_all_optimal_within_10s": all(ok(r) and r["highs_seconds"] <= 10.0 for r in upto6),
        "upto6_max_seconds": max((r["highs_seconds"] for r in upto6), default=None),
        "r8_h3_v2_optimal_within_30s": f"{sum(ok(r) and r['highs_seconds'] <= 30 for r in at8)}/{len(at8)}",
        "r8_h3_v2_median_seconds": statistics.median([r["highs_seconds"] for r in at8]) if at8 else None,
        "heuristic_over_best_median": statistics.median(ratio) if ratio else None,
        "heuristic_over_best_max": max(ratio) if ratio else None,
        "r100_planned_within_60s": any(e["requests"] == 100 and e["seconds"] <= 60.0 for e in large),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="instances per size (default 3)")
    parser.add_argument("--quick", action="store_true", help="small sizes and one large instance only")
    parser.add_argument("--large-only", action="store_true", help="rerun part 2, keep part 1 from --out")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "planning.json")
    args = parser.parse_args()
    previous = json.loads(args.out.read_text()) if args.large_only and args.out.exists() else None
    result = run(args.seeds, args.quick, args.large_only, previous)
    for key, value in result["summary"].items():
        print(f"{key:32s} {value}")
    write_json(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
