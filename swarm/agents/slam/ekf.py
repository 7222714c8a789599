"""EKF-SLAM in numpy: a joint Gaussian over the pose and every landmark.

State ``[x, y, yaw, l0x, l0y, l1x, l1y, ...]``; the models are in :mod:`swarm.agents.slam.models`. The
prediction touches only the pose rows and columns; the update stacks every paired detection of a scan and
applies the Joseph form ``P = (I - K H) P (I - K H)^T + K R K^T`` (computed without forming ``I - K H``); new
landmarks are initialised from the inverse observation with their full cross-covariances.
"""

from __future__ import annotations

import numpy as np

from swarm.agents.slam.association import (
    AssociationLog,
    TentativeLandmarks,
    associate,
    candidates_near,
    chi2_quantile,
)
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
        # Landmark management (JCBB): a stable key per state landmark, its sightings and the scans it was seen
        # in (mutual exclusion), whether it is confirmed, and the log of what every detection became.
        self.managed = config.association == "jcbb"
        self.keys: list[int] = []
        self._next_key = 0
        self._hits: list[int] = []
        self._born: list[int] = []
        self._scans: list[set[int]] = []
        self._confirmed: list[bool] = []
        self.log = AssociationLog()
        self.n_deleted = 0
        self.n_merged = 0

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
            self.log.record(out, np.zeros(0, dtype=bool))
            if self.managed:
                self._manage(out)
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
                    recover=cfg.recover_unambiguous is True,  # None: off in the EKF
                )
                out[res.assignment >= 0] = cand[res.assignment[res.assignment >= 0]]
                unexplained = res.unexplained
            else:
                unexplained = np.ones(m, dtype=bool)
            if np.any(unexplained):
                rows = np.flatnonzero(unexplained)
                if self.managed:
                    new_rows = [int(r) for r in rows]  # tentative, in the state at once
                else:
                    confirmed = self.tentative.observe(pts[rows], self.step)
                    new_rows = [int(r) for r in rows[confirmed]]
                new_ids = [-1] * len(new_rows)
        paired = np.flatnonzero(out >= 0)
        self._correct(z[paired], out[paired])
        for i, lid in zip(new_rows, new_ids):
            out[i] = self._add_landmark(z[i], lid)
        spawned = np.zeros(m, dtype=bool)
        spawned[new_rows] = True
        for r in np.flatnonzero(out >= 0):
            j = int(out[r])
            self._hits[j] += 1
            self._scans[j].add(self.step)
            if self._hits[j] >= cfg.min_hits:
                self._confirmed[j] = True
        self.log.record(np.array([self.keys[j] if j >= 0 else -1 for j in out]), spawned)
        if self.managed:
            out = self._manage(out)
        return out

    # ------------------------------------------------------------------ landmark management (JCBB)
    @property
    def confirmed(self) -> np.ndarray:
        """``(M,)`` True for landmarks past the tentative rule (always True unless association is JCBB)."""
        return np.array(self._confirmed, dtype=bool) if self.managed else np.ones(self.n_landmarks, bool)

    def finalize(self) -> None:
        """End of a run: delete (marginalise out) the tentative landmarks not confirmed yet (JCBB only)."""
        if self.managed:
            stale = [j for j in range(self.n_landmarks) if not self._confirmed[j]]
            if stale:
                self.n_deleted += len(stale)
                self._delete(stale)

    def _manage(self, out: np.ndarray) -> np.ndarray:
        """Merge duplicates of the landmarks seen in this scan, delete stale tentative ones; return ``out``
        renumbered to the rows after the edit."""
        cfg = self.config
        keys_out = [self.keys[j] if j >= 0 else -1 for j in out]
        if cfg.merge_duplicates:
            for key in {k for k in keys_out if k >= 0}:
                if key in self.keys:
                    self._merge_around(self.keys.index(key))
        stale = [
            j
            for j in range(self.n_landmarks)
            if not self._confirmed[j] and self.step - self._born[j] >= cfg.tentative_window_steps
        ]
        if stale:
            self.n_deleted += len(stale)
            self._delete(stale)
        row = {k: i for i, k in enumerate(self.keys)}
        return np.array([row.get(k, -1) if k >= 0 else -1 for k in keys_out], dtype=int)

    def _merge_around(self, a: int) -> None:
        """Fuse into landmark ``a`` every landmark jointly within the gate of it and never seen with it."""
        cfg = self.config
        lms = self.landmarks
        near = np.flatnonzero(np.linalg.norm(lms - lms[a], axis=1) <= cfg.candidate_radius_m)
        gate = chi2_quantile(cfg.gate_prob, 2)
        ia = 3 + 2 * a
        best, best_d2 = -1, gate
        for b in near:
            b = int(b)
            if b == a or self._scans[a] & self._scans[b]:
                continue
            ib = 3 + 2 * b
            d = lms[a] - lms[b]
            S = (
                self.P[ia : ia + 2, ia : ia + 2]
                + self.P[ib : ib + 2, ib : ib + 2]
                - self.P[ia : ia + 2, ib : ib + 2]
                - self.P[ib : ib + 2, ia : ia + 2]
            )
            d2 = float(d @ np.linalg.solve(S, d))
            if d2 <= best_d2:
                best, best_d2 = b, d2
        if best >= 0:
            self._merge(a, best)

    def _merge(self, a: int, b: int) -> None:
        """Fuse landmarks ``a`` and ``b`` (the constraint ``l_a - l_b = 0``) and keep the older key."""
        if self.keys[b] < self.keys[a]:
            a, b = b, a
        ia, ib = 3 + 2 * a, 3 + 2 * b
        H = np.zeros((2, len(self.mu)))
        H[:, ia : ia + 2] = np.eye(2)
        H[:, ib : ib + 2] = -np.eye(2)
        nu = -(self.mu[ia : ia + 2] - self.mu[ib : ib + 2])
        PHt = self.P @ H.T
        S = H @ PHt
        K = np.linalg.solve(S, PHt.T).T
        self.mu = self.mu + K @ nu
        self.mu[2] = wrap_angle(self.mu[2])
        self.P = self.P - K @ PHt.T
        self._sym()
        self._history[-1] = self.mu[:3].copy()
        self._hits[a] += self._hits[b]
        self._scans[a] |= self._scans[b]
        self._confirmed[a] = self._confirmed[a] or self._confirmed[b] or self._hits[a] >= self.config.min_hits
        self._born[a] = min(self._born[a], self._born[b])
        self.log.merge(self.keys[b], self.keys[a])
        self.n_merged += 1
        self._delete([b])

    def _delete(self, rows: list[int]) -> None:
        """Marginalise landmarks out of the state (drop their rows and columns)."""
        drop = set(rows)
        keep_lm = [j for j in range(self.n_landmarks) if j not in drop]
        sel = np.concatenate([np.arange(3)] + [np.arange(3 + 2 * j, 5 + 2 * j) for j in keep_lm])
        self.mu = self.mu[sel]
        self.P = self.P[np.ix_(sel, sel)]
        for name in ("keys", "ids", "_hits", "_born", "_scans", "_confirmed"):
            setattr(self, name, [getattr(self, name)[j] for j in keep_lm])
        self._id_index = {lid: i for i, lid in enumerate(self.ids) if lid >= 0}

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
        self.keys.append(self._next_key)
        self._next_key += 1
        self._hits.append(0)
        self._born.append(self.step)
        self._scans.append(set())
        self._confirmed.append(False)
        if lid >= 0:
            self._id_index[lid] = index
        return index

    def _sym(self) -> None:
        self.P = 0.5 * (self.P + self.P.T)
