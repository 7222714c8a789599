"""Flight control: gains as data, the pure vectorised law, the Drake wrapper's parity, the AC scenario."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from swarm.agents import control as law
from swarm.agents.step_metrics import overshoot_pct, settling_time, steady_state_error
from swarm.errors import SwarmInputError
from swarm.world import rigid_body as rb
from swarm.world.airframe import Airframe

DATA = Path(__file__).parent / "data" / "control"
PRESETS = ["seed", "quad_sim"]


def test_quad_sim_inner_gains_are_reference_7s():
    g = law.ControlGains.preset("quad_sim")
    assert (g.altitude.kp, g.altitude.ki, g.altitude.kd) == (2.0, 1.1, 3.3)
    assert (g.roll.kp, g.roll.ki, g.roll.kd) == (2.0, 1.1, 1.2) == (g.pitch.kp, g.pitch.ki, g.pitch.kd)
    assert (g.yaw.kp, g.yaw.ki, g.yaw.kd) == (4.0, 0.5, 3.5)
    assert g.integrator_limit == 1.0 and math.isclose(math.degrees(g.max_tilt_rad), 12.0)
    # the outer loop as published, with the structure of reference [7]'s Simulink "Position Controller"
    assert (g.position_kp, g.position_kd, g.outer_structure) == (0.32, 0.10, "reference_7")
    assert law.ControlGains.preset("seed").outer_structure == "pd"


def _hand_reference_7(states: np.ndarray, waypoint: np.ndarray, rb_params: rb.RigidBodyParams) -> np.ndarray:
    """(N, 2) roll, pitch commands of reference [7]'s position loop computed by hand (its block diagram)."""
    from scipy.spatial.transform import Rotation

    w_hover = rb_params.hover_rotor_speeds_rad_s()[None, :]
    out = []
    for x in states:
        roll, pitch, yaw = x[3:6]

        def body_uv(state):
            r_wb = Rotation.from_euler("ZYX", state[[5, 4, 3]]).as_matrix()
            return (r_wb.T @ state[6:9])[:2]

        # "Error Rotations": world error rotated by yaw; it is the desired body velocity
        e = waypoint[:2] - x[:2]
        e_b = np.array(
            [math.cos(yaw) * e[0] + math.sin(yaw) * e[1], -math.sin(yaw) * e[0] + math.cos(yaw) * e[1]]
        )
        u, v = body_uv(x)
        # the derivative block on U, V: central difference along the project's rigid-body dynamics
        xdot = rb.state_derivative(rb_params, x[None, :], w_hover)[0]
        h = 1e-6
        du, dv = (body_uv(x + h * xdot) - body_uv(x - h * xdot)) / (2 * h)
        lim = math.radians(12.0)
        theta = np.clip(0.32 * (e_b[0] - u) - 0.10 * du, -lim, lim)
        phi = np.clip(-(0.32 * (e_b[1] - v) - 0.10 * dv), -lim, lim)
        out.append([phi, theta])
    return np.array(out)


def test_reference_7_position_loop_matches_a_hand_computation():
    """quad_sim's outer loop against the formula of reference [7]'s block diagram, for level, yawed, tilted,
    spinning and saturated drones (with and without drag)."""
    g = law.ControlGains.preset("quad_sim")
    waypoint = np.array([1.5, -0.8, 3.0])
    states = rb.hover_state(4, np.array([0.0, 0.0, 2.0]))
    states[1, 5] = math.radians(60.0)  # yawed, moving
    states[1, 6:9] = [0.4, -0.3, 0.1]
    states[2, 3:6] = [0.05, -0.03, -2.5]  # tilted, spinning, yawed the other way
    states[2, 6:12] = [-0.2, 0.5, -0.1, 0.1, 0.2, -0.3]
    states[3, 0:2] = [-20.0, 10.0]  # far away: both commands saturate
    states[3, 5] = 0.3
    for drag in ((0.0, 0.0, 0.0), (0.3, 0.4, 0.5)):
        af = Airframe.preset("quad_sim").replace(linear_drag_n_s_per_m=drag)  # centre of mass at the hub
        params = law.ControlParams.from_airframe(af)
        expected = _hand_reference_7(states, waypoint, rb.RigidBodyParams.from_airframe(af))
        sp = law.Setpoint.position(np.tile(waypoint, (4, 1)), 0.0)
        _, _, _, tel = law.evaluate(g, params, law.ControllerState.zeros(4), states, sp)
        np.testing.assert_allclose(tel.attitude_command_rad, expected, atol=1e-8)
        assert np.all(np.abs(tel.attitude_command_rad[3]) == pytest.approx(math.radians(12.0)))
    # the PD reading of the same gains differs (no acceleration term, 0.10 of velocity damping)
    pd = law.attitude_command(
        g.replace(outer_structure="pd"), states, np.tile([*waypoint, 0.0], (4, 1)), np.zeros((4, 4)), sp
    )
    assert np.abs(pd[:3] - expected[:3]).max() > 0.01


