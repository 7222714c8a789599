"""The outer position loop: roll and pitch commands from the position and velocity errors."""

from __future__ import annotations

import numpy as np

from swarm.agents.control.gains import ControlGains
from swarm.agents.control.params import ControlParams
from swarm.agents.control.setpoint import Mode, Setpoint
from swarm.world.airframe import GRAVITY_M_S2
from swarm.world.rigid_body import rpy_to_rotation
from swarm.world.state import STATE


def heading_frame(yaw: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """World x-y of (N, 3) vectors rotated into the heading frame (N, 2)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * vec[:, 0] + s * vec[:, 1], -s * vec[:, 0] + c * vec[:, 1]], axis=1)


def body_velocity(states: np.ndarray) -> np.ndarray:
    """(N, 2) body-axis x and y components ``U, V`` of the velocity (``R^T v``, full roll-pitch-yaw)."""
    rot = rpy_to_rotation(states[:, STATE.rpy])
    v = states[:, STATE.velocity]
    return np.stack([sum(rot[:, j, k] * v[:, j] for j in range(3)) for k in range(2)], axis=1)


def body_acceleration(
    params: ControlParams | None, states: np.ndarray, mass_kg: np.ndarray | float | None = None
) -> np.ndarray:
    """(N, 2) ``dU/dt, dV/dt``: the rate of the body-axis velocity, from the measured state.

    ``d(R^T v)/dt = R^T a - w x (R^T v)`` with the body-axis x, y specific force of the model (the thrust is
    along body z, so it does not enter): gravity ``-g R^T e_z`` and the linear drag ``-D v_b / m`` (body-origin
    velocity, ``params`` gives ``D``; none without ``params``). This is the derivative block on ``U, V`` of
    reference [7]'s position controller, evaluated exactly instead of by differencing, so the loop needs no
    filter state.
    """
    rot = rpy_to_rotation(states[:, STATE.rpy])
    v = states[:, STATE.velocity]
    vb = [sum(rot[:, j, k] * v[:, j] for j in range(3)) for k in range(3)]
    wx, wy, wz = states[:, STATE.body_rates].T
    du = -GRAVITY_M_S2 * rot[:, 2, 0] - (wy * vb[2] - wz * vb[1])
    dv = -GRAVITY_M_S2 * rot[:, 2, 1] - (wz * vb[0] - wx * vb[2])
    if params is not None:
        m = params.mass_kg if mass_kg is None else mass_kg
        m = np.asarray(m) * np.ones(np.shape(states)[0])
        drag = params.linear_drag_n_s_per_m
        du = du - drag[0] * vb[0] / m
        dv = dv - drag[1] * vb[1] / m
    return np.stack([du, dv], axis=1)


def attitude_command(
    gains: ControlGains,
    states: np.ndarray,
    ref: np.ndarray,
    ref_rate: np.ndarray,
    sp: Setpoint,
    accel_ff: np.ndarray | None = None,
    *,
    params: ControlParams | None = None,
    mass_kg: np.ndarray | float | None = None,
) -> np.ndarray:
    """(N, 2) roll and pitch commands: the outer loop (position/velocity modes) or the setpoint.

    With ``e_h`` the position error and ``v_h`` the reference velocity rotated by yaw into the heading frame
    (x forward, y left), the outer loop (``gains.outer_structure``) is

    * ``pd``: ``pitch = kp e_hx + kd (v_hx - v_x)``, ``roll = -(kp e_hy + kd (v_hy - v_y))`` with the
      measured velocity in the heading frame;
    * ``reference_7`` (reference [7]'s Simulink "Position Controller"): the heading-frame error is the desired
      body velocity, ``pitch = kp (e_hx + v_hx - U) - kd dU/dt``, ``roll = -(kp (e_hy + v_hy - V) - kd dV/dt)``
      with ``U, V`` the body-axis velocity (:func:`body_velocity`) and ``dU/dt, dV/dt`` its rate
      (:func:`body_acceleration`; ``params`` and ``mass_kg`` give the drag term).

    Both are limited to ``+-max_tilt_rad``. ``accel_ff`` (N, 3): world acceleration to feed forward as tilt
    (``a_h / (g + a_z)`` in the heading frame). See :func:`attitude_command_rate` for the commands' rate.
    """
    yaw = states[:, STATE.yaw]
    err = heading_frame(yaw, np.concatenate([ref[:, :2] - states[:, STATE.xy], np.zeros((sp.n, 1))], axis=1))
    lim = gains.max_tilt_rad
    kp, kd = gains.position_kp, gains.position_kd
    if gains.outer_structure == "reference_7":
        v_des = err + heading_frame(yaw, ref_rate[:, :3])
        vb = body_velocity(states)
        ab = body_acceleration(params, states, mass_kg)
        pitch = kp * (v_des[:, 0] - vb[:, 0]) - kd * ab[:, 0]
        roll = -(kp * (v_des[:, 1] - vb[:, 1]) - kd * ab[:, 1])
    else:
        verr = heading_frame(yaw, ref_rate[:, :3] - states[:, STATE.velocity])
        pitch = kp * err[:, 0] + kd * verr[:, 0]
        roll = -(kp * err[:, 1] + kd * verr[:, 1])
    if accel_ff is not None:  # tilt for a horizontal acceleration while the thrust also carries g + a_z
        lift = np.maximum(GRAVITY_M_S2 + accel_ff[:, 2], 0.5 * GRAVITY_M_S2)
        a = heading_frame(yaw, accel_ff) / lift[:, None]
        pitch, roll = pitch + a[:, 0], roll - a[:, 1]
    pitch, roll = np.clip(pitch, -lim, lim), np.clip(roll, -lim, lim)
    outer = (sp.mode == int(Mode.POSITION)) | (sp.mode == int(Mode.VELOCITY))
    return np.where(outer[:, None], np.stack([roll, pitch], axis=1), sp.attitude_rad[:, :2])


def attitude_command_rate(
    gains: ControlGains,
    params: ControlParams,
    states: np.ndarray,
    ref_rate: np.ndarray,
    ref_accel: np.ndarray,
    att_cmd: np.ndarray,
    sp: Setpoint,
    mass_kg: np.ndarray | float,
) -> np.ndarray:
    """(N, 2) rate of the outer loop's roll and pitch commands, weighted by ``command_rate_weight``.

    ``d/dt (kp e + kd (v_ref - v)) = kp (v_ref - v) + kd (a_ref - a)`` in the heading frame with the drone's
    acceleration from the small-angle model ``a_x = g pitch - D v_x / m``, ``a_y = -g roll - D v_y / m``; zero
    while the command is at the tilt limit and outside position and velocity modes.
    """
    w = gains.command_rate_weight
    if not w or gains.outer_structure != "pd":
        return np.zeros((sp.n, 2))
    drag = np.array(params.linear_drag_n_s_per_m)
    v_h = heading_frame(states[:, STATE.yaw], states[:, STATE.velocity])
    m = np.asarray(mass_kg) * np.ones(sp.n)
    a_meas = np.stack(
        [
            GRAVITY_M_S2 * states[:, STATE.pitch] - drag[0] * v_h[:, 0] / m,
            -GRAVITY_M_S2 * states[:, STATE.roll] - drag[1] * v_h[:, 1] / m,
        ],
        axis=1,
    )
    verr = heading_frame(states[:, STATE.yaw], ref_rate[:, :3] - states[:, STATE.velocity])
    aerr = heading_frame(states[:, STATE.yaw], ref_accel) - a_meas
    pitch_rate = gains.position_kp * verr[:, 0] + gains.position_kd * aerr[:, 0]
    roll_rate = -(gains.position_kp * verr[:, 1] + gains.position_kd * aerr[:, 1])
    lim = gains.max_tilt_rad
    inside = (np.abs(att_cmd) < lim - 1e-9) & (
        (sp.mode == int(Mode.POSITION)) | (sp.mode == int(Mode.VELOCITY))
    )[:, None]
    rate = w * np.stack([roll_rate, pitch_rate], axis=1)
    return np.where(inside, rate, 0.0 * rate)
