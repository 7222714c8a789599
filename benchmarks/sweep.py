"""Sweep throughput: missions per minute serially, with Ray and with local processes on this machine's cores,
the speed-up Ray gives (measured in the same run), and the per-mission overhead Ray adds; plus a 2-iteration
smoke run of ``examples/train_rllib.py``.

Run: ``.venv/bin/python benchmarks/sweep.py`` (writes ``benchmarks/results/sweep.json``).

Every mission is ``--max-duration`` simulated seconds of the small test world (``tests/scenarios/small.toml``),
scripted, the same seeds in every phase (the rows are checked equal across phases).

* ``serial``: the missions one after another in this process, after one warm-up mission (imports, caches).
* ``ray``: a local Ray with ``--workers`` CPUs; its start-up and the first mission on each worker (worker
  processes import Drake) are timed apart, then the missions run as parallel tasks. Speed-up = Ray's missions
  per minute / serial missions per minute.
* Ray overhead per mission: the same missions submitted one at a time (each waits for the previous): driver
  wall time minus the time spent inside the missions, per mission; and the round trip of an empty task.
* ``processes``: a spawn ``ProcessPoolExecutor`` with ``--workers`` processes, cold (worker start included).

The machine is shared: the 1-minute load average is recorded before and after.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "tests" / "scenarios" / "small.toml"


def _tasks(seeds, max_duration_s):
    from swarm.scenario import Scenario
    from swarm.sweep.grid import build_tasks, build_variants

    variants = build_variants(Scenario.load(SMALL), ())
    return build_tasks(variants, tuple(seeds), env_kwargs={"max_duration_s": max_duration_s})


def _deterministic(rows):
    from swarm.sweep.task import NONDETERMINISTIC

    return [{k: v for k, v in r.items() if k not in NONDETERMINISTIC} for r in rows]


def bench_serial(tasks, warm):
    from swarm.sweep.task import run_task

    run_task(warm)
    t0 = time.perf_counter()
    rows = [run_task(t) for t in tasks]
    return time.perf_counter() - t0, rows


def bench_ray(tasks, warm_tasks, workers):
    import ray

    from swarm.sweep.task import run_task

    t0 = time.perf_counter()
    ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False)
    init_s = time.perf_counter() - t0
    try:
        remote = ray.remote(num_cpus=1, max_retries=2)(run_task)
        t0 = time.perf_counter()
        ray.get([remote.remote(t) for t in warm_tasks])
        warm_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        rows = ray.get([remote.remote(t) for t in tasks])
        parallel_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        seq_rows = [ray.get(remote.remote(t)) for t in tasks]
        seq_s = time.perf_counter() - t0
        inside_s = sum(r["wall_time_s"] for r in seq_rows)

        @ray.remote(num_cpus=1)
        def noop(x):
            return x

        ray.get(noop.remote(0))
        n_noop = 200
        t0 = time.perf_counter()
        for k in range(n_noop):
            ray.get(noop.remote(k))
        noop_s = (time.perf_counter() - t0) / n_noop
    finally:
        ray.shutdown()
    return {
        "init_s": init_s,
        "warmup_s": warm_s,
        "parallel_s": parallel_s,
        "sequential_s": seq_s,
        "inside_missions_s": inside_s,
        "overhead_per_mission_s": (seq_s - inside_s) / len(tasks),
        "empty_task_round_trip_s": noop_s,
        "rows": rows,
        "seq_rows": seq_rows,
    }


def bench_processes(tasks, workers):
    from swarm.sweep.runners import ProcessRunner

    rows = {}
    t0 = time.perf_counter()
    ProcessRunner(workers).run(tasks, lambda task, row: rows.__setitem__(task.index, row))
    return time.perf_counter() - t0, [rows[t.index] for t in tasks]


def bench_rllib(iterations):
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, str(ROOT / "examples" / "train_rllib.py"), str(SMALL), "--iterations", str(iterations),
               "--batch-size", "200", "--minibatch-size", "100", "--epochs", "2", "--max-duration", "5",
               "--num-cpus", "2", "--out", tmp]  # fmt: skip
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            return {"ok": False, "wall_s": wall, "error": proc.stderr[-2000:]}
        import json

        out = json.loads((Path(tmp) / "train_rllib.json").read_text())
        return {"ok": True, "wall_s": wall, "history": out["history"], "checkpoint_written": True}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--missions", type=int, default=16, help="missions per phase")
    parser.add_argument("--max-duration", type=float, default=10.0, help="simulated seconds per mission")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--no-rllib", action="store_true", help="skip the RLlib smoke run")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "sweep.json")
    args = parser.parse_args(argv)

    from swarm.io import write_json

    load0 = os.getloadavg()[0]
    n = args.missions
    tasks = _tasks(range(n), args.max_duration)
    warm = _tasks(range(1000, 1000 + args.workers), args.max_duration)
    serial_s, serial_rows = bench_serial(tasks, warm[0])
    ray_res = bench_ray(tasks, warm, args.workers)
    proc_s, proc_rows = bench_processes(tasks, args.workers)
    rllib = None if args.no_rllib else bench_rllib(2)
    load1 = os.getloadavg()[0]

    same = _deterministic(serial_rows) == _deterministic(ray_res["rows"]) == _deterministic(proc_rows)
    same = same and _deterministic(ray_res["seq_rows"]) == _deterministic(serial_rows)
    differing = sorted(
        {
            k
            for rows in (ray_res["rows"], ray_res["seq_rows"], proc_rows)
            for a, b in zip(_deterministic(serial_rows), _deterministic(rows))
            for k in a
            if a.get(k) != b.get(k)
        }
    )
    sim_s = {
        name: sum(r["sim_time_s"] or 0.0 for r in rows) / n
        for name, rows in (("serial", serial_rows), ("ray", ray_res["rows"]), ("processes", proc_rows))
    }
    per_min = {
        "serial": 60.0 * n / serial_s,
        "ray": 60.0 * n / ray_res["parallel_s"],
        "processes (cold)": 60.0 * n / proc_s,
    }
    mission_s = serial_s / n
    print(f"{n} missions of {args.max_duration:g} s simulated (small world), {args.workers} workers, "
          f"load {load0:.2f} -> {load1:.2f}; rows identical across runners: {same}")  # fmt: skip
    if not same:  # e.g. the code changed on disk while the benchmark ran (workers import it later)
        print(f"  differing columns: {', '.join(differing)}; mean simulated s per mission: {sim_s}")
    print(f"{'runner':18s} {'wall s':>8s} {'missions/min':>13s} {'speed-up':>9s}")
    walls = {"serial": serial_s, "ray": ray_res["parallel_s"], "processes (cold)": proc_s}
    for name, rate in per_min.items():
        print(f"{name:18s} {walls[name]:8.2f} {rate:13.1f} {rate / per_min['serial']:9.2f}")
    print(f"ray start-up {ray_res['init_s']:.1f} s; first mission on {args.workers} fresh workers "
          f"{ray_res['warmup_s']:.1f} s")  # fmt: skip
    ov = ray_res["overhead_per_mission_s"]
    print(f"ray overhead per mission {1e3 * ov:.1f} ms ({100 * ov / mission_s:.1f} % of a {mission_s:.2f} s mission); "
          f"empty task round trip {1e3 * ray_res['empty_task_round_trip_s']:.2f} ms")  # fmt: skip
    if rllib is not None:
        if rllib["ok"]:
            last = rllib["history"][-1]
            print(f"rllib smoke: {len(rllib['history'])} PPO iterations in {rllib['wall_s']:.1f} s (Ray start incl.), "
                  f"{last['env_steps']:.0f} env steps, return mean {last['episode_return_mean']:.3f}")  # fmt: skip
        else:
            print(f"rllib smoke FAILED after {rllib['wall_s']:.1f} s:\n{rllib['error']}")
    write_json(
        args.out,
        {
            "missions": n,
            "max_duration_s": args.max_duration,
            "scenario": "tests/scenarios/small.toml",
            "workers": args.workers,
            "cpu_count": os.cpu_count(),
            "load_average_1min": [load0, load1],
            "rows_identical": same,
            "differing_columns": differing,
            "mean_sim_time_s": sim_s,
            "wall_s": walls,
            "missions_per_min": per_min,
            "speedup_ray_vs_serial": per_min["ray"] / per_min["serial"],
            "speedup_processes_vs_serial": per_min["processes (cold)"] / per_min["serial"],
            "serial_mission_s": mission_s,
            "ray": {k: v for k, v in ray_res.items() if not k.endswith("rows")},
            "rllib_smoke": rllib,
        },
    )
    print(f"wrote {args.out}")
    return 0 if same and (rllib is None or rllib["ok"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
