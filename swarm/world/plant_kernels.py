"""Compiled per-period arithmetic of the Drake world's Python systems (numba), held equal to the numpy reference.

The Drake world (:mod:`swarm.world.plant`) built with its actuation as systems keeps two Python callbacks per
period, the aerodynamics
(:class:`swarm.world.plant.AeroForces`: gust recurrence, linear drag, rotor gyroscopic torque) and the motor
bank (:class:`swarm.world.plant.MotorBank`), and the env's
bridge (:class:`swarm.env.physics.SwarmPhysics`) converts the plant's quaternion states to the fleet layout
after every period. Written with numpy these cost more than the plant's own step at small fleets (many small
array operations per call); the kernels here do the same arithmetic in one pass over the drones:

* :func:`aero_update`: the same formulas as ``AeroForces._update_numpy`` (:func:`swarm.world.plant.drag_forces`
  plus the gyroscopic term), for free bodies (quaternion floating joints);
* :func:`fleet_rows_from_state`: :func:`swarm.world.plant.unpack_states` followed by the env's
  ``[position, roll-pitch-yaw, world velocity, body rates]`` rows (:data:`swarm.world.state.STATE`);
* :func:`motor_update`: the motor bank's period (:class:`swarm.world.plant.MotorBank`, numpy kept as the
  reference with ``compiled=False``);
* :func:`propeller_forces` and :func:`actuation_update`: Drake's ``Propeller`` as generalized forces, and the
  aerodynamics then the motors in one call, for the actuation stepped beside the plant
  (:mod:`swarm.world.actuation`, held equal to the systems by ``tests/test_actuation.py``);
* :func:`wake_before_step`, :func:`rest_after_step`, :func:`legs_hold`: the env bridge's sleep bookkeeping
  (a drone its legs hold through the coming step may sleep with its rotors turning); :func:`rpy_rotations`.

``tests/test_plant_kernels.py`` holds both equal to the numpy paths (1e-12) and a flight with either backend
equal to the other.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def _rotation(x: np.ndarray, q0: int, R: np.ndarray) -> None:
    """Body-to-world rotation of the (normalised) quaternion ``x[q0:q0+4]`` (w, x, y, z) into ``R``."""
    w, a, b, c = x[q0], x[q0 + 1], x[q0 + 2], x[q0 + 3]
    n2 = w * w + a * a + b * b + c * c
    R[0, 0] = (w * w + a * a - b * b - c * c) / n2
    R[1, 1] = (w * w - a * a + b * b - c * c) / n2
    R[2, 2] = (w * w - a * a - b * b + c * c) / n2
    R[0, 1] = (2 * a * b - 2 * w * c) / n2
    R[0, 2] = (2 * a * c + 2 * w * b) / n2
    R[1, 0] = (2 * a * b + 2 * w * c) / n2
    R[1, 2] = (2 * b * c - 2 * w * a) / n2
    R[2, 0] = (2 * a * c - 2 * w * b) / n2
    R[2, 1] = (2 * b * c + 2 * w * a) / n2


@numba.njit(cache=True)
def aero_update(
    x, nq, q_starts, v_starts, phi, gust, gust_gain, noise, steady, wind, drag, com, rotor_w, speed, gen
):  # fmt: skip
    """One aerodynamics sample for every drone (free bodies), in place.

    ``x`` the plant state, ``q_starts``/``v_starts`` (N,) each body's first position/velocity index;
    gusts ``gust`` (3N) advanced as ``phi gust + gust_gain noise`` and ``wind = steady + gust`` (world);
    linear drag ``F_W = -R diag(c) R^T (v - wind)`` at the centre of mass ``com`` (N, 3, body), with its
    moment about the body origin; with ``rotor_w`` (N, 4: ``J_r s_i``, or shape (0, 4) for none) and
    ``speed`` (4N, rad/s) the gyroscopic torque ``-(sum_i J_r s_i w_i) (omega x z_B)``. ``gen`` (nv)
    receives the moments (angular rows) and forces (translational rows).
    """
    n = q_starts.shape[0]
    R = np.empty((3, 3))
    gyro = rotor_w.shape[0] > 0
    for i in range(n):
        for k in range(3):
            j = 3 * i + k
            gust[j] = phi * gust[j] + gust_gain[j] * noise[j]
            wind[j] = steady[k] + gust[j]
        _rotation(x, q_starts[i], R)
        vb = nq + v_starts[i]
        rel0 = x[vb + 3] - wind[3 * i]
        rel1 = x[vb + 4] - wind[3 * i + 1]
        rel2 = x[vb + 5] - wind[3 * i + 2]
        # body-frame relative velocity, scaled by the drag coefficients
        b0 = drag[i, 0] * (R[0, 0] * rel0 + R[1, 0] * rel1 + R[2, 0] * rel2)
        b1 = drag[i, 1] * (R[0, 1] * rel0 + R[1, 1] * rel1 + R[2, 1] * rel2)
        b2 = drag[i, 2] * (R[0, 2] * rel0 + R[1, 2] * rel1 + R[2, 2] * rel2)
        f0 = -(R[0, 0] * b0 + R[0, 1] * b1 + R[0, 2] * b2)
        f1 = -(R[1, 0] * b0 + R[1, 1] * b1 + R[1, 2] * b2)
        f2 = -(R[2, 0] * b0 + R[2, 1] * b1 + R[2, 2] * b2)
        r0 = R[0, 0] * com[i, 0] + R[0, 1] * com[i, 1] + R[0, 2] * com[i, 2]
        r1 = R[1, 0] * com[i, 0] + R[1, 1] * com[i, 1] + R[1, 2] * com[i, 2]
        r2 = R[2, 0] * com[i, 0] + R[2, 1] * com[i, 1] + R[2, 2] * com[i, 2]
        m0 = r1 * f2 - r2 * f1
        m1 = r2 * f0 - r0 * f2
        m2 = r0 * f1 - r1 * f0
        if gyro:
            big_w = 0.0
            for r in range(4):
                big_w += rotor_w[i, r] * speed[4 * i + r]
            w0, w1, w2 = x[vb], x[vb + 1], x[vb + 2]
            m0 = m0 - big_w * (w1 * R[2, 2] - w2 * R[1, 2])
            m1 = m1 - big_w * (w2 * R[0, 2] - w0 * R[2, 2])
            m2 = m2 - big_w * (w0 * R[1, 2] - w1 * R[0, 2])
        vs = v_starts[i]
        gen[vs], gen[vs + 1], gen[vs + 2] = m0, m1, m2
        gen[vs + 3], gen[vs + 4], gen[vs + 5] = f0, f1, f2


@numba.njit(cache=True)
def propeller_forces(x, q_starts, v_starts, rotor_pos, kf, yaw_per_w2, mean_sq, base, gen) -> None:
    """Drake's ``Propeller`` for every rotor as generalized forces of free bodies, added to ``base`` into ``gen``.

    Rotor ``r`` of drone ``i`` pushes ``k_f m`` along body z at its hub ``rotor_pos[i, r]`` (body frame) and
    twists ``yaw_per_w2[i, r] m`` about body z, with ``m = mean_sq[4 i + r]`` ((rad/s)^2) and the body
    rotation of ``x`` (the plant state); ``gen`` (nv) gets ``base`` plus the moment about the body origin
    (angular rows, world) and the force (translational rows, world). Rows of other joints are copied.
    """
    for j in range(gen.shape[0]):
        gen[j] = base[j]
    n = q_starts.shape[0]
    R = np.empty((3, 3))
    for i in range(n):
        _rotation(x, q_starts[i], R)
        z0, z1, z2 = R[0, 2], R[1, 2], R[2, 2]
        f = 0.0
        m0 = 0.0
        m1 = 0.0
        m2 = 0.0
        for r in range(4):
            u = mean_sq[4 * i + r]
            t = kf[i] * u
            a, b, c = rotor_pos[i, r, 0], rotor_pos[i, r, 1], rotor_pos[i, r, 2]
            p0 = R[0, 0] * a + R[0, 1] * b + R[0, 2] * c
            p1 = R[1, 0] * a + R[1, 1] * b + R[1, 2] * c
            p2 = R[2, 0] * a + R[2, 1] * b + R[2, 2] * c
            tz = yaw_per_w2[i, r] * u
            m0 += t * (p1 * z2 - p2 * z1) + tz * z0
            m1 += t * (p2 * z0 - p0 * z2) + tz * z1
            m2 += t * (p0 * z1 - p1 * z0) + tz * z2
            f += t
        vs = v_starts[i]
        gen[vs] += m0
        gen[vs + 1] += m1
        gen[vs + 2] += m2
        gen[vs + 3] += f * z0
        gen[vs + 4] += f * z1
        gen[vs + 5] += f * z2


@numba.njit(cache=True)
def fleet_rows_from_state(x, nq, q_starts, v_starts, out) -> None:
    """The plant's state vector ``x`` (nq + nv) of free bodies to (N, 12) ``[p, rpy, v, body rates]`` rows."""
    n = q_starts.shape[0]
    R = np.empty((3, 3))
    for i in range(n):
        q0 = q_starts[i]
        v0 = nq + v_starts[i]
        _rotation(x, q0, R)
        out[i, 0], out[i, 1], out[i, 2] = x[q0 + 4], x[q0 + 5], x[q0 + 6]
        out[i, 3] = math.atan2(R[2, 1], R[2, 2])
        out[i, 4] = math.asin(min(1.0, max(-1.0, -R[2, 0])))
        out[i, 5] = math.atan2(R[1, 0], R[0, 0])
        out[i, 6], out[i, 7], out[i, 8] = x[v0 + 3], x[v0 + 4], x[v0 + 5]
        w0, w1, w2 = x[v0], x[v0 + 1], x[v0 + 2]
        for k in range(3):  # body rates: R^T w_world
            out[i, 9 + k] = R[0, k] * w0 + R[1, k] * w1 + R[2, k] * w2


