"""A seeded generator of larger city scenarios (a grid of blocks, stations on the avenues, many requests).

``python -m swarm.citygen --drones 100 --out swarm/scenarios/city_100.toml`` wrote the shipped
``city_100`` scenario (``delivery_v0.parallel_env(scenario=city_scenario_path("city_100"))``).
"""

from __future__ import annotations

import argparse
import sys
from importlib import resources
from pathlib import Path

import numpy as np

ITEMS = {"medkit": 0.3, "water": 0.5, "sample": 0.2}


def generate_city(
    *, drones: int = 100, blocks: tuple[int, int] = (5, 5), block_m: float = 24.0, street_m: float = 16.0,
    stations: int = 6, requests: int = 60, seed: int = 0, max_duration_s: float = 300.0,
) -> str:  # fmt: skip
    """A scenario TOML text: ``blocks`` buildings of random heights on a street grid, ``stations`` depots
    along the streets, ``drones`` seed drones parked at the stations, ``requests`` requests on street sites
    (a tenth of them pickups, a fifth arriving during the mission)."""
    rng = np.random.default_rng(seed)
    bx, by = blocks
    pitch = block_m + street_m
    size = (bx * pitch + street_m, by * pitch + street_m)
    lines = [
        f'name = "city_{drones}"',
        f'description = "{drones} drones, {stations} stations, {bx * by} buildings, {requests} requests '
        f'(generated: swarm.citygen, seed {seed})"',
        f"seed = {seed}",
        f"max_duration_s = {max_duration_s}",
        "",
        "[world]",
        f"size_m = [{size[0]:.1f}, {size[1]:.1f}]",
        "ceiling_m = 40.0",
        "cruise_altitude_m = 1.8",
        "layer_spacing_m = 0.3",
        "",
        "[wind]",
        "mean_m_s = [1.0, 0.5, 0.0]",
        "gust_std_m_s = 0.3",
        "",
    ]
    for name, w in ITEMS.items():
        lines += [f"[items.{name}]", f"weight_kg = {w}"]
    lines.append("")
    for i in range(bx):
        for j in range(by):
            cx, cy = street_m + block_m / 2 + i * pitch, street_m + block_m / 2 + j * pitch
            h = float(rng.uniform(8.0, 20.0))
            c = rng.uniform(0.3, 0.85, 3)
            lines += ["[[buildings]]", f'name = "block_{i}_{j}"', f"center_m = [{cx:.1f}, {cy:.1f}]",
                      f"size_m = [{block_m:.1f}, {block_m:.1f}, {h:.1f}]",
                      f"color = [{c[0]:.2f}, {c[1]:.2f}, {c[2]:.2f}]"]  # fmt: skip
    # stations on the street crossings, spread over the city
    crossings = [
        (street_m / 2 + i * pitch, street_m / 2 + j * pitch) for i in range(bx + 1) for j in range(by + 1)
    ]
    pick = rng.choice(len(crossings), size=stations, replace=False)
    for k, c in enumerate(sorted(pick)):
        x, y = crossings[c]
        lines += ["", "[[stations]]", f'name = "depot_{k}"', f"position_m = [{x:.1f}, {y:.1f}, 0.0]",
                  "charge_power_w = 400.0"]  # fmt: skip
    # drones: one template at the first station; the rest are parked by Scenario's fleet resizing
    x0, y0 = crossings[sorted(pick)[0]]
    lines += ["", "[[drones]]", 'airframe = "seed"', f"start_m = [{x0:.1f}, {y0 + 2.0:.1f}, 0.1]"]
    for k in range(requests):
        # sites on the streets, between crossings
        if rng.random() < 0.5:
            x = street_m / 2 + int(rng.integers(0, bx + 1)) * pitch
            y = float(rng.uniform(street_m, size[1] - street_m))
        else:
            x = float(rng.uniform(street_m, size[0] - street_m))
            y = street_m / 2 + int(rng.integers(0, by + 1)) * pitch
        item = str(rng.choice(list(ITEMS)))
        n = -1 if rng.random() < 0.1 else 1
        arrival = float(rng.uniform(10.0, 0.5 * max_duration_s)) if rng.random() < 0.2 else 0.0
        lines += ["", "[[requests]]", f'name = "r{k:03d}"', f"position_m = [{x:.1f}, {y:.1f}]",
                  f"items = {{ {item} = {n} }}", f"arrival_s = {arrival:.1f}"]  # fmt: skip
    text = "\n".join(lines) + "\n"
    # the fleet: the template drone, then the others parked at the stations in turn (Scenario's fleet resizing)
    import tomllib

    from swarm.scenario import Scenario, with_num_drones

    fleet = with_num_drones(Scenario.from_dict(tomllib.loads(text)), drones).drones
    extra = []
    for d in fleet[1:]:
        extra += ["", "[[drones]]", f'name = "{d.name}"', 'airframe = "seed"',
                  f"start_m = [{d.start_m[0]:.2f}, {d.start_m[1]:.2f}, 0.1]"]  # fmt: skip
    return text + "\n".join(extra) + "\n"


def city_scenario_path(name: str = "city_100") -> Path:
    """Path of a shipped generated city scenario."""
    return Path(str(resources.files("swarm").joinpath("scenarios", f"{name}.toml")))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drones", type=int, default=100)
    ap.add_argument("--requests", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    from swarm import io

    io.write_text(a.out, generate_city(drones=a.drones, requests=a.requests, seed=a.seed))
    print(a.out, file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
