"""Paths through the city: a visibility graph around inflated building footprints.

Pure functions. A planned route (a list of sites) becomes a list of 3-D waypoints at a cruise altitude that
never crosses a building footprint grown by a safety margin. The graph's nodes are the grown footprints'
corners; edges join mutually visible nodes; shortest paths use Dijkstra.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Footprint:
    """A rectangle (x, y) rotated by ``yaw_rad`` about its centre."""

    center: tuple[float, float]
    half_size: tuple[float, float]
    yaw_rad: float = 0.0

    def corners(self, margin: float = 0.0) -> np.ndarray:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        hx, hy = self.half_size[0] + margin, self.half_size[1] + margin
        local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        rot = np.array([[c, -s], [s, c]])
        return local @ rot.T + np.asarray(self.center)

    def contains(self, p: Sequence[float], margin: float = 0.0) -> bool:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        dx, dy = p[0] - self.center[0], p[1] - self.center[1]
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        return abs(lx) < self.half_size[0] + margin - 1e-9 and abs(ly) < self.half_size[1] + margin - 1e-9


def _segment_hits_box(a: np.ndarray, b: np.ndarray, fp: Footprint, margin: float) -> bool:
    """Whether segment a-b passes through the open interior of the grown rectangle (slab test)."""
    c, s = math.cos(fp.yaw_rad), math.sin(fp.yaw_rad)
    rot = np.array([[c, s], [-s, c]])
    pa = rot @ (a - np.asarray(fp.center))
    pb = rot @ (b - np.asarray(fp.center))
    d = pb - pa
    t0, t1 = 0.0, 1.0
    for k in range(2):
        h = fp.half_size[k] + margin - 1e-6
        if abs(d[k]) < 1e-12:
            if abs(pa[k]) >= h:
                return False
            continue
        ta, tb = (-h - pa[k]) / d[k], (h - pa[k]) / d[k]
        if ta > tb:
            ta, tb = tb, ta
        t0, t1 = max(t0, ta), min(t1, tb)
        if t0 >= t1:
            return False
    return True


def visible(a: Sequence[float], b: Sequence[float], footprints: Sequence[Footprint], margin: float) -> bool:
    """Whether the straight segment a-b stays clear of every footprint grown by ``margin``."""
    pa, pb = np.asarray(a[:2], float), np.asarray(b[:2], float)
    return not any(_segment_hits_box(pa, pb, fp, margin) for fp in footprints)


@dataclass(frozen=True)
class Roadmap:
    """A visibility graph over the grown footprints' corners (built once per scenario)."""

    footprints: tuple[Footprint, ...]
    margin_m: float
    nodes: np.ndarray  # (M, 2)
    adjacency: tuple[tuple[tuple[int, float], ...], ...]

    @classmethod
    def build(cls, footprints: Sequence[Footprint], margin_m: float = 2.0) -> Roadmap:
        """Corners are placed slightly outside the margin so that paths keep it."""
        fps = tuple(footprints)
        pts = [p for fp in fps for p in fp.corners(margin_m * 1.05 + 0.05)]
        # drop corners inside another building's grown footprint
        pts = [p for p in pts if not any(fp.contains(p, margin_m) for fp in fps)]
        nodes = np.array(pts, dtype=float).reshape(-1, 2)
        adj: list[list[tuple[int, float]]] = [[] for _ in range(len(nodes))]
        for i in range(len(nodes)):
            for j in range(i + 1, len(nodes)):
                if visible(nodes[i], nodes[j], fps, margin_m):
                    d = float(np.linalg.norm(nodes[i] - nodes[j]))
                    adj[i].append((j, d))
                    adj[j].append((i, d))
        return cls(fps, margin_m, nodes, tuple(tuple(a) for a in adj))

    def path(self, start: Sequence[float], goal: Sequence[float]) -> np.ndarray:
        """Shortest collision-free polyline (K, 2) from ``start`` to ``goal`` (both included)."""
        s, g = np.asarray(start[:2], float), np.asarray(goal[:2], float)
        if visible(s, g, self.footprints, self.margin_m):
            return np.vstack([s, g])
        m = len(self.nodes)
        # Dijkstra over nodes + {start = m, goal = m + 1}
        extra_s = [(i, float(np.linalg.norm(self.nodes[i] - s))) for i in range(m)
                   if visible(s, self.nodes[i], self.footprints, self.margin_m)]  # fmt: skip
        goal_links = {i: float(np.linalg.norm(self.nodes[i] - g)) for i in range(m)
                      if visible(self.nodes[i], g, self.footprints, self.margin_m)}  # fmt: skip
        dist = {m: 0.0}
        prev: dict[int, int] = {}
        heap = [(0.0, m)]
        while heap:
            d, u = heapq.heappop(heap)
            if d > dist.get(u, math.inf):
                continue
            if u == m + 1:
                break
            nbrs = extra_s if u == m else list(self.adjacency[u])
            if u in goal_links:
                nbrs = [*nbrs, (m + 1, goal_links[u])]
            for v, w in nbrs:
                nd = d + w
                if nd < dist.get(v, math.inf):
                    dist[v], prev[v] = nd, u
                    heapq.heappush(heap, (nd, v))
        if m + 1 not in prev:  # no visible route (start or goal enclosed): fly straight, the caller climbs
            return np.vstack([s, g])
        seq = [m + 1]
        while seq[-1] != m:
            seq.append(prev[seq[-1]])
        pts = [s if k == m else g if k == m + 1 else self.nodes[k] for k in reversed(seq)]
        return np.array(pts)

    def path_length(self, start: Sequence[float], goal: Sequence[float]) -> float:
        p = self.path(start, goal)
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def waypoints_for_route(
    roadmap: Roadmap, sites_xy: Sequence[Sequence[float]], altitude_m: float
) -> list[tuple[np.ndarray, int]]:
    """Waypoints (x, y, z) for visiting ``sites_xy`` in order, each tagged with the site index it ends at.

    Intermediate corner waypoints carry the tag ``-1``.
    """
    out: list[tuple[np.ndarray, int]] = []
    for k in range(1, len(sites_xy)):
        poly = roadmap.path(sites_xy[k - 1], sites_xy[k])
        for p in poly[1:-1]:
            out.append((np.array([p[0], p[1], altitude_m]), -1))
        out.append((np.array([poly[-1][0], poly[-1][1], altitude_m]), k))
    return out
