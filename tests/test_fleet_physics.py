"""The fast batched physics path held equal to the Drake world on the same commands.

Tolerances: the Drake plant is a discrete SAP plant at 10 ms (its default) with contact through a convex solver, the fast
path a symplectic Euler at 2 ms with penalty contact; both share the airframe figures, the motor solution and
the gust sequence. Free flight: positions within 1 mm at hover and 8 cm over an 8 s closed-loop manoeuvre in
gusts; rest heights within 1 mm; terminal drift speed in steady wind within 1 %; a crash into a building
is found by the env's rules on both paths within 0.2 s.
"""

from __future__ import annotations

import numpy as np
import pytest

from swarm.agents.control import CascadedPID, Setpoint
from swarm.world.airframe import Airframe
from swarm.world.fleet_physics import FleetPhysics
from swarm.world.plant import BoxObstacle, WindParams, make_simulator, make_swarm_diagram, unpack_states


class _Drake:
    """The Drake world stepped like the fast path (same interface)."""

    def __init__(self, airframes, poses, *, wind=None, buildings=(), seed=0, hover=False):
        self.n = len(airframes)
        self.sw = make_swarm_diagram(
            airframes, poses, wind=wind, buildings=buildings, seed=seed, command_ports="stacked"
        )
        self.sim = make_simulator(self.sw, initial_rotor_speeds="hover" if hover else "zero")
        self.ctx = self.sim.get_mutable_context()
        if self.sw.aero is not None:
            self.sw.aero.reseed(self.sw.aero.GetMyMutableContextFromRoot(self.ctx), seed)
        self.port = self.sw.diagram.GetInputPort("rotor_speed_command")

    def advance(self, t, cmd):
        self.port.FixValue(self.ctx, np.asarray(cmd, float).reshape(-1))
        self.sim.AdvanceTo(t)

    def states(self):
        raw = self.sw.diagram.GetOutputPort("state").Eval(self.ctx).reshape(self.n, self.sw.state_size)
        k = unpack_states(raw, self.sw.floating_joint)
        return np.concatenate([k.position_m, k.rpy_rad, k.velocity_m_s, k.body_rates_rad_s], axis=1)


def _closed_loop(af, poses, goals, yaws, seconds, wind=None, seed=3):
    n = len(poses)
    fast = FleetPhysics([af] * n, poses, wind=wind)
    fast.reset(seed)
    drake = _Drake([af] * n, poses, wind=wind, seed=seed)
    pid = CascadedPID.for_airframe(af)
    cs = [pid.initial_state(n), pid.initial_state(n)]
    sp = Setpoint.position(np.asarray(goals, float), np.asarray(yaws, float))
    t, worst_pos, worst_att = 0.0, 0.0, 0.0
    for _ in range(int(round(seconds / 0.01))):
        t = round(t + 0.01, 10)
        for k, world in enumerate((fast, drake)):
            cs[k], u = pid.step(cs[k], world.states(), sp)
            world.advance(t, u)
        a, b = fast.states(), drake.states()
        worst_pos = max(worst_pos, float(np.abs(a[:, :3] - b[:, :3]).max()))
        worst_att = max(worst_att, float(np.abs(np.angle(np.exp(1j * (a[:, 3:6] - b[:, 3:6])))).max()))
    return fast, drake, worst_pos, worst_att


@pytest.mark.parametrize("preset", ["seed", "quad_sim"])
def test_hover_at_hover_speeds_matches_drake_within_1_mm(preset):
    af = Airframe.preset(preset)
    poses = [(0.0, 0.0, 2.0, 0.0), (4.0, 1.0, 3.0, 1.0)]
    fast = FleetPhysics([af] * 2, poses)
    fast.reset(0)
    fast.set_rotor_speeds(np.tile(af.hover_rotor_speeds_rad_s(), (2, 1)))
    drake = _Drake([af] * 2, poses, hover=True)
    hover = np.tile(af.hover_rotor_speeds_rad_s(), (2, 1))
    t = 0.0
    for _ in range(300):
        t = round(t + 0.01, 10)
        fast.advance(t, hover)
        drake.advance(t, hover)
    a, b = fast.states(), drake.states()
    np.testing.assert_allclose(a[:, :3], np.array(poses)[:, :3], atol=1e-3)
    np.testing.assert_allclose(a[:, :3], b[:, :3], atol=1e-3)


