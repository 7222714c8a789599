"""The compiled control law (swarm.agents.control_kernel) equals the numpy law, step for step and in closed loop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from swarm.agents import control as law
from swarm.agents import control_kernel as ck
from swarm.errors import SwarmInputError
from swarm.world.airframe import Airframe

try:  # the rigid body moves from swarm.agents to swarm.world with the control package split (issue 10)
    from swarm.world import rigid_body as rb
except ImportError:
    from swarm.agents import rigid_body as rb

PRESETS = ["seed", "quad_sim"]
#: Outer-loop structures of this checkout's law (``pd`` only before reference [7]'s loop landed).
STRUCTURES = tuple(getattr(law, "OUTER_STRUCTURES", ("pd",)))
CASES = [(name, s) for name in PRESETS for s in STRUCTURES]
RTOL = 1e-9
# absolute floor for entries that are zero in one path and rounding noise in the other (commands are ~1e2-1e3
# rad/s, integrators and references ~1e-3-1e2)
ATOL = 1e-12


def _controllers(name: str, structure: str | None = None) -> tuple[law.CascadedPID, ck.FastCascadedPID]:
    """The numpy and compiled controllers of a preset, with its gains' outer loop switched to ``structure``."""
    af = Airframe.preset(name)
    gains = law.ControlGains.preset(name)
    if structure is not None and structure != getattr(gains, "outer_structure", "pd"):
        rate_weight = 0.0 if structure == "reference_7" else gains.command_rate_weight  # ref. 7 has none
        gains = gains.replace(outer_structure=structure, command_rate_weight=rate_weight)
    return law.CascadedPID.for_airframe(af, gains), ck.FastCascadedPID.for_airframe(af, gains)


def _assert_same(fast: tuple[law.ControllerState, np.ndarray], slow: tuple[law.ControllerState, np.ndarray]):
    (cs_f, cmd_f), (cs_s, cmd_s) = fast, slow
    np.testing.assert_allclose(cmd_f, cmd_s, rtol=RTOL, atol=ATOL, err_msg="rotor commands")
    for name in ("integrator", "filtered", "reference", "reference_velocity", "reference_accel"):
        np.testing.assert_allclose(
            getattr(cs_f, name), getattr(cs_s, name), rtol=RTOL, atol=ATOL, err_msg=f"controller state {name}"
        )
    np.testing.assert_array_equal(cs_f.mode, cs_s.mode)
    np.testing.assert_array_equal(cs_f.initialised, cs_s.initialised)


def _random_setpoint(rng: np.random.Generator, n: int, hover_thrust_n: float) -> law.Setpoint:
    """Every mode mixed in one fleet, far and near targets, yaw near +-pi, saturating thrusts and speeds."""
    far = rng.random(n) < 0.2  # large errors: the tilt limit, integrator clamps and motor saturation
    position = rng.normal(scale=1.0, size=(n, 3)) + np.array([0.0, 0.0, 3.0])
    position[far] += rng.normal(scale=40.0, size=(int(far.sum()), 3))
    yaw = _yaws(rng, n)
    velocity = rng.normal(scale=2.0, size=(n, 3))
    velocity[far] *= 5.0
    return law.Setpoint(
        mode=rng.integers(0, len(law.Mode), n),
        body_frame=rng.random(n) < 0.5,
        position_m=position,
        yaw_rad=yaw,
        velocity_m_s=velocity,
        yaw_rate_rad_s=rng.normal(scale=1.0, size=n),
        attitude_rad=np.column_stack(
            [rng.normal(scale=0.3, size=(n, 2)), rng.choice([-1.0, 1.0], n) * rng.uniform(2.9, math.pi, n)]
        ),
        thrust_n=hover_thrust_n * rng.uniform(0.0, 2.5, n),
        rotor_speed_rad_s=rng.uniform(-100.0, 1500.0, (n, 4)),
    )


def _random_states(rng: np.random.Generator, n: int, prev: np.ndarray | None = None) -> np.ndarray:
    """States near hover (or a small random walk from ``prev``), a quarter of them wild (large offsets)."""
    calm = np.array([0.05] * 3 + [0.02] * 3 + [0.05] * 6)
    if prev is None:
        states = rb.hover_state(n, np.array([0.0, 0.0, 3.0])) + rng.normal(size=(n, 12)) * calm
        states[:, 5] = _yaws(rng, n)
    else:
        states = prev + 0.2 * rng.normal(size=(n, 12)) * calm
        states[:, 5] = law.wrap_angle(states[:, 5])
    wild = rng.random(n) < 0.25
    k = int(wild.sum())
    states[wild, :3] += rng.normal(scale=1.0, size=(k, 3))
    states[wild, 3:5] = rng.normal(scale=0.3, size=(k, 2))
    states[wild, 6:] += rng.normal(scale=1.0, size=(k, 6))
    return states