def test_outer_structure_in_the_gains_file_is_checked(tmp_path):
    text = law.ControlGains.preset("quad_sim").to_toml()
    assert 'structure = "reference_7"' in text
    assert law.ControlGains.from_dict(tomllib.loads(text)).outer_structure == "reference_7"
    path = tmp_path / "bad.toml"
    path.write_text(text.replace('structure = "reference_7"', 'structure = "pid"'))
    with pytest.raises(SwarmInputError, match=r"outer\.structure: unknown structure 'pid'"):
        law.ControlGains.from_file(path)
    path.write_text(text.replace("[outer]", "[outer]\ncommand_rate_weight = 1.0"))
    with pytest.raises(SwarmInputError, match="no command-rate feed-forward"):
        law.ControlGains.from_file(path)


def test_seed_gains_are_the_loop_shaping_design():
    from verification.tuning import SEED_FEEDFORWARD, design_seed_gains

    shipped = law.ControlGains.preset("seed")
    designed = design_seed_gains()
    np.testing.assert_array_equal(shipped.loop_array(), designed.loop_array())
    np.testing.assert_array_equal(shipped.integrator_limits(), [2.5, 1.0, 1.0, 1.0])
    assert (shipped.position_kp, shipped.position_kd) == (designed.position_kp, designed.position_kd)
    assert shipped.feedforward == SEED_FEEDFORWARD and shipped.command_rate_weight == 1.0
    assert math.isclose(math.degrees(shipped.max_tilt_rad), 28.0)
    # the design's point: crossover a * kd at 4 rad/s (altitude) and 8 rad/s (roll, pitch), outer wo = g kd = 2
    crossover = law.channel_authority(Airframe.preset("seed"))[:3] * shipped.loop_array()[2, :3]
    np.testing.assert_allclose(crossover, [4.0, 8.0, 8.0], rtol=1e-3)
    assert math.isclose(9.80665 * shipped.position_kd, 2.0, rel_tol=1e-3)
    # yaw stays reference [7]'s loop, authority-matched
    ref = law.match_authority(
        law.ControlGains.preset("quad_sim"), Airframe.preset("quad_sim"), Airframe.preset("seed"), "seed"
    )
    np.testing.assert_allclose(shipped.loop_array()[:, 3], ref.loop_array()[:, 3], rtol=1e-3)


def test_altitude_authority_matches_the_channel_authority():
    for name in PRESETS:
        af = Airframe.preset(name)
        assert math.isclose(
            law.ControlParams.from_airframe(af).altitude_authority_m_s2_per_pct,
            float(law.channel_authority(af)[0]),
            rel_tol=1e-4,
        )


def test_gains_round_trip_and_bad_file(tmp_path):
    g = law.ControlGains.preset("seed")
    path = tmp_path / "g.toml"
    path.write_text(g.to_toml())
    assert law.ControlGains.from_file(path).loop_array().tolist() == g.loop_array().tolist()
    path.write_text(g.to_toml().replace("[loops.yaw]", "[loops.yawn]"))
    with pytest.raises(SwarmInputError, match=r"loops\.yaw: missing"):
        law.ControlGains.from_file(path)
    with pytest.raises(SwarmInputError, match="no gains for preset"):
        law.ControlGains.preset("nope")


@pytest.mark.parametrize("name", PRESETS, ids=PRESETS)
def test_hover_is_an_equilibrium_of_law_and_dynamics(name):
    af = Airframe.preset(name)
    params = law.ControlParams.from_airframe(af)
    g = law.ControlGains.preset(name)
    states = rb.hover_state(3, np.array([1.0, -2.0, 4.0]))
    sp = law.Setpoint.position(states[:, :3])
    cs, cmd = law.step(g, params, law.ControllerState.zeros(3), states, sp)
    np.testing.assert_allclose(cmd, np.tile(params.trim_rotor_speed_rad_s, (3, 1)), rtol=1e-12)
    deriv = rb.state_derivative(rb.RigidBodyParams.from_airframe(af), states, cmd)
    assert np.abs(deriv).max() < 1e-9
    assert math.isclose(
        float(np.mean(np.array(params.trim_rotor_speed_rad_s) ** 2)),
        af.hover_rotor_speed_rad_s() ** 2,
        rel_tol=1e-9,
    )


