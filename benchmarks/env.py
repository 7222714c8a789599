"""Speed of the delivery env next to its peers: real-time factor at 1-1000 drones, with a per-stage breakdown.

Run: ``.venv/bin/python benchmarks/env.py`` (writes ``benchmarks/results/env.json``). Peers run size by size in
the same invocation through ``benchmarks/peers.py`` (each in its own virtualenv, driven by a subprocess; see
that file for the one command that installs them); a peer that is not installed is reported as such.

Each swarm case is the embedded default scenario (80 m city block, 2 stations) resized with ``num_drones``,
the env in ``velocity`` mode with zero actions (every drone holds its spot: on the ground it is disarmed, the
full pipeline still runs), its defaults otherwise: per-drone sensors and EKF-SLAM, 100 Hz control, 0.1 s env
steps, camera off. With zero actions the fleet stays parked on its pads and sleeps on both paths (the Drake
bridge does not step a plant whose every drone sleeps); ``--hover`` gives each drone a climb command for the
first second so the fleet flies (the peers always hover); ``--random`` sends uniform random actions every step
(seeded), as an RL agent exploring does: most drones skid on their legs, armed, and the Drake plant then solves
every leg contact.
Both physics paths are measured: ``drake`` (the default: one ``MultibodyPlant``) and ``fast`` (the compiled
batched path, :mod:`swarm.world.fleet_physics`); ``--threads 1 2`` also runs both on two of numba's threads (the
env's ``threads`` argument: the fast path's compiled control loop and, on either path, the estimators' fused
filter updates; labelled ``fast/2t``, ``drake/2t``). Reported per case:

* ``RTF``: simulated seconds per wall second of ``env.step`` (construction and ``reset`` apart, as ``build_s``),
  over as many seeded episodes of the size's simulated seconds as take one wall second of steps (a short
  window is one sample of this machine's noise: 50 steps of 10 parked drones take about 60 ms);
  with ``--repeats R`` every case (swarm and peers, size by size) runs R times and the fastest counts
  (``rtf_all`` in the JSON has each), since on a shared machine noise only ever slows a run down; the ratios
  against gym-pybullet-drones and crazyflow are printed both as best over best and as the median of each
  repeat's back-to-back ratio (a repeat runs the swarm's cases and then the peers, so its pair shares the
  machine's speed of the moment); ``--from-json RUN.json`` prints a saved run's tables again;
* ``us/drone-step``: wall time per drone per env step (0.1 s simulated);
* the share of each pipeline stage (``env.stage_clock``: actions, controller, physics, sensors, energy,
  estimators, sites, safety, rewards, observations, plumbing; on the fast path the controller, physics and
  sensors of a step run in one compiled call, :mod:`swarm.env.fleet_loop`, reported as ``control_loop``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
SIM_SECONDS = {1: 10.0, 10: 5.0, 30: 3.0, 100: 2.0, 1000: 1.0}
STAGES = ("actions", "controller", "physics", "sensors", "control_loop", "energy", "estimators", "sites", "safety",
          "rewards", "observations", "plumbing")  # fmt: skip


def run_swarm(
    n: int,
    sim_s: float,
    *,
    physics: str,
    hover: bool = False,
    random: bool = False,
    seed: int = 0,
    min_wall_s: float = 1.0,
    **env_kwargs,
) -> dict[str, Any]:
    """Episodes of ``sim_s`` simulated seconds of the env with ``n`` drones in velocity mode (seeds ``seed``,
    ``seed + 1``, ...), until their ``env.step`` wall time adds up to ``min_wall_s`` (at most 50); each episode's
    first step (its first-call costs) and the construction and resets are timed apart."""
    from swarm.env.delivery import DeliveryEnv

    t_build = time.perf_counter()
    env = DeliveryEnv(None, num_drones=n, action_mode="velocity", physics=physics, **env_kwargs)
    env.reset(seed=seed)
    build_s = time.perf_counter() - t_build
    zero = np.zeros(4, dtype=np.float32)
    climb = np.array([0.0, 0.0, 1.0, 0.0], dtype=np.float32)
    space = env.action_space(env.agents[0])
    steps, wall, sim, episodes = 0, 0.0, 0.0, 0
    stages: dict[str, float] = {}
    while episodes == 0 or (wall < min_wall_s and episodes < 50):
        if episodes:
            env.reset(seed=seed + episodes)
        env.step({a: zero for a in env.agents})  # warm-up outside the timing
        env.stage_clock.reset()
        t0 = env.time_s
        rng = np.random.default_rng(seed + episodes)
        while env.agents and env.time_s - t0 < sim_s - 1e-9:
            if random:  # uniform over the action space, drawn outside the timing
                draws = rng.uniform(space.low, space.high, (len(env.agents), space.shape[0])).astype(
                    np.float32
                )
                actions = dict(zip(env.agents, draws, strict=True))
            else:
                act = climb if hover and env.time_s - t0 < 1.0 else zero
                actions = {a: act for a in env.agents}
            w = time.perf_counter()
            env.step(actions)
            wall += time.perf_counter() - w
            steps += 1
        sim += env.time_s - t0
        for k, v in env.stage_clock.seconds.items():
            stages[k] = stages.get(k, 0.0) + v
        episodes += 1
    total = sum(stages.values()) or 1.0
    env.close()
    threads = int(env_kwargs.get("threads", 1))
    return {
        "sim": "swarm", "physics": physics if threads == 1 else f"{physics}/{threads}t", "threads": threads, "drones": n,
        "sim_s": sim, "episodes": episodes, "steps": steps, "build_s": build_s,
        "wall_s": wall, "rtf": sim / max(wall, 1e-12), "us_per_drone_step": 1e6 * wall / max(steps * n, 1),
        "stage_share": {k: stages.get(k, 0.0) / total for k in STAGES},
        "stage_us_per_drone_step": {k: 1e6 * stages.get(k, 0.0) / max(steps * n, 1) for k in STAGES},
        "load_average_1min": os.getloadavg()[0],
    }  # fmt: skip


def _best(rows: list[dict[str, Any]], key: tuple[str, ...]) -> list[dict[str, Any]]:
    """One row per ``key``: the fastest of its repeats (a row without a real-time factor only if none has one),
    with ``repeats`` (how many were run) and ``rtf_all`` (each repeat's figure) added."""
    best: dict[tuple, dict[str, Any]] = {}
    seen: dict[tuple, list] = {}
    for r in rows:
        k = tuple(r.get(f) for f in key)
        seen.setdefault(k, []).append(r.get("rtf"))
        if k not in best or (r.get("rtf") or 0.0) > (best[k].get("rtf") or 0.0):
            best[k] = r
    return [dict(best[k], repeats=len(seen[k]), rtf_all=seen[k]) for k in best]


def _cases(a) -> list[tuple[str, int]]:
    """(physics, threads) of every swarm run per size: each path per thread count."""
    return [(ph, t) for ph in a.physics for t in a.threads]


def _fmt(x: float | None) -> str:
    return "-" if x is None else (f"{x:.2f}x" if x < 10 else f"{x:.1f}x")


def paired_ratios(row: dict[str, Any], peer: dict[str, Any] | None) -> list[float]:
    """The swarm case's real-time factor over the peer's, repeat by repeat: each repeat of a size runs the swarm's
    cases and then the peers back to back, so these pairs share the machine's speed of the moment."""
    if not peer:
        return []
    return [s / q for s, q in zip(row.get("rtf_all") or [], peer.get("rtf_all") or []) if s and q]


def report(rows: list[dict[str, Any]], peers: list[dict[str, Any]]) -> None:
    """Print the tables of a run (best-of rows, :func:`_best`): real-time factors, the ratios against
    gym-pybullet-drones and crazyflow, the per-stage shares."""
    labels = list(dict.fromkeys(r["physics"] for r in rows))
    drones = sorted({r["drones"] for r in rows} | {q["drones"] for q in peers if q.get("drones")})
    names = [f"swarm {ph}" for ph in labels] + sorted({q.get("peer", "?") for q in peers})
    print("\n| drones | " + " | ".join(names) + " |")
    print("|---" * (len(names) + 1) + "|")
    for n in drones:
        cells = []
        for name in names:
            if name.startswith("swarm "):
                hit = [r for r in rows if r["drones"] == n and r["physics"] == name.split()[1]]
            else:
                hit = [q for q in peers if q.get("peer") == name and q.get("drones") == n]
            cells.append(_fmt(hit[0].get("rtf")) if hit and hit[0].get("rtf") else "-")
        print(f"| {n} | " + " | ".join(cells) + " |")
    for peer in ("gym-pybullet-drones", "crazyflow"):
        by_n = {q["drones"]: q for q in peers if q.get("peer") == peer and q.get("rtf")}
        if not by_n:
            continue
        print(f"\nagainst {peer} (best of each over best of the peer; in brackets the median of the repeats' "
              "back-to-back ratios):")  # fmt: skip
        for n in drones:
            if n not in by_n:
                continue
            cells = []
            for r in (r for r in rows if r["drones"] == n and r.get("rtf")):
                pr = paired_ratios(r, by_n[n])
                med = f" ({float(np.median(pr)):.2f}x)" if pr else ""
                cells.append(f"{r['physics']} {r['rtf'] / by_n[n]['rtf']:.2f}x{med}")
            print(f"  {n} drones: " + ", ".join(cells))
    print("\nper-stage share of env.step (swarm):")
    print("| physics | drones | us/drone-step | " + " | ".join(STAGES) + " |")
    print("|---" * (len(STAGES) + 3) + "|")
    for r in rows:
        share = " | ".join(f"{100 * r['stage_share'][k]:.0f}%" for k in STAGES)
        print(f"| {r['physics']} | {r['drones']} | {r['us_per_drone_step']:.1f} | {share} |")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description="Delivery env speed next to gym-pybullet-drones, PyFlyt, crazyflow"
    )
    p.add_argument("--drones", type=int, nargs="+", default=[1, 10, 30, 100, 1000])
    p.add_argument("--physics", nargs="+", default=["drake", "fast"], choices=["drake", "fast"])
    p.add_argument("--drake-max", type=int, default=100, help="largest fleet run on the Drake path")
    p.add_argument(
        "--threads", type=int, nargs="+", default=[1],
        help="numba threads of the env (its threads argument), one run of each path per count",
    )  # fmt: skip
    p.add_argument("--seconds-scale", type=float, default=1.0)
    p.add_argument("--hover", action="store_true", help="climb for the first second: the fleet flies")
    p.add_argument(
        "--random", action="store_true", help="uniform random actions every step (an RL agent's exploration)"
    )
    p.add_argument("--no-peers", action="store_true")
    p.add_argument(
        "--peer-drones",
        type=int,
        nargs="+",
        default=[1, 10, 30, 100],
        help="fleet sizes for the peers (their 1000-drone builds take 7-10 min)",
    )
    p.add_argument("--peer-wall-cap", type=float, default=60.0, help="wall seconds per peer run")
    p.add_argument(
        "--repeats", type=int, default=1, help="runs of every case (size by size); the best counts"
    )
    p.add_argument("--out", type=Path, default=RESULTS / "env.json")
    p.add_argument("--from-json", type=Path, help="print the tables of a run's JSON (runs nothing)")
    a = p.parse_args(argv)
    if a.from_json is not None:
        try:
            saved = json.loads(a.from_json.read_text())
            rows, peers = saved["swarm"], saved["peers"]
        except (OSError, ValueError, KeyError) as e:
            print(
                f"--from-json: cannot read {a.from_json} ({e}); give a JSON this script wrote",
                file=sys.stderr,
            )
            return 2
        report(rows, peers)
        return 0
    rows: list[dict[str, Any]] = []
    peers: list[dict[str, Any]] = []
    run_peers = None
    if not a.no_peers:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        try:
            from peers import run_peers  # benchmarks/peers.py
        except ImportError as e:
            print(f"peers: not available ({e})", file=sys.stderr)
    # size by size, the swarm and then the peers at that size: the machine's speed drifts over minutes (it is
    # shared), so each ratio compares runs taken back to back
    for n in a.drones:
        for _ in range(
            a.repeats
        ):  # the best of the repeats counts (timeit's rule: noise only ever slows down)
            for physics, threads in _cases(a):
                if physics == "drake" and n > a.drake_max:
                    continue
                r = run_swarm(
                    n,
                    SIM_SECONDS.get(n, 1.0) * a.seconds_scale,
                    physics=physics,
                    hover=a.hover,
                    random=a.random,
                    threads=threads,
                )
                rows.append(r)
                print(f"swarm/{r['physics']:7s} {n:5d} drones: {_fmt(r['rtf'])} real time, "
                      f"{r['us_per_drone_step']:.1f} us/drone-step", file=sys.stderr, flush=True)  # fmt: skip
            if run_peers is not None and n in a.peer_drones:
                peers += run_peers([n], 10.0 * a.seconds_scale, wall_cap_s=a.peer_wall_cap)
    rows = _best(rows, ("physics", "drones"))
    peers = _best(peers, ("peer", "drones"))
    report(rows, peers)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"swarm": rows, "peers": peers}, indent=2))
    tmp.replace(a.out)
    print(f"\nwrote {a.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
