"""The INS's once-per-env-step work compiled (numba): covariance propagation, the Kalman update, the aids.

Each kernel is a scalar loop over the drones doing exactly the maths of the numpy reference in
:mod:`swarm.agents.estimation.ins` (which stays callable with ``backend="numpy"``; ``tests/test_ins_kernels.py``
holds the two equal): the error-state transition ``Phi P Phi^T + Q`` with ``Phi = I + F dt``; the Kalman
update in Joseph form on the drone's fused rows only (rows not fused carry no information: the reference gives
them unit noise and no coupling, which is the same update), then the error injection and the reset
``G = I + [dtheta / 2]x``; the measurement models of the barometer, the heading, velocity and position fixes and
the camera bearings (azimuth, elevation, optional range) to known points.

Arrays: the state as :class:`~swarm.agents.estimation.ins.InsState` holds it (position (n, 3), velocity (n, 3),
quaternion ``[w, x, y, z]`` body -> world (n, 4), biases (n, 3), (n, 3), (n,), (n,), covariance (n, 17, 17)).
Every update kernel returns new arrays (the inputs are not written) and, per drone, the residual rows, the
normalised innovation squared (NaN: nothing fused), the number of fused rows and whether it was applied.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from swarm.agents.estimation.linalg import cholesky as _cholesky
from swarm.agents.estimation.linalg import whitened_norm2 as _whitened_norm2
from swarm.agents.estimation.strapdown import _qmul
from swarm.geometry_kernels import wrap_angle_scalar
from swarm.jit import LEAF

DIM = 17


_wrap = wrap_angle_scalar  # swarm.geometry.wrap_angle, compiled


@numba.njit(**LEAF)
def _rot(q0, q1, q2, q3, R):
    """``R`` (3, 3) of the unit quaternion ``[w, x, y, z]`` (formula of ``rotations.quat_to_rotation``)."""
    xx, yy, zz = q1 * q1, q2 * q2, q3 * q3
    xy, xz, yz = q1 * q2, q1 * q3, q2 * q3
    wx, wy, wz = q0 * q1, q0 * q2, q0 * q3
    R[0, 0], R[0, 1], R[0, 2] = 1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)
    R[1, 0], R[1, 1], R[1, 2] = 2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)
    R[2, 0], R[2, 1], R[2, 2] = 2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)


@numba.njit(**LEAF)
def _qexp(x, y, z):
    """``rotations.quat_exp`` of one rotation vector (its Taylor branch below 1e-8 rad included)."""
    ang = math.sqrt(x * x + y * y + z * z)
    half = 0.5 * ang
    k = 0.5 - ang * ang / 48.0 if ang < 1e-8 else math.sin(half) / ang
    return math.cos(half), k * x, k * y, k * z


@numba.njit(**LEAF)
def _qnormalize(q0, q1, q2, q3):
    """Unit quaternion with a non-negative scalar part (``rotations.quat_normalize``)."""
    nrm = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    q0, q1, q2, q3 = q0 / nrm, q1 / nrm, q2 / nrm, q3 / nrm
    if q0 < 0.0:
        return -q0, -q1, -q2, -q3
    return q0, q1, q2, q3


# ----- propagation -----------------------------------------------------------------------------------------
@numba.njit(**LEAF)
def _sparse_product(A, B, transpose_b, out):
    """``out = A B`` (``A B^T`` with ``transpose_b``) of (DIM, DIM) matrices over ``A``'s non-zeros only, row
    by row, columns ascending: the dense product's sums, whose other terms are exact zeros."""
    for r in range(DIM):
        for j in range(DIM):
            out[r, j] = 0.0
    for r in range(DIM):
        for c in range(DIM):
            a = A[r, c]
            if a != 0.0:
                if transpose_b:
                    for j in range(DIM):
                        out[r, j] += a * B[j, c]
                else:
                    for j in range(DIM):
                        out[r, j] += a * B[c, j]


