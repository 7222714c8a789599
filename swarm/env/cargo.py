"""Cargo rules: what a drone carries, deliveries and pickups at sites, loading at stations.

Pure functions over small dicts; the env applies them each step.

* A delivery (positive item count) is completed when the drone is within ``site_radius_m`` of the site
  (horizontally), below ``site_max_height_m``, slower than ``site_max_speed_m_s``, and carries the items.
* A pickup (negative count) is completed under the same conditions when the picked-up weight fits within the
  drone's remaining capacity.
* At a station (the same conditions around the pad) the drone unloads everything it carries and loads its
  *loading order* (what its plan says it needs next; by default the items of the nearest open deliveries that
  fit its capacity). Stations are supply trucks: every item the station ``supplies`` is available.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SiteRules:
    """When a drone counts as *at* a site."""

    site_radius_m: float = 1.5
    site_max_height_m: float = 2.6
    site_max_speed_m_s: float = 0.6


def at_site(position: np.ndarray, velocity: np.ndarray, site_xy: np.ndarray, rules: SiteRules) -> bool:
    """Within the radius, low and slow."""
    return bool(
        np.hypot(position[0] - site_xy[0], position[1] - site_xy[1]) <= rules.site_radius_m
        and position[2] <= rules.site_max_height_m
        and float(np.linalg.norm(velocity)) <= rules.site_max_speed_m_s
    )


def cargo_weight_kg(cargo: Mapping[str, int], weights: Mapping[str, float]) -> float:
    return float(sum(n * weights[k] for k, n in cargo.items()))


def can_serve(
    cargo: Mapping[str, int],
    request_items: Mapping[str, int],
    weights: Mapping[str, float],
    capacity_kg: float,
) -> bool:
    """Whether a drone carrying ``cargo`` can complete the request now."""
    for item, n in request_items.items():
        if n > 0 and cargo.get(item, 0) < n:
            return False
    after = apply_request(cargo, request_items)
    return cargo_weight_kg(after, weights) <= capacity_kg + 1e-9


def apply_request(cargo: Mapping[str, int], request_items: Mapping[str, int]) -> dict[str, int]:
    """Cargo after serving: deliveries leave, pickups come aboard."""
    out = dict(cargo)
    for item, n in request_items.items():
        out[item] = out.get(item, 0) - n
        if out[item] == 0:
            del out[item]
    return out


def greedy_loading_order(
    station_xy: np.ndarray,
    open_deliveries: Sequence[tuple[np.ndarray, Mapping[str, int]]],
    weights: Mapping[str, float],
    capacity_kg: float,
    supplies: Sequence[str] = (),
) -> dict[str, int]:
    """Items of the nearest open deliveries that fit the capacity (the default loading order)."""
    order: dict[str, int] = {}
    load = 0.0
    for _, items in sorted(open_deliveries, key=lambda d: float(np.linalg.norm(d[0] - station_xy))):
        add = {k: n for k, n in items.items() if n > 0 and (not supplies or k in supplies)}
        w = cargo_weight_kg(add, weights)
        if add and load + w <= capacity_kg + 1e-9:
            for k, n in add.items():
                order[k] = order.get(k, 0) + n
            load += w
    return order


def load_at_station(
    order: Mapping[str, int], weights: Mapping[str, float], capacity_kg: float, supplies: Sequence[str] = ()
) -> dict[str, int]:
    """The cargo after a station stop: the order, trimmed to what the station supplies and the capacity."""
    cargo: dict[str, int] = {}
    load = 0.0
    for item in sorted(order):
        if supplies and item not in supplies:
            continue
        for _ in range(max(order[item], 0)):
            if load + weights[item] > capacity_kg + 1e-9:
                break
            cargo[item] = cargo.get(item, 0) + 1
            load += weights[item]
    return cargo
