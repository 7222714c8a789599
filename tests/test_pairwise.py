"""The env's pair searches: testing every pair (small fleets) gives what the k-d tree gives (large fleets)."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.env import observations, safety


def _fleet(n: int, seed: int):
    rng = np.random.default_rng(seed)
    # a dense block (many pairs in reach), some drones on the ground, one dead, one at another's broadcast spot
    pos = np.column_stack([rng.uniform(0, 12, n), rng.uniform(0, 12, n), rng.uniform(0.0, 3.0, n)])
    pos[: n // 5, 2] = 0.1
    vel = rng.normal(0, 2, (n, 3))
    alive = np.ones(n, dtype=bool)
    alive[3] = False
    return pos, vel, alive


@pytest.mark.parametrize("n", [5, 17, 60])
def test_neighbours_by_every_pair_equal_the_tree(monkeypatch, n):
    pos, vel, alive = _fleet(n, n)
    me = pos + np.random.default_rng(1).normal(0, 0.05, pos.shape)  # own estimate vs what was broadcast
    obstacles, obstacle_v = np.array([[5.0, 5.0, 1.0], [9.0, 2.0, 2.0]]), np.array([[1.0, 0.0, 0.0]] * 2)
    args = (6, me, pos, vel, alive, obstacles, obstacle_v, 4.0, 3.0)
    pairs = observations.neighbours(*args)
    monkeypatch.setattr(observations, "BRUTE_FORCE_MAX", 0)
    tree = observations.neighbours(*args)
    np.testing.assert_allclose(pairs, tree, rtol=0, atol=1e-12)
    assert pairs[..., 5].sum() >= 3  # drones do see neighbours and obstacles
    seen = (me[:, None, :] + pairs[..., :3])[pairs[..., 5] > 0]  # where the neighbours are
    assert not np.isclose(seen, pos[3], atol=1e-9).all(axis=1).any()  # a dead drone is seen by nobody


@pytest.mark.parametrize("n", [5, 17, 60, 120])
def test_collisions_by_every_pair_equal_the_tree(monkeypatch, n):
    pos, _, alive = _fleet(n, 10 + n)
    pos[1] = pos[0] + [0.3, 0.0, 0.05]  # a collision for sure
    pos[0, 2] = pos[1, 2] = 2.0
    pairs = safety.collisions(pos, alive)
    monkeypatch.setattr(safety, "BRUTE_FORCE_MAX", 0)
    tree = safety.collisions(pos, alive)
    np.testing.assert_array_equal(pairs, tree)
    assert pairs[0] and pairs[1] and not pairs[3]
