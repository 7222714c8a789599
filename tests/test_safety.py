"""The compiled crash rules (swarm.env.safety.first_crash) equal the numpy rules, reason by reason."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.env import safety
from swarm.world.camera_landmarks import Boxes
from swarm.world.state import FleetState


def _boxes() -> Boxes:
    return Boxes(
        center_m=np.array([[10.0, 10.0], [30.0, 12.0], [20.0, 35.0]]),
        half_size_m=np.array([[4.0, 3.0], [2.0, 6.0], [5.0, 1.5]]),
        height_m=np.array([12.0, 25.0, 6.0]),
        yaw_rad=np.radians([0.0, 30.0, -75.0]),
    )


@pytest.mark.parametrize("with_boxes, with_obstacles", [(True, True), (False, False), (True, False)])
def test_compiled_crash_rules_equal_the_numpy_rules(with_boxes, with_obstacles):
    rng = np.random.default_rng(7)
    n = 400
    x = np.zeros((n, 12))
    x[:, 0:2] = rng.uniform(-3.0, 53.0, (n, 2))  # some out of the 50 m world
    x[:, 2] = np.where(rng.random(n) < 0.4, rng.uniform(0.0, 0.5, n), rng.uniform(0.5, 45.0, n))
    x[:, 3] = rng.normal(0, 1.2, n)  # some flipped
    x[:, 4] = rng.uniform(-1.6, 1.6, n)  # some on their side
    x[:, 5] = rng.uniform(-math.pi, math.pi, n)
    x[:, 6:9] = rng.normal(0, 2.0, (n, 3))  # some hit the ground hard
    states = FleetState(x)
    boxes = _boxes() if with_boxes else Boxes.from_buildings([])
    obstacles = rng.uniform(0, 50, (12, 3)) if with_obstacles else np.zeros((0, 3))
    radius = rng.uniform(2.0, 6.0, len(obstacles))
    failed = rng.random(n) < 0.3
    fail_s = np.where(failed, rng.uniform(0, 20, n), -1.0)
    alive = rng.random(n) < 0.9
    args = (states, boxes, (50.0, 50.0), 40.0, obstacles, radius, failed, fail_s, 12.0)
    want_mask, want_why = safety.first_crash(*args, alive, compiled=False)
    got_mask, got_why = safety.first_crash(*args, alive)
    np.testing.assert_array_equal(got_mask, want_mask)
    assert got_why == want_why
    seen = set(got_why) - {""}
    expected = {"out_of_bounds", "crash_ground", "crash_flipped", "rotor_failure"}
    expected |= {"crash_building"} if with_boxes else set()
    expected |= {"crash_obstacle"} if with_obstacles else set()
    assert seen == expected  # every rule fires somewhere in the fleet
    assert not got_mask[~alive].any()
