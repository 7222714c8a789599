"""What happens at sites: station stops (unload, load the order), deliveries and pickups, the shaping goal,
and the moving obstacles' schedule. Detection is vectorised over drones and sites; only the rare events run
per drone."""

from __future__ import annotations

import numpy as np

from swarm.env import cargo as cg
from swarm.world.state import FleetState

RULES = cg.SiteRules()


def at_sites(states: FleetState, sites_xy: np.ndarray, rules: cg.SiteRules = RULES) -> np.ndarray:
    """(N, K) within the site radius, low and slow."""
    if len(sites_xy) == 0:
        return np.zeros((len(states), 0), dtype=bool)
    d = states.xy[:, None, :] - sites_xy[None]
    near = np.hypot(d[..., 0], d[..., 1]) <= rules.site_radius_m
    ok = (states.z <= rules.site_max_height_m) & (states.speed <= rules.site_max_speed_m_s)
    return near & ok[:, None]


def station_events(
    status, states: FleetState, world, board, item_weights, *, first: bool = False
) -> list[int]:
    """Drones arriving at a station unload and load their order (the greedy default without one); returns the
    drones whose cargo changed (the env gives their physics and controller the new payload)."""
    st, stations = status, world.scenario.stations
    n = len(st.alive)
    at = at_sites(states, world.station_xy)
    here = np.where(at.any(axis=1), np.argmax(at, axis=1), -1) if at.shape[1] else np.full(n, -1)
    consider = np.ones(n, dtype=bool) if first else st.alive
    changed = []
    for i in np.flatnonzero(consider & (here >= 0) & (here != st.at_station)):
        s = stations[here[i]]
        order = st.loading_order[i]
        if order is None:
            deliveries = [(r.position_m, r.items) for r in board.open_requests() if not r.is_pickup]
            order = cg.greedy_loading_order(np.asarray(s.position_m[:2]), deliveries, item_weights,
                                            float(st.capacity_kg[i]), s.supplies)  # fmt: skip
        st.set_cargo(
            i, cg.load_at_station(order, item_weights, float(st.capacity_kg[i]), s.supplies), item_weights
        )
        changed.append(int(i))
    st.at_station = np.where(consider, here, st.at_station)
    return changed


def request_events(status, states: FleetState, board, item_weights, agents, time_s: float,
                   wall_requests: frozenset[str] = frozenset()) -> list[int]:  # fmt: skip
    """Live drones at an open request's site with what it needs serve it (in drone order); returns the drones
    whose cargo changed. ``wall_requests`` (wall-mounted boxes) are served by the facade approach instead."""
    st = status
    open_r = board.open_requests()
    if not open_r:
        return []
    at = at_sites(states, np.array([r.position_m for r in open_r], dtype=float).reshape(-1, 2))
    at &= st.alive[:, None]
    changed = []
    for i, k in zip(*np.nonzero(at)):
        r = open_r[k]
        if r.name in wall_requests:  # served on the drone's release (swarm.env.facade)
            continue
        if serve(st, int(i), r, board, item_weights, agents[i], time_s):
            changed.append(int(i))
    return changed


def serve(status, i: int, request, board, item_weights, agent: str, time_s: float) -> bool:
    """Drone ``i`` serves the open ``request`` if it carries what it needs (or has room for the pickup): its
    cargo changes, the board marks it served, the drone's counter goes up. Whether it was served."""
    st, r = status, request
    if not r.open or not cg.can_serve(st.cargo[i], r.items, item_weights, float(st.capacity_kg[i])):
        return False
    st.set_cargo(i, cg.apply_request(st.cargo[i], r.items), item_weights)
    board.serve(r.name, agent, time_s)
    if r.is_pickup:
        st.pickups[i] += 1
    else:
        st.deliveries[i] += 1
    return True


class GoalProgress:
    """Metres each drone came horizontally closer to its current goal in a step (reward shaping).

    The goal is the nearest open request the drone can serve now, else the nearest station. A step in which
    the goal changes (a request served, cargo loaded) or the drone is dead gives 0.
    """

    def __init__(self, n: int) -> None:
        self.goal = np.full(n, -1)
        self.dist = np.full(n, np.nan)
        self._ids: dict[tuple[str, str], int] = {}  # one integer per goal ever seen

    def update(self, status, states: FleetState, board, world) -> np.ndarray:
        from swarm.env.observations import OpenRequests, servable

        open_r = board.open_requests()
        req = OpenRequests.from_board(open_r, world.items, world.item_weights_kg)
        can = servable(status.cargo_counts, status.capacity_kg, req, world.item_weights_kg)
        keys = [("r", r.name) for r in open_r] + [("s", s.name) for s in world.scenario.stations]
        ids = np.array([self._ids.setdefault(k, len(self._ids)) for k in keys], dtype=int)
        xy = states.xy
        d_req = np.hypot(*(req.position_m.reshape(-1, 2)[None] - xy[:, None]).transpose(2, 0, 1))
        d_req = np.where(can, d_req, np.inf)
        d_st = np.hypot(*(world.station_xy.reshape(-1, 2)[None] - xy[:, None]).transpose(2, 0, 1))
        has_req = np.isfinite(d_req).any(axis=1)
        d = np.concatenate([d_req, np.where(has_req[:, None], np.inf, d_st)], axis=1)  # stations only without
        n = len(xy)
        k = np.argmin(d, axis=1) if d.shape[1] else np.zeros(n, dtype=int)
        dist = d[np.arange(n), k] if d.shape[1] else np.full(n, np.inf)
        valid = status.alive & np.isfinite(dist)
        goal = np.where(valid, ids[k] if len(ids) else -1, -1)
        out = np.where(valid & (goal == self.goal), self.dist - dist, 0.0)
        self.goal, self.dist = goal, np.where(valid, dist, np.nan)
        return np.nan_to_num(out)


def moving_obstacles(scenario, time_s: float) -> list[tuple[np.ndarray, float]]:
    """(position, radius) of each moving obstacle at ``time_s``: back and forth on its segment."""
    out = []
    for m in scenario.moving_obstacles:
        a, b = np.asarray(m.start_m, dtype=float), np.asarray(m.end_m, dtype=float)
        length = float(np.linalg.norm(b - a))
        if length == 0.0:
            out.append((a, m.radius_m))
            continue
        phase = (time_s * m.speed_m_s / length) % 2.0
        frac = phase if phase <= 1.0 else 2.0 - phase
        out.append((a + frac * (b - a), m.radius_m))
    return out


def obstacle_arrays(scenario, time_s: float, lookahead_s: float = 0.1):
    """The moving obstacles at ``time_s`` as arrays: (M, 3) positions, (M,) radii, (M, 3) velocities (the
    scheduled motion differenced over ``lookahead_s``)."""
    now, soon = moving_obstacles(scenario, time_s), moving_obstacles(scenario, time_s + lookahead_s)
    pos = np.array([p for p, _ in now], dtype=float).reshape(-1, 3)
    rad = np.array([r for _, r in now], dtype=float)
    vel = (np.array([p for p, _ in soon], dtype=float).reshape(-1, 3) - pos) / lookahead_s
    return pos, rad, vel


__all__ = [
    "GoalProgress",
    "at_sites",
    "moving_obstacles",
    "obstacle_arrays",
    "request_events",
    "station_events",
]
