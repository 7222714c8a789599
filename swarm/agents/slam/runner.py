"""Run an estimator over a :class:`~swarm.agents.slam.datasets.SlamDataset`."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from swarm.agents.slam.datasets import SlamDataset
from swarm.agents.slam.metrics import association_diagnostics
from swarm.agents.slam.models import SlamConfig, SlamEstimator
from swarm.errors import SwarmInputError

METHODS: tuple[str, ...] = ("ekf", "isam2")


def config_for(ds: SlamDataset, association: str, base: SlamConfig | None = None) -> SlamConfig:
    """A :class:`SlamConfig` with the dataset's noise models and the chosen association."""
    base = base or SlamConfig()
    return replace(
        base,
        odometry_sigma=tuple(float(v) for v in ds.odometry_sigma),
        range_sigma_m=float(ds.range_sigma),
        bearing_sigma_rad=float(ds.bearing_sigma),
        association=association,
    )


def make_estimator(method: str, config: SlamConfig, initial_pose: np.ndarray, **kwargs) -> SlamEstimator:
    """Build ``"ekf"`` (:class:`EkfSlam`) or ``"isam2"`` (:class:`Isam2Slam`; ``kwargs`` go to it)."""
    if method == "ekf":
        from swarm.agents.slam.ekf import EkfSlam

        return EkfSlam(config, initial_pose)
    if method == "isam2":
        from swarm.agents.slam.isam2 import Isam2Slam

        return Isam2Slam(config, initial_pose, **kwargs)
    raise SwarmInputError("--method", f"unknown method {method!r}", f"use one of {', '.join(METHODS)}")


@dataclass(frozen=True)
class SlamResult:
    """Output of a run: ``poses`` (T+1, 3), ``landmarks`` (M, 2), ``pose_cov`` (T+1, 3, 3) (online
    marginal of each pose when it was the newest), ``associations`` (K,) final map row per observation (-1:
    none), ``landmark_ids`` (M,) dataset id per landmark (-1 unknown), ``spawned`` (K,) which observations
    started a landmark of the final map, ``landmark_covs`` (M, 2, 2) final marginals and ``diagnostics`` (see
    :func:`~swarm.agents.slam.metrics.association_diagnostics`)."""

    poses: np.ndarray
    landmarks: np.ndarray
    pose_cov: np.ndarray
    associations: np.ndarray
    landmark_ids: np.ndarray
    spawned: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    landmark_covs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))
    diagnostics: dict = field(default_factory=dict)


def run_slam(ds: SlamDataset, estimator: SlamEstimator, *, use_ids: bool = False) -> SlamResult:
    """Feed every step of ``ds`` to ``estimator``: predict with the odometry, update with that step's scan.

    The associations are read at the end from the estimator's log when it keeps one (so that landmarks deleted
    or merged later are accounted for), else as :meth:`update` returned them.
    """
    scans = ds.scans()
    covs = np.empty((ds.n_steps + 1, 3, 3))
    covs[0] = estimator.pose_cov
    assoc = np.full(len(ds.obs_step), -1, dtype=int)
    for t in range(1, ds.n_steps + 1):
        estimator.predict(ds.odometry[t - 1], ds.dt)
        idx = scans[t]
        out = estimator.update(
            ds.obs_range[idx], ds.obs_bearing[idx], ds.obs_landmark[idx] if use_ids else None
        )
        assoc[idx] = out
        covs[t] = estimator.pose_cov
    finalize = getattr(estimator, "finalize", None)
    if finalize is not None:
        finalize()
    landmarks = estimator.landmarks
    spawned = np.zeros(len(ds.obs_step), dtype=bool)
    log = getattr(estimator, "log", None)
    if log is not None and len(log.keys) == ds.n_steps:
        rows, new = log.resolve(list(estimator.keys))
        for t in range(1, ds.n_steps + 1):
            assoc[scans[t]] = rows[t - 1]
            spawned[scans[t]] = new[t - 1]
    lcov = np.array([estimator.landmark_cov(j) for j in range(len(landmarks))]).reshape(-1, 2, 2)
    cfg = getattr(estimator, "config", None)
    diag = association_diagnostics(
        assoc,
        spawned,
        landmarks,
        obs_truth=ds.obs_landmark,
        landmark_covs=lcov,
        true_landmarks=ds.true_landmarks,
        gate_prob=cfg.gate_prob if cfg is not None else 0.99,
    )
    return SlamResult(
        poses=estimator.trajectory(),
        landmarks=landmarks,
        pose_cov=covs,
        associations=assoc,
        landmark_ids=np.asarray(getattr(estimator, "ids", []), dtype=int),
        spawned=spawned,
        landmark_covs=lcov,
        diagnostics=diag,
    )
