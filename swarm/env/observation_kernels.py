"""The fleet's observation vectors in one compiled pass (numba), held equal to the numpy reference.

:func:`fleet_vectors` writes what :func:`swarm.env.observations.build_observations` builds (the own block,
cargo counts, the nearest requests, the nearest neighbours and obstacles; layout
:class:`swarm.env.spaces.ObservationLayout`) straight into the (N, size) float32 output. Neighbours are found
by rings of cells of a uniform grid around each drone (cells sized to hold about ``k`` drones, no wider than the
communication radius), stopping once the ``k`` nearest are nearer than the next ring can be: exact, and the
cost grows with the fleet, not its square, however densely it is packed. Ties in distance keep the reference's
order (drones by index before obstacles by index; requests and stations by index). ``tests/test_observations.py``
holds it equal to the numpy path.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from swarm.jit import LEAF

_OWN = 24  # len(ObservationLayout.OWN)
_FMAX = np.finfo(np.float64).max


@numba.njit(**LEAF)
def _before(d_a, t_a, j_a, d_b, t_b, j_b) -> bool:
    """Candidate a sorts before b: by distance (NaN last, as numpy sorts), then kind, then index."""
    if math.isnan(d_a) or math.isnan(d_b):
        if math.isnan(d_a) and math.isnan(d_b):
            return t_a < t_b or (t_a == t_b and j_a < j_b)
        return math.isnan(d_b)
    if d_a != d_b:
        return d_a < d_b
    return t_a < t_b or (t_a == t_b and j_a < j_b)


@numba.njit(**LEAF)
def _insert(k, count, bd, bt, bj, d, t, j) -> int:
    """Keep the ``k`` first candidates (sorted) in ``bd, bt, bj``; returns the new count."""
    if count == k and not _before(d, t, j, bd[k - 1], bt[k - 1], bj[k - 1]):
        return count
    pos = count if count < k else k - 1
    while pos > 0 and _before(d, t, j, bd[pos - 1], bt[pos - 1], bj[pos - 1]):
        if pos < k:
            bd[pos], bt[pos], bj[pos] = bd[pos - 1], bt[pos - 1], bj[pos - 1]
        pos -= 1
    bd[pos], bt[pos], bj[pos] = d, t, j
    return count + 1 if count < k else count


@numba.njit(cache=True)
def _visit(keys, order, live, bpos, key, i, mx, my, mz, radius_m, k, count, bd, bt, bj) -> int:
    """Offer every live drone of grid cell ``key`` (but ``i``) within ``radius_m`` to the top ``k``."""
    a = np.searchsorted(keys, key)
    while a < keys.shape[0] and keys[a] == key:
        j = live[order[a]]
        a += 1
        if j == i:
            continue
        d = math.sqrt((bpos[j, 0] - mx) ** 2 + (bpos[j, 1] - my) ** 2 + (bpos[j, 2] - mz) ** 2)
        if d < radius_m:
            count = _insert(k, count, bd, bt, bj, d, 0, j)
    return count


@numba.njit(cache=True)
def _neighbour_grid(bpos, live, radius_m, k, keys):
    """Cells for the neighbour search: about ``k`` live broadcasts per cell over their bounding box, no wider
    than the radius. Fills ``keys`` (cell of each live drone, -1 for a non-finite broadcast); returns
    ``(usable, cell size, x0, y0, nx, ny)``."""
    nl = live.shape[0]
    if not (radius_m > 0.0) or nl == 0:
        return False, 1.0, 0, 0, 1, 1
    lo_x, lo_y, hi_x, hi_y, m = math.inf, math.inf, -math.inf, -math.inf, 0
    for a in range(nl):
        j = live[a]
        if math.isfinite(bpos[j, 0]) and math.isfinite(bpos[j, 1]):
            lo_x, hi_x = min(lo_x, bpos[j, 0]), max(hi_x, bpos[j, 0])
            lo_y, hi_y = min(lo_y, bpos[j, 1]), max(hi_y, bpos[j, 1])
            m += 1
    if m == 0:
        return False, 1.0, 0, 0, 1, 1
    w, hgt = hi_x - lo_x, hi_y - lo_y
    h = math.sqrt(max(k, 1) * max(w, 1e-9) * max(hgt, 1e-9) / m)
    h = min(max(h, max(w, hgt) / 4096.0, 1e-6), radius_m if math.isfinite(radius_m) else max(w, hgt, 1.0))
    scale = max(-lo_x, hi_x, -lo_y, hi_y) / h
    if not scale < 1e15:
        return False, 1.0, 0, 0, 1, 1
    gx0, gy0 = int(math.floor(lo_x / h)), int(math.floor(lo_y / h))
    nx = int(math.floor(hi_x / h)) - gx0 + 1
    ny = int(math.floor(hi_y / h)) - gy0 + 1
    for a in range(nl):
        j = live[a]
        if math.isfinite(bpos[j, 0]) and math.isfinite(bpos[j, 1]):
            keys[a] = (int(math.floor(bpos[j, 0] / h)) - gx0) * ny + (int(math.floor(bpos[j, 1] / h)) - gy0)
        else:
            keys[a] = -1
    return True, h, gx0, gy0, nx, ny


@numba.njit(cache=True)
def fleet_vectors(
    pose, pose_std, altitude, vel, roll_pitch, gyro, accel, landed, soc, load, cargo, can_serve, req_pos,
    req_deliver, req_pickup, station_xy, bpos, bvel, alive, obs_pos, obs_vel, time_fraction, radius_m, sense_m,
    m, k, out,
):  # fmt: skip
    """Every drone's observation vector into ``out`` (N, size) float32 (see the module docstring).

    Per drone (N rows): ``pose`` (x, y, yaw), ``pose_std``, ``altitude``, ``vel`` (world), ``roll_pitch``,
    ``gyro``, ``accel``, ``landed``, ``soc``, ``load`` (fraction), ``cargo`` (N, I) counts, ``can_serve``
    (N, R); requests ``req_pos`` (R, 2), ``req_deliver``/``req_pickup`` (R,) kg; stations (S, 2); what the
    drones broadcast ``bpos``/``bvel`` (N, 3) and ``alive``; obstacles (O, 3) with velocities; ``m`` request
    and ``k`` neighbour slots within ``radius_m`` (drones, strictly closer) and ``sense_m`` (obstacles).
    """
    n = pose.shape[0]
    n_items = cargo.shape[1]
    n_req = req_pos.shape[0]
    n_obs = obs_pos.shape[0]
    base_req = _OWN + n_items
    base_nb = base_req + 6 * m
    out[:, :] = 0.0
    for i in range(n):
        x, y, yaw = pose[i, 0], pose[i, 1], pose[i, 2]
        c, s = math.cos(yaw), math.sin(yaw)
        row = out[i]
        row[0], row[1], row[2] = x, y, yaw
        for a in range(3):
            v = pose_std[i, a]
            row[3 + a] = (
                0.0 if math.isnan(v) else (_FMAX if v == math.inf else (-_FMAX if v == -math.inf else v))
            )
        row[6] = altitude[i]
        row[7] = c * vel[i, 0] + s * vel[i, 1]
        row[8] = -s * vel[i, 0] + c * vel[i, 1]
        row[9] = vel[i, 2]
        row[10], row[11] = roll_pitch[i, 0], roll_pitch[i, 1]
        for a in range(3):
            row[12 + a] = gyro[i, a]
            row[15 + a] = accel[i, a]
        row[18], row[19], row[20] = soc[i], load[i], time_fraction
        if station_xy.shape[0]:
            best, kbest = 0.0, -1
            for q in range(station_xy.shape[0]):
                d = math.hypot(station_xy[q, 0] - x, station_xy[q, 1] - y)
                if kbest < 0 or (math.isnan(d) and not math.isnan(best)) or d < best:
                    if not (kbest >= 0 and math.isnan(best)):  # numpy's argmin stops at the first NaN
                        best, kbest = d, q
            row[21] = station_xy[kbest, 0] - x
            row[22] = station_xy[kbest, 1] - y
        row[23] = 1.0 if landed[i] else 0.0
        for a in range(n_items):
            row[_OWN + a] = cargo[i, a]
    # requests: nearest first
    if m and n_req:
        kk = min(m, n_req)
        bd, bt, bj = np.empty(kk), np.zeros(kk, dtype=np.int64), np.empty(kk, dtype=np.int64)
        for i in range(n):
            count = 0
            for q in range(n_req):
                d = math.hypot(req_pos[q, 0] - pose[i, 0], req_pos[q, 1] - pose[i, 1])
                count = _insert(kk, count, bd, bt, bj, d, 0, q)
            for slot in range(kk):
                q = bj[slot]
                col = base_req + 6 * slot
                out[i, col] = req_pos[q, 0] - pose[i, 0]
                out[i, col + 1] = req_pos[q, 1] - pose[i, 1]
                out[i, col + 2] = req_deliver[q]
                out[i, col + 3] = req_pickup[q]
                out[i, col + 4] = 1.0 if can_serve[i, q] else 0.0
                out[i, col + 5] = 1.0
    if k == 0:
        return
    # neighbours: the k nearest live drones by rings of grid cells around each drone, then obstacles
    live = np.flatnonzero(alive)
    nl = live.shape[0]
    keys = np.empty(nl, dtype=np.int64)
    order = np.arange(nl)
    grid, h, gx0, gy0, nx, ny = _neighbour_grid(bpos, live, radius_m, k, keys)
    if grid:
        order = np.argsort(keys)
        keys = keys[order]
    bd, bt, bj = np.empty(k), np.zeros(k, dtype=np.int64), np.empty(k, dtype=np.int64)
    for i in range(n):
        count = 0
        mx, my, mz = pose[i, 0], pose[i, 1], altitude[i]
        if grid and math.isfinite(mx) and math.isfinite(my) and max(abs(mx), abs(my)) / h < 1e15:
            qx = int(math.floor(mx / h)) - gx0
            qy = int(math.floor(my / h)) - gy0
            # rings nearer than the grid's rectangle hold no cell: start at the first that meets it
            ring = max(0, -qx, qx - (nx - 1), -qy, qy - (ny - 1))
            while True:
                for cx in range(max(qx - ring, 0), min(qx + ring, nx - 1) + 1):
                    if cx == qx - ring or cx == qx + ring:  # a side column of the ring: all of it
                        for cy in range(max(qy - ring, 0), min(qy + ring, ny - 1) + 1):
                            count = _visit(keys, order, live, bpos, cx * ny + cy, i, mx, my, mz, radius_m, k,
                                           count, bd, bt, bj)  # fmt: skip
                    else:  # the top and bottom cells
                        if 0 <= qy - ring < ny:
                            count = _visit(keys, order, live, bpos, cx * ny + qy - ring, i, mx, my, mz, radius_m,
                                           k, count, bd, bt, bj)  # fmt: skip
                        if ring > 0 and 0 <= qy + ring < ny:
                            count = _visit(keys, order, live, bpos, cx * ny + qy + ring, i, mx, my, mz, radius_m,
                                           k, count, bd, bt, bj)  # fmt: skip
                # every drone not yet seen lies at least ring * h away (in the next ring's cells)
                reach = ring * h
                if reach >= radius_m or (count == k and bd[k - 1] < reach):
                    break
                if qx - ring <= 0 and qx + ring >= nx - 1 and qy - ring <= 0 and qy + ring >= ny - 1:
                    break  # the rings cover every occupied cell
                ring += 1
        for o in range(n_obs):
            d = math.sqrt((obs_pos[o, 0] - mx) ** 2 + (obs_pos[o, 1] - my) ** 2 + (obs_pos[o, 2] - mz) ** 2)
            if d <= sense_m:
                count = _insert(k, count, bd, bt, bj, d, 1, o)
        for slot in range(min(count, k)):
            j = bj[slot]
            col = base_nb + 6 * slot
            if bt[slot] == 0:
                out[i, col] = bpos[j, 0] - mx
                out[i, col + 1] = bpos[j, 1] - my
                out[i, col + 2] = bpos[j, 2] - mz
                out[i, col + 3] = bvel[j, 0]
                out[i, col + 4] = bvel[j, 1]
            else:
                out[i, col] = obs_pos[j, 0] - mx
                out[i, col + 1] = obs_pos[j, 1] - my
                out[i, col + 2] = obs_pos[j, 2] - mz
                out[i, col + 3] = obs_vel[j, 0]
                out[i, col + 4] = obs_vel[j, 1]
            out[i, col + 5] = 1.0


__all__ = ["fleet_vectors"]
