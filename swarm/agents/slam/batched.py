"""Batched EKF-SLAM: the EKF of every drone of a fleet as one numpy computation over padded landmark slots.

Each drone ``i`` holds the state ``[x, y, yaw, l0x, l0y, ...]`` of :class:`~swarm.agents.slam.ekf.EkfSlam` in
row ``i`` of one ``(N, 3 + 2C)`` mean and one ``(N, 3 + 2C, 3 + 2C)`` covariance, where ``C`` (the allocated
landmark slots, grown by doubling up to ``max_landmarks``) is shared by the fleet. The slots a drone has not yet
filled are exactly zero in the mean and in every row and column of the covariance, so they take part in no
product: padding changes nothing but the rounding. The cost per drone follows the largest map of the fleet (and
the most detections paired by one drone in the scan), not the drone's own.

What is computed is what N independent :class:`EkfSlam` filters compute, step by step:

* ``predict``: the same motion model and Jacobians, only the pose rows and columns touched, then symmetrised.
* ``update`` with association ``"known"``: detections with an id already mapped are paired with it (the latest
  landmark of that id, as :class:`EkfSlam`'s id index), an unseen id starts a landmark, ``-1`` is clutter.
* ``update`` with ``"nn"``: the same candidate pre-filter (landmarks within ``candidate_radius_m`` of any
  projected detection), the same individual Mahalanobis distances, the same greedy nearest neighbour (taken in
  order of distance, one landmark per detection, gated at the ``gate_prob`` quantile), the same "no landmark
  explains it" rule and the same tentative-landmark rule (:class:`~swarm.agents.slam.association.TentativeLandmarks`:
  ``min_hits`` sightings within ``tentative_radius_m``, forgotten after ``tentative_window_steps`` steps).
* the correction stacks the paired detections in detection order and applies the same Joseph form; new
  landmarks are initialised afterwards, in detection order, with their full cross-covariances.

The correction exploits the sparsity of the measurement Jacobian (each row touches the pose and one landmark),
works in row layout (``H P`` rather than ``P H^T``, equal because ``P`` is kept exactly symmetric) and solves
with the innovation covariance by Cholesky and a batched triangular inverse instead of LU; the two big products
(``D^2 x 2k`` each) are what is left. The results equal :class:`EkfSlam`'s to rounding (``tests/test_slam_batched.py``
holds them to 1e-9).

The greedy nearest neighbour runs in rounds: a pairing that is the smallest distance of both its row and its
column is the one the sorted greedy pass takes (nothing before it in the order can block it), so each round
takes all such pairings of every drone at once; rounds repeat until no gated pairing is left (usually 1-3). The
tentative rule is sequential by nature within one scan (each detection may claim a tentative landmark the
previous ones left): it loops over the detection index (at most the largest number of unexplained detections of
one drone in the scan), vectorised over drones. The correction walks over chunks of drones (about
``CHUNK_BYTES`` of covariance each) to bound memory. There is no per-drone Python loop in ``"known"`` and
``"nn"``.
Only exact ties of two floating-point distances (probability zero with noisy data) may be broken differently.

By default (``compiled=True``) ``predict`` and ``update`` run in the numba kernels of
:mod:`~swarm.agents.slam.batched_kernels` instead: the same steps as scalar loops over the drones and their
landmark slots (the greedy pass in sorted order, the tentative rule in detection order, the correction on each
drone's own ``3 + 2 M_i`` states with BLAS for its two dense products), so a drone's cost follows its own map.
The numpy code below is the reference they are held to (``tests/test_slam_batched.py``: both paths equal
:class:`EkfSlam` to 1e-9 and each other to 1e-10).

Association ``"jcbb"`` (a tree search per drone) falls back to one :class:`EkfSlam` per drone inside this class
(a per-drone Python loop, with the same full-map rule).

When a drone's map holds ``max_landmarks`` landmarks, further new landmarks are dropped and counted
(``diagnostics()["dropped_landmarks"]``); an id (``"known"``) seen again after being dropped is dropped (and
counted) again.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from swarm.agents.slam import batched_kernels as kernels
from swarm.agents.slam.association import chi2_quantile
from swarm.agents.slam.ekf import EkfSlam
from swarm.agents.slam.models import SlamConfig, wrap_angle
from swarm.errors import SwarmInputError

#: Landmark slots allocated at first (doubled when a drone needs more, up to ``max_landmarks``).
FIRST_SLOTS = 8
#: The dense correction works on chunks of drones whose covariances total about this many bytes.
CHUNK_BYTES = 4 * 2**20


# ---------------------------------------------------------------------------------------------- models
def _observe(pose: np.ndarray, lm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched :func:`~swarm.agents.slam.models.observe`: pose ``(n, 3)``, landmarks ``(n, L, 2)``."""
    d = lm - pose[:, None, :2]
    dx, dy = d[..., 0], d[..., 1]
    q = np.maximum(dx * dx + dy * dy, 1e-12)
    r = np.sqrt(q)
    z = np.stack([r, wrap_angle(np.arctan2(dy, dx) - pose[:, None, 2])], axis=-1)
    zero = np.zeros_like(r)
    Hx = np.stack(
        [np.stack([-dx / r, -dy / r, zero], axis=-1), np.stack([dy / q, -dx / q, zero - 1.0], axis=-1)],
        axis=-2,
    )
    Hl = np.stack([np.stack([dx / r, dy / r], axis=-1), np.stack([-dy / q, dx / q], axis=-1)], axis=-2)
    return z, Hx, Hl


