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
