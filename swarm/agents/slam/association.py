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
from scipy.stats import binom, chi2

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


def less_likely_than_new(
    z: np.ndarray,
    Hx: np.ndarray,
    Hl: np.ndarray,
    P: np.ndarray,
    R: np.ndarray,
    assignment: np.ndarray,
    d2: np.ndarray,
    density_per_m2: np.ndarray,
) -> np.ndarray:
    """Which pairings are less likely than a landmark not in the map (the new-feature likelihood test of
    FastSLAM's maximum-likelihood association and of MHT's new-target density).

    A pairing of detection ``i`` with landmark ``j`` has the likelihood ``N(nu; 0, S)`` (``S`` the innovation
    covariance of the pair); a landmark not yet mapped, at the density ``density_per_m2[i]`` around where the
    detection projects, has the density ``density_per_m2[i] * range_i`` in ``[range, bearing]`` (the area
    element is ``r dr db``). A chi-square gate scales with ``S``: once the pose is metres off, a detection of an
    unmapped landmark falls in the gate of a mapped one metres away; this test does not widen with ``S``.
    Returns ``(m,)`` True where ``assignment[i] >= 0`` fails it."""
    out = np.zeros(len(z), dtype=bool)
    for i in np.flatnonzero(assignment >= 0):
        j = int(assignment[i])
        H = np.zeros((2, P.shape[0]))
        H[:, :3] = Hx[j]
        H[:, 3 + 2 * j : 5 + 2 * j] = Hl[j]
        S = H @ P @ H.T + R
        likelihood = np.exp(-0.5 * d2[i, j]) / (2.0 * np.pi * np.sqrt(np.linalg.det(S)))
        out[i] = likelihood < density_per_m2[i] * z[i, 0]
    return out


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


@dataclass(frozen=True)
class ConstellationMatch:
    """A rigid 2-D alignment of young landmarks onto old ones (:func:`match_constellation`).

    Attributes:
        pairs: ``(k, 2)`` rows ``(young index, old index)``, one-to-one.
        rotation_rad: Rotation of the young landmarks (about their matched centroid) onto the old ones.
        translation_m: ``(2,)`` shift of the matched young centroid onto the matched old centroid.
        rms_m: RMS residual of the matched pairs after the alignment.
        runner_up: Matches of the best hypothesis that pairs the young landmarks differently (0: none).
        false_alarms: Expected number of motions, among those tried, that would pair as many landmarks by
            chance (the a-contrario NFA; see :func:`match_constellation`).
    """

    pairs: np.ndarray
    rotation_rad: float
    translation_m: np.ndarray
    rms_m: float
    runner_up: int
    false_alarms: float


def _rigid_fit(a: np.ndarray, b: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares rotation ``theta`` and centroids ``(ca, cb)`` with ``b ~ R(theta)(a - ca) + cb`` (2-D
    Procrustes without scale)."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    da, db = a - ca, b - cb
    theta = float(np.arctan2(np.sum(da[:, 0] * db[:, 1] - da[:, 1] * db[:, 0]), np.sum(da * db)))
    return theta, ca, cb


def _apply(points: np.ndarray, theta: float, ca: np.ndarray, cb: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    d = points - ca
    return np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]], axis=1) + cb


def _inliers(moved: np.ndarray, old: np.ndarray, allowed: np.ndarray, tol_m: float) -> list[tuple[int, int]]:
    """One-to-one pairs (young, old) within ``tol_m`` after the alignment, closest first."""
    d = np.linalg.norm(moved[:, None, :] - old[None, :, :], axis=2)
    d[~allowed] = np.inf
    pairs: list[tuple[int, int]] = []
    used_y: set[int] = set()
    used_o: set[int] = set()
    for flat in np.argsort(d, axis=None):
        i, j = (int(v) for v in np.unravel_index(flat, d.shape))
        if d[i, j] > tol_m:
            break
        if i not in used_y and j not in used_o:
            pairs.append((i, j))
            used_y.add(i)
            used_o.add(j)
    return pairs


