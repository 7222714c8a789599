"""The env's Drake bridge: a resting fleet sleeps (no contact solving) and wakes when commanded or approached."""

from __future__ import annotations

import numpy as np

from swarm.env.delivery import DeliveryEnv
from swarm.env.physics import SLEEP_AFTER_S, WAKE_RADIUS_M


def _bridge(n: int = 2):
    env = DeliveryEnv(None, num_drones=n, action_mode="velocity", physics="drake", slam="none")
    env.reset(seed=0)
    return env._physics


def test_the_plant_steps_once_per_control_period():
    ph = _bridge()
    assert ph.time_step_s == 0.01
    assert ph.swarm.plant.time_step() == 0.01


def test_a_resting_fleet_falls_asleep_and_keeps_its_rest_heights():
    ph = _bridge()
    zero = np.zeros((ph.n, 4))
    t = ph.time_s
    for _ in range(int(round((SLEEP_AFTER_S + 0.5) / 0.01))):
        t = round(t + 0.01, 10)
        ph.advance(t, zero)
    assert ph.asleep.all()
    before = ph.states()
    for _ in range(20):
        t = round(t + 0.01, 10)
        ph.advance(t, zero)
    np.testing.assert_array_equal(ph.states(), before)
    z_rest = ph.states()[:, 2]
    assert np.all((z_rest > 0.09) & (z_rest < 0.11))  # on its legs (seed airframe: 10.8 cm, 2 mm sink)


def test_a_command_wakes_a_sleeping_drone_and_it_takes_off():
    ph = _bridge()
    zero = np.zeros((ph.n, 4))
    t = ph.time_s
    for _ in range(60):
        t = round(t + 0.01, 10)
        ph.advance(t, zero)
    assert ph.asleep.all()
    cmd = zero.copy()
    cmd[0] = 1.3 * ph.swarm.hover_rotor_speeds_rad_s[:4]
    for _ in range(100):
        t = round(t + 0.01, 10)
        ph.advance(t, cmd)
    assert not ph.asleep[0] and ph.asleep[1]
    assert ph.states()[0, 2] > 0.5
    assert ph.rotor_speeds()[0].min() > 100.0


def test_an_awake_drone_nearby_wakes_a_sleeper():
    ph = _bridge()
    zero = np.zeros((ph.n, 4))
    t = ph.time_s
    for _ in range(60):
        t = round(t + 0.01, 10)
        ph.advance(t, zero)
    assert ph.asleep.all()
    ph._set_asleep(np.array([False, True]))  # drone 0 awake, placed next to the sleeper, rotors commanded
    p1 = ph.states()[1, :3]
    ph.swarm.set_drone_state(ph.context, 0, position_m=p1 + [0.5 * WAKE_RADIUS_M, 0.0, 0.5 * WAKE_RADIUS_M])
    ph._cache_t = -1.0
    cmd = zero.copy()
    cmd[0] = ph.swarm.hover_rotor_speeds_rad_s[:4]
    t = round(t + 0.01, 10)
    ph.advance(t, cmd)
    assert not ph.asleep[1]


def test_resting_neighbours_do_not_keep_each_other_awake():
    ph = _bridge(40)
    p = ph.states()[:, :3]
    spacing = np.sqrt(((p[:, None] - p[None]) ** 2).sum(axis=2) + 1e9 * np.eye(ph.n)).min()
    assert spacing < 2.0  # the depot slots are close (1.5 m with 40 drones)
    zero = np.zeros((ph.n, 4))
    t = ph.time_s
    for _ in range(60):
        t = round(t + 0.01, 10)
        ph.advance(t, zero)
    assert ph.asleep.all()


def test_a_fleet_on_its_pads_starts_asleep_at_the_equilibrium_of_its_leg_contacts():
    ph = _bridge()
    assert ph.asleep.all()  # from reset, before any step
    for payload_kg in (0.0, 0.7):  # loading a sleeping drone sinks it to the equilibrium of the new weight
        for i in range(ph.n):
            ph.set_payload_mass(i, payload_kg)
        z0 = ph.states()[:, 2].copy()
        mass = [ph._base_mass[i] + payload_kg for i in range(ph.n)]
        np.testing.assert_allclose(
            z0, [ph.swarm.resting_height_m(i, m) for i, m in enumerate(mass)], atol=1e-12
        )
        # Woken with the rotors stopped, the contact holds the drone where it slept: the height is the equilibrium.
        ph._set_asleep(np.zeros(ph.n, dtype=bool))
        ph._rest_s[:] = 0.0
        zero = np.zeros((ph.n, 4))
        t = ph.time_s
        for _ in range(15):  # fewer than SLEEP_AFTER_S: it stays awake and the contact is solved
            t = round(t + 0.01, 10)
            ph.advance(t, zero)
        assert not ph.asleep.any()
        assert np.abs(ph.states()[:, 2] - z0).max() < 5e-5
        assert np.abs(ph.states()[:, 6:9]).max() < 2e-3
        ph._set_asleep(np.ones(ph.n, dtype=bool))
