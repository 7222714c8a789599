"""The compiled INS kernels (``backend="numba"``, the default) held equal to the numpy reference.

Random fleets of several sizes (one drone included), random positive-definite covariances, masks with dead
drones and invalid rows, and gates that reject some drones' innovations: every field of the new state and of
the innovation must agree to 1e-10 (absolute, on values of order one).
"""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import pytest

from swarm.agents.estimation import ins
from swarm.agents.estimation.rotations import rpy_to_quat

TOL = 1e-10
SIZES = (1, 4, 13)


def _fleet(n: int, seed: int) -> ins.InsState:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, ins.DIM, ins.DIM))
    cov = 0.02 * A @ np.swapaxes(A, 1, 2) / ins.DIM + 1e-4 * np.eye(ins.DIM)
    return ins.InsState(
        position_m=rng.normal(0, 5, (n, 3)),
        velocity_m_s=rng.normal(0, 1, (n, 3)),
        quat_wxyz=rpy_to_quat(rng.uniform(-0.5, 0.5, (n, 3)) * [1, 1, 6]),
        accel_bias_m_s2=rng.normal(0, 0.05, (n, 3)),
        gyro_bias_rad_s=rng.normal(0, 0.01, (n, 3)),
        baro_bias_m=rng.normal(0, 0.5, n),
        mag_offset_rad=rng.normal(0, 0.02, n),
        cov=cov,
    )


def _mask(rng, shape, p_on=0.7):
    m = rng.random(shape) < p_on
    m.reshape(m.shape[0], -1)[0] = True  # at least the first drone has something to fuse
    return m


def _assert_states_equal(a: ins.InsState, b: ins.InsState) -> None:
    for f in fields(ins.InsState):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert x.shape == y.shape, f.name
        np.testing.assert_allclose(x, y, rtol=0, atol=TOL, err_msg=f.name)


def _assert_innovations_equal(a: ins.Innovation, b: ins.Innovation) -> None:
    np.testing.assert_allclose(a.residual, b.residual, rtol=0, atol=TOL)
    np.testing.assert_allclose(a.nis, b.nis, rtol=1e-9, atol=TOL)  # NaN where nothing was fused, in both
    np.testing.assert_array_equal(a.dof, b.dof)
    np.testing.assert_array_equal(a.accepted, b.accepted)


def _both(fn, *args, **kw):
    return fn(*args, backend="numba", **kw), fn(*args, backend="numpy", **kw)


def _check_update(fn, state, *args, **kw):
    (sa, ia), (sb, ib) = _both(fn, state, *args, **kw)
    _assert_states_equal(sa, sb)
    _assert_innovations_equal(ia, ib)
    # the update did something where it was accepted and nothing elsewhere
    moved = np.any(np.abs(sa.cov - state.cov) > 0, axis=(1, 2))
    np.testing.assert_array_equal(moved, ia.accepted)
    return ia


@pytest.mark.parametrize("n", SIZES)
def test_predict_equals_numpy(n):
    rng = np.random.default_rng(n)
    st, cfg = _fleet(n, 1 + n), ins.InsConfig(imu_noise_scale=2.0)
    acc = rng.normal(0, 2, (n, 3)) + [0, 0, 9.8]
    gyr = rng.normal(0, 0.8, (n, 3))
    for dt, active in ((0.1, None), (rng.uniform(0.0, 0.2, n), rng.random(n) < 0.6)):
        a, b = _both(ins.ins_predict, st, acc, gyr, dt, cfg, active)
        _assert_states_equal(a, b)
        if active is not None:  # inactive drones untouched
            np.testing.assert_array_equal(a.cov[~active], st.cov[~active])
    # zero rate: the Taylor branch of the attitude exponential
    a, b = _both(ins.ins_predict, st, acc, st.gyro_bias_rad_s, 0.01, cfg)
    _assert_states_equal(a, b)


@pytest.mark.parametrize("n", SIZES)
def test_generic_kalman_update_equals_numpy(n):
    rng = np.random.default_rng(10 + n)
    st, m = _fleet(n, 20 + n), 5
    H = rng.normal(size=(n, m, ins.DIM)) * (rng.random((1, 1, ins.DIM)) < 0.5)  # a few states observed
    B = rng.normal(size=(n, m, m))
    R = 0.05 * B @ np.swapaxes(B, 1, 2) + 0.01 * np.eye(m)  # correlated rows
    y = rng.normal(0, 0.3, (n, m))
    valid = _mask(rng, (n, m))
    valid[-1] = False if n > 1 else valid[-1]  # a drone with nothing to fuse
    for gate in (None, 4.0):
        (sa, ia), (sb, ib) = _both(ins.kalman_update, st, y, H, R, valid, gate)
        _assert_states_equal(sa, sb)
        _assert_innovations_equal(ia, ib)