def match_constellation(
    young: np.ndarray,
    old: np.ndarray,
    allowed: np.ndarray,
    *,
    tol_m: float,
    max_rotation_rad: float,
    max_shift_m: float,
    min_matches: int,
    min_baseline_m: float = 1.0,
    max_hypotheses: int = 500,
    density_radius_m: float = 10.0,
    max_false_alarms: float = 0.03,
) -> ConstellationMatch | None:
    """Geometric loop closure: find a rigid motion that lays several young landmarks onto old ones.

    The young landmarks (recently started, e.g. after a drift put revisited ones outside every gate) keep
    their relative geometry even when their frame has drifted from the old map's. Every pair of young landmarks
    at least ``min_baseline_m`` apart and every ordered pair of old ones of the same length (within
    ``tol_m``) proposes a rigid motion (RANSAC's minimal sample, enumerated: the sets are small); motions that
    turn by more than ``max_rotation_rad`` or move the pair's midpoint by more than ``max_shift_m`` are
    discarded; each remaining one is scored by its one-to-one young-old pairs within ``tol_m`` (``allowed``
    ``(ny, no)`` False where a pair is impossible, e.g. the two were seen in one scan), re-fitted by least
    squares on them and re-scored. The best is returned if it pairs at least ``min_matches`` and no hypothesis
    that pairs the young landmarks differently pairs as many (ambiguity, e.g. a regular planting, is refused);
    else None. Only the ``max_hypotheses`` best-scored motions are re-fitted. The match must then be
    significant: its expected number of false alarms (NFA: the motions tried times the chance that one pairs as
    many young landmarks with old ones scattered at random at their density within ``density_radius_m``) must
    not exceed ``max_false_alarms``.
    """
    young = np.asarray(young, dtype=float).reshape(-1, 2)
    old = np.asarray(old, dtype=float).reshape(-1, 2)
    ny, no = len(young), len(old)
    if ny < max(min_matches, 2) or no < max(min_matches, 2):
        return None
    ia, ib = np.triu_indices(ny, 1)
    vy = young[ib] - young[ia]
    ly = np.hypot(vy[:, 0], vy[:, 1])
    keep = ly >= min_baseline_m
    ia, ib, vy, ly = ia[keep], ib[keep], vy[keep], ly[keep]
    oc, od = np.nonzero(~np.eye(no, dtype=bool))
    vo = old[od] - old[oc]
    lo = np.hypot(vo[:, 0], vo[:, 1])
    hy, ho = np.nonzero(np.abs(ly[:, None] - lo[None, :]) <= tol_m)
    if len(hy) == 0:
        return None
    ok = allowed[ia[hy], oc[ho]] & allowed[ib[hy], od[ho]]
    hy, ho = hy[ok], ho[ok]
    theta = wrap_angle(np.arctan2(vo[ho, 1], vo[ho, 0]) - np.arctan2(vy[hy, 1], vy[hy, 0]))
    my = 0.5 * (young[ia[hy]] + young[ib[hy]])
    mo = 0.5 * (old[oc[ho]] + old[od[ho]])
    ok = (np.abs(theta) <= max_rotation_rad) & (np.hypot(*(mo - my).T) <= max_shift_m)
    hy, ho, theta, my, mo = hy[ok], ho[ok], theta[ok], my[ok], mo[ok]
    if len(hy) == 0:
        return None

    # Score every hypothesis by the young landmarks that land within tol of an allowed old one.
    def moved(h: np.ndarray) -> np.ndarray:
        c, s = np.cos(theta[h])[:, None], np.sin(theta[h])[:, None]
        d = young[None, :, :] - my[h, None, :]
        return (
            np.stack([c * d[..., 0] - s * d[..., 1], s * d[..., 0] + c * d[..., 1]], axis=2) + mo[h, None, :]
        )

    score = np.empty(len(theta), dtype=int)
    chunk = max(1, 200_000 // (ny * no))
    for lo_h in range(0, len(theta), chunk):
        h = np.arange(lo_h, min(lo_h + chunk, len(theta)))
        dist = np.linalg.norm(moved(h)[:, :, None, :] - old[None, None, :, :], axis=3)
        dist[:, ~allowed] = np.inf
        score[h] = np.sum(dist.min(axis=2) <= tol_m, axis=1)
    found: dict[tuple, tuple] = {}  # distinct pairings -> (count, theta, ca, cb, rms)
    for n_eval, h in enumerate(np.argsort(-score, kind="stable")):
        if score[h] < min_matches or n_eval >= max_hypotheses:
            break
        pairs = _inliers(moved(np.array([h]))[0], old, allowed, tol_m)
        if len(pairs) < min_matches:
            continue
        for _ in range(2):  # least-squares re-fit on the pairs, then re-pair
            yi, oi = (np.array(v) for v in zip(*pairs))
            th, ca, cb = _rigid_fit(young[yi], old[oi])
            refit = _inliers(_apply(young, th, ca, cb), old, allowed, tol_m)
            if len(refit) < len(pairs):
                break
            pairs = refit
        yi, oi = (np.array(v) for v in zip(*pairs))
        th, ca, cb = _rigid_fit(young[yi], old[oi])
        res = _apply(young[yi], th, ca, cb) - old[oi]
        rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
        if abs(th) > max_rotation_rad or np.hypot(*(cb - ca)) > max_shift_m + tol_m:
            continue
        key = tuple(sorted(pairs))
        if key not in found or found[key][4] > rms:
            found[key] = (len(pairs), th, ca, cb, rms)
    if not found:
        return None
    ranked = sorted(found.items(), key=lambda kv: (-kv[1][0], kv[1][4]))
    (best_pairs, (n, th, ca, cb, rms)) = ranked[0]
    # A different pairing is a rival unless it is a subset of the best one (the same alignment, fewer pairs).
    best_set = set(best_pairs)
    rivals = [v[0] for k, v in ranked[1:] if not set(k) <= best_set]
    runner_up = max(rivals, default=0)
    if runner_up >= n:
        return None
    # A-contrario validation (the number of false alarms of Moisan and Stival's RANSAC): were the old
    # landmarks scattered at random with their local density, each young landmark beyond the two that fixed a
    # motion would fall within tol of one with probability p (the density within density_radius_m of where the
    # motion puts it, times pi tol^2); NFA = (motions tried) * P[Binomial(ny - 2, p) >= n - 2].
    moved_all = _apply(young, th, ca, cb)
    dd = np.linalg.norm(moved_all[:, None, :] - old[None, :, :], axis=2)
    dd[~allowed] = np.inf
    counts = np.sum(dd <= density_radius_m, axis=1)
    p = float(np.clip(np.mean(counts) * (tol_m / density_radius_m) ** 2, 1e-9, 1.0))
    nfa = float(len(theta) * binom.sf(n - 3, ny - 2, p))
    if nfa > max_false_alarms:
        return None
    return ConstellationMatch(np.array(best_pairs, dtype=int), th, cb - ca, rms, runner_up, nfa)
