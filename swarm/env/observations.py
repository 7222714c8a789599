"""Observation building for the whole fleet at once (layout: :class:`swarm.env.spaces.ObservationLayout`).

Every field comes from what a drone knows: its navigation solution and sensors (:class:`NavView`), its own
battery and cargo, the request board, and what the other drones broadcast (their own estimates). Neighbours
and moving obstacles are found with a k-d tree (every pair for a small fleet), requests by a distance sort: no
per-drone Python loop. :func:`build_observations` builds them in one compiled pass (a neighbour grid instead of
the tree), or with ``compiled=False`` in numpy, the reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from swarm.geometry import BRUTE_FORCE_MAX


@dataclass(frozen=True)
class NavView:
    """What each drone believes about itself (all (N, ...) arrays).

    Attributes:
        pose: (N, 3) estimated x, y, yaw.
        pose_std: (N, 3) their standard deviations.
        altitude_m: (N,) estimated height.
        velocity_m_s: (N, 3) estimated world velocity.
        roll_pitch: (N, 2) estimated roll and pitch.
        gyro: (N, 3) last gyroscope sample (body, rad/s).
        accel: (N, 3) last accelerometer sample (body, m/s^2).
        landed: (N,) the drone believes it rests on the ground.
    """

    pose: np.ndarray
    pose_std: np.ndarray
    altitude_m: np.ndarray
    velocity_m_s: np.ndarray
    roll_pitch: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    landed: np.ndarray


@dataclass(frozen=True)
class OpenRequests:
    """The open requests as arrays: position (R, 2), items (R, I) (+ deliver, - pick up), weights (R,)."""

    position_m: np.ndarray
    items: np.ndarray
    deliver_kg: np.ndarray
    pickup_kg: np.ndarray

    @classmethod
    def from_board(cls, requests, items: tuple[str, ...], weights: np.ndarray) -> OpenRequests:
        r = len(requests)
        pos = np.array([q.position_m for q in requests], dtype=float).reshape(r, 2)
        it = np.array([[q.items.get(k, 0) for k in items] for q in requests], dtype=float).reshape(
            r, len(items)
        )
        return cls(pos, it, np.clip(it, 0, None) @ weights, np.clip(-it, 0, None) @ weights)


def servable(cargo_counts: np.ndarray, capacity_kg: np.ndarray, req: OpenRequests, weights: np.ndarray):
    """(N, R) whether each drone can complete each request now (the deliveries aboard, the pickups fit)."""
    need = np.clip(req.items, 0, None)
    has = (cargo_counts[:, None, :] >= need[None] - 1e-9).all(axis=2)
    after = (cargo_counts[:, None, :] - req.items[None]) @ weights
    return has & (after <= capacity_kg[:, None] + 1e-9)


def build_observations(
    layout,
    nav: NavView,
    soc: np.ndarray,
    load_fraction: np.ndarray,
    cargo_counts: np.ndarray,
    can_serve: np.ndarray,
    req: OpenRequests,
    station_xy: np.ndarray,
    broadcast_position: np.ndarray,
    broadcast_velocity: np.ndarray,
    alive: np.ndarray,
    obstacles: np.ndarray,
    obstacle_velocity: np.ndarray,
    time_fraction: float,
    communication_radius_m: float,
    detector_range_m: float,
    *,
    compiled: bool = True,
) -> np.ndarray:
    """(N, layout.size) float32 observations of every drone: one compiled pass
    (:func:`swarm.env.observation_kernels.fleet_vectors`), or with ``compiled=False`` numpy (the reference it is
    held equal to by ``tests/test_observations.py``)."""
    if compiled:
        return _compiled_observations(
            layout, nav, soc, load_fraction, cargo_counts, can_serve, req, station_xy, broadcast_position,
            broadcast_velocity, alive, obstacles, obstacle_velocity, time_fraction, communication_radius_m,
            detector_range_m,
        )  # fmt: skip
    n = len(soc)
    x, y, yaw = nav.pose[:, 0], nav.pose[:, 1], nav.pose[:, 2]
    c, s = np.cos(yaw), np.sin(yaw)
    v = nav.velocity_m_s
    vb = np.column_stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], v[:, 2]])
    if len(station_xy):
        d = station_xy[None] - nav.pose[:, None, :2]
        k = np.argmin(np.hypot(d[..., 0], d[..., 1]), axis=1)
        sd = d[np.arange(n), k]
    else:
        sd = np.zeros((n, 2))
    own = np.column_stack(
        [x, y, yaw, np.nan_to_num(nav.pose_std, nan=0.0), nav.altitude_m, vb, nav.roll_pitch, nav.gyro, nav.accel,
         soc, load_fraction, np.full(n, time_fraction), sd, nav.landed.astype(float)]
    )  # fmt: skip
    # requests: nearest first
    m = layout.max_requests
    reqs = np.zeros((n, m, len(layout.REQUEST)))
    r = len(req.position_m)
    if r and m:
        rel = req.position_m[None] - nav.pose[:, None, :2]  # (N, R, 2)
        order = np.argsort(np.hypot(rel[..., 0], rel[..., 1]), axis=1, kind="stable")[:, :m]
        rows = np.arange(n)[:, None]
        kk = order.shape[1]
        reqs[:, :kk, 0:2] = rel[rows, order]
        reqs[:, :kk, 2] = req.deliver_kg[order]
        reqs[:, :kk, 3] = req.pickup_kg[order]
        reqs[:, :kk, 4] = can_serve[rows, order]
        reqs[:, :kk, 5] = 1.0
    nbrs = neighbours(
        layout.max_neighbors, np.column_stack([x, y, nav.altitude_m]), broadcast_position, broadcast_velocity,
        alive, obstacles, obstacle_velocity, communication_radius_m, detector_range_m,
    )  # fmt: skip
    return np.concatenate([own, cargo_counts, reqs.reshape(n, -1), nbrs.reshape(n, -1)], axis=1).astype(
        np.float32
    )


def _compiled_observations(layout, nav, soc, load_fraction, cargo_counts, can_serve, req, station_xy,
                           broadcast_position, broadcast_velocity, alive, obstacles, obstacle_velocity, time_fraction,
                           communication_radius_m, detector_range_m) -> np.ndarray:  # fmt: skip
    from swarm.env.observation_kernels import fleet_vectors

    def f(a, shape):
        return np.ascontiguousarray(np.asarray(a, dtype=float).reshape(shape))

    def b(a, shape):
        return np.ascontiguousarray(np.asarray(a, dtype=np.bool_).reshape(shape))

    n, r = len(soc), len(req.position_m)
    out = np.empty((n, layout.size), dtype=np.float32)
    fleet_vectors(
        f(nav.pose, (n, 3)), f(nav.pose_std, (n, 3)), f(nav.altitude_m, (n,)), f(nav.velocity_m_s, (n, 3)),
        f(nav.roll_pitch, (n, 2)), f(nav.gyro, (n, 3)), f(nav.accel, (n, 3)), b(nav.landed, (n,)), f(soc, (n,)),
        f(load_fraction, (n,)), f(cargo_counts, (n, -1)), b(can_serve, (n, r)), f(req.position_m, (r, 2)),
        f(req.deliver_kg, (r,)), f(req.pickup_kg, (r,)), f(station_xy, (-1, 2)), f(broadcast_position, (n, 3)),
        f(broadcast_velocity, (n, 3)), b(alive, (n,)), f(obstacles, (-1, 3)), f(obstacle_velocity, (-1, 3)),
        float(time_fraction), float(communication_radius_m), float(detector_range_m), int(layout.max_requests),
        int(layout.max_neighbors), out,
    )  # fmt: skip
    return out


def fleet_observations(layout, status, nav: NavView, board, world, broadcast_position, broadcast_velocity,
                       time_s: float, compiled: bool = True) -> np.ndarray:  # fmt: skip
    """(N, layout.size) observations of the fleet from its book-keeping (``FleetStatus``), each drone's own
    navigation view, the request board, the world and what the drones broadcast (see :func:`build_observations`)."""
    from swarm.env.sites import obstacle_arrays

    sc, st, weights = world.scenario, status, world.item_weights_kg
    req = OpenRequests.from_board(board.open_requests(), world.items, weights)
    can = servable(st.cargo_counts, st.capacity_kg, req, weights)
    p_now, _, v_now = obstacle_arrays(sc, time_s)
    return build_observations(
        layout, nav, st.soc, st.cargo_kg / np.maximum(st.capacity_kg, 1e-9), st.cargo_counts, can, req,
        world.station_xy, broadcast_position, broadcast_velocity, st.alive, p_now, v_now,
        time_s / sc.max_duration_s, sc.sensors.communication_radius_m, sc.sensors.detector_range_m,
        compiled=compiled,
    )  # fmt: skip


def neighbours(
    k: int,
    me: np.ndarray,
    where: np.ndarray,
    velocity: np.ndarray,
    alive: np.ndarray,
    obstacles: np.ndarray,
    obstacle_velocity: np.ndarray,
    radius_m: float,
    sense_m: float,
) -> np.ndarray:
    """(N, k, 6) nearest broadcasting drones within ``radius_m`` and obstacles within ``sense_m``.

    Rows: relative position (3), velocity x, y, valid; nearest first, drones and obstacles together.
    """
    n = len(me)
    out = np.zeros((n, k, 6))
    if k == 0:
        return out
    cand_d = np.full((n, 0), np.inf)
    cand_rel = np.zeros((n, 0, 3))
    cand_vel = np.zeros((n, 0, 2))
    live = np.flatnonzero(alive)
    if 0 < len(live) <= BRUTE_FORCE_MAX:  # every pair: cheaper than a tree for a small fleet, the same result
        cand_rel = where[live][None, :, :] - me[:, None, :]
        dist = np.sqrt((cand_rel**2).sum(axis=2))
        ok = (dist < radius_m) & (live[None, :] != np.arange(n)[:, None])
        cand_d = np.where(ok, dist, np.inf)
        cand_vel = velocity[live][None, :, :2] + np.zeros((n, 1, 1))
    elif len(live):
        tree = cKDTree(where[live])
        kq = min(k + 1, len(live))
        dist, j = tree.query(me, k=kq, distance_upper_bound=radius_m)
        dist, j = dist.reshape(n, kq), j.reshape(n, kq)
        ok = np.isfinite(dist)
        jj = np.where(ok, j, 0)
        other = live[jj]
        ok &= other != np.arange(n)[:, None]
        cand_d = np.where(ok, dist, np.inf)
        cand_rel = where[other] - me[:, None, :]
        cand_vel = velocity[other][..., :2]
    if len(obstacles):
        rel_o = obstacles[None] - me[:, None, :]
        d_o = np.linalg.norm(rel_o, axis=2)
        d_o = np.where(d_o <= sense_m, d_o, np.inf)
        cand_d = np.concatenate([cand_d, d_o], axis=1)
        cand_rel = np.concatenate([cand_rel, rel_o], axis=1)
        cand_vel = np.concatenate(
            [cand_vel, np.broadcast_to(obstacle_velocity[None, :, :2], (n, len(obstacles), 2))], axis=1
        )
    if cand_d.shape[1] == 0:
        return out
    order = np.argsort(cand_d, axis=1, kind="stable")[:, :k]
    rows = np.arange(n)[:, None]
    d = cand_d[rows, order]
    valid = np.isfinite(d)
    kk = order.shape[1]
    out[:, :kk, 0:3] = np.where(valid[..., None], cand_rel[rows, order], 0.0)
    out[:, :kk, 3:5] = np.where(valid[..., None], cand_vel[rows, order], 0.0)
    out[:, :kk, 5] = valid
    return out