@numba.njit(cache=True)
def motor_update(speed, held, command, lo, hi, e, a1, a2, mean_sq) -> None:
    """One motor period for every rotor (4N,), in place: ``MotorBank``'s numpy arithmetic in one pass.

    The previous period's held command applied to the previous speed (``held + (speed - held) e``), the new
    command clipped to ``[lo, hi]`` and held, and the exact mean of ``w**2`` over the new period.
    """
    for j in range(speed.shape[0]):
        w = held[j] + (speed[j] - held[j]) * e[j]
        u = min(max(command[j], lo[j]), hi[j])
        d = w - u
        speed[j] = w
        held[j] = u
        mean_sq[j] = u * (u + a1[j] * d) + a2[j] * d * d


@numba.njit(cache=True)
def actuation_update(
    x, nq, q_starts, v_starts, phi, gust, gust_gain, noise, steady, wind, drag, com, rotor_w, speed, held_force,
    held, command, lo, hi, e, a1, a2, mean_sq, rotor_pos, kf, yaw_per_w2, force,
):  # fmt: skip
    """:func:`aero_update` (into ``held_force``, with the rotor speeds before the motors' update) then
    :func:`motor_update`: the updates of one step of :class:`swarm.world.actuation.FleetActuation`; then
    :func:`propeller_forces` at ``x`` (the stepped state) into ``force``: the next step's input, as long as
    nothing sets the state in between."""
    aero_update(x, nq, q_starts, v_starts, phi, gust, gust_gain, noise, steady, wind, drag, com, rotor_w, speed,
                held_force)  # fmt: skip
    motor_update(speed, held, command, lo, hi, e, a1, a2, mean_sq)
    propeller_forces(x, q_starts, v_starts, rotor_pos, kf, yaw_per_w2, mean_sq, held_force, force)


