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


def station_events(env, states: FleetState, *, first: bool = False) -> None:
    """Drones arriving at a station unload and load their order (the greedy default without one)."""
    st, sc = env.status, env.scenario
    at = at_sites(states, env.world.station_xy)
    here = np.where(at.any(axis=1), np.argmax(at, axis=1), -1) if at.shape[1] else np.full(env.n, -1)
    consider = np.ones(env.n, dtype=bool) if first else st.alive
    for i in np.flatnonzero(consider & (here >= 0) & (here != st.at_station)):
        s = sc.stations[here[i]]
        order = st.loading_order[i]
        if order is None:
            deliveries = [(r.position_m, r.items) for r in env.board.open_requests() if not r.is_pickup]
            order = cg.greedy_loading_order(np.asarray(s.position_m[:2]), deliveries, env.item_weights,
                                            float(st.capacity_kg[i]), s.supplies)  # fmt: skip
        cargo = cg.load_at_station(order, env.item_weights, float(st.capacity_kg[i]), s.supplies)
        st.set_cargo(i, cargo, env.item_weights)
        env._set_payload(i)
    st.at_station = np.where(consider, here, st.at_station)


def request_events(env, states: FleetState) -> None:
    """Live drones at an open request's site with what it needs serve it (in drone order)."""
    st = env.status
    open_r = env.board.open_requests()
    if not open_r:
        return
    at = at_sites(states, np.array([r.position_m for r in open_r], dtype=float).reshape(-1, 2))
    at &= st.alive[:, None]
    for i, k in zip(*np.nonzero(at)):
        r = open_r[k]
        if r.name in env.facade.wall_requests:  # served on the drone's release (swarm.env.facade)
            continue
        if not r.open or not cg.can_serve(st.cargo[i], r.items, env.item_weights, float(st.capacity_kg[i])):
            continue
        st.set_cargo(i, cg.apply_request(st.cargo[i], r.items), env.item_weights)
        env.board.serve(r.name, env.possible_agents[i], env.time_s)
        if r.is_pickup:
            st.pickups[i] += 1
        else:
            st.deliveries[i] += 1
        env._set_payload(i)


class GoalProgress:
    """Metres each drone came horizontally closer to its current goal in a step (reward shaping).

    The goal is the nearest open request the drone can serve now, else the nearest station. A step in which
    the goal changes (a request served, cargo loaded) or the drone is dead gives 0.
    """

    def __init__(self, n: int) -> None:
        self.goal = np.full(n, -1)
        self.dist = np.full(n, np.nan)

    def update(self, env, states: FleetState) -> np.ndarray:
        from swarm.env.observations import OpenRequests, servable

        st = env.status
        open_r = env.board.open_requests()
        req = OpenRequests.from_board(open_r, env.items, env.world.item_weights_kg)
        can = servable(st.cargo_counts, st.capacity_kg, req, env.world.item_weights_kg)
        xy = states.xy
        d_req = (
            np.hypot(*(req.position_m[None] - xy[:, None]).transpose(2, 0, 1))
            if len(open_r)
            else np.zeros((env.n, 0))
        )
        d_req = np.where(can, d_req, np.inf)
        d_st = np.hypot(*(env.world.station_xy[None] - xy[:, None]).transpose(2, 0, 1))
        ids = np.array(
            [hash(("r", r.name)) for r in open_r] + [hash(("s", s.name)) for s in env.scenario.stations]
        )
        has_req = np.isfinite(d_req).any(axis=1) if d_req.shape[1] else np.zeros(env.n, dtype=bool)
        k_req = np.argmin(d_req, axis=1) if d_req.shape[1] else np.zeros(env.n, dtype=int)
        k_st = np.argmin(d_st, axis=1) if d_st.shape[1] else np.zeros(env.n, dtype=int)
        rows = np.arange(env.n)
        if d_st.shape[1]:
            goal = np.where(has_req, ids[k_req] if len(open_r) else 0, ids[len(open_r) + k_st])
            dist = np.where(has_req, d_req[rows, k_req] if len(open_r) else 0.0, d_st[rows, k_st])
        else:
            goal = np.where(has_req, ids[k_req] if len(open_r) else 0, -1)
            dist = np.where(has_req, d_req[rows, k_req] if len(open_r) else np.nan, np.nan)
        valid = st.alive & (has_req | (d_st.shape[1] > 0))
        out = np.where(valid & (goal == self.goal), self.dist - dist, 0.0)
        self.goal = np.where(valid, goal, -1)
        self.dist = np.where(valid, dist, np.nan)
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


__all__ = ["GoalProgress", "at_sites", "moving_obstacles", "request_events", "station_events"]