@pytest.mark.parametrize("n", SIZES)
def test_aid_models_equal_numpy(n):
    rng = np.random.default_rng(30 + n)
    st = _fleet(n, 40 + n)
    alive = _mask(rng, n)
    z = st.position_m[:, 2] + st.baro_bias_m + rng.normal(0, 0.5, n)
    z[-1] = np.nan  # a drone without a reading
    _check_update(ins.update_baro_altitude, st, z, 0.3, alive)
    _check_update(ins.update_baro_altitude, st, z, rng.uniform(0.1, 0.5, n), alive, gate_nis=1.0)
    yaw = rng.uniform(-np.pi, np.pi, n)  # headings far off: the residual wraps
    _check_update(ins.update_mag_heading, st, yaw, 0.05, alive, gate_nis=30.0)
    _check_update(ins.update_yaw, st, yaw, 0.01, None)
    for k in (2, 3):
        pos = st.position_m[:, :k] + rng.normal(0, 0.3, (n, k))
        _check_update(ins.update_position, st, pos, np.eye(k) * 0.04 + 0.01, alive, gate_nis=6.0)
    vel = rng.normal(0, 0.2, (n, 3))
    vel[0, 1] = np.nan if n > 1 else vel[0, 1]
    _check_update(ins.update_velocity, st, vel, 0.02**2, alive)
    _check_update(ins.update_velocity, st, vel, np.diag([0.01, 0.02, 0.03]), alive, gate_nis=3.0)


@pytest.mark.parametrize("n", SIZES)
def test_landmark_model_and_bearings_equal_numpy(n):
    rng = np.random.default_rng(50 + n)
    st, K, mount = _fleet(n, 60 + n), 8, (0.1, 0.0, -0.03)
    L = st.position_m[:, None, :] + rng.normal(0, 15, (n, K, 3))
    L[0, 2] = st.position_m[0] + st.rotation()[0] @ np.asarray(
        mount
    )  # at the camera centre: range 0, not fused
    L[-1, 3] = np.nan  # an unknown landmark
    (pa, Ha), (pb, Hb) = _both(ins.landmark_model, st, np.nan_to_num(L), mount)
    np.testing.assert_allclose(pa, pb, rtol=0, atol=TOL)
    np.testing.assert_allclose(Ha, Hb, rtol=0, atol=TOL)
    az = pb[..., 0] + rng.normal(0, 0.02, (n, K))
    el = pb[..., 1] + rng.normal(0, 0.02, (n, K))
    az[:, 1] += np.pi  # wrapped residuals
    rng_m = pb[..., 2] * (1 + rng.normal(0, 0.03, (n, K)))
    rng_m[0, 4] = np.nan  # bearing without depth
    sig_r = 0.02 * pb[..., 2] ** 2 + 0.05
    valid = _mask(rng, (n, K))
    # the env's two passes: the nearest alone, then the rest about its correction
    first = np.zeros_like(valid)
    first[:, 0] = valid[:, 0]
    rest = valid.copy()
    rest[:, 0] = False
    for v in (first, rest, valid):
        for kw in ({}, {"range_m": rng_m, "range_sigma_m": sig_r}):
            for gate in (None, 12.0 * K):
                _check_update(
                    ins.update_landmark_bearings,
                    st,
                    L,
                    az,
                    el,
                    0.01,
                    v,
                    mount_xyz_m=mount,
                    gate_nis=gate,
                    **kw,
                )
    # a tight gate rejects whole scans: the compiled path rejects the same drones
    innov = _check_update(
        ins.update_landmark_bearings, st, L, az, el, 0.01, valid, mount_xyz_m=mount, gate_nis=5.0
    )
    assert not innov.accepted.all()


