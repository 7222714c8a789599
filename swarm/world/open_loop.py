"""Open-loop flight of one airframe under imposed rotor speeds, through the same Drake plant as the swarm.

:func:`simulate_open_loop` builds the diagram with :func:`swarm.world.plant.make_swarm_diagram` (one drone,
free body, no ground, no wind, no drag, motor dynamics bypassed, so the imposed speeds act at once) and
integrates it with an error-controlled Runge-Kutta 3 integrator (target accuracy ``1e-9``), which makes it
the reference the physics tests and outside checks compare against.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from swarm.errors import SwarmInputError
from swarm.world.airframe import RPM_PER_RAD_S, Airframe

#: The result is sampled at least this often (s).
MAX_SAMPLE_PERIOD_S = 0.01
_STATE_KEYS = ("position", "rpy", "velocity", "body_rates")


@dataclass(frozen=True)
class OpenLoopResult:
    """Sampled trajectory: ``t`` (K,), and (K, 3) ``position`` (m, world), ``rpy`` (rad, ZYX roll-pitch-yaw),
    ``velocity`` (m/s, world frame) and ``body_rates`` (rad/s, body frame)."""

    t: np.ndarray
    position: np.ndarray
    rpy: np.ndarray
    velocity: np.ndarray
    body_rates: np.ndarray


def _rotor_speeds(value, t: float) -> np.ndarray:
    w = np.asarray(value(t) if callable(value) else value, dtype=float).reshape(-1)
    if w.shape != (4,) or not np.all(np.isfinite(w)):
        raise SwarmInputError(
            "rotor_speed_rpm", f"expected 4 finite speeds, got {w!r}", "give a (4,) array in rpm"
        )
    return w / RPM_PER_RAD_S


def simulate_open_loop(
    airframe: Airframe,
    rotor_speed_rpm: np.ndarray | Callable[[float], np.ndarray],
    duration_s: float,
    *,
    initial_state: Mapping[str, np.ndarray] | None = None,
    sample_period_s: float = MAX_SAMPLE_PERIOD_S,
    accuracy: float = 1e-9,
) -> OpenLoopResult:
    """Fly ``airframe`` in free flight under imposed rotor speeds.

    Args:
        airframe: The airframe.
        rotor_speed_rpm: Rotor speeds (rotors 1 front, 2 left, 3 back, 4 right) in rpm: a (4,) array, or a
            callable of time (s) returning one.
        duration_s: Length of the flight.
        initial_state: Any of ``position`` (m), ``rpy`` (rad), ``velocity`` (m/s, world), ``body_rates``
            (rad/s, body frame); missing ones are zero.
        sample_period_s: Sampling period of the result (at most 10 ms).
        accuracy: Integrator target accuracy.

    Returns:
        The sampled trajectory, from 0 to ``duration_s`` inclusive.
    """
    from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

    from swarm.world.plant import make_simulator, make_swarm_diagram, unpack_states

    if not (isinstance(duration_s, int | float) and math.isfinite(duration_s) and duration_s > 0):
        raise SwarmInputError(
            "duration_s", f"must be a positive number, got {duration_s!r}", "give seconds > 0"
        )
    if not 0 < sample_period_s <= MAX_SAMPLE_PERIOD_S:
        raise SwarmInputError(
            "sample_period_s", f"must be in (0, {MAX_SAMPLE_PERIOD_S}]", "sample at least every 10 ms"
        )
    init = dict(initial_state or {})
    unknown = sorted(set(init) - set(_STATE_KEYS))
    if unknown:
        raise SwarmInputError(
            f"initial_state.{unknown[0]}", "unknown key", f"use any of {', '.join(_STATE_KEYS)}"
        )
    for key in init:
        v = np.asarray(init[key], dtype=float)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise SwarmInputError(
                f"initial_state.{key}", f"expected 3 finite numbers, got {init[key]!r}", "give (3,)"
            )
    _rotor_speeds(rotor_speed_rpm, 0.0)  # validate early

    swarm = make_swarm_diagram(
        [airframe],
        [(0.0, 0.0, 0.0)],
        ground=False,
        drag=False,
        wind=None,
        motor_dynamics=False,
        collision="none",
        time_step=0.0,
    )
    builder = DiagramBuilder()
    builder.AddSystem(swarm.diagram)
    if callable(rotor_speed_rpm):

        class _Speeds(LeafSystem):
            def __init__(self) -> None:
                super().__init__()
                self.DeclareVectorOutputPort("rotor_speed_rad_s", 4, self._calc)

            def _calc(self, context, output: BasicVector) -> None:
                output.SetFromVector(_rotor_speeds(rotor_speed_rpm, context.get_time()))

        source = builder.AddSystem(_Speeds())
        builder.Connect(source.get_output_port(0), swarm.diagram.GetInputPort(swarm.command_ports[0]))
    else:
        builder.ExportInput(swarm.diagram.GetInputPort(swarm.command_ports[0]), "rotor_speed_rad_s")
    builder.ExportOutput(swarm.diagram.GetOutputPort("state"), "state")
    root = builder.Build()
    simulator = make_simulator(swarm, integrator="runge_kutta3", step_s=0.01, accuracy=accuracy, diagram=root)
    context = simulator.get_mutable_context()
    if not callable(rotor_speed_rpm):
        root.GetInputPort("rotor_speed_rad_s").FixValue(context, _rotor_speeds(rotor_speed_rpm, 0.0))
    swarm.set_drone_state(
        context,
        0,
        position_m=init.get("position", np.zeros(3)),
        rpy_rad=init.get("rpy", np.zeros(3)),
        velocity_m_s=init.get("velocity", np.zeros(3)),
        body_rates_rad_s=init.get("body_rates", np.zeros(3)),
    )
    simulator.Initialize()
    n = int(math.ceil(duration_s / sample_period_s - 1e-9))
    times = np.linspace(0.0, float(duration_s), n + 1)
    states = np.empty((n + 1, swarm.state_size))
    port = root.GetOutputPort("state")
    for k, t in enumerate(times):
        if t > context.get_time():
            simulator.AdvanceTo(t)
        states[k] = port.Eval(context)
    kin = unpack_states(states)
    return OpenLoopResult(
        t=times,
        position=kin.position_m,
        rpy=kin.rpy_rad,
        velocity=kin.velocity_m_s,
        body_rates=kin.body_rates_rad_s,
    )


__all__ = ["OpenLoopResult", "simulate_open_loop"]
