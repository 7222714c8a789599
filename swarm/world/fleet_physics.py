"""A fast batched physics path for the whole fleet: the same world as the Drake plant, compiled with numba.

:class:`FleetPhysics` has the interface of the env's Drake bridge (``reset(seed)``, ``advance(t, commands)``,
``states()``, ``rotor_speeds()``, ``set_payload_mass(i, kg)``) and models what
:func:`swarm.world.plant.make_swarm_diagram` models, drone by drone in one compiled loop:

- rigid body per drone about its centre of mass (Newton-Euler, inertia scaling with the carried mass as
  Drake's ``SetMass`` does), semi-implicit (symplectic) Euler at ``substep_s`` (default 2 ms), the attitude
  as a unit quaternion advanced by the exact exponential of the body rates;
- rotors: thrust ``k_f w^2`` along body z at each hub, reaction torque ``-s_i k_m w^2``, gyroscopic torque
  ``-Omega x h`` of the spinning rotors (``h = J_r sum_i s_i w_i e_z``), first-order motors with saturation
  solved exactly per substep (the thrust uses the mean of ``w^2`` over the substep, as the Drake motor bank);
- linear drag relative to the steady wind plus the same seeded Gauss-Markov gusts as the Drake world
  (:func:`swarm.world.plant.gust_noise`), sampled and held every ``wind.sample_period_s``;
- contact: the four leg tips against the ground and the buildings' boxes, Hunt-Crossley normal force with
  the Drake world's stiffness (``m g / (4 static_sink)`` per leg) and dissipation, regularised Coulomb
  friction with its stiction speed (``stiction_speed_m_s``, by default the scenario contact's). A broad phase (:func:`box_candidates`, once per call) keeps, per drone,
  the boxes its contact points can reach in the call's horizon, so the substeps check O(1) boxes; a drone
  that moves farther than that bound falls back to every box (the result is the same as checking all).
  Crashes into buildings, obstacles and other drones are detected analytically by the env's safety rules,
  not by a contact solver;
- sleep, as the env's Drake bridge does (:mod:`swarm.env.physics`): a drone whose command and rotor speeds
  have been zero and whose speed has stayed under :data:`FAST_SLEEP_SPEED_M_S` (angular :data:`SLEEP_RATE_RAD_S`)
  for :data:`SLEEP_AFTER_S` keeps its pose at zero velocity without integrating its contacts (its gusts run
  on), and wakes in the first call whose command is non-zero, when its state is set, or when its mass
  changes (it then settles to the new load on its legs and sleeps again). The drones do not touch each
  other on this path, so nothing else can disturb a sleeping one.

Parity with Drake is held by ``tests/test_fleet_physics.py`` (hover, manoeuvres, gusts, ground contact and
a crash, with the tolerances stated there).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from swarm.errors import SwarmInputError
from swarm.jit import LEAF
from swarm.world.airframe import GRAVITY_M_S2, Airframe
from swarm.world.plant import GUST_BLOCK, BoxObstacle, ContactParams, WindParams, gust_noise, lowest_point_m

#: Default integration substep of the fast path.
DEFAULT_SUBSTEP_S = 0.002
#: Leg-tip sphere radius of the Drake proxy geometry (the contact point is the sphere's lowest point).
LEG_RADIUS_M = 0.006
#: The broad phase's allowance (m) on top of the travel a drone's speed and thrust allow in its horizon.
BROAD_PHASE_MARGIN_M = 0.25
#: A drone sleeps after this long at rest with its rotors stopped (s); both worlds use it.
SLEEP_AFTER_S = 0.2
#: "At rest": speed (m/s) and angular rate (rad/s) below these, every rotor below 1 rad/s.
SLEEP_SPEED_M_S = 2e-3
SLEEP_RATE_RAD_S = 2e-2
#: The fast path's speed for "at rest" (m/s). Its friction is regularised (force ``mu f_n v / v_s`` below the
#: stiction speed ``v_s``, by default the scenario contact's 0.5 m/s), so a parked drone in gusts creeps at
#: ``v_s |f_t| / (mu f_n)``, 1-3 cm/s in the default scenario's gusts, where static friction (and Drake's SAP
#: contact) holds it still; asleep it is held still. (``FleetPhysics(stiction_speed_m_s=0.05)`` cuts the creep
#: to a few mm/s and every parked drone sleeps within a second, inside the 2 ms substep's stability limit; it
#: is not the default yet: on the 100-drone city, seed 1, it turns the scripted swarm's one out-of-bounds drone
#: into a collision pair, a deconfliction the ground station gets wrong at a lift-off.)
FAST_SLEEP_SPEED_M_S = 2e-2


@dataclass(frozen=True)
class FleetParams:
    """Per-drone figures of the fast path, as arrays over the fleet (SI, body frame, z up).

    Built by :meth:`from_airframes`; every array has the fleet size as its leading axis.
    """

    base_mass_kg: np.ndarray  # (N,)
    com_m: np.ndarray  # (N, 3)
    unit_inertia_m2: np.ndarray  # (N, 3, 3) inertia about the centre of mass per kg (scales with the mass)
    unit_inertia_inv: np.ndarray  # (N, 3, 3) its inverse
    rotor_positions_m: np.ndarray  # (N, 4, 3)
    thrust_coefficient: np.ndarray  # (N,)
    yaw_moment_per_w2: np.ndarray  # (N, 4) -s_i k_m
    spin: np.ndarray  # (N, 4)
    rotor_inertia_kg_m2: np.ndarray  # (N,)
    min_rotor_speed_rad_s: np.ndarray  # (N,)
    max_rotor_speed_rad_s: np.ndarray  # (N,)
    motor_time_constant_s: np.ndarray  # (N,)
    drag_n_s_per_m: np.ndarray  # (N, 3)
    legs_m: np.ndarray  # (N, 8, 3) contact points in the body frame: leg tips, then rotor hubs
    contact_stiffness_n_per_m: np.ndarray  # (N,) per leg

    @classmethod
    def from_airframes(
        cls, airframes: Sequence[Airframe], contact: ContactParams | None = None, *, gyroscopic: bool = True
    ) -> FleetParams:
        contact = contact or ContactParams()
        cache: dict[int, dict[str, np.ndarray]] = {}
        rows = []
        for af in airframes:
            if id(af) not in cache:
                mp = af.mass_properties
                prop = af.propulsion
                rotors = np.asarray(af.rotor_positions_m, dtype=float)
                spin = np.asarray(af.spin_directions, dtype=float)
                bottom = lowest_point_m(af)
                top = max(af.rotor_height_m, 0.0) + 0.01
                # contact points: the four leg tips, and the four rotor hubs on top (a drone on its back)
                legs = np.vstack(
                    [
                        np.column_stack([rotors[:, 0], rotors[:, 1], np.full(4, bottom)]),
                        np.column_stack([rotors[:, 0], rotors[:, 1], np.full(4, top)]),
                    ]
                )
                k_leg = af.mass_kg * GRAVITY_M_S2 / (4.0 * contact.static_sink_m)
                k_ground = 100.0 * k_leg  # the ground's stiffness in the Drake world (series combination)
                cache[id(af)] = dict(
                    base_mass_kg=float(mp.mass_kg),
                    com_m=np.asarray(mp.com_m, dtype=float),
                    unit_inertia_m2=np.asarray(mp.inertia_kg_m2, dtype=float) / float(mp.mass_kg),
                    unit_inertia_inv=np.linalg.inv(
                        np.asarray(mp.inertia_kg_m2, dtype=float) / float(mp.mass_kg)
                    ),
                    rotor_positions_m=rotors,
                    thrust_coefficient=float(prop.thrust_coefficient),
                    yaw_moment_per_w2=-spin * float(prop.drag_torque_coefficient),
                    spin=spin,
                    rotor_inertia_kg_m2=float(prop.rotor_inertia_kg_m2) if gyroscopic else 0.0,
                    min_rotor_speed_rad_s=float(prop.min_rotor_speed_rad_s),
                    max_rotor_speed_rad_s=float(prop.max_rotor_speed_rad_s),
                    motor_time_constant_s=float(prop.motor_time_constant_s),
                    drag_n_s_per_m=np.asarray(af.linear_drag_n_s_per_m, dtype=float),
                    legs_m=legs,
                    contact_stiffness_n_per_m=k_leg * k_ground / (k_leg + k_ground),
                )
            rows.append(cache[id(af)])
        return cls(**{k: np.ascontiguousarray(np.stack([r[k] for r in rows])) for k in rows[0]})


@dataclass(frozen=True)
class Boxes:
    """Static boxes (buildings) as arrays: centre (B, 3), half sizes (B, 3), yaw cos/sin (B,)."""

    center_m: np.ndarray
    half_m: np.ndarray
    cos_yaw: np.ndarray
    sin_yaw: np.ndarray

    @classmethod
    def from_obstacles(cls, boxes: Sequence[BoxObstacle]) -> Boxes:
        if not boxes:
            z = np.zeros((0, 3))
            return cls(z, z.copy(), np.zeros(0), np.zeros(0))
        return cls(
            np.array([b.center_m for b in boxes], dtype=float),
            0.5 * np.array([b.size_m for b in boxes], dtype=float),
            np.cos([b.yaw_rad for b in boxes]),
            np.sin([b.yaw_rad for b in boxes]),
        )

    def distance_m(self, points_m: np.ndarray) -> np.ndarray:
        """(P, B) Euclidean distance from each point (P, 3) to each box (0 inside it)."""
        d = np.asarray(points_m, dtype=float)[:, None, :] - self.center_m[None]
        local = np.stack([self.cos_yaw * d[..., 0] + self.sin_yaw * d[..., 1],
                          -self.sin_yaw * d[..., 0] + self.cos_yaw * d[..., 1], d[..., 2]], axis=-1)  # fmt: skip
        return np.linalg.norm(np.maximum(np.abs(local) - self.half_m[None], 0.0), axis=-1)


# ------------------------------------------------------------------------------------------------------
# compiled kernels (one drone at a time; the fleet loop calls them)
# ------------------------------------------------------------------------------------------------------
@numba.njit(**LEAF)
def quat_to_rot(q, out):
    """Rotation matrix (body to world) of a unit quaternion (w, x, y, z), written into ``out`` (3, 3)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    out[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    out[0, 1] = 2.0 * (x * y - w * z)
    out[0, 2] = 2.0 * (x * z + w * y)
    out[1, 0] = 2.0 * (x * y + w * z)
    out[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    out[1, 2] = 2.0 * (y * z - w * x)
    out[2, 0] = 2.0 * (x * z - w * y)
    out[2, 1] = 2.0 * (y * z + w * x)
    out[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@numba.njit(**LEAF)
def _contact_force(
    p_w, v_w, k, dissipation, mu, v_stiction, boxes_c, boxes_h, boxes_cos, boxes_sin, cand, nc, f_out
):  # fmt: skip
    """World force on a leg tip at ``p_w`` moving at ``v_w`` from the ground (z = 0) and the boxes
    ``cand[:nc]`` (ascending indices; ``nc < 0``: every box)."""
    f_out[0] = 0.0
    f_out[1] = 0.0
    f_out[2] = 0.0
    count = boxes_c.shape[0] if nc < 0 else nc
    # candidate contacts: ground, then every box the point is inside (normal = the nearest face)
    for j in range(-1, count):
        if j < 0:
            depth = -p_w[2]
            nx, ny, nz = 0.0, 0.0, 1.0
        else:
            b = j if nc < 0 else cand[j]
            dx = p_w[0] - boxes_c[b, 0]
            dy = p_w[1] - boxes_c[b, 1]
            dz = p_w[2] - boxes_c[b, 2]
            c, s = boxes_cos[b], boxes_sin[b]
            lx = c * dx + s * dy
            ly = -s * dx + c * dy
            hx, hy, hz = boxes_h[b, 0], boxes_h[b, 1], boxes_h[b, 2]
            if abs(lx) >= hx or abs(ly) >= hy or abs(dz) >= hz:
                continue
            px, py, pz = hx - abs(lx), hy - abs(ly), hz - abs(dz)
            if pz <= px and pz <= py:
                depth = pz
                nx, ny, nz = 0.0, 0.0, 1.0 if dz > 0 else -1.0
            elif px <= py:
                depth = px
                sx = 1.0 if lx > 0 else -1.0
                nx, ny, nz = sx * c, sx * s, 0.0
            else:
                depth = py
                sy = 1.0 if ly > 0 else -1.0
                nx, ny, nz = -sy * s, sy * c, 0.0
        if depth <= 0.0:
            continue
        vn = v_w[0] * nx + v_w[1] * ny + v_w[2] * nz
        fn = k * depth * (1.0 - dissipation * vn)  # Hunt-Crossley: penetration rate is -vn
        if fn <= 0.0:
            continue
        tx, ty, tz = v_w[0] - vn * nx, v_w[1] - vn * ny, v_w[2] - vn * nz
        vt = math.sqrt(tx * tx + ty * ty + tz * tz)
        scale = mu * fn / max(vt, v_stiction)
        f_out[0] += fn * nx - scale * tx
        f_out[1] += fn * ny - scale * ty
        f_out[2] += fn * nz - scale * tz


@numba.njit(**LEAF)
def drone_substeps(
    i, n_sub, dt, pos, quat, vel, omega, speed, command, mass, P_com, P_uinertia, P_uinv, P_rotors, P_kf,
    P_kyaw, P_spin, P_jr, P_wmin, P_wmax, P_tau, P_legs, P_k, dissipation, mu, v_stiction, drag_force_w, boxes_c,
    boxes_h, boxes_cos, boxes_sin, cand, nc, anchor, travel, g, R, J, Jinv, f_leg, p_leg, v_leg, cmd,
):  # fmt: skip
    """Advance drone ``i`` by ``n_sub`` substeps of ``dt`` with its rotor command held (scratch arrays last).

    The legs are checked against the boxes ``cand[:nc]`` (the broad phase, :func:`box_candidates`) while the
    drone stays within ``travel`` (m, horizontally) of ``anchor`` (2,); beyond it (a drone thrown off course),
    against every box. Returns the ``nc`` in force at the end (-1 once the drone left its broad phase).
    """
    m = mass[i]
    for r in range(3):
        for c in range(3):
            J[r, c] = m * P_uinertia[i, r, c]
            Jinv[r, c] = P_uinv[i, r, c] / m
    tau = P_tau[i]
    e = math.exp(-dt / tau)
    a1 = 2.0 * (tau / dt) * (1.0 - e)
    a2 = 0.5 * (tau / dt) * (1.0 - e * e)
    for k in range(4):
        cmd[k] = min(max(command[i, k], P_wmin[i]), P_wmax[i])
    cx, cy, cz = P_com[i, 0], P_com[i, 1], P_com[i, 2]
    for _ in range(n_sub):
        if nc >= 0:
            ex, ey = pos[i, 0] - anchor[0], pos[i, 1] - anchor[1]
            if ex * ex + ey * ey > travel * travel:
                nc = -1
        quat_to_rot(quat[i], R)
        # motors: exact first-order response; thrust from the mean of w^2 over the substep
        thrust = 0.0
        tqx = 0.0
        tqy = 0.0
        tqz = 0.0
        h = 0.0
        for k in range(4):
            w0 = speed[i, k]
            d = w0 - cmd[k]
            mean_sq = cmd[k] * (cmd[k] + a1 * d) + a2 * d * d
            fk = P_kf[i] * mean_sq
            ax = P_rotors[i, k, 0] - cx
            ay = P_rotors[i, k, 1] - cy
            thrust += fk
            tqx += ay * fk
            tqy -= ax * fk
            tqz += P_kyaw[i, k] * mean_sq
            w_end = cmd[k] + d * e
            h += P_spin[i, k] * 0.5 * (w0 + w_end)
            speed[i, k] = w_end
        h *= P_jr[i]
        wx, wy, wz = omega[i, 0], omega[i, 1], omega[i, 2]
        # gyroscopic torque of the rotors: -omega x (0, 0, h)
        tqx += -wy * h
        tqy += wx * h
        # world force: thrust, drag (held), gravity
        fx = R[0, 2] * thrust + drag_force_w[i, 0]
        fy = R[1, 2] * thrust + drag_force_w[i, 1]
        fz = R[2, 2] * thrust + drag_force_w[i, 2] - m * g
        # contact at the leg tips (world force at the tip; torque about the centre of mass)
        for leg in range(P_legs.shape[1]):
            lx = P_legs[i, leg, 0]
            ly = P_legs[i, leg, 1]
            lz = P_legs[i, leg, 2]
            for r in range(3):
                p_leg[r] = pos[i, r] + R[r, 0] * lx + R[r, 1] * ly + R[r, 2] * lz
            if p_leg[2] > 0.0 and (nc == 0 or boxes_c.shape[0] == 0):
                continue
            # velocity of the tip: v + R (omega x l)
            ox = wy * lz - wz * ly
            oy = wz * lx - wx * lz
            oz = wx * ly - wy * lx
            for r in range(3):
                v_leg[r] = vel[i, r] + R[r, 0] * ox + R[r, 1] * oy + R[r, 2] * oz
            _contact_force(
                p_leg, v_leg, P_k[i], dissipation, mu, v_stiction, boxes_c, boxes_h, boxes_cos, boxes_sin, cand, nc,
                f_leg,
            )  # fmt: skip
            if f_leg[0] == 0.0 and f_leg[1] == 0.0 and f_leg[2] == 0.0:
                continue
            fx += f_leg[0]
            fy += f_leg[1]
            fz += f_leg[2]
            # body-frame force and lever arm about the centre of mass
            bfx = R[0, 0] * f_leg[0] + R[1, 0] * f_leg[1] + R[2, 0] * f_leg[2]
            bfy = R[0, 1] * f_leg[0] + R[1, 1] * f_leg[1] + R[2, 1] * f_leg[2]
            bfz = R[0, 2] * f_leg[0] + R[1, 2] * f_leg[1] + R[2, 2] * f_leg[2]
            rx, ry, rz = lx - cx, ly - cy, lz - cz
            tqx += ry * bfz - rz * bfy
            tqy += rz * bfx - rx * bfz
            tqz += rx * bfy - ry * bfx
        # Euler's equation about the centre of mass (body axes)
        jwx = J[0, 0] * wx + J[0, 1] * wy + J[0, 2] * wz
        jwy = J[1, 0] * wx + J[1, 1] * wy + J[1, 2] * wz
        jwz = J[2, 0] * wx + J[2, 1] * wy + J[2, 2] * wz
        bx = tqx - (wy * jwz - wz * jwy)
        by = tqy - (wz * jwx - wx * jwz)
        bz = tqz - (wx * jwy - wy * jwx)
        dwx = Jinv[0, 0] * bx + Jinv[0, 1] * by + Jinv[0, 2] * bz
        dwy = Jinv[1, 0] * bx + Jinv[1, 1] * by + Jinv[1, 2] * bz
        dwz = Jinv[2, 0] * bx + Jinv[2, 1] * by + Jinv[2, 2] * bz
        # body-origin acceleration: a_com - R (dw x c + w x (w x c))
        wcx = wy * cz - wz * cy
        wcy = wz * cx - wx * cz
        wcz = wx * cy - wy * cx
        qx = dwy * cz - dwz * cy + (wy * wcz - wz * wcy)
        qy = dwz * cx - dwx * cz + (wz * wcx - wx * wcz)
        qz = dwx * cy - dwy * cx + (wx * wcy - wy * wcx)
        ax_ = fx / m - (R[0, 0] * qx + R[0, 1] * qy + R[0, 2] * qz)
        ay_ = fy / m - (R[1, 0] * qx + R[1, 1] * qy + R[1, 2] * qz)
        az_ = fz / m - (R[2, 0] * qx + R[2, 1] * qy + R[2, 2] * qz)
        # symplectic Euler: velocities first, then positions with the new velocities
        vel[i, 0] += dt * ax_
        vel[i, 1] += dt * ay_
        vel[i, 2] += dt * az_
        omega[i, 0] = wx + dt * dwx
        omega[i, 1] = wy + dt * dwy
        omega[i, 2] = wz + dt * dwz
        pos[i, 0] += dt * vel[i, 0]
        pos[i, 1] += dt * vel[i, 1]
        pos[i, 2] += dt * vel[i, 2]
        # q <- q * exp(omega dt / 2)
        ox, oy, oz = omega[i, 0], omega[i, 1], omega[i, 2]
        ang = math.sqrt(ox * ox + oy * oy + oz * oz) * dt
        if ang > 1e-12:
            s = math.sin(0.5 * ang) / (ang / dt)
            dw_, dx_, dy_, dz_ = math.cos(0.5 * ang), ox * s, oy * s, oz * s
        else:
            dw_, dx_, dy_, dz_ = 1.0, 0.5 * ox * dt, 0.5 * oy * dt, 0.5 * oz * dt
        qw, qx_, qy_, qz_ = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
        nw = qw * dw_ - qx_ * dx_ - qy_ * dy_ - qz_ * dz_
        nx = qw * dx_ + qx_ * dw_ + qy_ * dz_ - qz_ * dy_
        ny = qw * dy_ - qx_ * dz_ + qy_ * dw_ + qz_ * dx_
        nz = qw * dz_ + qx_ * dy_ - qy_ * dx_ + qz_ * dw_
        norm = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        quat[i, 0] = nw / norm
        quat[i, 1] = nx / norm
        quat[i, 2] = ny / norm
        quat[i, 3] = nz / norm
    return nc


@numba.njit(**LEAF)
def drag_update(i, quat, vel, wind_w, P_drag, out, R):
    """World drag force on drone ``i`` (at its centre of mass): ``-R diag(c) R^T (v - wind)``."""
    quat_to_rot(quat[i], R)
    rx = vel[i, 0] - wind_w[i, 0]
    ry = vel[i, 1] - wind_w[i, 1]
    rz = vel[i, 2] - wind_w[i, 2]
    bx = -(R[0, 0] * rx + R[1, 0] * ry + R[2, 0] * rz) * P_drag[i, 0]
    by = -(R[0, 1] * rx + R[1, 1] * ry + R[2, 1] * rz) * P_drag[i, 1]
    bz = -(R[0, 2] * rx + R[1, 2] * ry + R[2, 2] * rz) * P_drag[i, 2]
    for r in range(3):
        out[i, r] = R[r, 0] * bx + R[r, 1] * by + R[r, 2] * bz


@numba.njit(**LEAF)
def state_row(i, pos, quat, vel, omega, out, R):
    """Drone ``i``'s row of :func:`states_kernel` into ``out[i]`` (``R`` (3, 3) scratch)."""
    quat_to_rot(quat[i], R)
    out[i, 0] = pos[i, 0]
    out[i, 1] = pos[i, 1]
    out[i, 2] = pos[i, 2]
    sp = -R[2, 0]
    sp = min(1.0, max(-1.0, sp))
    out[i, 3] = math.atan2(R[2, 1], R[2, 2])
    out[i, 4] = math.asin(sp)
    out[i, 5] = math.atan2(R[1, 0], R[0, 0])
    out[i, 6] = vel[i, 0]
    out[i, 7] = vel[i, 1]
    out[i, 8] = vel[i, 2]
    out[i, 9] = omega[i, 0]
    out[i, 10] = omega[i, 1]
    out[i, 11] = omega[i, 2]


@numba.njit(cache=True)
def states_kernel(pos, quat, vel, omega, out):
    """(N, 12): position, ZYX roll-pitch-yaw, world velocity, body rates."""
    R = np.empty((3, 3))
    for i in range(pos.shape[0]):
        state_row(i, pos, quat, vel, omega, out, R)


@numba.njit(cache=True)
def box_candidates(pos, vel, reach_m, accel_max, horizon_s, margin_m, boxes_c, boxes_h, boxes_cos, boxes_sin):
    """The broad phase: per drone, the boxes its contact points can reach within ``horizon_s``.

    A drone at ``pos`` moving at ``vel`` travels at most ``|v_xy| T + a_max T^2 / 2 + margin`` horizontally
    in ``T = horizon_s`` (``accel_max`` (N,): thrust over mass, m/s^2); its contact points lie within
    ``reach_m`` (N,) of its origin. A box is a candidate when its footprint, inflated by reach plus travel,
    contains the drone. Returns ``(start (N + 1,), index (C,), travel (N,))``: drone ``i``'s candidates are
    ``index[start[i]:start[i + 1]]`` (ascending); :func:`drone_substeps` falls back to every box for a drone
    that moves farther than its ``travel``.
    """
    n = pos.shape[0]
    nb = boxes_c.shape[0]
    travel = np.empty(n)
    start = np.zeros(n + 1, dtype=np.int64)
    hit = np.zeros((n, max(nb, 1)), dtype=np.bool_)
    for i in range(n):
        speed = math.sqrt(vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1])
        travel[i] = speed * horizon_s + 0.5 * accel_max[i] * horizon_s * horizon_s + margin_m
        r = reach_m[i] + travel[i]
        count = 0
        for b in range(nb):
            dx = pos[i, 0] - boxes_c[b, 0]
            dy = pos[i, 1] - boxes_c[b, 1]
            c, s = boxes_cos[b], boxes_sin[b]
            if abs(c * dx + s * dy) <= boxes_h[b, 0] + r and abs(-s * dx + c * dy) <= boxes_h[b, 1] + r:
                hit[i, b] = True
                count += 1
        start[i + 1] = start[i] + count
    index = np.empty(start[n], dtype=np.int64)
    for i in range(n):
        k = start[i]
        for b in range(nb):
            if hit[i, b]:
                index[k] = b
                k += 1
    return start, index, travel


@numba.njit(**LEAF)
def drone_periods(
    i, n_periods, p0, n_sub, dt, pos, quat, vel, omega, speed, commands, mass, P_com, P_uinertia, P_uinv,
    P_rotors, P_kf, P_kyaw, P_spin, P_jr, P_wmin, P_wmax, P_tau, P_legs, P_k, P_drag, dissipation, mu, v_stiction,
    steady, gust, phi, gust_gain, noise, wind_w, drag_force_w, boxes_c, boxes_h, boxes_cos, boxes_sin, cand, nc,
    anchor, travel, g, R, J, Jinv, f_leg, p_leg, v_leg, cmd, asleep, rest_s,
):  # fmt: skip
    """Drone ``i`` through ``n_periods`` wind sample periods (gusts ``noise[p0 + p, i]``) of ``n_sub``
    substeps each, its command ``commands[i]`` held; returns the broad phase's ``nc`` in force after.

    Asleep (``asleep[i]``) with a zero command, only its gusts run; a non-zero command wakes it first. After
    the call its time at rest ``rest_s[i]`` grows or restarts, and it falls asleep at :data:`SLEEP_AFTER_S`.
    """
    sleeping = asleep[i]
    if sleeping:
        for r in range(4):
            if commands[i, r] != 0.0:
                sleeping = False
        if not sleeping:
            asleep[i] = False
            rest_s[i] = 0.0
    for p in range(n_periods):
        for r in range(3):
            gust[i, r] = phi * gust[i, r] + gust_gain[r] * noise[p0 + p, i, r]
            wind_w[i, r] = steady[r] + gust[i, r]
        if sleeping:
            continue
        drag_update(i, quat, vel, wind_w, P_drag, drag_force_w, R)
        nc = drone_substeps(
            i, n_sub, dt, pos, quat, vel, omega, speed, commands, mass, P_com, P_uinertia, P_uinv, P_rotors,
            P_kf, P_kyaw, P_spin, P_jr, P_wmin, P_wmax, P_tau, P_legs, P_k, dissipation, mu, v_stiction,
            drag_force_w, boxes_c, boxes_h, boxes_cos, boxes_sin, cand, nc, anchor, travel, g, R, J, Jinv, f_leg,
            p_leg, v_leg, cmd,
        )  # fmt: skip
    if not sleeping:
        still = (vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2 < FAST_SLEEP_SPEED_M_S**2) and (
            omega[i, 0] ** 2 + omega[i, 1] ** 2 + omega[i, 2] ** 2 < SLEEP_RATE_RAD_S**2
        )
        for r in range(4):
            if commands[i, r] != 0.0 or abs(speed[i, r]) >= 1.0:
                still = False
        rest_s[i] = rest_s[i] + n_periods * n_sub * dt if still else 0.0
        if rest_s[i] >= SLEEP_AFTER_S - 1e-9:
            asleep[i] = True
            for r in range(3):
                vel[i, r] = 0.0
                omega[i, r] = 0.0
    return nc


@numba.njit(cache=True)
def advance_fleet(
    n_periods, n_sub, dt, pos, quat, vel, omega, speed, commands, mass, P_com, P_uinertia, P_uinv, P_rotors,
    P_kf, P_kyaw, P_spin, P_jr, P_wmin, P_wmax, P_tau, P_legs, P_k, P_drag, dissipation, mu, v_stiction, steady,
    gust, phi, gust_gain, noise, wind_w, drag_force_w, boxes_c, boxes_h, boxes_cos, boxes_sin, g, reach_m,
    accel_max, asleep, rest_s,
):  # fmt: skip
    """``n_periods`` wind sample periods of ``n_sub`` substeps each, commands (N, 4) held throughout (the
    drones' sleep ``asleep``/``rest_s`` (N,) updated, see :func:`drone_periods`).

    At the start of each period the gusts advance (``noise[p]`` (N, 3) standard normal) and the drag force
    is evaluated and then held, as the Drake world's aero system does. The drones do not touch each other:
    each runs through all periods in turn, its legs checked against its broad phase's boxes.
    """
    n = pos.shape[0]
    R = np.empty((3, 3))
    J = np.empty((3, 3))
    Jinv = np.empty((3, 3))
    f_leg = np.empty(3)
    p_leg = np.empty(3)
    v_leg = np.empty(3)
    cmd = np.empty(4)
    anchor = np.empty(2)
    start, index, travel = box_candidates(
        pos, vel, reach_m, accel_max, n_periods * n_sub * dt, BROAD_PHASE_MARGIN_M, boxes_c, boxes_h, boxes_cos,
        boxes_sin,
    )  # fmt: skip
    for i in range(n):
        anchor[0], anchor[1] = pos[i, 0], pos[i, 1]
        drone_periods(
            i, n_periods, 0, n_sub, dt, pos, quat, vel, omega, speed, commands, mass, P_com, P_uinertia, P_uinv,
            P_rotors, P_kf, P_kyaw, P_spin, P_jr, P_wmin, P_wmax, P_tau, P_legs, P_k, P_drag, dissipation, mu,
            v_stiction, steady, gust, phi, gust_gain, noise, wind_w, drag_force_w, boxes_c, boxes_h, boxes_cos,
            boxes_sin, index[start[i] :], start[i + 1] - start[i], anchor, travel[i], g, R, J, Jinv, f_leg, p_leg,
            v_leg, cmd, asleep, rest_s,
        )  # fmt: skip


# ------------------------------------------------------------------------------------------------------
# the fleet object
# ------------------------------------------------------------------------------------------------------
class FleetPhysics:
    """The fleet's world on the fast path (see the module docstring).

    Args:
        airframes: One airframe per drone.
        start_poses: (x, y, z, yaw) per drone.
        buildings: Static boxes.
        wind: Steady wind and gusts (``sample_period_s`` is the drag/gust update period).
        substep_s: Integration step (the wind period must be a whole number of them).
        contact: Contact figures (defaults as the Drake world's).
        gyroscopic: Apply the rotors' gyroscopic torque.
    """

    def __init__(
        self,
        airframes: Sequence[Airframe],
        start_poses: Sequence[Sequence[float]],
        *,
        buildings: Sequence[BoxObstacle] = (),
        wind: WindParams | None = None,
        substep_s: float = DEFAULT_SUBSTEP_S,
        contact: ContactParams | None = None,
        gyroscopic: bool = True,
        stiction_speed_m_s: float | None = None,
    ) -> None:
        self.contact = contact or ContactParams()
        if stiction_speed_m_s is None:  # the scenario contact's regularisation
            stiction_speed_m_s = self.contact.stiction_tolerance_m_s
        if not (math.isfinite(stiction_speed_m_s) and stiction_speed_m_s > 0.0):
            raise SwarmInputError(
                "stiction_speed_m_s", f"{stiction_speed_m_s} is not a positive speed", "give a value > 0 m/s"
            )
        self.stiction_speed_m_s = float(stiction_speed_m_s)
        self.airframes = tuple(airframes)
        self.n = len(self.airframes)
        self.wind = wind or WindParams()
        self.params = FleetParams.from_airframes(self.airframes, self.contact, gyroscopic=gyroscopic)
        self.boxes = Boxes.from_obstacles(list(buildings))
        period = self.wind.sample_period_s
        self.n_sub = max(1, int(round(period / substep_s)))
        self.substep_s = period / self.n_sub
        self._poses = np.array([tuple(p) for p in start_poses], dtype=float).reshape(self.n, 4)
        self._phi = self.wind.gust_phi
        self._gust_gain = self.wind.gust_innovation_m_s
        self._steady = np.asarray(self.wind.steady_m_s, dtype=float)
        self._sigma = np.asarray(self.wind.gust_std_m_s, dtype=float)
        self._mass = self.params.base_mass_kg.copy()
        P = self.params
        # the broad phase: how far a contact point lies from the body origin, and the thrust's acceleration
        self.reach_m = np.linalg.norm(P.legs_m, axis=2).max(axis=1) + LEG_RADIUS_M
        self.accel_max_m_s2 = 4.0 * P.thrust_coefficient * P.max_rotor_speed_rad_s**2 / P.base_mass_kg
        self._noise_cache: dict = {}
        self.reset(0)

    # ----- the env's interface ---------------------------------------------------------------------
    def reset(self, seed: int) -> None:
        """Back to t = 0: drones at their start poses at rest, rotors stopped, gusts reseeded."""
        n = self.n
        self.seed = int(seed)
        self.time_s = 0.0
        self._k = 0  # wind samples taken
        self.pos = np.ascontiguousarray(self._poses[:, :3].copy())
        half = 0.5 * self._poses[:, 3]
        self.quat = np.column_stack([np.cos(half), np.zeros(n), np.zeros(n), np.sin(half)])
        self.vel = np.zeros((n, 3))
        self.omega = np.zeros((n, 3))
        self.speed = np.zeros((n, 4))
        self._mass = self.params.base_mass_kg.copy()
        self.gust = self._sigma * gust_noise(self.seed, 0, n)
        self.wind_w = self._steady + self.gust
        self.drag_force_w = np.zeros((n, 3))
        self._noise_cache = {}
        self.asleep = np.zeros(n, dtype=bool)  # see the module docstring: settled drones sleep
        self.rest_s = np.zeros(n)

    def advance(self, t_end_s: float, rotor_speed_command_rad_s: np.ndarray) -> None:
        """Hold the (N, 4) rotor speed commands and integrate to ``t_end_s`` (whole wind periods)."""
        period = self.wind.sample_period_s
        n_periods = int(round((t_end_s - self.time_s) / period))
        if n_periods <= 0 or abs(self.time_s + n_periods * period - t_end_s) > 1e-9:
            raise ValueError(
                f"t_end_s: {t_end_s} s is not a whole number of wind periods ({period} s) after {self.time_s} s; "
                "advance by multiples of wind.sample_period_s"
            )
        cmd = np.ascontiguousarray(np.asarray(rotor_speed_command_rad_s, dtype=float).reshape(self.n, 4))
        self._advance(n_periods, cmd, self.gust_samples(n_periods))
        self.time_s = float(t_end_s)

    def wind_periods(self, t_ends_s: Sequence[float]) -> int:
        """Wind periods per interval of the ascending ``t_ends_s`` (each a whole and the same number).

        Raises:
            ValueError: an interval is not a whole number of wind periods, or they differ.
        """
        period = self.wind.sample_period_s
        t, counts = self.time_s, set()
        for t_end in t_ends_s:
            k = int(round((t_end - t) / period))
            if k <= 0 or abs(t + k * period - t_end) > 1e-9:
                raise ValueError(
                    f"t_end_s: {t_end} s is not a whole number of wind periods ({period} s) after {t} s; "
                    "advance by multiples of wind.sample_period_s"
                )
            counts.add(k)
            t = t_end
        if len(counts) > 1:
            raise ValueError(f"t_ends_s: intervals of {sorted(counts)} wind periods; give equal intervals")
        return counts.pop() if counts else 0

    def gust_samples(self, count: int) -> np.ndarray:
        """(count, N, 3) standard normal gust draws of the next ``count`` wind periods, in one call per
        :data:`~swarm.world.plant.GUST_BLOCK` (the values of :func:`~swarm.world.plant.gust_noise`); the
        samples are taken (the next call continues after them)."""
        out = np.empty((count, self.n, 3))
        k, done = self._k + 1, 0
        while done < count:
            gust_noise(self.seed, k, self.n, self._noise_cache)  # loads the block holding sample k
            block = self._noise_cache["values"]
            a = k % GUST_BLOCK
            take = min(count - done, GUST_BLOCK - a)
            out[done : done + take] = block[a : a + take]
            k, done = k + take, done + take
        self._k += count
        return out

    def _advance(self, n_periods: int, cmd: np.ndarray, noise: np.ndarray) -> None:
        P, B, c = self.params, self.boxes, self.contact
        advance_fleet(
            n_periods, self.n_sub, self.substep_s, self.pos, self.quat, self.vel, self.omega, self.speed, cmd,
            self._mass, P.com_m, P.unit_inertia_m2, P.unit_inertia_inv, P.rotor_positions_m, P.thrust_coefficient,
            P.yaw_moment_per_w2, P.spin, P.rotor_inertia_kg_m2, P.min_rotor_speed_rad_s,
            P.max_rotor_speed_rad_s, P.motor_time_constant_s, P.legs_m, P.contact_stiffness_n_per_m,
            P.drag_n_s_per_m, c.dissipation_s_per_m, c.friction.dynamic_friction(), self.stiction_speed_m_s,
            self._steady, self.gust, self._phi, self._gust_gain, noise, self.wind_w, self.drag_force_w,
            B.center_m, B.half_m, B.cos_yaw, B.sin_yaw, GRAVITY_M_S2, self.reach_m, self.accel_max_m_s2, self.asleep,
            self.rest_s,
        )  # fmt: skip

    def states(self) -> np.ndarray:
        """(N, 12): position (m), ZYX roll-pitch-yaw (rad), world velocity (m/s), body rates (rad/s)."""
        out = np.empty((self.n, 12))
        states_kernel(self.pos, self.quat, self.vel, self.omega, out)
        return out

    def rotor_speeds(self) -> np.ndarray:
        """(N, 4) actual rotor speeds (rad/s)."""
        return self.speed.copy()

    def set_payload_mass(self, i: int, payload_kg: float) -> None:
        """Carry ``payload_kg`` (added to the body's mass; its inertia scales with it, as in Drake); a sleeping
        drone whose mass changes wakes and settles to the new load."""
        new_kg = self.params.base_mass_kg[i] + float(payload_kg)
        if new_kg != self._mass[i]:
            self.wake(i)
        self._mass[i] = new_kg

    def wake(self, i: int) -> None:
        """Drone ``i`` awake (its time at rest restarts)."""
        self.asleep[i] = False
        self.rest_s[i] = 0.0

    def set_drone_state(self, i: int, position_m, rpy_rad, velocity_m_s, body_rates_rad_s) -> None:
        """Set drone ``i``'s pose and velocity (world velocity, body rates)."""
        r, p, y = (float(v) for v in rpy_rad)
        cr, sr, cp, sp, cy, sy = (math.cos(r / 2), math.sin(r / 2), math.cos(p / 2), math.sin(p / 2),
                                  math.cos(y / 2), math.sin(y / 2))  # fmt: skip
        self.quat[i] = [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
        self.pos[i] = position_m
        self.vel[i] = velocity_m_s
        self.omega[i] = body_rates_rad_s
        self.wake(i)

    def set_rotor_speeds(self, rotor_speed_rad_s: np.ndarray) -> None:
        self.speed[:] = np.asarray(rotor_speed_rad_s, dtype=float).reshape(self.n, 4)


__all__ = [
    "BROAD_PHASE_MARGIN_M", "Boxes", "FleetParams", "FleetPhysics", "GUST_BLOCK", "DEFAULT_SUBSTEP_S", "SLEEP_AFTER_S",
    "SLEEP_RATE_RAD_S", "SLEEP_SPEED_M_S", "FAST_SLEEP_SPEED_M_S",
]  # fmt: skip
