"""The env's compiled observation builder equals the numpy reference (swarm.env.observations)."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.env.observations import NavView, OpenRequests, build_observations
from swarm.env.spaces import ObservationLayout


def _inputs(n: int, seed: int, *, n_req: int = 7, n_obs: int = 3, n_stations: int = 2, radius_m: float = 9.0):
    rng = np.random.default_rng(seed)
    items = ("parcel", "medicine")
    layout = ObservationLayout(items=items, max_requests=4, max_neighbors=5)
    side = 4.0 * np.sqrt(n) + 5.0  # dense enough that many drones see several others
    pos = np.column_stack([rng.uniform(0, side, n), rng.uniform(0, side, n), rng.uniform(0, 30, n)])
    std = rng.uniform(0, 2, (n, 3))
    std[0, 1], std[-1, 2] = np.nan, np.inf
    nav = NavView(
        pose=np.column_stack([pos[:, :2], rng.uniform(-np.pi, np.pi, n)]), pose_std=std, altitude_m=pos[:, 2],
        velocity_m_s=rng.normal(0, 3, (n, 3)), roll_pitch=rng.normal(0, 0.1, (n, 2)), gyro=rng.normal(0, 1, (n, 3)),
        accel=rng.normal(0, 5, (n, 3)), landed=rng.random(n) < 0.3,
    )  # fmt: skip
    weights = np.array([1.0, 0.3])
    it = rng.integers(-2, 3, (n_req, 2)).astype(float)
    req = OpenRequests(
        rng.uniform(0, side, (n_req, 2)), it, np.clip(it, 0, None) @ weights, np.clip(-it, 0, None) @ weights
    )
    alive = rng.random(n) > 0.1
    bpos = pos + rng.normal(0, 0.3, pos.shape)  # what the others hear is their own estimate
    if n > 3:
        bpos[2] = bpos[3]  # two drones broadcast the same point: an exact tie
    return (
        layout, nav, rng.uniform(0, 1, n), rng.uniform(0, 1, n), rng.integers(0, 3, (n, 2)).astype(float),
        rng.random((n, n_req)) < 0.5, req, rng.uniform(0, side, (n_stations, 2)), bpos, rng.normal(0, 2, (n, 3)),
        alive, rng.uniform(0, side, (n_obs, 3)), rng.normal(0, 1, (n_obs, 3)), 0.37, radius_m, 6.0,
    )  # fmt: skip


@pytest.mark.parametrize(
    "n, kw",
    [
        (1, {}),
        (12, {}),
        (12, dict(n_req=0, n_obs=0, n_stations=0)),
        (40, dict(radius_m=np.inf)),
        (40, dict(radius_m=0.0)),
        (300, {}),  # above the pair-search limit: the reference uses its k-d tree
    ],
)
def test_compiled_observations_equal_the_numpy_reference(n, kw):
    args = _inputs(n, n + 3, **kw)
    with np.errstate(over="ignore"):  # the infinite standard deviation: float32's inf, in both
        ref = build_observations(*args, compiled=False)
    got = build_observations(*args)
    assert got.dtype == np.float32 and got.shape == ref.shape == (n, args[0].size)
    np.testing.assert_array_equal(got, ref)
    if n >= 12 and kw.get("radius_m", 9.0) > 0 and kw.get("n_req", 7):
        layout = args[0]
        nb = got[:, -6 * layout.max_neighbors :].reshape(n, layout.max_neighbors, 6)
        assert nb[..., 5].sum() > n  # the neighbour slots are exercised
