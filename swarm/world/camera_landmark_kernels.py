"""The camera-landmark frame compiled (numba): scalar loops over drones, landmarks and building boxes.

The same steps as the numpy path of :func:`swarm.world.camera_landmarks.observe_landmarks` (the reference):
:func:`candidates` does the range cull, the projection (in front, inside the image) and the occlusion test
(the same broad phase and slab test as :func:`~swarm.world.camera_landmarks.segments_blocked`), listing the
surviving (drone, landmark) pairs in the same order (drone, then landmark); the caller draws the noise for
them from its Generator in the same order as the numpy path; :func:`finish` applies it, keeps what still lands
in the image, converts the pixel to bearings and the depth to a range, and packs each drone's ``K`` nearest.
:func:`planar_scan` is the planar conversion the SLAM consumes (levelling, planar ids, one detection per
planar landmark).
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def stable_order(values):
    """Indices that sort ``values`` ascending, equal ones in their order (insertion sort: short lists; the
    SLAM's kernels use it too)."""
    m = values.shape[0]
    order = np.arange(m)
    for a in range(1, m):
        o = order[a]
        v = values[o]
        b = a - 1
        while b >= 0 and values[order[b]] > v:
            order[b + 1] = order[b]
            b -= 1
        order[b + 1] = o
    return order


@numba.njit(cache=True)
def _blocked(sx, sy, sz, ex, ey, ez, bcx, bcy, bhx, bhy, bh, bc, bs, radius2, margin):
    """Whether the segment ``s -> e`` passes through any box (broad phase, then a slab test in its frame)."""
    ox, oy = sx, sy
    dx, dy = ex - sx, ey - sy
    dd = max(dx * dx + dy * dy, 1e-18)
    low = min(sz, ez)
    for k in range(bcx.shape[0]):
        if not low < bh[k] - margin:
            continue
        relx, rely = bcx[k] - ox, bcy[k] - oy
        t = (relx * dx + rely * dy) / dd
        t = min(max(t, 0.0), 1.0)
        gx, gy = relx - t * dx, rely - t * dy
        if not gx * gx + gy * gy <= radius2[k]:
            continue
        c, s = bc[k], bs[k]
        px, py = sx - bcx[k], sy - bcy[k]
        o0, o1, o2 = c * px + s * py, -s * px + c * py, sz
        d0, d1, d2 = c * dx + s * dy, -s * dx + c * dy, ez - sz
        hi0, hi1, hi2 = bhx[k] - margin, bhy[k] - margin, bh[k] - margin
        lo0, lo1, lo2 = -(bhx[k] - margin), -(bhy[k] - margin), margin
        if not (hi0 > lo0 and hi1 > lo1 and hi2 > lo2):
            continue
        tmin, tmax = -np.inf, np.inf
        for o, d, lo, hi in ((o0, d0, lo0, hi0), (o1, d1, lo1, hi1), (o2, d2, lo2, hi2)):
            if d == 0.0:
                if not (lo <= o <= hi):
                    tmin, tmax = np.inf, -np.inf
            else:
                t1, t2 = (lo - o) / d, (hi - o) / d
                tmin = max(tmin, min(t1, t2))
                tmax = min(tmax, max(t1, t2))
        if tmax >= max(tmin, 0.0) and tmin <= 1.0:
            return True
    return False


@numba.njit(cache=True)
def candidates(L, centre, R_wc, min_r2, max_r2, f, cx, cy, near, width, height, bcx, bcy, bhx, bhy, bh, bc, bs,
               margin):  # fmt: skip
    """Visible (drone, landmark) pairs: ``di, li, u, v, zc, dist2`` (drone-major, landmarks in order)."""
    n, M = centre.shape[0], L.shape[0]
    cap = 1024
    di = np.empty(cap, dtype=np.int64)
    li = np.empty(cap, dtype=np.int64)
    vals = np.empty((cap, 4))  # u, v, zc, dist2
    radius2 = bhx * bhx + bhy * bhy
    m = 0
    for i in range(n):
        ox, oy, oz = centre[i, 0], centre[i, 1], centre[i, 2]
        for j in range(M):
            ex, ey, ez = L[j, 0] - ox, L[j, 1] - oy, L[j, 2] - oz
            d2 = ex * ex + ey * ey + ez * ez
            if not (d2 <= max_r2 and d2 >= min_r2):
                continue
            x = R_wc[i, 0, 0] * ex + R_wc[i, 1, 0] * ey + R_wc[i, 2, 0] * ez
            y = R_wc[i, 0, 1] * ex + R_wc[i, 1, 1] * ey + R_wc[i, 2, 1] * ez
            z = R_wc[i, 0, 2] * ex + R_wc[i, 1, 2] * ey + R_wc[i, 2, 2] * ez
            if not z > near:
                continue
            u = f * x / z + cx
            v = f * y / z + cy
            if not (u >= -0.5 and u <= width - 0.5 and v >= -0.5 and v <= height - 0.5):
                continue
            if _blocked(
                ox, oy, oz, L[j, 0], L[j, 1], L[j, 2], bcx, bcy, bhx, bhy, bh, bc, bs, radius2, margin
            ):
                continue
            if m == cap:
                cap *= 2
                di2, li2, vals2 = (
                    np.empty(cap, dtype=np.int64),
                    np.empty(cap, dtype=np.int64),
                    np.empty((cap, 4)),
                )
                di2[:m], li2[:m], vals2[:m] = di[:m], li[:m], vals[:m]
                di, li, vals = di2, li2, vals2
            di[m], li[m] = i, j
            vals[m, 0], vals[m, 1], vals[m, 2], vals[m, 3] = u, v, z, d2
            m += 1
    return di[:m], li[:m], vals[:m]


@numba.njit(cache=True)
def finish(n, di, li, vals, noise, pixel_sigma, depth_sigma, f, cx, cy, width, height, R_BC, max_depth, ids, u_px,
           v_px, az, el, rng, valid):  # fmt: skip
    """Noise, the image bounds again, bearings and range; each drone's ``K`` nearest into the padded arrays."""
    K = ids.shape[1]
    m = di.shape[0]
    keep = np.empty(m, dtype=np.int64)
    nu = np.empty(m)
    nv = np.empty(m)
    a = 0
    for i in range(n):
        for k in range(K):
            ids[i, k] = -1
            valid[i, k] = False
            u_px[i, k] = v_px[i, k] = az[i, k] = el[i, k] = rng[i, k] = np.nan
        b = a
        while b < m and di[b] == i:
            b += 1
        nk = 0
        for p in range(a, b):
            u = vals[p, 0] + pixel_sigma * noise[0, p]
            v = vals[p, 1] + pixel_sigma * noise[1, p]
            nu[p], nv[p] = u, v
            if u >= -0.5 and u <= width - 0.5 and v >= -0.5 and v <= height - 0.5:
                keep[nk] = p
                nk += 1
        if nk:
            order = stable_order(vals[keep[:nk], 3])
            for col in range(min(nk, K)):
                p = keep[order[col]]
                zc = vals[p, 2]
                rx, ry = (nu[p] - cx) / f, (nv[p] - cy) / f
                bx = R_BC[0, 0] * rx + R_BC[0, 1] * ry + R_BC[0, 2]
                by = R_BC[1, 0] * rx + R_BC[1, 1] * ry + R_BC[1, 2]
                bz = R_BC[2, 0] * rx + R_BC[2, 1] * ry + R_BC[2, 2]
                ids[i, col] = li[p]
                valid[i, col] = True
                u_px[i, col], v_px[i, col] = nu[p], nv[p]
                az[i, col] = math.atan2(by, bx)
                el[i, col] = math.atan2(bz, math.hypot(bx, by))
                if zc <= max_depth:
                    z_noisy = zc + depth_sigma * zc * zc * noise[2, p]
                    rng[i, col] = z_noisy * math.sqrt(rx * rx + ry * ry + 1.0)
        a = b


@numba.njit(cache=True)
def planar_scan(az, el, rng, valid, ids, mount, rp, drop, n_boxes, r_out, b_out, v_out, id_out):
    """Levelled horizontal range and bearing, planar ids, one detection per planar landmark (the first).

    ``drop`` ``(n, K)``: detections missed on top (the caller's miss draw). Entries not valid get range and
    bearing 0 and id -1.
    """
    n, K = az.shape
    for i in range(n):
        cr, sr = math.cos(rp[i, 0]), math.sin(rp[i, 0])
        cp, sp = math.cos(rp[i, 1]), math.sin(rp[i, 1])
        for k in range(K):
            r_out[i, k], b_out[i, k], v_out[i, k], id_out[i, k] = 0.0, 0.0, False, -1
            if not valid[i, k] or drop[i, k] or not math.isfinite(rng[i, k]):
                continue
            ce = math.cos(el[i, k])
            ux, uy, uz = ce * math.cos(az[i, k]), ce * math.sin(az[i, k]), math.sin(el[i, k])
            x, y, z = mount[0] + rng[i, k] * ux, mount[1] + rng[i, k] * uy, mount[2] + rng[i, k] * uz
            y1 = cr * y - sr * z
            z1 = sr * y + cr * z
            xl = cp * x + sp * z1
            lid = ids[i, k]
            if lid < 0:
                pid = -1
            elif lid < 8 * n_boxes:
                pid = 4 * (lid // 8) + lid % 4
            else:
                pid = lid - 4 * n_boxes
            dup = False
            for k2 in range(k):
                if v_out[i, k2] and id_out[i, k2] == pid and pid >= 0:
                    dup = True
                    break
            if dup:
                continue
            r_out[i, k] = math.hypot(xl, y1)
            b_out[i, k] = math.atan2(y1, xl)
            v_out[i, k] = True
            id_out[i, k] = pid
