"""The env's per-step perception helpers compiled (numba): contact switches, odometry noise, the camera's scan
and the INS's landmark fusion.

Scalar loops over the drones doing what :class:`swarm.env.perception.FleetPerception` did in numpy (the same
arithmetic, in the same order per drone): ``tests/test_perception.py`` and the seeded env runs hold the results.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from swarm.agents.estimation.ins_kernels import env_step_fleet, landmark_fleet, nav_errors_fleet, rpy_fleet
from swarm.geometry_kernels import wrap_angle_scalar
from swarm.world.camera_landmark_kernels import planar_scan


@numba.njit(cache=True)
def nav_view_rows(pos, vel, quat, cov, contact, landed_speed_m_s, pose, pose_std, altitude, velocity, roll_pitch,
                  landed) -> None:  # fmt: skip
    """A drone's view of itself from its INS, every drone at once (``FleetPerception.nav_view``): ``pose``
    (x, y, yaw), ``pose_std`` (the one sigma of x, y and the yaw error), ``altitude``, ``velocity`` (copied),
    ``roll_pitch`` and ``landed`` (contact switches closed and the speed estimate under ``landed_speed_m_s``).
    The yaw, roll and pitch are ``ins.euler_rpy``'s, the sigmas ``ins.std``'s."""
    for i in range(pos.shape[0]):
        q0, q1, q2, q3 = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
        roll_pitch[i, 0] = math.atan2(2 * (q2 * q3 + q0 * q1), 1 - 2 * (q1 * q1 + q2 * q2))
        roll_pitch[i, 1] = math.asin(min(1.0, max(-1.0, -2 * (q1 * q3 - q0 * q2))))
        pose[i, 0], pose[i, 1], pose[i, 2] = pos[i, 0], pos[i, 1], _yaw(quat, i)
        pose_std[i, 0] = math.sqrt(max(cov[i, 0, 0], 0.0))
        pose_std[i, 1] = math.sqrt(max(cov[i, 1, 1], 0.0))
        pose_std[i, 2] = math.sqrt(max(cov[i, 8, 8], 0.0))
        altitude[i] = pos[i, 2]
        v0, v1, v2 = vel[i, 0], vel[i, 1], vel[i, 2]
        velocity[i, 0], velocity[i, 1], velocity[i, 2] = v0, v1, v2
        landed[i] = contact[i] and math.sqrt(v0 * v0 + v1 * v1 + v2 * v2) < landed_speed_m_s


@numba.njit(cache=True)
def contact_switches(states, legs_z, center, cos_yaw, sin_yaw, half_xy, height, contact_height_m, out):
    """``out`` (N,): some leg tip within ``contact_height_m`` of the ground, or of the roof of the first
    building (footprint centre, yaw cosine and sine, half extents, height) whose footprint holds the drone."""
    for i in range(states.shape[0]):
        legs = states[i, 2] + legs_z[i] * math.cos(states[i, 3]) * math.cos(states[i, 4])
        ground = 0.0
        for b in range(center.shape[0]):
            dx, dy = states[i, 0] - center[b, 0], states[i, 1] - center[b, 1]
            lx = cos_yaw[b] * dx + sin_yaw[b] * dy
            ly = -sin_yaw[b] * dx + cos_yaw[b] * dy
            if abs(lx) <= half_xy[b, 0] and abs(ly) <= half_xy[b, 1]:
                ground = height[b]
                break
        out[i] = legs - ground < contact_height_m


@numba.njit(cache=True)
def planar_odometry_cov(quat, cov, yaw_rate_var, dt, acc):
    """``acc += dt * C``: ``C`` the covariance of the planar velocity (x, y) rotated into the heading frame and
    the yaw rate's (gyro white noise plus the gyro-bias uncertainty about z)."""
    for i in range(quat.shape[0]):
        q0, q1, q2, q3 = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
        yaw = math.atan2(2 * (q1 * q2 + q0 * q3), 1 - 2 * (q2 * q2 + q3 * q3))
        c, s = math.cos(yaw), math.sin(yaw)
        v00, v01, v10, v11 = cov[i, 3, 3], cov[i, 3, 4], cov[i, 4, 3], cov[i, 4, 4]
        a00, a01 = c * v00 + s * v10, c * v01 + s * v11  # rot V, rot = [[c, s], [-s, c]]
        a10, a11 = -s * v00 + c * v10, -s * v01 + c * v11
        acc[i, 0, 0] += (a00 * c + a01 * s) * dt  # (rot V) rot^T
        acc[i, 0, 1] += (a00 * -s + a01 * c) * dt
        acc[i, 1, 0] += (a10 * c + a11 * s) * dt
        acc[i, 1, 1] += (a10 * -s + a11 * c) * dt
        acc[i, 2, 2] += (yaw_rate_var + cov[i, 14, 14]) * dt


