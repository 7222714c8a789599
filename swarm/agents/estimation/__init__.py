"""State estimation on each drone: the batched error-state Kalman filter INS and its rotation helpers.

Modules: :mod:`~swarm.agents.estimation.ins` (configuration, state, predict, updates, NEES) and
:mod:`~swarm.agents.estimation.rotations` (batched quaternions and SO(3)). Only numpy is imported.
"""

from swarm.agents.estimation.ins import (
    DIM,
    Innovation,
    InsConfig,
    InsState,
    body_rates,
    euler_rpy,
    ins_init,
    ins_predict,
    kalman_update,
    nees,
    std,
    update_baro_altitude,
    update_landmark_bearings,
    update_mag_heading,
    update_position,
    update_velocity,
    update_yaw,
)

__all__ = [
    "DIM",
    "Innovation",
    "InsConfig",
    "InsState",
    "body_rates",
    "euler_rpy",
    "ins_init",
    "ins_predict",
    "kalman_update",
    "nees",
    "std",
    "update_baro_altitude",
    "update_landmark_bearings",
    "update_mag_heading",
    "update_position",
    "update_velocity",
    "update_yaw",
]