@numba.njit(cache=True)
def predict_fleet(
    pos, vel, quat, ba, bg, bb, cov, accel, gyro, dt, gravity, inv_tau, q_rates, baro_var, active
):
    """``ins.ins_predict``: strapdown over ``dt`` (n,) and ``Phi P Phi^T + Q``; inactive drones copied.

    Returns new ``(pos, vel, quat, baro_bias, cov)``.
    """
    n = pos.shape[0]
    pos_o, vel_o, quat_o, bb_o, cov_o = pos.copy(), vel.copy(), quat.copy(), bb.copy(), cov.copy()
    R = np.empty((3, 3))
    A = np.zeros((DIM, DIM))  # F dt
    M = np.zeros((DIM, DIM))  # F dt P
    T = np.zeros((DIM, DIM))  # A M^T
    for i in range(n):
        if not active[i]:
            continue
        h = dt[i]
        fx, fy, fz = accel[i, 0] - ba[i, 0], accel[i, 1] - ba[i, 1], accel[i, 2] - ba[i, 2]
        wx, wy, wz = gyro[i, 0] - bg[i, 0], gyro[i, 1] - bg[i, 1], gyro[i, 2] - bg[i, 2]
        h0, h1, h2, h3 = _qexp(0.5 * wx * h, 0.5 * wy * h, 0.5 * wz * h)
        m0, m1, m2, m3 = _qmul(quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3], h0, h1, h2, h3)
        _rot(m0, m1, m2, m3, R)
        a0 = R[0, 0] * fx + R[0, 1] * fy + R[0, 2] * fz
        a1 = R[1, 0] * fx + R[1, 1] * fy + R[1, 2] * fz
        a2 = R[2, 0] * fx + R[2, 1] * fy + R[2, 2] * fz
        acc = (a0, a1, a2 - gravity)
        for k in range(3):
            pos_o[i, k] = pos[i, k] + vel[i, k] * h + 0.5 * acc[k] * h * h
            vel_o[i, k] = vel[i, k] + acc[k] * h
        q0, q1, q2, q3 = _qmul(m0, m1, m2, m3, h0, h1, h2, h3)
        quat_o[i, 0], quat_o[i, 1], quat_o[i, 2], quat_o[i, 3] = _qnormalize(q0, q1, q2, q3)
        phi_b = math.exp(-h * inv_tau)
        bb_o[i] = phi_b * bb[i]
        # A = F dt: dp' = dv; dv' = -[a]x dtheta - R db_a; dtheta' = -R db_g; db_baro' = -db_baro / tau
        A[:] = 0.0
        for k in range(3):
            A[k, 3 + k] = h
            for c in range(3):
                A[3 + k, 9 + c] = -R[k, c] * h
                A[6 + k, 12 + c] = -R[k, c] * h
        A[3, 7], A[3, 8] = a2 * h, -a1 * h  # -[a]x
        A[4, 6], A[4, 8] = -a2 * h, a0 * h
        A[5, 6], A[5, 7] = a1 * h, -a0 * h
        A[15, 15] = -h * inv_tau
        P = cov[i]
        _sparse_product(A, P, False, M)
        Po = cov_o[i]
        for r in range(DIM):
            for j in range(DIM):
                Po[r, j] = P[r, j] + M[r, j] + M[j, r]
        # + dt^2 F P F^T = A M^T, symmetrised
        _sparse_product(A, M, True, T)
        for r in range(DIM):
            for j in range(r, DIM):
                t = 0.5 * (T[r, j] + T[j, r])
                Po[r, j] += t
                if j != r:
                    Po[j, r] += t
        for r in range(DIM):
            if r != 15:
                Po[r, r] += q_rates[r] * h
        Po[15, 15] += baro_var * (1.0 - phi_b * phi_b)  # exact Gauss-Markov
    return pos_o, vel_o, quat_o, bb_o, cov_o