def test_closed_loop_manoeuvre_in_gusts_matches_drake():
    af = Airframe.preset("seed")
    wind = WindParams((1.0, 0.5, 0.0), (0.4, 0.4, 0.2), 2.0, 0.01)
    poses = [(0.0, 0.0, 0.1, 0.0), (3.0, 0.0, 1.0, 0.5)]
    goals = [[2.0, 1.0, 1.5], [3.0, 3.0, 2.0]]
    fast, drake, dpos, datt = _closed_loop(af, poses, goals, [0.3, -0.5], 8.0, wind=wind)
    assert dpos < 0.08, dpos
    assert datt < np.radians(4.0), np.degrees(datt)
    np.testing.assert_allclose(fast.states()[:, :3], goals, atol=0.1)  # both fly where they were sent
    np.testing.assert_allclose(drake.states()[:, :3], goals, atol=0.1)


@pytest.mark.parametrize("preset", ["seed", "quad_sim"])
def test_dropped_drone_rests_at_drakes_height(preset):
    af = Airframe.preset(preset)
    poses = [(0.0, 0.0, 0.6, 0.0), (3.0, 0.0, 0.3, 2.0)]
    fast = FleetPhysics([af] * 2, poses)
    fast.reset(0)
    drake = _Drake([af] * 2, poses)
    t = 0.0
    for _ in range(300):
        t = round(t + 0.01, 10)
        fast.advance(t, np.zeros((2, 4)))
        drake.advance(t, np.zeros((2, 4)))
    a, b = fast.states(), drake.states()
    np.testing.assert_allclose(a[:, 2], b[:, 2], atol=1e-3)
    assert np.abs(a[:, 6:9]).max() < 0.01 and np.abs(a[:, 3:5]).max() < 0.01  # at rest, level
    np.testing.assert_allclose(a[:, [0, 1, 5]], np.array(poses)[:, [0, 1, 3]], atol=0.01)


def test_a_settled_drone_sleeps_and_wakes_on_its_command_and_on_a_load():
    """Asleep, a drone's pose is held exactly at zero velocity (nothing to integrate); a non-zero command wakes
    it in that call; a payload wakes it and it settles, at the Drake world's resting height for the new mass."""
    af = Airframe.preset("seed")
    poses = [(0.0, 0.0, 0.4, 0.0), (3.0, 0.0, 0.4, 1.0)]
    fast = FleetPhysics([af] * 2, poses)
    zero = np.zeros((2, 4))
    t = 0.0
    for _ in range(150):
        t = round(t + 0.01, 10)
        fast.advance(t, zero)
    assert fast.asleep.all()
    frozen = fast.states()
    assert (frozen[:, 6:] == 0.0).all()
    for _ in range(20):
        t = round(t + 0.01, 10)
        fast.advance(t, zero)
    np.testing.assert_array_equal(fast.states(), frozen)
    cmd = zero.copy()
    cmd[0] = 0.9 * af.propulsion.max_rotor_speed_rad_s
    t = round(t + 0.01, 10)
    fast.advance(t, cmd)
    assert not fast.asleep[0] and fast.asleep[1] and fast.states()[0, 8] > 0.0
    fast.set_payload_mass(1, 0.6)
    assert not fast.asleep[1]
    for _ in range(150):
        t = round(t + 0.01, 10)
        fast.advance(t, zero)
    assert fast.asleep.all()
    sw = make_swarm_diagram([af] * 2, poses)
    z1 = fast.states()[1, 2]
    assert z1 < frozen[1, 2]
    np.testing.assert_allclose(z1, sw.resting_height_m(1, af.mass_kg + 0.6), atol=1e-3)


def test_drone_lands_on_a_roof_on_both_paths():
    af = Airframe.preset("seed")
    roof = BoxObstacle((0.0, 0.0, 2.0), (4.0, 4.0, 4.0))
    poses = [(0.0, 0.0, 4.6, 0.3)]
    fast = FleetPhysics([af], poses, buildings=[roof])
    fast.reset(0)
    drake = _Drake([af], poses, buildings=[roof])
    t = 0.0
    for _ in range(200):
        t = round(t + 0.01, 10)
        fast.advance(t, np.zeros((1, 4)))
        drake.advance(t, np.zeros((1, 4)))
    np.testing.assert_allclose(fast.states()[0, 2], drake.states()[0, 2], atol=1e-3)
    assert fast.states()[0, 2] > 4.0


