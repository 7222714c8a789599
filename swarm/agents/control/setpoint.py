"""Setpoints of N drones (:class:`Setpoint`, one :class:`Mode` per drone) and their flat vector layout."""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass

import numpy as np

from swarm.errors import SwarmInputError


class Mode(enum.IntEnum):
    """Setpoint mode of one drone."""

    POSITION = 0
    VELOCITY = 1
    ATTITUDE_THRUST = 2
    ATTITUDE_ALTITUDE = 3
    ROTOR_SPEEDS = 4


#: Layout of one drone's setpoint in the flat vector of :meth:`Setpoint.to_vector`.
SETPOINT_FIELDS = (
    ("mode", 1),
    ("body_frame", 1),
    ("position_m", 3),
    ("yaw_rad", 1),
    ("velocity_m_s", 3),
    ("yaw_rate_rad_s", 1),
    ("attitude_rad", 3),
    ("thrust_n", 1),
    ("rotor_speed_rad_s", 4),
)
SETPOINT_SIZE = sum(n for _, n in SETPOINT_FIELDS)


@dataclass(frozen=True)
class Setpoint:
    """Setpoints of N drones: a mode per drone plus the arrays every mode reads from.

    Attributes:
        mode: (N,) :class:`Mode` values.
        body_frame: (N,) velocity mode: the velocity is in the body heading frame (x forward, y left).
        position_m: (N, 3) waypoint (position mode) and altitude (``[:, 2]``, attitude-altitude mode).
        yaw_rad: (N,) heading (position and velocity modes' initial yaw comes from the reference).
        velocity_m_s: (N, 3) velocity setpoint (velocity mode; also a feed-forward in position mode).
        yaw_rate_rad_s: (N,) velocity mode.
        attitude_rad: (N, 3) roll, pitch, yaw (attitude modes).
        thrust_n: (N,) collective thrust (attitude-thrust mode).
        rotor_speed_rad_s: (N, 4) raw rotor speed commands (rotor mode).
    """

    mode: np.ndarray
    body_frame: np.ndarray
    position_m: np.ndarray
    yaw_rad: np.ndarray
    velocity_m_s: np.ndarray
    yaw_rate_rad_s: np.ndarray
    attitude_rad: np.ndarray
    thrust_n: np.ndarray
    rotor_speed_rad_s: np.ndarray

    @property
    def n(self) -> int:
        return int(np.shape(self.mode)[0])

    @classmethod
    def empty(cls, n: int) -> Setpoint:
        return cls(
            mode=np.zeros(n, dtype=int),
            body_frame=np.zeros(n, dtype=bool),
            position_m=np.zeros((n, 3)),
            yaw_rad=np.zeros(n),
            velocity_m_s=np.zeros((n, 3)),
            yaw_rate_rad_s=np.zeros(n),
            attitude_rad=np.zeros((n, 3)),
            thrust_n=np.zeros(n),
            rotor_speed_rad_s=np.zeros((n, 4)),
        )

    @classmethod
    def position(cls, position_m: np.ndarray, yaw_rad: np.ndarray | float = 0.0) -> Setpoint:
        """Waypoints (N, 3) with headings."""
        p = np.atleast_2d(np.asarray(position_m, dtype=float))
        base = cls.empty(p.shape[0])
        return dataclasses.replace(
            base, position_m=p, yaw_rad=np.broadcast_to(yaw_rad, (p.shape[0],)).astype(float)
        )

    @classmethod
    def velocity(
        cls, velocity_m_s: np.ndarray, yaw_rate_rad_s: np.ndarray | float = 0.0, *, body_frame: bool = False
    ) -> Setpoint:
        v = np.atleast_2d(np.asarray(velocity_m_s, dtype=float))
        n = v.shape[0]
        return dataclasses.replace(
            cls.empty(n),
            mode=np.full(n, int(Mode.VELOCITY)),
            body_frame=np.full(n, bool(body_frame)),
            velocity_m_s=v,
            yaw_rate_rad_s=np.broadcast_to(yaw_rate_rad_s, (n,)).astype(float),
        )

    @classmethod
    def attitude(cls, attitude_rad: np.ndarray, *, thrust_n=None, altitude_m=None) -> Setpoint:
        """Attitude (N, 3) with a collective thrust (N,) or an altitude to hold (N,), exactly one of them."""
        att = np.atleast_2d(np.asarray(attitude_rad, dtype=float))
        n = att.shape[0]
        if (thrust_n is None) == (altitude_m is None):
            raise SwarmInputError("setpoint", "give exactly one of thrust_n and altitude_m", None)
        base = dataclasses.replace(cls.empty(n), attitude_rad=att)
        if thrust_n is not None:
            return dataclasses.replace(
                base,
                mode=np.full(n, int(Mode.ATTITUDE_THRUST)),
                thrust_n=np.broadcast_to(thrust_n, (n,)) * 1.0,
            )
        pos = np.zeros((n, 3))
        pos[:, 2] = altitude_m
        return dataclasses.replace(base, mode=np.full(n, int(Mode.ATTITUDE_ALTITUDE)), position_m=pos)

    @classmethod
    def rotor_speeds(cls, rotor_speed_rad_s: np.ndarray) -> Setpoint:
        w = np.atleast_2d(np.asarray(rotor_speed_rad_s, dtype=float))
        return dataclasses.replace(
            cls.empty(w.shape[0]), mode=np.full(w.shape[0], int(Mode.ROTOR_SPEEDS)), rotor_speed_rad_s=w
        )

    def to_vector(self) -> np.ndarray:
        """Flat (N * SETPOINT_SIZE,) vector, drone-major (the Drake input port's layout)."""
        parts = [
            np.asarray(getattr(self, name), dtype=float).reshape(self.n, size)
            for name, size in SETPOINT_FIELDS
        ]
        return np.concatenate(parts, axis=1).reshape(-1)

    @classmethod
    def from_vector(cls, vector: np.ndarray, n: int) -> Setpoint:
        rows = np.asarray(vector, dtype=float).reshape(n, SETPOINT_SIZE)
        out, k = {}, 0
        for name, size in SETPOINT_FIELDS:
            block = rows[:, k : k + size]
            out[name] = block[:, 0] if size == 1 else block
            k += size
        out["mode"] = np.rint(out["mode"]).astype(int)
        out["body_frame"] = out["body_frame"] > 0.5
        return cls(**out)

    def validate(self, n: int | None = None) -> None:
        """Raise :class:`SwarmInputError` for unknown modes or non-finite values."""
        if n is not None and self.n != n:
            raise SwarmInputError(
                "setpoint", f"{self.n} drones given, controller has {n}", "give one per drone"
            )
        bad = ~np.isin(self.mode, [int(m) for m in Mode])
        if np.any(bad):
            raise SwarmInputError(
                f"setpoint.mode[{int(np.argmax(bad))}]", "unknown mode", "use swarm.agents.control.Mode"
            )
        for name, _ in SETPOINT_FIELDS:
            if not np.all(np.isfinite(np.asarray(getattr(self, name), dtype=float))):
                raise SwarmInputError(f"setpoint.{name}", "not finite", "give finite numbers")
