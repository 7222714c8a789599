"""The reference the loops track: the setpoint, a moving reference (velocity mode) or the shaped
third-order generator of :class:`~swarm.agents.control.gains.FeedForward`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.agents.control.gains import ControlGains, FeedForward
from swarm.agents.control.setpoint import Mode, Setpoint
from swarm.agents.control.state import ControllerState
from swarm.geometry import wrap_angle
from swarm.world.state import STATE


@dataclass(frozen=True)
class Reference:
    """The reference the loops track at one update, and the generator's next state.

    Attributes:
        position: (N, 4) x, y, z, yaw in use now.
        rate: (N, 4) its rate (world velocity, yaw rate): the derivative terms' setpoint rate.
        accel: (N, 3) world acceleration feed-forward (zero unless :class:`FeedForward` is enabled).
        jerk: (N, 3) the acceleration's rate (the tilt-rate feed-forward of the attitude loops).
        next_position: (N, 4) the reference at the next update.
        next_rate: (N, 4) its rate at the next update.
        next_accel: (N, 3) the acceleration at the next update.
    """

    position: np.ndarray
    rate: np.ndarray
    accel: np.ndarray
    next_position: np.ndarray
    next_rate: np.ndarray
    jerk: np.ndarray | None = None
    next_accel: np.ndarray | None = None


def _limit_xy_z(vec: np.ndarray, xy_max: float, z_max: float) -> np.ndarray:
    """(N, 3) vectors with the horizontal part's norm limited to ``xy_max`` and z clipped to ``+-z_max``.

    AutoDiff-safe: no square root of zero (the scale is 1 below the limit).
    """
    n2 = vec[:, 0] * vec[:, 0] + vec[:, 1] * vec[:, 1]
    scale = np.where(n2 > xy_max * xy_max, xy_max / np.maximum(n2, xy_max * xy_max) ** 0.5, 1.0 + 0.0 * n2)
    return np.stack([vec[:, 0] * scale, vec[:, 1] * scale, np.clip(vec[:, 2], -z_max, z_max)], axis=1)


#: Share of the acceleration limit the generator plans its braking with (the rest covers its own lag).
BRAKING_SHARE = 0.7


def _approach_velocity(ff: FeedForward, err: np.ndarray) -> np.ndarray:
    """(N, 3) velocity toward a waypoint ``err`` (N, 3) away: ``gain_1_s * err`` near it, and beyond
    ``e0 = 2 a / k^2`` the braking curve ``sqrt(2 a |e|)`` (``a`` = :data:`BRAKING_SHARE` of the acceleration
    limit), so the reference can stop in time from any speed (horizontal and vertical separately).

    AutoDiff-safe: linear (no square root) inside ``e0``, which contains the hover equilibrium.
    """
    k = ff.gain_1_s

    def scale(e2: np.ndarray, accel: float) -> np.ndarray:
        a = BRAKING_SHARE * accel
        e0 = 2.0 * a / (k * k)
        e_n = np.maximum(e2, e0 * e0) ** 0.5
        return np.where(e2 > e0 * e0, (2.0 * a * e_n) ** 0.5 / (k * e_n), 1.0 + 0.0 * e2)

    s_xy = scale(err[:, 0] * err[:, 0] + err[:, 1] * err[:, 1], ff.max_accel_m_s2)
    s_z = scale(err[:, 2] * err[:, 2], ff.max_vertical_accel_m_s2)
    return k * np.stack([err[:, 0] * s_xy, err[:, 1] * s_xy, err[:, 2] * s_z], axis=1)


def references(gains: ControlGains, cstate: ControllerState, states: np.ndarray, sp: Setpoint) -> Reference:
    """The reference (x, y, z, yaw) in use now, its rate and acceleration, and its next state.

    Position mode: the waypoint and the velocity feed-forward, or with :class:`FeedForward` enabled the
    shaped (velocity- and acceleration-limited, critically damped) path from where the drone was when the
    mode began to the waypoint. Velocity mode: a moving reference (re-seeded at the measured pose when the mode
    changes) moving at the commanded velocity (rotated into world axes when it is given in the body heading
    frame), or with shaping its acceleration-limited approach to it, kept within the leash of the drone.
    """
    n = sp.n
    dt = gains.period_s
    mode = sp.mode
    yaw_meas = states[:, STATE.yaw]
    vel_sp = sp.velocity_m_s
    ff = gains.feedforward
    # a body-frame velocity turns with the yaw rate: with shaping, lead it by the generator's lag
    lead_s = ff.time_constant_s if ff.enabled else 0.0
    yaw_body = yaw_meas + lead_s * np.where(mode == int(Mode.VELOCITY), sp.yaw_rate_rad_s, 0.0)
    c, s = np.cos(yaw_body), np.sin(yaw_body)
    vel_world = np.stack(
        [c * vel_sp[:, 0] - s * vel_sp[:, 1], s * vel_sp[:, 0] + c * vel_sp[:, 1], vel_sp[:, 2]], axis=1
    )
    vel_world = np.where(sp.body_frame[:, None], vel_world, vel_sp)
    is_vel = (mode == int(Mode.VELOCITY))[:, None]
    is_pos = (mode == int(Mode.POSITION))[:, None]
    fresh = ((cstate.mode != mode) | ~cstate.initialised)[:, None]
    seeded = np.concatenate([states[:, STATE.position], yaw_meas[:, None]], axis=1)
    moving = np.where(fresh, seeded, cstate.reference)
    fixed = np.concatenate([sp.position_m, sp.yaw_rad[:, None]], axis=1)
    att_alt = np.concatenate([states[:, STATE.xy], sp.position_m[:, 2:3], sp.attitude_rad[:, 2:3]], axis=1)
    is_att = ((mode == int(Mode.ATTITUDE_ALTITUDE)) | (mode == int(Mode.ATTITUDE_THRUST)))[:, None]
    yaw_rate = np.where(mode == int(Mode.VELOCITY), sp.yaw_rate_rad_s, 0.0 * sp.yaw_rate_rad_s)
    if not ff.enabled:
        ref = np.where(is_vel, moving, np.where(is_att, att_alt, fixed))
        rate = np.concatenate([vel_world, sp.yaw_rate_rad_s[:, None]], axis=1)
        rate = np.where(is_vel | is_pos, rate, np.zeros((n, 4)))
        rate[:, 3] = yaw_rate
        nxt = ref + dt * rate
        nxt[:, 3] = wrap_angle(nxt[:, 3])
        return Reference(ref, rate, np.zeros((n, 3)), nxt, rate)

    # shaped reference: a third-order generator per drone
    meas_rate = np.concatenate([states[:, STATE.velocity], np.zeros((n, 1))], axis=1)
    r = moving
    rv = np.where(fresh, meas_rate, cstate.reference_velocity)

    acc = np.where(fresh[:, :3], np.zeros((n, 3)), cstate.reference_accel)
    v_des = np.where(is_vel, vel_world, _approach_velocity(ff, sp.position_m - r[:, :3]) + vel_sp)
    v_des = _limit_xy_z(v_des, ff.max_speed_m_s, ff.max_climb_m_s)
    acc_des = _limit_xy_z(
        (v_des - rv[:, :3]) / ff.time_constant_s, ff.max_accel_m_s2, ff.max_vertical_accel_m_s2
    )
    jerk = (acc_des - acc) / ff.accel_time_constant_s
    shaped = is_vel | is_pos
    ref_yaw = np.where(mode == int(Mode.VELOCITY), r[:, 3], sp.yaw_rad)
    shaped_ref = np.concatenate([r[:, :3], ref_yaw[:, None]], axis=1)
    ref = np.where(shaped, shaped_ref, np.where(is_att, att_alt, fixed))
    rate = np.concatenate([rv[:, :3], yaw_rate[:, None]], axis=1)
    rate = np.where(shaped, rate, np.zeros((n, 4)))
    acc = np.where(shaped, acc, np.zeros((n, 3)))
    jerk = np.where(shaped, jerk, np.zeros((n, 3)))
    next_xyz = r[:, :3] + dt * rv[:, :3] + (dt * dt / 2.0) * acc + (dt**3 / 6.0) * jerk
    lead = _limit_xy_z(next_xyz - states[:, STATE.position], ff.leash_m, ff.leash_m)
    next_xyz = np.where(is_vel, states[:, STATE.position] + lead, next_xyz)
    next_yaw = wrap_angle(ref[:, 3] + dt * yaw_rate)
    nxt = np.concatenate([next_xyz, next_yaw[:, None]], axis=1)
    nxt = np.where(shaped, nxt, ref)
    next_rate = np.concatenate([rv[:, :3] + dt * acc + (dt * dt / 2.0) * jerk, yaw_rate[:, None]], axis=1)
    return Reference(ref, rate, acc, nxt, np.where(shaped, next_rate, rate), jerk, acc + dt * jerk)