def _random_controller_state(
    rng: np.random.Generator, states: np.ndarray, gains: law.ControlGains
) -> law.ControllerState:
    """Mid-flight controllers: integrators up to their clamps, filters near the measurement, references off
    the state, some not yet initialised, previous modes random."""
    n = states.shape[0]
    lim = gains.integrator_limits()
    measured = law.measured_loops(states) + rng.normal(scale=0.005, size=(n, 4))
    return law.ControllerState(
        integrator=rng.uniform(-1.0, 1.0, (n, 4)) * lim,
        filtered=np.column_stack([measured[:, :3], law.wrap_angle(measured[:, 3])]),
        reference=np.column_stack(
            [rng.normal(scale=2.0, size=(n, 2)), rng.normal(3.0, 1.0, n), _yaws(rng, n)]
        ),
        mode=rng.integers(-1, len(law.Mode), n),
        initialised=rng.random(n) < 0.8,
        reference_velocity=rng.normal(scale=1.0, size=(n, 4)),
        reference_accel=rng.normal(scale=1.0, size=(n, 3)),
    )


def _yaws(rng: np.random.Generator, n: int) -> np.ndarray:
    """Headings close to +-pi (both sides of the wrap)."""
    return rng.choice([-1.0, 1.0], n) * (math.pi - rng.uniform(1e-4, 0.4, n))


def test_layout_constants_name_the_packed_slots():
    offsets = ck._offsets(ck.GAINS_LAYOUT)
    assert ck.GAINS_INDEX == offsets and ck.GAINS_SIZE == 35
    assert ck.PARAMS_INDEX == ck._offsets(ck.PARAMS_LAYOUT) and ck.PARAMS_SIZE == 34
    gains = law.ControlGains.preset("seed")
    params = law.ControlParams.from_airframe(Airframe.preset("seed"))
    G, P = ck.pack(gains, params)
    g, p = ck.named_view(G, ck.GAINS_LAYOUT), ck.named_view(P, ck.PARAMS_LAYOUT)
    np.testing.assert_array_equal(np.stack([g["kp"], g["ki"], g["kd"]]), gains.loop_array())
    np.testing.assert_array_equal(g["integrator_limit"], [2.5, 1.0, 1.0, 1.0])
    assert g["max_tilt_rad"] == gains.max_tilt_rad and g["period_s"] == 0.01
    assert g["ff_enabled"] == 1.0 and g["ff_accel_time_constant_s"] == gains.feedforward.accel_time_constant_s
    assert g["filter_alpha"] == 1.0 - math.exp(-0.01 / gains.derivative_filter_s)
    np.testing.assert_array_equal(p["mixing"].reshape(4, 4), np.array(params.mixing))
    np.testing.assert_array_equal(p["trim_throttle_pct"], params.trim_throttle_pct)
    assert p["mass_kg"] == params.mass_kg and p["thrust_linear"] == float(
        params.throttle_map == "thrust_linear"
    )
    np.testing.assert_array_equal(p["linear_drag_n_s_per_m"], params.linear_drag_n_s_per_m)


def test_kernel_rows_are_the_drake_port_layouts():
    """The kernels' setpoint and controller-state rows are Setpoint/ControllerState.to_vector's, both ways."""
    assert ck.SETPOINT_INDEX == ck._offsets(law.SETPOINT_FIELDS)
    rng = np.random.default_rng(1)
    n = 7
    states = _random_states(rng, n)
    cs = _random_controller_state(rng, states, law.ControlGains.preset("seed"))
    sp = _random_setpoint(rng, n, 20.0)
    np.testing.assert_array_equal(ck.setpoint_rows(sp).reshape(-1), sp.to_vector())
    rows = ck.state_rows(cs)
    np.testing.assert_array_equal(rows.reshape(-1), cs.to_vector())
    back = ck.controller_state(rows)
    for f in dataclasses.fields(law.ControllerState):
        np.testing.assert_array_equal(getattr(back, f.name), getattr(cs, f.name))
    assert back.mode.dtype.kind == "i" and back.initialised.dtype == bool


