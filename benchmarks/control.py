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

Before timing, the fast paths' commands are checked against numpy's (1e-9 relative). Each figure is the best of
``--repeats`` batches of calls (wall clock, so it is sensitive to other jobs on a shared machine; the
1-minute load average is recorded). Compilation is not timed (numba caches it; the first call of a fresh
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
    from swarm.agents import rigid_body as rb

    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    grid = np.array([(3.0 * (i % side), 3.0 * (i // side), 2.0) for i in range(n)])
    states = rb.hover_state(n, grid) + rng.normal(scale=0.01, size=(n, 12))
    sp = law.Setpoint.velocity(rng.normal(scale=1.0, size=(n, 3)), rng.normal(scale=0.2, size=n))
    return states, sp


def _best_per_call(fn, calls: int, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - t0) / calls)
    return best


def run_case(n: int, repeats: int, budget_s: float = 0.2) -> dict:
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

    kernel()
    calls = {}
    t_numpy = _best_per_call(lambda: slow.step(cs, states, sp, mass_kg=mass), 1, 1)
    for name in ("numpy", "fast", "fast_parallel", "kernel"):
        est = {"numpy": t_numpy}.get(name, t_numpy / 50)
        calls[name] = int(np.clip(budget_s / max(est, 1e-7) / repeats, 3, 20000))
    t = {
        "numpy": _best_per_call(lambda: slow.step(cs, states, sp, mass_kg=mass), calls["numpy"], repeats),
        "fast": _best_per_call(lambda: fast.step(cs, states, sp, mass_kg=mass), calls["fast"], repeats),
        "fast_parallel": _best_per_call(
            lambda: par.step(cs, states, sp, mass_kg=mass), calls["fast_parallel"], repeats
        ),
        "kernel": _best_per_call(kernel, calls["kernel"], repeats),
    }
    return {
        "drones": n,
        "seconds_per_call": t,
        "microseconds_per_drone": {k: 1e6 * v / n for k, v in t.items()},
        "speedup_vs_numpy": {k: t["numpy"] / v for k, v in t.items() if k != "numpy"},
        "calls_per_batch": calls,
        "repeats": repeats,
        "load_average_1min": os.getloadavg()[0],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drones", type=int, nargs="*", default=[1, 10, 100, 1000])
    parser.add_argument("--repeats", type=int, default=5, help="batches per path; the best is reported")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "control.json")
    args = parser.parse_args(argv)

    import numba

    from swarm.io import write_json

    t0 = time.perf_counter()
    run_case(2, 1, budget_s=0.001)  # compile or load the cached kernels
    load_s = time.perf_counter() - t0
    rows = [run_case(n, max(1, args.repeats)) for n in args.drones]
    print(f"kernels ready in {load_s:.1f} s (numba {numba.__version__}, {numba.get_num_threads()} threads)")
    print(
        f"{'drones':>6} | {'numpy ms':>9} {'fast ms':>8} {'par ms':>8} {'kernel ms':>9} | "
        f"{'us/drone numpy':>14} {'fast':>7} {'kernel':>7} | {'x fast':>7} {'x par':>7} {'x kernel':>8} | load"
    )
    for r in rows:
        t, u, s = r["seconds_per_call"], r["microseconds_per_drone"], r["speedup_vs_numpy"]
        print(
            f"{r['drones']:>6} | {1e3 * t['numpy']:>9.3f} {1e3 * t['fast']:>8.4f} {1e3 * t['fast_parallel']:>8.4f} "
            f"{1e3 * t['kernel']:>9.4f} | {u['numpy']:>14.2f} {u['fast']:>7.3f} {u['kernel']:>7.3f} | "
            f"{s['fast']:>7.1f} {s['fast_parallel']:>7.1f} {s['kernel']:>8.1f} | {r['load_average_1min']:.1f}"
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
