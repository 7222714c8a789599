"""Incremental smoothing SLAM with GTSAM's iSAM2.

Poses ``x_k`` are ``gtsam.Pose2``, landmarks ``l_j`` ``gtsam.Point2``; odometry enters as
``BetweenFactorPose2(x_k, x_{k+1}, Pose2(vx dt, vy dt, yaw_rate dt))`` and detections as
``BearingRangeFactor2D``. Each step makes exactly one ``ISAM2.update`` holding only that step's new factors and
values. Data association (NN or JCBB) uses iSAM2's joint marginal of the last pose and the candidate landmarks,
propagated through the motion model to the predicted pose — the same problem the EKF solves.

Two modes:

* ``"smoothing"``: relinearisation on (the full nonlinear smoother);
* ``"ekf"``: relinearisation off and no wildfire cut-off, so every factor stays linearised where it was added;
  on a linear-Gaussian problem the estimate and marginals equal the EKF's.

GTSAM keeps pose uncertainty in the body-frame tangent space (``pose ∘ Exp(xi)``); this class converts to the
world-frame additive covariance the EKF uses with ``T = blockdiag(R(yaw), 1)``.
"""

from __future__ import annotations

from typing import Literal

import gtsam
import numpy as np

from swarm.agents.slam.association import TentativeLandmarks, associate, candidates_near
from swarm.agents.slam.models import SlamConfig, inverse_observe, motion, observe, rot2, wrap_angle
from swarm.errors import SwarmInputError

Mode = Literal["smoothing", "ekf"]


def X(k: int) -> int:
    """Key of pose ``k``."""
    return gtsam.symbol("x", k)


def L(j: int) -> int:
    """Key of landmark ``j``."""
    return gtsam.symbol("l", j)


def _tangent_to_world(yaw: float) -> np.ndarray:
    T = np.eye(3)
    T[:2, :2] = rot2(yaw)
    return T


