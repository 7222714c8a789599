"""Fleet EKF-SLAM speed: N per-drone ``EkfSlam`` objects in a Python loop against one ``BatchedEkfSlam``.

Each drone circles slowly among its own ``V`` landmarks (all in view, 10 % missed, Poisson(1) clutter per scan)
and fuses one scan per 10 Hz step; both paths are fed the same odometry and scans, step by step, and the table
gives the CPU time (``time.process_time``, median over the timed steps) of one fleet step (predict + update of
every drone), the speedup in CPU and in wall time, and the largest pose difference between the two paths at the
end (a parity check). CPU time is the headline because the machine is shared: with one BLAS thread it is what
the step costs, while the wall time also holds the other processes' share of the cores. The maps are built first (``min_hits + 1`` untimed steps).

Run: ``.venv/bin/python benchmarks/slam_batched.py [--quick]`` (writes ``benchmarks/results/slam_batched.json``).
``--quick`` stops at 100 drones.
"""

from __future__ import annotations

import os

# One BLAS thread: the machine is shared, and a multithreaded BLAS only adds contention at these sizes.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from swarm.agents.slam.batched import BatchedEkfSlam  # noqa: E402
from swarm.agents.slam.ekf import EkfSlam  # noqa: E402
from swarm.agents.slam.models import SlamConfig, wrap_angle  # noqa: E402
from swarm.io import write_json  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "slam_batched.json"
DT_S = 0.1  # 10 Hz SLAM updates
MAX_CLUTTER = 4


def make_world(rng: np.random.Generator, n: int, in_view: int) -> tuple[np.ndarray, np.ndarray]:
    """Start poses (N, 3) and each drone's own landmarks (N, V, 2), 4-15 m around its start."""
    start = np.column_stack([rng.uniform(-500, 500, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    ang = rng.uniform(-np.pi, np.pi, (n, in_view))
    rad = np.sqrt(rng.uniform(4.0**2, 15.0**2, (n, in_view)))
    lms = start[:, None, :2] + np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=-1)
    return start, lms


def scan(rng: np.random.Generator, true: np.ndarray, lms: np.ndarray, cfg: SlamConfig):
    """Padded scans (N, V + MAX_CLUTTER): ranges, bearings, valid, ids (-1 clutter)."""
    n, v, _ = lms.shape
    d = lms - true[:, None, :2]
    r = np.hypot(d[..., 0], d[..., 1]) + cfg.range_sigma_m * rng.standard_normal((n, v))
    b = wrap_angle(
        np.arctan2(d[..., 1], d[..., 0])
        - true[:, None, 2]
        + cfg.bearing_sigma_rad * rng.standard_normal((n, v))
    )
    seen = rng.random((n, v)) > 0.1
    nc = np.minimum(rng.poisson(1.0, n), MAX_CLUTTER)
    clutter = np.arange(MAX_CLUTTER) < nc[:, None]
    ranges = np.concatenate([r, rng.uniform(2.0, 15.0, (n, MAX_CLUTTER))], axis=1)
    bearings = np.concatenate([b, rng.uniform(-np.pi, np.pi, (n, MAX_CLUTTER))], axis=1)
    valid = np.concatenate([seen, clutter], axis=1)
    ids = np.concatenate([np.broadcast_to(np.arange(v), (n, v)), np.full((n, MAX_CLUTTER), -1)], axis=1)
    return ranges, bearings, valid, ids


def run_case(n: int, in_view: int, association: str, steps: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    cfg = SlamConfig(association=association)
    start, lms = make_world(rng, n, in_view)
    true = start.copy()
    vel = np.column_stack([np.full(n, 0.3), np.zeros(n), np.full(n, 0.1)])
    loop = [EkfSlam(cfg, p) for p in start]
    batched = BatchedEkfSlam(cfg, start, max_landmarks=64)
    warm = cfg.min_hits + 1
    t_loop, t_batched, c_loop, c_batched = [], [], [], []
    for k in range(warm + steps):
        c, s = np.cos(true[:, 2]), np.sin(true[:, 2])
        true[:, 0] += DT_S * (c * vel[:, 0] - s * vel[:, 1])
        true[:, 1] += DT_S * (s * vel[:, 0] + c * vel[:, 1])
        true[:, 2] = wrap_angle(true[:, 2] + DT_S * vel[:, 2])
        u = vel + np.asarray(cfg.odometry_sigma) * rng.standard_normal((n, 3))
        ranges, bearings, valid, ids = scan(rng, true, lms, cfg)
        known = association == "known"
        t0, c0 = time.perf_counter(), time.process_time()
        for i, slam in enumerate(loop):
            sel = valid[i]
            slam.predict(u[i], DT_S)
            slam.update(ranges[i, sel], bearings[i, sel], ids[i, sel] if known else None)
        t1, c1 = time.perf_counter(), time.process_time()
        batched.predict(u, DT_S)
        batched.update(ranges, bearings, valid, ids if known else None)
        t2, c2 = time.perf_counter(), time.process_time()
        if k >= warm:
            t_loop.append(t1 - t0)
            t_batched.append(t2 - t1)
            c_loop.append(c1 - c0)
            c_batched.append(c2 - c1)
    pose_loop = np.array([s.pose for s in loop])
    diff = np.abs(pose_loop - batched.pose).max()
    ms_loop, ms_batched = 1e3 * float(np.median(c_loop)), 1e3 * float(np.median(c_batched))
    return {
        "drones": n,
        "in_view": in_view,
        "association": association,
        "steps_timed": steps,
        "map_size_mean": float(batched.landmark_count.mean()),
        "cpu_ms_per_step_loop": ms_loop,
        "cpu_ms_per_step_batched": ms_batched,
        "us_per_drone_step_batched": 1e3 * ms_batched / n,
        "speedup": ms_loop / ms_batched,
        "wall_ms_per_step_loop": 1e3 * float(np.median(t_loop)),
        "wall_ms_per_step_batched": 1e3 * float(np.median(t_batched)),
        "speedup_wall": float(np.median(t_loop) / np.median(t_batched)),
        "max_pose_diff_m": float(diff),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="stop at 100 drones")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    sizes = [10, 100] if args.quick else [10, 100, 1000]
    rows = []
    print(
        f"{'drones':>6} {'in view':>7} {'assoc':>5} {'map':>5} {'loop ms':>9} {'batched ms':>10} "
        f"{'us/drone':>8} {'speedup':>7} {'wall x':>6} {'pose diff m':>11}"
    )
    for n in sizes:
        for in_view in (16, 64):
            for association in ("known", "nn"):
                row = run_case(n, in_view, association, steps=3 if n >= 1000 else 5)
                rows.append(row)
                print(
                    f"{n:>6} {in_view:>7} {association:>5} {row['map_size_mean']:>5.1f} "
                    f"{row['cpu_ms_per_step_loop']:>9.1f} {row['cpu_ms_per_step_batched']:>10.1f} "
                    f"{row['us_per_drone_step_batched']:>8.0f} {row['speedup']:>7.1f} {row['speedup_wall']:>6.1f} "
                    f"{row['max_pose_diff_m']:>11.1e}",
                    flush=True,
                )
    write_json(
        args.out,
        {
            "benchmark": "slam_batched",
            "dt_s": DT_S,
            "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
            "machine": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "rows": rows,
        },
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