# ----- the update ------------------------------------------------------------------------------------------
@numba.njit(**LEAF)
def _invert(S, Si, m):
    """``Si`` = inverse of the leading ``m x m`` block of ``S`` (Gauss-Jordan, partial pivoting; ``S`` is
    overwritten). Returns False when singular."""
    for r in range(m):
        for c in range(m):
            Si[r, c] = 1.0 if r == c else 0.0
    for c in range(m):
        p = c
        best = abs(S[c, c])
        for r in range(c + 1, m):
            if abs(S[r, c]) > best:
                best, p = abs(S[r, c]), r
        if best == 0.0:
            return False
        if p != c:
            for k in range(m):
                S[c, k], S[p, k] = S[p, k], S[c, k]
                Si[c, k], Si[p, k] = Si[p, k], Si[c, k]
        inv = 1.0 / S[c, c]
        for k in range(m):
            S[c, k] *= inv
            Si[c, k] *= inv
        for r in range(m):
            if r != c:
                f = S[r, c]
                if f != 0.0:
                    for k in range(m):
                        S[r, k] -= f * S[c, k]
                        Si[r, k] -= f * Si[c, k]
    return True


@numba.njit(cache=True)
def _work(m):
    """Scratch of one update with at most ``m`` rows: (Hv, yv, Rv, PHt, S, Si, K, W, A, cols, dx, z)."""
    return (
        np.zeros((m, DIM)),
        np.zeros(m),
        np.zeros((m, m)),
        np.zeros((DIM, m)),
        np.zeros((m, m)),
        np.zeros((m, m)),
        np.zeros((DIM, m)),
        np.zeros((DIM, DIM)),
        np.zeros((DIM, DIM)),
        np.zeros(DIM, dtype=np.int64),
        np.zeros(DIM),
        np.zeros(max(m, 1)),
    )


