"""Crash rules, vectorised over the fleet: buildings, moving obstacles, bounds, ground impact, flips, rotor
failures and drone-drone collisions, all checked analytically on the true states (no contact solver)."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from swarm.geometry import BRUTE_FORCE_MAX
from swarm.world.camera_landmarks import Boxes
from swarm.world.state import FleetState

COLLISION_RADIUS_M = 0.3  # horizontal: half the rotor-tip width of the seed (0.6 m)
COLLISION_HALF_HEIGHT_M = 0.12  # vertical: two drones collide when their hubs are within 0.24 m in z
AIRBORNE_Z_M = 0.35
LANDED_SPEED_M_S = 0.3
CRASH_IMPACT_SPEED_M_S = 2.5
CRASH_TILT_RAD = math.radians(100.0)
#: A drone low (below AIRBORNE_Z_M) and pitched beyond this lies on its side.
CRASH_PITCH_LOW_RAD = math.radians(85.0)
ROTOR_FAILURE_GRACE_S = 0.5
#: The crash reasons in priority order (a drone takes the first that holds).
CRASH_REASONS = (
    "crash_building",
    "crash_obstacle",
    "out_of_bounds",
    "crash_ground",
    "crash_flipped",
    "rotor_failure",
)


def landed(states: FleetState) -> np.ndarray:
    """(N,) resting low and slow (the truth; the drones' own belief comes from the estimator)."""
    return (states.z < AIRBORNE_Z_M) & (states.speed < LANDED_SPEED_M_S)


def first_crash(
    states: FleetState,
    boxes: Boxes,
    world_size_m: tuple[float, float],
    ceiling_m: float,
    obstacles: np.ndarray,
    obstacle_radius_m: np.ndarray,
    rotor_failed: np.ndarray,
    rotor_failure_s: np.ndarray,
    time_s: float,
    alive: np.ndarray,
    *,
    compiled: bool = True,
) -> tuple[np.ndarray, list[str]]:
    """(crashed mask, reason per drone): each live drone's first crash reason of :data:`CRASH_REASONS` that
    holds, in one compiled pass (:func:`swarm.env.safety_kernels.crash_codes`), or with ``compiled=False`` by
    the numpy rules (the reference, held equal by ``tests/test_safety.py``)."""
    if not compiled:
        pos = states.position
        x, y, z = pos[:, 0], pos[:, 1], pos[:, 2]
        if len(obstacles):
            dist = np.linalg.norm(pos[:, None, :] - obstacles[None], axis=2)
            hit_obstacle = (dist < obstacle_radius_m + COLLISION_RADIUS_M).any(axis=1)
        else:
            hit_obstacle = np.zeros(len(pos), dtype=bool)
        sx, sy = world_size_m
        low = z < AIRBORNE_Z_M
        rpy = states.rpy
        masks = (
            boxes.inside(pos, COLLISION_RADIUS_M),
            hit_obstacle,
            (x < -1.0) | (x > sx + 1.0) | (y < -1.0) | (y > sy + 1.0) | (z > ceiling_m),
            low & (states.speed > CRASH_IMPACT_SPEED_M_S),
            (np.abs(rpy[:, 0]) > CRASH_TILT_RAD) | ((np.abs(rpy[:, 1]) > CRASH_PITCH_LOW_RAD) & low),
            rotor_failed & low & (time_s > rotor_failure_s + ROTOR_FAILURE_GRACE_S),
        )
        return first_reason(list(zip(CRASH_REASONS, masks, strict=True)), alive)
    from swarm.env.safety_kernels import crash_codes

    n = len(alive)
    codes = np.empty(n, dtype=np.int64)
    f, b = np.ascontiguousarray, boxes.columns
    crash_codes(
        f(states.position, dtype=float), f(states.rpy, dtype=float), f(states.velocity, dtype=float), b.center,
        b.half, b.height, b.cos_yaw, b.sin_yaw, float(world_size_m[0]), float(world_size_m[1]),
        float(ceiling_m), f(np.asarray(obstacles, dtype=float).reshape(-1, 3)),
        f(np.asarray(obstacle_radius_m, dtype=float).reshape(-1)), f(rotor_failed, dtype=np.bool_),
        f(rotor_failure_s, dtype=float), float(time_s), f(alive, dtype=np.bool_), COLLISION_RADIUS_M, AIRBORNE_Z_M,
        CRASH_IMPACT_SPEED_M_S, CRASH_TILT_RAD, CRASH_PITCH_LOW_RAD, ROTOR_FAILURE_GRACE_S, codes,
    )  # fmt: skip
    crashed = codes >= 0
    out = [""] * n
    for i in np.flatnonzero(crashed):
        out[i] = CRASH_REASONS[codes[i]]
    return crashed, out


def first_reason(reasons: list[tuple[str, np.ndarray]], alive: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """(crashed mask, reason per drone) for the live drones."""
    crashed = np.zeros(len(alive), dtype=bool)
    out = [""] * len(alive)
    for name, mask in reasons:
        new = mask & alive & ~crashed
        for i in np.flatnonzero(new):
            out[i] = name
        crashed |= new
    return crashed, out


def collisions(positions: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """(N,) drones within the collision cylinder of another live drone, where at least one is airborne."""
    n = len(positions)
    hit = np.zeros(n, dtype=bool)
    idx = np.flatnonzero(alive)
    if len(idx) < 2:
        return hit
    p = positions[idx]
    if (
        len(idx) <= BRUTE_FORCE_MAX
    ):  # every pair (i < j) within the cylinder's diameter, as the tree finds them
        d2 = ((p[:, None, :2] - p[None, :, :2]) ** 2).sum(axis=2)
        pairs = np.argwhere(np.triu(d2 <= (2 * COLLISION_RADIUS_M) ** 2, k=1))
    else:
        pairs = cKDTree(p[:, :2]).query_pairs(2 * COLLISION_RADIUS_M, output_type="ndarray")
    if len(pairs) == 0:
        return hit
    a, b = pairs[:, 0], pairs[:, 1]
    close = np.abs(p[a, 2] - p[b, 2]) < 2 * COLLISION_HALF_HEIGHT_M
    airborne = (p[a, 2] > AIRBORNE_Z_M) | (p[b, 2] > AIRBORNE_Z_M)
    keep = close & airborne
    hit[idx[a[keep]]] = True
    hit[idx[b[keep]]] = True
    return hit
