"""Checks of what a user hands the delivery env: the action dict of every step and the constructor arguments.

Pure functions, no env state: :func:`check_actions` turns a PettingZoo action dict into one ``(N, 4)`` array
(clipping only finite out-of-range values, and counting them), and :func:`check_env_args` validates and
normalises the keyword arguments of :class:`~swarm.env.delivery.DeliveryEnv`. Every problem is one
:class:`~swarm.errors.SwarmInputError` line (a ``ValueError``) naming the agent or the argument.
"""

from __future__ import annotations

import difflib
import math
import numbers
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from swarm.errors import SwarmInputError

#: Bounds of the constructor arguments (the scenario's own limits are in :mod:`swarm.scenario`).
MAX_DRONES = 100_000
MAX_DURATION_S = 86_400.0
MAX_REQUESTS_PER_MIN = 10_000.0
MAX_SLOTS = 1_000

CHOICES: dict[str, tuple[Any, ...]] = {
    "action_mode": ("rotor", "attitude", "velocity", "waypoint"),
    "render_mode": (None, "human", "rgb_array"),
    "velocity_frame": ("world", "body"),
    "slam": ("ekf", "isam2", "none"),
    "association": ("known", "nn", "jcbb"),
    "controller_feedback": ("estimate", "truth"),
    "physics": ("drake", "fast"),
}
FLAGS = ("observe_truth", "record")
ENV_ARGS = (
    "scenario", "num_drones", "action_mode", "render_mode", "max_duration_s", "velocity_frame", "observe_truth",
    "slam", "association", "controller_feedback", "camera", "random_requests_per_min", "reward_weights",
    "max_visible_requests", "max_neighbors", "record", "physics", "threads",
)  # fmt: skip


def _agent_list(names: Sequence[str], limit: int = 4) -> str:
    names = list(names)
    return ", ".join(names) if len(names) <= limit else f"{names[0]} .. {names[-1]}"


