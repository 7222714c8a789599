"""SLAM speed: time per update against the map size (EKF, iSAM2) and whole Victoria Park runs.

Run: ``.venv/bin/python benchmarks/slam.py [--quick]``. Prints three tables (time per update; JCBB against the
true ids on the simulated regimes; Victoria Park with and without ids side by side) and writes
``benchmarks/results/slam.json``. ``--quick`` uses smaller maps, one seed, 400-step regimes and a 2000-step
Victoria Park prefix.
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

from swarm.agents.slam.calibration import estimate_odometry_scale  # noqa: E402
from swarm.agents.slam.datasets import victoria_park  # noqa: E402
from swarm.agents.slam.models import SlamConfig  # noqa: E402
from swarm.agents.slam.runner import config_for, make_estimator, run_slam  # noqa: E402
from swarm.commands.slam import (  # noqa: E402
    VICTORIA_PARK_ISAM2_OPTIONS,
    VICTORIA_PARK_UNKNOWN_ODOMETRY_SCALE,
    VICTORIA_PARK_UNKNOWN_SETTINGS,
    victoria_park_unknown_odometry_scale,
)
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


def victoria_park_run(
    method: str, association: str, steps: int | None, known_poses=None, odometry_scale: float | None = None
) -> dict:
    """One whole (or prefix) Victoria Park run; with ids, compare iSAM2 to batch Levenberg-Marquardt.

    Without ids the trajectory is compared with ``known_poses`` (the same method's run with ids): the RMS of
    the position difference over every pose. Wall and process CPU time are both reported (the CPU time is
    what a quiet machine's wall time would be; this 2-core machine is shared). Without ids the odometry noise is
    multiplied by ``odometry_scale`` or, when it is None, by the scale variance component estimation finds
    (:func:`~swarm.agents.slam.calibration.estimate_odometry_scale`, its CPU time counted in the run's)."""
    import gtsam

    ds = victoria_park()
    if steps:
        ds = ds.prefix(steps)
    truth = len(set(ds.obs_landmark))
    base = SlamConfig()
    t0, c0 = time.perf_counter(), time.process_time()
    found = None
    if association != "known":
        # The estimator never sees the ids (run_slam passes them only with "known"); they stay in the dataset
        # as the truth of the association diagnostics (mismatched, split landmarks).
        base = replace(base, **VICTORIA_PARK_UNKNOWN_SETTINGS)
        if odometry_scale is None:
            found = estimate_odometry_scale(ds, config_for(ds, "jcbb", base))
            odometry_scale = found.scale
        ds = replace(ds, odometry_sigma=ds.odometry_sigma * odometry_scale)
    calibration_cpu = time.process_time() - c0
    kwargs = {"track_pose_cov": False, **VICTORIA_PARK_ISAM2_OPTIONS} if method == "isam2" else {}
    est = make_estimator(method, config_for(ds, association, base), ds.initial_pose, **kwargs)
    res = run_slam(ds, est, use_ids=association == "known")
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    out = {
        "method": method,
        "association": association,
        "steps": ds.n_steps,
        "observations": len(ds.obs_step),
        "seconds": elapsed,
        "cpu_seconds": cpu,
        "landmarks": len(res.landmarks),
        "true_landmarks": truth,
        "diagnostics": res.diagnostics,
        "odometry_scale": odometry_scale if association != "known" else 1.0,
        "odometry_scale_estimated": found is not None,
        "odometry_scale_passes": list(found.passes) if found is not None else [],
        "odometry_scale_cpu_seconds": calibration_cpu,
        "poses": res.poses,
        "loop_closures": [
            {
                "step": step,
                "pairs": len(pairs),
                "false_alarms": m.false_alarms,
                "rotation_rad": m.rotation_rad,
            }
            for step, pairs, m in getattr(est, "loop_closures", [])
        ],
    }
    if known_poses is not None:
        # Reference: GTSAM batch Levenberg-Marquardt on the graph with the ids (iSAM2 with ids lies 1.4 mm from
        # it); for the EKF, the EKF's own run with ids.
        d = res.poses[:, :2] - known_poses[:, :2]
        out["rms_vs_ids_m"] = float(np.sqrt(np.mean(np.sum(d**2, axis=1))))
        out["max_vs_ids_m"] = float(np.max(np.hypot(d[:, 0], d[:, 1])))
        if method == "isam2" and odometry_scale != 1.0:
            # A second yardstick: iSAM2 with the ids on the same inflated odometry noise (what the run would be
            # with a perfect association; the first one also counts the change of weights). Not batch LM: from
            # dead reckoning with the inflated noise it ended 115 m away at x5.35.
            same_est = make_estimator(method, config_for(ds, "known", base), ds.initial_pose, **kwargs)
            same = run_slam(ds, same_est, use_ids=True).poses
            d = res.poses[:, :2] - same[:, :2]
            out["rms_vs_ids_same_scale_m"] = float(np.sqrt(np.mean(np.sum(d**2, axis=1))))
    if method == "isam2" and association == "known":
        graph = est.graph()
        t1 = time.perf_counter()
        lm = gtsam.LevenbergMarquardtOptimizer(graph, est.initial).optimize()
        out["batch_lm_seconds"] = time.perf_counter() - t1
        poses = gtsam.utilities.extractPose2(lm)
        out["rms_vs_batch_lm_m"] = float(np.sqrt(np.mean(np.sum((poses[:, :2] - res.poses[:, :2]) ** 2, 1))))
        out["graph_error_isam2"] = float(graph.error(est.isam.calculateBestEstimate()))
        out["graph_error_batch_lm"] = float(graph.error(lm))
        out["batch_lm_poses"] = poses
        # The yardstick for a run without ids: this solution's own position uncertainty, the RMS over every
        # 20th pose of sqrt(trace) of its 2x2 position marginal (world frame; the trace is rotation-invariant).
        sig = [
            float(np.sqrt(np.trace(np.asarray(est.isam.marginalCovariance(gtsam.symbol("x", k)))[:2, :2])))
            for k in range(0, ds.n_steps + 1, 20)
        ]
        out["position_sigma_rms_m"] = float(np.sqrt(np.mean(np.square(sig))))
    return out


def heading_bias_diagnosis(ref_poses: np.ndarray, window: int = 21) -> dict:
    """Where Victoria Park without ids breaks: the odometry's heading error, read off the run with ids.

    The yaw residual of every step in the reference (``yaw_{k+1} - yaw_k - dyaw_k`` of batch LM with the ids) is
    summarised (its autocorrelation and the spread of its 50-step means: a white error averages out, a bias
    does not). Then, as a counterfactual and not a method (it uses the ids' solution), the run without ids is
    repeated on odometry whose yaw increments carry that residual's ``window``-step moving average: if the
    association now holds, the heading bias is what breaks it.
    """
    ds = victoria_park()
    res = wrap_angle(np.diff(ref_poses[:, 2])) - ds.odometry[:, 2]
    mean50 = np.convolve(res, np.ones(50) / 50, mode="valid")
    out = {
        "yaw_residual_rms_rad": float(np.sqrt(np.mean(res**2))),
        "yaw_sigma_rad": float(ds.odometry_sigma[2] * ds.dt),
        "yaw_residual_autocorr": {
            lag: float(np.corrcoef(res[:-lag], res[lag:])[0, 1]) for lag in (1, 10, 50)
        },
        "yaw_residual_50_step_mean_pct_10_50_90": [float(v) for v in np.percentile(mean50, [10, 50, 90])],
    }
    odo = ds.odometry.copy()
    odo[:, 2] += np.convolve(res, np.ones(window) / window, mode="same") / ds.dt
    ds = replace(
        ds, odometry=odo, odometry_sigma=ds.odometry_sigma * victoria_park_unknown_odometry_scale("isam2")
    )
    base = replace(SlamConfig(), **VICTORIA_PARK_UNKNOWN_SETTINGS)
    c0 = time.process_time()
    est = make_estimator(
        "isam2",
        config_for(ds, "jcbb", base),
        ds.initial_pose,
        track_pose_cov=False,
        **VICTORIA_PARK_ISAM2_OPTIONS,
    )
    run = run_slam(ds, est)
    d = run.poses[:, :2] - ref_poses[:, :2]
    out.update(
        {
            "debiased_cpu_seconds": time.process_time() - c0,
            "debiased_landmarks": len(run.landmarks),
            "debiased_rms_vs_ids_m": float(np.sqrt(np.mean(np.sum(d**2, axis=1)))),
            "debiased_diagnostics": run.diagnostics,
        }
    )
    return out


#: The odometry self-calibration's setting in the regime table's last columns (SlamConfig; off by default).
REGIME_CALIBRATION = {"odometry_yaw_bias_walk_rad_s_sqrt_s": 0.005}


def regime_rows(seeds: list[int], steps: int | None) -> list[dict]:
    """JCBB against the true ids on the simulated regimes: EKF vs EKF with ids, iSAM2 vs batch LM with ids,
    iSAM2 with the odometry yaw-bias self-calibration (``REGIME_CALIBRATION``) vs batch LM with ids, and iSAM2
    with the odometry noise scale estimated from the data (:func:`estimate_odometry_scale`) vs the same; the last
    regime, ``yaw_biased``, has a wandering yaw-rate bias in its odometry."""
    from swarm.agents.slam.datasets import BIASED_REGIME, REGIMES, regime_dataset
    from swarm.agents.slam.isam2 import batch_with_ids
    from swarm.agents.slam.metrics import ate

    rows = []
    for name in (*REGIMES, BIASED_REGIME):
        for seed in seeds:
            ds = regime_dataset(name, seed)
            if steps:
                ds = ds.prefix(steps)
            cfg_known, cfg = config_for(ds, "known"), config_for(ds, "jcbb")
            seen = len(np.unique(ds.obs_landmark[ds.obs_landmark >= 0]))
            known = run_slam(ds, make_estimator("ekf", cfg_known, ds.initial_pose), use_ids=True)
            ekf = run_slam(ds, make_estimator("ekf", cfg, ds.initial_pose))
            lm = batch_with_ids(ds, cfg)
            t0 = time.process_time()
            isam = run_slam(ds, make_estimator("isam2", cfg, ds.initial_pose, track_pose_cov=False))
            isam_cpu = time.process_time() - t0
            cal = run_slam(
                ds,
                make_estimator(
                    "isam2", replace(cfg, **REGIME_CALIBRATION), ds.initial_pose, track_pose_cov=False
                ),
            )
            # iSAM2 with the odometry noise scale variance component estimation finds without ids
            found = estimate_odometry_scale(ds.strip_ids(), cfg)
            ds_est = replace(ds, odometry_sigma=ds.odometry_sigma * found.scale)
            est_run = run_slam(
                ds_est,
                make_estimator("isam2", config_for(ds_est, "jcbb"), ds.initial_pose, track_pose_cov=False),
            )
            rows.append(
                {
                    "regime": name,
                    "seed": seed,
                    "steps": ds.n_steps,
                    "landmarks_seen": seen,
                    "ekf_known_ate_m": ate(known.poses, ds.true_poses),
                    "ekf_jcbb_ate_m": ate(ekf.poses, ds.true_poses),
                    "ekf_jcbb_landmarks": len(ekf.landmarks),
                    "batch_lm_known_ate_m": ate(lm, ds.true_poses),
                    "isam2_jcbb_ate_m": ate(isam.poses, ds.true_poses),
                    "isam2_jcbb_landmarks": len(isam.landmarks),
                    "isam2_jcbb_cpu_seconds": isam_cpu,
                    "isam2_calibrated_ate_m": ate(cal.poses, ds.true_poses),
                    "isam2_calibrated_landmarks": len(cal.landmarks),
                    "estimated_odometry_scale": found.scale,
                    "isam2_estimated_scale_ate_m": ate(est_run.poses, ds.true_poses),
                    "isam2_estimated_scale_landmarks": len(est_run.landmarks),
                    "ekf_diagnostics": ekf.diagnostics,
                    "isam2_diagnostics": isam.diagnostics,
                }
            )
            r = rows[-1]
            print(
                f"{name:<10}{seed:>5}{seen:>6}{r['ekf_jcbb_ate_m'] / r['ekf_known_ate_m']:>9.2f}"
                f"{r['ekf_jcbb_landmarks']:>6}{r['isam2_jcbb_ate_m'] / r['batch_lm_known_ate_m']:>11.2f}"
                f"{r['isam2_jcbb_landmarks']:>6}"
                f"{r['isam2_calibrated_ate_m'] / r['batch_lm_known_ate_m']:>9.2f}{r['isam2_calibrated_landmarks']:>6}"
                f"{r['estimated_odometry_scale']:>8.2f}"
                f"{r['isam2_estimated_scale_ate_m'] / r['batch_lm_known_ate_m']:>9.2f}"
                f"{r['isam2_estimated_scale_landmarks']:>6}",
                flush=True,
            )
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small maps and a Victoria Park prefix")
    parser.add_argument(
        "--only",
        choices=("updates", "regimes", "victoria-park"),
        action="append",
        help="run only these parts (repeatable; default all)",
    )
    parser.add_argument(
        "--vp-heading-diagnosis",
        action="store_true",
        help="with victoria-park and isam2: also the heading-bias diagnosis (a counterfactual run)",
    )
    parser.add_argument(
        "--vp-odometry-scale",
        default=str(VICTORIA_PARK_UNKNOWN_ODOMETRY_SCALE),
        help="Victoria Park without ids: inflate the odometry noise by this factor (default: the hand-picked "
        f"{VICTORIA_PARK_UNKNOWN_ODOMETRY_SCALE:g}), or 'estimate' (variance component estimation, "
        "swarm.agents.slam.calibration, its CPU counted in the run's)",
    )
    parser.add_argument(
        "--vp-methods",
        default="isam2,ekf",
        help="Victoria Park estimators, comma-separated (default isam2,ekf)",
    )
    args = parser.parse_args()
    parts = set(args.only or ("updates", "regimes", "victoria-park"))
    sizes = [10, 40, 100] if args.quick else [10, 25, 50, 100, 200, 400]
    vp_steps = 2000 if args.quick else None

    rows = []
    if "updates" in parts:
        for method in ("ekf", "isam2"):
            for association in ("known", "jcbb"):
                for n in sizes:
                    rows.append(time_per_update(method, association, n))
        print(f"{'method':<7}{'assoc':<7}{'landmarks':>10}{'ms/update':>11}")
        for r in rows:
            print(f"{r['method']:<7}{r['association']:<7}{r['landmarks']:>10}{r['ms_per_update']:>11.2f}")

    regimes = []
    if "regimes" in parts:
        print(
            f"\n{'regime':<10}{'seed':>5}{'seen':>6}{'EKF x':>9}{'M':>6}{'iSAM2 x':>11}{'M':>6}{'cal. x':>9}{'M':>6}"
            f"{'scale':>8}{'est. x':>9}{'M':>6}"
            "   (ATE ratios; cal.: iSAM2 with the yaw-bias calibration; scale: the odometry noise scale variance "
            "component estimation finds without ids, est.: iSAM2 with it)"
        )
        regimes = regime_rows([0] if args.quick else [0, 1, 2], 400 if args.quick else None)

    runs = []
    for method in args.vp_methods.split(",") if "victoria-park" in parts else ():
        known = victoria_park_run(method, "known", vp_steps)
        runs.append(known)
        ref = known.get("batch_lm_poses", known["poses"])
        runs.append(
            victoria_park_run(
                method,
                "jcbb",
                vp_steps,
                known_poses=ref,
                odometry_scale=None
                if args.vp_odometry_scale == "estimate"
                else float(args.vp_odometry_scale),
            )  # fmt: skip
        )
    if runs:
        print()
        print(
            f"{'Victoria Park':<16}{'steps':>6}{'wall s':>8}{'CPU s':>8}{'landmarks':>10}{'truth':>6}  notes"
        )
    for r in runs:
        note = ""
        if "rms_vs_batch_lm_m" in r:
            note = (
                f"RMS vs batch LM {r['rms_vs_batch_lm_m']:.3f} m (error {r['graph_error_isam2']:.0f} vs "
                f"{r['graph_error_batch_lm']:.0f}); position sigma RMS {r['position_sigma_rms_m']:.2f} m"
            )
        if "rms_vs_ids_m" in r:
            d = r["diagnostics"]
            note = (
                f"RMS vs the reference with ids {r['rms_vs_ids_m']:.2f} m (max {r['max_vs_ids_m']:.2f} m); "
                f"mismatched {d.get('mismatched')}, split {d.get('split_landmarks')}; "
                + (
                    f"vs iSAM2 with ids at the same scale {r['rms_vs_ids_same_scale_m']:.2f} m; "
                    if "rms_vs_ids_same_scale_m" in r
                    else ""
                )
                + f"odometry x{r['odometry_scale']:.2f} "
                + (
                    f"(estimated in {r['odometry_scale_cpu_seconds']:.1f} s CPU, passes "
                    + "/".join(f"{v:.2f}" for v in r["odometry_scale_passes"])
                    + "); "
                    if r["odometry_scale_estimated"]
                    else "(given); "
                )
                + f"loop closures {len(r['loop_closures'])} ("
                + ", ".join(f"step {c['step']}: {c['pairs']} pairs" for c in r["loop_closures"])
                + ")"
            )
        name = f"{r['method']}/{r['association']}"
        print(
            f"{name:<16}{r['steps']:>6}{r['seconds']:>8.1f}{r['cpu_seconds']:>8.1f}{r['landmarks']:>10}"
            f"{r['true_landmarks']:>6}  {note}"
        )
    diagnosis = None
    if args.vp_heading_diagnosis and any("batch_lm_poses" in r for r in runs) and not vp_steps:
        ref = next(r["batch_lm_poses"] for r in runs if "batch_lm_poses" in r)
        diagnosis = heading_bias_diagnosis(ref)
        ac = diagnosis["yaw_residual_autocorr"]
        print(
            f"\nheading: yaw residual of the run with ids RMS {diagnosis['yaw_residual_rms_rad']:.5f} rad a step "
            f"(model sigma {diagnosis['yaw_sigma_rad']:.5f}), autocorrelation lag 1/10/50 "
            f"{ac[1]:.3f}/{ac[10]:.3f}/{ac[50]:.3f}, 50-step means 10/50/90 % "
            + "/".join(f"{v:.5f}" for v in diagnosis["yaw_residual_50_step_mean_pct_10_50_90"])
        )
        print(
            f"counterfactual (that residual's 21-step mean added to the odometry, no ids): "
            f"{diagnosis['debiased_landmarks']} landmarks, RMS vs the reference with ids "
            f"{diagnosis['debiased_rms_vs_ids_m']:.2f} m, {diagnosis['debiased_cpu_seconds']:.1f} s CPU"
        )
    for r in runs:
        r.pop("poses")
        r.pop("batch_lm_poses", None)
    results = RESULTS if args.only is None else RESULTS.with_name(f"slam_{'_'.join(sorted(parts))}.json")
    write_json(
        results,
        {
            "machine": {
                "python": platform.python_version(),
                "processor": platform.processor(),
                "quick": args.quick,
                "parts": sorted(parts),
            },
            "per_update": rows,
            "regimes": regimes,
            "victoria_park": runs,
            "victoria_park_heading_diagnosis": diagnosis,
        },
    )
    print(f"\nwrote {results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