@pytest.mark.parametrize("n", SIZES)
def test_read_outs_equal_numpy(n):
    rng = np.random.default_rng(70 + n)
    st = _fleet(n, 80 + n)
    rpy_a, rpy_b = _both(ins.euler_rpy, st)
    np.testing.assert_allclose(rpy_a, rpy_b, rtol=0, atol=1e-12)
    tp = st.position_m + rng.normal(0, 0.1, (n, 3))
    tv = st.velocity_m_s + rng.normal(0, 0.1, (n, 3))
    tr = rpy_b + rng.normal(0, 0.02, (n, 3))
    np.testing.assert_allclose(*_both(ins.attitude_error, st, tr), rtol=0, atol=1e-12)
    np.testing.assert_allclose(*_both(ins.nees, st, tp, tv, tr), rtol=1e-10)
    err, nees, sd = ins.navigation_errors(st, tp, tv, tr)
    np.testing.assert_allclose(err[:, :3], st.position_m - tp, rtol=0, atol=1e-14)
    np.testing.assert_allclose(err[:, 3:6], st.velocity_m_s - tv, rtol=0, atol=1e-14)
    np.testing.assert_allclose(err[:, 6:], ins.attitude_error(st, tr, backend="numpy"), rtol=0, atol=1e-12)
    np.testing.assert_allclose(nees, ins.nees(st, tp, tv, tr, backend="numpy"), rtol=1e-10)
    np.testing.assert_allclose(sd, ins.std(st)[:, :9], rtol=1e-14)


@pytest.mark.parametrize("n", SIZES)
def test_env_step_equals_the_calls_it_fuses(n):
    """``env_step`` (covariance from the last covariance step on the strapdown nominal, baro, mag, zero velocity)
    compiled equals the numpy sequence of ``ins_predict`` and the three updates."""
    rng = np.random.default_rng(90 + n)
    cov_state = _fleet(n, 91 + n)
    nominal = replace(cov_state, position_m=cov_state.position_m + rng.normal(0, 0.2, (n, 3)),
                      quat_wxyz=rpy_to_quat(rng.uniform(-0.3, 0.3, (n, 3))))  # fmt: skip
    cfg = ins.InsConfig()
    alive = _mask(rng, n, 0.8)
    for rest in (np.zeros(n, bool), alive & (rng.random(n) < 0.5)):
        kw = dict(baro_m=nominal.position_m[:, 2] + rng.normal(0, 0.3, n), baro_sigma_m=0.3,
                  mag_yaw_rad=rng.uniform(-np.pi, np.pi, n), mag_sigma_rad=0.05, zero_velocity=rest,
                  zero_velocity_var=0.02**2)  # fmt: skip
        acc, gyr = rng.normal(0, 1, (n, 3)) + [0, 0, 9.8], rng.normal(0, 0.2, (n, 3))
        a, b = _both(ins.env_step, nominal, cov_state, acc, gyr, 0.1, cfg, alive, **kw)
        _assert_states_equal(a, b)
        np.testing.assert_array_equal(a.cov[~alive], cov_state.cov[~alive])  # dead drones: nothing changes


def test_a_filtered_flight_is_the_same_on_both_backends():
    """Predict and every aid over 40 steps: the two backends stay together (no drift of rounding)."""
    rng = np.random.default_rng(3)
    n, cfg = 6, ins.InsConfig()
    st0 = ins.ins_init(rng.normal(0, 3, (n, 3)), rng.uniform(-3, 3, n), cfg)
    runs = {}
    for backend in ("numba", "numpy"):
        r = np.random.default_rng(4)
        st = st0
        for _ in range(40):
            alive = r.random(n) < 0.9
            st = ins.ins_predict(st, r.normal(0, 1, (n, 3)) + [0, 0, 9.8], r.normal(0, 0.3, (n, 3)), 0.1, cfg, alive,
                                 backend=backend)  # fmt: skip
            st, _ = ins.update_baro_altitude(st, r.normal(0, 0.3, n), 0.3, alive, backend=backend)
            st, _ = ins.update_mag_heading(st, r.normal(0, 0.1, n), 0.05, alive, backend=backend)
            st, _ = ins.update_position(
                st, r.normal(0, 0.2, (n, 2)), np.eye(2) * 0.04, alive, backend=backend
            )
        runs[backend] = st
    _assert_states_equal(runs["numba"], runs["numpy"])


def test_unknown_backend_is_a_one_line_error():
    from swarm.errors import SwarmInputError

    st = _fleet(2, 0)
    with pytest.raises(SwarmInputError, match="backend"):
        ins.euler_rpy(st, backend="jax")
    with pytest.raises(SwarmInputError, match="range_sigma_m"):
        ins.update_landmark_bearings(st, np.zeros((2, 1, 3)), np.zeros((2, 1)), np.zeros((2, 1)), 0.01,
                                     np.ones((2, 1), bool), range_m=np.ones((2, 1)))  # fmt: skip
