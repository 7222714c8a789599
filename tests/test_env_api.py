"""PettingZoo conformance of ``delivery_v0`` for every action mode, rendering, pickling, input errors."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, render_test

from swarm import delivery_v0
from swarm.env.actions import ACTION_MODES

SMALL = Path(__file__).parent / "scenarios" / "small.toml"


@pytest.mark.parametrize("mode", ACTION_MODES, ids=ACTION_MODES)
def test_parallel_api(mode):
    env = delivery_v0.parallel_env(scenario=SMALL, action_mode=mode)
    parallel_api_test(env, num_cycles=25)


@pytest.mark.parametrize("mode", ["velocity", "rotor"], ids=["velocity", "rotor"])
def test_parallel_seed(mode):
    parallel_seed_test(
        lambda: delivery_v0.parallel_env(scenario=SMALL, action_mode=mode, max_duration_s=1.5), num_cycles=15
    )


@pytest.mark.parametrize("mode", ["waypoint", "attitude"], ids=["waypoint", "attitude"])
def test_aec_api(mode):
    api_test(delivery_v0.env(scenario=SMALL, action_mode=mode, max_duration_s=1.0), num_cycles=15)


def test_render_rgb_array():
    env = delivery_v0.parallel_env(scenario=SMALL, render_mode="rgb_array")
    env.reset(seed=1)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 5  # buildings, stations and drones are drawn, not a blank frame
    # every render mode (human starts a meshcat server on localhost and returns None)
    render_test(
        lambda render_mode=None: delivery_v0.raw_env(
            scenario=SMALL, render_mode=render_mode, max_duration_s=1.0
        )
    )


def test_env_pickles_to_an_equivalent_env():
    env = delivery_v0.parallel_env(scenario=SMALL, action_mode="velocity", max_duration_s=1.0)
    env.reset(seed=3)
    clone = pickle.loads(pickle.dumps(env))
    obs_a, _ = env.reset(seed=5)
    obs_b, _ = clone.reset(seed=5)
    for agent in env.possible_agents:
        np.testing.assert_array_equal(obs_a[agent], obs_b[agent])
    act = {a: np.array([1.0, 0.0, 0.5, 0.0], dtype=np.float32) for a in env.agents}
    out_a, out_b = env.step(act), clone.step(act)
    for agent in env.possible_agents:
        np.testing.assert_array_equal(out_a[0][agent], out_b[0][agent])
        assert out_a[1][agent] == out_b[1][agent]


def test_nan_action_raises_and_out_of_range_is_clipped_and_counted():
    env = delivery_v0.parallel_env(scenario=SMALL, action_mode="velocity", max_duration_s=1.0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions\['drone_0'\]: has NaN values"):
        env.step(
            {"drone_0": np.array([np.nan, 0, 0, 0], dtype=np.float32), "drone_1": np.zeros(4, np.float32)}
        )
    _, _, _, _, infos = env.step(
        {"drone_0": np.array([99, 0, -99, 0], dtype=np.float32), "drone_1": np.zeros(4, np.float32)}
    )
    assert infos["drone_0"]["clipped_actions"] == 2 and infos["drone_1"]["clipped_actions"] == 0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"action_mode": "joystick"}, "action_mode: unknown value 'joystick'"),
        ({"num_drones": 0}, "num_drones: 0 is out of range; give an integer 1..100000"),
        ({"max_duration_s": -1.0}, "max_duration_s: -1 is out of range; give a number > 0"),
        ({"slam": "orb"}, "slam: unknown value 'orb'"),
    ],
    ids=["action-mode", "num-drones", "duration", "slam"],
)
def test_bad_arguments_name_the_field(kwargs, message):
    from swarm.errors import SwarmInputError

    with pytest.raises(SwarmInputError) as info:
        delivery_v0.parallel_env(scenario=SMALL, **kwargs)
    assert str(info.value).startswith(message)


def test_observations_exclude_truth_unless_asked():
    env = delivery_v0.parallel_env(scenario=SMALL, action_mode="velocity", max_duration_s=2.0)
    truth_env = delivery_v0.parallel_env(
        scenario=SMALL, action_mode="velocity", max_duration_s=2.0, observe_truth=True
    )
    obs, _ = env.reset(seed=2)
    tobs, _ = truth_env.reset(seed=2)
    act = {a: np.array([1.0, 0.5, 0.8, 0.0], dtype=np.float32) for a in env.agents}
    for _ in range(10):
        obs, *_ = env.step(act)
        tobs, *_ = truth_env.step(act)
    states = truth_env.true_states().array
    names = env.layout.names()
    ix, iz = names.index("x_est_m"), names.index("altitude_m")
    assert tobs["drone_0"][ix] == pytest.approx(states[0, 0], abs=1e-5)
    assert tobs["drone_0"][iz] == pytest.approx(states[0, 2], abs=1e-5)
    # the estimate differs from the truth by the navigation error, and the barometer by its noise
    assert obs["drone_0"][ix] != pytest.approx(states[0, 0], abs=1e-6)
    assert abs(obs["drone_0"][ix] - states[0, 0]) < 0.5


def test_step_infos_are_the_per_drone_info_dicts_exactly():
    """FleetStatus.outcomes builds the infos column-wise; each equals FleetStatus.info, types included."""
    from swarm.env.delivery import DeliveryEnv

    env = DeliveryEnv("tests/scenarios/small.toml", slam="none", physics="fast", action_mode="velocity")
    env.reset(seed=0)
    act = {a: np.array([0.5, 0.0, 1.0, 0.0], dtype=np.float32) for a in env.agents}
    act["drone_1"] = np.array([9.0, 0.0, 1.0, 0.0], dtype=np.float32)  # clipped components are counted
    for _ in range(3):
        _, _, _, _, infos = env.step(act)
    names = [s.name for s in env.scenario.stations]
    for i, a in enumerate(env.possible_agents):
        expected = env.status.info(i, env.time_s, names, infos[a]["clipped_actions"])
        assert infos[a] == expected
        assert [type(v) for v in infos[a].values()] == [type(v) for v in expected.values()]
    assert infos["drone_1"]["clipped_actions"] >= 1
