"""Speed of the delivery env: steps per second and real-time factor for 1-100 drones, scripted swarm pilot.

Run: ``.venv/bin/python benchmarks/env.py`` (writes ``benchmarks/results/env.json``); ``--profile 30 100``
adds a cProfile of ``env.step`` at those fleet sizes (top entries printed and stored in the JSON).

Each case is the embedded default scenario (80 m city block, 2 stations, 5 requests) resized with
``num_drones`` (extra drones park at the stations), ``waypoint`` actions from :class:`ScriptedSwarm`
(PDP planner, roadmap waypoints, separation rule), EKF-SLAM, 0.1 s env steps with the controller at 100 Hz:
the full env as ``swarm run`` flies it. The camera is off, and on at its default rate (5 Hz, 160 x 120, every
drone) for the smaller fleets. Reported per case:

* ``steps/s`` and ``RTF``: ``env.step`` calls per wall second and simulated seconds per wall second, env only
  (the policy's time is reported apart, as ``policy_s``: planning happens at the first step and on replans);
* ``RTF/cpu``: simulated seconds per second of this process's CPU time, less sensitive to other jobs on a
  shared machine (the 1-minute load average is stored with each row).

Side by side: gym-pybullet-drones' ``CtrlAviary`` (PyBullet physics at 240 Hz) with one ``DSLPIDControl`` per
drone at 48 Hz holding each drone at 1 m, when ``gym_pybullet_drones`` imports; otherwise the reference
figures measured on this kind of machine (30x real time for 1 drone, 4.3x for 10, 1.7x for 30).
"""

from __future__ import annotations

import argparse
import cProfile
import io as _io
import os
import pstats
import time
from pathlib import Path
from typing import Any

import numpy as np

PYBULLET_REFERENCE_RTF = {1: 30.0, 10: 4.3, 30: 1.7}
SIM_SECONDS = {1: 20.0, 10: 10.0, 30: 5.0, 100: 2.0}
RESULTS = Path(__file__).resolve().parent / "results"


def _make(n: int, camera: bool, seed: int):
    from swarm.agents.policies import ScriptedSwarm
    from swarm.env.delivery import DeliveryEnv

    env = DeliveryEnv(None, num_drones=n, action_mode="waypoint", camera=camera)
    env.reset(seed=seed)
    return env, ScriptedSwarm(env)


def run_swarm(n: int, sim_s: float, *, camera: bool = False, seed: int = 0) -> dict[str, Any]:
    """Fly ``sim_s`` simulated seconds of the scripted swarm with ``n`` drones; time ``env.step`` apart."""
    t_build = time.perf_counter()
    env, pilot = _make(n, camera, seed)
    build_s = time.perf_counter() - t_build
    steps = 0
    wall_env = cpu_env = wall_pol = 0.0
    first_plan_s = None
    t0 = env.time_s
    while env.agents and env.time_s - t0 < sim_s - 1e-9:
        w0 = time.perf_counter()
        acts = pilot.actions()
        w1, c1 = time.perf_counter(), time.process_time()
        env.step(acts)
        wall_env += time.perf_counter() - w1
        cpu_env += time.process_time() - c1
        wall_pol += w1 - w0
        first_plan_s = w1 - w0 if first_plan_s is None else first_plan_s
        steps += 1
    sim = env.time_s - t0
    env.close()
    return {
        "drones": n,
        "camera": camera,
        "sim_s": sim,
        "steps": steps,
        "dt_s": env.dt_s,
        "build_s": build_s,
        "env_wall_s": wall_env,
        "env_cpu_s": cpu_env,
        "policy_s": wall_pol,
        "first_plan_s": first_plan_s,
        "replans": pilot.replans,
        "alive_at_end": int(sum(st.alive for st in env.status)),
        "steps_per_s": steps / wall_env,
        "rtf": sim / wall_env,
        "rtf_cpu": sim / max(cpu_env, 1e-9),
        "rtf_with_policy": sim / (wall_env + wall_pol),
        "load_average_1min": os.getloadavg()[0],
    }


def profile_swarm(n: int, sim_s: float, *, seed: int = 0, top: int = 25) -> dict[str, Any]:
    """cProfile of ``env.step`` (the policy runs outside the profiler)."""
    env, pilot = _make(n, False, seed)
    prof = cProfile.Profile()
    t0 = env.time_s
    while env.agents and env.time_s - t0 < sim_s - 1e-9:
        acts = pilot.actions()
        prof.enable()
        env.step(acts)
        prof.disable()
    stats = pstats.Stats(prof)
    total = stats.total_tt
    rows = []
    for (fn, line, name), (_cc, nc, tt, ct, _callers) in stats.stats.items():
        rows.append(
            {"function": f"{Path(fn).name}:{line}({name})", "calls": nc, "tottime_s": tt, "cumtime_s": ct}
        )
    by_tot = sorted(rows, key=lambda r: -r["tottime_s"])[:top]
    by_cum = sorted(rows, key=lambda r: -r["cumtime_s"])[:top]
    buf = _io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    return {
        "drones": n,
        "sim_s": env.time_s - t0,
        "total_s": total,
        "by_tottime": by_tot,
        "by_cumtime": by_cum,
        "text": buf.getvalue(),
    }


def pybullet_available() -> bool:
    try:
        import gym_pybullet_drones  # noqa: F401
    except ImportError:
        return False
    return True


