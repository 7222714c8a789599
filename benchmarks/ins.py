"""INS speed: cost per drone-step of the batched predict and of each update, and of one camera landmark frame.

Run: ``.venv/bin/python benchmarks/ins.py [--quick]``. Prints a table (microseconds per call and per drone)
for N = 10, 100, 1000 drones and writes ``benchmarks/results/ins.json``. ``--quick`` repeats fewer times.
Medians of the repeats, CPU time (steadier on a shared machine) and wall time; one BLAS thread.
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

from swarm.agents.estimation import (  # noqa: E402
    InsConfig,
    ins_init,
    ins_predict,
    update_baro_altitude,
    update_landmark_bearings,
    update_mag_heading,
    update_position,
    update_velocity,
)
from swarm.io import write_json  # noqa: E402
from swarm.world.camera_landmarks import Boxes, CameraLandmarkConfig, observe_landmarks, scene_landmarks  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "ins.json"


class _Box:
    def __init__(self, c, size):
        self.center_m, self.size_m, self.yaw_deg = c, size, 0.0


def _median_us(fn, repeats: int) -> tuple[float, float]:
    """Median wall and median CPU time of one call (us). On a shared machine the CPU time is the steadier."""
    fn()  # warm-up
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - t0)
    return 1e6 * float(np.median(wall)), 1e6 * float(np.median(cpu))


def bench(n: int, repeats: int, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    cfg = InsConfig()
    st = ins_init(rng.uniform(-50, 50, (n, 3)), rng.uniform(-3, 3, n), cfg)
    acc = np.array([0.0, 0.0, 9.80665]) + rng.normal(0, 0.3, (n, 3))
    gyr = rng.normal(0, 0.1, (n, 3))
    K = 8
    lms = st.position_m[:, None, :] + rng.normal(0, 10, (n, K, 3))
    az, el = rng.uniform(-0.5, 0.5, (n, K)), rng.uniform(-0.3, 0.3, (n, K))
    rng_m = rng.uniform(3, 15, (n, K))
    valid = rng.random((n, K)) < 0.75
    cases = {
        "predict (IMU step)": lambda: ins_predict(st, acc, gyr, 0.01, cfg),
        "baro altitude (1 row)": lambda: update_baro_altitude(st, st.position_m[:, 2], 0.1),
        "mag heading (1 row)": lambda: update_mag_heading(st, np.zeros(n), 1e-3),
        "position fix k=2": lambda: update_position(st, st.position_m[:, :2], 0.04 * np.eye(2)),
        "velocity (zero-vel, 3 rows)": lambda: update_velocity(st, np.zeros((n, 3)), 1e-3),
        f"landmarks K={K} az/el/range (24 rows)": lambda: update_landmark_bearings(
            st, lms, az, el, 5e-3, valid, range_m=rng_m, range_sigma_m=0.2
        ),
    }
    # a camera frame: a 4 x 4 block city, its 128 corners and 200 lamp posts, drones at 8 m
    boxes = Boxes.from_buildings(
        [_Box((x, y), (10.0, 10.0, 20.0)) for x in (-60, -20, 20, 60) for y in (-60, -20, 20, 60)]
    )
    scene = scene_landmarks(boxes, lamp_posts_xy=rng.uniform(-80, 80, (200, 2)))
    pos = np.column_stack([rng.uniform(-80, 80, (n, 2)), np.full(n, 8.0)])
    R = np.broadcast_to(np.eye(3), (n, 3, 3))
    cam = CameraLandmarkConfig()
    cases[f"camera frame ({len(scene)} landmarks, {len(boxes)} boxes)"] = lambda: observe_landmarks(
        cam, scene, boxes, pos, R, rng
    )
    rows = []
    for name, fn in cases.items():
        wall, cpu = _median_us(fn, repeats)
        rows.append(
            {
                "n": n,
                "operation": name,
                "cpu_us_per_call": cpu,
                "cpu_us_per_drone": cpu / n,
                "wall_us_per_call": wall,
                "wall_us_per_drone": wall / n,
            }
        )
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    args = parser.parse_args()
    rows = []
    for n in (10, 100, 1000):
        rows += bench(n, repeats=(5 if args.quick else 30) if n == 1000 else (20 if args.quick else 100))
    print(f"{'operation':<44}{'N':>6}{'cpu us/call':>12}{'cpu us/drone':>13}{'wall us/drone':>14}")
    for r in rows:
        print(
            f"{r['operation']:<44}{r['n']:>6}{r['cpu_us_per_call']:>12.1f}{r['cpu_us_per_drone']:>13.2f}"
            f"{r['wall_us_per_drone']:>14.2f}"
        )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    write_json(
        RESULTS,
        {
            "machine": {
                "python": platform.python_version(),
                "processor": platform.processor(),
                "cpus": os.cpu_count(),
                "load_average_1min": load,
                "quick": args.quick,
            },
            "rows": rows,
        },
    )
    print(f"\nload average {load:.1f}; wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