@pytest.mark.parametrize("name", PRESETS, ids=PRESETS)
def test_throttle_map_matches_the_airframes(name):
    af = Airframe.preset(name)
    params = law.ControlParams.from_airframe(af)
    u = np.linspace(-10, 110, 241)
    np.testing.assert_allclose(
        params.speed_for_throttle(u), af.propulsion.speed_for_throttle(u / 100), rtol=1e-12
    )


def test_mixing_signs_follow_the_physics():
    """A positive roll/pitch/yaw channel must produce a positive torque about that axis (about the CoM)."""
    af = Airframe.preset("seed")
    params = law.ControlParams.from_airframe(af)
    alloc = rb.RigidBodyParams.from_airframe(af).allocation_about_com()
    sp = law.Setpoint.position(np.zeros((1, 3)))
    for ch in range(1, 4):
        v = np.zeros((1, 4))
        v[0, ch] = 1.0
        w = params.speed_for_throttle(law.mix(params, v, sp))
        w0 = np.array([params.trim_rotor_speed_rad_s])
        wrench = alloc @ (w[0] ** 2 - w0[0] ** 2)
        assert wrench[ch] > 0 and np.abs(np.delete(wrench[1:], ch - 1)).max() < 0.05 * wrench[ch]


def test_commands_stay_within_motor_limits_and_raw_mode_passes_through():
    af = Airframe.preset("quad_sim")
    params = law.ControlParams.from_airframe(af)
    g = law.ControlGains.preset("quad_sim")
    states = rb.hover_state(2, np.zeros(3))
    states[:, 3] = [1.2, -1.2]  # large roll errors saturate the mixer
    sp = law.Setpoint.position(np.array([[0, 0, 50.0], [0, 0, -50.0]]))
    _, cmd = law.step(g, params, law.ControllerState.zeros(2), states, sp)
    assert cmd.min() >= 0 and cmd.max() <= af.propulsion.max_rotor_speed_rad_s
    raw = law.Setpoint.rotor_speeds(np.array([[100.0, -5.0, 5000.0, 300.0]]))
    _, cmd = law.step(g, params, law.ControllerState.zeros(1), states[:1], raw)
    np.testing.assert_allclose(cmd, [[100.0, 0.0, af.propulsion.max_rotor_speed_rad_s, 300.0]])


def _channels_of(params: law.ControlParams, throttle: np.ndarray) -> np.ndarray:
    """(N, 4) collective, roll, pitch, yaw content of motor throttles (the mixing matrix inverted)."""
    return np.linalg.solve(np.array(params.mixing), throttle.T).T


def test_desaturation_is_the_plain_mix_inside_the_motor_range():
    params = law.ControlParams.from_airframe(Airframe.preset("seed"))
    rng = np.random.default_rng(3)
    v = rng.normal(scale=[5.0, 3.0, 3.0, 8.0], size=(50, 4))
    sp = law.Setpoint.position(np.zeros((50, 3)))
    mixed = law.mix(params, v, sp)
    assert mixed.min() > params.throttle_cutoff_pct and mixed.max() < 100.0
    np.testing.assert_allclose(law.desaturate(params, v, sp), mixed, rtol=0, atol=1e-12)


def test_desaturation_matches_px4s_airmode_off_mixer_by_hand():
    """Trim 50 %, cutoff 2 %, plus mixing (roll 0 +1 0 -1, pitch -1 0 +1 0, yaw + - + -), worked by hand:

    1. yaw -60: plain mix (-10, 110, -10, 110); yaw is desaturated against [2, 114.7] (100 % + 15 % of the
       range): the low motors need +12 -> (2, 98, 2, 98), yaw cut to -48.
    2. roll 60, yaw 20: without yaw (50, 110, 50, -10); the collective would have to rise (+12 - 10 = +2):
       never; along roll's (0, 1, 0, -1) motor 2 needs -10 and motor 4 (2 + 10) / -1 = -12: the most negative
       plus the most positive (none) -> -12 -> (50, 98, 50, 2); yaw +20 would take motor 4 to -18: yaw gives
       up all of it -> (50, 98, 50, 2).
    3. collective +60, pitch 10: (100, 110, 120, 110); the collective comes down by 20 -> (80, 90, 100, 90).
    """
    params = law.ControlParams.from_airframe(Airframe.preset("seed"))
    params = law.ControlParams(
        **{**params.__dict__, "trim_throttle_pct": (50.0,) * 4, "throttle_cutoff_pct": 2.0}
    )
    assert np.array(params.mixing)[:, 1:].T.tolist() == [[0, 1, 0, -1], [-1, 0, 1, 0], [1, -1, 1, -1]]
    sp = law.Setpoint.position(np.zeros((3, 3)))
    v = np.array([[0.0, 0.0, 0.0, -60.0], [0.0, 60.0, 0.0, 20.0], [60.0, 0.0, 10.0, 0.0]])
    np.testing.assert_allclose(law.mix(params, v, sp)[0], [-10.0, 110.0, -10.0, 110.0])
    expected = [[2.0, 98.0, 2.0, 98.0], [50.0, 98.0, 50.0, 2.0], [80.0, 90.0, 100.0, 90.0]]
    np.testing.assert_allclose(law.desaturate(params, v, sp), expected, atol=1e-12)


