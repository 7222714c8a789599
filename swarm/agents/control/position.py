"""The outer position loop: roll and pitch commands from the position and velocity errors."""

from __future__ import annotations

import numpy as np

from swarm.agents.control.gains import ControlGains
from swarm.agents.control.params import ControlParams
from swarm.agents.control.setpoint import Mode, Setpoint
from swarm.world.airframe import GRAVITY_M_S2
from swarm.world.rigid_body import VEL


def heading_frame(yaw: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """World x-y of (N, 3) vectors rotated into the heading frame (N, 2)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * vec[:, 0] + s * vec[:, 1], -s * vec[:, 0] + c * vec[:, 1]], axis=1)


def attitude_command(
    gains: ControlGains,
    states: np.ndarray,
    ref: np.ndarray,
    ref_rate: np.ndarray,
    sp: Setpoint,
    accel_ff: np.ndarray | None = None,
) -> np.ndarray:
    """(N, 2) roll and pitch commands: the outer PD loop (position/velocity modes) or the setpoint.

    ``accel_ff`` (N, 3): world acceleration to feed forward as tilt (``a_h / (g + a_z)`` in the heading frame).
    See :func:`attitude_command_rate` for the commands' rate.
    """
    err = heading_frame(
        states[:, 5], np.concatenate([ref[:, :2] - states[:, 0:2], np.zeros((sp.n, 1))], axis=1)
    )
    verr = heading_frame(states[:, 5], ref_rate[:, :3] - states[:, VEL])
    lim = gains.max_tilt_rad
    pitch = gains.position_kp * err[:, 0] + gains.position_kd * verr[:, 0]
    roll = -(gains.position_kp * err[:, 1] + gains.position_kd * verr[:, 1])
    if accel_ff is not None:  # tilt for a horizontal acceleration while the thrust also carries g + a_z
        lift = np.maximum(GRAVITY_M_S2 + accel_ff[:, 2], 0.5 * GRAVITY_M_S2)
        a = heading_frame(states[:, 5], accel_ff) / lift[:, None]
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
    if not w:
        return np.zeros((sp.n, 2))
    drag = np.array(params.linear_drag_n_s_per_m)
    v_h = heading_frame(states[:, 5], states[:, VEL])
    m = np.asarray(mass_kg) * np.ones(sp.n)
    a_meas = np.stack(
        [
            GRAVITY_M_S2 * states[:, 4] - drag[0] * v_h[:, 0] / m,
            -GRAVITY_M_S2 * states[:, 3] - drag[1] * v_h[:, 1] / m,
        ],
        axis=1,
    )
    verr = heading_frame(states[:, 5], ref_rate[:, :3] - states[:, VEL])
    aerr = heading_frame(states[:, 5], ref_accel) - a_meas
    pitch_rate = gains.position_kp * verr[:, 0] + gains.position_kd * aerr[:, 0]
    roll_rate = -(gains.position_kp * verr[:, 1] + gains.position_kd * aerr[:, 1])
    lim = gains.max_tilt_rad
    inside = (np.abs(att_cmd) < lim - 1e-9) & (
        (sp.mode == int(Mode.POSITION)) | (sp.mode == int(Mode.VELOCITY))
    )[:, None]
    rate = w * np.stack([roll_rate, pitch_rate], axis=1)
    return np.where(inside, rate, 0.0 * rate)