class Isam2Slam:
    """iSAM2 SLAM estimator (implements :class:`~swarm.agents.slam.models.SlamEstimator`).

    Args:
        config: Noise models and association settings.
        initial_pose: ``[x, y, yaw]`` at step 0.
        initial_cov: 3x3 world-frame initial covariance (default ``config.P0``).
        mode: ``"smoothing"`` or ``"ekf"`` (see the module docstring).
        relinearize_threshold: iSAM2's relinearisation threshold in smoothing mode.
        relinearize_skip: Relinearisation check interval (updates) in smoothing mode.
        track_pose_cov: Compute the marginal covariance of the newest pose after every update (needed for
            :attr:`pose_cov`; costs a little per step).
        refresh_every: With known ids, the newest pose's initial value is dead-reckoned from iSAM2's estimate
            for at most this many steps (reading the estimate costs a partial back-substitution).
    """

    def __init__(
        self,
        config: SlamConfig,
        initial_pose: np.ndarray,
        initial_cov: np.ndarray | None = None,
        *,
        mode: Mode = "smoothing",
        relinearize_threshold: float = 0.05,
        relinearize_skip: int = 10,
        track_pose_cov: bool = True,
        refresh_every: int = 10,
    ) -> None:
        if mode not in ("smoothing", "ekf"):
            raise SwarmInputError("mode", f"unknown iSAM2 mode {mode!r}", "use 'smoothing' or 'ekf'")
        self.config = config
        self.mode = mode
        self.track_pose_cov = track_pose_cov
        params = gtsam.ISAM2Params()
        if mode == "ekf":
            params.enableRelinearization = False
            params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(0.0))
        else:
            params.setRelinearizeThreshold(relinearize_threshold)
            params.relinearizeSkip = relinearize_skip
        self.isam = gtsam.ISAM2(params)
        pose0 = np.array(initial_pose, dtype=float).reshape(3)
        pose0[2] = wrap_angle(pose0[2])
        P0w = np.array(config.P0 if initial_cov is None else initial_cov, dtype=float).reshape(3, 3)
        Tinv = np.linalg.inv(_tangent_to_world(pose0[2]))
        graph = gtsam.NonlinearFactorGraph()
        graph.add(
            gtsam.PriorFactorPose2(
                X(0), gtsam.Pose2(*pose0), gtsam.noiseModel.Gaussian.Covariance(Tinv @ P0w @ Tinv.T)
            )
        )
        values = gtsam.Values()
        values.insert(X(0), gtsam.Pose2(*pose0))
        self.initial = gtsam.Values()  # every initial value ever inserted (for a batch comparison)
        self.initial.insert(values)
        self.isam.update(graph, values)
        self.k = 0
        self._pose = pose0
        self._pose_exact = True
        self._stale_steps = 0
        self.refresh_every = refresh_every
        self._pose_cov = P0w
        self._pending: tuple | None = None
        self.ids: list[int] = []
        self._id_index: dict[int, int] = {}
        self._lm_cache = np.zeros((0, 2))
        self.step = 0
        self.tentative = TentativeLandmarks(
            config.min_hits, config.tentative_window_steps, config.tentative_radius_m
        )
        self.n_updates = 1

    # ------------------------------------------------------------------ protocol
    @property
    def pose(self) -> np.ndarray:
        if self._pending is None:
            self._refresh_pose()
            return self._pose.copy()
        return np.array(self._pending[2])

    @property
    def pose_cov(self) -> np.ndarray:
        if self._pending is not None:
            F, GQG = self._pending[3:5]
            return F @ self._pose_cov @ F.T + GQG
        return self._pose_cov.copy()

    @property
    def n_landmarks(self) -> int:
        return len(self.ids)

    @property
    def landmarks(self) -> np.ndarray:
        self.flush()
        return self._landmark_estimates()

    def landmark_cov(self, i: int) -> np.ndarray:
        """Marginal covariance (2x2) of landmark ``i``."""
        self.flush()
        return np.asarray(self.isam.marginalCovariance(L(i)))

    def trajectory(self) -> np.ndarray:
        self.flush()
        return gtsam.utilities.extractPose2(self.isam.calculateEstimate())

    def graph(self) -> gtsam.NonlinearFactorGraph:
        """Every factor added so far (for a batch solution of the same problem)."""
        self.flush()
        return self.isam.getFactorsUnsafe()

    # ------------------------------------------------------------------ steps
    def predict(self, odometry: np.ndarray, dt: float) -> None:
        """Queue the odometry factor of one step (committed by the next :meth:`update`)."""
        self.flush()
        if self.mode == "ekf":
            self._refresh_pose()
        u = np.asarray(odometry, dtype=float).reshape(3)
        self._pending = self._prediction(u, dt)
        self.step += 1

    def _prediction(self, u: np.ndarray, dt: float) -> tuple:
        delta = u * dt
        pred, F, G = motion(self._pose, u, dt)
        GQG = G @ self.config.Q @ G.T
        # Noise of the relative pose in GTSAM's between-error coordinates: blockdiag(R(-dyaw), 1) dt^2 Q (.)^T.
        J = np.eye(3)
        J[:2, :2] = rot2(-delta[2])
        cov = J @ (dt**2 * self.config.Q) @ J.T
        noise = gtsam.noiseModel.Gaussian.Covariance(cov)
        return (gtsam.Pose2(*delta), noise, pred, F, GQG, u, dt)

    def _refresh_pose(self) -> None:
        """Replace the dead-reckoned latest pose by iSAM2's estimate (a partial back-substitution)."""
        if not self._pose_exact:
            est = self.isam.calculateEstimatePose2(X(self.k))
            self._pose = np.array([est.x(), est.y(), est.theta()])
            self._pose_exact = True
            self._stale_steps = 0

    def flush(self) -> None:
        """Commit a queued odometry step that had no :meth:`update`."""
        if self._pending is not None:
            self._commit([], [], np.zeros((0, 2)), [])

    def update(self, ranges: np.ndarray, bearings: np.ndarray, ids: np.ndarray | None = None) -> np.ndarray:
        """Associate and add one scan, then run one ``ISAM2.update``; return each detection's landmark."""
        z = np.stack([np.asarray(ranges, float).ravel(), wrap_angle(np.asarray(bearings, float).ravel())], 1)
        m = len(z)
        out = np.full(m, -1, dtype=int)
        if self._pending is None:
            raise SwarmInputError("update", "called before predict", "call predict(odometry, dt) first")
        cfg = self.config
        if m and cfg.association == "known" and ids is not None:
            new_id = any(int(i) >= 0 and int(i) not in self._id_index for i in np.asarray(ids).ravel())
            needs_estimate = new_id or self._stale_steps >= self.refresh_every
        else:
            needs_estimate = m > 0
        if needs_estimate and not self._pose_exact:
            # Association and new landmarks need the best estimate: re-predict from it. (With known ids the
            # latest pose is dead-reckoned for up to refresh_every steps, as only new landmarks need it.)
            self._refresh_pose()
            self._pending = self._prediction(*self._pending[5:])
        pred = self._pending[2]
        new_rows: list[int] = []
        new_ids: list[int] = []
        if m and cfg.association == "known":
            if ids is None:
                raise SwarmInputError(
                    "ids", "association 'known' needs landmark ids", "pass ids or use nn/jcbb"
                )
            for i, lid in enumerate(np.asarray(ids, dtype=int).ravel()):
                if lid < 0:
                    continue
                if lid in self._id_index:
                    out[i] = self._id_index[lid]
                else:
                    new_rows.append(i)
                    new_ids.append(int(lid))
        elif m:
            pts, _, _ = inverse_observe(pred, z)
            lms = self._landmark_estimates()
            cand = candidates_near(pts, lms, cfg.candidate_radius_m)
            unexplained = np.ones(m, dtype=bool)
            if len(cand):
                P = self._predicted_joint_cov(cand)
                z_hat, Hx, Hl = observe(pred, lms[cand])
                res = associate(
                    cfg.association,
                    z,
                    z_hat,
                    Hx,
                    Hl,
                    P,
                    cfg.R,
                    gate_prob=cfg.gate_prob,
                    new_landmark_prob=cfg.new_landmark_prob,
                )
                out[res.assignment >= 0] = cand[res.assignment[res.assignment >= 0]]
                unexplained = res.unexplained
            if np.any(unexplained):
                rows = np.flatnonzero(unexplained)
                confirmed = self.tentative.observe(pts[rows], self.step)
                new_rows = [int(r) for r in rows[confirmed]]
                new_ids = [-1] * len(new_rows)
        paired = list(np.flatnonzero(out >= 0))
        first_new = self.n_landmarks
        for n, (i, lid) in enumerate(zip(new_rows, new_ids)):
            out[i] = first_new + n
            self.ids.append(lid)
            if lid >= 0:
                self._id_index[lid] = first_new + n
        self._commit(paired + new_rows, list(out[paired + new_rows]), z, new_rows)
        return out

    # ------------------------------------------------------------------ internals
    def _commit(self, rows: list[int], lms: list[int], z: np.ndarray, new_rows: list[int]) -> None:
        assert self._pending is not None
        delta, noise, pred = self._pending[:3]
        k1 = self.k + 1
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        graph.add(gtsam.BetweenFactorPose2(X(self.k), X(k1), delta, noise))
        values.insert(X(k1), gtsam.Pose2(*pred))
        obs_noise = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([self.config.bearing_sigma_rad, self.config.range_sigma_m])
        )
        new_set = set(new_rows)
        for i, j in zip(rows, lms):
            r, b = z[i]
            graph.add(gtsam.BearingRangeFactor2D(X(k1), L(int(j)), gtsam.Rot2(b), r, obs_noise))
            if i in new_set:
                p, _, _ = inverse_observe(pred, z[i][None, :])
                values.insert(L(int(j)), gtsam.Point2(*p[0]))
        self.initial.insert(values)
        self.isam.update(graph, values)
        self.n_updates += 1
        self.k = k1
        self._pending = None
        # The latest pose is dead-reckoned from the last estimate until someone needs the estimate itself.
        self._pose = np.asarray(pred, dtype=float)
        self._pose_exact = False
        self._stale_steps += 1
        if self.mode == "ekf":
            self._refresh_pose()
        if self.track_pose_cov:
            T = _tangent_to_world(self._pose[2])
            self._pose_cov = T @ np.asarray(self.isam.marginalCovariance(X(k1))) @ T.T
        self._lm_cache = None  # type: ignore[assignment]

    def _landmark_estimates(self) -> np.ndarray:
        if self._lm_cache is None or len(self._lm_cache) != self.n_landmarks:
            self._lm_cache = np.array(
                [np.asarray(self.isam.calculateEstimatePoint2(L(j))) for j in range(self.n_landmarks)]
            ).reshape(-1, 2)
        return self._lm_cache

    def _predicted_joint_cov(self, cand: np.ndarray) -> np.ndarray:
        """World-frame joint covariance of [predicted pose, candidate landmarks] from iSAM2's marginals."""
        assert self._pending is not None
        F, GQG = self._pending[3:5]
        keys = [X(self.k)] + [L(int(j)) for j in cand]
        jm = self.isam.jointMarginalCovariance(keys)
        n = len(keys)
        sizes = [3] + [2] * (n - 1)
        off = np.concatenate([[0], np.cumsum(sizes)])
        P = np.zeros((off[-1], off[-1]))
        for a in range(n):
            for b in range(a, n):
                blk = np.asarray(jm.at(keys[a], keys[b]))
                P[off[a] : off[a + 1], off[b] : off[b + 1]] = blk
                P[off[b] : off[b + 1], off[a] : off[a + 1]] = blk.T
        T = np.eye(off[-1])
        T[:3, :3] = _tangent_to_world(self._pose[2])
        P = T @ P @ T.T
        # EKF prediction on the marginal: pose rows/cols through F, plus process noise.
        P[:3, :] = F @ P[:3, :]
        P[:, :3] = P[:, :3] @ F.T
        P[:3, :3] += GQG
        return 0.5 * (P + P.T)
