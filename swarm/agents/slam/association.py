"""Data association for range-bearing SLAM: nearest neighbour and JCBB, plus the tentative-landmark rule.

Both associators work on one small dense problem that either estimator can supply:

* ``z`` ``(m, 2)``: the detections ``[range, bearing]``;
* ``z_hat`` ``(n, 2)``, ``Hx`` ``(n, 2, 3)``, ``Hl`` ``(n, 2, 2)``: the predicted measurement of each candidate
  landmark and its Jacobians with respect to the pose and to that landmark;
* ``P`` ``(3 + 2n, 3 + 2n)``: the joint covariance of ``[pose, landmark_0, ..., landmark_{n-1}]``;
* ``R`` ``(2, 2)``: the measurement covariance.

Nearest neighbour gates each pairing on its own Mahalanobis distance (chi-square, 2 dof) and takes the closest
pairs greedily. JCBB (Neira and Tardos, 2001) keeps the individual-compatibility gate and then searches, by
branch and bound, for the largest set of pairings that is *jointly* compatible (the stacked innovation passes a
chi-square gate with ``2k`` dof), breaking ties by the smaller joint distance. A detection that no landmark
explains (its distance to every landmark exceeds the ``new_landmark_prob`` quantile) may start a landmark.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.stats import chi2

from swarm.geometry import wrap_angle


@lru_cache(maxsize=512)
def chi2_quantile(prob: float, dof: int) -> float:
    """``chi2.ppf(prob, dof)``, cached (scipy's quantile is slow compared with one association)."""
    return float(chi2.ppf(prob, dof))


def innovations(z: np.ndarray, z_hat: np.ndarray) -> np.ndarray:
    """All innovations ``z_i - z_hat_j`` ``(m, n, 2)`` with the bearing wrapped."""
    nu = z[:, None, :] - z_hat[None, :, :]
    nu[..., 1] = wrap_angle(nu[..., 1])
    return nu


def individual_d2(
    z: np.ndarray, z_hat: np.ndarray, Hx: np.ndarray, Hl: np.ndarray, P: np.ndarray, R: np.ndarray
) -> np.ndarray:
    """Squared Mahalanobis distance of every (detection, landmark) pairing, ``(m, n)``."""
    m, n = len(z), len(z_hat)
    if m == 0 or n == 0:
        return np.full((m, n), np.inf)
    Pxx = P[:3, :3]
    idx = 3 + 2 * np.arange(n)
    Pxl = np.stack([P[:3, i : i + 2] for i in idx])  # (n,3,2)
    Pll = np.stack([P[i : i + 2, i : i + 2] for i in idx])  # (n,2,2)
    S = (
        Hx @ Pxx @ Hx.transpose(0, 2, 1)
        + Hx @ Pxl @ Hl.transpose(0, 2, 1)
        + Hl @ Pxl.transpose(0, 2, 1) @ Hx.transpose(0, 2, 1)
        + Hl @ Pll @ Hl.transpose(0, 2, 1)
        + R
    )
    Sinv = np.linalg.inv(S)
    nu = innovations(z, z_hat)
    return np.einsum("mni,nij,mnj->mn", nu, Sinv, nu)


def joint_d2(
    pairs: list[tuple[int, int]],
    z: np.ndarray,
    z_hat: np.ndarray,
    Hx: np.ndarray,
    Hl: np.ndarray,
    P: np.ndarray,
    R: np.ndarray,
) -> float:
    """Squared Mahalanobis distance of the stacked innovation of ``pairs`` (detection, landmark)."""
    if not pairs:
        return 0.0
    lms = sorted({j for _, j in pairs})
    col = {j: 3 + 2 * k for k, j in enumerate(lms)}
    sel = np.concatenate([np.arange(3)] + [np.arange(3 + 2 * j, 5 + 2 * j) for j in lms])
    Psub = P[np.ix_(sel, sel)]
    k = len(pairs)
    H = np.zeros((2 * k, len(sel)))
    nu = np.empty(2 * k)
    for r, (i, j) in enumerate(pairs):
        H[2 * r : 2 * r + 2, :3] = Hx[j]
        H[2 * r : 2 * r + 2, col[j] : col[j] + 2] = Hl[j]
        d = z[i] - z_hat[j]
        nu[2 * r : 2 * r + 2] = (d[0], wrap_angle(d[1]))
    S = H @ Psub @ H.T + np.kron(np.eye(k), R)
    return float(nu @ np.linalg.solve(S, nu))


@dataclass(frozen=True)
class AssociationResult:
    """Outcome of associating one scan.

    Attributes:
        assignment: ``(m,)`` candidate-landmark index per detection, -1 when not paired.
        unexplained: ``(m,)`` True where no landmark explains the detection (it may start a landmark).
        d2: ``(m, n)`` individual squared Mahalanobis distances.
    """

    assignment: np.ndarray
    unexplained: np.ndarray
    d2: np.ndarray


def _result(assign: np.ndarray, d2: np.ndarray, new_landmark_prob: float) -> AssociationResult:
    thresh = chi2_quantile(new_landmark_prob, 2)
    unexplained = (assign < 0) & np.all(d2 > thresh, axis=1) if d2.size else assign < 0
    return AssociationResult(assign, unexplained, d2)


def nearest_neighbour(
    z: np.ndarray,
    z_hat: np.ndarray,
    Hx: np.ndarray,
    Hl: np.ndarray,
    P: np.ndarray,
    R: np.ndarray,
    *,
    gate_prob: float = 0.99,
    new_landmark_prob: float = 0.9999,
) -> AssociationResult:
    """Greedy nearest neighbour: gated pairings taken in order of Mahalanobis distance, one landmark each."""
    d2 = individual_d2(z, z_hat, Hx, Hl, P, R)
    gate = chi2_quantile(gate_prob, 2)
    assign = np.full(len(z), -1, dtype=int)
    if d2.size:
        used: set[int] = set()
        for flat in np.argsort(d2, axis=None):
            i, j = np.unravel_index(flat, d2.shape)
            if d2[i, j] > gate:
                break
            if assign[i] < 0 and j not in used:
                assign[i] = j
                used.add(int(j))
    return _result(assign, d2, new_landmark_prob)


def jcbb(
    z: np.ndarray,
    z_hat: np.ndarray,
    Hx: np.ndarray,
    Hl: np.ndarray,
    P: np.ndarray,
    R: np.ndarray,
    *,
    gate_prob: float = 0.99,
    new_landmark_prob: float = 0.9999,
    max_nodes: int = 20000,
    recover_prob: float | None = None,
) -> AssociationResult:
    """Joint Compatibility Branch and Bound (Neira and Tardos, 2001).

    Individual compatibility prunes the candidates of each detection; the search then explores hypotheses
    depth first, extending one only while it stays jointly compatible, and skips the "unpaired" branch
    whenever it cannot beat the best number of pairings found. Ties are broken by the joint distance.
    ``max_nodes`` bounds the search (the best hypothesis so far is returned). With ``recover_prob``, detections
    left out that have exactly one candidate within that wider gate, not taken by another, are added while the
    hypothesis stays jointly compatible at ``recover_prob``.
    """
    d2 = individual_d2(z, z_hat, Hx, Hl, P, R)
    m = len(z)
    assign = np.full(m, -1, dtype=int)
    if d2.size == 0:
        return _result(assign, d2, new_landmark_prob)
    gate = chi2_quantile(gate_prob, 2)
    cands = [list(np.argsort(d2[i])[: int(np.sum(d2[i] <= gate))]) for i in range(m)]
    # Detections with any candidate, best-first order keeps the search small.
    order = [i for i in range(m) if cands[i]]
    remaining = np.zeros(len(order) + 1, dtype=int)
    for k in range(len(order) - 1, -1, -1):
        remaining[k] = remaining[k + 1] + 1
    jgate = {k: chi2_quantile(gate_prob, 2 * k) for k in range(1, len(order) + 1)}
    best: dict = {"pairs": [], "d2": np.inf}
    nodes = 0

    def better(pairs: list[tuple[int, int]], dist: float) -> bool:
        return len(pairs) > len(best["pairs"]) or (len(pairs) == len(best["pairs"]) and dist < best["d2"])

    def search(k: int, pairs: list[tuple[int, int]], dist: float, used: frozenset[int]) -> None:
        nonlocal nodes
        nodes += 1
        if k == len(order):
            if better(pairs, dist):
                best["pairs"], best["d2"] = list(pairs), dist
            return
        if nodes > max_nodes:
            return
        i = order[k]
        for j in cands[i]:
            if j in used:
                continue
            trial = [*pairs, (i, int(j))]
            dj = joint_d2(trial, z, z_hat, Hx, Hl, P, R)
            if dj <= jgate[len(trial)]:
                search(k + 1, trial, dj, used | {int(j)})
        # Bound: leaving detection i unpaired can at best reach len(pairs) + remaining[k+1] pairings.
        if len(pairs) + remaining[k + 1] >= len(best["pairs"]):
            search(k + 1, pairs, dist, used)

    search(0, [], 0.0, frozenset())
    pairs = list(best["pairs"])
    if recover_prob is not None:
        # A 99 % gate drops 1 % of the true pairings. A detection left out whose only candidate within the
        # wider ``recover_prob`` gate is a landmark nobody took is paired if the whole hypothesis stays jointly
        # compatible at that probability (no ambiguity, so no risk of a wrong pairing JCBB avoided).
        wide = chi2_quantile(recover_prob, 2)
        used = {j for _, j in pairs}
        paired = {i for i, _ in pairs}
        for i in np.argsort(d2.min(axis=1)):
            i = int(i)
            if i in paired:
                continue
            near = np.flatnonzero(d2[i] <= wide)
            if len(near) != 1 or int(near[0]) in used:
                continue
            trial = [*pairs, (i, int(near[0]))]
            if joint_d2(trial, z, z_hat, Hx, Hl, P, R) <= chi2_quantile(recover_prob, 2 * len(trial)):
                pairs = trial
                used.add(int(near[0]))
    for i, j in pairs:
        assign[i] = j
    return _result(assign, d2, new_landmark_prob)


def associate(
    method: str,
    z: np.ndarray,
    z_hat: np.ndarray,
    Hx: np.ndarray,
    Hl: np.ndarray,
    P: np.ndarray,
    R: np.ndarray,
    *,
    gate_prob: float,
    new_landmark_prob: float,
    recover: bool = False,
) -> AssociationResult:
    """Dispatch to :func:`nearest_neighbour` (``"nn"``) or :func:`jcbb` (``"jcbb"``; with ``recover``,
    unambiguous pairings are recovered up to the ``new_landmark_prob`` gate)."""
    if method == "jcbb":
        return jcbb(
            z,
            z_hat,
            Hx,
            Hl,
            P,
            R,
            gate_prob=gate_prob,
            new_landmark_prob=new_landmark_prob,
            recover_prob=new_landmark_prob if recover else None,
        )
    return nearest_neighbour(z, z_hat, Hx, Hl, P, R, gate_prob=gate_prob, new_landmark_prob=new_landmark_prob)


def candidates_near(points: np.ndarray, landmarks: np.ndarray, radius_m: float) -> np.ndarray:
    """Indices of landmarks within ``radius_m`` of any of ``points`` (a pre-filter before gating)."""
    if len(points) == 0 or len(landmarks) == 0:
        return np.zeros(0, dtype=int)
    d = np.linalg.norm(landmarks[None, :, :] - points[:, None, :], axis=2)
    return np.flatnonzero(np.any(d <= radius_m, axis=0))


@dataclass
class TentativeLandmarks:
    """Tentative-landmark rule against clutter: a new landmark must be seen ``min_hits`` times.

    Unexplained detections (projected into the world) are matched to tentative landmarks within
    ``radius_m``; a tentative landmark seen ``min_hits`` times is confirmed (the caller then initialises it in
    the map from the confirming detection), one not seen for ``window_steps`` steps is dropped.
    """

    min_hits: int = 2
    window_steps: int = 20
    radius_m: float = 1.0
    points: list[np.ndarray] = field(default_factory=list)
    hits: list[int] = field(default_factory=list)
    last_step: list[int] = field(default_factory=list)

    def observe(self, points: np.ndarray, step: int) -> np.ndarray:
        """Feed the world positions ``(m, 2)`` of unexplained detections; return which are confirmed."""
        keep = [k for k, s in enumerate(self.last_step) if step - s <= self.window_steps]
        self.points = [self.points[k] for k in keep]
        self.hits = [self.hits[k] for k in keep]
        self.last_step = [self.last_step[k] for k in keep]
        confirmed = np.zeros(len(points), dtype=bool)
        if self.min_hits <= 1:
            confirmed[:] = True
            return confirmed
        taken: set[int] = set()
        for i, p in enumerate(points):
            best, best_d = -1, self.radius_m
            for k, q in enumerate(self.points):
                d = float(np.hypot(*(p - q)))
                if k not in taken and d <= best_d:
                    best, best_d = k, d
            if best < 0:
                self.points.append(np.array(p, dtype=float))
                self.hits.append(1)
                self.last_step.append(step)
                taken.add(len(self.points) - 1)
                continue
            taken.add(best)
            self.hits[best] += 1
            n = self.hits[best]
            self.points[best] = self.points[best] + (p - self.points[best]) / n
            self.last_step[best] = step
            if n >= self.min_hits:
                confirmed[i] = True
        # Confirmed ones leave the tentative list.
        done = {k for k, h in enumerate(self.hits) if h >= self.min_hits}
        if done:
            self.points = [q for k, q in enumerate(self.points) if k not in done]
            self.hits = [h for k, h in enumerate(self.hits) if k not in done]
            self.last_step = [s for k, s in enumerate(self.last_step) if k not in done]
        return confirmed


@dataclass
class AssociationLog:
    """What every detection became, in stable landmark keys, so that diagnostics survive map edits.

    One entry per :meth:`update` call (a scan): the key of the landmark each detection was paired with (-1:
    none) and whether it started a landmark. Keys never change: a tentative landmark that is deleted keeps its
    key (which then resolves to -1), a merged landmark resolves to the one it was merged into, and sightings
    attached after the fact (a smoother confirming a tentative landmark) are written back into their scan.
    """

    keys: list[np.ndarray] = field(default_factory=list)
    spawned: list[np.ndarray] = field(default_factory=list)
    alias: dict[int, int] = field(default_factory=dict)

    def record(self, keys: np.ndarray, spawned: np.ndarray) -> int:
        """Append one scan; return its index."""
        self.keys.append(np.asarray(keys, dtype=int).copy())
        self.spawned.append(np.asarray(spawned, dtype=bool).copy())
        return len(self.keys) - 1

    def attach(self, scan: int, detection: int, key: int, spawned: bool = False) -> None:
        """Write a sighting's landmark into an earlier scan."""
        self.keys[scan][detection] = key
        if spawned:
            self.spawned[scan][detection] = True

    def merge(self, gone: int, into: int) -> None:
        """Landmark ``gone`` was fused into ``into``."""
        self.alias[gone] = into

    def _final(self, key: int) -> int:
        while key in self.alias:
            key = self.alias[key]
        return key

    def resolve(self, live_keys: list[int]) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Per scan: the final map row of each detection (-1: none or deleted) and its spawned flag."""
        row = {k: i for i, k in enumerate(live_keys)}
        finals = {k: row.get(self._final(k), -1) for k in {int(k) for s in self.keys for k in s if k >= 0}}
        rows = [np.array([finals.get(int(k), -1) if k >= 0 else -1 for k in s], dtype=int) for s in self.keys]
        # A landmark merged into another no longer counts as started by its first sighting.
        spawned = [
            sp & (r >= 0) & np.array([int(k) not in self.alias for k in s], dtype=bool)
            for sp, r, s in zip(self.spawned, rows, self.keys)
        ]
        return rows, spawned
