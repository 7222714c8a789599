"""What the drones broadcast to the ground station: each drone's own estimates and reports, and the board.

The ground station (:mod:`swarm.pilots`) sees only this and the observations, never the env's internals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RequestReport:
    """A request as the board shows it."""

    name: str
    position_m: np.ndarray  # (2,)
    items: dict[str, int]  # + deliver, - pick up
    arrival_s: float
    open: bool

    @property
    def is_pickup(self) -> bool:
        return any(n < 0 for n in self.items.values())


@dataclass(frozen=True)
class FleetBroadcast:
    """One instant's reports of every drone (arrays over ``agents``) and the visible requests.

    Attributes:
        time_s: Mission time.
        agents: Every drone's name (``possible_agents`` order).
        active: (N,) the drone is still in the episode.
        position_m: (N, 3) estimated position (navigation solution).
        yaw_rad: (N,) estimated heading.
        velocity_m_s: (N, 3) estimated world velocity.
        soc: (N,) battery state of charge (the battery monitor).
        cargo: Items aboard per drone.
        capacity_kg: (N,) payload capacity.
        alive: (N,) the drone reports it is flying its mission.
        at_station: Name of the station each drone is at ("" if none).
        max_range_m: (N,) range on a full battery.
        requests: The requests the board shows (arrived), open or served.
        obstacles: (position, radius) of the moving obstacles the ground station tracks, now.
        obstacles_soon: The same 0.1 s later (their motion is scheduled).
    """

    time_s: float
    agents: tuple[str, ...]
    active: np.ndarray
    position_m: np.ndarray
    yaw_rad: np.ndarray
    velocity_m_s: np.ndarray
    soc: np.ndarray
    cargo: tuple[dict[str, int], ...]
    capacity_kg: np.ndarray
    alive: np.ndarray
    at_station: tuple[str, ...]
    max_range_m: np.ndarray
    requests: tuple[RequestReport, ...]
    obstacles: tuple[tuple[np.ndarray, float], ...] = ()
    obstacles_soon: tuple[tuple[np.ndarray, float], ...] = ()

    @classmethod
    def publish(cls, time_s: float, agents, active, position_m, yaw_rad, velocity_m_s, status, station_names,
                max_range_m, requests, obstacles, obstacles_soon) -> FleetBroadcast:  # fmt: skip
        """A broadcast holding copies (the env's arrays move on): ``status`` is the env's ``FleetStatus``,
        ``requests`` the board's visible requests, ``obstacles``/``obstacles_soon`` (position, radius) pairs."""
        copy = lambda obs: tuple((np.array(p, dtype=float), float(r)) for p, r in obs)  # noqa: E731
        return cls(
            time_s=float(time_s), agents=tuple(agents), active=np.asarray(active, dtype=bool).copy(),
            position_m=np.array(position_m, dtype=float), yaw_rad=np.array(yaw_rad, dtype=float),
            velocity_m_s=np.array(velocity_m_s, dtype=float), soc=status.soc.copy(),
            cargo=tuple(dict(c) for c in status.cargo), capacity_kg=status.capacity_kg.copy(),
            alive=status.alive.copy(),
            at_station=tuple(station_names[k] if k >= 0 else "" for k in status.at_station),
            max_range_m=np.array(max_range_m, dtype=float),
            requests=tuple(RequestReport(r.name, np.asarray(r.position_m, float).copy(), dict(r.items), r.arrival_s,
                                         r.open) for r in requests),
            obstacles=copy(obstacles), obstacles_soon=copy(obstacles_soon),
        )  # fmt: skip

    def request(self, name: str) -> RequestReport:
        for r in self.requests:
            if r.name == name:
                return r
        raise KeyError(name)

    def open_requests(self) -> list[RequestReport]:
        return [r for r in self.requests if r.open]
