"""The 100-drone scripted delivery mission over the shipped generated city: served, collisions, crashes, flips.

Run: ``.venv/bin/python benchmarks/city.py [--seeds 0 1 2] [--physics fast]`` (writes
``benchmarks/results/city.json``). Each seed flies ``swarm/scenarios/city_100.toml`` (100 ``seed`` drones,
25 blocks, 6 stations, 60 requests) with the scripted ground station (:class:`swarm.pilots.ScriptedSwarm`) in
waypoint mode, the loop of :func:`swarm.missions.run_mission` (the same calls in the same order), until every
request is served and the fleet is down, or ``max_duration_s``. Besides the mission summary
(:func:`swarm.missions.summarize`) it records every terminal event as it happens: the time, the drone, the
reason (``collision``, ``crash_building``, ``crash_flipped``, ...), its true position and speed, and for a
collision the other drone of the pair, so a failure can be replayed from its time and place.

Reported per seed: requests served of the total, collision pairs, building crashes, flips, other crashes,
simulated and wall time. The planner's time limit (HiGHS, wall clock) makes runs on a loaded machine differ,
so a seed's figures are one sample.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
#: Terminal reasons of a mission that ended well (not listed as events).
DONE = ("all_requests_served", "time_limit", "")


def fly(
    seed: int, *, physics: str = "fast", scenario: str = "city_100", max_s: float | None = None
) -> dict[str, Any]:
    """One mission; returns the summary's headline figures and the list of terminal events."""
    from swarm.citygen import city_scenario_path
    from swarm.env.delivery import DeliveryEnv
    from swarm.env.safety import collisions
    from swarm.missions import MissionLog, summarize
    from swarm.pilots import ScriptedSwarm

    wall0 = time.perf_counter()
    env = DeliveryEnv(city_scenario_path(scenario), action_mode="waypoint", physics=physics)
    env.reset(seed=seed)
    pilot = ScriptedSwarm.for_env(env)
    log = MissionLog([], [], [], [], [])
    events: list[dict[str, Any]] = []

    def record() -> None:
        s = env.true_states()
        log.t.append(env.time_s)
        log.position.append(s.position.copy())
        log.estimate.append(env.perception.nav_pose.copy())
        log.soc.append(env.status.soc.copy())
        log.slam.append(env.perception.slam_pose())

    record()
    end_s = env.scenario.max_duration_s if max_s is None else max_s
    while env.agents and env.time_s < end_s - 1e-9:
        actions = pilot.actions(None, env.broadcast())
        for agent, order in pilot.loading_orders.items():
            env.set_loading_order(agent, order)
        for agent, request in pilot.facade_commands.items():
            env.approach_facade(agent, request)
        _, _, _, _, infos = env.step(actions)
        s = env.true_states()
        ended = {a: d["reason"] for a, d in infos.items() if d.get("reason") not in DONE}
        hit = collisions(s.position, np.ones(env.n, dtype=bool))
        for agent, reason in ended.items():
            i = env.possible_agents.index(agent)
            ev = {"t_s": round(env.time_s, 2), "drone": agent, "reason": reason,
                  "position_m": [round(float(v), 2) for v in s.position[i]],
                  "speed_m_s": round(float(s.speed[i]), 2)}  # fmt: skip
            if reason == "collision":
                d = np.linalg.norm(s.position - s.position[i], axis=1)
                d[i] = np.inf
                others = [env.possible_agents[j] for j in np.flatnonzero(hit) if j != i]
                ev["with"] = min(others, key=lambda a: d[env.possible_agents.index(a)]) if others else None
            events.append(ev)
        record()
    summary = summarize(env, pilot, log, time.perf_counter() - wall0)
    env.close()
    col = [e for e in events if e["reason"] == "collision"]
    pairs = {tuple(sorted((e["drone"], e["with"] or "?"))) for e in col}
    reasons = [e["reason"] for e in events if e["reason"] != "collision"]
    return {
        "seed": seed,
        "physics": physics,
        "requests_served": summary["requests_served"],
        "requests_total": summary["requests_total"],
        "collision_pairs": len(pairs),
        "collided_drones": len(col),
        "crash_building": reasons.count("crash_building"),
        "crash_flipped": reasons.count("crash_flipped"),
        "other_crashes": sum(
            1
            for r in reasons
            if r.startswith(("crash", "rotor", "out")) and r not in ("crash_building", "crash_flipped")
        ),  # fmt: skip
        "flown_makespan_s": summary["flown_makespan_s"],
        "sim_time_s": summary["sim_time_s"],
        "wall_time_s": summary["wall_time_s"],
        "replans": summary["replans"],
        "min_separation_m": summary["min_separation_m"],
        "events": events,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="The 100-drone city mission: served, collisions, crashes, flips")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--physics", default="fast", choices=("fast", "drake"))
    p.add_argument("--scenario", default="city_100", help="a shipped generated city (swarm/scenarios)")
    p.add_argument("--max-s", type=float, default=None, help="stop after this much simulated time")
    p.add_argument("--out", type=Path, default=RESULTS / "city.json")
    a = p.parse_args(argv)
    rows = []
    print("| seed | served | collision pairs | building crashes | flips | other crashes | sim s | wall s |")
    print("|---|---|---|---|---|---|---|---|")
    for seed in a.seeds:
        r = fly(seed, physics=a.physics, scenario=a.scenario, max_s=a.max_s)
        rows.append(r)
        print(f"| {seed} | {r['requests_served']}/{r['requests_total']} | {r['collision_pairs']} | "
              f"{r['crash_building']} | {r['crash_flipped']} | {r['other_crashes']} | {r['sim_time_s']:.1f} | "
              f"{r['wall_time_s']:.0f} |", flush=True)  # fmt: skip
        for e in r["events"]:
            if e["reason"] not in DONE:
                print(f"    {e}", flush=True)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"scenario": a.scenario, "runs": rows}, indent=2))
    tmp.replace(a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
