"""Fleet EKF-SLAM speed: N per-drone ``EkfSlam`` objects in a Python loop against one ``BatchedEkfSlam``.

Each drone circles slowly among its own ``V`` landmarks (all in view, 10 % missed, Poisson(1) clutter per scan)
and fuses one scan per 10 Hz step; both paths are fed the same odometry and scans, step by step, and the table
gives the CPU time (``time.process_time``, median over the timed steps) of one fleet step (predict + update of
every drone), the speedup in CPU and in wall time, and the largest pose difference between the two paths at the
end (a parity check). CPU time is the headline because the machine is shared: with one BLAS thread it is what
the step costs, while the wall time also holds the other processes' share of the cores. The maps are built first (``min_hits + 1`` untimed steps).

Run: ``.venv/bin/python benchmarks/slam_batched.py [--quick]`` (writes ``benchmarks/results/slam_batched.json``).
``--quick`` stops at 100 drones. The batched column is the compiled path (the default); ``numpy ms`` is the
numpy reference path of the same class (``compiled=False``).

``--env TREE [TREE ...]``: the SLAM stage inside the env, for source trees side by side (e.g. ``/work/main`` and
this checkout, each imported through ``PYTHONPATH`` in a subprocess, run back to back, alternating): the
embedded default scenario with ``--drones`` drones on the fast physics path, climbing and then cruising, seed
3 (1 s of warm-up untimed); per env step the wall time of ``FleetPerception._slam_step`` and of its parts (``observe``, the camera frame
``observe_landmarks``, ``BatchedEkfSlam.predict``/``update``) and of the estimators stage (writes
``benchmarks/results/slam_env.json``). ``--compile-time``: the numba compile time of these kernels (a fresh
cache directory, first call against second call).
"""

from __future__ import annotations

import os

# One BLAS thread: the machine is shared, and a multithreaded BLAS only adds contention at these sizes.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from swarm.agents.slam.batched import BatchedEkfSlam  # noqa: E402
from swarm.agents.slam.ekf import EkfSlam  # noqa: E402
from swarm.agents.slam.models import SlamConfig, wrap_angle  # noqa: E402
from swarm.io import write_json  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "slam_batched.json"
ENV_RESULTS = RESULTS.with_name("slam_env.json")
ENV_PARTS = ("slam_step", "observe", "observe_landmarks", "predict", "update")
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
    reference = BatchedEkfSlam(cfg, start, max_landmarks=64, compiled=False)
    warm = cfg.min_hits + 1
    t_loop, t_batched, c_loop, c_batched, c_numpy = [], [], [], [], []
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
        reference.predict(u, DT_S)
        reference.update(ranges, bearings, valid, ids if known else None)
        c3 = time.process_time()
        if k >= warm:
            t_loop.append(t1 - t0)
            t_batched.append(t2 - t1)
            c_loop.append(c1 - c0)
            c_batched.append(c2 - c1)
            c_numpy.append(c3 - c2)
    pose_loop = np.array([s.pose for s in loop])
    diff = max(np.abs(pose_loop - batched.pose).max(), np.abs(reference.pose - batched.pose).max())
    ms_loop, ms_batched = 1e3 * float(np.median(c_loop)), 1e3 * float(np.median(c_batched))
    return {
        "drones": n,
        "in_view": in_view,
        "association": association,
        "steps_timed": steps,
        "map_size_mean": float(batched.landmark_count.mean()),
        "cpu_ms_per_step_loop": ms_loop,
        "cpu_ms_per_step_batched": ms_batched,
        "cpu_ms_per_step_numpy_batched": 1e3 * float(np.median(c_numpy)),
        "us_per_drone_step_batched": 1e3 * ms_batched / n,
        "speedup": ms_loop / ms_batched,
        "wall_ms_per_step_loop": 1e3 * float(np.median(t_loop)),
        "wall_ms_per_step_batched": 1e3 * float(np.median(t_batched)),
        "speedup_wall": float(np.median(t_loop) / np.median(t_batched)),
        "max_pose_diff_m": float(diff),
    }


