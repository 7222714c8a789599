"""The perception stage's compiled glue equals its numpy formulas (swarm.env.perception_kernels)."""

from __future__ import annotations

import math

import numpy as np

from swarm.agents.estimation.rotations import rpy_to_quat
from swarm.env import perception_kernels as pk
from swarm.geometry import wrap_angle


def test_nearest_detections_take_the_nearest_valid_columns_in_order():
    rng = np.random.default_rng(5)
    n, K, k = 30, 20, 8
    valid = rng.random((n, K)) < 0.6
    valid[0] = False  # a drone that sees nothing
    valid[1, :3] = True
    r = rng.uniform(1.0, 40.0, (n, K))
    r[rng.random((n, K)) < 0.1] = np.nan  # beyond the depth: counts as 1 km
    ids = rng.integers(-1, 50, (n, K))
    az, el = rng.uniform(-1, 1, (n, K)), rng.uniform(-0.5, 0.5, (n, K))
    alive = rng.random(n) < 0.9
    lms = rng.uniform(0, 100, (50, 3))
    ok, pts, rr, a, e, sig = pk.nearest_detections(valid, ids, r, az, el, alive, lms, k, 0.002)
    key = np.where(valid, np.nan_to_num(r, nan=1e3), np.inf)
    sel = np.argsort(key, axis=1, kind="stable")[:, :k]  # ties (1 km, inf) by column
    rows = np.arange(n)[:, None]
    np.testing.assert_array_equal(ok, valid[rows, sel] & alive[:, None])
    np.testing.assert_array_equal(pts, lms[np.maximum(ids[rows, sel], 0)])
    np.testing.assert_array_equal(rr, r[rows, sel])
    np.testing.assert_array_equal(a, az[rows, sel])
    np.testing.assert_array_equal(e, el[rows, sel])
    np.testing.assert_array_equal(sig, np.nan_to_num(0.002 * r[rows, sel] * r[rows, sel], nan=1.0))
    assert not ok[0].any() and ok[1:].any()


def test_slam_odometry_and_planar_pose_equal_the_numpy_formulas():
    rng = np.random.default_rng(8)
    n = 25
    pos = rng.uniform(-50, 50, (n, 3))
    rpy = np.column_stack([rng.normal(0, 0.1, n), rng.normal(0, 0.1, n), rng.uniform(-math.pi, math.pi, n)])
    quat = np.ascontiguousarray(rpy_to_quat(rpy))
    anchor = np.column_stack([pos[:, :2] + rng.normal(0, 2, (n, 2)), rng.uniform(-math.pi, math.pi, n)])
    odo = rng.normal(0, 1, (n, 3, 3))
    floor = np.array([0.05, 0.05, 0.01]) ** 2
    dt = 0.1
    u, u_cov = np.empty((n, 3)), np.empty((n, 3, 3))
    pk.slam_odometry(pos, quat, anchor, odo, dt, floor, u, u_cov)
    pose = np.empty((n, 3))
    pk.planar_pose(pos, quat, pose)
    np.testing.assert_allclose(pose[:, 2], rpy[:, 2], atol=1e-12)
    np.testing.assert_array_equal(pose[:, :2], pos[:, :2])
    d = pose[:, :2] - anchor[:, :2]
    c, s = np.cos(anchor[:, 2]), np.sin(anchor[:, 2])
    want = (
        np.column_stack(
            [c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], wrap_angle(pose[:, 2] - anchor[:, 2])]
        )
        / dt
    )
    np.testing.assert_allclose(u, want, rtol=1e-15, atol=1e-12)
    np.testing.assert_allclose(u_cov, odo / dt + np.diag(floor), rtol=1e-15, atol=1e-15)
    assert (np.abs(u[:, 2] * dt) <= math.pi).all()
