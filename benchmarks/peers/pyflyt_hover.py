"""PyFlyt hover driver: ``MAQuadXHoverEnv`` (exported as ``MAQuadXHoverEnvV2``; PettingZoo parallel API, PyBullet physics at 240 Hz), every drone in
its flight mode 7 (PyFlyt's own cascaded PID position hold, run at the QuadX's 120 Hz control rate), the agent
stepping at the env's default 40 Hz, each drone told to hold its start point 1 m up.

Runs in the peer's own virtualenv (``python benchmarks/peers.py --install``); prints one JSON line.
"""

from __future__ import annotations

import _common
import numpy as np

PHYSICS_HZ = 240
CONTROL_HZ = 120  # QuadX's control loop (the aviary steps physics_hz / control_hz physics steps per update)
AGENT_HZ = 40  # MAQuadXHoverEnv's default agent_hz
FLIGHT_MODE = 7  # x, y, yaw, z position setpoint


def main() -> None:
    args = _common.parse_args()
    n = args.drones
    build = _common.Clock()
    from PyFlyt.pz_envs import MAQuadXHoverEnvV2 as MAQuadXHoverEnv

    import_s = build.wall()
    start = np.array([[x, y, 1.0] for x, y in _common.grid_xy(n, args.spacing)])
    dome_m = float(np.linalg.norm(start, axis=1).max()) + 10.0
    env = MAQuadXHoverEnv(
        start_pos=start, start_orn=np.zeros_like(start), flight_mode=FLIGHT_MODE, flight_dome_size=dome_m,
        max_duration_seconds=args.seconds + 10.0, agent_hz=AGENT_HZ,
    )  # fmt: skip
    env.reset(seed=0)
    build_s = build.wall()
    actions = {f"uav_{i}": np.array([start[i, 0], start[i, 1], 0.0, start[i, 2]]) for i in range(n)}
    want = int(round(args.seconds * AGENT_HZ))
    t0 = env.aviary.elapsed_time
    run = _common.Clock()
    steps = 0
    while steps < want and env.agents and run.wall() < args.wall_cap:
        env.step({a: actions[a] for a in env.agents})
        steps += 1
    wall, cpu = run.wall(), run.cpu()
    sim_s = float(env.aviary.elapsed_time - t0)
    pos = np.array([env.aviary.state(i)[-1] for i in range(n)])
    alive = len(env.agents)
    env.close()
    _common.emit({
        "peer": "pyflyt",
        "drones": n,
        "physics_hz": PHYSICS_HZ,
        "control_hz": CONTROL_HZ,
        "agent_hz": AGENT_HZ,
        "config": f"MAQuadXHoverEnv, PyBullet {PHYSICS_HZ} Hz, QuadX flight mode {FLIGHT_MODE} (PID position hold) "
        f"at {CONTROL_HZ} Hz, agent at {AGENT_HZ} Hz, hold start point 1 m up",
        "import_s": import_s,
        "build_s": build_s,
        "sim_s": sim_s,
        "sim_s_from_steps": steps / AGENT_HZ,
        "wall_s": wall,
        "cpu_s": cpu,
        "steps": steps,
        "capped": steps < want and alive == n,
        "agents_alive": alive,
        "max_setpoint_error_m": float(np.linalg.norm(pos - start, axis=1).max()),
    })  # fmt: skip


if __name__ == "__main__":
    main()
