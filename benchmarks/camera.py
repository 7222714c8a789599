"""What the camera in the loop costs: a rendered frame, a Canny wall-distance estimate, and the env slow-down.

Run: ``.venv/bin/python benchmarks/camera.py [--quick]``. Prints two tables and writes
``benchmarks/results/camera.json``. One BLAS thread; CPU time (steadier on a shared machine) next to wall time.

* **Per frame**: one drone's forward camera rendered by Drake's ``RenderEngineVtk`` (headless) after each env
  step of a hovering drone (so every frame is a fresh render), at 160x120 (the shipped scenario's) and
  320x240; and the behaviour's Canny wall-distance estimate of that frame
  (:func:`swarm.agents.facade_approach.measure_standoff`: grey, separable Gaussian, ``cv2.Canny``, floor-wall
  boundary) and its error against the true standoff (about 3 m). Medians over the frames.
* **Env slow-down**: ``swarm/scenarios/facade_delivery.toml`` (2 drones) with drone_0 moved next to its
  approach point; both drones take off (30 steps), then the next ``--steps`` env steps are timed while drone_0
  closes on the wall, in four set-ups: camera off (the wall request made a street site), camera on with no
  approach (visual geometry only), camera on with drone_0's approach (its frames only, 5 Hz: the shipped
  set-up), and ``in_observations = true`` (every drone's frame in the observations at 5 Hz, and the approach).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from swarm.agents import facade_approach as fa  # noqa: E402
from swarm.io import write_json  # noqa: E402
from swarm.scenario import Scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "swarm" / "scenarios" / "facade_delivery.toml"
RESULTS = Path(__file__).resolve().parent / "results" / "camera.json"
SETUPS = {  # name: (scenario overrides, drone_0 approaches the wall)
    "camera off": ({"camera.enabled": False, "requests.0.wall_standoff_m": 0.0, "requests.0.position_m": [30.0, 16.0]}, False),
    "camera on, no approach": ({}, False),
    "camera on, approach (shipped)": ({}, True),
    "in_observations, approach": ({"camera.in_observations": True}, True),
}  # fmt: skip


def _scenario(extra: dict) -> Scenario:
    base = {"drones.0.start_m": [29.0, 16.0, 0.1], "max_duration_s": 60.0}
    return Scenario.from_file(SCENARIO).with_overrides({**base, **extra})


def _fly(env, steps: int, approach: bool) -> tuple[float, float]:
    """Take off, then (optionally) start drone_0's approach; return (wall, CPU) seconds of the timed steps."""
    hover0 = np.array([29.0, 16.0, 0.8, 0.0], np.float32)
    hover1 = np.array([6.0, 22.5, 1.8, 0.0], np.float32)
    acts = {"drone_0": hover0, "drone_1": hover1}
    for _ in range(30):
        env.step(acts)
    if approach:
        env.approach_facade("drone_0", "parcel_box")
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        env.step(acts)
    return time.perf_counter() - t0, time.process_time() - c0


def per_frame(width: int, height: int, frames: int) -> dict:
    from swarm.env.delivery import DeliveryEnv

    sc = _scenario({"camera.width_px": width, "camera.height_px": height})
    env = DeliveryEnv(sc)
    env.reset(seed=0)
    phys, cam = env._physics, env._physics.camera
    a = {
        "drone_0": np.array([29.0, 16.0, 0.8, 0.0], np.float32),
        "drone_1": np.array([6.0, 22.5, 1.8, 0.0], np.float32),
    }
    for _ in range(30):
        env.step(a)
    params = fa.FacadeApproach()
    box = env.facade.points["parcel_box"]
    rw, rc, cw, cc, err = [], [], [], [], []
    for _ in range(frames):
        env.step(a)
        phys._frames.pop(0, None)  # a fresh render of this instant
        t0, c0 = time.perf_counter(), time.process_time()
        img = phys.camera_image(0)
        rc.append(time.process_time() - c0)
        rw.append(time.perf_counter() - t0)
        s = env.true_states().array[0]
        t0, c0 = time.perf_counter(), time.process_time()
        d = fa.measure_standoff(img, cam, float(s[2]), float(s[4]), params)
        cc.append(time.process_time() - c0)
        cw.append(time.perf_counter() - t0)
        err.append(np.nan if d is None else d - box.true_standoff_m(s[0:2]))
    return {"resolution": f"{width}x{height}", "frames": frames,
            "render_ms_wall": 1e3 * float(np.median(rw)), "render_ms_cpu": 1e3 * float(np.median(rc)),
            "canny_wall_distance_ms_wall": 1e3 * float(np.median(cw)),
            "canny_wall_distance_ms_cpu": 1e3 * float(np.median(cc)),
            "valid_estimates": int(np.isfinite(err).sum()),
            "estimate_error_m_median_abs": float(np.nanmedian(np.abs(err)))}  # fmt: skip


def slowdown(steps: int) -> list[dict]:
    from swarm.env.delivery import DeliveryEnv

    rows = []
    for name, (extra, approach) in SETUPS.items():
        env = DeliveryEnv(_scenario(extra))
        env.reset(seed=0)
        wall, cpu = _fly(env, steps, approach=approach)
        rendered = env._physics.frames_rendered if env.scenario.camera.enabled else 0
        rows.append({"setup": name, "steps": steps, "ms_per_step_wall": 1e3 * wall / steps,
                     "ms_per_step_cpu": 1e3 * cpu / steps, "frames_rendered": rendered,
                     "approach_outcome": env.facade.summary()[0]["outcome"] if env.facade.approaches else None})  # fmt: skip
    base = rows[0]["ms_per_step_cpu"]
    for r in rows:
        r["cpu_vs_camera_off"] = r["ms_per_step_cpu"] / base
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer frames and steps")
    p.add_argument(
        "--steps", type=int, default=None, help="timed env steps per set-up (default 40; quick 20)"
    )
    args = p.parse_args(argv)
    frames = 10 if args.quick else 25
    steps = args.steps or (20 if args.quick else 40)
    frame_rows = [per_frame(160, 120, frames), per_frame(320, 240, frames)]
    print(
        f"{'resolution':>10} {'render ms (wall/cpu)':>22} {'Canny+distance ms (wall/cpu)':>30} {'estimate m':>11}"
    )
    for r in frame_rows:
        print(f"{r['resolution']:>10} {r['render_ms_wall']:>10.1f} / {r['render_ms_cpu']:<9.1f} "
              f"{r['canny_wall_distance_ms_wall']:>14.2f} / {r['canny_wall_distance_ms_cpu']:<13.2f} "
              f"{r['estimate_error_m_median_abs']:>10.3f}")  # fmt: skip
    slow = slowdown(steps)
    print(
        f"\n{'env set-up (2 drones, 0.1 s steps)':<32} {'ms/step wall':>12} {'ms/step cpu':>12} {'x cpu':>6} {'frames':>7}"
    )
    for r in slow:
        print(f"{r['setup']:<32} {r['ms_per_step_wall']:>12.1f} {r['ms_per_step_cpu']:>12.1f} "
              f"{r['cpu_vs_camera_off']:>6.2f} {r['frames_rendered']:>7d}")  # fmt: skip
    write_json(RESULTS, {"per_frame": frame_rows, "env_slowdown": slow, "quick": args.quick,
                         "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                                     "load_1min": os.getloadavg()[0]}})  # fmt: skip
    print(f"\nwrote {RESULTS.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
