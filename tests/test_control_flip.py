"""A loaded seed drone that is stopped hard in a turning hop stays upright (the 100-drone city's flip).

The flights reproduce what the scripted ground station asked of drones in ``swarm/scenarios/city_100.toml``
(seed 0), on the fast physics world (:class:`swarm.world.fleet_physics.FleetPhysics`, which carries cargo as
Drake's ``SetMass`` does) with the cascaded controller on the true state:

* ``hop``: hovering at (49.55, 168.15, 4.45) m heading -25 deg, the drone is sent 1.9 m across and 2.35 m
  down while its heading turns at 1.5 rad/s to 43 deg; 1.5 s later it is told to give way (hold where it is
  and climb to 2.8 m). With 1 kg aboard this flipped the drone before the mixer desaturated by priority and
  the attitude gains followed the payload's inertia (measured then: 180 deg, 11.9 m/s; now 31.3 deg, 3.2 m/s).
* ``half_turn``: hovering at (62.7, 48.8, 2.5) m heading -0.14 rad, a waypoint 13.5 m back with a half turn
  of heading (3.04 rad) for 1 s, then a hold point 0.6 m back (then 34.7 deg and 3.7 m/s at 1 kg; now 28.3 deg).

Each is flown empty, with 0.5 kg and with 1 kg: the drone never tilts past its 28 deg command limit by more
than the attitude loops' overshoot, never speeds past the 5 m/s of the shaped reference, and flies the same
way whatever it carries.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.agents.control import CascadedPID, Setpoint
from swarm.agents.control_kernel import FastCascadedPID
from swarm.world.airframe import Airframe
from swarm.world.fleet_physics import FleetPhysics
from swarm.world.plant import WindParams

PAYLOADS_KG = (0.0, 0.5, 1.0)


def _hop(t: float, x: np.ndarray, memo: dict) -> Setpoint:
    if t < 1.0:
        return Setpoint.position(np.array([[49.55, 168.15, 4.45]]), math.radians(-25.0))
    if t < 2.5:
        yaw = min(math.radians(-25.0) + 1.5 * (t - 1.0), 0.75)
        return Setpoint.position(np.array([[48.0, 169.2, 2.1]]), yaw)
    hold = memo.setdefault("hold", x[0, :2].copy())
    return Setpoint.position(np.array([[hold[0], hold[1], 2.8]]), 0.75)


def _half_turn(t: float, x: np.ndarray, memo: dict) -> Setpoint:
    if t < 1.0:
        return Setpoint.position(np.array([[62.7, 48.8, 2.5]]), -0.14)
    if t < 2.0:
        return Setpoint.position(np.array([[49.25, 50.17, 1.8]]), 3.04)
    if "hold" not in memo:
        p = x[0, :2]
        d = np.array([49.25, 50.17]) - p
        memo["hold"] = p - 0.6 * d / np.linalg.norm(d)
    hold = memo["hold"]
    return Setpoint.position(np.array([[hold[0], hold[1], 1.8]]), 3.04)


CASES = {
    "hop": ((49.55, 168.15, 4.45, math.radians(-25.0)), _hop),
    "half_turn": ((62.7, 48.8, 2.5, -0.14), _half_turn),
}


def _fly(controller, start, legs, payload_kg: float, duration_s: float = 6.0) -> tuple[float, float, float]:
    """(max tilt deg, max speed m/s, final distance from the last setpoint m) after the first second."""
    af = Airframe.preset("seed")
    fp = FleetPhysics([af], [start], wind=WindParams())
    fp.reset(0)
    fp.set_payload_mass(0, payload_kg)
    mass = np.array([af.mass_kg + payload_kg])
    fp.set_rotor_speeds((math.sqrt(mass[0] / af.mass_kg) * af.hover_rotor_speeds_rad_s())[None])
    cs, dt, t, memo = controller.initial_state(1), controller.gains.period_s, 0.0, {}
    tilt = speed = 0.0
    for _ in range(int(round(duration_s / dt))):
        x = fp.states()
        sp = legs(t, x, memo)
        cs, cmd = controller.step(cs, x, sp, mass_kg=mass)
        t = round(t + dt, 10)
        fp.advance(t, cmd)
        x = fp.states()
        if t > 1.0:
            tilt = max(tilt, math.degrees(float(np.abs(x[0, 3:5]).max())))
            speed = max(speed, float(np.linalg.norm(x[0, 6:9])))
    return tilt, speed, float(np.linalg.norm(x[0, :3] - sp.position_m[0]))


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_loaded_drone_stopped_hard_in_a_turn_stays_upright(case):
    start, legs = CASES[case]
    controller = FastCascadedPID.for_airframe(Airframe.preset("seed"))  # the env's controller
    tilts = []
    for payload in PAYLOADS_KG:
        tilt, speed, miss = _fly(controller, start, legs, payload)
        assert tilt < 33.0, (payload, tilt)  # the 28 deg limit plus the attitude loops' overshoot
        assert speed < 5.0, (payload, speed)
        assert miss < 0.1, (payload, miss)  # and it settles on the hold point
        tilts.append(tilt)
    assert max(tilts) - min(tilts) < 1.0, tilts  # the same flight whatever the payload


def test_the_numpy_law_flies_the_hop_as_the_kernel_does():
    start, legs = CASES["hop"]
    af = Airframe.preset("seed")
    slow, fast = CascadedPID.for_airframe(af), FastCascadedPID.for_airframe(af)
    np.testing.assert_allclose(
        _fly(slow, start, legs, 1.0, 3.0), _fly(fast, start, legs, 1.0, 3.0), rtol=1e-6
    )