def test_steady_wind_drift_speed_matches_drake():
    af = Airframe.preset("seed")
    wind = WindParams((3.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2.0, 0.01)
    poses = [(0.0, 0.0, 5.0, 0.0)]
    fast, drake, _, _ = _closed_loop(af, poses, [[0.0, 0.0, 5.0]], [0.0], 0.01, wind=wind)
    # rotors off in the air is a fall; use hover speeds and compare the horizontal drift after 3 s
    fast = FleetPhysics([af], poses, wind=wind)
    fast.reset(0)
    fast.set_rotor_speeds(af.hover_rotor_speeds_rad_s()[None])
    drake = _Drake([af], poses, wind=wind, hover=True)
    hover = af.hover_rotor_speeds_rad_s()[None]
    t = 0.0
    for _ in range(300):
        t = round(t + 0.01, 10)
        fast.advance(t, hover)
        drake.advance(t, hover)
    vx_fast, vx_drake = fast.states()[0, 6], drake.states()[0, 6]
    assert vx_fast > 0.5  # the wind pushes it downwind
    assert vx_fast == pytest.approx(vx_drake, rel=0.01)


def test_seeded_gusts_are_the_drake_worlds_gusts():
    af = Airframe.preset("seed")
    wind = WindParams((0.0, 0.0, 0.0), (1.0, 1.0, 0.5), 1.0, 0.01)
    fast = FleetPhysics([af] * 3, [(i, 0, 2.0, 0.0) for i in range(3)], wind=wind)
    fast.reset(11)
    drake = _Drake([af] * 3, [(i, 0, 2.0, 0.0) for i in range(3)], wind=wind, seed=11)
    t = 0.0
    for _ in range(50):
        t = round(t + 0.01, 10)
        fast.advance(t, np.zeros((3, 4)))
        drake.advance(t, np.zeros((3, 4)))
    w_drake = drake.sw.diagram.GetOutputPort("wind_velocity").Eval(drake.ctx).reshape(3, 3)
    np.testing.assert_allclose(fast.wind_w, w_drake, atol=1e-12)


def test_crash_into_a_building_is_found_on_both_paths():
    from swarm.env.delivery import DeliveryEnv

    out = {}
    for physics in ("drake", "fast"):
        env = DeliveryEnv(None, num_drones=1, action_mode="velocity", physics=physics, slam="none",
                          controller_feedback="truth")  # fmt: skip
        env.reset(seed=0)
        # drone_0 starts at the west depot; fly east at 2 m at 3 m/s into block_sw/nw's gap? straight into block_nw
        t_crash = None
        while env.agents and env.time_s < 30.0:
            z_err = 2.0 - env.true_states().z[0]
            _, _, term, _, info = env.step(
                {"drone_0": np.array([3.0, 1.2, np.clip(z_err, -1, 1), 0.0], np.float32)}
            )
            if term.get("drone_0"):
                t_crash = env.time_s
                out[physics] = (info["drone_0"]["reason"], t_crash)
    assert out["drake"][0] == out["fast"][0] == "crash_building", out
    assert abs(out["drake"][1] - out["fast"][1]) <= 0.2, out


def test_advance_must_cover_whole_wind_periods():
    af = Airframe.preset("seed")
    fast = FleetPhysics([af], [(0.0, 0.0, 1.0, 0.0)])
    with pytest.raises(ValueError, match="whole number of wind periods"):
        fast.advance(0.015, np.zeros((1, 4)))


def test_a_smaller_stiction_speed_stops_the_parked_creep_and_bad_values_are_refused():
    """Regularised friction lets a drone parked in gusts creep at ``v_s |f_t| / (mu f_n)``: a tenth of the
    stiction speed gives a tenth of the creep, and the whole parked fleet falls asleep."""
    from swarm.errors import SwarmInputError
    from swarm.world.plant import WindParams

    af = Airframe.preset("seed")
    poses = [(3.0 * i, 0.0, 0.4, 0.3 * i) for i in range(12)]
    wind = WindParams(steady_m_s=(2.0, 1.0, 0.0), gust_std_m_s=(0.8, 0.8, 0.2))
    worlds = {v: FleetPhysics([af] * 12, poses, wind=wind, stiction_speed_m_s=v) for v in (0.5, 0.05)}
    peak = {}
    for v, fast in worlds.items():
        t, top = 0.0, 0.0
        for k in range(150):
            t = round(t + 0.01, 10)
            fast.advance(t, np.zeros((12, 4)))
            if k >= 60:  # settled on the legs: what is left is the creep (sleepers hold zero velocity)
                top = max(top, float(np.linalg.norm(fast.states()[:, 6:8], axis=1).max()))
        peak[v] = top
    assert worlds[0.05].asleep.all() and not worlds[0.5].asleep.all()  # measured: all, and a third
    assert peak[0.05] < 0.2 * peak[0.5]  # measured: 5 mm/s against 48 mm/s
    with pytest.raises(SwarmInputError, match="stiction_speed_m_s"):
        FleetPhysics([af], poses[:1], stiction_speed_m_s=0.0)