@numba.njit(**LEAF)
def _update_drone(i, pos, vel, quat, ba, bg, bb, bm, cov, m, gate, w):
    """Fuse the ``m`` rows ``w.Hv, w.yv, w.Rv`` into drone ``i`` (arrays written in place).

    Returns ``(nis, accepted)``. The reference's rows that are not fused have ``H = 0``, unit noise and no
    coupling: they leave ``K``, ``dx`` and ``P`` unchanged, so only the fused rows are carried here.
    """
    Hv, yv, Rv, PHt, S, Si, K, KH, A, cols = w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7], w[8], w[9]
    if m == 0:
        return math.nan, False
    # the columns of H that are not zero (the aids touch a few states: their products are skipped)
    nc = 0
    for c in range(DIM):
        nz = False
        for r in range(m):
            if Hv[r, c] != 0.0:
                nz = True
                break
        if nz:
            cols[nc] = c
            nc += 1
    P = cov[i]
    for a in range(DIM):
        for r in range(m):
            s = 0.0
            for jc in range(nc):
                c = cols[jc]
                s += P[a, c] * Hv[r, c]
            PHt[a, r] = s
    for r in range(m):
        for q in range(m):
            s = 0.0
            for jc in range(nc):
                c = cols[jc]
                s += Hv[r, c] * PHt[c, q]
            S[r, q] = s + Rv[r, q]
    for r in range(m):
        for q in range(r + 1, m):
            s = 0.5 * (S[r, q] + S[q, r])
            S[r, q] = s
            S[q, r] = s
    dx = w[10]
    # S = L L^T (Cholesky, L in Si): K = PHt S^-1 by two triangular solves, nis = |L^-1 y|^2
    if _cholesky(S, Si, m):
        z = w[11]
        nis = _whitened_norm2(Si, yv, z, m)
        if nis > gate:
            return nis, False
        for a in range(DIM):  # U = PHt L^-T (in K), dx = U z, then K = U L^-1 (in place, last column first)
            for r in range(m):
                t = PHt[a, r]
                for k in range(r):
                    t -= Si[r, k] * K[a, k]
                K[a, r] = t / Si[r, r]
            t = 0.0
            for r in range(m):
                t += K[a, r] * z[r]
            dx[a] = t
            for r in range(m - 1, -1, -1):
                t = K[a, r]
                for k in range(r + 1, m):
                    t -= Si[k, r] * K[a, k]
                K[a, r] = t / Si[r, r]
    else:  # not positive definite to working precision: the explicit inverse, as the reference does
        for r in range(m):  # (on a copy: S is needed below)
            for q in range(m):
                A[r, q] = S[r, q]
        _invert(A, Si, m)
        nis = 0.0
        for r in range(m):
            t = 0.0
            for q in range(m):
                t += Si[r, q] * yv[q]
            nis += yv[r] * t
        if nis > gate:
            return nis, False
        for a in range(DIM):
            for q in range(m):
                t = 0.0
                for r in range(m):
                    t += PHt[a, r] * Si[r, q]
                K[a, q] = t
            t = 0.0
            for r in range(m):
                t += K[a, r] * yv[r]
            dx[a] = t
    # Joseph form (I - K H) P (I - K H)^T + K R K^T, expanded: with PHt = P H^T and S = H P H^T + R it is
    # P - K PHt^T - PHt K^T + K S K^T = P - K PHt^T - W K^T, W = PHt - K S (exact for any gain K, not only the
    # optimal one, which makes W vanish); the result is symmetric, so the upper triangle is built and mirrored.
    for a in range(DIM):
        for r in range(m):
            t = PHt[a, r]
            for q in range(m):
                t -= K[a, q] * S[q, r]
            KH[a, r] = t  # W
    P = cov[i]
    for a in range(DIM):
        for b in range(a, DIM):
            t = P[a, b]
            for r in range(m):
                t -= K[a, r] * PHt[b, r] + KH[a, r] * K[b, r]
            P[a, b] = t
            P[b, a] = t
    # injection and the reset G = I + [dtheta / 2]x on the attitude rows and columns: P <- G P G^T
    for k in range(3):
        pos[i, k] += dx[k]
        vel[i, k] += dx[3 + k]
        ba[i, k] += dx[9 + k]
        bg[i, k] += dx[12 + k]
    bb[i] += dx[15]
    bm[i] += dx[16]
    tx, ty, tz = dx[6], dx[7], dx[8]
    e0, e1, e2, e3 = _qexp(tx, ty, tz)
    q0, q1, q2, q3 = _qmul(e0, e1, e2, e3, quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3])
    quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3] = _qnormalize(q0, q1, q2, q3)
    hx, hy, hz = 0.5 * tx, 0.5 * ty, 0.5 * tz
    if hx != 0.0 or hy != 0.0 or hz != 0.0:
        for b in range(DIM):  # rows 6..8 <- G rows 6..8
            p6, p7, p8 = P[6, b], P[7, b], P[8, b]
            P[6, b] = p6 - hz * p7 + hy * p8
            P[7, b] = hz * p6 + p7 - hx * p8
            P[8, b] = -hy * p6 + hx * p7 + p8
        for a in range(DIM):  # columns 6..8 <- columns 6..8 G^T
            p6, p7, p8 = P[a, 6], P[a, 7], P[a, 8]
            P[a, 6] = p6 - hz * p7 + hy * p8
            P[a, 7] = hz * p6 + p7 - hx * p8
            P[a, 8] = -hy * p6 + hx * p7 + p8
        for a in range(DIM):  # symmetric again (rounding), as the reference's final symmetrisation
            for k in range(6, 9):
                if a < 6 or a > k:
                    t = 0.5 * (P[a, k] + P[k, a])
                    P[a, k] = t
                    P[k, a] = t
    return nis, True


@numba.njit(cache=True)
def _copy_state(pos, vel, quat, ba, bg, bb, bm, cov):
    return pos.copy(), vel.copy(), quat.copy(), ba.copy(), bg.copy(), bb.copy(), bm.copy(), cov.copy()


