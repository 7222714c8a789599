"""SLAM accuracy and consistency metrics: ATE, map RMSE, NEES (with its chi-square band) and NIS."""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from swarm.geometry import wrap_angle


def pose_errors(est: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-step error ``est - truth`` ``(T+1, 3)`` with the yaw wrapped."""
    e = np.asarray(est, dtype=float) - np.asarray(truth, dtype=float)
    e[..., 2] = wrap_angle(e[..., 2])
    return e


def ate(est: np.ndarray, truth: np.ndarray) -> float:
    """Absolute trajectory error: RMS position error (m) over all steps (same world frame, no alignment)."""
    e = pose_errors(est, truth)
    return float(np.sqrt(np.mean(np.sum(e[:, :2] ** 2, axis=1))))


def map_rmse(est_landmarks: np.ndarray, true_landmarks: np.ndarray) -> float:
    """RMS distance (m) from each true landmark to its nearest estimated landmark (inf if the map is empty)."""
    est = np.asarray(est_landmarks, dtype=float).reshape(-1, 2)
    true = np.asarray(true_landmarks, dtype=float).reshape(-1, 2)
    if len(est) == 0:
        return float("inf")
    d = np.linalg.norm(true[:, None, :] - est[None, :, :], axis=2).min(axis=1)
    return float(np.sqrt(np.mean(d**2)))


def nees(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared ``e^T P^{-1} e`` for stacked errors ``(..., n)``, covs ``(..., n, n)``."""
    e = np.asarray(err, dtype=float)
    return np.einsum("...i,...i->...", e, np.linalg.solve(cov, e[..., None])[..., 0])


def nis(innovation: np.ndarray, S: np.ndarray) -> np.ndarray:
    """Normalised innovation squared ``nu^T S^{-1} nu`` (same shapes as :func:`nees`)."""
    return nees(innovation, S)


def chi2_band(dof: int, n_runs: int, prob: float = 0.95) -> tuple[float, float]:
    """Two-sided ``prob`` band of the mean of ``n_runs`` chi-square(``dof``) values (the NEES/NIS test)."""
    lo, hi = chi2.ppf([(1 - prob) / 2, (1 + prob) / 2], dof * n_runs)
    return float(lo / n_runs), float(hi / n_runs)


def association_diagnostics(
    associations: np.ndarray,
    spawned: np.ndarray,
    landmarks: np.ndarray,
    *,
    obs_truth: np.ndarray | None = None,
    landmark_covs: np.ndarray | None = None,
    true_landmarks: np.ndarray | None = None,
    gate_prob: float = 0.99,
) -> dict:
    """What data association did over a run, per observation, and what it left in the map.

    Args:
        associations: ``(K,)`` final map row of each observation (-1: none).
        spawned: ``(K,)`` True where the observation started a landmark that is in the final map.
        landmarks: ``(M, 2)`` the final map.
        obs_truth: ``(K,)`` true landmark id per observation, -1 for clutter (``None`` or all -1: unknown).
        landmark_covs: ``(M, 2, 2)`` marginal covariance of each map landmark (for ``duplicates``).
        true_landmarks: ``(N, 2)`` true landmark positions (for ``duplicates``).
        gate_prob: Chi-square probability of the duplicate gate.

    Returns:
        ``observations``, ``associated`` (paired with a landmark that existed), ``unassociated``,
        ``new_landmarks`` (observations that started a landmark still in the map) and ``landmarks``; with the
        true ids also ``landmarks_seen`` (distinct true landmarks observed), ``clutter``, ``matched_clutter``
        (clutter paired with or starting a map landmark), ``mismatched`` (observations of a true landmark
        paired with a map landmark whose sightings are mostly of another), ``split_landmarks`` (true landmarks
        whose sightings went to two or more map landmarks); with the true positions and covariances also
        ``duplicates``: true landmarks with two or more map estimates inside the ``gate_prob`` gate.
    """
    a = np.asarray(associations, dtype=int)
    sp = np.asarray(spawned, dtype=bool)
    out = {
        "observations": int(len(a)),
        "associated": int(np.sum((a >= 0) & ~sp)),
        "unassociated": int(np.sum(a < 0)),
        "new_landmarks": int(np.sum(sp)),
        "landmarks": int(len(landmarks)),
    }
    truth = None if obs_truth is None else np.asarray(obs_truth, dtype=int)
    if truth is not None and np.any(truth >= 0):
        clutter = truth < 0
        out["landmarks_seen"] = int(len(np.unique(truth[~clutter])))
        out["clutter"] = int(np.sum(clutter))
        out["matched_clutter"] = int(np.sum(clutter & (a >= 0)))
        real = (~clutter) & (a >= 0)
        mismatched = 0
        for j in np.unique(a[real]):
            ids = truth[real & (a == j)]
            mismatched += int(len(ids) - np.bincount(ids).max())
        out["mismatched"] = mismatched
        split = 0
        for t in np.unique(truth[real]):
            split += int(len(np.unique(a[real & (truth == t)])) > 1)
        out["split_landmarks"] = split
    if true_landmarks is not None and landmark_covs is not None and len(landmarks):
        est = np.asarray(landmarks, dtype=float).reshape(-1, 2)
        true = np.asarray(true_landmarks, dtype=float).reshape(-1, 2)
        d = true[:, None, :] - est[None, :, :]  # (N, M, 2)
        inv = np.linalg.inv(np.asarray(landmark_covs, dtype=float))
        d2 = np.einsum("nmi,mij,nmj->nm", d, inv, d)
        out["duplicates"] = int(np.sum(np.sum(d2 <= chi2.ppf(gate_prob, 2), axis=1) >= 2))
    return out


def format_diagnostics(diag: dict) -> str:
    """One line of :func:`association_diagnostics` for the terminal."""
    return ", ".join(f"{key.replace('_', ' ')} {value}" for key, value in diag.items())