def test_desaturation_gives_up_yaw_first_then_keeps_roll_pitch_over_the_collective():
    """Yaw saturating: roll, pitch and collective kept exactly, yaw cut to what fits (a motor at a bound).
    The collective saturating at the top: lowered, roll and pitch kept. Low collective: never raised (airmode
    off); roll gives way. Every command ends inside the motors' range."""
    params = law.ControlParams.from_airframe(Airframe.preset("seed"))
    lo = params.throttle_cutoff_pct
    sp = law.Setpoint.position(np.zeros((3, 3)))
    v = np.array(
        [
            [0.0, 3.0, -2.0, -40.0],  # yaw far beyond the trim's room below (trim about 37 %)
            [70.0, 5.0, 0.0, 0.0],  # collective above 100 %
            [-30.0, 10.0, 0.0, 0.0],  # collective near the cutoff with a roll demand
        ]
    )
    mixed, out = law.mix(params, v, sp), law.desaturate(params, v, sp)
    assert (np.any((mixed > 100) | (mixed < lo), axis=1)).all()  # every case saturates the plain mix
    assert out.min() >= lo - 1e-9 and out.max() <= 100.0 + 1e-9
    trim = _channels_of(params, np.array([params.trim_throttle_pct]))[0]
    got = _channels_of(params, out) - trim  # channel content added to the trim
    # yaw: collective, roll and pitch exact; yaw same sign, smaller, as large as fits (a motor at the cutoff)
    np.testing.assert_allclose(got[0, :3], v[0, :3], atol=1e-9)
    assert -40.0 < got[0, 3] < -20.0 and math.isclose(out[0].min(), lo)
    # collective at the top: lowered until the highest motor is at 100 %, roll kept
    np.testing.assert_allclose(got[1, 1:], v[1, 1:], atol=1e-9)
    assert got[1, 0] < 70.0 and math.isclose(out[1].max(), 100.0)
    # collective low: kept (not raised), roll reduced until the lowest motor is at the cutoff
    assert math.isclose(got[2, 0], v[2, 0], abs_tol=1e-9) and 0.0 < got[2, 1] < 10.0
    assert math.isclose(out[2].min(), lo)


def test_integrators_clamp_and_freeze_under_saturation():
    af = Airframe.preset("quad_sim")
    params = law.ControlParams.from_airframe(af)
    g = law.ControlGains.preset("quad_sim")
    states = rb.hover_state(1, np.zeros(3))
    cs = law.ControllerState.zeros(1)
    sp = law.Setpoint.position(np.array([[0.0, 0.0, 0.3]]))  # small altitude error: no saturation
    for _ in range(400):
        cs, _ = law.step(g, params, cs, states, sp)
    assert math.isclose(cs.integrator[0, 0], 1.0)  # 0.3 m x 4 s would be 1.2: clamped at +-1
    sp_big = law.Setpoint.position(np.array([[0.0, 0.0, 100.0]]))  # saturates the motors: no integration
    cs2, _ = law.step(g, params, law.ControllerState.zeros(1), states, sp_big)
    cs2, _ = law.step(g, params, cs2, states, sp_big)
    assert cs2.integrator[0, 0] == 0.0


def test_setpoint_vector_round_trip_and_validation():
    sp = law.Setpoint.velocity(np.array([[1.0, 2.0, 0.5], [0, 0, 0]]), 0.3, body_frame=True)
    back = law.Setpoint.from_vector(sp.to_vector(), 2)
    for name, _ in law.SETPOINT_FIELDS:
        np.testing.assert_array_equal(
            np.asarray(getattr(back, name), float), np.asarray(getattr(sp, name), float)
        )
    bad = law.Setpoint.from_vector(np.where(np.arange(law.SETPOINT_SIZE) == 0, 9.0, 0.0), 1)
    with pytest.raises(SwarmInputError, match=r"setpoint\.mode\[0\]: unknown mode"):
        bad.validate()


