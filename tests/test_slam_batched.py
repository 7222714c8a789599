"""Batched EKF-SLAM: equal to N per-drone EkfSlam filters (known, nn; jcbb falls back), the full-map rule, input.

Tolerance: the batched filter evaluates the same algebra as :class:`EkfSlam` in another order (stacked matrix
products, the sparse measurement Jacobian, the Joseph terms regrouped), so the two differ by floating-point
rounding only: about 1e-16 relative per step, below 1e-13 after these runs. Poses and landmarks are held to
1e-9 m (rad) and covariances to 1e-9 of their largest entry; a logic difference (another pairing, a landmark
missed or started, a wrong angle wrap) moves them by 1e-4 or more, and the pairings themselves must be equal.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import swarm.agents.slam.batched as batched_module
from swarm.agents.slam.batched import BatchedEkfSlam, pad_scans
from swarm.agents.slam.ekf import EkfSlam
from swarm.agents.slam.models import SlamConfig, wrap_angle

TOL = 1e-9
DT_S = 0.1


class _CappedEkf(EkfSlam):
    """Reference for the full-map rule: an EkfSlam that refuses (and counts) landmarks beyond ``cap``."""

    def __init__(self, config, pose, cap, cov=None):
        super().__init__(config, pose, cov)
        self.cap, self.dropped = cap, 0

    def _add_landmark(self, z, lid):
        if self.n_landmarks >= self.cap:
            self.dropped += 1
            return -1
        return super()._add_landmark(z, lid)


def fleet_scans(rng, true, world, *, max_range=10.0, fov=1.1, miss=0.15, clutter=0.8, holes=2):
    """Per-drone scans in a random order with clutter mixed in, padded with invalid NaN holes among them."""
    n = len(true)
    R, B, I = [], [], []
    for i in range(n):
        d = world - true[i, :2]
        rg = np.hypot(d[:, 0], d[:, 1])
        br = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - true[i, 2])
        seen = np.flatnonzero((rg < max_range) & (np.abs(br) < fov) & (rng.random(len(world)) > miss))
        nc = rng.poisson(clutter)
        r = np.concatenate([rg[seen] + 0.1 * rng.standard_normal(len(seen)), rng.uniform(1, max_range, nc)])
        b = np.concatenate([br[seen] + 0.02 * rng.standard_normal(len(seen)), rng.uniform(-fov, fov, nc)])
        ids = np.concatenate([seen, np.full(nc, -1)])
        p = rng.permutation(len(r))
        R.append(r[p])
        B.append(b[p])
        I.append(ids[p])
    ranges, bearings, valid, ids = pad_scans(R, B, I)
    # Invalid holes (NaN where invalid) at random places: only `valid` may decide what is a detection.
    k = ranges.shape[1] + holes
    out = [np.full((n, k), np.nan), np.full((n, k), np.nan), np.zeros((n, k), bool), np.full((n, k), -7)]
    for i in range(n):
        cols = np.sort(rng.choice(k, valid[i].sum(), replace=False))
        for a, src in zip(out, (ranges, bearings, valid, ids)):
            a[i, cols] = src[i, valid[i]]
    return (*out, R, B, I)


def run_parity(association, *, seed, n=5, steps=50, min_hits=3, cap=None, compiled=True):
    rng = np.random.default_rng(seed)
    cfg = SlamConfig(association=association, min_hits=min_hits)
    world = rng.uniform(-25, 25, (70, 2))
    true = np.column_stack([rng.uniform(-8, 8, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    vel = np.column_stack([rng.uniform(0.5, 2.5, n), rng.uniform(-0.3, 0.3, n), rng.uniform(-0.5, 0.5, n)])
    big = 10_000 if cap is None else cap
    a = rng.normal(0.0, 0.03, (n, 3, 3))
    start_cov = a @ a.transpose(0, 2, 1) + np.diag([1e-4, 1e-4, 1e-5])  # a different one for each drone
    batched = BatchedEkfSlam(cfg, true, max_landmarks=big, start_cov=start_cov, compiled=compiled)
    refs = [_CappedEkf(cfg, p, big, c) for p, c in zip(true, start_cov)]
    stats = {"inactive": 0, "paired": 0, "new": 0, "clutter": 0, "left_view": 0}
    seen_before = [set() for _ in range(n)]
    for t in range(steps):
        active = rng.random(n) > 0.15
        active[0] = active[0] and not 20 <= t < 30  # one drone off for a stretch
        stats["inactive"] += int((~active).sum())
        u = vel + np.array([0.05, 0.05, 0.02]) * rng.standard_normal((n, 3))
        u_cov = None
        if t % 3 == 0:  # a per-drone odometry covariance on some steps
            u_cov = np.einsum("n,ij->nij", rng.uniform(0.5, 2.0, n), cfg.Q)
        c, s = np.cos(true[:, 2]), np.sin(true[:, 2])
        true[:, 0] += DT_S * (c * vel[:, 0] - s * vel[:, 1])
        true[:, 1] += DT_S * (s * vel[:, 0] + c * vel[:, 1])
        true[:, 2] = wrap_angle(true[:, 2] + DT_S * vel[:, 2])
        ranges, bearings, valid, ids, R, B, I = fleet_scans(rng, true, world)
        batched.predict(u, DT_S, active=active, u_cov=u_cov)
        out = batched.update(ranges, bearings, valid, ids, active=active)
        for i, ref in enumerate(refs):
            if not active[i]:
                assert np.all(out[i] == -1)
                continue
            ref.predict(u[i], DT_S, None if u_cov is None else u_cov[i])
            got = ref.update(R[i], B[i], I[i] if association == "known" else None)
            np.testing.assert_array_equal(out[i, valid[i]], got, err_msg=f"pairings, step {t}, drone {i}")
            stats["clutter"] += int(np.sum(I[i] < 0))
            now = set(I[i][I[i] >= 0].tolist())
            stats["left_view"] += len(seen_before[i] - now)
            seen_before[i] = now
        for i, ref in enumerate(refs):
            assert batched.landmark_count[i] == ref.n_landmarks
            np.testing.assert_allclose(batched.pose[i], ref.pose, rtol=0, atol=TOL)
            np.testing.assert_allclose(batched.landmarks(i), ref.landmarks, rtol=0, atol=TOL)
            scale = np.abs(ref.P).max()
            np.testing.assert_allclose(batched.pose_cov[i], ref.pose_cov, rtol=0, atol=TOL * scale)
            np.testing.assert_allclose(batched.covariance(i), ref.P, rtol=0, atol=TOL * scale)
        d = batched.diagnostics()
        stats["paired"] += int(d["paired"].sum())
        stats["new"] += int(d["new_landmarks"].sum())
    np.testing.assert_array_equal(batched.diagnostics()["dropped_landmarks"], [r.dropped for r in refs])
    return batched, refs, stats


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
@pytest.mark.parametrize(
    ("association", "min_hits", "cap", "seed"),
    [("known", 3, None, 1), ("nn", 3, None, 2), ("nn", 1, None, 3), ("nn", 3, 6, 4), ("known", 3, 3, 5)],
)
def test_batched_equals_per_drone_ekf(association, min_hits, cap, seed, compiled, monkeypatch):
    if cap is not None:  # also run the numpy correction one drone per chunk
        monkeypatch.setattr(batched_module, "CHUNK_BYTES", 1)
    batched, refs, stats = run_parity(association, seed=seed, min_hits=min_hits, cap=cap, compiled=compiled)
    # The run exercised what it claims: idle drones, clutter, landmarks leaving view, fusion and growth.
    assert stats["inactive"] > 10 and stats["clutter"] > 50 and stats["left_view"] > 30
    assert stats["paired"] > 200 and stats["new"] > 10
    assert np.all(batched.step == [r.step for r in refs])
    if cap is not None:
        assert batched.diagnostics()["dropped_total"] > 0
        assert batched.landmark_count.max() == cap


def test_jcbb_falls_back_to_per_drone_filters():
    batched, refs, stats = run_parity("jcbb", seed=6, n=3, steps=25)
    assert not batched.diagnostics()["batched"]
    assert stats["paired"] > 50
    for i, ref in enumerate(refs):
        np.testing.assert_array_equal(batched.pose[i], ref.pose)


def test_full_map_drops_new_landmarks_and_counts_them():
    cfg = SlamConfig(association="known")
    poses = np.array([[0.0, 0.0, 0.0], [5.0, 1.0, 0.5]])
    batched = BatchedEkfSlam(cfg, poses, max_landmarks=4)
    full = EkfSlam(cfg, poses[0])
    other = EkfSlam(cfg, poses[1])
    rng = np.random.default_rng(7)
    r0, b0 = rng.uniform(2, 8, 7), rng.uniform(-1, 1, 7)
    ids0 = np.array([10, 11, -1, 12, 13, 14, 15])  # six landmarks and one clutter for drone 0
    r1, b1, ids1 = r0[:3], b0[:3], np.array([3, 4, 5])  # three for drone 1: its map is not full
    ranges, bearings, valid, ids = pad_scans([r0, r1], [b0, b1], [ids0, ids1])
    u = np.array([[1.0, 0.0, 0.1], [0.5, 0.2, 0.0]])
    batched.predict(u, DT_S)
    full.predict(u[0], DT_S)
    other.predict(u[1], DT_S)
    out = batched.update(ranges, bearings, valid, ids)
    ref = full.update(r0, b0, ids0)
    other.update(r1, b1, ids1)
    np.testing.assert_array_equal(out[0], [0, 1, -1, 2, 3, -1, -1])  # the first four, in detection order
    np.testing.assert_array_equal(ref, [0, 1, -1, 2, 3, 4, 5])
    d = batched.diagnostics()
    np.testing.assert_array_equal(d["landmark_count"], [4, 3])
    np.testing.assert_array_equal(d["dropped_landmarks"], [2, 0])
    assert d["dropped_total"] == 2
    # What was kept is what the unbounded filter holds for those landmarks; the other drone is untouched.
    np.testing.assert_allclose(batched.landmarks(0), full.landmarks[:4], atol=TOL)
    np.testing.assert_allclose(batched.covariance(0), full.P[:11, :11], atol=TOL * np.abs(full.P).max())
    np.testing.assert_allclose(batched.covariance(1), other.P, atol=TOL * np.abs(other.P).max())
    # Seen again: the four mapped ones are fused; the two dropped ids are dropped (and counted) again.
    batched.predict(u, DT_S)
    out = batched.update(ranges, bearings, valid, ids)
    np.testing.assert_array_equal(out[0], [0, 1, -1, 2, 3, -1, -1])
    np.testing.assert_array_equal(batched.diagnostics()["dropped_landmarks"], [4, 0])
    assert batched.diagnostics()["paired"][0] == 4
    # No slots at all: everything is dropped and counted, the pose still predicts.
    for association in ("known", "nn"):
        empty = BatchedEkfSlam(replace(cfg, association=association, min_hits=1), poses, max_landmarks=0)
        empty.predict(u, DT_S)
        assert np.all(empty.update(ranges, bearings, valid, ids) == -1)
        np.testing.assert_array_equal(
            empty.diagnostics()["dropped_landmarks"], [6, 3] if association == "known" else [7, 3]
        )
        np.testing.assert_array_equal(empty.landmark_count, [0, 0])


def test_predict_u_cov_default_is_config_q():
    cfg = SlamConfig()
    a, b = EkfSlam(cfg, np.zeros(3)), EkfSlam(cfg, np.zeros(3))
    a.predict(np.array([1.0, 0.2, 0.3]), 0.1)
    b.predict(np.array([1.0, 0.2, 0.3]), 0.1, u_cov=cfg.Q)
    np.testing.assert_array_equal(a.P, b.P)
    batched = BatchedEkfSlam(cfg, np.zeros((2, 3)))
    batched.predict(np.array([[1.0, 0.2, 0.3]] * 2), 0.1, u_cov=np.stack([cfg.Q, 4 * cfg.Q]))
    c = EkfSlam(cfg, np.zeros(3))
    c.predict(np.array([1.0, 0.2, 0.3]), 0.1, u_cov=4 * cfg.Q)
    np.testing.assert_allclose(batched.pose_cov, [a.P, c.P], rtol=0, atol=TOL * np.abs(c.P).max())
    assert not np.allclose(a.P, c.P)


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda s: BatchedEkfSlam(SlamConfig(), np.zeros((3, 2))), "start_poses"),
        (lambda s: BatchedEkfSlam(SlamConfig(), np.zeros((3, 3)), start_cov=np.eye(2)), "start_cov"),
        (lambda s: BatchedEkfSlam(SlamConfig(), np.zeros((3, 3)), max_landmarks=-1), "max_landmarks"),
        (lambda s: s.predict(np.zeros((2, 3)), 0.1), "u"),
        (lambda s: s.predict(np.zeros((3, 3)), float("nan")), "dt_s"),
        (lambda s: s.predict(np.zeros((3, 3)), 0.1, u_cov=np.eye(3)), "u_cov"),
        (lambda s: s.predict(np.zeros((3, 3)), 0.1, active=np.ones(2, bool)), "active"),
        (
            lambda s: s.update(np.ones((3, 4)), np.ones((3, 5)), np.ones((3, 4), bool), np.ones((3, 4), int)),
            "bearings",
        ),
        (
            lambda s: s.update(np.ones((3, 4)), np.ones((3, 4)), np.ones((3, 4)), np.ones((3, 4), int)),
            "valid",
        ),
        (lambda s: s.update(np.ones((3, 4)), np.ones((3, 4)), np.ones((3, 4), bool), np.ones((3, 4))), "ids"),
        (lambda s: s.update(np.ones((3, 4)), np.ones((3, 4)), np.ones((3, 4), bool)), "ids"),
        (lambda s: s.update(np.ones(4), np.ones(4), np.ones(4, bool), np.ones(4, int)), "ranges"),
        (lambda s: s.landmarks(3), "i"),
    ],
)
def test_bad_input_names_the_argument(call, field):
    slam = BatchedEkfSlam(SlamConfig(association="known"), np.zeros((3, 3)))
    with pytest.raises(ValueError, match=rf"^{field}: "):
        call(slam)


def _moves(rng, steps, cfg, world, true, vel):
    """Per step: ``(t, active, u, u_cov, (ranges, bearings, valid, ids))`` of a fleet driving at ``vel`` (``true``
    moved in place), 10 % of the drones inactive, a per-drone odometry covariance every other step."""
    n = len(true)
    for t in range(steps):
        active = rng.random(n) > 0.1
        u = vel + np.array([0.05, 0.05, 0.02]) * rng.standard_normal((n, 3))
        u_cov = np.einsum("n,ij->nij", rng.uniform(0.5, 2.0, n), cfg.Q) if t % 2 else None
        c, s = np.cos(true[:, 2]), np.sin(true[:, 2])
        true[:, 0] += DT_S * (c * vel[:, 0] - s * vel[:, 1])
        true[:, 1] += DT_S * (s * vel[:, 0] + c * vel[:, 1])
        true[:, 2] = wrap_angle(true[:, 2] + DT_S * vel[:, 2])
        yield t, active, u, u_cov, fleet_scans(rng, true, world, clutter=1.5)[:4]


@pytest.mark.parametrize(
    ("association", "min_hits", "cap"), [("nn", 3, None), ("nn", 2, 12), ("known", 3, 9)]
)
def test_compiled_equals_numpy_batched(association, min_hits, cap):
    """The compiled kernels against the numpy path, 20 drones: pairings, map, covariances, every counter.

    Both evaluate the same algebra in a different order (scalar loops and BLAS against stacked numpy
    products), so they agree to rounding: held to 1e-10 (a different pairing or a lost tentative landmark moves
    them by far more, and the pairings and counters must be equal).
    """
    rng = np.random.default_rng(11)
    n, steps = 20, 40
    cfg = SlamConfig(association=association, min_hits=min_hits)
    world = rng.uniform(-30, 30, (90, 2))
    true = np.column_stack([rng.uniform(-10, 10, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    vel = np.column_stack([rng.uniform(0.5, 2.5, n), rng.uniform(-0.3, 0.3, n), rng.uniform(-0.5, 0.5, n)])
    big = 10_000 if cap is None else cap
    fast = BatchedEkfSlam(cfg, true, max_landmarks=big, compiled=True)
    ref = BatchedEkfSlam(cfg, true, max_landmarks=big, compiled=False)
    tentative_seen = paired_total = 0
    for t, active, u, u_cov, (ranges, bearings, valid, ids) in _moves(rng, steps, cfg, world, true, vel):
        for slam in (fast, ref):
            slam.predict(u, DT_S, active=active, u_cov=u_cov)
        got = fast.update(ranges, bearings, valid, ids, active=active)
        want = ref.update(ranges, bearings, valid, ids, active=active)
        np.testing.assert_array_equal(got, want, err_msg=f"pairings, step {t}")
        df, dr = fast.diagnostics(), ref.diagnostics()
        for key in (
            "landmark_count",
            "dropped_landmarks",
            "tentative_count",
            "paired",
            "new_landmarks",
            "nis_dof",
        ):
            np.testing.assert_array_equal(df[key], dr[key], err_msg=f"{key}, step {t}")
        np.testing.assert_allclose(df["nis"], dr["nis"], rtol=1e-9, atol=1e-12)
        tentative_seen += int(dr["tentative_count"].sum())
        paired_total += int(dr["paired"].sum())
        np.testing.assert_array_equal(fast.step, ref.step)
        d = min(fast.mu.shape[1], ref.mu.shape[1])
        np.testing.assert_allclose(fast.mu[:, :d], ref.mu[:, :d], rtol=0, atol=1e-10)
        scale = np.abs(ref.P).max()
        np.testing.assert_allclose(fast.P[:, :d, :d], ref.P[:, :d, :d], rtol=0, atol=1e-10 * scale)
    assert np.abs(fast.mu[:, d:]).max(initial=0.0) == 0.0 and np.abs(ref.mu[:, d:]).max(initial=0.0) == 0.0
    d = ref.diagnostics()
    assert paired_total > 500 and d["landmark_count"].sum() > 60
    if association == "nn":
        assert tentative_seen > 0
    if cap is not None:
        assert d["dropped_total"] > 0


@pytest.mark.parametrize(
    ("association", "compiled"), [("nn", True), ("known", True), ("nn", False), ("jcbb", True)]
)
def test_predict_update_is_predict_then_update(association, compiled):
    """``predict_update`` (prediction and association in one compiled call) against ``predict`` then
    ``update``: the same pairings, map, covariances and counters, bit for bit (the same kernels, in turn)."""
    rng = np.random.default_rng(17)
    n, steps = 12, 30
    cfg = SlamConfig(association=association, min_hits=2)
    world = rng.uniform(-25, 25, (60, 2))
    true = np.column_stack([rng.uniform(-8, 8, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    vel = np.column_stack([rng.uniform(0.5, 2.5, n), rng.uniform(-0.3, 0.3, n), rng.uniform(-0.5, 0.5, n)])
    one = BatchedEkfSlam(cfg, true, max_landmarks=8, compiled=compiled)
    two = BatchedEkfSlam(cfg, true, max_landmarks=8, compiled=compiled)
    for t, active, u, u_cov, (ranges, bearings, valid, ids) in _moves(rng, steps, cfg, world, true, vel):
        got = one.predict_update(u, DT_S, ranges, bearings, valid, ids, active=active, u_cov=u_cov)
        two.predict(u, DT_S, active=active, u_cov=u_cov)
        want = two.update(ranges, bearings, valid, ids, active=active)
        np.testing.assert_array_equal(got, want, err_msg=f"pairings, step {t}")
        for key, a in one.diagnostics().items():
            np.testing.assert_array_equal(a, two.diagnostics()[key], err_msg=f"{key}, step {t}")
        np.testing.assert_array_equal(one.pose, two.pose)
        np.testing.assert_array_equal(one.pose_cov, two.pose_cov)
        for i in range(n):
            np.testing.assert_array_equal(one.covariance(i), two.covariance(i))
    assert one.landmark_count.sum() > n and one.diagnostics()["dropped_total"] > 0  # maps built, then full


def test_predict_update_checks_everything_before_it_changes_anything():
    slam = BatchedEkfSlam(SlamConfig(association="known"), np.zeros((3, 3)))
    before = slam.pose.copy(), slam.pose_cov.copy()
    with pytest.raises(ValueError, match=r"^bearings: "):
        slam.predict_update(np.ones((3, 3)), 0.1, np.ones((3, 4)), np.ones((3, 5)), np.ones((3, 4), bool),
                            np.ones((3, 4), int))  # fmt: skip
    with pytest.raises(ValueError, match=r"^ids: "):
        slam.predict_update(np.ones((3, 3)), 0.1, np.ones((3, 4)), np.ones((3, 4)), np.ones((3, 4), bool))
    np.testing.assert_array_equal(slam.pose, before[0])  # nothing predicted
    np.testing.assert_array_equal(slam.pose_cov, before[1])