def check_actions(
    actions: Mapping[str, Any],
    agents: Sequence[str],
    possible_agents: Sequence[str],
    low: np.ndarray,
    high: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate one step's action dict and return ``(acts, clipped, given)``.

    Args:
        actions: Agent name -> action (anything ``numpy.asarray`` turns into ``low.shape`` numbers).
        agents: The live agents (actions of agents that are done are ignored, as PettingZoo wrappers send them).
        possible_agents: Every agent, in row order of the result.
        low: Lower bounds of the action box, shape ``(D,)``.
        high: Upper bounds, shape ``(D,)``.

    Returns:
        ``acts`` (N, D) float64: each given action with its finite out-of-range components clipped to
        ``[low, high]`` (rows of agents without an action are 0; fill them with the default action);
        ``clipped`` (N,) int: how many components of each agent's action were clipped;
        ``given`` (N,) bool: which live agents gave an action.

    Raises:
        SwarmInputError: (a ValueError) ``actions`` not a mapping, an agent not in ``possible_agents``, an
            action that is not numeric, of the wrong shape (no silent flattening: ``(2, 2)`` is not ``(4,)``),
            or with NaN or infinite components. The message names the agent and the problem.
    """
    low = np.asarray(low, dtype=np.float64)
    high = np.asarray(high, dtype=np.float64)
    shape = low.shape
    n = len(possible_agents)
    acts = np.zeros((n,) + shape, dtype=np.float64)
    clipped = np.zeros(n, dtype=int)
    given = np.zeros(n, dtype=bool)
    if not isinstance(actions, Mapping):
        raise SwarmInputError("actions", f"expected a dict agent -> action, got {type(actions).__name__}",
                              f"pass {{agent: action}} for the agents {_agent_list(agents)}")  # fmt: skip
    index = {a: i for i, a in enumerate(possible_agents)}
    live = set(agents)
    if not _check_actions_batched(actions, index, live, low, high, acts, clipped, given):
        _check_actions_each(actions, index, live, possible_agents, low, high, acts, clipped, given)
    return acts, clipped, given


def agent_row(rows: Mapping[str, int], agent: Any, field: str = "agent") -> int:
    """Row of ``agent`` in ``rows`` (agent name -> row), or one line naming the unknown agent."""
    try:
        return rows[agent]
    except (KeyError, TypeError):
        close = difflib.get_close_matches(str(agent), [str(a) for a in rows], n=1)
        hint = f"did you mean {close[0]!r}?" if close else f"the agents are {_agent_list(list(rows))}"
        raise SwarmInputError(field, f"no such agent {agent!r}", hint) from None


def _check_actions_each(actions, index, live, possible_agents, low, high, acts, clipped, given) -> None:
    """The reference: agent by agent, raising on the first bad one (see :func:`check_actions`)."""
    shape = low.shape
    for agent, action in actions.items():
        if agent not in index:
            close = difflib.get_close_matches(str(agent), [str(a) for a in possible_agents], n=1)
            hint = (
                f"did you mean {close[0]!r}?" if close else f"the agents are {_agent_list(possible_agents)}"
            )
            raise SwarmInputError(f"actions[{agent!r}]", "no such agent", hint)
        if agent not in live:
            continue
        where = f"actions[{agent!r}]"
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise SwarmInputError(where, f"is not numeric: {_short(action)}",
                                  f"give {shape[0] if len(shape) == 1 else shape} numbers") from None  # fmt: skip
        if a.shape != shape:
            raise SwarmInputError(where, f"has shape {a.shape}, the action space is {shape}",
                                  f"give an array of shape {shape}")  # fmt: skip
        bad = ~np.isfinite(a)
        if bad.any():
            kind = "NaN" if np.isnan(a).any() else "infinite"
            raise SwarmInputError(where, f"has {kind} values at {np.flatnonzero(bad).tolist()}: {a.tolist()}",
                                  "give finite numbers within the action space")  # fmt: skip
        c = np.clip(a, low, high)
        i = index[agent]
        clipped[i] = int(np.count_nonzero(c != a))
        acts[i] = c
        given[i] = True


def _check_actions_batched(actions, index, live, low, high, acts, clipped, given) -> bool:
    """The common case in one vectorised pass: every agent known, every live action finite and of the right
    shape. Fills ``acts``/``clipped``/``given`` and returns True; False (nothing written) sends the caller to
    the per-agent loop, which names the first offending agent."""
    rows, values = [], []
    for agent, action in actions.items():
        i = index.get(agent)
        if i is None:
            return False
        if agent in live:
            rows.append(i)
            values.append(action)
    if not rows:
        return True
    try:
        a = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):  # ragged or non-numeric: the loop says which agent
        return False
    if a.shape != (len(rows),) + low.shape or not np.isfinite(a).all():
        return False
    c = np.clip(a, low, high)
    rows_i = np.asarray(rows)
    acts[rows_i] = c
    clipped[rows_i] = np.count_nonzero((c != a).reshape(len(rows), -1), axis=1)
    given[rows_i] = True
    return True


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool | np.bool_)


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def _int_arg(name: str, value: Any, lo: int, hi: int) -> int:
    if not _is_int(value):
        raise SwarmInputError(name, f"expected an integer, got {_short(value)} ({type(value).__name__})",
                              f"give an integer {lo}..{hi}")  # fmt: skip
    if not lo <= int(value) <= hi:
        raise SwarmInputError(name, f"{int(value)} is out of range", f"give an integer {lo}..{hi}")
    return int(value)


def _real_arg(name: str, value: Any, lo: float, hi: float, *, lo_open: bool = False) -> float:
    if not _is_real(value):
        raise SwarmInputError(name, f"expected a number, got {_short(value)} ({type(value).__name__})",
                              "give a finite number")  # fmt: skip
    v = float(value)
    if not math.isfinite(v):
        raise SwarmInputError(name, f"{v} is not finite", "give a finite number")
    if (v <= lo if lo_open else v < lo) or v > hi:
        raise SwarmInputError(name, f"{v:g} is out of range",
                              f"give a number {'>' if lo_open else '>='} {lo:g} and <= {hi:g}")  # fmt: skip
    return v


def check_env_args(**kwargs: Any) -> dict[str, Any]:
    """Validate :class:`~swarm.env.delivery.DeliveryEnv` keyword arguments; return them normalised.

    Only the arguments given are checked and returned (numpy integers become ``int``, numbers ``float``).

    Raises:
        SwarmInputError: naming the argument: an unknown argument, ``num_drones`` that is not an integer
            1..100 000 (``"3"`` is refused, not parsed), ``max_duration_s`` not in (0, 86 400] s,
            ``random_requests_per_min`` not a finite rate in [0, 10 000], ``max_visible_requests`` or
            ``max_neighbors`` not an integer 0..1000, ``threads`` not an integer 0..numba's thread count
            (:func:`swarm.jit.max_threads`), a choice outside its values, a flag that is not a bool,
            ``camera`` not ``None`` or a bool, ``reward_weights`` not a ``RewardWeights``, ``scenario`` not
            ``None``, a path or a ``Scenario``.
    """
    out: dict[str, Any] = {}
    for name, value in kwargs.items():
        if name not in ENV_ARGS:
            close = difflib.get_close_matches(name, ENV_ARGS, n=1)
            raise SwarmInputError(name, "unknown DeliveryEnv argument",
                                  f"did you mean {close[0]!r}?" if close else f"use one of {', '.join(ENV_ARGS)}")  # fmt: skip
        if name == "num_drones":
            out[name] = None if value is None else _int_arg(name, value, 1, MAX_DRONES)
        elif name == "max_duration_s":
            out[name] = None if value is None else _real_arg(name, value, 0.0, MAX_DURATION_S, lo_open=True)
        elif name == "random_requests_per_min":
            out[name] = _real_arg(name, value, 0.0, MAX_REQUESTS_PER_MIN)
        elif name in ("max_visible_requests", "max_neighbors"):
            out[name] = _int_arg(name, value, 0, MAX_SLOTS)
        elif name == "threads":
            from swarm.jit import max_threads

            out[name] = _int_arg(name, value, 0, max_threads())
        elif name in CHOICES:
            allowed = CHOICES[name]
            if not (value is None or isinstance(value, str)) or value not in allowed:
                raise SwarmInputError(name, f"unknown value {_short(value)}",
                                      f"use one of {', '.join(repr(a) for a in allowed)}")  # fmt: skip
            out[name] = value
        elif name in FLAGS or name == "camera":
            if not isinstance(value, bool | np.bool_) and not (name == "camera" and value is None):
                raise SwarmInputError(name, f"expected true or false, got {_short(value)}",
                                      "give True or False" + (" (or None: the scenario's)" if name == "camera" else ""))  # fmt: skip
            out[name] = None if value is None else bool(value)
        elif name == "reward_weights":
            from swarm.env.rewards import RewardWeights

            if value is not None and not isinstance(value, RewardWeights):
                raise SwarmInputError(name, f"expected a RewardWeights, got {type(value).__name__}",
                                      "pass swarm.env.rewards.RewardWeights(...) or None")  # fmt: skip
            out[name] = value
        elif name == "scenario":
            from swarm.scenario import Scenario

            if value is not None and not isinstance(value, str | os.PathLike | Scenario):
                raise SwarmInputError(name, f"expected a Scenario, a path or None, got {type(value).__name__}",
                                      "pass Scenario.from_file(...), a .toml path, or None for the default")  # fmt: skip
            out[name] = value
    return out
