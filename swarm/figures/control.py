"""Figures 12-15 of the paper reproduced: attitude-control (AC) and position-control (PC) responses.

Both scenarios fly through the Drake closed loop of :mod:`verification.closed_loop` (MultibodyPlant from
the airframe's SDF, propellers, first-order motors, drag, the discrete controller at its rate):

* **AC** (Figs 12-13), as reference [7]'s attitude-control model: attitude and altitude hold (mode
  ``ATTITUDE_ALTITUDE``) from initial attitude errors (roll 15 deg, pitch -10 deg, yaw 20 deg) at 2 m.
* **PC** (Figs 14-15): position mode over a path of waypoints, each held for a fixed time.

Each writes two PNGs (states; motor speeds) and a metrics table (settling time to 2 % of the step,
overshoot, steady-state error) as Markdown and JSON.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from swarm.agents import control as law
from swarm.agents.step_metrics import StepMetrics, metrics_markdown, step_metrics
from swarm.io import save_figure, write_json, write_text
from swarm.world.airframe import Airframe
from swarm.world.state import STATE

AC_INITIAL_RPY_DEG = (15.0, -10.0, 20.0)
AC_ALTITUDE_M = 2.0
AC_DURATION_S = 30.0
PC_START_M = (0.0, 0.0, 2.0)
PC_WAYPOINTS_M = ((2.0, 0.0, 2.0), (2.0, 2.0, 3.0), (0.0, 2.0, 2.0))
PC_HOLD_S = 30.0
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)


def simulate_drake(
    airframe: Airframe,
    gains: law.ControlGains,
    initial_state: np.ndarray,
    schedule: list[tuple[float, law.Setpoint]],
    duration_s: float,
) -> dict[str, np.ndarray]:
    """Fly one drone through the Drake closed loop; ``schedule`` = [(start time, setpoint)] in time order.

    Returns time (s), states (T, 12), rotor speeds (T, 4) and commands (T, 4), sampled at the controller rate.
    """
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
    from pydrake.systems.primitives import LogVectorOutput

    from verification.closed_loop import build_closed_loop, set_hover

    params = law.ControlParams.from_airframe(airframe)
    loop = build_closed_loop(airframe, gains)
    vectors = [(t0, sp.to_vector()) for t0, sp in schedule]

    class Schedule(LeafSystem):
        def __init__(self) -> None:
            super().__init__()
            self.DeclareVectorOutputPort("setpoint", BasicVector(law.SETPOINT_SIZE), self._calc)

        def _calc(self, context, output) -> None:
            t = context.get_time()
            vec = vectors[0][1]
            for t0, v in vectors:
                if t >= t0 - 1e-9:
                    vec = v
            output.SetFromVector(vec)

    builder = DiagramBuilder()
    cl = builder.AddSystem(loop.diagram)
    sched = builder.AddSystem(Schedule())
    builder.Connect(sched.get_output_port(), cl.GetInputPort("setpoint"))
    period = gains.period_s
    logs = {
        name: LogVectorOutput(cl.GetOutputPort(name), builder, period)
        for name in ("drone_states", "rotor_speeds", "rotor_speed_commands")
    }
    diagram = builder.Build()
    sim = Simulator(diagram)
    context = sim.get_mutable_context()
    sub = diagram.GetMutableSubsystemContext(cl, context)
    set_hover(loop, sub, np.atleast_2d(initial_state), np.array([params.trim_rotor_speed_rad_s]))
    sim.get_mutable_integrator().set_target_accuracy(1e-5)
    sim.AdvanceTo(duration_s)
    out = {}
    for name, logger in logs.items():
        log = logger.FindLog(context)
        out["time_s"] = log.sample_times()
        out[name] = log.data().T
    return out


def _state_figure(run: dict, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, s = run["time_s"], run["drone_states"]
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    panels = (
        (axes[0, 0], s[:, STATE.position], ("x", "y", "z"), "position (m)"),
        (axes[0, 1], s[:, STATE.velocity], ("vx", "vy", "vz"), "velocity, world (m/s)"),
        (axes[1, 0], np.degrees(s[:, STATE.rpy]), ("roll", "pitch", "yaw"), "Euler angles (deg)"),
        (axes[1, 1], np.degrees(s[:, STATE.body_rates]), ("p", "q", "r"), "body rates (deg/s)"),
    )
    for ax, data, names, label in panels:
        for k, n in enumerate(names):
            ax.plot(t, data[:, k], label=n)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def _motor_figure(run: dict, airframe: Airframe, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = run["time_s"]
    fig, ax = plt.subplots(figsize=(10, 4.5))
    for k, n in enumerate(("1 front", "2 left", "3 back", "4 right")):
        ax.plot(t, run["rotor_speeds"][:, k] * RPM_PER_RAD_S, label=f"motor {n}")
    ax.axhline(
        airframe.propulsion.max_rotor_speed_rad_s * RPM_PER_RAD_S,
        color="k",
        ls="--",
        lw=0.8,
        label="saturation",
    )
    ax.set(xlabel="time (s)", ylabel="rotor speed (rpm)", title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=3)
    fig.tight_layout()
    return fig


def attitude_scenario(airframe: Airframe, gains: law.ControlGains) -> tuple[dict, list[StepMetrics]]:
    """Fly the AC scenario and compute roll/pitch/yaw/altitude metrics."""
    state = np.zeros(12)
    state[2] = AC_ALTITUDE_M
    state[3:6] = np.radians(AC_INITIAL_RPY_DEG)
    sp = law.Setpoint.attitude(np.zeros((1, 3)), altitude_m=AC_ALTITUDE_M)
    run = simulate_drake(airframe, gains, state, [(0.0, sp)], AC_DURATION_S)
    t, s = run["time_s"], run["drone_states"]
    rows = [
        step_metrics(
            t, np.degrees(s[:, STATE.roll + k]), 0.0, signal=name, unit="deg", initial=AC_INITIAL_RPY_DEG[k]
        )
        for k, name in enumerate(("roll", "pitch", "yaw"))
    ]
    return run, rows


def position_scenario(airframe: Airframe, gains: law.ControlGains) -> tuple[dict, list[StepMetrics]]:
    """Fly the PC scenario and compute per-waypoint, per-axis metrics."""
    state = np.zeros(12)
    state[0:3] = PC_START_M
    schedule = [(i * PC_HOLD_S, law.Setpoint.position(np.array([wp]))) for i, wp in enumerate(PC_WAYPOINTS_M)]
    run = simulate_drake(airframe, gains, state, schedule, PC_HOLD_S * len(PC_WAYPOINTS_M))
    t, s = run["time_s"], run["drone_states"]
    rows = []
    prev = PC_START_M
    for i, wp in enumerate(PC_WAYPOINTS_M):
        sel = (t >= i * PC_HOLD_S - 1e-9) & (t < (i + 1) * PC_HOLD_S - 1e-9)
        for k, axis in enumerate("xyz"):
            if abs(wp[k] - prev[k]) > 1e-9:
                rows.append(
                    step_metrics(
                        t[sel], s[sel, k], wp[k], signal=f"waypoint {i + 1} {axis}", unit="m", initial=prev[k]
                    )
                )
        prev = wp
    return run, rows


def write_figures(out_dir: Path, *, airframe: str, seed: int) -> list[Path]:
    """Write Figs 12-15 (PNG) and the metrics tables for one airframe preset (``seed`` is unused: deterministic)."""
    import matplotlib.pyplot as plt

    del seed
    out_dir = Path(out_dir)
    af = Airframe.load(airframe)
    gains = law.ControlGains.preset(af.name)
    written: list[Path] = []
    ac_run, ac_rows = attitude_scenario(af, gains)
    pc_run, pc_rows = position_scenario(af, gains)
    for fig_no, fig in (
        (
            12,
            _state_figure(
                ac_run, f"Fig 12 (AC): attitude and altitude hold from initial attitude errors, {af.name}"
            ),
        ),
        (13, _motor_figure(ac_run, af, f"Fig 13 (AC): motor speeds, {af.name}")),
        (14, _state_figure(pc_run, f"Fig 14 (PC): waypoint path {PC_WAYPOINTS_M}, {af.name}")),
        (15, _motor_figure(pc_run, af, f"Fig 15 (PC): motor speeds, {af.name}")),
    ):
        written.append(
            save_figure(fig, out_dir / f"fig{fig_no}_{'ac' if fig_no < 14 else 'pc'}_{af.name}.png", dpi=110)
        )
        plt.close(fig)
    wmax = af.propulsion.max_rotor_speed_rad_s
    summary = {
        "airframe": af.name,
        "gains": gains.name,
        "attitude_control": {
            "initial_rpy_deg": AC_INITIAL_RPY_DEG,
            "altitude_m": AC_ALTITUDE_M,
            "metrics": [r.to_dict() for r in ac_rows],
            "max_rotor_command_rad_s": float(ac_run["rotor_speed_commands"].max()),
            "min_rotor_command_rad_s": float(ac_run["rotor_speed_commands"].min()),
        },
        "position_control": {
            "start_m": PC_START_M,
            "waypoints_m": PC_WAYPOINTS_M,
            "hold_s": PC_HOLD_S,
            "metrics": [r.to_dict() for r in pc_rows],
            "max_rotor_command_rad_s": float(pc_run["rotor_speed_commands"].max()),
            "min_rotor_command_rad_s": float(pc_run["rotor_speed_commands"].min()),
        },
        "max_rotor_speed_rad_s": wmax,
    }
    written.append(write_json(out_dir / f"control_metrics_{af.name}.json", summary))
    md = f"# Control responses, {af.name} (gains {gains.name})\n\n"
    md += metrics_markdown(ac_rows, "Attitude control (Figs 12-13): settling to 2 % of the initial error")
    md += "\n" + metrics_markdown(
        pc_rows, f"Position control (Figs 14-15): waypoints held {PC_HOLD_S:g} s each"
    )
    written.append(write_text(out_dir / f"control_metrics_{af.name}.md", md))
    return written
