"""crazyflow hover driver: one world of N drones (``Sim(n_worlds=1, n_drones=N)``), its default first-principles
JAX dynamics integrated at 500 Hz (explicit Euler), its ``state`` controller (the Mellinger controller of the
Crazyflie firmware) at 100 Hz, every drone told to hold a point 1 m above its start (crazyflow's own grid).

The JAX compilation of the step (the first call) is timed apart as ``compile_s``. MuJoCo (MJX) serves only
contact queries and rendering, neither of which the step asks for. Runs in the peer's own virtualenv
(``python benchmarks/peers.py --install``); prints one JSON line.
"""

from __future__ import annotations

import _common
import numpy as np

PHYSICS_HZ = 500
CONTROL_HZ = 100


def main() -> None:
    args = _common.parse_args()
    n = args.drones
    build = _common.Clock()
    import jax
    from crazyflow import Sim

    import_s = build.wall()
    sim = Sim(n_worlds=1, n_drones=n, control="state", freq=PHYSICS_HZ, state_freq=CONTROL_HZ)
    sim.reset()
    start = np.asarray(sim.data.states.pos)[0].copy()  # (n, 3)
    build_s = build.wall()
    target = start + np.array([0.0, 0.0, 1.0])
    cmd = np.zeros((1, n, 16))
    cmd[0, :, 0:3] = target
    cmd[0, :, 12] = 1.0  # qw: level, yaw 0
    substeps = PHYSICS_HZ // CONTROL_HZ
    jit = _common.Clock()
    sim.state_control(cmd)
    sim.step(substeps)
    jax.block_until_ready(sim.data.states.pos)
    compile_s = jit.wall()  # the first control period: tracing and XLA compilation of the step (1 period)
    want = int(round(args.seconds * CONTROL_HZ))
    run = _common.Clock()
    steps = 0
    while steps < want and run.wall() < args.wall_cap:
        sim.state_control(cmd)
        sim.step(substeps)
        steps += 1
        if steps % 50 == 0:
            jax.block_until_ready(sim.data.states.pos)
    jax.block_until_ready(sim.data.states.pos)
    wall, cpu = run.wall(), run.cpu()
    pos = np.asarray(sim.data.states.pos)[0]
    sim_time = float(np.asarray(sim.time).ravel()[0])
    sim.close()
    _common.emit({
        "peer": "crazyflow",
        "drones": n,
        "physics_hz": PHYSICS_HZ,
        "control_hz": CONTROL_HZ,
        "config": f"Sim(n_worlds=1, n_drones={n}), first_principles dynamics, Euler at {PHYSICS_HZ} Hz, "
        f"state (Mellinger) control at {CONTROL_HZ} Hz, JAX on CPU, hold 1 m above start",
        "import_s": import_s,
        "build_s": build_s,
        "compile_s": compile_s,
        "sim_s": steps / CONTROL_HZ,
        "sim_time_reported_s": sim_time,
        "wall_s": wall,
        "cpu_s": cpu,
        "steps": steps,
        "capped": steps < want,
        "max_setpoint_error_m": float(np.linalg.norm(pos - target, axis=1).max()),
        "jax": jax.__version__,
    })  # fmt: skip


if __name__ == "__main__":
    main()
