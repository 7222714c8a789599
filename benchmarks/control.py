"""Cost of one controller update: the numpy cascaded PID against the numba kernel, at 1 to 1000 drones.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/control.py`` (writes ``benchmarks/results/control.json``).

Each case is the ``seed`` airframe with its mission gains (shaped reference, feed-forward, payload-aware trim:
the law's longest path), N drones near hover with a velocity setpoint (the env's default action mode) and
each drone's mass given. Timed, per call of ``step(cstate, states, setpoint, mass_kg=...)``:

- ``numpy``: :class:`swarm.agents.control.CascadedPID` (the vectorised numpy law);
- ``fast``: :class:`swarm.agents.control_kernel.FastCascadedPID` (same API: array conversion, a fresh
  controller state, the compiled fleet loop);
- ``fast par``: the same with ``parallel=True`` (numba ``prange`` over drones, numba's default thread count);
- ``kernel``: :func:`swarm.agents.control_kernel.control_step_fleet` alone on preallocated arrays, updated in
  place (what a fused compiled env step pays for the controller).

Before timing, the fast paths' commands are checked against numpy's (1e-9 relative). Each figure is the best
of many ~5 ms batches of calls within ``--budget`` seconds per path (wall clock and process CPU time; the
minimum is what survives other jobs on a shared machine; the 1-minute load average is recorded). Compilation is not timed (numba caches it; the first call of a fresh
checkout compiles).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np


def _fleet(n: int, seed: int = 0):
    from swarm.agents import control as law

    try:  # swarm.world.rigid_body after the control package split
        from swarm.world import rigid_body as rb
    except ImportError:
        from swarm.agents import rigid_body as rb

    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    grid = np.array([(3.0 * (i % side), 3.0 * (i // side), 2.0) for i in range(n)])
    states = rb.hover_state(n, grid) + rng.normal(scale=0.01, size=(n, 12))
    sp = law.Setpoint.velocity(rng.normal(scale=1.0, size=(n, 3)), rng.normal(scale=0.2, size=n))
    return states, sp


def _best_per_call(fn, budget_s: float, batch_s: float = 0.005) -> tuple[float, float]:
    """(wall, CPU) seconds per call of ``fn``: the best of many short batches within ``budget_s``.

    Short batches and the minimum are what survive other jobs on a shared machine: some batch runs on an
    idle core. CPU time (``process_time``) sums all threads, so it exceeds wall time for parallel code.
    """
    t0 = time.perf_counter()
    fn()
    calls = max(1, int(batch_s / max(time.perf_counter() - t0, 1e-7)))
    best_wall = best_cpu = float("inf")
    start = time.perf_counter()
    while time.perf_counter() - start < budget_s or best_wall == float("inf"):
        w0, c0 = time.perf_counter(), time.process_time()
        for _ in range(calls):
            fn()
        best_wall = min(best_wall, (time.perf_counter() - w0) / calls)
        best_cpu = min(best_cpu, (time.process_time() - c0) / calls)
    return best_wall, best_cpu


def run_case(n: int, budget_s: float) -> dict:
    from swarm.agents import control as law
    from swarm.agents import control_kernel as ck
    from swarm.world.airframe import Airframe

    af = Airframe.preset("seed")
    slow = law.CascadedPID.for_airframe(af)
    fast = ck.FastCascadedPID.for_airframe(af)
    par = ck.FastCascadedPID(fast.gains, fast.params, fast.airframe_name, parallel=True)
    states, sp = _fleet(n)
    mass = slow.airframe_mass_kg + np.linspace(0.0, 1.0, n)
    # a settled controller state (10 updates in), shared by every path
    cs = slow.initial_state(n)
    for _ in range(10):
        cs, cmd = slow.step(cs, states, sp, mass_kg=mass)
    ref_cs, ref_cmd = slow.step(cs, states, sp, mass_kg=mass)
    for ctrl in (fast, par):
        got_cs, got_cmd = ctrl.step(cs, states, sp, mass_kg=mass)
        np.testing.assert_allclose(got_cmd, ref_cmd, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(got_cs.to_vector(), ref_cs.to_vector(), rtol=1e-9, atol=1e-12)

    G, P = fast.packed
    rows = ck.state_rows(cs)
    sp_rows = ck.setpoint_rows(sp)
    x = np.ascontiguousarray(states)
    out = np.empty((n, 4))

    def kernel() -> None:
        ck.control_step_fleet(G, P, rows, x, sp_rows, mass, True, out)

    paths = {
        "numpy": lambda: slow.step(cs, states, sp, mass_kg=mass),
        "fast": lambda: fast.step(cs, states, sp, mass_kg=mass),
        "fast_parallel": lambda: par.step(cs, states, sp, mass_kg=mass),
        "kernel": kernel,
    }
    timed = {name: _best_per_call(fn, budget_s) for name, fn in paths.items()}
    t = {name: wall for name, (wall, _) in timed.items()}
    cpu = {name: c for name, (_, c) in timed.items()}
    return {
        "drones": n,
        "seconds_per_call": t,
        "microseconds_per_drone": {k: 1e6 * v / n for k, v in t.items()},
        "cpu_seconds_per_call": cpu,
        "speedup_vs_numpy": {k: t["numpy"] / v for k, v in t.items() if k != "numpy"},
        "cpu_speedup_vs_numpy": {k: cpu["numpy"] / v for k, v in cpu.items() if k != "numpy"},
        "budget_seconds_per_path": budget_s,
        "load_average_1min": os.getloadavg()[0],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drones", type=int, nargs="*", default=[1, 10, 100, 1000])
    parser.add_argument(
        "--budget", type=float, default=1.0, help="seconds of batches per path and size (the best is kept)"
    )
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "control.json")
    args = parser.parse_args(argv)

    import numba

    from swarm.io import write_json

    t0 = time.perf_counter()
    run_case(2, budget_s=0.001)  # compile or load the cached kernels
    load_s = time.perf_counter() - t0
    rows = [run_case(n, args.budget) for n in args.drones]
    print(f"kernels ready in {load_s:.1f} s (numba {numba.__version__}, {numba.get_num_threads()} threads)")
    print(
        f"{'drones':>6} | {'numpy ms':>9} {'fast ms':>8} {'par ms':>8} {'kernel ms':>9} | "
        f"{'us/drone numpy':>14} {'fast':>7} {'kernel':>7} | {'x fast':>7} {'x par':>7} {'x kernel':>8} | "
        f"{'cpu x fast':>10} {'x kernel':>8} | load"
    )
    for r in rows:
        t, u, s = r["seconds_per_call"], r["microseconds_per_drone"], r["speedup_vs_numpy"]
        c = r["cpu_speedup_vs_numpy"]
        print(
            f"{r['drones']:>6} | {1e3 * t['numpy']:>9.3f} {1e3 * t['fast']:>8.4f} {1e3 * t['fast_parallel']:>8.4f} "
            f"{1e3 * t['kernel']:>9.4f} | {u['numpy']:>14.2f} {u['fast']:>7.3f} {u['kernel']:>7.3f} | "
            f"{s['fast']:>7.1f} {s['fast_parallel']:>7.1f} {s['kernel']:>8.1f} | "
            f"{c['fast']:>10.1f} {c['kernel']:>8.1f} | {r['load_average_1min']:.1f}"
        )
    import platform

    write_json(
        args.out,
        {
            "benchmark": "control",
            "machine": platform.processor() or platform.machine(),
            "numba": numba.__version__,
            "numba_threads": numba.get_num_threads(),
            "kernel_load_seconds": load_s,
            "rows": rows,
        },
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
