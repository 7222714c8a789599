"""Figures 19 and 20 of the paper (SLAM): position error with its 3-sigma bound, and the map against the truth.

Both come from one seeded simulated run (:func:`swarm.agents.slam.datasets.simulate_dataset` with misses and
clutter) through EKF-SLAM with JCBB, with iSAM2 (JCBB) alongside for the map.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm.agents.slam.datasets import SimConfig, SlamDataset, simulate_dataset
from swarm.agents.slam.metrics import ate, map_rmse, pose_errors
from swarm.agents.slam.runner import SlamResult, config_for, make_estimator, run_slam
from swarm.io import save_figure, write_json
from swarm.world.sensors import LandmarkDetectorConfig


def figure_dataset(seed: int) -> SlamDataset:
    """The simulated dataset of Figs 19-20: one loop and a half among 40 landmarks, 10 % misses, clutter."""
    det = LandmarkDetectorConfig(
        max_range_m=12.0,
        fov_rad=np.deg2rad(180.0),
        range_sigma_m=0.15,
        bearing_sigma_rad=np.deg2rad(1.5),
        miss_prob=0.1,
        clutter_rate=0.3,
    )
    sim = SimConfig(n_steps=470, dt=0.1, speed_mps=2.0, yaw_rate_rps=0.2, n_landmarks=40, detector=det)
    return simulate_dataset(sim, np.random.default_rng(seed))


def _ellipse(mean: np.ndarray, cov: np.ndarray, k: float = 3.0, n: int = 40) -> np.ndarray:
    w, v = np.linalg.eigh(cov)
    t = np.linspace(0, 2 * np.pi, n)
    return mean + (v @ (k * np.sqrt(np.maximum(w, 0))[:, None] * np.stack([np.cos(t), np.sin(t)]))).T


def write_figures(out_dir: Path, *, airframe: str = "seed", seed: int = 0) -> list[Path]:
    """Write ``fig19_slam_error.png``, ``fig20_slam_map.png`` and ``slam_metrics.json`` into ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    ds = figure_dataset(seed)
    ekf = make_estimator("ekf", config_for(ds, "jcbb"), ds.initial_pose)
    r_ekf: SlamResult = run_slam(ds, ekf)
    isam = make_estimator("isam2", config_for(ds, "jcbb"), ds.initial_pose)
    r_isam: SlamResult = run_slam(ds, isam)
    t = np.arange(ds.n_steps + 1) * ds.dt
    err = pose_errors(r_ekf.poses, ds.true_poses)
    sig = np.sqrt(np.stack([r_ekf.pose_cov[:, i, i] for i in range(3)], axis=1))

    fig, axes = plt.subplots(3, 1, figsize=(7.5, 6.5), sharex=True)
    labels = ["x error (m)", "y error (m)", "yaw error (rad)"]
    for i, ax in enumerate(axes):
        ax.fill_between(t, -3 * sig[:, i], 3 * sig[:, i], color="tab:blue", alpha=0.2, label="±3σ (EKF)")
        ax.plot(t, err[:, i], color="tab:red", lw=1.0, label="EKF error")
        ax.set_ylabel(labels[i])
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=8)
    axes[0].set_title(f"Fig 19: EKF-SLAM (JCBB) position error and uncertainty (seed {seed})")
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    paths = [save_figure(fig, out_dir / "fig19_slam_error.png", dpi=130)]
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7.0, 7.0))
    ax.plot(ds.true_poses[:, 0], ds.true_poses[:, 1], "k-", lw=1.2, label="true path")
    ax.plot(r_ekf.poses[:, 0], r_ekf.poses[:, 1], "-", color="tab:red", lw=1.0, label="EKF path")
    ax.plot(r_isam.poses[:, 0], r_isam.poses[:, 1], "--", color="tab:green", lw=1.0, label="iSAM2 path")
    ax.plot(*ds.true_landmarks.T, "k*", ms=9, label="true landmarks")
    ax.plot(*r_ekf.landmarks.T, "+", color="tab:red", ms=9, mew=1.5, label="EKF map")
    for i in range(len(r_ekf.landmarks)):
        ax.plot(*_ellipse(r_ekf.landmarks[i], ekf.landmark_cov(i)).T, color="tab:red", lw=0.6)
    ax.plot(*r_isam.landmarks.T, "x", color="tab:green", ms=7, label="iSAM2 map")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Fig 20: SLAM map (3σ ellipses) against the truth")
    fig.tight_layout()
    paths.append(save_figure(fig, out_dir / "fig20_slam_map.png", dpi=130))
    plt.close(fig)

    metrics = {
        "seed": seed,
        "steps": ds.n_steps,
        "true_landmarks": len(ds.true_landmarks),
        "ekf": {
            "ate_m": ate(r_ekf.poses, ds.true_poses),
            "map_rmse_m": map_rmse(r_ekf.landmarks, ds.true_landmarks),
            "landmarks": len(r_ekf.landmarks),
        },
        "isam2": {
            "ate_m": ate(r_isam.poses, ds.true_poses),
            "map_rmse_m": map_rmse(r_isam.landmarks, ds.true_landmarks),
            "landmarks": len(r_isam.landmarks),
        },
    }
    paths.append(write_json(out_dir / "slam_metrics.json", metrics))
    return paths