@numba.njit(cache=True)
def _yaw(quat, i) -> float:
    """ZYX yaw of quaternion row ``i`` (``ins.euler_rpy``'s formula)."""
    q0, q1, q2, q3 = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
    return math.atan2(2 * (q1 * q2 + q0 * q3), 1 - 2 * (q2 * q2 + q3 * q3))


@numba.njit(cache=True)
def slam_odometry(pos, quat, anchor, odo_cov, dt, floor_var, u, u_cov) -> None:
    """The SLAM's odometry since its last update, every drone: the INS's planar motion from ``anchor`` (N, 3:
    x, y, yaw at the last update) to its pose now (``pos``, ``quat``) in the anchor's heading frame, as
    ``u = [vx, vy, yaw_rate]`` over ``dt``, and its covariance ``odo_cov / dt`` plus the floor ``diag(floor_var)``."""
    for i in range(pos.shape[0]):
        d0, d1 = pos[i, 0] - anchor[i, 0], pos[i, 1] - anchor[i, 1]
        c, s = math.cos(anchor[i, 2]), math.sin(anchor[i, 2])
        u[i, 0] = (c * d0 + s * d1) / dt
        u[i, 1] = (-s * d0 + c * d1) / dt
        u[i, 2] = wrap_angle_scalar(_yaw(quat, i) - anchor[i, 2]) / dt
        for r in range(3):
            for k in range(3):
                u_cov[i, r, k] = odo_cov[i, r, k] / dt + (floor_var[r] if r == k else 0.0)


