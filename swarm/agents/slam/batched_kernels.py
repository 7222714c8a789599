"""The batched EKF-SLAM's compiled path (numba): scalar loops over drones and landmark slots.

These kernels compute what the numpy path of :class:`~swarm.agents.slam.batched.BatchedEkfSlam` computes (which
stays the reference, ``compiled=False``), on the same padded arrays, one drone at a time:

* :func:`predict_fleet`: the motion model and its Jacobians on the pose rows and columns (of the drone's own
  map only: the slots it has not filled are zero and stay zero);
* :func:`associate_fleet`: ``"known"`` (the latest slot of each id) or ``"nn"`` (candidate pre-filter,
  individual Mahalanobis distances, greedy nearest neighbour in order of distance, the "no landmark explains
  it" rule and the tentative-landmark rule, sequential in detection order);
* :func:`correct_fleet`: the Joseph-form correction with the paired detections stacked in detection order
  (the sparse measurement Jacobian, Cholesky of the innovation covariance, the two dense products by BLAS on
  the drone's own ``3 + 2 M_i`` state), then the new landmarks in detection order with their
  cross-covariances, the full-map rule counting what is dropped.

Detections are the columns of the padded ``(N, K)`` scan where ``mask`` is set, in column order (the order
:class:`~swarm.agents.slam.ekf.EkfSlam` sees them in).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from swarm.agents.estimation.linalg import cholesky
from swarm.geometry_kernels import wrap_angle_scalar
from swarm.world.camera_landmark_kernels import stable_order

_wrap = wrap_angle_scalar


@numba.njit(cache=True)
def predict_fleet(mu, P, count, step, u, dt, Q, act):
    """Propagate every active drone (arrays updated in place); ``Q`` ``(N, 3, 3)``."""
    n = mu.shape[0]
    top = np.empty((3, P.shape[1]))
    left = np.empty((P.shape[1], 3))
    F = np.eye(3)
    G = np.zeros((3, 3))
    for i in range(n):
        if not act[i]:
            continue
        d = 3 + 2 * count[i]
        x, y, yaw = mu[i, 0], mu[i, 1], mu[i, 2]
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy = u[i, 0] * dt, u[i, 1] * dt
        F[0, 2] = -s * dx - c * dy
        F[1, 2] = c * dx - s * dy
        G[0, 0], G[0, 1], G[1, 0], G[1, 1], G[2, 2] = dt * c, dt * -s, dt * s, dt * c, dt
        Pi = P[i]
        # top = F P[:3, :]
        for a in range(3):
            for j in range(d):
                top[a, j] = F[a, 0] * Pi[0, j] + F[a, 1] * Pi[1, j] + F[a, 2] * Pi[2, j]
        # left = P[:, :3] with its pose rows replaced by top[:, :3], times F^T
        for j in range(d):
            if j < 3:
                l0, l1, l2 = top[j, 0], top[j, 1], top[j, 2]
            else:
                l0, l1, l2 = Pi[j, 0], Pi[j, 1], Pi[j, 2]
            for a in range(3):
                left[j, a] = l0 * F[a, 0] + l1 * F[a, 1] + l2 * F[a, 2]
        # + G Q G^T on the pose block
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for k in range(3):
                    gq = G[a, 0] * Q[i, 0, k] + G[a, 1] * Q[i, 1, k] + G[a, 2] * Q[i, 2, k]
                    acc += gq * G[b, k]
                left[a, b] += acc
        for a in range(3):  # top[:, :3] = left[:3, :] (as the numpy path)
            for b in range(3):
                top[a, b] = left[a, b]
        for a in range(3):
            for j in range(d):
                v = 0.5 * (top[a, j] + left[j, a])
                Pi[a, j] = v
                Pi[j, a] = v
        mu[i, 0] = x + c * dx - s * dy
        mu[i, 1] = y + s * dx + c * dy
        mu[i, 2] = _wrap(yaw + u[i, 2] * dt)
        step[i] += 1


@numba.njit(cache=True)
def _tentative(
    i, px, py, unexpl, confirmed, tent_pts, tent_hits, tent_last, tent_n, step, min_hits, radius, window
):
    """TentativeLandmarks.observe for drone ``i``: unexplained detections (column order) -> confirmed."""
    # forget the ones not seen within the window (order kept)
    w = 0
    for k in range(tent_n[i]):
        if step - tent_last[i, k] <= window:
            tent_pts[i, w, 0] = tent_pts[i, k, 0]
            tent_pts[i, w, 1] = tent_pts[i, k, 1]
            tent_hits[i, w] = tent_hits[i, k]
            tent_last[i, w] = tent_last[i, k]
            w += 1
    for k in range(w, tent_n[i]):
        tent_pts[i, k, 0] = 0.0
        tent_pts[i, k, 1] = 0.0
        tent_hits[i, k] = 0
        tent_last[i, k] = 0
    tn = w
    kc = unexpl.shape[0]
    if min_hits <= 1:
        for c in range(kc):
            confirmed[c] = unexpl[c]
        tent_n[i] = tn
        return
    taken = np.zeros(tn + kc, dtype=np.bool_)
    for c in range(kc):
        if not unexpl[c]:
            continue
        best, best_d = -1, radius
        for k in range(tn):
            if taken[k]:
                continue
            d = math.hypot(px[c] - tent_pts[i, k, 0], py[c] - tent_pts[i, k, 1])
            if d <= best_d:  # the last of equally near ones, as TentativeLandmarks
                best, best_d = k, d
        if best < 0:
            tent_pts[i, tn, 0] = px[c]
            tent_pts[i, tn, 1] = py[c]
            tent_hits[i, tn] = 1
            tent_last[i, tn] = step
            taken[tn] = True
            tn += 1
            continue
        taken[best] = True
        tent_hits[i, best] += 1
        h = tent_hits[i, best]
        tent_pts[i, best, 0] = tent_pts[i, best, 0] + (px[c] - tent_pts[i, best, 0]) / h
        tent_pts[i, best, 1] = tent_pts[i, best, 1] + (py[c] - tent_pts[i, best, 1]) / h
        tent_last[i, best] = step
        confirmed[c] = h >= min_hits
    # confirmed ones leave the list
    w = 0
    for k in range(tn):
        if tent_hits[i, k] < min_hits:
            tent_pts[i, w, 0] = tent_pts[i, k, 0]
            tent_pts[i, w, 1] = tent_pts[i, k, 1]
            tent_hits[i, w] = tent_hits[i, k]
            tent_last[i, w] = tent_last[i, k]
            w += 1
    for k in range(w, tn):
        tent_pts[i, k, 0] = 0.0
        tent_pts[i, k, 1] = 0.0
        tent_hits[i, k] = 0
        tent_last[i, k] = 0
    tent_n[i] = w


@numba.njit(cache=True)
def associate_fleet(mu, P, count, slot_ids, step, r, b, mask, ids, known, gate, explained, cand_radius, R,
                    min_hits, tent_radius, window, tent_pts, tent_hits, tent_last, tent_n, slot, new):  # fmt: skip
    """Pair the detections of every drone with map slots (``slot``, -1) and flag new landmarks (``new``).

    ``"nn"`` also runs the tentative rule (its arrays updated in place; they need room for ``K`` more).
    """
    n, kc = r.shape
    cap = slot_ids.shape[1]
    px = np.empty(kc)
    py = np.empty(kc)
    zb = np.empty(kc)
    d2 = np.empty((kc, max(cap, 1)))
    cand = np.zeros(max(cap, 1), dtype=np.bool_)
    unexpl = np.zeros(kc, dtype=np.bool_)
    confirmed = np.zeros(kc, dtype=np.bool_)
    pair_d = np.empty(kc * max(cap, 1))
    pair_c = np.empty(kc * max(cap, 1), dtype=np.int64)
    pair_j = np.empty(kc * max(cap, 1), dtype=np.int64)
    row_free = np.zeros(kc, dtype=np.bool_)
    col_free = np.zeros(max(cap, 1), dtype=np.bool_)
    r0, r1 = R[0, 0], R[1, 1]
    r01, r10 = R[0, 1], R[1, 0]
    for i in range(n):
        any_det = False
        for c in range(kc):
            slot[i, c] = -1
            new[i, c] = False
            if mask[i, c]:
                any_det = True
        if not any_det:
            continue
        if known:
            for c in range(kc):
                lid = ids[i, c]
                if not mask[i, c] or lid < 0:
                    continue
                last = -1
                for j in range(cap):
                    if slot_ids[i, j] == lid:
                        last = j
                if last >= 0:
                    slot[i, c] = last
                else:
                    new[i, c] = True
            continue
        x, y, yaw = mu[i, 0], mu[i, 1], mu[i, 2]
        for c in range(kc):
            unexpl[c] = mask[i, c]
            confirmed[c] = False
            if mask[i, c]:
                zb[c] = _wrap(b[i, c])
                a = yaw + zb[c]
                px[c] = x + r[i, c] * math.cos(a)
                py[c] = y + r[i, c] * math.sin(a)
        cnt = count[i]
        any_cand = False
        for j in range(cnt):
            lx, ly = mu[i, 3 + 2 * j], mu[i, 4 + 2 * j]
            cand[j] = False
            for c in range(kc):
                if mask[i, c]:
                    ex, ey = lx - px[c], ly - py[c]
                    if math.sqrt(ex * ex + ey * ey) <= cand_radius:
                        cand[j] = True
                        any_cand = True
                        break
        if any_cand:
            Pi = P[i]
            npair = 0
            for j in range(cnt):
                if not cand[j]:
                    for c in range(kc):
                        d2[c, j] = np.inf
                    continue
                o = 3 + 2 * j
                dx, dy = mu[i, o] - x, mu[i, o + 1] - y
                q = max(dx * dx + dy * dy, 1e-12)
                rr = math.sqrt(q)
                zr = rr
                zbh = _wrap(math.atan2(dy, dx) - yaw)
                # H = [Hx | Hl] on (x, y, yaw, lx, ly)
                h0 = (-dx / rr, -dy / rr, 0.0, dx / rr, dy / rr)
                h1 = (dy / q, -dx / q, -1.0, -dy / q, dx / q)
                idx = (0, 1, 2, o, o + 1)
                s00 = r0
                s01 = r01
                s10 = r10
                s11 = r1
                for a in range(5):
                    pa0 = 0.0
                    pa1 = 0.0
                    for bb in range(5):
                        pab = Pi[idx[a], idx[bb]]
                        pa0 += pab * h0[bb]
                        pa1 += pab * h1[bb]
                    s00 += h0[a] * pa0
                    s01 += h0[a] * pa1
                    s10 += h1[a] * pa0
                    s11 += h1[a] * pa1
                det = s00 * s11 - s01 * s10
                i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det
                for c in range(kc):
                    if not mask[i, c]:
                        d2[c, j] = np.inf
                        continue
                    n0 = r[i, c] - zr
                    n1 = _wrap(zb[c] - zbh)
                    v = n0 * (i00 * n0 + i01 * n1) + n1 * (i10 * n0 + i11 * n1)
                    d2[c, j] = v
                    if v <= gate:
                        pair_d[npair] = v
                        pair_c[npair] = c
                        pair_j[npair] = j
                        npair += 1
            # greedy nearest neighbour: gated pairings in order of distance, one landmark per detection
            if npair:
                order = stable_order(pair_d[:npair])
                for c in range(kc):
                    row_free[c] = True
                for j in range(cnt):
                    col_free[j] = True
                for t in range(npair):
                    p = order[t]
                    c, j = pair_c[p], pair_j[p]
                    if row_free[c] and col_free[j]:
                        slot[i, c] = j
                        row_free[c] = False
                        col_free[j] = False
            for c in range(kc):
                if not unexpl[c]:
                    continue
                if slot[i, c] >= 0:
                    unexpl[c] = False
                    continue
                for j in range(cnt):
                    if cand[j] and not d2[c, j] > explained:
                        unexpl[c] = False
                        break
        has = False
        for c in range(kc):
            if unexpl[c]:
                has = True
        if has:
            _tentative(i, px, py, unexpl, confirmed, tent_pts, tent_hits, tent_last, tent_n, step[i], min_hits,
                       tent_radius, window)  # fmt: skip
            for c in range(kc):
                new[i, c] = confirmed[c] and unexpl[c]


@numba.njit(cache=True)
def predict_associate_fleet(mu, P, count, slot_ids, step, u, dt, Q, act, r, b, mask, ids, known, gate, explained,
                            cand_radius, R, min_hits, tent_radius, window, tent_pts, tent_hits, tent_last, tent_n,
                            slot, new):  # fmt: skip
    """:func:`predict_fleet` then :func:`associate_fleet` in one call (``BatchedEkfSlam.predict_update``)."""
    predict_fleet(mu, P, count, step, u, dt, Q, act)
    associate_fleet(mu, P, count, slot_ids, step, r, b, mask, ids, known, gate, explained, cand_radius, R, min_hits,
                    tent_radius, window, tent_pts, tent_hits, tent_last, tent_n, slot, new)  # fmt: skip


@numba.njit(cache=True)
def _cholesky_solve(S, B):
    """``S^-1 B`` for symmetric positive definite ``S`` (in place in ``B``); False if not positive definite."""
    m = S.shape[0]
    L = np.zeros((m, m))
    if not cholesky(S, L, m):
        return False
    ncol = B.shape[1]
    for i in range(m):  # forward: L Y = B
        for k in range(i):
            lik = L[i, k]
            if lik != 0.0:
                for c in range(ncol):
                    B[i, c] -= lik * B[k, c]
        inv = 1.0 / L[i, i]
        for c in range(ncol):
            B[i, c] *= inv
    for i in range(m - 1, -1, -1):  # backward: L^T X = Y
        for k in range(i + 1, m):
            lki = L[k, i]
            if lki != 0.0:
                for c in range(ncol):
                    B[i, c] -= lki * B[k, c]
        inv = 1.0 / L[i, i]
        for c in range(ncol):
            B[i, c] *= inv
    return True


@numba.njit(cache=True)
def _lu_solve(S, B):
    """``S^-1 B`` by Gaussian elimination with partial pivoting (in place; ``S`` is overwritten)."""
    m = S.shape[0]
    ncol = B.shape[1]
    for j in range(m):
        p = j
        for i in range(j + 1, m):
            if abs(S[i, j]) > abs(S[p, j]):
                p = i
        if p != j:
            for c in range(m):
                S[j, c], S[p, c] = S[p, c], S[j, c]
            for c in range(ncol):
                B[j, c], B[p, c] = B[p, c], B[j, c]
        piv = S[j, j]
        for i in range(j + 1, m):
            f = S[i, j] / piv
            if f != 0.0:
                for c in range(j, m):
                    S[i, c] -= f * S[j, c]
                for c in range(ncol):
                    B[i, c] -= f * B[j, c]
    for i in range(m - 1, -1, -1):
        for k in range(i + 1, m):
            f = S[i, k]
            if f != 0.0:
                for c in range(ncol):
                    B[i, c] -= f * B[k, c]
        inv = 1.0 / S[i, i]
        for c in range(ncol):
            B[i, c] *= inv


@numba.njit(cache=True)
def _correct_one(mu_i, P_i, d, zr, zb, sl, kp, R, out_nis):
    """Joseph-form correction of one drone with ``kp`` paired detections (slots ``sl``) on its ``d`` states."""
    m = 2 * kp
    Hx = np.zeros((m, 3))
    Hl = np.zeros((m, 2))
    col = np.empty(m, dtype=np.int64)
    nu = np.empty(m)
    x, y, yaw = mu_i[0], mu_i[1], mu_i[2]
    for k in range(kp):
        o = 3 + 2 * sl[k]
        dx, dy = mu_i[o] - x, mu_i[o + 1] - y
        q = max(dx * dx + dy * dy, 1e-12)
        rr = math.sqrt(q)
        Hx[2 * k, 0], Hx[2 * k, 1] = -dx / rr, -dy / rr
        Hx[2 * k + 1, 0], Hx[2 * k + 1, 1], Hx[2 * k + 1, 2] = dy / q, -dx / q, -1.0
        Hl[2 * k, 0], Hl[2 * k, 1] = dx / rr, dy / rr
        Hl[2 * k + 1, 0], Hl[2 * k + 1, 1] = -dy / q, dx / q
        col[2 * k] = o
        col[2 * k + 1] = o
        nu[2 * k] = zr[k] - rr
        nu[2 * k + 1] = _wrap(zb[k] - _wrap(math.atan2(dy, dx) - yaw))
    Pd = np.ascontiguousarray(P_i[:d, :d])
    # H P in row layout (P symmetric): row = Hx P[:3, :] + Hl P[o:o+2, :]
    HP = np.empty((m, d + 1))
    for a in range(m):
        o = col[a]
        for j in range(d):
            HP[a, j] = (Hx[a, 0] * Pd[0, j] + Hx[a, 1] * Pd[1, j] + Hx[a, 2] * Pd[2, j]
                        + Hl[a, 0] * Pd[o, j] + Hl[a, 1] * Pd[o + 1, j])  # fmt: skip
        HP[a, d] = nu[a]
    S = np.empty((m, m))
    for a in range(m):
        for bb in range(m):
            o = col[bb]
            S[a, bb] = (HP[a, 0] * Hx[bb, 0] + HP[a, 1] * Hx[bb, 1] + HP[a, 2] * Hx[bb, 2]
                        + HP[a, o] * Hl[bb, 0] + HP[a, o + 1] * Hl[bb, 1])  # fmt: skip
    for a in range(m):
        S[a, a] += R[a % 2]
    HPn = HP[:, :d].copy()
    sol = HP.copy()
    if not _cholesky_solve(S, sol):  # not positive definite (rounding): LU, as the numpy path's fallback
        sol = HP.copy()
        _lu_solve(S.copy(), sol)
    Kt = np.ascontiguousarray(sol[:, :d])
    nis = 0.0
    for a in range(m):
        nis += nu[a] * sol[a, d]
    out_nis[0] = nis
    for j in range(d):
        acc = 0.0
        for a in range(m):
            acc += nu[a] * Kt[a, j]
        mu_i[j] += acc
    mu_i[2] = _wrap(mu_i[2])
    # Joseph form as EkfSlam (see BatchedEkfSlam._correct_chunk): C = P - (H P)^T K^T; P' = C - K (H C - R K^T)
    C = Pd - np.dot(HPn.T, Kt)
    N = np.empty((m, d))
    for a in range(m):
        o = col[a]
        ra = R[a % 2]
        for j in range(d):
            N[a, j] = (Hx[a, 0] * C[0, j] + Hx[a, 1] * C[1, j] + Hx[a, 2] * C[2, j]
                       + Hl[a, 0] * C[o, j] + Hl[a, 1] * C[o + 1, j]) - ra * Kt[a, j]  # fmt: skip
    C -= np.dot(Kt.T, N)
    for a in range(d):
        for j in range(a, d):
            v = 0.5 * (C[a, j] + C[j, a])
            P_i[a, j] = v
            P_i[j, a] = v


@numba.njit(cache=True)
def correct_fleet(mu, P, count, slot_ids, r, b, mask, ids, slot, new, max_landmarks, R, nis, nis_dof, paired,
                  added, dropped, out):  # fmt: skip
    """Correct every drone with its paired detections, then add its new landmarks (full-map rule).

    ``out`` ``(N, K)``: the slot each detection was paired with or started (-1). The arrays must already hold
    room for every landmark that will be added (the caller grows them).
    """
    n, kc = r.shape
    zr = np.empty(kc)
    zb = np.empty(kc)
    sl = np.empty(kc, dtype=np.int64)
    one = np.empty(1)
    for i in range(n):
        kp = 0
        live = False
        for c in range(kc):
            out[i, c] = -1
            live = live or mask[i, c]
        if not live:  # inactive or nothing seen: the counters stay as they are
            continue
        for c in range(kc):
            if mask[i, c] and slot[i, c] >= 0:
                zr[kp] = r[i, c]
                zb[kp] = _wrap(b[i, c])
                sl[kp] = slot[i, c]
                out[i, c] = slot[i, c]
                kp += 1
        paired[i] = kp
        if kp:
            _correct_one(mu[i], P[i], 3 + 2 * count[i], zr, zb, sl, kp, R, one)
            nis[i] = one[0]
            nis_dof[i] = 2 * kp
        na = 0
        for c in range(kc):
            if not (mask[i, c] and new[i, c]):
                continue
            if count[i] >= max_landmarks:
                dropped[i] += 1
                continue
            d = 3 + 2 * count[i]
            _add_one(mu[i], P[i], d, r[i, c], _wrap(b[i, c]), R)
            slot_ids[i, count[i]] = ids[i, c]
            out[i, c] = count[i]
            count[i] += 1
            na += 1
        added[i] = na


@numba.njit(cache=True)
def _add_one(mu_i, P_i, d, rg, br, R):
    """Initialise one landmark at states ``d, d + 1`` from range ``rg`` and bearing ``br``."""
    a = mu_i[2] + br
    c, s = math.cos(a), math.sin(a)
    g02, g12 = -rg * s, rg * c  # Gx = [[1, 0, -r s], [0, 1, r c]]
    z00, z01, z10, z11 = c, -rg * s, s, rg * c  # Gz
    for j in range(d):
        v0 = P_i[0, j] + g02 * P_i[2, j]
        v1 = P_i[1, j] + g12 * P_i[2, j]
        P_i[d, j] = v0
        P_i[d + 1, j] = v1
        P_i[j, d] = v0
        P_i[j, d + 1] = v1
    # Gx Pxx Gx^T + Gz R Gz^T (R diagonal), symmetrised
    c00 = P_i[d, 0] + g02 * P_i[d, 2]
    c01 = P_i[d, 1] + g12 * P_i[d, 2]
    c10 = P_i[d + 1, 0] + g02 * P_i[d + 1, 2]
    c11 = P_i[d + 1, 1] + g12 * P_i[d + 1, 2]
    r0, r1 = R[0], R[1]
    c00 += z00 * z00 * r0 + z01 * z01 * r1
    c11 += z10 * z10 * r0 + z11 * z11 * r1
    off = 0.5 * (c01 + c10) + (z00 * z10 * r0 + z01 * z11 * r1)
    P_i[d, d] = c00
    P_i[d + 1, d + 1] = c11
    P_i[d, d + 1] = off
    P_i[d + 1, d] = off
    mu_i[d] = mu_i[0] + rg * c
    mu_i[d + 1] = mu_i[1] + rg * s