@numba.njit(cache=True)
def rpy_rotations(rpy, out) -> None:
    """(N, 3, 3) ``R = Rz(yaw) Ry(pitch) Rx(roll)`` of (N, 3) roll-pitch-yaw rows, into ``out``."""
    for i in range(rpy.shape[0]):
        cr, sr = math.cos(rpy[i, 0]), math.sin(rpy[i, 0])
        cp, sp = math.cos(rpy[i, 1]), math.sin(rpy[i, 1])
        cy, sy = math.cos(rpy[i, 2]), math.sin(rpy[i, 2])
        out[i, 0, 0] = cy * cp
        out[i, 0, 1] = cy * sp * sr - sy * cr
        out[i, 0, 2] = cy * sp * cr + sy * sr
        out[i, 1, 0] = sy * cp
        out[i, 1, 1] = sy * sp * sr + cy * cr
        out[i, 1, 2] = sy * sp * cr - cy * sr
        out[i, 2, 0] = -sp
        out[i, 2, 1] = cp * sr
        out[i, 2, 2] = cp * cr


@numba.njit(cache=True)
def _commanded(cmd, i) -> bool:
    """Drone ``i``'s command is non-zero (NaN counts as commanded, as ``!= 0`` does)."""
    return cmd[i, 0] != 0.0 or cmd[i, 1] != 0.0 or cmd[i, 2] != 0.0 or cmd[i, 3] != 0.0


