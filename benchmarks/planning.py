"""Planning benchmark: proofs for mid-size fleets, and heuristic vs OR-Tools vs HiGHS from 5 to 1000 requests.

Usage: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/planning.py [--quick] [--paper] [--parts proofs,scale]``

Part ``proofs`` (issue 14): the MILP with HiGHS (``--solver highs``, strengthened formulation) on seeded random
instances (1 km square, 1.8 km range, ``swarm.planning.generate.random_instance``): 8 requests / 3 drones /
2 stations, 5 seeds, 30 s each; 10 requests / 3 drones / 2 stations, 3 seeds, 60 s each. ``--paper`` adds the
paper's formulation as written on the 8-request instances (30 s each) for comparison.

Part ``scale``: seeded city instances (``city_instance``: stations on a grid, requests in neighbourhoods,
battery binding) from 5 to 1000 requests, each solver given the same time limit (10 s up to 10 requests,
20 s up to 50, 60 s beyond): makespan, time to the first plan, time to the best plan, gap to the best dual
bound any solver proved (the MILP's proof, else the combinatorial bound). HiGHS runs up to 12 requests.
The big cases run once. ``--solver auto`` is chosen from this table (``swarm.planning.solve.auto_choice``).

Prints tables and writes ``benchmarks/results/planning.json``.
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
from swarm.planning import solve, validate_plan
from swarm.planning.generate import city_instance, random_instance
from swarm.planning.solve import auto_choice

PROOFS = [((8, 3, 2), 5, 30.0), ((10, 3, 2), 3, 60.0)]
SCALE = [
    (5, 2, 2),
    (10, 3, 2),
    (25, 4, 2),
    (50, 6, 3),
    (100, 12, 4),
    (300, 40, 6),
    (1000, 100, 10),
]
MILP_MAX_REQUESTS = 12


def _limit(n_r: int) -> float:
    return 10.0 if n_r <= 10 else 20.0 if n_r <= 50 else 60.0


def proofs(quick: bool, paper: bool) -> list[dict]:
    rows = []
    for (n_r, n_h, n_v), seeds, limit in PROOFS:
        for seed in range(2 if quick else seeds):
            inst = random_instance(
                np.random.default_rng(1000 * n_r + 100 * n_h + 10 * n_v + seed), n_r, n_h, n_v
            )
            forms = ["strong"] + (["paper"] if paper and n_r == 8 else [])
            for form in forms:
                plan = solve(inst, "highs", time_limit_s=limit, formulation=form)
                validate_plan(inst, plan)
                row = {
                    "requests": n_r,
                    "drones": n_h,
                    "stations": n_v,
                    "seed": seed,
                    "formulation": form,
                    "time_limit_s": limit,
                    "status": plan.status,
                    "seconds": plan.solve_seconds,
                    "makespan_m": plan.makespan,
                    "dual_bound_m": plan.dual_bound,
                    "gap": plan.gap,
                    "nodes": plan.nodes,
                }
                rows.append(row)
                print(
                    f"proof R={n_r:2d} H={n_h} V={n_v} seed={seed} {form:6s}: {plan.status:9s} "
                    f"{plan.solve_seconds:6.1f} s  makespan {plan.makespan:8.1f} m  bound {plan.dual_bound:8.1f} m",
                    flush=True,
                )
    return rows


def scale(quick: bool) -> list[dict]:
    rows = []
    for n_r, n_h, n_v in SCALE[:4] if quick else SCALE:
        inst = city_instance(np.random.default_rng(n_r), n_r, n_h, n_v)
        limit = _limit(n_r)
        solvers = ["heuristic", "ortools"] + (["highs"] if n_r <= MILP_MAX_REQUESTS else [])
        found = {}
        for solver in solvers:
            t0 = time.perf_counter()
            plan = solve(inst, solver, time_limit_s=limit)
            wall = time.perf_counter() - t0
            if plan.has_plan:
                validate_plan(inst, plan)
            found[solver] = (plan, wall)
        best_bound = max(p.dual_bound for p, _ in found.values() if p.dual_bound is not None)
        best_plan = min(p.makespan for p, _ in found.values() if p.makespan is not None)
        for solver, (plan, wall) in found.items():
            gap = None if plan.makespan is None else (plan.makespan - best_bound) / plan.makespan
            row = {
                "requests": n_r,
                "drones": n_h,
                "stations": n_v,
                "solver": solver,
                "time_limit_s": limit,
                "status": plan.status,
                "wall_seconds": wall,
                "makespan_m": plan.makespan,
                "over_best_plan": None if plan.makespan is None else plan.makespan / best_plan,
                "first_plan_seconds": plan.first_plan_seconds,
                "best_plan_seconds": plan.best_plan_seconds,
                "best_dual_bound_m": best_bound,
                "gap_to_best_bound": gap,
                "auto_picks": auto_choice(inst),
            }
            rows.append(row)
            mk = f"{plan.makespan:9.1f}" if plan.makespan is not None else "        -"
            fp = f"{plan.first_plan_seconds:6.2f}" if plan.first_plan_seconds is not None else "     -"
            bp = f"{plan.best_plan_seconds:6.2f}" if plan.best_plan_seconds is not None else "     -"
            gp = f"{gap:6.3f}" if gap is not None else "     -"
            print(
                f"scale R={n_r:4d} H={n_h:3d} V={n_v:2d} {solver:9s} {plan.status:9s} limit {limit:4.0f} s  "
                f"makespan {mk} m  first {fp} s  best {bp} s  gap {gp}  (bound {best_bound:.1f} m)",
                flush=True,
            )
    return rows


def summary(proof_rows: list[dict], scale_rows: list[dict]) -> dict:
    out: dict = {}
    picks = {}
    for r in scale_rows:  # what auto picks now (the thresholds come from this table)
        key = (r["requests"], r["drones"], r["stations"])
        if key not in picks:
            picks[key] = auto_choice(city_instance(np.random.default_rng(key[0]), *key))
        r["auto_picks"] = picks[key]
    out["auto_picks_by_requests"] = {str(k[0]): v for k, v in picks.items()}
    for (n_r, n_h, n_v), _, limit in PROOFS:
        rows = [r for r in proof_rows if r["requests"] == n_r and r["formulation"] == "strong"]
        if rows:
            ok = sum(r["status"] == "optimal" and r["seconds"] <= limit for r in rows)
            out[f"r{n_r}_h{n_h}_v{n_v}_proven_within_{limit:.0f}s"] = f"{ok}/{len(rows)}"
            out[f"r{n_r}_h{n_h}_v{n_v}_median_seconds"] = statistics.median(r["seconds"] for r in rows)
            out[f"r{n_r}_h{n_h}_v{n_v}_max_seconds"] = max(r["seconds"] for r in rows)
        paper = [r for r in proof_rows if r["requests"] == n_r and r["formulation"] == "paper"]
        if paper:
            ok = sum(r["status"] == "optimal" and r["seconds"] <= limit for r in paper)
            out[f"r{n_r}_paper_formulation_proven_within_{limit:.0f}s"] = f"{ok}/{len(paper)}"
    for r in scale_rows:
        if r["requests"] == 300:
            out[f"r300_{r['solver']}_makespan_m"] = r["makespan_m"]
            out[f"r300_{r['solver']}_valid_within_60s"] = r["status"] in ("optimal", "feasible") and (
                r["wall_seconds"] <= 61.0
            )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer seeds, sizes up to 50 requests")
    parser.add_argument("--paper", action="store_true", help="also the paper's formulation on 8 requests")
    parser.add_argument("--parts", default="proofs,scale", help="comma-separated: proofs, scale")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "planning.json")
    args = parser.parse_args()
    parts = set(args.parts.split(","))
    previous = json.loads(args.out.read_text()) if args.out.exists() else {}
    proof_rows = proofs(args.quick, args.paper) if "proofs" in parts else previous.get("proofs", [])
    scale_rows = scale(args.quick) if "scale" in parts else previous.get("scale", [])
    result = {
        "machine": platform.processor() or platform.machine(),
        "proofs": proof_rows,
        "scale": scale_rows,
        "summary": summary(proof_rows, scale_rows),
    }
    for key, value in result["summary"].items():
        print(f"{key:44s} {value}")
    write_json(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
