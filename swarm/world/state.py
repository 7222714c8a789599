"""The fleet's state layout, named: one place says where each quantity sits in the (N, 12) state array.

In the spirit of Drake's ``NamedView``: code reads ``FleetState(states).velocity`` or ``STATE.velocity``
(a slice) instead of ``states[:, 6:9]``. The layout is the one every physics path returns and the controller
reads: body-origin position (world, m), ZYX roll-pitch-yaw (rad; ``R = Rz(yaw) Ry(pitch) Rx(roll)``),
body-origin velocity (world, m/s), body angular rates (body axes, rad/s).
"""

from __future__ import annotations

import numpy as np


class StateLayout:
    """Slices and indices of the per-drone state vector, by name (constants)."""

    position = slice(0, 3)
    xy = slice(0, 2)
    x, y, z = 0, 1, 2
    rpy = slice(3, 6)
    roll_pitch = slice(3, 5)
    roll, pitch, yaw = 3, 4, 5
    velocity = slice(6, 9)
    velocity_xy = slice(6, 8)
    vz = 8
    body_rates = slice(9, 12)
    size = 12

    def names(self) -> tuple[str, ...]:
        return ("x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad", "vx_m_s", "vy_m_s", "vz_m_s",
                "p_rad_s", "q_rad_s", "r_rad_s")  # fmt: skip


#: The one state layout.
STATE = StateLayout()


class FleetState:
    """A named view of an (N, 12) state array (no copy: writes go to the array)."""

    __slots__ = ("array",)

    def __init__(self, array: np.ndarray) -> None:
        a = np.asarray(array)
        if a.ndim != 2 or a.shape[1] != STATE.size:
            raise ValueError(f"states: expected shape (N, {STATE.size}), got {a.shape}")
        self.array = a

    def __len__(self) -> int:
        return self.array.shape[0]

    position = property(lambda self: self.array[:, STATE.position])
    xy = property(lambda self: self.array[:, STATE.xy])
    z = property(lambda self: self.array[:, STATE.z])
    rpy = property(lambda self: self.array[:, STATE.rpy])
    roll_pitch = property(lambda self: self.array[:, STATE.roll_pitch])
    yaw = property(lambda self: self.array[:, STATE.yaw])
    velocity = property(lambda self: self.array[:, STATE.velocity])
    body_rates = property(lambda self: self.array[:, STATE.body_rates])

    @property
    def speed(self) -> np.ndarray:
        return np.linalg.norm(self.array[:, STATE.velocity], axis=1)

    @property
    def pose2d(self) -> np.ndarray:
        """(N, 3) planar pose x, y, yaw."""
        return self.array[:, [STATE.x, STATE.y, STATE.yaw]]

    @classmethod
    def zeros(cls, n: int) -> FleetState:
        return cls(np.zeros((n, STATE.size)))
