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
of many ~2 ms batches of calls, the paths taking turns, within ``--budget`` seconds per path (wall clock and process CPU time; the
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


def _best_per_call(paths: dict, budget_s: float, batch_s: float = 0.002) -> dict[str, tuple[float, float]]:
    """name -> (wall, CPU) seconds per call: the best of many short batches, the paths taking turns.

    Short batches, their minimum and the paths interleaved (each sees the same load) are what survives other
    jobs on a shared machine. CPU time (``process_time``) sums all threads, so it exceeds wall time for
    parallel code.
    """
    calls = {}
    for name, fn in paths.items():
        t0 = time.perf_counter()
        fn()
        calls[name] = max(1, int(batch_s / max(time.perf_counter() - t0, 1e-7)))
    best = {name: [float("inf"), float("inf")] for name in paths}
    start = time.perf_counter()
    while time.perf_counter() - start < budget_s * len(paths):
        for name, fn in paths.items():
            k = calls[name]
            w0, c0 = time.perf_counter(), time.process_time()
            for _ in range(k):
                fn()
            w, c = (time.perf_counter() - w0) / k, (time.process_time() - c0) / k
            best[name] = [min(best[name][0], w), min(best[name][1], c)]
    return {name: (w, c) for name, (w, c) in best.items()}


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
        "kernel": kernel,
    }
    timed = _best_per_call(paths, budget_s)
    # the parallel path last and on its own: numba's worker threads keep spinning after a parallel region,
    # which would bill CPU time to whatever runs next
    timed.update(_best_per_call({"fast_parallel": lambda: par.step(cs, states, sp, mass_kg=mass)}, budget_s))
    t = {name: wall for name, (wall, _) in timed.items()}
    cpu = {name: c for name, (_, c) in timed.items()}
    return {
        "drones": n,
        "seconds_per_call": t,
        "microseconds_per_drone": {k: 1e6 * v / n for k, v in t.items()},
        "cpu_microseconds_per_drone": {k: 1e6 * v / n for k, v in cpu.items()},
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
        "CPU ms per call (serial paths; the wall clock of a loaded machine adds preemption) and wall ms (parallel)"
    )
    print(
        f"{'drones':>6} | {'numpy':>8} {'fast':>8} {'kernel':>8} {'par wall':>8} | "
        f"{'us/drone numpy':>14} {'fast':>6} {'kernel':>6} | {'x fast':>6} {'x kernel':>8} {'x par':>6} | load"
    )
    for r in rows:
        c, t = r["cpu_seconds_per_call"], r["seconds_per_call"]
        x, n = r["cpu_speedup_vs_numpy"], r["drones"]
        print(
            f"{n:>6} | {1e3 * c['numpy']:>8.3f} {1e3 * c['fast']:>8.4f} {1e3 * c['kernel']:>8.4f} "
            f"{1e3 * t['fast_parallel']:>8.4f} | {1e6 * c['numpy'] / n:>14.2f} {1e6 * c['fast'] / n:>6.2f} "
            f"{1e6 * c['kernel'] / n:>6.2f} | {x['fast']:>6.1f} {x['kernel']:>8.1f} "
            f"{r['speedup_vs_numpy']['fast_parallel']:>6.1f} | {r['load_average_1min']:.1f}"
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