def _inverse_observe(pose: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched :func:`~swarm.agents.slam.models.inverse_observe`: pose ``(n, 3)``, detections ``(n, K, 2)``."""
    r, b = z[..., 0], z[..., 1]
    a = pose[:, None, 2] + b
    c, s = np.cos(a), np.sin(a)
    pts = np.stack([pose[:, None, 0] + r * c, pose[:, None, 1] + r * s], axis=-1)
    one, zero = np.ones_like(r), np.zeros_like(r)
    Gx = np.stack([np.stack([one, zero, -r * s], axis=-1), np.stack([zero, one, r * c], axis=-1)], axis=-2)
    Gz = np.stack([np.stack([c, -r * s], axis=-1), np.stack([s, r * c], axis=-1)], axis=-2)
    return pts, Gx, Gz


def _compact(keep: np.ndarray, *arrays: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """Move the kept entries of each row to the front (order kept), zero the rest; also return the counts."""
    order = np.argsort(~keep, axis=1, kind="stable")
    n = keep.sum(axis=1)
    live = np.arange(keep.shape[1]) < n[:, None]
    out = []
    for a in arrays:
        idx = order.reshape(order.shape + (1,) * (a.ndim - 2))
        b = np.take_along_axis(a, idx, axis=1)
        b[~live] = 0
        out.append(b)
    return out, n


def _greedy_nn(d2: np.ndarray, gate: float) -> np.ndarray:
    """Greedy nearest neighbour of every drone at once: ``d2`` ``(n, m, L)`` -> assignment ``(n, m)`` (-1)."""
    W = np.where(d2 <= gate, d2, np.inf)
    n, m, _ = W.shape
    assign = np.full((n, m), -1, dtype=np.int64)
    live = np.flatnonzero(np.isfinite(W).any(axis=(1, 2)))
    rows = np.arange(m)
    while len(live):
        Wl = W[live]
        jr = np.argmin(Wl, axis=2)  # best landmark of each detection
        best = np.take_along_axis(Wl, jr[..., None], axis=2)[..., 0]
        ic = np.argmin(Wl, axis=1)  # best detection of each landmark
        mutual = np.isfinite(best) & (np.take_along_axis(ic, jr, axis=1) == rows)
        b, i = np.nonzero(mutual)
        j = jr[b, i]
        d = live[b]
        assign[d, i] = j
        W[d, i, :] = np.inf
        W[d, :, j] = np.inf
        live = live[np.isfinite(W[live]).any(axis=(1, 2))]
    return assign


def _tri_inverse(L: np.ndarray) -> np.ndarray:
    """Inverse of lower-triangular matrices ``(n, m, m)`` by recursive 2x2 blocking (batched matrix products)."""
    n, m, _ = L.shape
    if m <= 8:  # forward substitution, one column of the inverse a step
        X = np.zeros_like(L)
        for i in range(m):
            acc = np.einsum("bj,bjk->bk", L[:, i, :i], X[:, :i, :])
            acc[:, i] -= 1.0
            X[:, i, :] = -acc / L[:, i, i, None]
        return X
    h = m // 2
    if 2 * h == m:
        both = _tri_inverse(np.concatenate([L[:, :h, :h], L[:, h:, h:]]))
        Ai, Di = both[:n], both[n:]
    else:
        Ai, Di = _tri_inverse(L[:, :h, :h]), _tri_inverse(L[:, h:, h:])
    X = np.zeros_like(L)
    X[:, :h, :h] = Ai
    X[:, h:, h:] = Di
    X[:, h:, :h] = -(Di @ L[:, h:, :h]) @ Ai
    return X


def _spd_solve(S: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``S^-1 B`` for symmetric positive definite ``S`` ``(n, m, m)``: Cholesky and a triangular inverse.

    About five times faster than :func:`numpy.linalg.solve` (LU, one LAPACK call per matrix) on these batches;
    falls back to it if a factorisation fails.
    """
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return np.linalg.solve(S, B)
    Li = _tri_inverse(L)
    return Li.transpose(0, 2, 1) @ (Li @ B)


# ---------------------------------------------------------------------------------------------- input
def _shape_text(shape: tuple) -> str:
    return "(" + ", ".join("K" if s is None else str(s) for s in shape) + ")"


def _floats(name: str, value, shape: tuple, *, finite: bool = True) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise SwarmInputError(name, f"must be a numeric array of shape {_shape_text(shape)}") from None
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise SwarmInputError(name, f"must have shape {_shape_text(shape)}, got {a.shape}")
    if finite and not np.all(np.isfinite(a)):
        raise SwarmInputError(name, "must be finite (no NaN or inf)")
    return a


def _bools(name: str, value, shape: tuple) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype != bool:
        raise SwarmInputError(name, f"must be a boolean array of shape {_shape_text(shape)}, got {a.dtype}")
    if a.shape != shape:
        raise SwarmInputError(name, f"must have shape {_shape_text(shape)}, got {a.shape}")
    return a


def _ints(name: str, value, shape: tuple) -> np.ndarray:
    a = np.asarray(value)
    if not np.issubdtype(a.dtype, np.integer):
        raise SwarmInputError(name, f"must be an integer array of shape {_shape_text(shape)}, got {a.dtype}")
    if a.shape != shape:
        raise SwarmInputError(name, f"must have shape {_shape_text(shape)}, got {a.shape}")
    return a.astype(np.int64)


def pad_scans(
    ranges: Sequence[np.ndarray], bearings: Sequence[np.ndarray], ids: Sequence[np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Pad one scan per drone (lists of 1-D arrays) into ``(N, K)`` ``ranges, bearings, valid, ids``."""
    n = len(ranges)
    if len(bearings) != n or (ids is not None and len(ids) != n):
        raise SwarmInputError("bearings", "need one scan per drone in ranges, bearings (and ids)")
    lens = np.array([np.size(r) for r in ranges], dtype=np.int64)
    k = int(lens.max()) if n else 0
    valid = np.arange(k) < lens[:, None]
    r = np.zeros((n, k))
    b = np.zeros((n, k))
    r[valid] = np.concatenate([np.ravel(x) for x in ranges]) if k else []
    b[valid] = np.concatenate([np.ravel(x) for x in bearings]) if k else []
    out_ids = None
    if ids is not None:
        out_ids = np.full((n, k), -1, dtype=np.int64)
        out_ids[valid] = np.concatenate([np.ravel(x) for x in ids]).astype(np.int64) if k else []
    return r, b, valid, out_ids


class _CappedEkfSlam(EkfSlam):
    """A per-drone :class:`EkfSlam` whose map stops at ``max_landmarks`` (the "jcbb" fallback)."""

    def __init__(self, config: SlamConfig, pose: np.ndarray, cov: np.ndarray, max_landmarks: int) -> None:
        super().__init__(config, pose, cov)
        self.max_landmarks = max_landmarks
        self.dropped = 0

    def _add_landmark(self, z: np.ndarray, lid: int) -> int:
        if self.n_landmarks >= self.max_landmarks:
            self.dropped += 1
            return -1
        return super()._add_landmark(z, lid)


# ---------------------------------------------------------------------------------------------- filter
class BatchedEkfSlam:
    """The EKF-SLAM of N drones at once (see the module docstring for what is computed and how).

    Args:
        config: Noise models and association settings, shared by every drone.
        start_poses: ``(N, 3)`` start poses ``[x, y, yaw]``.
        max_landmarks: Landmark slots per drone; a new landmark beyond them is dropped and counted.
        start_cov: Initial pose covariance, ``(3, 3)`` for every drone or ``(N, 3, 3)`` (symmetrised); default
            ``config.P0``.
        compiled: Run ``predict`` and ``update`` (``"known"``, ``"nn"``) in the compiled kernels of
            :mod:`~swarm.agents.slam.batched_kernels` (default), or in numpy (the reference they are held to).

    Attributes:
        step: ``(N,)`` number of predictions so far (the clock of the tentative-landmark rule).
    """

    def __init__(
        self,
        config: SlamConfig,
        start_poses: np.ndarray,
        max_landmarks: int = 64,
        start_cov: np.ndarray | None = None,
        compiled: bool = True,
    ) -> None:
        if not isinstance(config, SlamConfig):
            raise SwarmInputError("config", f"must be a SlamConfig, got {type(config).__name__}")
        start = _floats("start_poses", start_poses, (None, 3))
        n = len(start)
        if n == 0:
            raise SwarmInputError("start_poses", "needs at least one drone (shape (N, 3) with N >= 1)")
        if isinstance(max_landmarks, bool) or not isinstance(max_landmarks, (int, np.integer)):
            raise SwarmInputError("max_landmarks", f"must be an integer, got {max_landmarks!r}")
        if max_landmarks < 0:
            raise SwarmInputError("max_landmarks", f"must be >= 0, got {max_landmarks}")
        if start_cov is None:
            cov = np.broadcast_to(config.P0, (n, 3, 3))
        else:
            c = np.asarray(start_cov, dtype=float)
            cov = _floats("start_cov", c, (3, 3) if c.ndim == 2 else (n, 3, 3))
            cov = np.broadcast_to(0.5 * (cov + np.swapaxes(cov, -1, -2)), (n, 3, 3))  # kept exactly symmetric
        self.config = config
        self.compiled = bool(compiled)
        self.n = n
        self.max_landmarks = int(max_landmarks)
        self._slots = min(self.max_landmarks, FIRST_SLOTS)
        d = 3 + 2 * self._slots
        self.mu = np.zeros((n, d))
        self.mu[:, :3] = start
        self.mu[:, 2] = wrap_angle(start[:, 2])
        self.P = np.zeros((n, d, d))
        self.P[:, :3, :3] = cov
        self.count = np.zeros(n, dtype=np.int64)
        self.slot_ids = np.full((n, self._slots), -1, dtype=np.int64)
        self.step = np.zeros(n, dtype=np.int64)
        self.dropped = np.zeros(n, dtype=np.int64)
        self._tent_pts = np.zeros((n, 0, 2))
        self._tent_hits = np.zeros((n, 0), dtype=np.int64)
        self._tent_last = np.zeros((n, 0), dtype=np.int64)
        self._tent_n = np.zeros(n, dtype=np.int64)
        self._nis = np.full(n, np.nan)
        self._nis_dof = np.zeros(n, dtype=np.int64)
        self._paired = np.zeros(n, dtype=np.int64)
        self._new = np.zeros(n, dtype=np.int64)
        self._gate = chi2_quantile(config.gate_prob, 2)
        self._explained = chi2_quantile(config.new_landmark_prob, 2)
        self._r_diag = np.diag(config.R).copy()
        self._fallback: list[_CappedEkfSlam] | None = None
        if config.association == "jcbb":
            self._fallback = [_CappedEkfSlam(config, start[i], cov[i], self.max_landmarks) for i in range(n)]

    # ------------------------------------------------------------------ read-out
    @property
    def pose(self) -> np.ndarray:
        """``(N, 3)`` pose estimates."""
        if self._fallback is not None:
            return np.array([s.pose for s in self._fallback])
        return self.mu[:, :3].copy()

    @property
    def pose_cov(self) -> np.ndarray:
        """``(N, 3, 3)`` pose covariances."""
        if self._fallback is not None:
            return np.array([s.pose_cov for s in self._fallback])
        return self.P[:, :3, :3].copy()

    @property
    def landmark_count(self) -> np.ndarray:
        """``(N,)`` landmarks in each drone's map."""
        if self._fallback is not None:
            return np.array([s.n_landmarks for s in self._fallback], dtype=np.int64)
        return self.count.copy()

    def _drone(self, i: int) -> int:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < self.n:
            raise SwarmInputError("i", f"must be a drone index in [0, {self.n}), got {i!r}")
        return int(i)

    def landmarks(self, i: int) -> np.ndarray:
        """``(M_i, 2)`` map of drone ``i``."""
        i = self._drone(i)
        if self._fallback is not None:
            return self._fallback[i].landmarks
        return self.mu[i, 3 : 3 + 2 * self.count[i]].reshape(-1, 2).copy()

    def covariance(self, i: int) -> np.ndarray:
        """Joint covariance ``(3 + 2 M_i, 3 + 2 M_i)`` of drone ``i``'s pose and map (as ``EkfSlam.P``)."""
        i = self._drone(i)
        if self._fallback is not None:
            return self._fallback[i].P.copy()
        d = 3 + 2 * int(self.count[i])
        return self.P[i, :d, :d].copy()

    def diagnostics(self) -> dict:
        """Per-drone counters of the last update and of the map (arrays of shape ``(N,)`` unless scalar)."""
        fb = self._fallback
        return {
            "association": self.config.association,
            "batched": fb is None,
            "max_landmarks": self.max_landmarks,
            "allocated_slots": self.max_landmarks if fb is not None else self._slots,
            "landmark_count": self.landmark_count,
            "dropped_landmarks": (
                np.array([s.dropped for s in fb], dtype=np.int64) if fb is not None else self.dropped.copy()
            ),
            "dropped_total": int(sum(s.dropped for s in fb)) if fb is not None else int(self.dropped.sum()),
            "tentative_count": (
                np.array([len(s.tentative.points) for s in fb], dtype=np.int64)
                if fb is not None
                else self._tent_n.copy()
            ),
            "paired": self._paired.copy(),
            "new_landmarks": self._new.copy(),
            "nis": self._nis.copy(),
            "nis_dof": self._nis_dof.copy(),
        }

    # ------------------------------------------------------------------ filter
    def _active(self, active) -> np.ndarray:
        if active is None:
            return np.ones(self.n, dtype=bool)
        return _bools("active", active, (self.n,))

    def predict(
        self,
        u: np.ndarray,
        dt_s: float,
        active: np.ndarray | None = None,
        u_cov: np.ndarray | None = None,
    ) -> None:
        """Propagate every active drone by its body-frame odometry ``u`` ``(N, 3)`` ``[vx, vy, yaw_rate]``.

        ``u_cov`` ``(N, 3, 3)``: this step's odometry covariance per drone (default ``config.Q``).
        """
        n = self.n
        u, dt, act, Q = self._odometry(u, dt_s, active, u_cov)
        if self._fallback is not None:
            for i in np.flatnonzero(act):
                self._fallback[i].predict(u[i], dt, None if Q is None else Q[i])
            return
        if self.compiled:
            Qn = np.ascontiguousarray(
                np.broadcast_to(self.config.Q if Q is None else Q, (n, 3, 3)), dtype=float
            )
            kernels.predict_fleet(self.mu, self.P, self.count, self.step, u, dt, Qn, act)
            return
        idx = np.flatnonzero(act)
        if len(idx) == 0:
            return
        sel = slice(None) if len(idx) == n else idx
        pose = self.mu[sel, :3]
        uu = u[sel]
        m = len(idx)
        x, y, yaw = pose[:, 0], pose[:, 1], pose[:, 2]
        c, s = np.cos(yaw), np.sin(yaw)
        dx, dy = uu[:, 0] * dt, uu[:, 1] * dt
        new = np.stack([x + c * dx - s * dy, y + s * dx + c * dy, wrap_angle(yaw + uu[:, 2] * dt)], axis=1)
        F = np.zeros((m, 3, 3))
        F[:, 0, 0] = F[:, 1, 1] = F[:, 2, 2] = 1.0
        F[:, 0, 2] = -s * dx - c * dy
        F[:, 1, 2] = c * dx - s * dy
        G = np.zeros((m, 3, 3))
        G[:, 0, 0], G[:, 0, 1], G[:, 1, 0], G[:, 1, 1] = dt * c, dt * -s, dt * s, dt * c
        G[:, 2, 2] = dt
        Qm = self.config.Q if Q is None else Q[sel]
        # As EkfSlam: P[:3, :] = F P[:3, :]; P[:, :3] = P[:, :3] F^T; P[:3, :3] += G Q G^T; symmetrise.
        top = F @ self.P[sel, :3, :]
        left = self.P[sel, :, :3].copy()
        left[:, :3, :] = top[:, :, :3]
        left = left @ F.transpose(0, 2, 1)
        left[:, :3, :] += G @ Qm @ G.transpose(0, 2, 1)
        top[:, :, :3] = left[:, :3, :]
        rows = 0.5 * (top + left.transpose(0, 2, 1))
        self.P[sel, :3, :] = rows
        self.P[sel, :, :3] = rows.transpose(0, 2, 1)
        self.mu[sel, :3] = new
        self.step[sel] += 1

    def predict_update(
        self,
        u: np.ndarray,
        dt_s: float,
        ranges: np.ndarray,
        bearings: np.ndarray,
        valid: np.ndarray,
        ids: np.ndarray | None = None,
        active: np.ndarray | None = None,
        u_cov: np.ndarray | None = None,
    ) -> np.ndarray:
        """:meth:`predict` then :meth:`update` (the same arguments, results and errors), the prediction and the
        association in one compiled call where both run compiled."""
        if not self.compiled or self._fallback is not None:
            self.predict(u, dt_s, active=active, u_cov=u_cov)
            return self.update(ranges, bearings, valid, ids, active=active)
        n = self.n
        u, dt, act, Q = self._odometry(u, dt_s, active, u_cov)
        Q = self.config.Q if Q is None else Q
        r, b, mask, ids, known = self._scan(ranges, bearings, valid, ids, act)
        Qn = np.ascontiguousarray(np.broadcast_to(Q, (n, 3, 3)), dtype=float)
        r, b, lids, slot, new = self._association_arrays(r, b, mask, ids if known else None)
        cfg = self.config
        kernels.predict_associate_fleet(
            self.mu, self.P, self.count, self.slot_ids, self.step, u, dt, Qn, act, r, b, mask, lids, known,
            self._gate, self._explained, cfg.candidate_radius_m, np.asarray(cfg.R, float), cfg.min_hits,
            cfg.tentative_radius_m, cfg.tentative_window_steps, self._tent_pts, self._tent_hits, self._tent_last,
            self._tent_n, slot, new,
        )  # fmt: skip
        return self._correct_compiled(r, b, mask, lids, slot, new)

    def update(
        self,
        ranges: np.ndarray,
        bearings: np.ndarray,
        valid: np.ndarray,
        ids: np.ndarray | None = None,
        active: np.ndarray | None = None,
    ) -> np.ndarray:
        """Fuse one padded scan per drone: ``ranges``, ``bearings`` ``(N, K)``, ``valid`` ``(N, K)`` bool.

        ``ids`` ``(N, K)`` (-1: clutter) are needed for association ``"known"`` (ignored otherwise). Inactive
        drones and invalid entries are left alone. Returns ``(N, K)``: the map slot each detection was paired
        with or started (-1: none, including dropped new landmarks).
        """
        n = self.n
        act = self._active(active)
        r, b, mask, ids, known = self._scan(ranges, bearings, valid, ids, act)
        k = r.shape[1]
        v = np.asarray(valid)
        out = np.full((n, k), -1, dtype=np.int64)
        if self._fallback is not None:
            self._update_per_drone(r, b, v, ids, act, out)
            return out
        if self.compiled:
            return self._update_compiled(r, b, mask, ids if known else None, known)
        drones = np.flatnonzero(mask.any(axis=1))
        if len(drones) == 0:
            return out
        # Detections of each drone moved to the front (order kept).
        m = mask[drones]
        kc = int(m.sum(axis=1).max())
        order = np.argsort(~m, axis=1, kind="stable")[:, :kc]
        dm = np.take_along_axis(m, order, axis=1)
        rr = np.where(dm, np.take_along_axis(r[drones], order, axis=1), 0.0)
        bb = wrap_angle(np.where(dm, np.take_along_axis(b[drones], order, axis=1), 0.0))
        z = np.stack([rr, bb], axis=-1)
        lids = np.take_along_axis(ids[drones], order, axis=1) if ids is not None else None
        if known:
            slot, new = self._associate_known(drones, dm, lids)
        else:
            slot, new = self._associate_nn(drones, z, dm)
        self._correct(drones, z, slot)
        new_slot = self._add_landmarks(drones, z, new, lids if known else None)
        res = np.where(slot >= 0, slot, new_slot)
        sub = np.full((len(drones), k), -1, dtype=np.int64)
        np.put_along_axis(sub, order, res, axis=1)
        out[drones] = sub
        return out

    def _odometry(self, u, dt_s, active, u_cov):
        """``predict``'s checks: ``(u, dt, act, Q)``, ``Q`` None where ``u_cov`` is."""
        u = _floats("u", u, (self.n, 3))
        try:
            dt = float(dt_s)
        except (TypeError, ValueError):
            raise SwarmInputError("dt_s", f"must be a number, got {dt_s!r}") from None
        if not np.isfinite(dt):
            raise SwarmInputError("dt_s", f"must be finite, got {dt_s}")
        act = self._active(active)
        return u, dt, act, None if u_cov is None else _floats("u_cov", u_cov, (self.n, 3, 3))

    def _scan(self, ranges, bearings, valid, ids, act):
        """``update``'s checks of one padded scan: ``(r, b, mask, ids, known)``, ``mask`` the valid entries of
        active drones; the per-update counters of the active drones reset."""
        n = self.n
        r = _floats("ranges", ranges, (n, None), finite=False)
        k = r.shape[1]
        b = _floats("bearings", bearings, (n, k), finite=False)
        v = _bools("valid", valid, (n, k))
        known = self.config.association == "known"
        if ids is not None:
            ids = _ints("ids", ids, (n, k))
        elif known:
            raise SwarmInputError(
                "ids", "association 'known' needs landmark ids", "pass ids (N, K) or use nn"
            )
        mask = v & act[:, None]
        if not np.all(np.isfinite(r[mask])):
            raise SwarmInputError("ranges", "valid entries must be finite")
        if not np.all(np.isfinite(b[mask])):
            raise SwarmInputError("bearings", "valid entries must be finite")
        self._nis[act] = np.nan
        self._nis_dof[act] = 0
        self._paired[act] = 0
        self._new[act] = 0
        return r, b, mask, ids, known

    def _association_arrays(self, r, b, mask, ids):
        """The compiled association's inputs and outputs: ``(r, b, lids, slot, new)``; the tentative arrays
        given room for every detection to start one."""
        n, k = r.shape
        r = np.where(mask, r, 0.0)
        b = np.where(mask, b, 0.0)
        lids = np.full((n, k), -1, dtype=np.int64) if ids is None else ids
        need = int(self._tent_n.max()) + k
        if self.config.association != "known" and self._tent_pts.shape[1] < need:
            grow = need - self._tent_pts.shape[1]
            self._tent_pts = np.concatenate([self._tent_pts, np.zeros((n, grow, 2))], axis=1)
            self._tent_hits = np.concatenate([self._tent_hits, np.zeros((n, grow), np.int64)], axis=1)
            self._tent_last = np.concatenate([self._tent_last, np.zeros((n, grow), np.int64)], axis=1)
        return r, b, lids, np.empty((n, k), dtype=np.int64), np.empty((n, k), dtype=bool)

    def _update_compiled(self, r, b, mask, ids, known) -> np.ndarray:
        """``update`` in the compiled kernels: association, then growth of the slots, then correction."""
        cfg = self.config
        r, b, lids, slot, new = self._association_arrays(r, b, mask, ids)
        kernels.associate_fleet(self.mu, self.P, self.count, self.slot_ids, self.step, r, b, mask, lids, known,
                                self._gate, self._explained, cfg.candidate_radius_m, np.asarray(cfg.R, float),
                                cfg.min_hits, cfg.tentative_radius_m, cfg.tentative_window_steps, self._tent_pts,
                                self._tent_hits, self._tent_last, self._tent_n, slot, new)  # fmt: skip
        return self._correct_compiled(r, b, mask, lids, slot, new)

    def _correct_compiled(self, r, b, mask, lids, slot, new) -> np.ndarray:
        """Growth of the slots for the new landmarks, then the compiled correction; the slots per detection."""
        n, k = r.shape
        new &= mask
        if new.any():
            need = int(np.minimum(self.count + new.sum(axis=1), self.max_landmarks).max())
            if need > self._slots:
                self._grow(need)
        out = np.empty((n, k), dtype=np.int64)
        kernels.correct_fleet(self.mu, self.P, self.count, self.slot_ids, r, b, mask, lids, slot, new,
                              self.max_landmarks, self._r_diag, self._nis, self._nis_dof, self._paired, self._new,
                              self.dropped, out)  # fmt: skip
        return out

    def _update_per_drone(self, r, b, v, ids, act, out) -> None:
        """The "jcbb" fallback: one EkfSlam per drone (a Python loop over the active drones)."""
        for i in np.flatnonzero(act):
            slam = self._fallback[i]
            sel = v[i]
            before = slam.n_landmarks
            out[i, sel] = slam.update(r[i, sel], b[i, sel], None if ids is None else ids[i, sel])
            self._new[i] = slam.n_landmarks - before
            self._paired[i] = slam.last_nis_dof // 2
            self._nis_dof[i] = slam.last_nis_dof
            self._nis[i] = np.nan if slam.last_nis is None else slam.last_nis

    # ------------------------------------------------------------------ association
    def _associate_known(self, drones, dm, lids) -> tuple[np.ndarray, np.ndarray]:
        """Pair each id with the latest landmark of that id; unseen ids are new."""
        sid = self.slot_ids[drones]
        use = dm & (lids >= 0)
        if sid.shape[1] == 0:  # no slots at all (max_landmarks = 0): every id is new (and will be dropped)
            return np.full(dm.shape, -1, dtype=np.int64), use
        match = (sid[:, None, :] == lids[:, :, None]) & use[:, :, None]
        has = match.any(axis=2)
        last = sid.shape[1] - 1 - np.argmax(match[:, :, ::-1], axis=2)
        return np.where(use & has, last, -1), use & ~has

    def _associate_nn(self, drones, z, dm) -> tuple[np.ndarray, np.ndarray]:
        """Candidate pre-filter, individual gates and greedy nearest neighbour; then the tentative rule."""
        cfg = self.config
        nd, kc = dm.shape
        pose = self.mu[drones, :3]
        pts, _, _ = _inverse_observe(pose, z)
        slot = np.full((nd, kc), -1, dtype=np.int64)
        unexplained = dm.copy()
        cap = self._slots
        cnt = self.count[drones]
        if cap and cnt.max() > 0:
            lm = self.mu[drones, 3:].reshape(nd, cap, 2)
            dist = np.linalg.norm(lm[:, None, :, :] - pts[:, :, None, :], axis=3)
            cand = np.any((dist <= cfg.candidate_radius_m) & dm[:, :, None], axis=1)
            cand &= np.arange(cap) < cnt[:, None]
            if cand.any():
                d2 = self._individual_d2(drones, pose, lm, z, cand, dm)
                slot = _greedy_nn(d2, self._gate)
                unexplained = dm & (slot < 0) & np.all(d2 > self._explained, axis=2)
        confirmed = self._tentative(drones, pts, unexplained)
        return slot, confirmed

    def _individual_d2(self, drones, pose, lm, z, cand, dm) -> np.ndarray:
        """As association.individual_d2 over every slot; inf for non-candidates and invalid detections."""
        P = self.P
        nd, cap = cand.shape
        zh, Hx, Hl = _observe(pose, lm)
        Pxx = P[drones, :3, :3][:, None]
        Pxl = P[drones, :3, 3:].reshape(nd, 3, cap, 2).transpose(0, 2, 1, 3)
        jj = 3 + 2 * np.arange(cap)
        two = np.arange(2)
        ia = (jj[:, None, None] + two[None, :, None])[None]
        ic = (jj[:, None, None] + two[None, None, :])[None]
        Pll = P[drones[:, None, None, None], ia, ic]
        HxT, HlT = Hx.transpose(0, 1, 3, 2), Hl.transpose(0, 1, 3, 2)
        S = (
            Hx @ Pxx @ HxT
            + Hx @ Pxl @ HlT
            + Hl @ Pxl.transpose(0, 1, 3, 2) @ HxT
            + Hl @ Pll @ HlT
            + self.config.R
        )
        S[~cand] = np.eye(2)
        Si = np.linalg.inv(S)
        nu = z[:, :, None, :] - zh[:, None, :, :]
        nu[..., 1] = wrap_angle(nu[..., 1])
        n0, n1 = nu[..., 0], nu[..., 1]
        d2 = n0 * (Si[:, None, :, 0, 0] * n0 + Si[:, None, :, 0, 1] * n1) + n1 * (
            Si[:, None, :, 1, 0] * n0 + Si[:, None, :, 1, 1] * n1
        )
        d2[~(dm[:, :, None] & cand[:, None, :])] = np.inf
        return d2

    def _tentative(self, drones, pts, unexplained) -> np.ndarray:
        """TentativeLandmarks.observe for every drone with unexplained detections; return which confirm."""
        cfg = self.config
        confirmed = np.zeros_like(unexplained)
        has = unexplained.any(axis=1)
        if not has.any():
            return confirmed
        ti = np.flatnonzero(has)
        dr = drones[ti]
        un = unexplained[ti]
        nu = int(un.sum(axis=1).max())
        order = np.argsort(~un, axis=1, kind="stable")[:, :nu]
        um = np.take_along_axis(un, order, axis=1)
        p = np.take_along_axis(pts[ti], order[..., None], axis=1)
        step = self.step[dr]
        width = self._tent_pts.shape[1]
        live = np.arange(width) < self._tent_n[dr][:, None]
        last = self._tent_last[dr]
        keep = live & (step[:, None] - last <= cfg.tentative_window_steps)
        (q, h, last), tn = _compact(keep, self._tent_pts[dr], self._tent_hits[dr], last)
        if cfg.min_hits <= 1:
            c = um
        else:
            w = max(width, int(tn.max()) + nu)
            if w > width:  # room for every detection to start a tentative landmark
                q = np.concatenate([q, np.zeros((len(dr), w - width, 2))], axis=1)
                h = np.concatenate([h, np.zeros((len(dr), w - width), dtype=np.int64)], axis=1)
                last = np.concatenate([last, np.zeros((len(dr), w - width), dtype=np.int64)], axis=1)
            slots = np.arange(w)
            taken = np.zeros((len(dr), w), dtype=bool)
            c = np.zeros_like(um)
            for u in range(nu):  # sequential within a scan, vectorised over drones
                a = um[:, u]
                pu = p[:, u, :]
                d = np.hypot(pu[:, None, 0] - q[:, :, 0], pu[:, None, 1] - q[:, :, 1])
                elig = (slots < tn[:, None]) & ~taken & (d <= cfg.tentative_radius_m)
                dmin = np.where(elig, d, np.inf).min(axis=1)
                found = a & np.isfinite(dmin)
                # TentativeLandmarks keeps the last of equally near ones (it updates on d <= best).
                tie = elig & (d == dmin[:, None])
                best = w - 1 - np.argmax(tie[:, ::-1], axis=1)
                fb = np.flatnonzero(found)
                kb = best[fb]
                taken[fb, kb] = True
                h[fb, kb] += 1
                hits = h[fb, kb]
                q[fb, kb] = q[fb, kb] + (pu[fb] - q[fb, kb]) / hits[:, None]
                last[fb, kb] = step[fb]
                c[fb, u] = hits >= cfg.min_hits
                nb = np.flatnonzero(a & ~found)
                kn = tn[nb]
                q[nb, kn] = pu[nb]
                h[nb, kn] = 1
                last[nb, kn] = step[nb]
                taken[nb, kn] = True
                tn[nb] += 1
            keep = (slots < tn[:, None]) & (h < cfg.min_hits)
            (q, h, last), tn = _compact(keep, q, h, last)
        w = q.shape[1]
        if w > width:
            n = self.n
            self._tent_pts = np.concatenate([self._tent_pts, np.zeros((n, w - width, 2))], axis=1)
            self._tent_hits = np.concatenate([self._tent_hits, np.zeros((n, w - width), np.int64)], axis=1)
            self._tent_last = np.concatenate([self._tent_last, np.zeros((n, w - width), np.int64)], axis=1)
        self._tent_pts[dr, :w] = q
        self._tent_hits[dr, :w] = h
        self._tent_last[dr, :w] = last
        self._tent_pts[dr, w:] = 0.0
        self._tent_hits[dr, w:] = 0
        self._tent_last[dr, w:] = 0
        self._tent_n[dr] = tn
        sub = np.zeros_like(un)
        np.put_along_axis(sub, order, c & um, axis=1)
        confirmed[ti] = sub
        return confirmed

    # ------------------------------------------------------------------ correction
    def _correct(self, drones, z, slot) -> None:
        """Joseph-form correction with every paired detection of each drone, stacked in detection order."""
        paired = slot >= 0
        cnt = paired.sum(axis=1)
        self._paired[drones] = cnt
        has = cnt > 0
        if not has.any():
            return
        ci = drones[has]
        paired = paired[has]
        kp = int(cnt.max())
        order = np.argsort(~paired, axis=1, kind="stable")[:, :kp]
        pm = np.take_along_axis(paired, order, axis=1)
        zs = np.take_along_axis(z[has], order[..., None], axis=1)
        ss = np.where(pm, np.take_along_axis(slot[has], order, axis=1), 0)
        d = self.mu.shape[1]
        chunk = max(1, CHUNK_BYTES // (8 * d * d))
        for a in range(0, len(ci), chunk):
            self._correct_chunk(ci[a : a + chunk], zs[a : a + chunk], ss[a : a + chunk], pm[a : a + chunk])

    def _correct_chunk(self, ci, z, s, pm) -> None:
        nb, kp = s.shape
        cap = self._slots
        contiguous = ci[-1] - ci[0] + 1 == nb  # then views, not copies
        sel = slice(int(ci[0]), int(ci[-1]) + 1) if contiguous else ci
        P = self.P[sel]
        mu = self.mu[sel]
        lm = np.take_along_axis(mu[:, 3:].reshape(nb, cap, 2), s[..., None], axis=1)
        zh, Hx, Hl = _observe(mu[:, :3], lm)
        Hx = Hx * pm[..., None, None]
        Hl = Hl * pm[..., None, None]
        nu = z - zh
        nu[..., 1] = wrap_angle(nu[..., 1])
        nu = np.where(pm[..., None], nu, 0.0).reshape(nb, 2 * kp)
        cols = ((3 + 2 * s)[..., None] + np.arange(2)).reshape(nb, 2 * kp)
        Hx2 = Hx.reshape(nb, 2 * kp, 3)
        rows = np.arange(nb)[:, None]

        def h_times(
            X: np.ndarray,
        ) -> np.ndarray:  # H X for the sparse H (pose block + one landmark block a row)
            Xl = X[rows, cols, :].reshape(nb, kp, 2, -1)
            Y = Hx2 @ X[:, :3, :]
            Y = Y.reshape(nb, kp, 2, -1)
            Y += Hl @ Xl
            return Y.reshape(nb, 2 * kp, -1)

        # Everything in row layout (contiguous along the state): P is symmetric, so H P = (P H^T)^T.
        HP = h_times(P)  # (nb, 2kp, D)
        S = h_times(HP.transpose(0, 2, 1).copy())  # H P H^T, (nb, 2kp, 2kp)
        rd = np.tile(self._r_diag, kp)
        diag = np.arange(2 * kp)
        S[:, diag, diag] += rd
        sol = _spd_solve(S, np.concatenate([HP, nu[..., None]], axis=2))
        Kt = sol[:, :, :-1]  # (nb, 2kp, D): K^T = S^-1 H P
        self._nis[ci] = np.einsum("bi,bi->b", nu, sol[:, :, -1])
        self._nis_dof[ci] = 2 * pm.sum(axis=1)
        mu_new = mu + (nu[:, None, :] @ Kt)[:, 0, :]
        mu_new[:, 2] = wrap_angle(mu_new[:, 2])
        # Joseph form as EkfSlam, A = P - K H P and P' = A - (A H^T) K^T + K R K^T (R diagonal), evaluated on the
        # transpose (the result is symmetrised): C = A^T = P - (H P)^T K^T; P'^T = C - K (H C - R K^T).
        C = P - HP.transpose(0, 2, 1) @ Kt
        N = h_times(C)
        N -= rd[None, :, None] * Kt
        C -= Kt.transpose(0, 2, 1) @ N
        C += C.transpose(0, 2, 1)
        C *= 0.5
        self.P[sel] = C
        self.mu[sel] = mu_new

    # ------------------------------------------------------------------ map growth
    def _grow(self, need: int) -> None:
        new = min(self.max_landmarks, max(need, 2 * self._slots))
        old_d, d = 3 + 2 * self._slots, 3 + 2 * new
        mu = np.zeros((self.n, d))
        mu[:, :old_d] = self.mu
        P = np.zeros((self.n, d, d))
        P[:, :old_d, :old_d] = self.P
        ids = np.full((self.n, new), -1, dtype=np.int64)
        ids[:, : self._slots] = self.slot_ids
        self.mu, self.P, self.slot_ids, self._slots = mu, P, ids, new

    def _add_landmarks(self, drones, z, new, lids) -> np.ndarray:
        """Initialise the new landmarks of each drone in detection order (dropping those beyond the map)."""
        nd, kc = new.shape
        out = np.full((nd, kc), -1, dtype=np.int64)
        if not new.any():
            return out
        cnt0 = self.count[drones]
        want = cnt0[:, None] + np.cumsum(new, axis=1) - 1
        ok = new & (want < self.max_landmarks)
        self.dropped[drones] += (new & ~ok).sum(axis=1)
        self._new[drones] = ok.sum(axis=1)
        if not ok.any():
            return out
        need = int((cnt0 + ok.sum(axis=1)).max())
        if need > self._slots:
            self._grow(need)
        out = np.where(ok, want, -1)
        ai = np.flatnonzero(ok.any(axis=1))
        dr = drones[ai]
        okk = ok[ai]
        na = len(ai)
        nj = int(okk.sum(axis=1).max())
        order = np.argsort(~okk, axis=1, kind="stable")[:, :nj]
        jm = np.take_along_axis(okk, order, axis=1)
        zz = np.take_along_axis(z[ai], order[..., None], axis=1)
        sl = np.where(jm, np.take_along_axis(want[ai], order, axis=1), 0)
        pts, Gx, Gz = _inverse_observe(self.mu[dr, :3], zz)
        Gx2 = Gx.reshape(na, 2 * nj, 3)
        cross = Gx2 @ self.P[dr, :3, :]  # (na, 2J, D): Gx P[:3, :] (zero at the slots being filled)
        # Between two new landmarks j, j': Gx_j P_xx Gx_j'^T; on the diagonal add Gz R Gz^T.
        nn = Gx2 @ cross[:, :, :3].transpose(0, 2, 1)
        gzr = (Gz * self._r_diag) @ Gz.transpose(0, 1, 3, 2)
        nn4 = nn.reshape(na, nj, 2, nj, 2)
        jr = np.arange(nj)
        nn4[:, jr, :, jr, :] += gzr.transpose(1, 0, 2, 3)
        nn = 0.5 * (nn + nn.transpose(0, 2, 1))
        rows = ((3 + 2 * sl)[..., None] + np.arange(2)).reshape(na, 2 * nj)
        rm = np.repeat(jm, 2, axis=1)
        b, p = np.nonzero(rm)
        di, ri = dr[b], rows[b, p]
        self.P[di, ri, :] = cross[b, p]
        self.P[di, :, ri] = cross[b, p]
        b2, p2, q2 = np.nonzero(rm[:, :, None] & rm[:, None, :])
        self.P[dr[b2], rows[b2, p2], rows[b2, q2]] = nn[b2, p2, q2]
        self.mu[di, ri] = pts.reshape(na, 2 * nj)[b, p]
        bj, jj = np.nonzero(jm)
        lid = -1 if lids is None else np.take_along_axis(lids[ai], order, axis=1)[bj, jj]
        self.slot_ids[dr[bj], sl[bj, jj]] = lid
        self.count[dr] += jm.sum(axis=1)
        return out