@numba.njit(cache=True)
def planar_pose(pos, quat, out) -> None:
    """(N, 3) x, y and ZYX yaw of the INS (``FleetPerception.nav_pose``)."""
    for i in range(pos.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = pos[i, 0], pos[i, 1], _yaw(quat, i)


@numba.njit(cache=True)
def nearest_detections(valid, ids, range_m, az, el, alive, landmarks_3d, k, depth_sigma_at_1m_m):
    """The ``k`` nearest detections of each drone's camera frame (valid ones by range, a missing range counting
    as 1 km, ties by column): fused mask (valid and the drone alive), landmark points (N, k, 3), range,
    azimuth, elevation and the range's sigma (depth noise, ``depth_sigma_at_1m r^2``; 1 m without a range)."""
    n, K = valid.shape
    ok = np.empty((n, k), dtype=np.bool_)
    pts = np.empty((n, k, 3))
    rng, a, e, sig = np.empty((n, k)), np.empty((n, k)), np.empty((n, k)), np.empty((n, k))
    key = np.empty(K)
    taken = np.zeros(K, dtype=np.bool_)
    big = np.finfo(np.float64).max
    for i in range(n):
        for c in range(K):
            r = range_m[i, c]
            key[c] = (1e3 if math.isnan(r) else min(max(r, -big), big)) if valid[i, c] else math.inf
            taken[c] = False
        for j in range(k):  # selection: the smallest key not yet taken, the lowest column on ties
            best = -1
            for c in range(K):
                if not taken[c] and (best < 0 or key[c] < key[best]):
                    best = c
            taken[best] = True
            ok[i, j] = valid[i, best] and alive[i]
            lm = max(ids[i, best], 0)
            pts[i, j, 0], pts[i, j, 1], pts[i, j, 2] = (
                landmarks_3d[lm, 0],
                landmarks_3d[lm, 1],
                landmarks_3d[lm, 2],
            )
            r = range_m[i, best]
            rng[i, j], a[i, j], e[i, j] = r, az[i, best], el[i, best]
            sg = depth_sigma_at_1m_m * r * r
            sig[i, j] = 1.0 if math.isnan(sg) else min(max(sg, -big), big)  # numpy's nan_to_num
    return ok, pts, rng, a, e, sig


@numba.njit(cache=True)
def camera_scan(az, el, range_m, valid, ids, mount, quat, miss_u, miss_probability, n_boxes, counts, clutter_r,
                clutter_b, r, b, v, scan_ids, frame_valid) -> None:  # fmt: skip
    """The scan the SLAM consumes from one camera frame per drone, every drone at once
    (``FleetPerception.observe``): a detection is missed where its uniform draw ``miss_u`` (N, K) is under
    ``miss_probability``; the frame's detections levelled with the drone's own attitude estimate (``quat``,
    ``ins.euler_rpy``'s roll and pitch) as ``camera_landmark_kernels.planar_scan`` gives them in the first K
    columns of ``r``, ``b``, ``v``, ``scan_ids`` (N, K + C); then ``counts[i]`` (at most C) clutter columns at
    the drawn ``clutter_r``, ``clutter_b`` (N, C). ``frame_valid`` (N, K): the frame's detections not missed."""
    n, K = valid.shape
    C = clutter_r.shape[1]
    drop = np.empty((n, K), dtype=np.bool_)
    for i in range(n):
        for k in range(K):
            drop[i, k] = miss_u[i, k] < miss_probability
            frame_valid[i, k] = valid[i, k] and not drop[i, k]
    rpy = rpy_fleet(quat)
    planar_scan(az, el, range_m, valid, ids, mount, rpy[:, :2], drop, n_boxes, r[:, :K], b[:, :K], v[:, :K],
                scan_ids[:, :K])  # fmt: skip
    for i in range(n):
        for c in range(C):
            v[i, K + c] = c < counts[i]
            r[i, K + c] = clutter_r[i, c]
            b[i, K + c] = clutter_b[i, c]
            scan_ids[i, K + c] = -1


@numba.njit(cache=True)
def _nearest_rows(valid, ids, range_m, az, el, alive, landmarks_3d, k, depth_sigma_at_1m_m):
    """:func:`nearest_detections` with the range's variance in place of its sigma."""
    ok, pts, rg, a, e, sig = nearest_detections(valid, ids, range_m, az, el, alive, landmarks_3d, k,
                                                depth_sigma_at_1m_m)  # fmt: skip
    return ok, pts, rg, a, e, sig * sig


@numba.njit(cache=True)
def _pass_mask(ok, first, last):
    """The detections of columns ``first..last-1`` that a pass fuses, and whether there is any."""
    n, k = ok.shape
    m = np.zeros((n, k), dtype=np.bool_)
    some = False
    for i in range(n):
        for j in range(first, last):
            m[i, j] = ok[i, j]
            some = some or ok[i, j]
    return m, some


@numba.njit(cache=True)
def landmark_passes(valid, ids, range_m, az, el, alive, landmarks_3d, k, depth_sigma_at_1m_m, pos, vel, quat, ba,
                    bg, bb, bm, cov, var_angle, mount, gate):  # fmt: skip
    """The INS's camera update, every drone at once (``FleetPerception._slam_step``): the ``k`` nearest
    detections (:func:`nearest_detections`) fused as ``ins.update_landmark_bearings`` fuses them (bearing,
    elevation and range rows, ``var_angle``, the depth's variance, the camera centre ``mount``, the scan's
    ``gate``), in two passes: the nearest first, then the rest, relinearised about the first's correction.
    Returns the state arrays after both (the inputs where no pass had a detection to fuse)."""
    ok, pts, rg, a, e, var_r = _nearest_rows(
        valid, ids, range_m, az, el, alive, landmarks_3d, k, depth_sigma_at_1m_m
    )
    state = (pos, vel, quat, ba, bg, bb, bm, cov)
    for first, last in ((0, 1), (1, k)):
        m, some = _pass_mask(ok, first, last)
        if some:
            out, _, _, _, _ = landmark_fleet(state[0], state[1], state[2], state[3], state[4], state[5], state[6],
                                             state[7], pts, a, e, rg, var_angle, var_r, True, mount, m, gate)  # fmt: skip
            state = out
    return state


@numba.njit(cache=True, parallel=True)
def landmark_passes_threads(valid, ids, range_m, az, el, alive, landmarks_3d, k, depth_sigma_at_1m_m, pos, vel,
                            quat, ba, bg, bb, bm, cov, var_angle, mount, gate, chunks):  # fmt: skip
    """:func:`landmark_passes` with each pass's updates in ``chunks`` blocks of drones on numba's threads (the
    drones' filters are independent: the same result for any count)."""
    ok, pts, rg, a, e, var_r = _nearest_rows(
        valid, ids, range_m, az, el, alive, landmarks_3d, k, depth_sigma_at_1m_m
    )
    n = ok.shape[0]
    state = (pos, vel, quat, ba, bg, bb, bm, cov)
    for first, last in ((0, 1), (1, k)):
        m, some = _pass_mask(ok, first, last)
        if some:
            out = (np.empty_like(pos), np.empty_like(vel), np.empty_like(quat), np.empty_like(ba), np.empty_like(bg),
                   np.empty_like(bb), np.empty_like(bm), np.empty_like(cov))  # fmt: skip
            nc = max(1, min(chunks, n))
            for c in numba.prange(nc):
                lo, hi = (n * c) // nc, (n * (c + 1)) // nc
                o, _, _, _, _ = landmark_fleet(state[0][lo:hi], state[1][lo:hi], state[2][lo:hi], state[3][lo:hi],
                                               state[4][lo:hi], state[5][lo:hi], state[6][lo:hi], state[7][lo:hi],
                                               pts[lo:hi], a[lo:hi], e[lo:hi], rg[lo:hi], var_angle, var_r[lo:hi],
                                               True, mount, m[lo:hi], gate)  # fmt: skip
                out[0][lo:hi], out[1][lo:hi], out[2][lo:hi], out[3][lo:hi] = o[0], o[1], o[2], o[3]
                out[4][lo:hi], out[5][lo:hi], out[6][lo:hi], out[7][lo:hi] = o[4], o[5], o[6], o[7]
            state = out
    return state


@numba.njit(cache=True)
def _aid_inputs(states, legs_z, center, cos_yaw, sin_yaw, half_xy, height, contact_height_m, sum_f, sum_w, dt,
                gravity, quiet_force_m_s2, quiet_rate_rad_s, alive):  # fmt: skip
    """The step's mean IMU sample (``sum_f``, ``sum_w`` over ``dt``, then zeroed), the drones at rest, and a
    column of ``dt``: ``(f_mean, w_mean, rest, dts)`` (see :func:`aid_step`)."""
    n = states.shape[0]
    contact = np.empty(n, dtype=np.bool_)
    contact_switches(states, legs_z, center, cos_yaw, sin_yaw, half_xy, height, contact_height_m, contact)
    f_mean, w_mean = np.empty((n, 3)), np.empty((n, 3))
    rest, dts = np.empty(n, dtype=np.bool_), np.empty(n)
    for i in range(n):
        for k in range(3):
            f_mean[i, k] = sum_f[i, k] / dt
            w_mean[i, k] = sum_w[i, k] / dt
            sum_f[i, k] = 0.0
            sum_w[i, k] = 0.0
        f = math.sqrt(f_mean[i, 0] * f_mean[i, 0] + f_mean[i, 1] * f_mean[i, 1] + f_mean[i, 2] * f_mean[i, 2])
        w = math.sqrt(w_mean[i, 0] * w_mean[i, 0] + w_mean[i, 1] * w_mean[i, 1] + w_mean[i, 2] * w_mean[i, 2])
        rest[i] = alive[i] and contact[i] and abs(f - gravity) < quiet_force_m_s2 and w < quiet_rate_rad_s
        dts[i] = dt
    return f_mean, w_mean, rest, dts


@numba.njit(cache=True)
def aid_step(states, legs_z, center, cos_yaw, sin_yaw, half_xy, height, contact_height_m, sum_f, sum_w, dt,
             gravity, quiet_force_m_s2, quiet_rate_rad_s, pos, vel, quat, ba, bg, bm, cquat, cba, cbg, cbb, ccov,
             inv_tau, q_rates, baro_var, alive, z_baro, var_baro, z_mag, var_mag, var_zupt, yaw_rate_var,
             odo_acc):  # fmt: skip
    """The INS's once-per-step work before the camera, every drone at once (``FleetPerception.step_update``):
    the step's mean IMU sample from its sums ``sum_f``, ``sum_w`` over ``dt`` (then zeroed); at rest where
    alive, the contact switches (:func:`contact_switches`) closed and the sample quiet (specific force within
    ``quiet_force_m_s2`` of gravity, rate under ``quiet_rate_rad_s``); ``ins_kernels.env_step_fleet`` on them
    (``ins.env_step``: covariance, barometer, magnetometer, zero velocity at rest); then the planar odometry's
    covariance over the step added to ``odo_acc`` (:func:`planar_odometry_cov`). Returns the new state arrays."""
    f_mean, w_mean, rest, dts = _aid_inputs(states, legs_z, center, cos_yaw, sin_yaw, half_xy, height,
                                            contact_height_m, sum_f, sum_w, dt, gravity, quiet_force_m_s2,
                                            quiet_rate_rad_s, alive)  # fmt: skip
    out = env_step_fleet(pos, vel, quat, ba, bg, bm, cquat, cba, cbg, cbb, ccov, f_mean, w_mean, dts, gravity, inv_tau,
                         q_rates, baro_var, alive, z_baro, var_baro, z_mag, var_mag, rest, var_zupt)  # fmt: skip
    planar_odometry_cov(out[2], out[7], yaw_rate_var, dt, odo_acc)
    return out


@numba.njit(cache=True, parallel=True)
def aid_step_threads(states, legs_z, center, cos_yaw, sin_yaw, half_xy, height, contact_height_m, sum_f, sum_w, dt,
                     gravity, quiet_force_m_s2, quiet_rate_rad_s, pos, vel, quat, ba, bg, bm, cquat, cba, cbg, cbb,
                     ccov, inv_tau, q_rates, baro_var, alive, z_baro, var_baro, z_mag, var_mag, var_zupt,
                     yaw_rate_var, odo_acc, chunks):  # fmt: skip
    """:func:`aid_step` with the filters' work in ``chunks`` blocks of drones on numba's threads (the drones'
    filters are independent: the same result for any count)."""
    f_mean, w_mean, rest, dts = _aid_inputs(states, legs_z, center, cos_yaw, sin_yaw, half_xy, height,
                                            contact_height_m, sum_f, sum_w, dt, gravity, quiet_force_m_s2,
                                            quiet_rate_rad_s, alive)  # fmt: skip
    n = states.shape[0]
    out = (np.empty_like(pos), np.empty_like(vel), np.empty_like(quat), np.empty_like(ba), np.empty_like(bg),
           np.empty_like(cbb), np.empty_like(bm), np.empty_like(ccov))  # fmt: skip
    m = max(1, min(chunks, n))
    for c in numba.prange(m):
        a, b = (n * c) // m, (n * (c + 1)) // m
        o = env_step_fleet(pos[a:b], vel[a:b], quat[a:b], ba[a:b], bg[a:b], bm[a:b], cquat[a:b], cba[a:b], cbg[a:b],
                           cbb[a:b], ccov[a:b], f_mean[a:b], w_mean[a:b], dts[a:b], gravity, inv_tau, q_rates,
                           baro_var, alive[a:b], z_baro[a:b], var_baro[a:b], z_mag[a:b], var_mag[a:b], rest[a:b],
                           var_zupt)  # fmt: skip
        out[0][a:b], out[1][a:b], out[2][a:b], out[3][a:b] = o[0], o[1], o[2], o[3]
        out[4][a:b], out[5][a:b], out[6][a:b], out[7][a:b] = o[4], o[5], o[6], o[7]
    planar_odometry_cov(out[2], out[7], yaw_rate_var, dt, odo_acc)
    return out


@numba.njit(cache=True)
def log_errors(
    pos, vel, quat, cov, true_pos, true_vel, true_rpy, alive, sq_pos, sq_vel, sq_att, nees_sum, count
):
    """One step of ``EstimationLog.record``: ``ins_kernels.nav_errors_fleet`` against the true state and the sums of squared position, velocity and attitude errors, NEES and steps, each drone's weighted by
    ``alive`` (added to in place). Returns the errors (N, 9) and their three sigmas (N, 9)."""
    n = pos.shape[0]
    err, nees, sd = nav_errors_fleet(pos, vel, quat, cov, true_pos, true_vel, true_rpy)
    for i in range(n):
        m = 1.0 if alive[i] else 0.0
        e = err[i]
        sq_pos[i] += m * (e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
        sq_vel[i] += m * (e[3] * e[3] + e[4] * e[4] + e[5] * e[5])
        sq_att[i] += m * (e[6] * e[6] + e[7] * e[7] + e[8] * e[8])
        nees_sum[i] += m * nees[i]
        count[i] += m
    return err, 3.0 * sd
