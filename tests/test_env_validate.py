"""swarm.env.validate: the env's action dict and constructor arguments give one line naming the agent/argument."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.env.validate import check_actions, check_env_args
from swarm.errors import SwarmInputError

AGENTS = ["drone_0", "drone_1", "drone_2"]
LOW = np.array([0.0, 0.0, 0.0, -math.pi])
HIGH = np.array([80.0, 80.0, 30.0, math.pi])


def test_in_range_actions_pass_through_and_missing_agents_are_marked():
    acts, clipped, given = check_actions(
        {"drone_0": [1.0, 2.0, 3.0, 0.5], "drone_2": np.array([4.0, 5.0, 6.0, -0.5], dtype=np.float32)},
        AGENTS, AGENTS, LOW, HIGH,
    )  # fmt: skip
    assert acts.shape == (3, 4) and acts.dtype == np.float64
    np.testing.assert_allclose(acts[0], [1, 2, 3, 0.5])
    np.testing.assert_allclose(acts[2], [4, 5, 6, -0.5], rtol=1e-6)
    assert clipped.tolist() == [0, 0, 0] and given.tolist() == [True, False, True]


def test_finite_out_of_range_values_are_clipped_and_counted():
    acts, clipped, _ = check_actions({"drone_1": [-5.0, 100.0, 10.0, 4.0]}, AGENTS, AGENTS, LOW, HIGH)
    np.testing.assert_allclose(acts[1], [0.0, 80.0, 10.0, math.pi])
    assert clipped.tolist() == [0, 3, 0]


@pytest.mark.parametrize(
    ("action", "words"),
    [
        (np.zeros((2, 2)), "has shape (2, 2), the action space is (4,)"),  # no silent flattening
        ([1.0, 2.0, 3.0], "has shape (3,)"),
        ([[1.0, 2.0, 3.0, 0.0]], "has shape (1, 4)"),
        (3.0, "has shape ()"),
        ([1.0, float("nan"), 3.0, 0.0], "has NaN values at [1]"),
        ([1.0, 2.0, float("inf"), 0.0], "has infinite values at [2]"),
        ([1.0, 2.0, 3.0, -float("inf")], "has infinite values at [3]"),
        (["a", "b", "c", "d"], "is not numeric"),
        ([1.0, [2.0], 3.0, 0.0], "is not numeric"),
        (None, "has shape ()"),
    ],
)
def test_bad_actions_name_the_agent_and_the_problem(action, words):
    with pytest.raises(SwarmInputError) as info:
        check_actions({"drone_1": action}, AGENTS, AGENTS, LOW, HIGH)
    msg = str(info.value)
    assert msg.startswith("actions['drone_1']: ") and words in msg and "\n" not in msg
    assert isinstance(info.value, ValueError)


def test_unknown_agent_is_an_error_with_a_suggestion():
    with pytest.raises(
        SwarmInputError, match=r"actions\['drone_7'\]: no such agent; did you mean 'drone_\d'"
    ):
        check_actions({"drone_7": [1, 2, 3, 0]}, AGENTS, AGENTS, LOW, HIGH)
    with pytest.raises(SwarmInputError, match=r"actions\['pilot'\]: no such agent; the agents are drone_0"):
        check_actions({"pilot": [1, 2, 3, 0]}, AGENTS, AGENTS, LOW, HIGH)


def test_actions_of_agents_that_are_done_are_ignored():
    acts, clipped, given = check_actions(
        {"drone_0": [1, 2, 3, 0], "drone_1": [float("nan")] * 4}, ["drone_0"], AGENTS, LOW, HIGH
    )
    assert given.tolist() == [True, False, False] and not acts[1].any() and clipped.sum() == 0


def test_a_list_instead_of_a_dict_is_named():
    with pytest.raises(SwarmInputError, match=r"^actions: expected a dict agent -> action, got list"):
        check_actions([[1, 2, 3, 0]] * 3, AGENTS, AGENTS, LOW, HIGH)


@pytest.mark.parametrize(
    ("kwargs", "start"),
    [
        ({"num_drones": "3"}, "num_drones: expected an integer, got '3' (str)"),
        ({"num_drones": 0}, "num_drones: 0 is out of range"),
        ({"num_drones": 2.0}, "num_drones: expected an integer"),
        ({"num_drones": True}, "num_drones: expected an integer"),
        ({"max_visible_requests": -1}, "max_visible_requests: -1 is out of range"),
        ({"max_neighbors": 1.5}, "max_neighbors: expected an integer"),
        ({"threads": -1}, "threads: -1 is out of range"),
        ({"threads": 10_000}, "threads: 10000 is out of range"),
        ({"threads": 2.0}, "threads: expected an integer"),
        ({"random_requests_per_min": float("inf")}, "random_requests_per_min: inf is not finite"),
        ({"random_requests_per_min": float("nan")}, "random_requests_per_min: nan is not finite"),
        ({"random_requests_per_min": -1.0}, "random_requests_per_min: -1 is out of range"),
        ({"random_requests_per_min": "2"}, "random_requests_per_min: expected a number"),
        ({"max_duration_s": float("inf")}, "max_duration_s: inf is not finite"),
        ({"max_duration_s": 0}, "max_duration_s: 0 is out of range"),
        ({"action_mode": "teleport"}, "action_mode: unknown value 'teleport'"),
        ({"action_mode": ["waypoint"]}, "action_mode: unknown value ['waypoint']"),
        ({"render_mode": "ascii"}, "render_mode: unknown value"),
        ({"observe_truth": "yes"}, "observe_truth: expected true or false"),
        ({"camera": 1}, "camera: expected true or false"),
        ({"reward_weights": {"delivery": 1.0}}, "reward_weights: expected a RewardWeights"),
        ({"scenario": 42}, "scenario: expected a Scenario, a path or None"),
        ({"num_drone": 3}, "num_drone: unknown DeliveryEnv argument; did you mean 'num_drones'?"),
    ],
)
def test_constructor_arguments_are_named(kwargs, start):
    with pytest.raises(SwarmInputError) as info:
        check_env_args(**kwargs)
    assert str(info.value).startswith(start) and "\n" not in str(info.value)


def test_good_constructor_arguments_are_normalised():
    out = check_env_args(
        num_drones=np.int64(5), max_duration_s=30, random_requests_per_min=0, max_visible_requests=np.int32(3),
        camera=None, record=np.bool_(True), action_mode="velocity", scenario=None,
    )  # fmt: skip
    assert out == {
        "num_drones": 5, "max_duration_s": 30.0, "random_requests_per_min": 0.0, "max_visible_requests": 3,
        "camera": None, "record": True, "action_mode": "velocity", "scenario": None,
    }  # fmt: skip
    assert type(out["num_drones"]) is int and type(out["max_duration_s"]) is float


def test_the_batched_check_equals_the_per_agent_reference_on_random_dicts():
    from swarm.env import validate

    rng = np.random.default_rng(5)
    agents = [f"drone_{i}" for i in range(12)]
    for _ in range(50):
        live = [a for a in agents if rng.random() < 0.8]
        given_agents = [a for a in agents if rng.random() < 0.7]
        actions = {}
        for a in given_agents:
            v = rng.uniform(-10.0, 100.0, size=4)
            actions[a] = v.tolist() if rng.random() < 0.5 else v.astype(np.float32)
        index = {a: i for i, a in enumerate(agents)}
        outs = []
        for batched in (True, False):
            acts, clipped, given = np.zeros((12, 4)), np.zeros(12, dtype=int), np.zeros(12, dtype=bool)
            if batched:
                assert validate._check_actions_batched(
                    actions, index, set(live), LOW, HIGH, acts, clipped, given
                )
            else:
                validate._check_actions_each(
                    actions, index, set(live), agents, LOW, HIGH, acts, clipped, given
                )
            outs.append((acts, clipped, given))
        for x, y in zip(*outs, strict=True):
            np.testing.assert_array_equal(x, y)


def test_an_unknown_agent_name_in_an_env_call_is_one_line_with_a_suggestion():
    from swarm.env.delivery import DeliveryEnv

    env = DeliveryEnv("tests/scenarios/small.toml", slam="none", physics="fast")
    env.reset(seed=0)
    with pytest.raises(SwarmInputError, match=r"^agent: no such agent 'drone_7'; did you mean 'drone_\d'\?$"):
        env.set_loading_order("drone_7", {"box": 1})
    env.set_loading_order("drone_1", {"box": 1})
    assert env.status.loading_order[1] == {"box": 1}