def env_child(n: int, steps: int) -> dict:
    """One env run in this process (whichever ``swarm`` is on the path): per-step times of the SLAM stage."""
    from swarm.agents.slam import batched as bt
    from swarm.env import perception as per
    from swarm.env.delivery import DeliveryEnv

    acc = dict.fromkeys(ENV_PARTS, 0.0)

    def timed(f, key):
        def g(*a, **k):
            t = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                acc[key] += time.perf_counter() - t

        return g

    per.FleetPerception._slam_step = timed(per.FleetPerception._slam_step, "slam_step")
    per.FleetPerception.observe = timed(per.FleetPerception.observe, "observe")
    per.observe_landmarks = timed(per.observe_landmarks, "observe_landmarks")
    bt.BatchedEkfSlam.predict = timed(bt.BatchedEkfSlam.predict, "predict")
    bt.BatchedEkfSlam.update = timed(bt.BatchedEkfSlam.update, "update")
    env = DeliveryEnv(None, num_drones=n, action_mode="velocity", physics="fast")
    env.reset(seed=3)
    climb = np.array([0.3, 0.2, 1.0, 0.1], dtype=np.float32)
    cruise = np.array([0.5, -0.3, 0.0, 0.2], dtype=np.float32)
    t = time.perf_counter()
    env.step({a: climb for a in env.agents})
    first_s = time.perf_counter() - t  # first calls: numba kernels loaded from the cache (or compiled)
    for _ in range(9):  # warm-up: 1 s of the climb
        env.step({a: climb for a in env.agents})
    for k in acc:
        acc[k] = 0.0
    env.stage_clock.reset()
    wall = 0.0
    for k in range(steps):
        act = climb if k < 10 else cruise
        t = time.perf_counter()
        env.step({a: act for a in env.agents})
        wall += time.perf_counter() - t
    stages = dict(env.stage_clock.seconds)
    slams = env.perception.slams
    return {
        "drones": n,
        "steps": steps,
        "first_step_s": first_s,
        "env_step_ms": 1e3 * wall / steps,
        "estimators_ms": 1e3 * stages.get("estimators", 0.0) / steps,
        **{f"{k}_ms": 1e3 * v / steps for k, v in acc.items()},
        "map_size_mean": float(slams.count.mean()),
        "slam_pose": slams.mu[:, :3].tolist(),
    }