@numba.njit(cache=True)
def kalman_fleet(pos, vel, quat, ba, bg, bb, bm, cov, residual, H, R, valid, gate):
    """``ins.kalman_update``: ``residual`` (n, m), ``H`` (n, m, 17), ``R`` (n, m, m), ``valid`` (n, m).

    Returns the new state arrays and ``(y, nis, dof, accepted)``.
    """
    n, m = valid.shape
    out = _copy_state(pos, vel, quat, ba, bg, bb, bm, cov)
    y = np.zeros((n, m))
    nis = np.full(n, np.nan)
    dof = np.zeros(n, dtype=np.int64)
    acc = np.zeros(n, dtype=np.bool_)
    w = _work(m)
    Hv, yv, Rv = w[0], w[1], w[2]
    rows = np.empty(m, dtype=np.int64)
    for i in range(n):
        k = 0
        for r in range(m):
            if valid[i, r]:
                rows[k] = r
                k += 1
                y[i, r] = residual[i, r]
        for a in range(k):
            ra = rows[a]
            yv[a] = residual[i, ra]
            for c in range(DIM):
                Hv[a, c] = H[i, ra, c]
            for b in range(k):
                Rv[a, b] = R[i, ra, rows[b]]
        dof[i] = k
        nis[i], acc[i] = _update_drone(i, *out, k, gate, w)
    return out, y, nis, dof, acc


@numba.njit(cache=True)
def _innovations(n, m):
    """Per drone: residual rows (n, m), NIS (NaN: nothing fused), fused rows, applied."""
    return np.zeros((n, m)), np.full(n, np.nan), np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.bool_)


@numba.njit(cache=True)
def _baro_into(out, z, var, valid, gate, y, nis, dof, acc):
    """The barometer update applied to the state arrays ``out`` in place."""
    pos, bb = out[0], out[5]
    w = _work(1)
    Hv, yv, Rv = w[0], w[1], w[2]
    Hv[0, 2] = 1.0
    Hv[0, 15] = 1.0
    for i in range(pos.shape[0]):
        if not (valid[i] and math.isfinite(z[i])):
            continue
        r = z[i] - pos[i, 2] - bb[i]
        yv[0] = r if math.isfinite(r) else 0.0
        y[i, 0] = yv[0]
        Rv[0, 0] = var[i]
        dof[i] = 1
        nis[i], acc[i] = _update_drone(i, *out, 1, gate, w)


@numba.njit(cache=True)
def baro_fleet(pos, vel, quat, ba, bg, bb, bm, cov, z, var, valid, gate):
    """``ins.update_baro_altitude``: ``z = p_z + b_baro + noise`` of variance ``var`` (n,)."""
    out = _copy_state(pos, vel, quat, ba, bg, bb, bm, cov)
    y, nis, dof, acc = _innovations(pos.shape[0], 1)
    _baro_into(out, z, var, valid, gate, y, nis, dof, acc)
    return out, y, nis, dof, acc


@numba.njit(cache=True)
def _heading_into(out, z, var, offset, valid, gate, y, nis, dof, acc):
    """The heading update applied to the state arrays ``out`` in place."""
    quat, bm = out[2], out[6]
    w = _work(1)
    Hv, yv, Rv = w[0], w[1], w[2]
    if offset:
        Hv[0, 16] = 1.0
    for i in range(quat.shape[0]):
        if not (valid[i] and math.isfinite(z[i])):
            continue
        q0, q1, q2, q3 = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
        r00 = 1 - 2 * (q2 * q2 + q3 * q3)
        r10 = 2 * (q1 * q2 + q0 * q3)
        r20 = 2 * (q1 * q3 - q0 * q2)
        h2 = max(r00 * r00 + r10 * r10, 1e-12)
        Hv[0, 6] = -r00 * r20 / h2
        Hv[0, 7] = -r10 * r20 / h2
        Hv[0, 8] = 1.0
        r = _wrap(z[i] - math.atan2(r10, r00) - (bm[i] if offset else 0.0))
        yv[0] = r if math.isfinite(r) else 0.0
        y[i, 0] = yv[0]
        Rv[0, 0] = var[i]
        dof[i] = 1
        nis[i], acc[i] = _update_drone(i, *out, 1, gate, w)


@numba.njit(cache=True)
def heading_fleet(pos, vel, quat, ba, bg, bb, bm, cov, z, var, offset, valid, gate):
    """``ins._heading_update``: ``z = yaw (+ b_mag when offset) + noise`` of variance ``var`` (n,)."""
    out = _copy_state(pos, vel, quat, ba, bg, bb, bm, cov)
    y, nis, dof, acc = _innovations(pos.shape[0], 1)
    _heading_into(out, z, var, offset, valid, gate, y, nis, dof, acc)
    return out, y, nis, dof, acc