@pytest.mark.parametrize(("name", "structure"), CASES, ids=[f"{n}-{s}" for n, s in CASES])
def test_random_fleets_equal_the_numpy_law_step_for_step(name, structure):
    slow, fast = _controllers(name, structure)
    rng = np.random.default_rng(10)
    n = 96
    hover_thrust = slow.params.mass_kg * 9.80665
    states = _random_states(rng, n)
    cs_s = cs_f = _random_controller_state(rng, states, slow.gains)
    sp = _random_setpoint(rng, n, hover_thrust)
    saturated = clamped = at_tilt = 0
    for k in range(10):
        if k % 3 == 2:  # a new setpoint for some drones (mode changes re-seed the moving reference)
            fresh = _random_setpoint(rng, n, hover_thrust)
            pick = rng.random(n) < 0.4
            sp = law.Setpoint(
                **{
                    f: np.where(pick.reshape((n,) + (1,) * (np.ndim(v) - 1)), getattr(fresh, f), v)
                    for f, v in sp.__dict__.items()
                }
            )
        states = _random_states(rng, n, states)
        kwargs = [{}, {"mass_kg": slow.params.mass_kg * rng.uniform(0.8, 1.8, n)}, {"payload_kg": 0.5}][k % 3]
        before = ck.state_rows(cs_f)
        new_s = slow.step(cs_s, states, sp, **kwargs)
        new_f = fast.step(cs_f, states, sp, **kwargs)
        _assert_same(new_f, new_s)
        for a, b in zip(before, ck.state_rows(cs_f)):  # the input state is left alone
            np.testing.assert_array_equal(a, b)
        # the cases the draw must exercise
        mass = kwargs.get("mass_kg", slow.params.mass_kg + kwargs.get("payload_kg", 0.0) * np.ones(n))
        tel = law.evaluate(slow.gains, slow.params, cs_s, states, sp, mass_kg=mass)[3]
        sat = (tel.mixed_pct > 100.0) | (tel.mixed_pct < slow.params.throttle_cutoff_pct)
        saturated += int(np.sum(np.any(sat, axis=1)))
        clamped += int(np.sum(np.isclose(np.abs(new_s[0].integrator), slow.gains.integrator_limits())))
        at_tilt += int(np.sum(np.isclose(np.abs(tel.attitude_command_rad), slow.gains.max_tilt_rad)))
        cs_s, cs_f = new_s[0], new_f[0]
    # (10 steps of n drones: both saturated and running integrators, clamps and the tilt limit all hit)
    assert n <= saturated <= 9 * n and clamped >= 5 and at_tilt >= 5, (saturated, clamped, at_tilt)
    assert {int(m) for m in sp.mode} == {int(m) for m in law.Mode}


@pytest.mark.parametrize("name", PRESETS, ids=PRESETS)
def test_saturated_fleets_equal_the_numpy_laws_prioritised_desaturation(name):
    """Most drones' plain mix leaves the motor range (half turns of yaw, large roll and pitch errors, climbs
    and drops, heavy payloads, attitude-thrust at 0-2.5 hover thrusts): both paths desaturate alike."""
    slow, fast = _controllers(name)
    rng = np.random.default_rng(21)
    n = 64
    states = rb.hover_state(n, np.array([0.0, 0.0, 3.0]))
    states[:, 3:5] = rng.uniform(-0.9, 0.9, (n, 2))
    states[:, 5] = _yaws(rng, n)
    states[:, 9:12] = rng.normal(scale=2.0, size=(n, 3))
    target = np.column_stack([rng.normal(scale=30.0, size=(n, 2)), 3.0 + rng.choice([-20.0, 0.0, 20.0], n)])
    yaw_sp = law.wrap_angle(states[:, 5] + math.pi + rng.normal(scale=0.2, size=n))  # half turns
    sp = law.Setpoint.position(target, yaw_sp)
    thrust = law.Setpoint.attitude(
        rng.normal(scale=0.5, size=(n, 3)), thrust_n=slow.params.mass_kg * 9.80665 * rng.uniform(0.0, 2.5, n)
    )
    mass = slow.params.mass_kg * rng.uniform(1.0, 1.9, n)
    cs_s = cs_f = slow.initial_state(n)
    counts = []
    for setpoint in [sp, sp, thrust, sp]:
        new_s = slow.step(cs_s, states, setpoint, mass_kg=mass)
        new_f = fast.step(cs_f, states, setpoint, mass_kg=mass)
        _assert_same(new_f, new_s)
        tel = law.evaluate(slow.gains, slow.params, cs_s, states, setpoint, mass_kg=mass)[3]
        lo = slow.params.throttle_cutoff_pct
        out_of_range = np.any((tel.mixed_pct > 100.0) | (tel.mixed_pct < lo), axis=1)
        counts.append(int(out_of_range.sum()))
        cs_s, cs_f = new_s[0], new_f[0]
    assert sum(counts) >= 2 * n, counts  # (measured: 168 and 128 of 256 drone-steps)


