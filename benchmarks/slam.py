"""SLAM speed: time per update against the map size (EKF, iSAM2) and whole Victoria Park runs.

Run: ``.venv/bin/python benchmarks/slam.py [--quick]``. Prints two tables and writes
``benchmarks/results/slam.json``. ``--quick`` uses smaller maps and a 2000-step Victoria Park prefix.
"""

from __future__ import annotations

import os

# One BLAS thread: on a shared 2-core machine a multithreaded OpenBLAS makes a 400x400 EKF update ~10x slower.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from swarm.agents.slam.datasets import victoria_park  # noqa: E402
from swarm.agents.slam.models import SlamConfig  # noqa: E402
from swarm.agents.slam.runner import config_for, make_estimator, run_slam  # noqa: E402
from swarm.commands.slam import VICTORIA_PARK_UNKNOWN_ODOMETRY_SCALE  # noqa: E402
from swarm.geometry import wrap_angle  # noqa: E402
from swarm.io import write_json  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "slam.json"


def time_per_update(
    method: str, association: str, n_landmarks: int, *, steps: int = 40, seed: int = 0
) -> dict:
    """Mean wall time of one predict+update with 6 detections once the map holds ``n_landmarks``."""
    rng = np.random.default_rng(seed)
    ang = rng.uniform(-np.pi, np.pi, n_landmarks)
    rad = rng.uniform(4.0, 30.0, n_landmarks)
    lms = np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1)
    cfg = replace(
        SlamConfig(odometry_sigma=(0.05, 0.05, 0.01), range_sigma_m=0.1, bearing_sigma_rad=0.01),
        association=association,
        min_hits=1,
        candidate_radius_m=3.0,
    )
    est = make_estimator(method, cfg, np.zeros(3), **({"track_pose_cov": False} if method == "isam2" else {}))
    pose = np.zeros(3)
    dt, u = 0.1, np.array([0.5, 0.0, 0.05])

    def scan(ids):
        d = lms[ids] - pose[:2]
        r = np.hypot(d[:, 0], d[:, 1]) + 0.1 * rng.standard_normal(len(ids))
        b = np.arctan2(d[:, 1], d[:, 0]) - pose[2] + 0.01 * rng.standard_normal(len(ids))
        return r, wrap_angle(b)

    # Build the map: 20 landmarks a step (known ids so the map size is exact).
    for start in range(0, n_landmarks, 20):
        ids = np.arange(start, min(start + 20, n_landmarks))
        est.predict(np.zeros(3), dt)
        r, b = scan(ids)
        est.update(r, b, ids if association == "known" else None)
    times = []
    for _ in range(steps):
        c, s = np.cos(pose[2]), np.sin(pose[2])
        pose = pose + np.array([c * u[0] * dt, s * u[0] * dt, u[2] * dt])
        ids = rng.choice(n_landmarks, size=6, replace=False)
        r, b = scan(ids)
        t0 = time.perf_counter()
        est.predict(u + 0.01 * rng.standard_normal(3), dt)
        est.update(r, b, ids if association == "known" else None)
        times.append(time.perf_counter() - t0)
    return {
        "method": method,
        "association": association,
        "landmarks": n_landmarks,
        "map_size": int(est.n_landmarks),
        "ms_per_update": 1e3 * float(np.mean(times)),
    }


def victoria_park_run(method: str, association: str, steps: int | None) -> dict:
    """One whole (or prefix) Victoria Park run; with ids, compare iSAM2 to batch Levenberg-Marquardt."""
    import gtsam

    ds = victoria_park()
    if steps:
        ds = ds.prefix(steps)
    truth = len(set(ds.obs_landmark))
    base = SlamConfig()
    if association != "known":
        ds = replace(ds.strip_ids(), odometry_sigma=ds.odometry_sigma * VICTORIA_PARK_UNKNOWN_ODOMETRY_SCALE)
        base = replace(base, min_hits=1, candidate_radius_m=10.0)
    kwargs = {"track_pose_cov": False} if method == "isam2" else {}
    t0 = time.perf_counter()
    est = make_estimator(method, config_for(ds, association, base), ds.initial_pose, **kwargs)
    res = run_slam(ds, est, use_ids=association == "known")
    elapsed = time.perf_counter() - t0
    out = {
        "method": method,
        "association": association,
        "steps": ds.n_steps,
        "observations": len(ds.obs_step),
        "seconds": elapsed,
        "landmarks": len(res.landmarks),
        "true_landmarks": truth,
    }
    if method == "isam2" and association == "known":
        graph = est.graph()
        t1 = time.perf_counter()
        lm = gtsam.LevenbergMarquardtOptimizer(graph, est.initial).optimize()
        out["batch_lm_seconds"] = time.perf_counter() - t1
        poses = gtsam.utilities.extractPose2(lm)
        out["rms_vs_batch_lm_m"] = float(np.sqrt(np.mean(np.sum((poses[:, :2] - res.poses[:, :2]) ** 2, 1))))
        out["graph_error_isam2"] = float(graph.error(est.isam.calculateEstimate()))
        out["graph_error_batch_lm"] = float(graph.error(lm))
        refined = gtsam.LevenbergMarquardtOptimizer(graph, est.isam.calculateEstimate()).optimize()
        rposes = gtsam.utilities.extractPose2(refined)
        out["rms_vs_lm_from_isam2_m"] = float(
            np.sqrt(np.mean(np.sum((rposes[:, :2] - res.poses[:, :2]) ** 2, 1)))
        )
        out["graph_error_lm_from_isam2"] = float(graph.error(refined))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small maps and a Victoria Park prefix")
    args = parser.parse_args()
    sizes = [10, 40, 100] if args.quick else [10, 25, 50, 100, 200, 400]
    vp_steps = 2000 if args.quick else None

    rows = []
    for method in ("ekf", "isam2"):
        for association in ("known", "jcbb"):
            for n in sizes:
                rows.append(time_per_update(method, association, n))
    print(f"{'method':<7}{'assoc':<7}{'landmarks':>10}{'ms/update':>11}")
    for r in rows:
        print(f"{r['method']:<7}{r['association']:<7}{r['landmarks']:>10}{r['ms_per_update']:>11.2f}")

    runs = []
    for method, association in [("isam2", "known"), ("isam2", "jcbb"), ("ekf", "known"), ("ekf", "jcbb")]:
        runs.append(victoria_park_run(method, association, vp_steps))
    print()
    print(f"{'Victoria Park':<16}{'steps':>6}{'seconds':>9}{'landmarks':>10}{'truth':>6}  notes")
    for r in runs:
        note = ""
        if "rms_vs_batch_lm_m" in r:
            note = (
                f"RMS vs batch LM {r['rms_vs_batch_lm_m']:.3f} m (error {r['graph_error_isam2']:.0f} vs "
                f"{r['graph_error_batch_lm']:.0f}); vs LM from iSAM2 {r['rms_vs_lm_from_isam2_m']:.3f} m"
            )
        name = f"{r['method']}/{r['association']}"
        print(
            f"{name:<16}{r['steps']:>6}{r['seconds']:>9.2f}{r['landmarks']:>10}{r['true_landmarks']:>6}  {note}"
        )
    write_json(
        RESULTS,
        {
            "machine": {
                "python": platform.python_version(),
                "processor": platform.processor(),
                "quick": args.quick,
            },
            "per_update": rows,
            "victoria_park": runs,
        },
    )
    print(f"\nwrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