@numba.njit(cache=True)
def _fix_into(out, z, C, first, valid, gate, y, nis, dof, acc):
    """The direct fix of states ``first .. first + k`` applied to the state arrays ``out`` in place."""
    n, k = z.shape
    w = _work(k)
    Hv, yv, Rv = w[0], w[1], w[2]
    for r in range(k):
        Hv[r, first + r] = 1.0
    est = out[0] if first == 0 else out[1]
    for i in range(n):
        ok = valid[i]
        for r in range(k):
            ok = ok and math.isfinite(z[i, r])
        if not ok:
            continue
        for r in range(k):
            e = z[i, r] - est[i, r]
            yv[r] = e if math.isfinite(e) else 0.0
            y[i, r] = yv[r]
            for q in range(k):
                Rv[r, q] = C[i, r, q]
        dof[i] = k
        nis[i], acc[i] = _update_drone(i, *out, k, gate, w)


@numba.njit(cache=True)
def fix_fleet(pos, vel, quat, ba, bg, bb, bm, cov, z, C, first, valid, gate):
    """``ins.update_position`` (``first = 0``, ``z`` (n, 2 or 3)) and ``ins.update_velocity`` (``first = 3``):
    the states ``first .. first + k`` measured directly with covariance ``C`` (n, k, k)."""
    out = _copy_state(pos, vel, quat, ba, bg, bb, bm, cov)
    y, nis, dof, acc = _innovations(z.shape[0], z.shape[1])
    _fix_into(out, z, C, first, valid, gate, y, nis, dof, acc)
    return out, y, nis, dof, acc


@numba.njit(cache=True)
def env_step_fleet(
    pos,
    vel,
    quat,
    ba,
    bg,
    bm,
    cquat,
    cba,
    cbg,
    cbb,
    ccov,
    accel,
    gyro,
    dt,
    gravity,
    inv_tau,
    q_rates,
    baro_var,
    alive,
    z_baro,
    var_baro,
    z_mag,
    var_mag,
    rest,
    var_zupt,
):
    """``ins.env_step``: the covariance propagated from the last covariance step's state (``c*``) over the env
    step, on the strapdown's nominal state; then barometer, magnetometer (both where ``alive``) and zero
    velocity (where ``rest``). Returns the new state arrays."""
    n = pos.shape[0]
    _, _, _, bb, cov = predict_fleet(pos, vel, cquat, cba, cbg, cbb, ccov, accel, gyro, dt, gravity, inv_tau,
                                     q_rates, baro_var, alive)  # fmt: skip
    out = (pos.copy(), vel.copy(), quat.copy(), ba.copy(), bg.copy(), bb, bm.copy(), cov)
    y, nis, dof, acc = _innovations(n, 1)
    _baro_into(out, z_baro, var_baro, alive, math.inf, y, nis, dof, acc)
    y, nis, dof, acc = _innovations(n, 1)
    _heading_into(out, z_mag, var_mag, True, alive, math.inf, y, nis, dof, acc)
    zero = np.zeros((n, 3))
    C = np.zeros((n, 3, 3))
    for i in range(n):
        for k in range(3):
            C[i, k, k] = var_zupt
    y, nis, dof, acc = _innovations(n, 3)
    _fix_into(out, zero, C, 3, rest, math.inf, y, nis, dof, acc)
    return out


