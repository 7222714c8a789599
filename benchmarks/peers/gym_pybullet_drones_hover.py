"""gym-pybullet-drones hover driver: ``CtrlAviary`` (PyBullet physics at 240 Hz), one ``DSLPIDControl`` per drone at
48 Hz (the rates of its ``examples/pid.py``), Crazyflie CF2X, every drone held 1 m above its start.

Runs in the peer's own virtualenv (``python benchmarks/peers.py --install``); prints one JSON line.
"""

from __future__ import annotations

import _common
import numpy as np

PHYSICS_HZ = 240
CONTROL_HZ = 48


def main() -> None:
    args = _common.parse_args()
    n = args.drones
    build = _common.Clock()
    from gym_pybullet_drones.control.DSLPIDControl import DSLPIDControl
    from gym_pybullet_drones.envs.CtrlAviary import CtrlAviary
    from gym_pybullet_drones.utils.enums import DroneModel, Physics

    import_s = build.wall()
    start = np.array([[x, y, 0.1] for x, y in _common.grid_xy(n, args.spacing)])
    target = start + np.array([0.0, 0.0, 0.9])
    env = CtrlAviary(
        drone_model=DroneModel.CF2X, num_drones=n, initial_xyzs=start, physics=Physics.PYB,
        pyb_freq=PHYSICS_HZ, ctrl_freq=CONTROL_HZ, gui=False, record=False, obstacles=False, user_debug_gui=False,
    )  # fmt: skip
    ctrl = [DSLPIDControl(drone_model=DroneModel.CF2X) for _ in range(n)]
    obs, _ = env.reset(seed=0)
    build_s = build.wall()
    act = np.zeros((n, 4))
    dt = env.CTRL_TIMESTEP
    want = int(round(args.seconds * CONTROL_HZ))
    run = _common.Clock()
    steps = 0
    while steps < want and run.wall() < args.wall_cap:
        obs, *_ = env.step(act)
        for j in range(n):
            act[j], _, _ = ctrl[j].computeControlFromState(
                control_timestep=dt, state=obs[j], target_pos=target[j]
            )
        steps += 1
    wall, cpu = run.wall(), run.cpu()
    err = np.linalg.norm(obs[:, 0:3] - target, axis=1)
    env.close()
    _common.emit({
        "peer": "gym-pybullet-drones",
        "drones": n,
        "physics_hz": PHYSICS_HZ,
        "control_hz": CONTROL_HZ,
        "config": f"CtrlAviary CF2X, Physics.PYB at {PHYSICS_HZ} Hz, DSLPIDControl per drone at {CONTROL_HZ} Hz, "
        "hold 1 m above start",
        "import_s": import_s,
        "build_s": build_s,
        "sim_s": steps / CONTROL_HZ,
        "wall_s": wall,
        "cpu_s": cpu,
        "steps": steps,
        "capped": steps < want,
        "max_setpoint_error_m": float(err.max()),
    })  # fmt: skip


if __name__ == "__main__":
    main()
