"""The INS's once-per-env-step work on both backends, in one process: compiled kernels against numpy.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/ins_kernels.py`` (writes ``benchmarks/results/ins_kernels.json``).

Per fleet size, the wall time of one call of each public function of :mod:`swarm.agents.estimation.ins` as
:meth:`swarm.env.perception.FleetPerception.step_update` calls them once per env step (covariance propagation,
barometer, magnetometer, zero velocity, the four fused in :func:`~swarm.agents.estimation.ins.env_step`
(what the env calls), the two passes of camera bearings with depth to 1 + 7 landmarks, the
euler read-out, the flight log's errors and NEES), with ``backend="numba"`` and ``backend="numpy"``, and their
ratio. The first compiled call (numba's cache load or compile) is timed apart as ``first_call_s``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from swarm.agents.estimation import ins

RESULTS = Path(__file__).resolve().parent / "results"
MOUNT = (0.1, 0.0, -0.03)
K = 8


def _cases(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    cfg = ins.InsConfig()
    st = ins.ins_init(rng.normal(0, 5, (n, 3)), rng.uniform(-3, 3, n), cfg)
    st = ins.ins_predict(st, rng.normal(0, 1, (n, 3)) + [0, 0, 9.8], rng.normal(0, 0.2, (n, 3)), 0.1, cfg)
    alive = rng.random(n) < 0.95
    L = st.position_m[:, None, :] + rng.normal(0, 15, (n, K, 3))
    pred, _ = ins.landmark_model(st, L, MOUNT, backend="numpy")
    az, el = pred[..., 0] + rng.normal(0, 0.01, (n, K)), pred[..., 1] + rng.normal(0, 0.01, (n, K))
    rng_m = pred[..., 2] * (1 + rng.normal(0, 0.02, (n, K)))
    sig_r = 0.02 * rng_m**2 + 0.05
    valid = rng.random((n, K)) < 0.8
    first, rest = np.zeros_like(valid), valid.copy()
    first[:, 0], rest[:, 0] = valid[:, 0], False
    truth = (st.position_m + 0.1, st.velocity_m_s + 0.05, ins.euler_rpy(st, backend="numpy") + 0.01)
    acc, gyr = rng.normal(0, 1, (n, 3)) + [0, 0, 9.8], rng.normal(0, 0.2, (n, 3))

    def lm(mask, be):
        return ins.update_landmark_bearings(st, L, az, el, 0.01, mask, range_m=rng_m, range_sigma_m=sig_r,
                                            mount_xyz_m=MOUNT, gate_nis=96.0, backend=be)  # fmt: skip

    def log(be):
        if be == "numba":
            return ins.navigation_errors(st, *truth)
        return ins.attitude_error(st, truth[2], backend=be), ins.nees(st, *truth, backend=be), ins.std(st)

    z = st.position_m[:, 2] + st.baro_bias_m + rng.normal(0, 0.3, n)
    return {
        "predict": lambda be: ins.ins_predict(st, acc, gyr, 0.1, cfg, active=alive, backend=be),
        "baro": lambda be: ins.update_baro_altitude(st, z, 0.3, valid=alive, backend=be),
        "mag": lambda be: ins.update_mag_heading(st, rng.normal(0, 0.05, n), 0.05, valid=alive, backend=be),
        "zupt": lambda be: ins.update_velocity(st, np.zeros((n, 3)), 0.02**2, valid=alive, backend=be),
        "env_step (the four above)": lambda be: ins.env_step(
            st,
            st,
            acc,
            gyr,
            0.1,
            cfg,
            alive,
            baro_m=z,
            baro_sigma_m=0.3,
            mag_yaw_rad=np.zeros(n),
            mag_sigma_rad=0.05,
            zero_velocity=alive,
            zero_velocity_var=0.02**2,
            backend=be,
        ),
        "landmarks 1st": lambda be: lm(first, be),
        "landmarks rest": lambda be: lm(rest, be),
        "euler": lambda be: ins.euler_rpy(st, backend=be),
        "log (errors, NEES)": log,
    }


def _time(f, min_s: float) -> float:
    f()
    reps, t0 = 0, time.perf_counter()
    while True:
        f()
        reps += 1
        dt = time.perf_counter() - t0
        if dt >= min_s and reps >= 5:
            return dt / reps


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="INS kernels: compiled against numpy, per call")
    p.add_argument("--drones", type=int, nargs="+", default=[1, 10, 100])
    p.add_argument("--min-seconds", type=float, default=0.2, help="timing window per function and backend")
    p.add_argument("--out", type=Path, default=RESULTS / "ins_kernels.json")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    for f in _cases(2).values():
        f("numba")
    first_call_s = time.perf_counter() - t0
    rows = []
    for n in a.drones:
        for name, f in _cases(n).items():
            t_nb = _time(lambda f=f: f("numba"), a.min_seconds)
            t_np = _time(lambda f=f: f("numpy"), a.min_seconds)
            rows.append({"drones": n, "call": name, "numba_us": 1e6 * t_nb, "numpy_us": 1e6 * t_np})
    print(f"first compiled calls (numba cache load or compile): {first_call_s:.1f} s\n")
    print("| drones | call | numba (us) | numpy (us) | speed-up |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['drones']} | {r['call']} | {r['numba_us']:.1f} | {r['numpy_us']:.1f} | "
              f"{r['numpy_us'] / r['numba_us']:.1f}x |")  # fmt: skip
    # what FleetPerception.step_update calls once per env step (the euler read-out three times)
    per_step = {"env_step (the four above)": 1, "landmarks 1st": 1, "landmarks rest": 1, "euler": 3,
                "log (errors, NEES)": 1}  # fmt: skip
    for n in a.drones:
        nb = sum(per_step.get(r["call"], 0) * r["numba_us"] for r in rows if r["drones"] == n)
        npy = sum(per_step.get(r["call"], 0) * r["numpy_us"] for r in rows if r["drones"] == n)
        print(f"| {n} | **one env step's INS work** | {nb:.1f} | {npy:.1f} | {npy / nb:.1f}x |")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"first_call_s": first_call_s, "rows": rows}, indent=2))
    tmp.replace(a.out)
    print(f"\nwrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