@numba.njit(**LEAF)
def _landmark_rows(R, px, py, pz, L, mount, J, Hrow):
    """Predicted ``(az, el, range)`` of the world point ``L`` (3,) and the rows ``Hrow`` (3, 17).

    ``J`` (3, 3) is scratch (``d(az, el, r) / d d_B``).
    """
    wx, wy, wz = L[0] - px, L[1] - py, L[2] - pz
    dx = R[0, 0] * wx + R[1, 0] * wy + R[2, 0] * wz - mount[0]
    dy = R[0, 1] * wx + R[1, 1] * wy + R[2, 1] * wz - mount[1]
    dz = R[0, 2] * wx + R[1, 2] * wy + R[2, 2] * wz - mount[2]
    rho2 = max(dx * dx + dy * dy, 1e-12)
    rho = math.sqrt(rho2)
    r2 = rho2 + dz * dz
    r = math.sqrt(r2)
    J[0, 0], J[0, 1], J[0, 2] = -dy / rho2, dx / rho2, 0.0
    J[1, 0], J[1, 1], J[1, 2] = -dx * dz / (r2 * rho), -dy * dz / (r2 * rho), rho / r2
    J[2, 0], J[2, 1], J[2, 2] = dx / r, dy / r, dz / r
    for a in range(3):
        # J R^T: the position rows are its negative
        g0 = J[a, 0] * R[0, 0] + J[a, 1] * R[0, 1] + J[a, 2] * R[0, 2]
        g1 = J[a, 0] * R[1, 0] + J[a, 1] * R[1, 1] + J[a, 2] * R[1, 2]
        g2 = J[a, 0] * R[2, 0] + J[a, 1] * R[2, 1] + J[a, 2] * R[2, 2]
        Hrow[a, 0], Hrow[a, 1], Hrow[a, 2] = -g0, -g1, -g2
        # J R^T [w]x
        Hrow[a, 6] = g1 * wz - g2 * wy
        Hrow[a, 7] = -g0 * wz + g2 * wx
        Hrow[a, 8] = g0 * wy - g1 * wx
    return math.atan2(dy, dx), math.atan2(dz, rho), r


@numba.njit(cache=True)
def landmark_model_fleet(quat, pos, L, mount):
    """``ins.landmark_model``: predictions (n, K, 3) and Jacobians (n, K, 3, 17)."""
    n, K = L.shape[0], L.shape[1]
    pred = np.empty((n, K, 3))
    H = np.zeros((n, K, 3, DIM))
    R = np.empty((3, 3))
    J = np.empty((3, 3))
    for i in range(n):
        _rot(quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3], R)
        for j in range(K):
            a, e, r = _landmark_rows(R, pos[i, 0], pos[i, 1], pos[i, 2], L[i, j], mount, J, H[i, j])
            pred[i, j, 0], pred[i, j, 1], pred[i, j, 2] = a, e, r
    return pred, H


@numba.njit(cache=True)
def landmark_fleet(
    pos, vel, quat, ba, bg, bb, bm, cov, L, az, el, rng, var_angle, var_range, with_range, mount, valid, gate
):
    """``ins.update_landmark_bearings``: rows ``[az_j, el_j, (r_j)]`` per landmark ``j``, diagonal noise."""
    n, K = valid.shape
    rows = 3 if with_range else 2
    out = _copy_state(pos, vel, quat, ba, bg, bb, bm, cov)
    y = np.zeros((n, K * rows))
    nis = np.full(n, np.nan)
    dof = np.zeros(n, dtype=np.int64)
    acc = np.zeros(n, dtype=np.bool_)
    w = _work(K * rows)
    Hv, yv, Rv = w[0], w[1], w[2]
    R = np.empty((3, 3))
    J = np.empty((3, 3))
    Hrow = np.zeros((3, DIM))
    for i in range(n):
        _rot(quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3], R)
        Rv[:] = 0.0
        k = 0
        for j in range(K):
            if not (
                valid[i, j]
                and math.isfinite(L[i, j, 0])
                and math.isfinite(L[i, j, 1])
                and math.isfinite(L[i, j, 2])
            ):
                continue
            pa, pe, pr = _landmark_rows(R, pos[i, 0], pos[i, 1], pos[i, 2], L[i, j], mount, J, Hrow)
            if not pr > 1e-6:
                continue
            res = (_wrap(az[i, j] - pa), _wrap(el[i, j] - pe), rng[i, j] - pr if with_range else 0.0)
            for a in range(rows):
                if not math.isfinite(res[a]):
                    continue
                y[i, j * rows + a] = res[a]
                yv[k] = res[a]
                Rv[k, k] = var_angle if a < 2 else var_range[i, j]
                for c in range(DIM):
                    Hv[k, c] = Hrow[a, c]
                k += 1
        dof[i] = k
        nis[i], acc[i] = _update_drone(i, *out, k, gate, w)
    return out, y, nis, dof, acc