@numba.njit(cache=True)
def legs_hold(rows, mean_sq, force, v_starts, thrust_coefficient, yaw_moment_per_w2, rotor_positions_m, com_m,
              mass_kg, tip_z_m, leg_pinv, leg_null, leg_r_min_m, leg_r_max_m, gravity, friction, load_margin,
              friction_margin, tilt_rad, holds) -> None:  # fmt: skip
    """Whether each drone, level and at rest on its four legs (under its rotors, tips at body height
    ``tip_z_m``), stays there through the coming step: the statics of a rigid body on four supports.

    The step applies the rotors' held mean square speeds ``mean_sq`` (4N; thrust ``k_f w^2`` at each rotor,
    reaction torque ``yaw_moment_per_w2 w^2``) and the held generalized force ``force`` (nv; the drag and
    gusts, world frame, at each body's ``v_starts``), with gravity at the centre of mass ``com_m``. The legs'
    normal forces ``f`` must balance the vertical force and the roll and pitch moments: of the solutions
    ``f = leg_pinv b + t leg_null`` (``leg_pinv`` (N, 4, 3) the pseudo-inverse of the supports' ``[1; x; y]``,
    ``leg_null`` (N, 4) its null vector) one must keep every leg at ``load_margin`` of its share of the weight
    or more. Friction must hold the horizontal force and the yaw torque within ``friction_margin`` of the
    Coulomb limit (``|F| / W + |tau_z| r_max / (W r_min^2) <= friction_margin mu``, a sufficient condition for
    four legs between ``leg_r_min_m`` and ``leg_r_max_m`` of the body's axis). A drone tilted more than
    ``tilt_rad`` does not hold (its legs are not its support). Fills ``holds`` (N,)."""
    n = rows.shape[0]
    for i in range(n):
        holds[i] = False
        if abs(rows[i, 3]) > tilt_rad or abs(rows[i, 4]) > tilt_rad:
            continue
        c, s = math.cos(rows[i, 5]), math.sin(rows[i, 5])
        v0 = v_starts[i]
        tx, ty, tz = force[v0], force[v0 + 1], force[v0 + 2]
        fx, fy, fz = force[v0 + 3], force[v0 + 4], force[v0 + 5]
        # World to body (level: the yaw alone).
        tbx, tby = c * tx + s * ty, -s * tx + c * ty
        fbx, fby = c * fx + s * fy, -s * fx + c * fy
        weight = mass_kg[i] * gravity
        thrust, mx, my, yaw = 0.0, 0.0, 0.0, tz
        for k in range(4):
            w2 = mean_sq[4 * i + k]
            t_k = thrust_coefficient[i] * w2
            thrust += t_k
            mx += rotor_positions_m[i, k, 0] * t_k
            my += rotor_positions_m[i, k, 1] * t_k
            yaw += yaw_moment_per_w2[i, k] * w2
        load = weight - thrust - fz
        if load <= 0.0:
            continue
        zl = tip_z_m[i]
        b0 = load
        b1 = weight * com_m[i, 0] - mx + tby - zl * fbx  # sum_k x_k f_k
        b2 = weight * com_m[i, 1] - my - tbx - zl * fby  # sum_k y_k f_k
        least = load_margin * weight / 4.0
        lo, hi = -1e300, 1e300
        ok = True
        for k in range(4):
            f0 = leg_pinv[i, k, 0] * b0 + leg_pinv[i, k, 1] * b1 + leg_pinv[i, k, 2] * b2
            nk = leg_null[i, k]
            if abs(nk) < 1e-12:
                ok = ok and f0 >= least
            elif nk > 0.0:
                lo = max(lo, (least - f0) / nk)
            else:
                hi = min(hi, (least - f0) / nk)
        if not ok or lo > hi:
            continue
        horizontal = math.sqrt(fbx * fbx + fby * fby)
        r_min = leg_r_min_m[i]
        holds[i] = (
            horizontal / load + abs(yaw) * leg_r_max_m[i] / (load * r_min * r_min)
            <= friction_margin * friction
        )


