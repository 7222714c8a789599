"""Incremental smoothing SLAM with GTSAM's iSAM2.

Poses ``x_k`` are ``gtsam.Pose2``, landmarks ``l_j`` ``gtsam.Point2``; odometry enters as
``BetweenFactorPose2(x_k, x_{k+1}, Pose2(vx dt, vy dt, yaw_rate dt))`` and detections as
``BearingRangeFactor2D``. By default each step makes exactly one ``ISAM2.update`` holding only that step's new
factors and values; with ``max_deferred_scans`` steps are queued and enter together. Data association (NN or
JCBB) uses iSAM2's joint marginal of the last committed pose and the candidate landmarks, propagated through the
motion model to the predicted pose — the same problem the EKF solves.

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

from swarm.agents.slam.association import (
    AssociationLog,
    TentativeLandmarks,
    associate,
    candidates_near,
    chi2_quantile,
    less_likely_than_new,
    match_constellation,
)
from swarm.agents.slam.models import SlamConfig, inverse_observe, motion, observe, rot2, wrap_angle
from swarm.errors import SwarmInputError

Mode = Literal["smoothing", "ekf"]


def X(k: int) -> int:
    """Key of pose ``k``."""
    return gtsam.symbol("x", k)


def L(j: int) -> int:
    """Key of landmark ``j``."""
    return gtsam.symbol("l", j)


def B(s: int) -> int:
    """Key of the odometry's yaw-rate bias over segment ``s``."""
    return gtsam.symbol("b", s)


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
        max_deferred_scans: Smoothing mode only: with known ids, up to this many scans whose detections all
            belong to mapped landmarks (and any number of steps without detections) are queued and enter iSAM2 together in one
            ``ISAM2.update`` (0: one update per step). A scan that starts a landmark commits the queue at once.
            Association meanwhile uses the marginals of the last committed pose, propagated through the queued
            odometry (a conservative covariance: the queued sightings are left out), and the same final graph
            is built either way. With nn/jcbb only steps without detections are deferred (their queue is
            exact: the newest pose is the last estimate composed with the odometry, its covariance propagated).
        wildfire_threshold: Smoothing mode: iSAM2's Gauss-Newton wildfire threshold (GTSAM's default is 0.001):
            reading an estimate back-substitutes only where the update changed the solution by more than this
            (tangent units: m, rad). 0.01 made Victoria Park without ids 20 % cheaper (55.6 against 69.8 s CPU,
            at the same load) with the same 193 landmarks and trajectory (RMS difference below 1 cm).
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
        max_deferred_scans: int = 0,
        wildfire_threshold: float = 0.01,
    ) -> None:
        if mode not in ("smoothing", "ekf"):
            raise SwarmInputError("mode", f"unknown iSAM2 mode {mode!r}", "use 'smoothing' or 'ekf'")
        self.config = config
        self.mode = mode
        self.track_pose_cov = track_pose_cov
        self._Q = config.Q
        self._obs_noise = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([config.bearing_sigma_rad, config.range_sigma_m])
        )
        self._relinearize_skip = relinearize_skip
        if max_deferred_scans < 0:
            raise SwarmInputError("max_deferred_scans", f"must be >= 0, got {max_deferred_scans}")
        self.max_deferred_scans = max_deferred_scans if mode == "smoothing" else 0
        # Steps queued for the next ISAM2.update: factors, values, scans with detections among them, and the
        # propagation (world-frame Jacobian and noise) from the last committed pose to the newest one.
        self._queue_graph = gtsam.NonlinearFactorGraph()
        self._queue_values = gtsam.Values()
        self._queued_scans = 0
        self._k_graph = 0
        self._F_acc = np.eye(3)
        self._Q_acc = np.zeros((3, 3))
        self._seen_queued: set[int] = set()
        self._jm_cache: tuple | None = None  # (keys, JointMarginal) of the last committed state
        params = gtsam.ISAM2Params()
        if mode == "ekf":
            params.enableRelinearization = False
            params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(0.0))
        else:
            params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(wildfire_threshold))
            params.setRelinearizeThreshold(relinearize_threshold)
            params.relinearizeSkip = relinearize_skip
        if mode == "smoothing" and config.odometry_yaw_bias_walk_rad_s_sqrt_s > 0:
            # With the bias state, Cholesky met an indeterminate pivot on Victoria Park (with the ids, step 4701);
            # QR does not.
            params.setFactorization("QR")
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
        self._base_pose = pose0.copy()  # value of the last committed pose the queue is propagated from
        self._pose_exact = True
        self._stale_steps = 0
        self.refresh_every = refresh_every
        self._pose_cov = P0w
        self._pending: tuple | None = None
        self._key_ids: list[int] = []  # external id of every landmark key ever made (-1 unknown)
        self._id_index: dict[int, int] = {}
        self._merged: set[int] = set()  # keys fused into another landmark (JCBB re-association)
        self._into: dict[int, int] = {}  # fused key -> the key it was fused into
        self._scans_by_key: list[set[int]] = []
        self._born: list[int] = []  # step each landmark key was started at
        # Geometric loop closures: (step, [(young key, old key)], ConstellationMatch) each.
        self.loop_closures: list[tuple[int, list[tuple[int, int]], object]] = []
        self._lm_cache = np.zeros((0, 2))
        self.step = 0
        self.tentative = TentativeLandmarks(
            config.min_hits, config.tentative_window_steps, config.tentative_radius_m
        )
        self.n_updates = 1
        # Landmark management (JCBB): tentative landmarks wait outside the graph with every sighting
        # (pose index, scan, detection, measurement); confirmed, they enter with all of them as factors.
        self.managed = config.association == "jcbb"
        self._tentative: list[dict] = []
        self._confirming: list[tuple[int, dict]] = []
        self.log = AssociationLog()
        self.n_deleted = 0
        self.n_merged = 0
        self.n_dropped_sightings = 0  # sightings removed after a loop closure (loop_closure_recheck)
        self.n_split = 0  # landmarks split after a loop closure (loop_closure_recheck)
        # Odometry self-calibration (smoothing mode): a yaw-rate bias per segment of steps, a random walk.
        self.bias_on = mode == "smoothing" and config.odometry_yaw_bias_walk_rad_s_sqrt_s > 0
        self._bias_seg = -1  # newest bias segment in the graph (or queue)
        self._bias = 0.0  # the bias the odometry is corrected with (last read from the estimate)
        self._bias_t = 0.0  # time since the newest segment began (s)

    # ------------------------------------------------------------------ protocol
    @property
    def pose(self) -> np.ndarray:
        if self._pending is None:
            self._refresh_pose()
            return self._pose.copy()
        return np.array(self._pending[2])

    @property
    def pose_cov(self) -> np.ndarray:
        F, GQG = self._pending[3:5] if self._pending is not None else (self._F_acc, self._Q_acc)
        return F @ self._pose_cov @ F.T + GQG

    @property
    def n_landmarks(self) -> int:
        return len(self._key_ids) - len(self._merged)

    @property
    def keys(self) -> list[int]:
        """Stable key ``j`` (GTSAM ``l_j``) of each map landmark; keys merged into another are left out."""
        return [k for k in range(len(self._key_ids)) if k not in self._merged]

    @property
    def ids(self) -> list[int]:
        """External id of each map landmark (-1 when unknown)."""
        return [self._key_ids[k] for k in self.keys]

    def finalize(self) -> None:
        """End of a run: commit the queued steps, let iSAM2 settle (in smoothing mode, ``relinearize_skip``
        empty updates: one relinearisation check and Gauss-Newton steps on the whole tree; on Victoria Park's
        first 2000 steps this takes the graph error from 1254 to 1175, batch Levenberg-Marquardt's 1173) and
        forget the tentative landmarks (never in the graph)."""
        self.flush(force=True)
        if self.mode == "smoothing":
            for _ in range(self._relinearize_skip):
                self.isam.update()
            self.n_updates += self._relinearize_skip
        self.n_deleted += len(self._tentative)
        self._tentative = []

    @property
    def landmarks(self) -> np.ndarray:
        """The map from a full back-substitution (``calculateBestEstimate``: no wildfire cut-off)."""
        self.flush(force=True)
        est = self.isam.calculateBestEstimate()
        return np.array([np.asarray(est.atPoint2(L(j))) for j in self.keys]).reshape(-1, 2)

    def landmark_cov(self, i: int) -> np.ndarray:
        """Marginal covariance (2x2) of landmark ``i``."""
        self.flush(force=True)
        return np.asarray(self.isam.marginalCovariance(L(self.keys[i])))

    def trajectory(self) -> np.ndarray:
        """Every pose from a full back-substitution (``calculateBestEstimate``)."""
        self.flush(force=True)
        return gtsam.utilities.extractPose2(self.isam.calculateBestEstimate())

    def yaw_bias(self) -> np.ndarray:
        """The smoothed odometry yaw-rate bias of every step ``(k,)`` (rad/s, the error of the measured yaw
        rate: the estimator turns by ``yaw_rate - b``; zeros when the self-calibration is off): step ``t``
        (pose ``t`` to ``t+1``) carries its segment's value."""
        if not self.bias_on or self._bias_seg < 0:
            return np.zeros(self.k)
        self.flush(force=True)
        est = self.isam.calculateBestEstimate()
        seg = np.array([est.atVector(B(s))[0] for s in range(self._bias_seg + 1)])
        return seg[np.arange(self.k) // self.config.odometry_yaw_bias_segment_steps]

    def graph(self) -> gtsam.NonlinearFactorGraph:
        """Every factor added so far (for a batch solution of the same problem)."""
        self.flush(force=True)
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

    def _prediction(self, u_raw: np.ndarray, dt: float) -> tuple:
        u = u_raw - np.array([0.0, 0.0, self._bias]) if self.bias_on else u_raw
        delta = u * dt
        pred, F1, G = motion(self._pose, u, dt)
        GQG = G @ self._Q @ G.T
        # From the last committed pose through the queue to the predicted one.
        F = F1 @ self._F_acc
        Q_total = F1 @ self._Q_acc @ F1.T + GQG
        # Noise of the relative pose in GTSAM's between-error coordinates: blockdiag(R(-dyaw), 1) dt^2 Q (.)^T.
        J = np.eye(3)
        J[:2, :2] = rot2(-delta[2])
        cov = J @ (dt**2 * self._Q) @ J.T
        noise = gtsam.noiseModel.Gaussian.Covariance(cov)
        return (gtsam.Pose2(*delta), noise, pred, F, Q_total, u_raw, dt, GQG)

    def _refresh_pose(self) -> None:
        """Replace the dead-reckoned latest pose by iSAM2's estimate (a partial back-substitution); a queue of
        deferred steps is committed first."""
        if not self._pose_exact:
            self._commit_queue()
            est = self.isam.calculateEstimatePose2(X(self.k))
            self._pose = np.array([est.x(), est.y(), est.theta()])
            if self.bias_on and self._bias_seg >= 0:
                self._bias = float(self.isam.calculateEstimateVector(B(self._bias_seg))[0])
            self._base_pose = self._pose.copy()
            self._pose_exact = True
            self._stale_steps = 0

    def flush(self, force: bool = False) -> None:
        """Commit a queued odometry step that had no :meth:`update` (``force``: and every deferred step)."""
        if self._pending is not None:
            self._commit([], [], np.zeros((0, 2)), [], defer=not force)
        if force:
            self._commit_queue()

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
            self._pending = self._prediction(*self._pending[5:7])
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
            live = np.array(self.keys, dtype=int)
            cand = live[candidates_near(pts, lms[live], cfg.candidate_radius_m)] if len(live) else live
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
                    recover=cfg.recover_unambiguous is not False,  # None: on in iSAM2
                )
                assign, unexplained = res.assignment.copy(), res.unexplained.copy()
                if cfg.new_landmark_likelihood_test:
                    # The density of landmarks around each detection, from the map (candidate_radius_m).
                    near = np.linalg.norm(lms[live][None, :, :] - pts[:, None, :], axis=2)
                    rc = cfg.candidate_radius_m
                    density = np.sum(near <= rc, axis=1) / (np.pi * rc**2)
                    unlikely = less_likely_than_new(z, Hx, Hl, P, cfg.R, assign, res.d2, density)
                    assign[unlikely] = -1
                    unexplained |= unlikely
                out[assign >= 0] = cand[assign[assign >= 0]]
            if np.any(unexplained):
                rows = np.flatnonzero(unexplained)
                if self.managed:
                    new_rows = self._tentative_step(z, rows, pred)
                else:
                    confirmed = self.tentative.observe(pts[rows], self.step)
                    new_rows = [int(r) for r in rows[confirmed]]
                new_ids = [-1] * len(new_rows)
        elif self.managed:
            self._tentative_step(z, np.zeros(0, dtype=int), pred)
        paired = list(np.flatnonzero(out >= 0))
        first_new = len(self._key_ids)
        for n, (i, lid) in enumerate(zip(new_rows, new_ids)):
            out[i] = first_new + n
            self._key_ids.append(lid)
            self._scans_by_key.append(set())
            self._born.append(self.step)
            if lid >= 0:
                self._id_index[lid] = first_new + n
        spawned = np.zeros(m, dtype=bool)
        scan = self.log.record(out, spawned)
        extra = self._confirm_tentatives(new_rows, out, scan) if self.managed else []
        # A scan that starts a landmark commits at once (the next scan must be able to pair with it).
        defer = (
            not new_rows
            and not extra
            and (m == 0 or (cfg.association == "known" and self._queued_scans < self.max_deferred_scans))
        )
        committed = self._commit(paired + new_rows, list(out[paired + new_rows]), z, new_rows, extra, defer)
        seen = {int(j) for j in out if j >= 0}
        for j in seen:
            self._scans_by_key[j].add(self.step)
        for k, j, _, _ in extra:  # earlier sightings (pose index k is the step it was seen at)
            self._scans_by_key[j].add(k)
        self._seen_queued |= seen
        if committed and self.managed and cfg.merge_duplicates:
            self._merge_step(self._seen_queued)
        if (
            committed
            and self.managed
            and new_rows
            and cfg.loop_closure_min_matches
            and self.mode == "smoothing"
        ):
            self._loop_closure_step()
        if committed:
            self._seen_queued = set()
        if self._merged:
            row = {k: i for i, k in enumerate(self.keys)}
            out = np.array([row.get(int(j), -1) if j >= 0 else -1 for j in out], dtype=int)
        return out

    def _merge_step(self, seen: set[int]) -> None:
        """Re-association: fuse each landmark seen now with one within the gate of it never seen with it.

        The test is the chi-square ``gate_prob`` on ``l_a - l_b`` with iSAM2's joint marginal of the two; the
        younger key's sightings are moved onto the older one (:meth:`_fuse`) and it leaves the map and the
        graph."""
        cfg = self.config
        lms = self._landmark_estimates()
        live = np.array(self.keys, dtype=int)
        gate = chi2_quantile(cfg.gate_prob, 2)
        fused: list[int] = []
        for a in sorted(seen):
            if a in self._merged:
                continue
            d = np.linalg.norm(lms[live] - lms[a], axis=1)
            # Density of distinct landmarks around l_a (the map's own, l_a left out), for the likelihood test.
            rc = cfg.candidate_radius_m
            density = (np.sum(d <= rc) - 1) / (np.pi * rc**2)
            best, best_d2 = -1, gate
            for b in live[(d <= cfg.candidate_radius_m)]:
                b = int(b)
                if b == a or b in self._merged or self._scans_by_key[a] & self._scans_by_key[b]:
                    continue
                jm = self.isam.jointMarginalCovariance([L(a), L(b)])
                Paa, Pbb, Pab = (np.asarray(jm.at(L(u), L(v))) for u, v in ((a, a), (b, b), (a, b)))
                S = Paa + Pbb - Pab - Pab.T
                diff = lms[a] - lms[b]
                d2 = float(diff @ np.linalg.solve(S, diff))
                if d2 > best_d2:
                    continue
                if cfg.merge_likelihood_test:
                    likelihood = np.exp(-0.5 * d2) / (2.0 * np.pi * np.sqrt(np.linalg.det(S)))
                    if likelihood < density:
                        continue
                best, best_d2 = b, d2
            if best >= 0:
                self._book_fusion(min(a, best), max(a, best))
                fused.append(max(a, best))
        if fused:
            self._fuse(fused)
            self.n_updates += 1
            self._lm_cache = None  # type: ignore[assignment]
            self._pose_exact = False

    def _book_fusion(self, keep: int, gone: int) -> None:
        """The books of fusing landmark ``gone`` into ``keep`` (the graph follows in :meth:`_fuse`)."""
        self._merged.add(gone)
        self._into[gone] = keep
        self._scans_by_key[keep] |= self._scans_by_key[gone]
        self.log.merge(gone, keep)
        self.n_merged += 1

    def _final_key(self, key: int) -> int:
        while key in self._into:
            key = self._into[key]
        return key

    def _fuse(self, gone: list[int], params: gtsam.ISAM2UpdateParams | None = None) -> None:
        """Fuse each landmark in ``gone`` (booked by :meth:`_book_fusion`) into the one it was booked into, in
        one ``ISAM2.update``: every factor on ``l_gone`` is removed and added again on the kept key, so the graph
        is exactly the one a right association would have built, and iSAM2 drops ``l_gone`` (a variable left
        without factors). (A stiff tie instead, a 1 mm ``BetweenFactorPoint2``, made the information matrix span
        1e6/m^2 against the weak directions of a drifted trajectory, and iSAM2's Cholesky met an indeterminate
        pivot: Victoria Park at x1.5, step 5093.)"""
        factors = self.isam.getFactorsUnsafe()
        index = self.isam.getVariableIndex()
        remove: set[int] = set()
        graph = gtsam.NonlinearFactorGraph()
        rename = {L(g): L(self._final_key(g)) for g in gone}
        for g in gone:
            for i in index.at(L(g)):
                i = int(i)
                if i not in remove:
                    remove.add(i)
                    f = factors.at(i)
                    graph.add(f.rekey([rename.get(int(k), int(k)) for k in f.keys()]))
        if params is None:
            params = gtsam.ISAM2UpdateParams()
        params.removeFactorIndices = sorted(remove)
        self.isam.update(graph, gtsam.Values(), params)
        for g in gone:
            if self.initial.exists(L(g)):
                self.initial.erase(L(g))

    def _loop_closure_step(self) -> None:
        """Geometric loop closure (``SlamConfig.loop_closure_min_matches``): match the young landmarks'
        constellation against the older ones by a rigid motion within the widened pose marginal; fuse the pairs
        of an unambiguous match and relinearise."""
        cfg = self.config
        live = np.array(self.keys, dtype=int)
        born = np.array(self._born, dtype=int)[live]
        young = live[born >= self.step - cfg.loop_closure_window_steps]
        if len(young) < cfg.loop_closure_min_matches:
            return
        old = live[born < self.step - cfg.loop_closure_window_steps]
        if len(old) < cfg.loop_closure_min_matches:
            return
        lms = self._landmark_estimates()
        pose = self.pose
        T = _tangent_to_world(pose[2])
        C = T @ np.asarray(self.isam.marginalCovariance(X(self.k))) @ T.T
        c = cfg.loop_closure_sigmas
        max_rot = c * float(np.sqrt(C[2, 2]))
        reach = float(np.max(np.hypot(*(lms[young] - pose[:2]).T)))
        max_shift = c * float(np.sqrt(np.trace(C[:2, :2]))) + max_rot * reach
        tol = cfg.loop_closure_tolerance_m
        d = np.linalg.norm(lms[old][:, None, :] - lms[young][None, :, :], axis=2).min(axis=1)
        old = old[d <= max_shift + tol]
        if len(old) < cfg.loop_closure_min_matches:
            return
        allowed = np.array(
            [[not (self._scans_by_key[a] & self._scans_by_key[b]) for b in old] for a in young]
        )
        match = match_constellation(
            lms[young],
            lms[old],
            allowed,
            tol_m=tol,
            max_rotation_rad=min(max_rot, np.pi),
            max_shift_m=max_shift,
            min_matches=cfg.loop_closure_min_matches,
            density_radius_m=cfg.candidate_radius_m,
            max_false_alarms=cfg.loop_closure_false_alarms,
        )
        if match is None:
            return
        for a, b in match.pairs:
            self._book_fusion(int(old[b]), int(young[a]))
        params = gtsam.ISAM2UpdateParams()
        params.force_relinearize = True
        self._fuse([int(young[a]) for a, _ in match.pairs], params)
        params = gtsam.ISAM2UpdateParams()
        params.force_relinearize = True
        for _ in range(2):  # Gauss-Newton steps from the new linearisation point
            self.isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), params)
        self.n_updates += 3
        self.loop_closures.append((self.step, [(int(young[a]), int(old[b])) for a, b in match.pairs], match))
        if cfg.loop_closure_recheck:
            self._recheck_after_closure()
        self._lm_cache = None  # type: ignore[assignment]
        self._jm_cache = None
        self._pose_exact = False

    def _recheck_after_closure(self) -> None:
        """After a loop closure (``SlamConfig.loop_closure_recheck``): re-association of what the drift paired.

        At the closed estimate, a sighting whose residual lies outside the ``new_landmark_prob`` gate (chi-square,
        2 dof) is inconsistent. The landmark with the largest excess is split: the sightings of its latest visit
        (after a gap of more than ``loop_closure_window_steps`` steps) move onto a new landmark, since they are
        the pairing made with the most drifted pose (a tree first seen while the truth lay outside the gates,
        paired with its mapped neighbour); a landmark seen in one visit only loses its inconsistent sightings.
        The smoother relinearises and the check repeats (at most ``loop_closure_window_steps`` times) until no
        sighting is inconsistent; the landmarks split then pass the duplicate merge (``merge_duplicates``)."""
        cfg = self.config
        gate = chi2_quantile(cfg.new_landmark_prob, 2)
        gap = cfg.loop_closure_window_steps
        affected: set[int] = set()
        settled: set[int] = set()  # landmarks left as they are (a single sighting)
        for _ in range(int(gap)):
            est = self.isam.calculateEstimate()
            factors = self.isam.getFactorsUnsafe()
            by_landmark: dict[int, list[tuple[int, int, float]]] = {}
            for i in range(factors.size()):
                f = factors.at(i)
                if f is None or f.size() != 2:
                    continue
                keys = [int(k) for k in f.keys()]
                sx, sl = gtsam.Symbol(keys[0]), gtsam.Symbol(keys[1])
                if chr(sx.chr()) != "x" or chr(sl.chr()) != "l":
                    continue
                by_landmark.setdefault(int(sl.index()), []).append((i, int(sx.index()), 2.0 * f.error(est)))
            excess = {
                j: sum(e - gate for _, _, e in fs if e > gate)
                for j, fs in by_landmark.items()
                if j not in settled
            }
            worst = max(excess, key=excess.get, default=None)
            if worst is None or excess[worst] <= 0:
                break
            fs = sorted(by_landmark[worst], key=lambda x: x[1])
            ks = [k for _, k, _ in fs]
            cuts = [n for n in range(1, len(ks)) if ks[n] - ks[n - 1] > gap]
            params = gtsam.ISAM2UpdateParams()
            params.force_relinearize = True
            graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
            if cuts:
                moved = fs[cuts[-1] :]
                new = len(self._key_ids)
                self._key_ids.append(-1)
                self._born.append(moved[0][1])
                self._scans_by_key.append({k for _, k, _ in moved})
                self._scans_by_key[worst] -= {k for _, k, _ in moved}
                values.insert(L(new), est.atPoint2(L(worst)))
                for i, _, _ in moved:
                    f = factors.at(i)
                    graph.add(f.rekey([L(new) if int(k) == L(worst) else int(k) for k in f.keys()]))
                self._relabel_sightings(worst, [k for _, k, _ in moved], new)
                affected |= {worst, new}
                self.n_split += 1
            else:
                moved = [x for x in fs if x[2] > gate]
                if len(moved) == len(fs):  # keep the best-fitting sighting
                    moved = [x for x in moved if x is not min(fs, key=lambda y: y[2])]
                if not moved:
                    settled.add(worst)
                    continue
                self._scans_by_key[worst] -= {k for _, k, _ in moved}
                self._relabel_sightings(worst, [k for _, k, _ in moved], -1)
                first = min(k for _, k, _ in fs if all(k != m for _, m, _ in moved))
                self._relabel_sightings(worst, [first], worst)  # the earliest sighting left started it
                self.n_dropped_sightings += len(moved)
            params.removeFactorIndices = sorted(i for i, _, _ in moved)
            self.isam.update(graph, values, params)
            if not values.empty():
                self.initial.insert(values)
            params = gtsam.ISAM2UpdateParams()
            params.force_relinearize = True
            self.isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), params)
            self.n_updates += 2
        self._lm_cache = None  # type: ignore[assignment]
        self._jm_cache = None
        if affected and cfg.merge_duplicates:
            self._merge_step(affected)

    def _relabel_sightings(self, key: int, poses: list[int], new: int) -> None:
        """In the log, the sightings of landmark ``key`` from pose indices ``poses`` become landmark ``new``
        (-1: unassociated); the first one of ``new`` started it."""
        for n, k in enumerate(sorted(poses)):
            scan = self.log.keys[k - 1]  # pose k is the one the scan of step k was seen from
            for d, kk in enumerate(scan):
                if kk >= 0 and self._final_key(int(kk)) == key:
                    scan[d] = new
                    self.log.spawned[k - 1][d] = new >= 0 and n == 0

    def _tentative_step(self, z: np.ndarray, rows: np.ndarray, pred: np.ndarray) -> list[int]:
        """Match unexplained detections to tentative landmarks; return the rows whose tentative is confirmed.

        The difference of the detection's projected point and the tentative's position is gated with the
        covariance of both plus the odometry noise accumulated since the tentative was last seen (the pose drift
        they share cancels); one detection per tentative (mutual exclusion, closest first). With
        ``SlamConfig.tentative_fusion`` the tentative's position is the Kalman fusion of its sightings and the
        gate is ``gate_prob``, as the EKF's tentative landmarks (in its state) are gated; without it, the
        position is the last sighting and the gate ``new_landmark_prob``."""
        cfg = self.config
        k1 = self.k + 1
        kept = [t for t in self._tentative if self.step - t["born"] < cfg.tentative_window_steps]
        self.n_deleted += len(self._tentative) - len(kept)
        self._tentative = kept
        self._confirming = []
        if len(rows) == 0:
            return []
        pts, Gx, Gz = inverse_observe(pred, z[rows])
        GQG = self._pending[7]  # one step's odometry noise
        Cz = Gz @ cfg.R @ Gz.transpose(0, 2, 1)
        fuse = cfg.tentative_fusion
        gate = chi2_quantile(cfg.gate_prob if fuse else cfg.new_landmark_prob, 2)
        d2 = np.full((len(rows), len(self._tentative)), np.inf)
        prior = np.zeros((len(rows), len(self._tentative), 2, 2))
        for n, t in enumerate(self._tentative):
            steps = max(k1 - t["last_k"], 1)
            prior[:, n] = t["cov"] + steps * (Gx @ GQG @ Gx.transpose(0, 2, 1))
            S = Cz + prior[:, n]
            d = pts - t["point"]
            d2[:, n] = np.einsum("mi,mij,mj->m", d, np.linalg.inv(S), d)
        match: dict[int, int] = {}  # detection -> tentative
        if d2.size:
            for flat in np.argsort(d2, axis=None):  # mutual exclusion: one detection per tentative
                a, n = (int(v) for v in np.unravel_index(flat, d2.shape))
                if d2[a, n] > gate:
                    break
                if a not in match and n not in match.values():
                    match[a] = n
        new_rows: list[int] = []
        scan = len(self.log.keys)  # the scan about to be recorded
        for a, row in enumerate(rows):
            row = int(row)
            if a in match:
                t = self._tentative[match[a]]
                t["sightings"].append((k1, scan, row, z[row].copy()))
                if fuse:
                    # Kalman update of the tentative's position (relative to the current pose) by the sighting.
                    Pp = prior[a, match[a]]
                    K = Pp @ np.linalg.inv(Pp + Cz[a])
                    t["point"] = t["point"] + K @ (pts[a] - t["point"])
                    t["cov"] = Pp - K @ Pp
                else:
                    t["point"] = pts[a]
                    t["cov"] = Cz[a]
                t["last_k"] = k1
                if len(t["sightings"]) >= cfg.min_hits:
                    new_rows.append(row)
                    self._confirming.append((row, t))
            else:
                t = {
                    "sightings": [(k1, scan, row, z[row].copy())],
                    "point": pts[a],
                    "cov": Cz[a],
                    "born": self.step,
                    "last_k": k1,
                }
                if cfg.min_hits <= 1:
                    new_rows.append(row)
                    self._confirming.append((row, t))
                else:
                    self._tentative.append(t)
        done = {id(t) for _, t in self._confirming}
        self._tentative = [t for t in self._tentative if id(t) not in done]
        return new_rows

    def _confirm_tentatives(self, new_rows: list[int], out: np.ndarray, scan: int) -> list[tuple]:
        """Factors of the earlier sightings of the landmarks confirmed in this scan; log them."""
        extra = []
        for row, t in self._confirming:
            key = int(out[row])
            for n, (k, sc, det, zz) in enumerate(t["sightings"]):
                self.log.attach(sc, det, key, spawned=n == 0)
                if sc != scan:
                    extra.append((k, key, float(zz[0]), float(zz[1])))
        self._confirming = []
        return extra

    # ------------------------------------------------------------------ internals
    def _commit(
        self,
        rows: list[int],
        lms: list[int],
        z: np.ndarray,
        new_rows: list[int],
        extra: list | None = None,
        defer: bool = False,
    ) -> bool:
        """Add this step's factors; run ``ISAM2.update`` on them and the queue unless ``defer`` (and the queue
        has room). Return whether iSAM2 was updated."""
        assert self._pending is not None
        delta, noise, pred, F, Q_total = self._pending[:5]
        k1 = self.k + 1
        graph = self._queue_graph
        values = self._queue_values
        if self.bias_on:
            self._add_biased_odometry(graph, values, delta, pred)
        else:
            graph.add(gtsam.BetweenFactorPose2(X(self.k), X(k1), delta, noise))
        values.insert(X(k1), gtsam.Pose2(*pred))
        obs_noise = self._obs_noise
        new_set = set(new_rows)
        for i, j in zip(rows, lms):
            r, b = z[i]
            graph.add(gtsam.BearingRangeFactor2D(X(k1), L(int(j)), gtsam.Rot2(b), r, obs_noise))
            if i in new_set:
                p, _, _ = inverse_observe(pred, z[i][None, :])
                values.insert(L(int(j)), gtsam.Point2(*p[0]))
        for k, j, r, b in extra or []:  # earlier sightings of a landmark confirmed now
            graph.add(gtsam.BearingRangeFactor2D(X(k), L(j), gtsam.Rot2(b), r, obs_noise))
        self._queued_scans += int(len(rows) > 0)
        self.k = k1
        self._pending = None
        self._pose = np.asarray(pred, dtype=float)
        self._F_acc, self._Q_acc = F, Q_total
        if defer and self.max_deferred_scans > 0:
            # The newest pose stays dead-reckoned from the last committed estimate (exact if that one was).
            return False
        self._commit_queue()
        return True

    def _add_biased_odometry(self, graph, values, delta, pred) -> None:
        """The odometry of one step with the bias state: a ``BetweenFactorPose2`` for the translation (its
        heading left free) and, for the heading, the linear (hence exact) ``yaw_{k+1} - yaw_k + b_s dt =
        yaw_rate dt`` as a ``LinearContainerFactor`` on ``(x_k, x_{k+1}, b_s)`` in their tangent coordinates
        (a Pose2's tangent heading is exactly its heading change). A new segment adds ``b_s`` with a random-walk
        factor from ``b_{s-1}``."""
        cfg = self.config
        k, k1 = self.k, self.k + 1
        dt = float(self._pending[6])
        seg = k // cfg.odometry_yaw_bias_segment_steps
        if seg != self._bias_seg:
            values.insert(B(seg), np.array([self._bias]))
            if self._bias_seg < 0:
                graph.add(
                    gtsam.PriorFactorVector(
                        B(seg),
                        np.zeros(1),
                        gtsam.noiseModel.Isotropic.Sigma(1, cfg.odometry_yaw_bias_sigma_rad_s),
                    )
                )
            else:
                sigma = cfg.odometry_yaw_bias_walk_rad_s_sqrt_s * np.sqrt(max(self._bias_t, 1e-9))
                graph.add(
                    gtsam.BetweenFactorVector(
                        B(self._bias_seg), B(seg), np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(1, sigma)
                    )
                )
            self._bias_seg = seg
            self._bias_t = 0.0
        self._bias_t += dt
        cov = np.array(self._pending[1].covariance())
        cov[2, :] = cov[:, 2] = 0.0
        cov[2, 2] = 1.0  # 1 rad: the heading increment is the linear factor's
        graph.add(gtsam.BetweenFactorPose2(X(k), X(k1), delta, gtsam.noiseModel.Gaussian.Covariance(cov)))
        yaw_k = float(self._pose[2])
        dyaw_raw = float(self._pending[5][2]) * dt
        e0 = float(wrap_angle(pred[2] - yaw_k - dyaw_raw)) + self._bias * dt  # residual at the guess (~0)
        lin = gtsam.Values()
        lin.insert(X(k), gtsam.Pose2(*self._pose))
        lin.insert(X(k1), gtsam.Pose2(*pred))
        lin.insert(B(seg), np.array([self._bias]))
        jf = gtsam.JacobianFactor(
            X(k),
            np.array([[0.0, 0.0, -1.0]]),
            X(k1),
            np.array([[0.0, 0.0, 1.0]]),
            B(seg),
            np.array([[dt]]),
            np.array([-e0]),
            gtsam.noiseModel.Diagonal.Sigmas(np.array([dt * float(np.sqrt(self._Q[2, 2]))])),
        )
        graph.add(gtsam.LinearContainerFactor(jf, lin))

    def _commit_queue(self) -> None:
        """Run one ``ISAM2.update`` on every queued factor and value."""
        if self._queue_graph.size() == 0:
            return
        self.initial.insert(self._queue_values)
        self.isam.update(self._queue_graph, self._queue_values)
        self.n_updates += 1
        self._queue_graph = gtsam.NonlinearFactorGraph()
        self._queue_values = gtsam.Values()
        self._queued_scans = 0
        self._k_graph = self.k
        self._base_pose = self._pose.copy()
        self._F_acc, self._Q_acc = np.eye(3), np.zeros((3, 3))
        self._jm_cache = None
        # The latest pose is dead-reckoned from the last estimate until someone needs the estimate itself.
        self._pose_exact = False
        self._stale_steps += 1
        if self.mode == "ekf":
            self._refresh_pose()
        if self.track_pose_cov:
            T = _tangent_to_world(self._pose[2])
            self._pose_cov = T @ np.asarray(self.isam.marginalCovariance(X(self.k))) @ T.T
        self._lm_cache = None  # type: ignore[assignment]

    def _landmark_estimates(self) -> np.ndarray:
        if self._lm_cache is None or len(self._lm_cache) != len(self._key_ids):
            # A fused key has left the graph: it reads the estimate of the one it was fused into.
            self._lm_cache = np.array(
                [
                    np.asarray(self.isam.calculateEstimatePoint2(L(self._final_key(j))))
                    for j in range(len(self._key_ids))
                ]
            ).reshape(-1, 2)
        return self._lm_cache

    def _predicted_joint_cov(self, cand: np.ndarray) -> np.ndarray:
        """World-frame joint covariance of [predicted pose, candidate landmarks] from iSAM2's marginals."""
        assert self._pending is not None
        F, GQG = self._pending[3:5]
        keys = [X(self._k_graph)] + [L(int(j)) for j in cand]
        # Consecutive scans between two commits mostly see the same landmarks: reuse the joint marginal.
        if self._jm_cache is not None and set(keys) <= self._jm_cache[0]:
            jm = self._jm_cache[1]
        else:
            jm = self.isam.jointMarginalCovariance(keys)
            self._jm_cache = (set(keys), jm)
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
        T[:3, :3] = _tangent_to_world(self._base_pose[2])
        P = T @ P @ T.T
        # EKF prediction on the marginal: pose rows/cols through F, plus process noise.
        P[:3, :] = F @ P[:3, :]
        P[:, :3] = P[:, :3] @ F.T
        P[:3, :3] += GQG
        return 0.5 * (P + P.T)