def test_velocity_mode_tracks_5_m_s_in_world_and_body_frames():
    """The env's velocity actions: 5 m/s world-frame, and a body-frame command while turning at 0.3 rad/s."""
    from verification.stability import simulate_nonlinear

    af = Airframe.preset("seed")
    g = law.ControlGains.preset("seed")
    states = rb.hover_state(2, np.array([0.0, 0.0, 10.0]))
    world = law.Setpoint.velocity(np.array([[5.0, 0.0, 0.0]]))
    body = law.Setpoint.velocity(np.array([[4.0, 2.0, 0.5]]), 0.3, body_frame=True)
    sp = law.Setpoint(
        **{
            k: np.concatenate([np.asarray(getattr(world, k)), np.asarray(getattr(body, k))])
            for k in world.__dict__
        }
    )
    final, _, log = simulate_nonlinear(af, g, states, sp, 6.0, record=True)
    x = np.array([entry[0] for entry in log])
    t = np.arange(len(x)) * g.period_s
    np.testing.assert_allclose(final[0, 6:9], [5.0, 0.0, 0.0], atol=0.02)
    assert t[np.argmax(x[:, 0, 6] > 0.95 * 5.0)] < 2.5  # 95 % of 5 m/s within 2.5 s
    assert abs(final[0, 2] - 10.0) < 0.02 and np.abs(x[:, 0, 2] - 10.0).max() < 0.05  # altitude held
    c, s_ = np.cos(final[1, 5]), np.sin(final[1, 5])
    heading_v = [c * final[1, 6] + s_ * final[1, 7], -s_ * final[1, 6] + c * final[1, 7], final[1, 8]]
    np.testing.assert_allclose(heading_v, [4.0, 2.0, 0.5], atol=0.1)
    assert abs(final[1, 11] - 0.3) < 0.02


def test_discrete_derivative_reads_a_ramp_exactly():
    """The filtered derivative of the 100 Hz law reads a climbing drone's rate as its true velocity."""
    af = Airframe.preset("seed")
    params = law.ControlParams.from_airframe(af)
    g = law.ControlGains.preset("quad_sim")
    sp = law.Setpoint.attitude(np.zeros((1, 3)), altitude_m=5.0)
    cs = law.ControllerState.zeros(1)
    for k in range(30):
        states = rb.hover_state(1, np.array([0.0, 0.0, 5.0 + 0.7 * k * g.period_s]))
        rate = law.measurement_rate(
            g, states, np.where(cs.initialised[:, None], cs.filtered, states[:, [2, 3, 4, 5]])
        )
        cs, _ = law.step(g, params, cs, states, sp)
    assert abs(rate[0, 0] - 0.7) < 1e-9


def test_seed_mission_steps_settle_as_stated():
    """1 m and 1.5 m steps, a diagonal climb and a 70 m leg, against the golden table (and the mission targets)."""
    from verification.tuning import mission_steps

    stated = {r["name"]: r for r in json.loads((DATA / "seed_mission_steps.json").read_text())["steps"]}
    rows = {r["name"]: r for r in mission_steps()}
    for name, row in rows.items():
        assert row["settling_time_s"] <= stated[name]["settling_time_s"] + 0.011, (name, row)
        assert row["overshoot_pct"] <= stated[name]["overshoot_pct"] + 0.05, (name, row)
    assert rows["x 1 m"]["settling_time_s"] < 3.0 and rows["x 1 m"]["overshoot_pct"] < 1.0
    assert rows["z 1.5 m"]["settling_time_s"] < 2.5
    assert rows["x 70 m leg"]["settling_time_s"] < 70.0 / 5.0 + 1.0  # cruising at the 5 m/s limit
    assert rows["x 70 m leg"]["max_speed_m_s"] < 5.25


def test_vectorised_law_equals_per_drone_calls():
    af = Airframe.preset("seed")
    params = law.ControlParams.from_airframe(af)
    g = law.ControlGains.preset("seed")
    rng = np.random.default_rng(3)
    states = rb.hover_state(4, np.array([0, 0, 3.0])) + rng.normal(scale=0.1, size=(4, 12))
    sp = law.Setpoint.position(rng.normal(size=(4, 3)), rng.normal(size=4))
    sp = law.Setpoint(**{**sp.__dict__, "mode": np.array([0, 0, 3, 4])})
    cs_all, cmd_all = law.step(g, params, law.ControllerState.zeros(4), states, sp)
    for i in range(4):
        one = law.Setpoint(**{k: np.asarray(v)[i : i + 1] for k, v in sp.__dict__.items()})
        cs_i, cmd_i = law.step(g, params, law.ControllerState.zeros(1), states[i : i + 1], one)
        np.testing.assert_allclose(cmd_all[i], cmd_i[0], rtol=1e-12)
        np.testing.assert_allclose(cs_all.integrator[i], cs_i.integrator[0], rtol=1e-12)


