"""The env's "estimators" stage per env step, split into its SLAM side and its INS side.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/estimators_stage.py`` (writes
``benchmarks/results/estimators_stage.json``); to compare two checkouts, run it once with each on
``PYTHONPATH`` back to back. The env is :mod:`benchmarks.env`'s case (velocity mode, fast physics, defaults,
a climb for the first second). The SLAM side is the wall time inside ``FleetPerception.observe`` (the camera
frame) and the EKF-SLAM's ``predict``/``update``; the INS side is the rest of the stage (covariance step and
aids, landmark bearings, odometry noise, the flight log).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def run(n: int, steps: int) -> dict:
    from swarm.env.delivery import DeliveryEnv

    env = DeliveryEnv(None, num_drones=n, action_mode="velocity", physics="fast")
    env.reset(seed=0)
    zero, climb = np.zeros(4, dtype=np.float32), np.array([0, 0, 1.0, 0], dtype=np.float32)
    env.step({a: zero for a in env.agents})  # first-call costs outside the timing
    per, slam = env.perception, [0.0]

    def timed(f):
        def g(*a, **k):
            t = time.perf_counter()
            r = f(*a, **k)
            slam[0] += time.perf_counter() - t
            return r

        return g

    per.observe = timed(per.observe)
    if per.slams is not None:
        per.slams.predict, per.slams.update = timed(per.slams.predict), timed(per.slams.update)
    env.stage_clock.reset()
    for k in range(steps):
        env.step({a: (climb if k < 10 else zero) for a in env.agents})
    sec = dict(env.stage_clock.seconds)
    est = sec.get("estimators", 0.0)
    env.close()
    return {"drones": n, "steps": steps, "env_step_ms": 1e3 * sum(sec.values()) / steps,
            "estimators_ms": 1e3 * est / steps, "slam_side_ms": 1e3 * slam[0] / steps,
            "ins_side_ms": 1e3 * (est - slam[0]) / steps}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="estimators stage per env step: SLAM side and INS side")
    p.add_argument("--drones", type=int, nargs="+", default=[10, 100])
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--out", type=Path, default=RESULTS / "estimators_stage.json")
    a = p.parse_args(argv)
    rows = [run(n, a.steps) for n in a.drones]
    print(
        "| drones | env.step (ms) | estimators (ms) | SLAM side (ms) | INS side (ms) |\n|---|---|---|---|---|"
    )
    for r in rows:
        print(f"| {r['drones']} | {r['env_step_ms']:.2f} | {r['estimators_ms']:.2f} | {r['slam_side_ms']:.2f} | "
              f"{r['ins_side_ms']:.2f} |")  # fmt: skip
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(rows, indent=2))
    tmp.replace(a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
