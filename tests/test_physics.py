"""Physics of the Drake world against hand calculations and independent implementations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.math import RollPitchYaw
from scipy.integrate import quad, solve_ivp

from swarm.world import simulate_open_loop
from swarm.world.airframe import GRAVITY_M_S2, RPM_PER_RAD_S, Airframe, compute_mass_properties, shape_inertia
from swarm.world.plant import (
    DEFAULT_STEP_S,
    BoxObstacle,
    WindParams,
    make_simulator,
    make_swarm_diagram,
    motor_step,
    unpack_states,
)

PRESETS = ["seed", "quad_sim"]


def _hover_rpm(airframe: Airframe) -> np.ndarray:
    return airframe.hover_rotor_speeds_rad_s() * RPM_PER_RAD_S


# ------------------------------------------------------------------------------------------------------
# mass properties
# ------------------------------------------------------------------------------------------------------
def test_two_component_mass_properties_match_hand_calculation() -> None:
    # A 1 kg box 0.2 x 0.1 x 0.05 m at (0.1, 0, 0) and a 0.5 kg sphere of radius 0.05 m at (-0.2, 0, 0.1).
    box = (1.0, np.array([0.1, 0.0, 0.0]), shape_inertia("box", 1.0, (0.2, 0.1, 0.05)))
    ball = (0.5, np.array([-0.2, 0.0, 0.1]), shape_inertia("sphere", 0.5, (0.05,)))
    mp = compute_mass_properties([box, ball])
    # Hand calculation: com = (1*0.1 - 0.5*0.2, 0, 0.5*0.1) / 1.5 = (0, 0, 1/30).
    assert mp.mass_kg == pytest.approx(1.5)
    np.testing.assert_allclose(mp.com, [0.0, 0.0, 1.0 / 30.0], atol=1e-15)
    # Own inertias: box diag(m(b^2+c^2)/12, m(a^2+c^2)/12, m(a^2+b^2)/12); sphere 2/5 m r^2 = 0.0005.
    box_own = np.array([0.0125 / 12, 0.0425 / 12, 0.05 / 12])
    # Offsets from the com: box d1 = (0.1, 0, -1/30), sphere d2 = (-0.2, 0, 1/15).
    d1, d2 = np.array([0.1, 0.0, -1 / 30]), np.array([-0.2, 0.0, 1 / 15])
    ixx = box_own[0] + 1.0 * (d1[2] ** 2) + 0.0005 + 0.5 * (d2[2] ** 2)
    iyy = box_own[1] + 1.0 * (d1[0] ** 2 + d1[2] ** 2) + 0.0005 + 0.5 * (d2[0] ** 2 + d2[2] ** 2)
    izz = box_own[2] + 1.0 * (d1[0] ** 2) + 0.0005 + 0.5 * (d2[0] ** 2)
    ixz = -(1.0 * d1[0] * d1[2] + 0.5 * d2[0] * d2[2])  # = -(-1/300 - 1/150) = +0.01
    assert ixz == pytest.approx(0.01)
    expected = np.array([[ixx, 0.0, ixz], [0.0, iyy, 0.0], [ixz, 0.0, izz]])
    np.testing.assert_allclose(mp.inertia, expected, rtol=1e-12, atol=1e-15)


def test_airframe_from_two_components_uses_the_same_mass_properties() -> None:
    seed = Airframe.preset("seed")
    data = {
        "name": "two_parts",
        "geometry": {"arm_length_m": 0.2},
        "propulsion": {
            "thrust_coefficient_n_per_rad2_s2": 1e-5,
            "drag_torque_coefficient_nm_per_rad2_s2": 2e-7,
            "max_rotor_speed_rad_s": 1000.0,
            "motor_time_constant_s": 0.05,
            "rotor_inertia_kg_m2": 1e-5,
            "prop_diameter_m": 0.2,
        },
        "battery": {"cells_series": 3, "capacity_ah": 2.0, "internal_resistance_ohm": 0.02},
        "component": [
            {
                "name": "plate",
                "mass_kg": 1.0,
                "shape": "box",
                "size_m": [0.2, 0.1, 0.05],
                "position_m": [0.1, 0, 0],
            },
            {
                "name": "ball",
                "mass_kg": 0.5,
                "shape": "sphere",
                "size_m": [0.05],
                "position_m": [-0.2, 0, 0.1],
            },
        ],
    }
    airframe = Airframe.from_dict(data)
    mp = airframe.mass_properties
    assert mp.mass_kg == pytest.approx(1.5)
    assert mp.inertia[0, 2] == pytest.approx(0.01)
    assert seed.measured is None  # the seed preset is computed, not typed in
    # And Drake reads the same numbers back from the generated SDF.
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(airframe.to_sdf(), "sdf")
    plant.Finalize()
    si = plant.GetBodyByName("body").default_spatial_inertia()
    np.testing.assert_allclose(
        si.Shift(si.get_com()).CalcRotationalInertia().CopyToFullMatrix3(), mp.inertia, atol=1e-9
    )


# ------------------------------------------------------------------------------------------------------
# open loop: hover, free fall, Euler's equations, signs
# ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("preset", PRESETS, ids=PRESETS)
def test_hover_at_hover_rotor_speeds_stays_within_1_mm_for_10_s(preset: str) -> None:
    airframe = Airframe.preset(preset)
    result = simulate_open_loop(
        airframe, _hover_rpm(airframe), 10.0, initial_state={"position": [1.0, 2.0, 3.0]}
    )
    assert result.t[0] == 0.0 and result.t[-1] == pytest.approx(10.0)
    assert np.max(np.diff(result.t)) <= 0.01 + 1e-12
    drift = np.linalg.norm(result.position - [1.0, 2.0, 3.0], axis=1)
    assert drift.max() < 1e-3


def test_equal_speeds_hover_only_without_com_offset() -> None:
    # The seed's centre of mass is 2.5 mm forward of the hub: equal speeds pitch it, per-rotor speeds don't.
    airframe = Airframe.preset("seed")
    equal = np.full(4, airframe.hover_rotor_speed_rad_s() * RPM_PER_RAD_S)
    result = simulate_open_loop(airframe, equal, 1.0)
    assert abs(result.rpy[-1, 1]) > 0.1


@pytest.mark.parametrize("preset", PRESETS, ids=PRESETS)
def test_free_fall_is_g(preset: str) -> None:
    result = simulate_open_loop(
        Airframe.preset(preset), np.zeros(4), 2.0, initial_state={"velocity": [1.0, 0, 2.0]}
    )
    t = result.t
    np.testing.assert_allclose(result.position[:, 2], 2.0 * t - 0.5 * GRAVITY_M_S2 * t**2, atol=1e-7)
    np.testing.assert_allclose(result.position[:, 0], t, atol=1e-9)
    np.testing.assert_allclose(result.velocity[:, 2], 2.0 - GRAVITY_M_S2 * t, atol=1e-7)


def _body_torque_about_com(airframe: Airframe, w_rad_s: np.ndarray) -> np.ndarray:
    """Independent of the code under test: r x F per rotor about the com, plus the reaction torques."""
    kf, km = airframe.propulsion.thrust_coefficient, airframe.propulsion.drag_torque_coefficient
    com = airframe.mass_properties.com
    torque = np.zeros(3)
    for k in range(4):
        thrust = np.array([0.0, 0.0, kf * w_rad_s[k] ** 2])
        torque += np.cross(airframe.rotor_positions_m[k] - com, thrust)
        torque[2] += -airframe.spin_directions[k] * km * w_rad_s[k] ** 2
    return torque


@pytest.mark.parametrize("preset", PRESETS, ids=PRESETS)
def test_torque_step_follows_eulers_equations_with_gyroscopic_term(preset: str) -> None:
    airframe = Airframe.preset(preset)
    w = airframe.hover_rotor_speeds_rad_s() * np.array([1.03, 1.05, 0.98, 0.97])
    omega0 = np.array([1.5, -1.0, 2.0])
    result = simulate_open_loop(airframe, w * RPM_PER_RAD_S, 1.0, initial_state={"body_rates": omega0})
    inertia = airframe.mass_properties.inertia
    torque = _body_torque_about_com(airframe, w)
    # rotor angular momentum along body z: h = J_r sum_i s_i w_i
    h_rotors = airframe.propulsion.rotor_inertia_kg_m2 * float(np.dot(airframe.spin_directions, w))

    def euler(_t, omega):  # J dw/dt = tau - w x J w - w x h_rotors e_z (body frame)
        gyro = -np.cross(omega, [0.0, 0.0, h_rotors])
        return np.linalg.solve(inertia, torque - np.cross(omega, inertia @ omega) + gyro)

    ref = solve_ivp(euler, (0.0, 1.0), omega0, t_eval=result.t, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(result.body_rates, ref.y.T, atol=2e-6)
    # The gyroscopic term matters here: without it the answer is far off.
    no_gyro = omega0 + np.linalg.solve(inertia, torque) * result.t[-1]
    assert np.linalg.norm(no_gyro - ref.y.T[-1]) > 0.1
    # Initial angular acceleration, from a central difference of the first samples.
    alpha = (result.body_rates[1] - result.body_rates[0]) / (result.t[1] - result.t[0])
    np.testing.assert_allclose(alpha, euler(0.0, omega0 + 0.5 * alpha * result.t[1]), rtol=2e-3, atol=1e-3)


def test_rotor_gyroscopic_torque_of_a_spinning_rolling_drone_in_both_models() -> None:
    """tau = -sum_i s_i J_r w_i (Omega x e_z) (body axes), by hand, in the Drake world and the own dynamics."""
    from dataclasses import replace

    from swarm.world import rigid_body as rb

    airframe = Airframe.preset("quad_sim")
    j_r = airframe.propulsion.rotor_inertia_kg_m2
    assert j_r == 3.788e-6  # reference [7]'s Jm
    w = airframe.hover_rotor_speeds_rad_s() * np.array([1.0, 1.1, 0.95, 1.1])  # counter-clockwise faster
    omega_b = np.array([2.0, -0.5, 1.0])  # rolling fast, spinning about z
    rpy = np.array([0.4, -0.2, 0.7])
    spin = np.array(airframe.spin_directions, dtype=float)
    np.testing.assert_array_equal(spin, [-1, 1, -1, 1])  # front and back clockwise
    tau_hand = -sum(spin[i] * j_r * w[i] * np.cross(omega_b, [0.0, 0.0, 1.0]) for i in range(4))
    assert np.linalg.norm(tau_hand) > 1e-4  # not a vanishing check: 0.2 mN m here

    # Drake world: the generalized force on the drone's angular velocity rows (world axes)
    swarm = make_swarm_diagram([airframe], [(0, 0, 5.0)], drag=False)
    context = swarm.diagram.CreateDefaultContext()
    swarm.set_drone_state(context, 0, position_m=[0, 0, 5.0], rpy_rad=rpy, body_rates_rad_s=omega_b)
    swarm.set_rotor_speeds(context, w[None, :])
    gyro = swarm.diagram.GetSubsystemByName("rotor_gyroscopic")
    gen = gyro.GetOutputPort("generalized_force").Eval(swarm.diagram.GetSubsystemContext(gyro, context))
    rot = RollPitchYaw(rpy).ToRotationMatrix().matrix()
    body = swarm.plant.get_body(swarm.body_indices[0])
    v0 = body.floating_velocities_start_in_v()
    np.testing.assert_allclose(rot.T @ gen[v0 : v0 + 3], tau_hand, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(gen[v0 + 3 : v0 + 6], 0.0)

    # with aerodynamics on, AeroForces samples the same torque with the drag (still air, no drag here)
    windy = make_swarm_diagram([airframe], [(0, 0, 5.0)], wind=WindParams())
    assert not windy.diagram.HasSubsystemNamed("rotor_gyroscopic")
    context = windy.diagram.CreateDefaultContext()
    windy.set_drone_state(context, 0, position_m=[0, 0, 5.0], rpy_rad=rpy, body_rates_rad_s=omega_b)
    windy.set_rotor_speeds(context, w[None, :])
    sampled = windy.aero.EvalUniquePeriodicDiscreteUpdate(windy.aero.GetMyContextFromRoot(context))
    gen = sampled.get_vector(2).get_value()  # the held generalized force
    np.testing.assert_allclose(rot.T @ gen[v0 : v0 + 3], tau_hand, rtol=1e-12, atol=1e-15)

    # own dynamics: the angular acceleration it adds is J^-1 tau
    params = rb.RigidBodyParams.from_airframe(airframe)
    state = rb.hover_state(1, np.array([0.0, 0.0, 5.0]))
    state[0, 3:6], state[0, 9:12] = rpy, omega_b
    with_gyro = rb.state_derivative(params, state, w[None, :])[0, 9:12]
    without = rb.state_derivative(replace(params, rotor_inertia_kg_m2=0.0), state, w[None, :])[0, 9:12]
    np.testing.assert_allclose(
        with_gyro - without, np.linalg.solve(airframe.mass_properties.inertia, tau_hand), rtol=1e-9
    )
    np.testing.assert_allclose(
        rb.rotor_gyroscopic_torque(params, omega_b[None], w[None])[0], tau_hand, rtol=1e-12
    )

    # the verification plant (Drake, RpyFloatingJoint, motors as states): world-axis torque on the joint
    from verification.closed_loop import build_plant, set_hover

    handles = build_plant(airframe)
    context = handles.diagram.CreateDefaultContext()
    set_hover(handles, context, state, w[None, :])
    gen = handles.adapter.GetOutputPort("drag").Eval(
        handles.diagram.GetSubsystemContext(handles.adapter, context)
    )
    v0 = handles.v_starts[0]
    np.testing.assert_allclose(rot.T @ gen[v0 : v0 + 3], tau_hand, rtol=1e-12, atol=1e-15)


SIGN_CASES = [
    ((0, 1.05, 0, 0), 0, +1),  # rotor 2 (left) faster -> positive roll
    ((0, 0, 0, 1.05), 0, -1),  # rotor 4 (right) faster -> negative roll
    ((1.05, 0, 0, 0), 1, -1),  # rotor 1 (front) faster -> nose up = negative pitch about +y
    ((0, 0, 1.05, 0), 1, +1),  # rotor 3 (back) faster -> positive pitch
    ((1.05, 0, 1.05, 0), 2, +1),  # clockwise rotors faster -> counter-clockwise (positive) yaw
    ((0, 1.05, 0, 1.05), 2, -1),  # counter-clockwise rotors faster -> negative yaw
]


@pytest.mark.parametrize(
    ("scale", "axis", "sign"),
    SIGN_CASES,
    ids=["roll+_rotor2", "roll-_rotor4", "pitch-_rotor1", "pitch+_rotor3", "yaw+_cw", "yaw-_ccw"],
)
def test_thrust_and_yaw_torque_signs(scale, axis, sign) -> None:
    airframe = Airframe.preset("quad_sim")  # centre of mass at the hub: the sign is the mixer's alone
    factors = np.where(np.array(scale) > 0, scale, 1.0)
    result = simulate_open_loop(airframe, _hover_rpm(airframe) * factors, 0.1)
    rates = result.body_rates[-1]
    assert np.sign(rates[axis]) == sign
    assert abs(rates[axis]) > 10 * np.max(np.abs(np.delete(rates, axis)))
    # Magnitude: the mixer row of the airframe.
    dw2 = (airframe.hover_rotor_speeds_rad_s() * factors) ** 2
    expected_torque = airframe.mixer[1 + axis] @ dw2
    alpha = expected_torque / airframe.mass_properties.inertia[axis, axis]
    assert rates[axis] == pytest.approx(alpha * 0.1, rel=0.02)


def test_callable_rotor_speeds_and_bad_input() -> None:
    airframe = Airframe.preset("quad_sim")
    hover = _hover_rpm(airframe)
    result = simulate_open_loop(airframe, lambda t: hover * (0.0 if t < 0.5 else 1.0), 1.0)
    # Falls for 0.5 s, then hovers at the velocity reached: -g * 0.5.
    assert result.velocity[-1, 2] == pytest.approx(-0.5 * GRAVITY_M_S2, rel=1e-3)
    from swarm.errors import SwarmInputError

    with pytest.raises(SwarmInputError, match="initial_state.attitude"):
        simulate_open_loop(airframe, hover, 1.0, initial_state={"attitude": [0, 0, 0]})
    with pytest.raises(SwarmInputError, match="rotor_speed_rpm"):
        simulate_open_loop(airframe, hover[:3], 1.0)


# ------------------------------------------------------------------------------------------------------
# the swarm diagram: motors, contact, drag, wind
# ------------------------------------------------------------------------------------------------------
def test_motor_step_mean_square_is_exact() -> None:
    w0, u, period, tau = np.array([300.0]), np.array([900.0]), 0.004, np.array([0.04])
    end, mean_sq = motor_step(w0, u, period, tau)
    speed = lambda s: u[0] + (w0[0] - u[0]) * math.exp(-s / tau[0])  # noqa: E731
    assert end[0] == pytest.approx(speed(period), rel=1e-12)
    assert mean_sq[0] == pytest.approx(quad(lambda s: speed(s) ** 2, 0.0, period)[0] / period, rel=1e-12)


def _run(swarm, command, duration, **sim_kwargs):
    simulator = make_simulator(swarm, **sim_kwargs)
    context = simulator.get_mutable_context()
    for name in swarm.command_ports:
        swarm.diagram.GetInputPort(name).FixValue(context, command)
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    return simulator, context


def test_motor_lag_reaches_63_percent_at_the_time_constant() -> None:
    airframe = Airframe.preset("seed")
    swarm = make_swarm_diagram([airframe], [(0, 0, 50.0)], drag=False)
    tau = airframe.propulsion.motor_time_constant_s
    target = np.full(4, 1000.0)
    # The rotor_speed port shows the speed at the latest motor update (updates every motor_period_s).
    _, context = _run(swarm, target, tau + 0.5 * swarm.motor_bank.period_s, initial_rotor_speeds="zero")
    speed = swarm.diagram.GetOutputPort("rotor_speed").Eval(context)
    np.testing.assert_allclose(speed, 1000.0 * (1.0 - math.exp(-1.0)), rtol=1e-9)
    # Saturation: a command above the maximum is clipped.
    _, context = _run(swarm, np.full(4, 1e5), 1.0)
    np.testing.assert_allclose(
        swarm.diagram.GetOutputPort("rotor_speed").Eval(context),
        airframe.propulsion.max_rotor_speed_rad_s,
        rtol=1e-6,
    )


@pytest.mark.parametrize("preset", PRESETS, ids=PRESETS)
def test_swarm_hover_with_motors_and_drag_stays_within_1_mm(preset: str) -> None:
    airframe = Airframe.preset(preset)
    swarm = make_swarm_diagram([airframe, airframe], [(0, 0, 2.0, 0.3), (5.0, 0, 3.0, -1.0)])
    hover = airframe.hover_rotor_speeds_rad_s()
    _, context = _run(swarm, hover, 10.0)
    kin = unpack_states(swarm.states(context))
    np.testing.assert_allclose(kin.position_m, [[0, 0, 2.0], [5.0, 0, 3.0]], atol=1e-3)
    np.testing.assert_allclose(kin.rpy_rad[:, 2], [0.3, -1.0], atol=1e-4)


@pytest.mark.parametrize("preset", PRESETS, ids=PRESETS)
def test_dropped_drone_rests_on_the_ground(preset: str) -> None:
    airframe = Airframe.preset(preset)
    swarm = make_swarm_diagram([airframe], [(0, 0, 1.0)])
    simulator = make_simulator(swarm, initial_rotor_speeds="zero")
    context = simulator.get_mutable_context()
    swarm.diagram.GetInputPort(swarm.command_ports[0]).FixValue(context, np.zeros(4))
    simulator.Initialize()
    lowest = np.inf
    for t in np.arange(0.01, 4.0, 0.01):
        simulator.AdvanceTo(t)
        lowest = min(lowest, unpack_states(swarm.states(context)).position_m[0, 2])
    kin = unpack_states(swarm.states(context))
    # The legs' tips (proxy spheres) end at the lowest point of the drawn components.
    leg_depth = -min(
        p[2] - {"box": c.size_m[-1] / 2, "cylinder": c.size_m[-1] / 2, "sphere": c.size_m[0]}[c.shape]
        for c in airframe.components
        if c.visual
        for p in c.positions_m
    )
    assert kin.position_m[0, 2] == pytest.approx(leg_depth - 0.002, abs=0.003)  # on its legs, 2 mm sink
    assert np.linalg.norm(kin.velocity_m_s[0]) < 1e-2
    # Discrete point contact engages once a leg penetrates, so the first contact step sinks by at most one
    # step's travel at the impact speed (4.2 cm at 10 ms from 1 m: below the hub for quad_sim's 2.5 cm legs).
    v_impact = math.sqrt(2.0 * GRAVITY_M_S2 * (1.0 - leg_depth))
    assert lowest > leg_depth - 0.002 - v_impact * swarm.plant.time_step()
    assert np.max(np.abs(kin.rpy_rad[0, :2])) < 0.02  # level


def test_drone_lands_on_a_building_roof() -> None:
    airframe = Airframe.preset("quad_sim")
    roof = 3.0
    swarm = make_swarm_diagram(
        [airframe],
        [(1.0, 1.0, roof + 0.5)],
        buildings=[BoxObstacle((0.0, 0.0, roof / 2), (6.0, 4.0, roof), 0.4)],
    )
    _, context = _run(swarm, np.zeros(4), 2.0, initial_rotor_speeds="zero")
    z = unpack_states(swarm.states(context)).position_m[0, 2]
    assert roof < z < roof + 0.2


@pytest.mark.parametrize("preset", ["seed"], ids=["seed"])
def test_steady_wind_drag_approaches_wind_speed_analytically(preset: str) -> None:
    airframe = Airframe.preset(preset)
    wind = WindParams(steady_m_s=(3.0, -1.0, 0.0))
    swarm = make_swarm_diagram([airframe], [(0, 0, 20.0)], wind=wind)
    _, context = _run(swarm, airframe.hover_rotor_speeds_rad_s(), 4.0)
    kin = unpack_states(swarm.states(context))
    m = airframe.mass_kg
    c = np.array(airframe.linear_drag_n_s_per_m)
    t = 4.0
    # m dv/dt = -c (v - w): v = w (1 - exp(-c t / m)), x = w (t - m/c (1 - exp(-c t / m))).
    v_ref = np.array(wind.steady_m_s[:2]) * (1.0 - np.exp(-c[:2] * t / m))
    x_ref = np.array(wind.steady_m_s[:2]) * (t - m / c[:2] * (1.0 - np.exp(-c[:2] * t / m)))
    np.testing.assert_allclose(kin.velocity_m_s[0, :2], v_ref, rtol=0.01)
    np.testing.assert_allclose(kin.position_m[0, :2], x_ref, rtol=0.01)
    assert abs(kin.position_m[0, 2] - 20.0) < 0.01


def _wind_after(seed: int, duration: float = 1.0, n: int = 3) -> np.ndarray:
    airframe = Airframe.preset("quad_sim")
    wind = WindParams(steady_m_s=(1.0, 0.0, 0.0), gust_std_m_s=(1.0, 1.0, 0.5), gust_time_constant_s=0.5)
    swarm = make_swarm_diagram(
        [airframe] * n, [(4.0 * i, 0, 10.0) for i in range(n)], wind=wind, seed=seed, collision="none"
    )
    _, context = _run(swarm, airframe.hover_rotor_speeds_rad_s(), duration)
    return np.concatenate(
        [swarm.diagram.GetOutputPort("wind_velocity").Eval(context), swarm.states(context).ravel()]
    )


def test_seeded_wind_is_reproducible_and_seeds_differ() -> None:
    a, b, c = _wind_after(7), _wind_after(7), _wind_after(8)
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a[:9] - c[:9])) > 0.1
    # Gusts are per drone: drones see different wind.
    assert np.max(np.abs(a[0:3] - a[3:6])) > 0.05


def test_rpy_joint_matches_free_body() -> None:
    airframe = Airframe.preset("seed")
    w = airframe.hover_rotor_speeds_rad_s() * np.array([1.0, 1.02, 1.0, 0.99])
    results = []
    for joint in ("quaternion", "rpy"):
        # 4 ms: the two joints' first-order discretisations differ by O(step) (2e-4 rad yaw after 1 s at 10 ms)
        swarm = make_swarm_diagram(
            [airframe], [(0, 0, 5.0, 0.5)], floating_joint=joint, drag=False, time_step=0.004
        )
        _, context = _run(swarm, w, 1.0)
        assert swarm.diagram.GetOutputPort("drone_0.state").size() == swarm.state_size
        results.append(unpack_states(swarm.states(context), joint))
    np.testing.assert_allclose(results[0].position_m, results[1].position_m, atol=1e-4)
    np.testing.assert_allclose(results[0].rpy_rad, results[1].rpy_rad, atol=1e-4)
    np.testing.assert_allclose(results[0].body_rates_rad_s, results[1].body_rates_rad_s, atol=1e-3)


def test_fixed_steps_are_close_to_error_controlled_reference() -> None:
    airframe = Airframe.preset("seed")
    w = airframe.hover_rotor_speeds_rad_s() * np.array([1.01, 1.02, 1.0, 0.99])
    out = []
    reference = {"integrator": "runge_kutta3", "accuracy": 1e-9, "step_s": 0.004}
    for time_step, kwargs in ((0.004, {}), (0.0, {}), (DEFAULT_STEP_S, {}), (0.0, reference)):
        swarm = make_swarm_diagram([airframe], [(0, 0, 20.0)], time_step=time_step)
        _, context = _run(swarm, w, 2.0, **kwargs)
        out.append(unpack_states(swarm.states(context)).position_m[0])
    travelled = np.linalg.norm(out[3] - [0.0, 0.0, 20.0])
    assert travelled > 5.0  # a real manoeuvre
    # Discrete SAP plant and continuous semi-explicit Euler, both at 4 ms: measured 0.2 % (2 cm / 11 m).
    assert np.linalg.norm(out[0] - out[3]) < 0.005 * travelled
    assert np.linalg.norm(out[1] - out[3]) < 0.005 * travelled
    # The default discrete step (10 ms, one per control period): first order, measured 0.53 % (5.8 cm / 11 m).
    assert np.linalg.norm(out[2] - out[3]) < 0.0075 * travelled


TILTED_DROPS = [
    ("seed", 0.0, 1.0, 0.4, -0.3),
    ("quad_sim", 0.0, 3.0, -0.4, 0.35),
    ("quad_sim", 3.0, 1.0, 0.3, 0.3),
]


@pytest.mark.parametrize(
    ("preset", "roof", "height", "roll", "pitch"),
    TILTED_DROPS,
    ids=["seed_ground_1m", "quad_sim_ground_3m", "quad_sim_roof_1m"],
)
def test_tilted_drops_come_to_rest_on_ground_or_roof(preset, roof, height, roll, pitch) -> None:
    # The default discrete SAP plant: an explicit continuous plant with penalty contact diverged on these.
    airframe = Airframe.preset(preset)
    buildings = [BoxObstacle((0.0, 0.0, roof / 2), (6.0, 6.0, roof), 0.3)] if roof > 0 else []
    swarm = make_swarm_diagram([airframe], [(0.5, 0.2, roof + height, roll, pitch, 0.0)], buildings=buildings)
    _, context = _run(swarm, np.zeros(4), 4.0, initial_rotor_speeds="zero")
    kin = unpack_states(swarm.states(context))
    assert roof < kin.position_m[0, 2] < roof + 0.3
    assert np.linalg.norm(kin.velocity_m_s[0]) < 1e-3


@pytest.mark.parametrize(
    ("collision", "time_step"), [("proxy", 0.004), ("proxy", 0.0)], ids=["proxy_discrete", "proxy_continuous"]
)
def test_drones_collide_instead_of_passing_through_each_other(collision: str, time_step: float) -> None:
    airframe = Airframe.preset("seed")
    swarm = make_swarm_diagram(
        [airframe, airframe],
        [(0.0, 0.0, 3.0), (1.0, 0.0, 3.0)],
        collision=collision,
        time_step=time_step,
        drag=False,
    )
    simulator = make_simulator(swarm)
    context = simulator.get_mutable_context()
    for name in swarm.command_ports:
        swarm.diagram.GetInputPort(name).FixValue(context, airframe.hover_rotor_speeds_rad_s())
    swarm.set_drone_state(context, 0, velocity_m_s=[2.0, 0.0, 0.0])
    swarm.set_drone_state(context, 1, velocity_m_s=[-2.0, 0.0, 0.0])
    simulator.Initialize()
    simulator.AdvanceTo(1.0)
    x = unpack_states(swarm.states(context)).position_m[:, 0]
    assert x[0] < x[1]  # without contact they would have swapped sides (x = 2 and -1)
    assert x[1] - x[0] > 0.3


def test_unknown_collision_mode_is_a_clear_error() -> None:
    from swarm.errors import SwarmInputError

    with pytest.raises(SwarmInputError, match="collision: unknown 'mesh'"):
        make_swarm_diagram([Airframe.preset("seed")], [(0, 0, 1)], collision="mesh")


def test_rpy_diagram_linearises_at_hover_to_the_mixer() -> None:
    from pydrake.systems.primitives import Linearize

    airframe = Airframe.preset("quad_sim")
    swarm = make_swarm_diagram(
        [airframe], [(0, 0, 1.0)], floating_joint="rpy", motor_dynamics=False, drag=False, ground=False,
        collision="none", time_step=0.0,
    )  # fmt: skip
    context = swarm.diagram.CreateDefaultContext()
    command = swarm.diagram.GetInputPort("drone_0.rotor_speed_command")
    w = airframe.hover_rotor_speeds_rad_s()
    command.FixValue(context, w)
    lin = Linearize(
        swarm.diagram, context, command.get_index(), swarm.diagram.GetOutputPort("drone_0.state").get_index()
    )
    # Hover is an equilibrium of the rpy state [rpy, p, w, v]; d(accel)/dw = mixer * 2 w / (I, m).
    np.testing.assert_allclose(
        lin.A()[0:3, 6:9], np.eye(3), atol=1e-9
    )  # rpy rates = angular velocity at level
    d_wrench = airframe.mixer * 2.0 * w  # rows thrust, tau_x, tau_y, tau_z
    inertia = airframe.mass_properties.inertia
    np.testing.assert_allclose(lin.B()[6:9], np.linalg.solve(inertia, d_wrench[1:4]), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(lin.B()[11], d_wrench[0] / airframe.mass_kg, rtol=1e-9)
    # Gravity tilts the thrust: d(v_x dot)/d(pitch) = g, d(v_y dot)/d(roll) = -g.
    assert lin.A()[9, 1] == pytest.approx(GRAVITY_M_S2, rel=1e-9)
    assert lin.A()[10, 0] == pytest.approx(-GRAVITY_M_S2, rel=1e-9)


def test_a_sleeping_drone_keeps_its_rest_pose_without_contact_and_wakes_into_the_same_contact() -> None:
    airframe = Airframe.preset("seed")
    swarm = make_swarm_diagram([airframe, airframe], [(0, 0, 0.3), (3.0, 0, 0.3)])
    simulator = make_simulator(swarm, initial_rotor_speeds="zero")
    context = simulator.get_mutable_context()
    for name in swarm.command_ports:
        swarm.diagram.GetInputPort(name).FixValue(context, np.zeros(4))
    simulator.AdvanceTo(2.0)
    rest = swarm.states(context).copy()
    contacts = swarm.plant.get_contact_results_output_port()
    assert contacts.Eval(swarm.plant_context(context)).num_point_pair_contacts() == 8  # four legs each
    swarm.set_asleep(context, 0, True)
    assert swarm.is_asleep(context, 0) and not swarm.is_asleep(context, 1)
    simulator.AdvanceTo(3.0)
    x = swarm.states(context)
    np.testing.assert_array_equal(x[0, :7], rest[0, :7])  # the pose is kept exactly
    assert np.abs(x[0, 7:]).max() == 0.0
    assert contacts.Eval(swarm.plant_context(context)).num_point_pair_contacts() == 4  # only drone 1's legs
    swarm.set_asleep(context, 0, False)
    simulator.AdvanceTo(4.0)
    x = swarm.states(context)
    assert contacts.Eval(swarm.plant_context(context)).num_point_pair_contacts() == 8
    np.testing.assert_allclose(x[0, 4:7], rest[0, 4:7], atol=1e-5)  # no transient on waking
    np.testing.assert_allclose(
        x[0, 4:7], x[1, 4:7] - [3.0, 0.0, 0.0], atol=1e-5
    )  # as the one that never slept
    # Hover speeds after waking: it takes off.
    for name in swarm.command_ports:
        swarm.diagram.GetInputPort(name).FixValue(context, 1.2 * airframe.hover_rotor_speeds_rad_s())
    simulator.AdvanceTo(5.0)
    assert swarm.states(context)[0, 6] > 0.5


def test_sleeping_needs_the_discrete_plant() -> None:
    from swarm.errors import SwarmInputError

    swarm = make_swarm_diagram([Airframe.preset("seed")], [(0, 0, 1)], time_step=0.0)
    with pytest.raises(SwarmInputError, match="set_asleep: needs the discrete plant"):
        swarm.set_asleep(swarm.diagram.CreateDefaultContext(), 0, True)