@pytest.mark.parametrize("name", PRESETS, ids=PRESETS)
def test_pure_dynamics_equal_drakes_multibody_plant(name):
    from verification.closed_loop import build_plant, set_hover

    af = Airframe.preset(name)
    handles = build_plant(af)
    ctx = handles.diagram.CreateDefaultContext()
    rng = np.random.default_rng(1)
    states = rb.hover_state(1, np.array([0, 0, 5.0])) + rng.normal(scale=0.3, size=(1, 12))
    w = np.array([law.ControlParams.from_airframe(af).trim_rotor_speed_rad_s]) + rng.normal(
        scale=30, size=(1, 4)
    )
    set_hover(handles, ctx, states, w)
    handles.diagram.GetInputPort("rotor_speed_commands").FixValue(ctx, w[0])
    plant_ctx = handles.diagram.GetSubsystemContext(handles.plant, ctx)
    xdot = handles.plant.EvalTimeDerivatives(plant_ctx).CopyToVector()
    mine = rb.state_derivative(rb.RigidBodyParams.from_airframe(af), states, w)[0]
    rot = rb.rpy_to_rotation(states[:, 3:6])[0]
    np.testing.assert_allclose(xdot[9:12], mine[6:9], rtol=1e-6, atol=1e-6)  # origin acceleration
    np.testing.assert_allclose(xdot[6:9], rot @ mine[9:12], rtol=1e-6, atol=1e-6)  # angular acceleration
    np.testing.assert_allclose(xdot[0:3], mine[3:6], rtol=1e-9, atol=1e-12)  # Euler rates


def test_leaf_system_equals_pure_law():
    from swarm.agents.control_system import DiscreteCascadedController

    af = Airframe.preset("seed")
    params = law.ControlParams.from_airframe(af)
    g = law.ControlGains.preset("seed")
    n = 3
    system = DiscreteCascadedController(g, params, n)
    ctx = system.CreateDefaultContext()
    rng = np.random.default_rng(7)
    cs = law.ControllerState.zeros(n)
    sp = law.Setpoint.position(rng.normal(size=(n, 3)), rng.normal(size=n))
    system.GetInputPort("setpoint").FixValue(ctx, sp.to_vector())
    for _ in range(5):
        states = rb.hover_state(n, np.array([0, 0, 2.0])) + rng.normal(scale=0.2, size=(n, 12))
        system.GetInputPort("drone_states").FixValue(ctx, states.reshape(-1))
        update = system.EvalUniquePeriodicDiscreteUpdate(ctx)
        ctx.SetDiscreteState(update.get_vector().CopyToVector())
        cs, cmd = law.step(g, params, cs, states, sp)
        out = system.GetOutputPort("rotor_speed_commands").Eval(ctx)
        np.testing.assert_allclose(out, cmd.reshape(-1), rtol=1e-13)
        np.testing.assert_allclose(system.controller_state(ctx).to_vector(), cs.to_vector(), rtol=1e-13)


def test_step_metrics_on_a_known_response():
    t = np.linspace(0, 10, 10001)
    y = 1 - np.exp(-t)  # first order, tau = 1 s: 2 % settling at ln(50) = 3.912 s, no overshoot
    assert abs(settling_time(t, y, 1.0, 0.0) - math.log(50)) < 2e-3
    assert overshoot_pct(y, 1.0, 0.0) == 0.0
    zeta, wn = 0.5, 2.0
    wd = wn * math.sqrt(1 - zeta**2)
    y2 = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    assert abs(overshoot_pct(y2, 1.0, 0.0) - 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))) < 0.01
    assert steady_state_error(y2, 1.0) < 1e-3


def test_quad_sim_attitude_scenario_settles_within_the_stated_time():
    from swarm.figures.control import attitude_scenario

    stated = json.loads((DATA / "ac_quad_sim_settling.json").read_text())["settling_time_s"]
    af = Airframe.preset("quad_sim")
    g = law.ControlGains.preset("quad_sim")
    run, rows = attitude_scenario(af, g)
    by_name = {r.signal: r for r in rows}
    for angle in ("roll", "pitch", "yaw"):
        ts = by_name[angle].settling_time_s
        assert not math.isnan(ts), f"{angle} did not settle to 2 %"
        assert ts <= stated[angle] + g.period_s + 1e-9, (
            f"{angle} settled in {ts} s, report states {stated[angle]}"
        )
        final = np.degrees(run["drone_states"][-1, 3 + ("roll", "pitch", "yaw").index(angle)])
        assert abs(final) <= 0.02 * abs(by_name[angle].initial)
    cmd = run["rotor_speed_commands"]
    assert cmd.min() >= 0.0 and cmd.max() <= af.propulsion.max_rotor_speed_rad_s + 1e-9


