"""The optional progress shaping term (``RewardWeights.progress_per_m``) of the delivery env."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from swarm.env.delivery import DeliveryEnv
from swarm.env.rewards import RewardWeights

SMALL = Path(__file__).parent / "scenarios" / "small.toml"


def _fly(weights: RewardWeights, steps: int):
    """drone_0 (carrying the box) flies toward request 'a'; drone_1 holds. Returns rewards, xy of drone_0."""
    env = DeliveryEnv(str(SMALL), action_mode="waypoint", slam="none", reward_weights=weights)
    env.reset(seed=3)
    site = np.array(env.scenario.requests[0].position_m)
    rewards, xy = [], [env.true_states().xy[0]]
    for _ in range(steps):
        _, r, _, _, _ = env.step({"drone_0": np.array([site[0], site[1], 1.5, 0.0], dtype=np.float32)})
        rewards.append(r["drone_0"])
        xy.append(env.true_states().xy[0])
    return np.array(rewards), np.array(xy), site


@pytest.mark.parametrize("weight", [1.0, 2.5], ids=["w1", "w2.5"])
def test_progress_term_telescopes_to_distance_gained(weight):
    steps = 25
    plain, xy, site = _fly(RewardWeights(), steps)
    shaped, xy2, _ = _fly(RewardWeights(progress_per_m=weight), steps)
    np.testing.assert_allclose(xy, xy2)  # the shaping changes rewards only, never the flight
    dist = np.hypot(*(xy - site).T)
    # the first step only fixes the goal (no previous distance): progress counts from the end of step 1
    gained = dist[1] - dist[-1]
    assert gained > 1.0, "the drone should have come closer to the site"
    np.testing.assert_allclose(np.sum(shaped - plain), weight * gained, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(shaped[1:] - plain[1:], weight * (dist[1:-1] - dist[2:]), atol=1e-9)
    assert math.isclose(shaped[0], plain[0], abs_tol=1e-12)
