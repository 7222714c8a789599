"""The scripted swarm's scenario suite: each scenario is a mission a user would fly, with what must happen."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from swarm.missions import run_mission

SCENARIOS = Path(__file__).parent / "scenarios"


@functools.cache
def mission(name: str, seed: int = 0) -> tuple[dict, dict]:
    """Fly a scenario once per test session; return its summary and its time series."""
    logs: dict = {}
    summary = run_mission(SCENARIOS / f"{name}.toml", seed=seed, progress=False, replay=False, log_sink=logs)
    return summary, logs


def test_one_drone_one_delivery():
    s, log = mission("one_delivery")
    assert s["all_served"] and s["requests_served"] == 1
    assert not s["crashes"] and s["collisions"] == 0
    # 23 m each way at cruise: served well within the limit, and the drone flew at least the straight line
    assert s["flown_makespan_s"] < 40.0
    assert s["drones"]["drone_0"]["distance_flown_m"] > np.hypot(20, 12)
    assert s["drones"]["drone_0"]["energy_j"] > 0


def test_three_drones_six_requests_with_a_recharge():
    s, log = mission("recharge")
    assert s["requests_served"] == 6 and s["all_served"]
    assert not s["crashes"] and s["collisions"] == 0
    soc = log["soc"][:, 2]
    assert soc[0] == pytest.approx(0.03, abs=1e-3)
    assert soc.max() > 0.15  # drone_2 charged at a station before flying its route
    assert s["drones"]["drone_2"]["deliveries"] >= 1


def test_request_arriving_mid_episode_is_served_after_a_replan():
    s, log = mission("late_request")
    assert s["all_served"] and s["replans"] >= 2
    assert "late" in s["requests_served_names"]


def test_drone_with_an_empty_battery_comes_down_and_the_others_carry_on():
    s, log = mission("battery_empty")
    d1 = s["drones"]["drone_1"]
    assert d1["status"] in ("battery_empty", "crash_ground")
    assert d1["final_soc"] == 0.0
    assert s["drones"]["drone_0"]["status"] in ("alive", "all_requests_served", "")
    assert s["drones"]["drone_0"]["deliveries"] >= 1


def test_rotor_failure_brings_the_drone_down_and_the_swarm_replans():
    s, log = mission("rotor_failure")
    d1 = s["drones"]["drone_1"]
    assert d1["status"] in ("rotor_failure", "crash_ground", "crash_flipped")
    assert s["replans"] >= 2
    assert s["all_served"]  # drone_0 fetches a second medkit from the station and serves both
    assert s["drones"]["drone_0"]["deliveries"] == 2


def test_delivery_in_gusty_wind():
    s, log = mission("gusts")
    assert s["all_served"] and not s["crashes"]


def test_crossing_routes_keep_their_separation():
    s, log = mission("crossing")
    assert s["all_served"] and s["collisions"] == 0
    # vertically the layers keep the hubs 0.3 m apart; within 0.5 m of each other in height, the yield rule keeps
    # them more than a drone's width (0.6 m) apart horizontally
    assert s["min_separation_m"] is not None and s["min_separation_m"] > 0.25
    assert s["min_horizontal_separation_m"] is None or s["min_horizontal_separation_m"] > 0.6


def test_seeded_missions_repeat_exactly():
    a = run_mission(
        SCENARIOS / "one_delivery.toml",
        seed=7,
        progress=False,
        replay=False,
        env_kwargs={"max_duration_s": 8.0},
    )
    b = run_mission(
        SCENARIOS / "one_delivery.toml",
        seed=7,
        progress=False,
        replay=False,
        env_kwargs={"max_duration_s": 8.0},
    )
    for key in ("sim_time_s", "requests_served", "mean_slam_ate_m"):
        assert a[key] == b[key]
    assert a["drones"]["drone_0"]["energy_j"] == b["drones"]["drone_0"]["energy_j"]


def test_scripted_drone_avoids_a_moving_obstacle():
    s, log = mission("moving_obstacle")
    assert s["all_served"] and not s["crashes"]


def test_a_drone_hovering_in_a_moving_obstacles_path_is_hit():
    from swarm.env.delivery import DeliveryEnv

    env = DeliveryEnv(SCENARIOS / "moving_obstacle.toml", action_mode="waypoint", max_duration_s=30.0)
    env.reset(seed=0)
    hold = {"drone_0": np.array([17.0, 5.0, 1.5, 0.0], dtype=np.float32)}  # on the obstacle's track
    reason = ""
    while env.agents:
        *_, infos = env.step(hold)
        reason = infos["drone_0"]["reason"]
    assert reason == "crash_obstacle"


def test_a_large_fleet_parked_at_the_stations_takes_off_without_collisions():
    s = run_mission(
        None,
        seed=0,
        progress=False,
        replay=False,
        solver="heuristic",
        env_kwargs={"num_drones": 20, "max_duration_s": 15.0},
    )
    assert s["num_drones"] == 20
    assert s["collisions"] == 0 and not s["crashes"], s["crashes"]
    assert s["requests_served"] >= 1


def test_sixteen_drones_packed_at_one_station_queue_for_its_pads_and_fly_without_collisions():
    # dense_station: 16 empty drones parked 1.5 m apart around one station, ten requests that need loading there
    # first (the fast physics path; before the lift-off and landing clearance and the pads, 2 drones collided).
    # The seeded heuristic plans: the default (HiGHS with a wall-clock limit per replan) can return another plan
    # on a busier machine, and this test is about the pads and clearances, not the planner (in one fresh-clone CI
    # run the default's plans left a request unserved within the episode).
    s = run_mission(SCENARIOS / "dense_station.toml", seed=0, progress=False, replay=False, solver="heuristic",
                    env_kwargs={"num_drones": 16, "physics": "fast"})  # fmt: skip
    assert s["all_served"] and s["collisions"] == 0 and not s["crashes"], (
        s["requests_served"],
        s["collisions"],
        s["crashes"],
    )
    # within 0.5 m in height no two drones came closer than a drone's width (0.6 m) horizontally
    assert s["min_horizontal_separation_m"] is None or s["min_horizontal_separation_m"] > 0.6


def test_an_empty_battery_gives_no_thrust():
    from swarm.env.delivery import DeliveryEnv

    env = DeliveryEnv(SCENARIOS / "battery_empty.toml", action_mode="waypoint", max_duration_s=40.0)
    env.reset(seed=0)
    hold = {
        "drone_0": np.array([5.0, 3.0, 0.0, 0.0], dtype=np.float32),
        "drone_1": np.array([3.0, 8.0, 1.5, 0.0], dtype=np.float32),
    }
    while env.status.soc[1] > 0.0 and env.time_s < 40.0:
        env.step({a: hold[a] for a in env.agents})
    assert env.status.soc[1] == 0.0 and env.status.battery_empty[1]
    for _ in range(10):  # one second later the motors have spun down
        env.step({a: hold[a] for a in env.agents})
    np.testing.assert_allclose(env.rotor_speeds()[1], 0.0, atol=1.0)