# ------------------------------------------------------------------------------------------------------
# payload-aware feed-forward
# ------------------------------------------------------------------------------------------------------
def _payload_rigid_body(af: Airframe, payload_kg: float) -> rb.RigidBodyParams:
    """The airframe's rigid body carrying ``payload_kg`` (point mass 5 cm below the centre of mass)."""
    mp = af.with_payload_mass_properties(payload_kg)
    base = rb.RigidBodyParams.from_airframe(af)
    return rb.RigidBodyParams(
        **{
            **base.__dict__,
            "mass_kg": float(mp.mass_kg),
            "com_m": tuple(float(c) for c in mp.com),
            "inertia_kg_m2": tuple(tuple(float(v) for v in row) for row in mp.inertia),
        }
    )


@pytest.mark.parametrize("name", PRESETS, ids=PRESETS)
def test_hover_trim_follows_each_drones_mass(name):
    af = Airframe.preset(name)
    ctrl = law.CascadedPID.for_airframe(af)
    payloads = np.array([0.0, 0.4, 1.0])
    states = rb.hover_state(3, np.array([0.0, 0.0, 3.0]))
    sp = law.Setpoint.position(states[:, :3])
    _, cmd = ctrl.step(ctrl.initial_state(3), states, sp, payload_kg=payloads)
    for i, p in enumerate(payloads):  # the hover rotor speeds of the loaded airframe, to rounding
        np.testing.assert_allclose(cmd[i], af.hover_rotor_speeds_rad_s(p), rtol=1e-9)
        deriv = rb.state_derivative(_payload_rigid_body(af, p), states[i : i + 1], cmd[i : i + 1])
        assert np.abs(deriv).max() < 1e-8
    trim = ctrl.params.trim_throttle_for_mass(ctrl.airframe_mass_kg + payloads)
    ratio = (ctrl.airframe_mass_kg + payloads) / ctrl.airframe_mass_kg
    if ctrl.params.throttle_map == "thrust_linear":  # throttle proportional to thrust: trim ~ weight
        np.testing.assert_allclose(trim / trim[:1], np.broadcast_to(ratio[:, None], (3, 4)), rtol=1e-12)
    else:  # speed-linear: rotor speed ~ sqrt(weight)
        w = ctrl.params.speed_for_throttle(trim)
        np.testing.assert_allclose(w / w[:1], np.broadcast_to(np.sqrt(ratio)[:, None], (3, 4)), rtol=1e-12)
    # mass_kg and payload_kg are two spellings of the same call; None is the airframe's mass
    _, cmd_m = ctrl.step(ctrl.initial_state(3), states, sp, mass_kg=ctrl.airframe_mass_kg + payloads)
    np.testing.assert_array_equal(cmd, cmd_m)
    _, cmd_0 = ctrl.step(ctrl.initial_state(3), states, sp)
    np.testing.assert_array_equal(cmd_0[0], cmd[0])


def test_bad_mass_arguments_are_named():
    ctrl = law.CascadedPID.for_airframe(Airframe.preset("seed"))
    states = rb.hover_state(2)
    sp = law.Setpoint.position(states[:, :3])
    cs = ctrl.initial_state(2)
    with pytest.raises(SwarmInputError, match=r"^payload_kg: .*give \(N,\) kg >= 0"):
        ctrl.step(cs, states, sp, payload_kg=[0.5, -0.1])
    with pytest.raises(SwarmInputError, match=r"^payload_kg: "):
        ctrl.step(cs, states, sp, payload_kg=[0.5, 0.1, 0.2])
    with pytest.raises(SwarmInputError, match=r"^mass_kg: .*give \(N,\) kg > 0"):
        ctrl.step(cs, states, sp, mass_kg=[1.4, 0.0])
    with pytest.raises(SwarmInputError, match=r"^mass_kg: both mass_kg and payload_kg given"):
        ctrl.step(cs, states, sp, mass_kg=1.4, payload_kg=0.0)


