"""The Drake world's compiled per-period arithmetic equals its numpy reference (swarm.world.plant_kernels)."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from swarm.world.airframe import Airframe
from swarm.world.plant import WindParams, make_swarm_diagram, unpack_states
from swarm.world.plant_kernels import fleet_rows_from_state

WIND = WindParams(steady_m_s=(3.0, -1.0, 0.2), gust_std_m_s=(0.8, 0.6, 0.3), gust_time_constant_s=0.7)


def _random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    x = np.zeros((n, 13))
    x[:, 0:4] = rng.normal(size=(n, 4)) * rng.uniform(0.5, 2.0, size=(n, 1))  # not normalised on purpose
    x[:, 4:13] = rng.normal(scale=3.0, size=(n, 9))
    return x


def test_fleet_rows_equal_unpack_states_for_any_quaternion():
    rng = np.random.default_rng(4)
    raw = _random_states(rng, 64)
    raw[0, 0:4] = [0.0, 0.0, 1.0, 0.0]  # pitch 180 deg: gimbal-lock neighbourhood of the rpy conversion
    raw[1, 0:4] = [np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0]  # pitch exactly +90 deg
    out = np.empty((64, 12))
    # the plant's state vector: every body's positions, then every body's velocities
    x = np.concatenate([raw[:, :7].reshape(-1), raw[:, 7:].reshape(-1)])
    fleet_rows_from_state(x, 7 * 64, 7 * np.arange(64), 6 * np.arange(64), out)
    k = unpack_states(raw)
    ref = np.concatenate([k.position_m, k.rpy_rad, k.velocity_m_s, k.body_rates_rad_s], axis=1)
    np.testing.assert_allclose(out[:, [0, 1, 2, 6, 7, 8, 9, 10, 11]], ref[:, [0, 1, 2, 6, 7, 8, 9, 10, 11]],
                               rtol=0, atol=1e-12)  # fmt: skip
    # Roll-pitch-yaw: the same rotation (angles themselves are ambiguous at +-90 deg pitch).
    from swarm.world.plant import rpy_to_rotation

    np.testing.assert_allclose(rpy_to_rotation(out[:, 3:6]), rpy_to_rotation(ref[:, 3:6]), atol=1e-9)
    np.testing.assert_allclose(out[2:, 3:6], ref[2:, 3:6], atol=1e-12)


def _aero_outputs(backend: str, x: np.ndarray, speeds: np.ndarray, n: int):
    """The aerodynamics' discrete state after its first sample, taken at the plant state ``x``."""
    airframes = [Airframe.preset("seed"), Airframe.preset("quad_sim")] * (n // 2)  # two airframes, mixed
    sw = make_swarm_diagram(airframes, [(3.0 * i, 0.0, 2.0) for i in range(n)], wind=WIND, seed=11,
                            command_ports="stacked", aero_backend=backend)  # fmt: skip
    sim = Simulator(sw.diagram)
    ctx = sim.get_mutable_context()
    sw.plant.SetPositionsAndVelocities(sw.plant_context(ctx), x)
    sw.set_rotor_speeds(ctx, speeds)
    sw.diagram.GetInputPort("rotor_speed_command").FixValue(ctx, speeds)
    sim.Initialize()
    sim.AdvanceTo(WIND.sample_period_s)  # the sample at t = 0 reads x
    sub = sw.aero.GetMyContextFromRoot(ctx)
    state = sub.get_discrete_state()
    return [np.array(state.get_vector(k).value()) for k in range(state.num_groups())], sw.aero


def test_compiled_aero_sample_equals_the_numpy_reference():
    rng = np.random.default_rng(7)
    n = 6
    raw = _random_states(rng, n)
    raw[:, 0:4] /= np.linalg.norm(raw[:, 0:4], axis=1, keepdims=True)  # the plant keeps them unit
    x = np.concatenate([raw[:, 0:7].reshape(-1), raw[:, 7:13].reshape(-1)])
    speeds = rng.uniform(200.0, 900.0, size=4 * n)
    compiled, aero_c = _aero_outputs("compiled", x, speeds, n)
    numpy_, aero_n = _aero_outputs("numpy", x, speeds, n)
    assert aero_c.backend == "compiled" and aero_n.backend == "numpy"
    assert len(compiled) == len(numpy_) == 3
    for a, b in zip(compiled, numpy_, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    assert np.abs(compiled[2]).max() > 0.1  # drag and gyroscopic moments are really there


def test_unknown_aero_backend_is_a_clear_error():
    from swarm.errors import SwarmInputError

    with pytest.raises(SwarmInputError, match="backend"):
        make_swarm_diagram([Airframe.preset("seed")], [(0, 0, 2)], wind=WIND, aero_backend="fortran")


@pytest.mark.parametrize("n", [3])
def test_a_gusty_manoeuvre_flies_the_same_with_either_backend(n):
    finals = []
    for backend in ("compiled", "numpy"):
        sw = make_swarm_diagram([Airframe.preset("seed")] * n, [(4.0 * i, 0.0, 2.0) for i in range(n)],
                                wind=WIND, seed=3, command_ports="stacked", aero_backend=backend)  # fmt: skip
        sim = Simulator(sw.diagram)
        ctx = sim.get_mutable_context()
        port = sw.diagram.GetInputPort("rotor_speed_command")
        hover = sw.hover_rotor_speeds_rad_s.reshape(n, 4)
        sim.Initialize()
        for k in range(150):  # 1.5 s: a roll doublet on top of hover, in gusts
            cmd = hover * (1.0 + 0.04 * np.sin(0.2 * k) * np.array([1.0, -1.0, 1.0, -1.0]))
            cmd[:, 1] *= 1.0 + 0.03 * np.cos(0.1 * k)
            port.FixValue(ctx, cmd.reshape(-1))
            sim.AdvanceTo(0.01 * (k + 1))
        finals.append(sw.states(ctx).copy())
    assert np.abs(finals[0] - finals[1]).max() < 1e-9
    assert np.abs(finals[0][:, 4:7] - [[4.0 * i, 0.0, 2.0] for i in range(n)]).max() > 0.05  # it moved


def test_motor_bank_compiled_period_equals_numpy():
    """The motor bank's compiled period equals its numpy arithmetic: the previous command's exact response, the
    new command clipped to the motors' range (commands below and above it included) and the exact mean of
    ``w**2`` over the period."""
    from swarm.world.plant import MotorBank

    afs = [Airframe.preset("seed"), Airframe.preset("quad_sim"), Airframe.preset("seed")]
    rng = np.random.default_rng(11)
    w0 = rng.uniform(0.0, 800.0, 12)
    cmd = rng.uniform(-200.0, 2500.0, 12)  # some below zero, some above every airframe's maximum
    out = {}
    for compiled in (True, False):
        bank = MotorBank(afs, 0.01, w0, compiled=compiled)
        ctx = bank.CreateDefaultContext()
        bank.get_input_port(0).FixValue(ctx, cmd)
        values = [ctx.get_discrete_state(k).get_value().copy() for k in range(3)]
        for _ in range(3):  # three periods, the state carried over
            upd = bank.EvalUniquePeriodicDiscreteUpdate(ctx)
            for k in range(3):
                ctx.SetDiscreteState(k, upd.get_vector(k).get_value())
            values += [ctx.get_discrete_state(k).get_value().copy() for k in range(3)]
        out[compiled] = np.concatenate(values)
    np.testing.assert_allclose(out[True], out[False], rtol=1e-14, atol=1e-9)
    hi = np.repeat([a.propulsion.max_rotor_speed_rad_s for a in afs], 4)
    held = out[True][-24:-12]
    assert np.all(held <= hi) and np.all(held >= 0.0) and np.any(held == hi)


def test_compiled_roll_pitch_yaw_rotations_equal_numpy():
    from swarm.world.plant import rotation_to_rpy, rpy_to_rotation

    rng = np.random.default_rng(3)
    rpy = np.column_stack(
        [rng.uniform(-np.pi, np.pi, 50), rng.uniform(-1.5, 1.5, 50), rng.uniform(-np.pi, np.pi, 50)]
    )
    compiled = rpy_to_rotation(rpy)  # (N, 3): the compiled kernel
    reference = rpy_to_rotation(rpy[None])[0]  # (1, N, 3): numpy
    np.testing.assert_allclose(compiled, reference, rtol=0, atol=1e-15)
    np.testing.assert_allclose(rotation_to_rpy(compiled), rpy, atol=1e-12)
    np.testing.assert_allclose(
        np.einsum("nji,njk->nik", compiled, compiled), np.tile(np.eye(3), (50, 1, 1)), atol=1e-14
    )


def test_the_one_rotation_carries_drake_autodiff_and_equals_drake():
    """``rpy_to_rotation`` is the project's one roll-pitch-yaw conversion: Drake's ``RollPitchYaw`` gives the same
    matrix, and AutoDiffXd rows (the linearisation's scalar) come back as AutoDiffXd with the same values."""
    from pydrake.autodiffutils import AutoDiffXd, ExtractValue
    from pydrake.math import RollPitchYaw

    from swarm.world.rigid_body import rpy_to_rotation

    rpy = np.array([[0.3, -0.4, 2.0], [-1.2, 0.7, -2.9]])
    want = np.stack([RollPitchYaw(r).ToRotationMatrix().matrix() for r in rpy])
    np.testing.assert_allclose(rpy_to_rotation(rpy), want, atol=1e-15)
    ad = np.array([[AutoDiffXd(x, np.eye(3)[k]) for k, x in enumerate(r)] for r in rpy], dtype=object)
    out = rpy_to_rotation(ad)
    assert out.dtype == object and out.shape == (2, 3, 3)
    np.testing.assert_allclose(ExtractValue(out.reshape(-1)).reshape(2, 3, 3), want, atol=1e-15)