# ----- read-outs -------------------------------------------------------------------------------------------
@numba.njit(cache=True)
def rpy_fleet(quat):
    """``ins.euler_rpy``: (n, 3) ZYX roll, pitch, yaw of the quaternions (n, 4)."""
    n = quat.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        q0, q1, q2, q3 = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
        out[i, 0] = math.atan2(2 * (q2 * q3 + q0 * q1), 1 - 2 * (q1 * q1 + q2 * q2))
        out[i, 1] = math.asin(min(1.0, max(-1.0, -2 * (q1 * q3 - q0 * q2))))
        out[i, 2] = math.atan2(2 * (q1 * q2 + q0 * q3), 1 - 2 * (q2 * q2 + q3 * q3))
    return out


@numba.njit(cache=True)
def _rpy_quat(r, p, y):
    """``rotations.rpy_to_quat`` of one ZYX roll-pitch-yaw."""
    cr, sr = math.cos(0.5 * r), math.sin(0.5 * r)
    cp, sp = math.cos(0.5 * p), math.sin(0.5 * p)
    cy, sy = math.cos(0.5 * y), math.sin(0.5 * y)
    return (
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    )


@numba.njit(**LEAF)
def _attitude_error(quat, i, true_rpy, out, o):
    """``ins.attitude_error`` of drone ``i`` into ``out[o:o + 3]``: ``Log(q_true q_est^-1)``."""
    t0, t1, t2, t3 = _rpy_quat(true_rpy[i, 0], true_rpy[i, 1], true_rpy[i, 2])
    w, x, y, z = _qmul(t0, t1, t2, t3, quat[i, 0], -quat[i, 1], -quat[i, 2], -quat[i, 3])
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    w = min(1.0, max(-1.0, w))
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-10:
        k = 2.0 / (1.0 if w == 0 else w)
    else:
        k = 2.0 * math.atan2(s, w) / s
    out[o], out[o + 1], out[o + 2] = k * x, k * y, k * z


@numba.njit(cache=True)
def attitude_error_fleet(quat, true_rpy):
    """(n, 3) ``ins.attitude_error``."""
    n = quat.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        _attitude_error(quat, i, true_rpy, out[i], 0)
    return out


@numba.njit(cache=True)
def nav_errors_fleet(pos, vel, quat, cov, true_pos, true_vel, true_rpy):
    """Per drone: errors ``[p - p_true, v - v_true, attitude_error]`` (n, 9), ``ins.nees`` (n,), and the one
    sigma of the first nine error states (n, 9)."""
    n = pos.shape[0]
    err = np.empty((n, 9))
    nees = np.empty(n)
    sd = np.empty((n, 9))
    S = np.empty((9, 9))
    Si = np.empty((9, 9))
    t_err = np.empty(9)
    z9 = np.empty(9)
    for i in range(n):
        e = err[i]
        for k in range(3):
            e[k] = pos[i, k] - true_pos[i, k]
            e[3 + k] = vel[i, k] - true_vel[i, k]
        _attitude_error(quat, i, true_rpy, e, 6)
        for a in range(9):
            sd[i, a] = math.sqrt(max(cov[i, a, a], 0.0))
        for a in range(6):  # the filter's error is truth minus estimate (as the attitude error is)
            t_err[a] = -e[a]
        for a in range(6, 9):
            t_err[a] = e[a]
        # e^T P^-1 e = |L^-1 e|^2 with P = L L^T (Cholesky, L in Si); the explicit inverse where P is not
        # positive definite to working precision
        for a in range(9):
            for b in range(9):
                S[a, b] = cov[i, a, b]
        if _cholesky(S, Si, 9):
            s = _whitened_norm2(Si, t_err, z9, 9)
        else:
            s = 0.0
            _invert(S, Si, 9)
            for a in range(9):
                t = 0.0
                for b in range(9):
                    t += Si[a, b] * t_err[b]
                s += t_err[a] * t
        nees[i] = s / 9.0
    return err, nees, sd
