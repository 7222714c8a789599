"""Real-time factor of the Drake swarm world: N drones hovering under a vectorised altitude hold at 100 Hz.

Run: ``.venv/bin/python benchmarks/physics.py`` (writes ``benchmarks/results/physics.json``).

Each drone is the ``seed`` airframe on a 3 m grid at 2 m altitude in gusty wind (steady 2 m/s plus 0.5 m/s
gusts, drag on), with the ground, proxy collision geometry and the motor bank: the full world, no viewer.
One Python ``LeafSystem`` reads every drone's state at once at 100 Hz and sets all rotor commands
(``w = w_hover sqrt(1 + (kp (z_ref - z) - kd v_z) / g)``). The real-time factor is simulated seconds per
wall-clock second after a 0.5 s warm-up, best of ``--repeats`` runs (``RTF/cpu`` divides by the process's CPU time instead, which is
less sensitive to other jobs on a shared machine; the 1-minute load average is recorded with each row).
The default plant is the discrete SAP plant at 10 ms (its default step); ``--continuous`` adds the continuous plant with fixed
semi-explicit Euler steps of 4 ms. Two actuations of the discrete plant are timed: ``systems`` (the motor bank
at 4 ms, ``Propeller`` and aerodynamics as diagram systems, the controller a ``LeafSystem`` in the same diagram)
and ``external`` (what the env's bridge runs: the plant alone, :class:`swarm.world.actuation.FleetActuation`
and the same altitude hold stepped from Python once per 10 ms period, motors at the plant's step). The bar: gym-pybullet-drones on this machine, 30x (1 drone), 4.3x
(10) and 1.7x (30), aim 10x that.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

PYBULLET_RTF = {1: 30.0, 10: 4.3, 30: 1.7}
SIM_SECONDS = {1: 20.0, 10: 10.0, 30: 5.0, 100: 3.0}


def _controller(n: int, hover: np.ndarray, z_ref: np.ndarray, period_s: float = 0.01):
    from pydrake.systems.framework import LeafSystem

    from swarm.world.airframe import GRAVITY_M_S2

    class AltitudeHold(LeafSystem):
        """Vectorised altitude hold for all drones (state layout of ``swarm.world.plant``)."""

        def __init__(self) -> None:
            super().__init__()
            self._x = self.DeclareVectorInputPort("state", 13 * n)
            idx = self.DeclareDiscreteState(hover.copy())
            self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
            self.DeclareStateOutputPort("rotor_speed_command", idx)

        def _update(self, context, discrete_state) -> None:
            x = self._x.Eval(context).reshape(n, 13)
            accel = 4.0 * (z_ref - x[:, 6]) - 3.0 * x[:, 12]
            scale = np.sqrt(np.clip(1.0 + accel / GRAVITY_M_S2, 0.0, 2.0))
            discrete_state.get_mutable_vector(0).set_value((hover.reshape(n, 4) * scale[:, None]).reshape(-1))

    return AltitudeHold()


def run_case(
    n: int,
    sim_seconds: float,
    *,
    time_step: float = 0.01,  # swarm.world.plant.DEFAULT_STEP_S (not imported at module level)
    integrator: str = "semi_explicit_euler",
    collision: str = "proxy",
    step_s: float = 0.004,
    actuation: str = "systems",
) -> dict:
    from pydrake.systems.framework import DiagramBuilder

    from swarm.world.airframe import Airframe
    from swarm.world.plant import WindParams, make_simulator, make_swarm_diagram, unpack_states

    airframe = Airframe.preset("seed")
    side = int(np.ceil(np.sqrt(n)))
    poses = [(3.0 * (i % side), 3.0 * (i // side), 2.0, 0.0) for i in range(n)]
    if actuation == "external":
        return _run_external(n, sim_seconds, airframe, poses, time_step, collision)
    t0 = time.perf_counter()
    swarm = make_swarm_diagram(
        [airframe] * n,
        poses,
        wind=WindParams(**WIND),
        seed=0,
        command_ports="stacked",
        time_step=time_step,
        collision=collision,
        motor_period_s=step_s,
    )
    builder = DiagramBuilder()
    builder.AddSystem(swarm.diagram)
    ctrl = builder.AddSystem(_controller(n, swarm.hover_rotor_speeds_rad_s, np.full(n, 2.0)))
    builder.Connect(swarm.diagram.GetOutputPort("state"), ctrl.get_input_port(0))
    builder.Connect(ctrl.get_output_port(0), swarm.diagram.GetInputPort("rotor_speed_command"))
    root = builder.Build()
    simulator = make_simulator(swarm, diagram=root, integrator=integrator, step_s=step_s)
    simulator.Initialize()
    build_s = time.perf_counter() - t0
    simulator.AdvanceTo(0.5)
    t1, c1 = time.perf_counter(), time.process_time()
    simulator.AdvanceTo(0.5 + sim_seconds)
    wall, cpu = time.perf_counter() - t1, time.process_time() - c1
    kin = unpack_states(swarm.states(simulator.get_context()))
    return {
        "drones": n,
        "plant": "discrete SAP" if time_step > 0 else "continuous",
        "actuation": "systems",
        "load_average_1min": os.getloadavg()[0],
        "collision": collision,
        "integrator": integrator if time_step == 0 else "none (discrete)",
        "step_s": step_s if time_step == 0 else time_step,
        "sim_seconds": sim_seconds,
        "wall_seconds": wall,
        "build_seconds": build_s,
        "cpu_seconds": cpu,
        "real_time_factor": sim_seconds / wall,
        "cpu_real_time_factor": sim_seconds / cpu,
        "pybullet_rtf": PYBULLET_RTF.get(n),
        "target_rtf": 10.0 * PYBULLET_RTF[n] if n in PYBULLET_RTF else None,
        "max_altitude_error_m": float(np.max(np.abs(kin.position_m[:, 2] - 2.0))),
    }


WIND = dict(steady_m_s=(2.0, 0.0, 0.0), gust_std_m_s=(0.5, 0.5, 0.2), gust_time_constant_s=1.0)


def _run_external(n: int, sim_seconds: float, airframe, poses, time_step: float, collision: str) -> dict:
    """The same hover on the plant alone, its actuation stepped beside it (the env bridge's loop)."""
    from swarm.world.actuation import FleetActuation
    from swarm.world.airframe import GRAVITY_M_S2
    from swarm.world.plant import WindParams, make_simulator, make_swarm_diagram

    t0 = time.perf_counter()
    swarm = make_swarm_diagram(
        [airframe] * n, poses, wind=WindParams(**WIND), seed=0, time_step=time_step, collision=collision,
        actuation="external",
    )  # fmt: skip
    simulator = make_simulator(swarm)
    ctx = simulator.get_mutable_context()
    plant, pctx = swarm.plant, swarm.plant_context(ctx)
    hover = swarm.hover_rotor_speeds_rad_s
    act = FleetActuation(swarm.actuation, seed=0)
    act.set_rotor_speeds(hover)
    value = swarm.diagram.GetInputPort("generalized_force").FixValue(ctx, np.zeros(plant.num_velocities()))
    mutable = value.GetMutableData().get_mutable_value()
    simulator.Initialize()
    q0, v0 = swarm.actuation.q_starts, swarm.actuation.v_starts + swarm.actuation.nq
    build_s = time.perf_counter() - t0

    def run(t_end: float) -> None:
        t = ctx.get_time()
        x = plant.GetPositionsAndVelocities(pctx)
        act.forces(x)  # after that each update gives the next step's force
        while t < t_end - 1e-9:
            accel = 4.0 * (2.0 - x[q0 + 6]) - 3.0 * x[v0 + 5]
            scale = np.sqrt(np.clip(1.0 + accel / GRAVITY_M_S2, 0.0, 2.0))
            cmd = (hover.reshape(n, 4) * scale[:, None]).reshape(-1)
            mutable.SetFromVector(act.force)
            simulator.AdvanceTo(t + time_step)
            x = plant.GetPositionsAndVelocities(pctx)
            act.update(x, t, cmd)
            t = ctx.get_time()

    run(0.5)
    t1, c1 = time.perf_counter(), time.process_time()
    run(0.5 + sim_seconds)
    wall, cpu = time.perf_counter() - t1, time.process_time() - c1
    z = plant.GetPositionsAndVelocities(pctx)[q0 + 6]
    return {
        "drones": n, "plant": "discrete SAP", "actuation": "external", "load_average_1min": os.getloadavg()[0],
        "collision": collision, "integrator": "none (discrete)", "step_s": time_step, "sim_seconds": sim_seconds,
        "wall_seconds": wall, "build_seconds": build_s, "cpu_seconds": cpu, "real_time_factor": sim_seconds / wall,
        "cpu_real_time_factor": sim_seconds / cpu, "pybullet_rtf": PYBULLET_RTF.get(n),
        "target_rtf": 10.0 * PYBULLET_RTF[n] if n in PYBULLET_RTF else None,
        "max_altitude_error_m": float(np.max(np.abs(z - 2.0))),
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drones", type=int, nargs="*", default=[1, 10, 30, 100])
    parser.add_argument(
        "--continuous", action="store_true", help="also time the continuous plant (semi-explicit Euler, 4 ms)"
    )
    parser.add_argument(
        "--repeats", type=int, default=3, help="runs per case; the best is reported (default 3)"
    )
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "physics.json")
    args = parser.parse_args(argv)

    from swarm.io import write_json

    rows = []
    for n in args.drones:
        cases = [(0.01, "systems"), (0.01, "external")] + ([(0.0, "systems")] if args.continuous else [])
        for time_step, actuation in cases:
            runs = [
                run_case(n, SIM_SECONDS.get(n, 3.0), time_step=time_step, actuation=actuation)
                for _ in range(max(1, args.repeats))
            ]
            best = max(runs, key=lambda r: r["real_time_factor"])
            best["cpu_real_time_factor"] = max(r["cpu_real_time_factor"] for r in runs)
            best["repeats"] = len(runs)
            rows.append(best)
    header = (
        f"{'drones':>6} {'plant':>13} {'actuation':>9} {'RTF':>7} {'RTF/cpu':>7} {'pybullet':>8} {'target':>7} {'build s':>8} "
        f"{'alt err m':>9} {'load':>5}"
    )
    print(header)
    for r in rows:
        pb = f"{r['pybullet_rtf']:.1f}" if r["pybullet_rtf"] else "-"
        tg = f"{r['target_rtf']:.0f}" if r["target_rtf"] else "-"
        print(
            f"{r['drones']:>6} {r['plant']:>13} {r['actuation']:>9} {r['real_time_factor']:>7.1f} {r['cpu_real_time_factor']:>7.1f} "
            f"{pb:>8} {tg:>7} {r['build_seconds']:>8.2f} {r['max_altitude_error_m']:>9.4f} "
            f"{r['load_average_1min']:>5.2f}"
        )
    import platform

    write_json(
        args.out,
        {"benchmark": "physics", "machine": platform.processor() or platform.machine(), "rows": rows},
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