def run_pybullet(n: int, sim_s: float) -> dict[str, Any]:
    """gym-pybullet-drones: ``CtrlAviary`` at 240 Hz, ``DSLPIDControl`` per drone at 48 Hz, hold at 1 m."""
    from gym_pybullet_drones.control.DSLPIDControl import DSLPIDControl
    from gym_pybullet_drones.envs.CtrlAviary import CtrlAviary
    from gym_pybullet_drones.utils.enums import DroneModel, Physics

    side = int(np.ceil(np.sqrt(n)))
    start = np.array([[0.5 * (i % side), 0.5 * (i // side), 0.1] for i in range(n)])
    target = start + np.array([0.0, 0.0, 0.9])
    env = CtrlAviary(
        drone_model=DroneModel.CF2X, num_drones=n, initial_xyzs=start, physics=Physics.PYB, pyb_freq=240,
        ctrl_freq=48, gui=False, record=False, obstacles=False, user_debug_gui=False,
    )  # fmt: skip
    ctrl = [DSLPIDControl(drone_model=DroneModel.CF2X) for _ in range(n)]
    obs, _ = env.reset(seed=0)
    act = np.zeros((n, 4))
    steps = int(round(sim_s * env.CTRL_FREQ))
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        obs, *_ = env.step(act)
        for j in range(n):
            act[j], _, _ = ctrl[j].computeControlFromState(
                control_timestep=env.CTRL_TIMESTEP, state=obs[j], target_pos=target[j]
            )
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    z_err = float(np.max(np.abs(obs[:, 2] - target[:, 2])))
    env.close()
    return {
        "drones": n,
        "sim_s": sim_s,
        "steps": steps,
        "steps_per_s": steps / wall,
        "rtf": sim_s / wall,
        "rtf_cpu": sim_s / max(cpu, 1e-9),
        "max_altitude_error_m": z_err,
        "load_average_1min": os.getloadavg()[0],
    }


def main(argv: list[str] | None = None) -> int:
    from swarm import io

    p = argparse.ArgumentParser(description="Delivery env speed: steps/s and real-time factor")
    p.add_argument("--drones", type=int, nargs="+", default=[1, 10, 30, 100])
    p.add_argument(
        "--camera-drones", type=int, nargs="*", default=[1, 10], help="fleets also run with camera"
    )
    p.add_argument("--profile", type=int, nargs="*", default=[], help="fleet sizes to profile")
    p.add_argument("--seconds-scale", type=float, default=1.0, help="scale the simulated seconds per case")
    p.add_argument("--no-pybullet", action="store_true")
    p.add_argument("--out", type=Path, default=RESULTS / "env.json")
    args = p.parse_args(argv)
    if any(n < 1 for n in args.drones):
        p.error("--drones: fleet sizes must be >= 1")

    def seconds(n: int) -> float:
        base = SIM_SECONDS.get(n, max(1.0, 20.0 / np.sqrt(n)))
        return max(0.5, round(base * args.seconds_scale, 1))

    rows = []
    for n in args.drones:
        rows.append(run_swarm(n, seconds(n), camera=False))
        print(f"swarm {n} drones camera off: {rows[-1]['rtf']:.2f}x", flush=True)
        if n in args.camera_drones:
            rows.append(run_swarm(n, seconds(n), camera=True))
            print(f"swarm {n} drones camera on: {rows[-1]['rtf']:.2f}x", flush=True)
    have_pb = pybullet_available() and not args.no_pybullet
    pb_rows = []
    if have_pb:
        for n in args.drones:
            pb_rows.append(run_pybullet(n, seconds(n)))
            print(f"gym-pybullet-drones {n}: {pb_rows[-1]['rtf']:.2f}x", flush=True)
    profiles = [profile_swarm(n, seconds(n)) for n in args.profile]

    pb = {r["drones"]: r for r in pb_rows}
    print()
    print(
        f"{'drones':>6} {'camera':>6} {'sim s':>6} {'steps/s':>8} {'RTF':>7} {'RTF/cpu':>8} {'+policy':>8}"
        f" {'policy s':>8} {'plans':>5} {'load':>5} | {'pybullet RTF':>12} {'RTF/cpu':>8} {'reference':>9}"
    )
    for r in rows:
        n = r["drones"]
        pr = pb.get(n) if not r["camera"] else None
        pb_txt = f"{pr['rtf']:>12.2f} {pr['rtf_cpu']:>8.2f}" if pr else f"{'-':>12} {'-':>8}"
        ref = PYBULLET_REFERENCE_RTF.get(n) if not r["camera"] else None
        print(
            f"{n:>6} {'on' if r['camera'] else 'off':>6} {r['sim_s']:>6.1f} {r['steps_per_s']:>8.1f}"
            f" {r['rtf']:>7.2f} {r['rtf_cpu']:>8.2f} {r['rtf_with_policy']:>8.2f} {r['policy_s']:>8.1f} {r['replans']:>5}"
            f" {r['load_average_1min']:>5.1f} | {pb_txt} {ref if ref else '-':>9}"
        )
    for prof in profiles:
        print(f"\ncProfile of env.step, {prof['drones']} drones, {prof['sim_s']:.1f} simulated s:")
        print(prof["text"])
    result = {
        "scenario": "embedded default (80 m block, 2 stations, 5 requests), num_drones override",
        "policy": "ScriptedSwarm (waypoint mode), EKF-SLAM, env step 0.1 s, control 100 Hz",
        "cores": os.cpu_count(),
        "swarm": rows,
        "pybullet": {
            "available": have_pb,
            "setup": "CtrlAviary 240 Hz PyBullet physics, DSLPIDControl per drone at 48 Hz, hold 1 m",
            "rows": pb_rows,
            "reference_rtf": PYBULLET_REFERENCE_RTF,
        },
        "profiles": [{k: v for k, v in p_.items() if k != "text"} for p_ in profiles],
    }
    io.write_json(args.out, result)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
