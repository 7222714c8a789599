"""Uniformly random actions from each agent's action space (seeded): the baseline policy."""

from __future__ import annotations

import numpy as np


class RandomPolicy:
    """Uniformly random actions from each agent's action space (seeded)."""

    def __init__(self, env, seed: int | None = None) -> None:
        self.env = env
        for k, agent in enumerate(env.possible_agents):
            env.action_space(agent).seed(None if seed is None else seed + k)
        self.loading_orders: dict[str, dict[str, int]] = {}

    def actions(self, observations=None, broadcast=None) -> dict[str, np.ndarray]:
        return {a: self.env.action_space(a).sample() for a in self.env.agents}
