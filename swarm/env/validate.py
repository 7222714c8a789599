"""Checks of what users hand the env: actions and constructor arguments (one-line messages naming them)."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from swarm.errors import SwarmInputError


def check_actions(
    actions: Mapping[str, object] | None,
    agents: list[str],
    possible_agents: list[str],
    low: np.ndarray,
    high: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4) actions in ``possible_agents`` order (NaN rows where an agent gave none) and (N,) clip counts.

    Finite out-of-range values are clipped and counted; a wrong shape, a non-finite value or an agent that is
    not live raises ``ValueError`` naming the agent.
    """
    n, dim = len(possible_agents), len(low)
    out = np.full((n, dim), np.nan)
    clipped = np.zeros(n, dtype=int)
    if actions is None:
        return out, clipped
    if not isinstance(actions, Mapping):
        raise ValueError(
            f"actions must be a dict from agent name to an array of shape ({dim},), got {type(actions).__name__}"
        )
    index = {a: i for i, a in enumerate(possible_agents)}
    live = set(agents)
    for agent, value in actions.items():
        if agent not in live:
            what = "is done (terminated or truncated)" if agent in index else "is not an agent of this env"
            raise ValueError(f"action for {agent!r}: the agent {what}; send actions for env.agents only")
        try:
            a = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(
                f"action for {agent}: not numeric ({type(value).__name__}); give an array of shape ({dim},)"
            ) from None
        if a.shape != (dim,):
            raise ValueError(f"action for {agent} must have shape ({dim},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(
                f"action for {agent} contains NaN or infinity: {a.tolist()}; give finite numbers within the action space"
            )
        c = np.clip(a, low, high)
        clipped[index[agent]] = int(np.count_nonzero(c != a))
        out[index[agent]] = c
    return out, clipped


def _int(name: str, value, minimum: int, allow_none: bool = False, what: str = "") -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise SwarmInputError(name, f"{value!r} is not a whole number", f"give an integer >= {minimum}")
    if value < minimum:
        raise SwarmInputError(
            name, f"{value} is {what or f'below {minimum}'}", f"give an integer >= {minimum}"
        )


def _choice(name: str, value, allowed) -> None:
    if value not in allowed:
        raise SwarmInputError(
            name, f"unknown value {value!r}", f"use one of {', '.join(repr(a) for a in allowed)}"
        )


def check_env_args(*, action_modes, physics_paths, **kw) -> None:
    """Raise :class:`SwarmInputError` naming the first bad constructor argument."""
    _choice("action_mode", kw["action_mode"], action_modes)
    _choice("render_mode", kw["render_mode"], (None, "human", "rgb_array"))
    _choice("velocity_frame", kw["velocity_frame"], ("world", "body"))
    _choice("slam", kw["slam"], ("ekf", "isam2", "none"))
    _choice("association", kw["association"], ("known", "nn", "jcbb"))
    _choice("controller_feedback", kw["controller_feedback"], ("estimate", "truth"))
    _choice("physics", kw["physics"], physics_paths)
    _int("num_drones", kw["num_drones"], 1, allow_none=True, what="not a fleet size")
    _int("max_visible_requests", kw["max_visible_requests"], 0)
    _int("max_neighbors", kw["max_neighbors"], 0)
    d = kw["max_duration_s"]
    if d is not None and not (isinstance(d, (int, float)) and math.isfinite(d) and d > 0):
        raise SwarmInputError("max_duration_s", f"{d!r} is not a duration", "give finite seconds > 0")
    r = kw["random_requests_per_min"]
    if not (isinstance(r, (int, float)) and math.isfinite(r) and r >= 0):
        raise SwarmInputError(
            "random_requests_per_min", f"{r!r} is not a rate", "give a finite rate >= 0 per minute"
        )