@numba.njit(cache=True)
def wake_before_step(cmd, asleep, rest_s, rows, radius2, wake, holds) -> bool:
    """Which sleeping drones wake before a period: a non-zero command (N, 4) its legs do not hold through the
    coming step (``holds``, :func:`legs_hold`), or a mover within ``sqrt(radius2)`` of it (centre to centre,
    ``rows`` (N, 12) the fleet's rows before the period). A mover is awake and commanded or not at rest
    (``rest_s == 0``). Fills ``wake`` (N,); returns whether any wakes."""
    n = cmd.shape[0]
    sleeping = False
    for i in range(n):
        wake[i] = False
        sleeping = sleeping or asleep[i]
    if not sleeping:
        return False
    found = False
    for i in range(n):
        if asleep[i] and _commanded(cmd, i) and not holds[i]:
            wake[i] = True
            found = True
    for j in range(n):
        if asleep[j] or not (_commanded(cmd, j) or rest_s[j] == 0.0):
            continue
        for i in range(n):
            if asleep[i] and not wake[i]:
                d0 = rows[i, 0] - rows[j, 0]
                d1 = rows[i, 1] - rows[j, 1]
                d2 = rows[i, 2] - rows[j, 2]
                if d0 * d0 + d1 * d1 + d2 * d2 < radius2:
                    wake[i] = True
                    found = True
    return found


@numba.njit(cache=True)
def rest_after_step(cmd, rows, speeds, rest_s, dt_s, speed2, rate2, after_s, asleep, fall, holds) -> int:
    """Time at rest after a period of ``dt_s``: a drone uncommanded with every rotor under 1 rad/s
    (``speeds`` (N, 4)), or one its legs hold (``holds``, :func:`legs_hold`), with its speed squared under
    ``speed2`` and its body rate squared under ``rate2`` (``rows`` (N, 12)) adds ``dt_s`` to ``rest_s``, any
    other restarts it. Fills ``fall`` (N,) with the awake drones at rest for ``after_s``. Returns 1 if any falls
    asleep, plus 2 if some awake drone is that slow (its legs' statics are then worth checking)."""
    n = cmd.shape[0]
    found, slow = False, False
    for i in range(n):
        still = not _commanded(cmd, i)
        for r in range(4):
            still = still and abs(speeds[i, r]) < 1.0
        still = still or holds[i]
        v2 = rows[i, 6] * rows[i, 6] + rows[i, 7] * rows[i, 7] + rows[i, 8] * rows[i, 8]
        w2 = rows[i, 9] * rows[i, 9] + rows[i, 10] * rows[i, 10] + rows[i, 11] * rows[i, 11]
        quiet = v2 < speed2 and w2 < rate2
        slow = slow or (quiet and not asleep[i])
        still = still and quiet
        rest_s[i] = rest_s[i] + dt_s if still else 0.0
        fall[i] = (not asleep[i]) and rest_s[i] >= after_s - 1e-9
        found = found or fall[i]
    return (1 if found else 0) + (2 if slow else 0)


__all__ = [
    "aero_update",
    "fleet_rows_from_state",
    "legs_hold",
    "motor_update",
    "propeller_forces",
    "rest_after_step",
    "wake_before_step",
]
