"""The Drake world's external actuation (swarm.world.actuation) equals the diagram's actuation systems.

The env's bridge steps the plant alone and computes the motors, rotors, drag, gusts and rotor gyroscopics in
compiled calls beside it (``actuation="external"``); the reference is the same plant with the motor bank,
Drake's ``Propeller`` and the aerodynamics as diagram systems (``actuation="systems"``). Both run the same
commands from the same states and seeds here.
"""

from __future__ import annotations

import numpy as np
import pytest

from swarm.env.delivery import DeliveryEnv
from swarm.env.physics import SwarmPhysics
from swarm.errors import SwarmInputError
from swarm.world.airframe import Airframe
from swarm.world.plant import WindParams, make_swarm_diagram


@pytest.fixture(scope="module")
def world():
    env = DeliveryEnv(None, num_drones=4, action_mode="velocity", physics="drake", slam="none")
    env.reset(seed=0)
    w = env._physics.world
    assert max(w.wind.gust_std_m_s) > 0 and max(w.wind.steady_m_s) > 0  # gusts and a steady wind act
    return w


def _pair(world, seed: int = 5):
    # armed sleep (external only) off: both sleep exactly when the rotors stop
    ext, ref = SwarmPhysics(world, "external", armed_sleep=False), SwarmPhysics(world, "systems")
    assert ext.actuation_mode == "external" and ref.actuation_mode == "systems"
    for ph in (ext, ref):
        ph.reset(seed=seed)
    return ext, ref


def _lift(ph, world, height_m: float) -> None:
    """Every drone awake at ``height_m`` above its start, level, at rest, its rotors at hover speed."""
    ph._set_asleep(np.zeros(ph.n, dtype=bool))
    hover = ph.swarm.hover_rotor_speeds_rad_s
    for i, pose in enumerate(world.start_poses):
        ph.swarm.set_drone_state(
            ph.context, i, position_m=(pose[0], pose[1], height_m), rpy_rad=(0.0, 0.0, pose[3]),
            velocity_m_s=np.zeros(3), body_rates_rad_s=np.zeros(3),
        )  # fmt: skip
    if ph.actuation is not None:
        ph.actuation.set_rotor_speeds(hover)
    else:
        ph.swarm.set_rotor_speeds(ph.context, hover)
    ph._cache_t = -1.0


def test_free_flight_in_gusts_equals_the_systems_path_to_rounding(world):
    ext, ref = _pair(world)
    for ph in (ext, ref):
        _lift(ph, world, 6.0)
    hover = ext.swarm.hover_rotor_speeds_rad_s.reshape(-1, 4)
    phase = np.arange(16).reshape(4, 4)
    t, worst = 0.0, 0.0
    for k in range(250):  # 2.5 s of rotor speed manoeuvres (roll, pitch, yaw and climb through the mixer)
        t = round(t + 0.01, 10)
        cmd = hover * (1.0 + 0.03 * np.sin(0.07 * k + phase))
        for ph in (ext, ref):
            ph.advance(t, cmd)
        worst = max(worst, np.abs(ext.states() - ref.states()).max())
        np.testing.assert_array_equal(ext.rotor_speeds(), ref.rotor_speeds())
    moved = np.abs(ext.states()[:, :3] - np.column_stack([world.start_poses[:, :2], np.full(4, 6.0)])).max()
    assert moved > 0.5  # the manoeuvres and the wind carried the drones away
    assert worst < 1e-10  # measured 1.2e-12
    wind_ref = ref.swarm.diagram.GetOutputPort("wind_velocity").Eval(ref.context)
    np.testing.assert_allclose(ext.actuation.wind, wind_ref, rtol=0, atol=1e-12)


def test_takeoff_landing_and_sleep_equal_the_systems_path(world):
    """From the pads: rest (asleep), climb, hover with collective and yaw changes, stop the rotors of two drones
    in the air (they drop onto their legs) and they sleep again; the other two drop too, the whole fleet sleeps
    (the external path then holds the plant without stepping it) and one takes off again."""
    ext, ref = _pair(world, seed=9)
    hover = ext.swarm.hover_rotor_speeds_rad_s.reshape(-1, 4)
    yaw = np.array([1.0, -1.0, 1.0, -1.0])  # rotors 1 and 3 against 2 and 4: yaw, no roll or pitch
    t, worst = 0.0, 0.0
    asleep_seen = set()
    for k in range(1000):
        t = round(t + 0.01, 10)
        cmd = np.zeros((4, 4))
        if 30 <= k < 130:
            cmd[:] = 1.08 * hover  # climb
        elif 130 <= k < 230:
            cmd[:] = hover * (0.99 + 0.01 * np.sin(0.1 * k) + 0.01 * np.cos(0.13 * k) * yaw)
        elif 230 <= k < 600:
            cmd[2:] = hover[2:]  # 2 and 3 hover on; 0 and 1 drop
        elif k >= 800:
            cmd[3] = 1.08 * hover[3]  # after the whole fleet slept, drone 3 takes off again
        for ph in (ext, ref):
            ph.advance(t, cmd)
        np.testing.assert_array_equal(ext.asleep, ref.asleep)
        worst = max(worst, np.abs(ext.states() - ref.states()).max())
        asleep_seen.add(tuple(ext.asleep))
        if k == 229:
            assert (ext.states()[:, 2] > 1.0).all()  # all four in the air
        if k == 599:
            assert ext.asleep[:2].all() and not ext.asleep[2:].any()  # the dropped pair landed and sleeps
            assert (np.abs(ext.states()[:2, 3:5]) < 0.1).all()  # on its legs
    assert (True, True, True, True) in asleep_seen  # on the pads at the start, and after the second drop
    assert ext.asleep[:3].all() and not ext.asleep[3] and ext.states()[3, 2] > 1.0
    assert worst < 1e-8  # measured 3e-13; tumbling impacts reach 1e-6 (SAP's tolerance, amplified)


def test_external_actuation_says_what_it_needs():
    af = Airframe.preset("seed")
    with pytest.raises(SwarmInputError, match="actuation.*unknown"):
        make_swarm_diagram([af], [(0, 0, 1)], actuation="outside")
    with pytest.raises(SwarmInputError, match="actuation.*aerodynamics"):
        make_swarm_diagram([af], [(0, 0, 1)], wind=None, drag=False, actuation="external")
    with pytest.raises(SwarmInputError, match=r"wind\.sample_period_s"):
        make_swarm_diagram([af], [(0, 0, 1)], wind=WindParams(sample_period_s=0.02), actuation="external")
    with pytest.raises(SwarmInputError, match="actuation.*free bodies"):
        make_swarm_diagram([af], [(0, 0, 1)], floating_joint="rpy", wind=WindParams(), actuation="external")
    sw = make_swarm_diagram([af, af], [(0, 0, 1), (2, 0, 1)], wind=WindParams(), actuation="external")
    assert sw.diagram.GetInputPort("generalized_force").size() == sw.plant.num_velocities()
    assert not sw.diagram.HasInputPort("rotor_speed_command")
    assert sw.actuation.num_drones == 2