def test_parallel_fleet_kernel_equals_the_serial_one():
    slow, fast = _controllers("seed")
    par = ck.FastCascadedPID(fast.gains, fast.params, "seed", parallel=True)
    rng = np.random.default_rng(4)
    n = 40
    states = _random_states(rng, n)
    cs_f = cs_p = _random_controller_state(rng, states, fast.gains)
    sp = _random_setpoint(rng, n, 20.0)
    for _ in range(3):
        states = _random_states(rng, n, states)
        (cs_f, cmd_f), (cs_p, cmd_p) = fast.step(cs_f, states, sp), par.step(cs_p, states, sp)
        np.testing.assert_array_equal(cmd_p, cmd_f)
        np.testing.assert_array_equal(cs_p.to_vector(), cs_f.to_vector())


@pytest.mark.parametrize("name", PRESETS, ids=PRESETS)
def test_closed_loop_hover_and_steps_match_over_5_s(name):
    """Both controllers fly the pure rigid body (one RK4 step per 10 ms control period) side by side in one
    fleet: hover and 1 m steps along x, y, z."""
    slow, fast = _controllers(name)
    body = rb.RigidBodyParams.from_airframe(Airframe.preset(name))
    start = np.array([0.0, 0.0, 2.0])
    targets = start + np.array([[0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    n = len(targets)
    sp = law.Setpoint.position(targets, 0.0)
    x = rb.hover_state(2 * n, start)  # rows 0..n-1 fly the numpy law, n..2n-1 the kernel
    w = np.tile(body.hover_rotor_speeds_rad_s(), (2 * n, 1))
    cs_s, cs_f = slow.initial_state(n), fast.initial_state(n)
    gap = 0.0
    for _ in range(500):
        cs_s, cmd_s = slow.step(cs_s, x[:n], sp)
        cs_f, cmd_f = fast.step(cs_f, x[n:], sp)
        x, w = rb.rk4_step(body, x, w, np.concatenate([cmd_s, cmd_f]), slow.gains.period_s)
        gap = max(gap, np.abs(x[n:, :3] - x[:n, :3]).max())
    assert gap < 1e-7, f"{name}: paths differ by {gap:.2e} m"
    assert np.abs(x[0, :3] - start).max() < 1e-6  # hover stays put
    moved = np.linalg.norm(x[1:n, :3] - start, axis=1)
    assert np.all(moved > 0.2), moved  # the steps were flown, not just held


def test_an_unsupported_gain_structure_is_named():
    """Gains the kernel cannot fly are refused by name, never flown with a different law."""

    @dataclasses.dataclass(frozen=True)
    class FutureGains(law.ControlGains):  # (outer_structure is a field of ControlGains once issue 15 landed)
        outer_structure: str = "pd"
        attitude_structure: str = "pid"

    base = law.ControlGains.preset("seed")
    af = Airframe.preset("seed")
    same = FutureGains(**{f.name: getattr(base, f.name) for f in dataclasses.fields(base)})
    ck.FastCascadedPID.for_airframe(af, same)  # a new field at its default is the structure the kernel has
    with pytest.raises(SwarmInputError, match=r"^gains\.attitude_structure: .*'lqr'.*CascadedPID"):
        ck.FastCascadedPID.for_airframe(af, dataclasses.replace(same, attitude_structure="lqr"))
    with pytest.raises(SwarmInputError, match=r"^gains\.outer_structure: .*'lqr' outer loop.*reference_7"):
        ck.FastCascadedPID.for_airframe(af, dataclasses.replace(same, outer_structure="lqr"))


def test_bad_mass_arguments_fail_as_in_the_numpy_controller():
    slow, fast = _controllers("seed")
    cs, states = fast.initial_state(2), rb.hover_state(2)
    sp = law.Setpoint.position(states[:, :3])
    cases = [{"payload_kg": [0.5, -0.1]}, {"mass_kg": [1.4, 0.0]}, {"mass_kg": 1.4, "payload_kg": 0.0}]
    for kwargs in cases:
        with pytest.raises(SwarmInputError) as slow_err:
            slow.step(cs, states, sp, **kwargs)
        with pytest.raises(SwarmInputError) as fast_err:
            fast.step(cs, states, sp, **kwargs)
        assert str(fast_err.value) == str(slow_err.value)
