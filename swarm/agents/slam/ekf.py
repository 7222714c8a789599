"""EKF-SLAM in numpy: a joint Gaussian over the pose and every landmark.

State ``[x, y, yaw, l0x, l0y, l1x, l1y, ...]``; the models are in :mod:`swarm.agents.slam.models`. The
prediction touches only the pose rows and columns; the update stacks every paired detection of a scan and
applies the Joseph form ``P = (I - K H) P (I - K H)^T + K R K^T`` (computed without forming ``I - K H``); new
landmarks are initialised from the inverse observation with their full cross-covariances.
"""

from __future__ import annotations

import numpy as np

from swarm.agents.slam.association import TentativeLandmarks, associate, candidates_near
from swarm.agents.slam.models import SlamConfig, inverse_observe, motion, observe
from swarm.errors import SwarmInputError
from swarm.geometry import wrap_angle


class EkfSlam:
    """EKF-SLAM estimator (implements :class:`~swarm.agents.slam.models.SlamEstimator`).

    Args:
        config: Noise models and association settings.
        initial_pose: ``[x, y, yaw]`` at step 0.
        initial_cov: 3x3 initial pose covariance (default ``config.P0``).
    """

    def __init__(
        self, config: SlamConfig, initial_pose: np.ndarray, initial_cov: np.ndarray | None = None
    ) -> None:
        self.config = config
        self.mu = np.array(initial_pose, dtype=float).reshape(3)
        self.mu[2] = wrap_angle(self.mu[2])
        self.P = np.array(config.P0 if initial_cov is None else initial_cov, dtype=float).reshape(3, 3)
        self.ids: list[int] = []  # external id per landmark (-1 when unknown)
        self._id_index: dict[int, int] = {}
        self._history: list[np.ndarray] = [self.mu[:3].copy()]
        self.step = 0
        self.tentative = TentativeLandmarks(
            config.min_hits, config.tentative_window_steps, config.tentative_radius_m
        )
        self.last_nis: float | None = None
        self.last_nis_dof = 0

    # ------------------------------------------------------------------ protocol
    @property
    def pose(self) -> np.ndarray:
        return self.mu[:3].copy()

    @property
    def pose_cov(self) -> np.ndarray:
        return self.P[:3, :3].copy()

    @property
    def landmarks(self) -> np.ndarray:
        return self.mu[3:].reshape(-1, 2).copy()

    @property
    def n_landmarks(self) -> int:
        return (len(self.mu) - 3) // 2

    def landmark_cov(self, i: int) -> np.ndarray:
        """Marginal covariance (2x2) of landmark ``i``."""
        a = 3 + 2 * i
        return self.P[a : a + 2, a : a + 2].copy()

    def trajectory(self) -> np.ndarray:
        return np.array(self._history)

    # ------------------------------------------------------------------ filter
    def predict(self, odometry: np.ndarray, dt: float, u_cov: np.ndarray | None = None) -> None:
        """Propagate the pose by body-frame odometry ``[vx, vy, yaw_rate]`` over ``dt`` seconds.

        ``u_cov`` (3x3) is this step's odometry covariance; default ``config.Q``.
        """
        u = np.asarray(odometry, dtype=float).reshape(3)
        Q = self.config.Q if u_cov is None else np.asarray(u_cov, dtype=float).reshape(3, 3)
        new, F, G = motion(self.mu[:3], u, dt)
        self.mu[:3] = new
        P = self.P
        P[:3, :] = F @ P[:3, :]
        P[:, :3] = P[:, :3] @ F.T
        P[:3, :3] += G @ Q @ G.T
        self._sym()
        self.step += 1
        self._history.append(self.mu[:3].copy())

    def update(self, ranges: np.ndarray, bearings: np.ndarray, ids: np.ndarray | None = None) -> np.ndarray:
        """Fuse one scan of detections; return the landmark index each was paired with (-1: none)."""
        z = np.stack([np.asarray(ranges, float).ravel(), wrap_angle(np.asarray(bearings, float).ravel())], 1)
        m = len(z)
        out = np.full(m, -1, dtype=int)
        if m == 0:
            self.last_nis, self.last_nis_dof = None, 0
            return out
        cfg = self.config
        new_rows: list[int] = []
        new_ids: list[int] = []
        if cfg.association == "known":
            if ids is None:
                raise SwarmInputError(
                    "ids", "association 'known' needs landmark ids", "pass ids or use nn/jcbb"
                )
            ids = np.asarray(ids, dtype=int).ravel()
            for i, lid in enumerate(ids):
                if lid < 0:
                    continue  # declared clutter
                if lid in self._id_index:
                    out[i] = self._id_index[lid]
                else:
                    new_rows.append(i)
                    new_ids.append(int(lid))
        else:
            pts, _, _ = inverse_observe(self.mu[:3], z)
            cand = candidates_near(pts, self.landmarks, cfg.candidate_radius_m)
            if len(cand):
                z_hat, Hx, Hl = observe(self.mu[:3], self.landmarks[cand])
                sel = np.concatenate([np.arange(3)] + [np.arange(3 + 2 * j, 5 + 2 * j) for j in cand])
                res = associate(
                    cfg.association,
                    z,
                    z_hat,
                    Hx,
                    Hl,
                    self.P[np.ix_(sel, sel)],
                    cfg.R,
                    gate_prob=cfg.gate_prob,
                    new_landmark_prob=cfg.new_landmark_prob,
                )
                out[res.assignment >= 0] = cand[res.assignment[res.assignment >= 0]]
                unexplained = res.unexplained
            else:
                unexplained = np.ones(m, dtype=bool)
            if np.any(unexplained):
                rows = np.flatnonzero(unexplained)
                confirmed = self.tentative.observe(pts[rows], self.step)
                new_rows = [int(r) for r in rows[confirmed]]
                new_ids = [-1] * len(new_rows)
        paired = np.flatnonzero(out >= 0)
        self._correct(z[paired], out[paired])
        for i, lid in zip(new_rows, new_ids):
            out[i] = self._add_landmark(z[i], lid)
        return out

    # ------------------------------------------------------------------ internals
    def _correct(self, z: np.ndarray, lms: np.ndarray) -> None:
        k = len(z)
        if k == 0:
            self.last_nis, self.last_nis_dof = None, 0
            return
        d = len(self.mu)
        z_hat, Hx, Hl = observe(self.mu[:3], self.landmarks[lms])
        H = np.zeros((2 * k, d))
        for r, j in enumerate(lms):
            H[2 * r : 2 * r + 2, :3] = Hx[r]
            H[2 * r : 2 * r + 2, 3 + 2 * j : 5 + 2 * j] = Hl[r]
        nu = (z - z_hat).ravel()
        nu[1::2] = wrap_angle(nu[1::2])
        R = np.kron(np.eye(k), self.config.R)
        PHt = self.P @ H.T
        S = H @ PHt + R
        K = np.linalg.solve(S, PHt.T).T
        self.last_nis = float(nu @ np.linalg.solve(S, nu))
        self.last_nis_dof = 2 * k
        self.mu = self.mu + K @ nu
        self.mu[2] = wrap_angle(self.mu[2])
        # Joseph form (I - KH) P (I - KH)^T + K R K^T, evaluated as A = P - K (H P); A - (A H^T) K^T + K R K^T.
        A = self.P - K @ PHt.T
        self.P = A - (A @ H.T) @ K.T + K @ R @ K.T
        self._sym()
        self._history[-1] = self.mu[:3].copy()

    def _add_landmark(self, z: np.ndarray, lid: int) -> int:
        pts, Gx, Gz = inverse_observe(self.mu[:3], z[None, :])
        Gx, Gz = Gx[0], Gz[0]
        d = len(self.mu)
        P = np.zeros((d + 2, d + 2))
        P[:d, :d] = self.P
        cross = Gx @ self.P[:3, :]  # (2, d)
        P[d:, :d] = cross
        P[:d, d:] = cross.T
        P[d:, d:] = Gx @ self.P[:3, :3] @ Gx.T + Gz @ self.config.R @ Gz.T
        self.P = P
        self.mu = np.concatenate([self.mu, pts[0]])
        index = self.n_landmarks - 1
        self.ids.append(lid)
        if lid >= 0:
            self._id_index[lid] = index
        return index

    def _sym(self) -> None:
        self.P = 0.5 * (self.P + self.P.T)