def run_env(trees: list[str], sizes: list[int], steps: int, repeats: int, out: Path) -> None:
    rows = []
    cols = ("env_step_ms", "estimators_ms", *(f"{k}_ms" for k in ENV_PARTS))
    print(f"{'drones':>6} {'tree':<28} {'map':>5} " + " ".join(f"{c[:-3]:>17}" for c in cols))
    for n in sizes:
        runs: dict[str, list[dict]] = {t: [] for t in trees}
        for _ in range(repeats):
            for tree in trees:  # back to back, alternating
                env = dict(os.environ, PYTHONPATH=tree, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
                cmd = [sys.executable, __file__, "--env-child", str(n), str(steps)]
                res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
                runs[tree].append(json.loads(res.stdout.strip().splitlines()[-1]))
        for tree in trees:
            best = {c: min(r[c] for r in runs[tree]) for c in cols}  # the least disturbed of the repeats
            row = {"drones": n, "tree": tree, "repeats": repeats, **best, "runs": runs[tree]}
            row["map_size_mean"] = runs[tree][0]["map_size_mean"]
            rows.append(row)
            print(
                f"{n:>6} {tree[-28:]:<28} {row['map_size_mean']:>5.1f} "
                + " ".join(f"{best[c]:>17.2f}" for c in cols)
            )
        base = rows[-len(trees)]
        for row in rows[-len(trees) + 1 :]:
            ratio = {c: base[c] / max(row[c], 1e-12) for c in cols}
            row["speedup_vs_first_tree"] = ratio
            print(
                f"{'':>6} {'speedup vs ' + trees[0][-17:]:<28} {'':>5} "
                + " ".join(f"{ratio[c]:>16.1f}x" for c in cols)
            )
            pose = np.abs(
                np.array(base["runs"][0]["slam_pose"]) - np.array(row["runs"][0]["slam_pose"])
            ).max()
            row["max_slam_pose_diff_vs_first_tree_m"] = float(pose)
            print(f"{'':>6} max SLAM pose difference at the end: {pose:.1e} m")
    write_json(out, {"benchmark": "slam_env", "trees": trees, "steps": steps, "load_average_1min": os.getloadavg()[0],
                     "rows": rows})  # fmt: skip
    print(f"wrote {out}")


def compile_child() -> dict:
    """First call (compile, or load from the cache) against second call of the SLAM and camera kernels."""
    from swarm.world.camera_landmarks import (
        Boxes,
        CameraLandmarkConfig,
        observe_landmarks,
        planar_scan,
        scene_landmarks,
    )

    rng = np.random.default_rng(0)
    out = {}
    for association in ("nn", "known"):
        cfg = SlamConfig(association=association)
        start, lms = make_world(rng, 4, 16)
        times = []
        for _ in range(2):
            slam = BatchedEkfSlam(cfg, start)
            t = time.perf_counter()
            for _ in range(cfg.min_hits + 1):
                slam.predict(np.ones((4, 3)), DT_S)
                slam.update(*scan(rng, start, lms, cfg))
            times.append(time.perf_counter() - t)
        out[f"slam_{association}_s"] = times
    boxes = Boxes(np.zeros((1, 2)), np.ones((1, 2)), np.ones(1), np.zeros(1))
    lm = scene_landmarks(boxes, np.array([[5.0, 0.0]]))
    cam = CameraLandmarkConfig()
    times = []
    for _ in range(2):
        t = time.perf_counter()
        frame = observe_landmarks(cam, lm, boxes, np.array([[-5.0, 0.0, 2.0]]), np.eye(3)[None], rng)
        planar_scan(frame, np.zeros((1, 2)), np.zeros(frame.valid.shape, bool), 1)
        times.append(time.perf_counter() - t)
    out["camera_s"] = times
    return out


def run_compile_time() -> None:
    for label in ("fresh cache (compile)", "warm cache (load)"):
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, NUMBA_CACHE_DIR=cache)
            cmd = [sys.executable, __file__, "--compile-child"]
            runs = []
            for _ in range(2 if label.startswith("warm") else 1):
                res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
                runs.append(json.loads(res.stdout.strip().splitlines()[-1]))
            r = runs[-1]
            print(
                f"{label:<22} "
                + " ".join(f"{k} first {v[0]:.2f} s (second {v[1] * 1e3:.1f} ms)" for k, v in r.items())
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="stop at 100 drones")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument(
        "--env", nargs="+", metavar="TREE", help="time the env's SLAM stage for these source trees"
    )
    parser.add_argument("--drones", type=int, nargs="+", default=[10, 100])
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--compile-time", action="store_true")
    parser.add_argument("--env-child", type=int, nargs=2, help=argparse.SUPPRESS)
    parser.add_argument("--compile-child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.env_child:
        print(json.dumps(env_child(*args.env_child)))
        return
    if args.compile_child:
        print(json.dumps(compile_child()))
        return
    if args.compile_time:
        run_compile_time()
        return
    if args.env:
        run_env(args.env, args.drones, args.steps, args.repeats, args.out or ENV_RESULTS)
        return
    args.out = args.out or RESULTS
    sizes = [10, 100] if args.quick else [10, 100, 1000]
    rows = []
    print(
        f"{'drones':>6} {'in view':>7} {'assoc':>5} {'map':>5} {'loop ms':>9} {'batched ms':>10} {'numpy ms':>8} "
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
                    f"{row['cpu_ms_per_step_numpy_batched']:>8.1f} "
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