def batch_with_ids(ds, config: SlamConfig, initial_cov: np.ndarray | None = None) -> np.ndarray:
    """GTSAM batch Levenberg-Marquardt on the whole problem with the true ids (the reference for iSAM2).

    The graph holds exactly the factors :class:`Isam2Slam` builds with ``association="known"``: the prior on
    ``x_0``, one ``BetweenFactorPose2`` per step and one ``BearingRangeFactor2D`` per observation of a true
    landmark (clutter, id -1, left out). It starts from dead reckoning, landmarks from their first sighting.
    Returns the optimised poses ``(T+1, 3)``.
    """
    pose0 = np.array(ds.initial_pose, dtype=float).reshape(3)
    P0w = np.array(config.P0 if initial_cov is None else initial_cov, dtype=float).reshape(3, 3)
    Tinv = np.linalg.inv(_tangent_to_world(pose0[2]))
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    graph.add(
        gtsam.PriorFactorPose2(
            X(0), gtsam.Pose2(*pose0), gtsam.noiseModel.Gaussian.Covariance(Tinv @ P0w @ Tinv.T)
        )
    )
    obs_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([config.bearing_sigma_rad, config.range_sigma_m]))
    pose = pose0
    values.insert(X(0), gtsam.Pose2(*pose))
    scans = ds.scans()
    seen: set[int] = set()
    for t in range(1, ds.n_steps + 1):
        u = ds.odometry[t - 1]
        delta = u * ds.dt
        J = np.eye(3)
        J[:2, :2] = rot2(-delta[2])
        noise = gtsam.noiseModel.Gaussian.Covariance(J @ (ds.dt**2 * config.Q) @ J.T)
        graph.add(gtsam.BetweenFactorPose2(X(t - 1), X(t), gtsam.Pose2(*delta), noise))
        pose = motion(pose, u, ds.dt)[0]
        values.insert(X(t), gtsam.Pose2(*pose))
        for i in scans[t]:
            j = int(ds.obs_landmark[i])
            if j < 0:
                continue
            r, b = float(ds.obs_range[i]), float(ds.obs_bearing[i])
            graph.add(gtsam.BearingRangeFactor2D(X(t), L(j), gtsam.Rot2(b), r, obs_noise))
            if j not in seen:
                seen.add(j)
                p = inverse_observe(pose, np.array([[r, b]]))[0][0]
                values.insert(L(j), gtsam.Point2(*p))
    result = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    return gtsam.utilities.extractPose2(result)