def test_leaf_system_mass_port_equals_pure_law():
    from swarm.agents.control_system import DiscreteCascadedController

    af = Airframe.preset("seed")
    params = law.ControlParams.from_airframe(af)
    g = law.ControlGains.preset("seed")
    n = 2
    mass = params.mass_kg + np.array([0.3, 1.0])
    system = DiscreteCascadedController(g, params, n)
    ctx = system.CreateDefaultContext()
    rng = np.random.default_rng(11)
    sp = law.Setpoint.position(rng.normal(size=(n, 3)))
    system.GetInputPort("setpoint").FixValue(ctx, sp.to_vector())
    system.GetInputPort("mass_kg").FixValue(ctx, mass)
    cs = law.ControllerState.zeros(n)
    for _ in range(3):
        states = rb.hover_state(n, np.array([0, 0, 2.0])) + rng.normal(scale=0.2, size=(n, 12))
        system.GetInputPort("drone_states").FixValue(ctx, states.reshape(-1))
        ctx.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector().CopyToVector())
        cs, cmd = law.step(g, params, cs, states, sp, mass_kg=mass)
        out = system.GetOutputPort("rotor_speed_commands").Eval(ctx)
        np.testing.assert_allclose(out, cmd.reshape(-1), rtol=1e-13)


def _takeoff_rigid_body(af: Airframe, payloads: np.ndarray, target_m: float, horizon_s: float) -> np.ndarray:
    """z(t) (steps, N) of drones starting at rest with rotors stopped at z = 0 (a ground that only pushes)."""
    ctrl = law.CascadedPID.for_airframe(af)
    bodies = [_payload_rigid_body(af, p) for p in payloads]
    n = len(payloads)
    x = rb.hover_state(n)
    w = np.zeros((n, 4))
    sp = law.Setpoint.position(np.tile([0.0, 0.0, target_m], (n, 1)))
    cs = ctrl.initial_state(n)
    dt = ctrl.gains.period_s
    zs = []
    for _ in range(int(round(horizon_s / dt))):
        cs, cmd = ctrl.step(cs, x, sp, payload_kg=payloads)
        for i, body in enumerate(bodies):
            xi, wi = x[i : i + 1], w[i : i + 1]
            for _ in range(4):
                xi, wi = rb.rk4_step(body, xi, wi, cmd[i : i + 1], dt / 4)
                if xi[0, 2] < 0.0:  # resting on the ground
                    xi[0, 2], xi[0, 8] = 0.0, max(xi[0, 8], 0.0)
            x[i], w[i] = xi[0], wi[0]
        zs.append(x[:, 2].copy())
    return np.array(zs)


def test_loaded_seed_drones_take_off_and_hold_altitude():
    af = Airframe.preset("seed")
    payloads = np.array([0.0, 0.5, 1.0])
    z = _takeoff_rigid_body(af, payloads, 1.8, 8.0)
    after = z[int(round(5.0 / 0.01)) :]
    assert np.abs(after - 1.8).max() < 0.05, np.abs(after - 1.8).max(axis=0)
    # the same closed-loop dynamics whatever the payload (feed-forward and gain schedule follow the mass)
    np.testing.assert_allclose(z[:, 2], z[:, 0], atol=0.03)


def test_loaded_seed_takes_off_in_drakes_swarm_world():
    from swarm.world.plant import lowest_point_m, make_simulator, make_swarm_diagram, unpack_states

    af = Airframe.preset("seed")
    payload = 1.0
    z0 = -lowest_point_m(af) + 0.002  # resting on its legs (2 mm contact sink), as the env starts drones
    world = make_swarm_diagram([af], [(0.0, 0.0, z0)], command_ports="stacked")
    sim = make_simulator(world, initial_rotor_speeds="zero")
    ctx = sim.get_mutable_context()
    body = world.plant.get_body(world.body_indices[0])
    plant_ctx = world.plant_context(ctx)
    body.SetMass(plant_ctx, body.get_mass(plant_ctx) + payload)  # as the env carries cargo
    ctrl = law.CascadedPID.for_airframe(af)
    sp = law.Setpoint.position(np.array([[0.0, 0.0, 1.8]]))
    cs = ctrl.initial_state(1)
    port = world.diagram.GetInputPort("rotor_speed_command")
    state_port = world.diagram.GetOutputPort("state")
    dt = ctrl.gains.period_s
    zs = []
    for k in range(int(round(7.0 / dt))):
        k_ = unpack_states(state_port.Eval(ctx).reshape(1, -1))
        x = np.concatenate([k_.position_m, k_.rpy_rad, k_.velocity_m_s, k_.body_rates_rad_s], axis=1)
        zs.append(x[0, 2])
        cs, cmd = ctrl.step(cs, x, sp, payload_kg=payload)
        port.FixValue(ctx, cmd.reshape(-1))
        sim.AdvanceTo((k + 1) * dt)
    zs = np.array(zs)
    assert np.abs(zs[int(round(5.0 / dt)) :] - 1.8).max() < 0.05
