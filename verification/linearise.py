"""Linearisations of the closed loop about hover.

* :func:`drake_closed_loop` — ``pydrake.systems.primitives.Linearize`` of the Drake diagram (plant on a
  ``RpyFloatingJoint``, propellers, motors, drag, and the continuous-time equivalent of the controller).
* :func:`drake_plant` — the open loop (rotor speed commands in, controller measurement out), from Drake too.
* :func:`finite_difference_closed_loop` — central differences of the project's own pure dynamics
  (:mod:`swarm.world.rigid_body`) and control law; the tests hold its eigenvalues equal to Drake's.
* :func:`controller_model` — the controller as a linear system from the measurement and six break-point
  injections (roll and pitch commands; altitude, roll, pitch, yaw channels) to the rotor commands and the six
  break-point signals, continuous-time (integrators and filters as ODEs) or discrete (the update at the
  controller period).
* :func:`sampled_data_closed_loop` — the digital loop: plant sampled with a zero-order hold at the controller
  period (``scipy.signal.cont2discrete``) closed with the discrete controller.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import cont2discrete

from swarm.agents import control as law
from swarm.world import rigid_body as rb_mod
from swarm.world.airframe import Airframe

#: Hover altitude used for linearisation (m); the dynamics do not depend on it (no ground in the model).
HOVER_ALTITUDE_M = 5.0
#: Names of the six loop break points, the order of the injections.
BREAK_POINTS = ("y position (roll command)", "x position (pitch command)", "altitude", "roll", "pitch", "yaw")
BREAK_KEYS = ("roll_command", "pitch_command", "altitude", "roll", "pitch", "yaw")


@dataclass(frozen=True)
class LinearModel:
    """``x' = A x + B u``, ``y = C x + D u`` (or ``x[k+1] = ...`` when ``dt`` is set)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float | None = None


@dataclass(frozen=True)
class HoverPoint:
    """The equilibrium: drone state (1, 12), trim rotor speeds (1, 4), controller integrators and filters."""

    setpoint: law.Setpoint
    states: np.ndarray
    rotors: np.ndarray
    integrator: np.ndarray
    filtered: np.ndarray


def hover_point(airframe: Airframe, mode: law.Mode = law.Mode.POSITION) -> HoverPoint:
    """Hover at :data:`HOVER_ALTITUDE_M` with the setpoint there (position or attitude-altitude mode)."""
    pos = np.array([[0.0, 0.0, HOVER_ALTITUDE_M]])
    if mode == law.Mode.POSITION:
        sp = law.Setpoint.position(pos)
    elif mode == law.Mode.ATTITUDE_ALTITUDE:
        sp = law.Setpoint.attitude(np.zeros((1, 3)), altitude_m=HOVER_ALTITUDE_M)
    else:
        raise ValueError(f"no hover linearisation for mode {mode!r}")
    params = law.ControlParams.from_airframe(airframe)
    states = rb_mod.hover_state(1, pos[0])
    filtered = law.measured_loops(states)
    return HoverPoint(sp, states, np.array([params.trim_rotor_speed_rad_s]), np.zeros((1, 4)), filtered)


def drake_closed_loop(
    airframe: Airframe, gains: law.ControlGains, mode: law.Mode = law.Mode.POSITION
) -> np.ndarray:
    """State matrix of the Drake closed loop with the continuous-time controller, linearised at hover."""
    from pydrake.systems.primitives import Linearize

    from verification.closed_loop import build_closed_loop, set_hover

    hp = hover_point(airframe, mode)
    handles = build_closed_loop(airframe, gains, continuous=True, setpoint=hp.setpoint)
    context = handles.diagram.CreateDefaultContext()
    set_hover(handles, context, hp.states, hp.rotors)
    ctrl_ctx = handles.diagram.GetMutableSubsystemContext(handles.controller, context)
    ctrl_ctx.SetContinuousState(np.concatenate([hp.integrator, hp.filtered], axis=1).reshape(-1))
    residual = np.abs(handles.diagram.EvalTimeDerivatives(context).CopyToVector()).max()
    if residual > 1e-6:
        raise RuntimeError(f"hover is not an equilibrium of the Drake closed loop (residual {residual:.2e})")
    lin = Linearize(handles.diagram, context, equilibrium_check_tolerance=1e-6)
    return np.array(lin.A())


def drake_plant(airframe: Airframe) -> LinearModel:
    """Open loop (plant, propellers, motors, drag) linearised at hover: rotor commands -> drone states."""
    from pydrake.systems.primitives import Linearize

    from verification.closed_loop import build_plant, set_hover

    hp = hover_point(airframe)
    handles = build_plant(airframe)
    context = handles.diagram.CreateDefaultContext()
    set_hover(handles, context, hp.states, hp.rotors)
    handles.diagram.GetInputPort("rotor_speed_commands").FixValue(context, hp.rotors[0])
    lin = Linearize(handles.diagram, context, equilibrium_check_tolerance=1e-6)
    return LinearModel(np.array(lin.A()), np.array(lin.B()), np.array(lin.C()), np.array(lin.D()))


def _jacobian(f, x0: np.ndarray, rel_step: float = 1e-6) -> np.ndarray:
    f0 = np.asarray(f(x0))
    jac = np.zeros((f0.size, x0.size))
    for i in range(x0.size):
        h = rel_step * max(1.0, abs(x0[i]))
        e = np.zeros_like(x0)
        e[i] = h
        jac[:, i] = (np.asarray(f(x0 + e)) - np.asarray(f(x0 - e))) / (2 * h)
    return jac


def closed_loop_vector_field(airframe: Airframe, gains: law.ControlGains, hp: HoverPoint):
    """``f(x)`` of the pure continuous closed loop; x = [state (12), rotors (4), integrators (4), filters (4)]."""
    rb = rb_mod.RigidBodyParams.from_airframe(airframe)
    params = law.ControlParams.from_airframe(airframe)

    def f(x: np.ndarray) -> np.ndarray:
        s, w, integ, filt = x[None, :12], x[None, 12:16], x[None, 16:20], x[None, 20:24]
        cmd, d_int, d_filt = law.continuous_dynamics(gains, params, integ, filt, s, hp.setpoint)
        return np.concatenate(
            [
                rb_mod.state_derivative(rb, s, w)[0],
                rb_mod.motor_derivative(rb, w, cmd)[0],
                d_int[0],
                d_filt[0],
            ]
        )

    x0 = np.concatenate([hp.states[0], hp.rotors[0], hp.integrator[0], hp.filtered[0]])
    return f, x0


def finite_difference_closed_loop(
    airframe: Airframe, gains: law.ControlGains, mode: law.Mode = law.Mode.POSITION
) -> np.ndarray:
    """State matrix of the pure numpy closed loop (continuous controller) by central differences."""
    f, x0 = closed_loop_vector_field(airframe, gains, hover_point(airframe, mode))
    residual = np.abs(f(x0)).max()
    if residual > 1e-8:
        raise RuntimeError(f"hover is not an equilibrium of the pure closed loop (residual {residual:.2e})")
    return _jacobian(f, x0)


def controller_model(
    airframe: Airframe, gains: law.ControlGains, *, discrete: bool, mode: law.Mode = law.Mode.POSITION
) -> LinearModel:
    """The linearised controller: inputs [measurement (12), injections (6)], outputs [rotor commands (4),
    break-point signals (6)]; state = integrators and filters (8)."""
    hp = hover_point(airframe, mode)
    params = law.ControlParams.from_airframe(airframe)
    xc0 = np.concatenate([hp.integrator[0], hp.filtered[0]])
    u0 = np.concatenate([hp.states[0], np.zeros(6)])

    def signals(xc, u):
        integ, filt, y, d = xc[None, :4], xc[None, 4:], u[None, :12], u[None, 12:]
        cs = law.ControllerState.settled(integ, filt, hp.setpoint)
        cmd, err, _, tel = law.evaluate(gains, params, cs, y, hp.setpoint, d, continuous=not discrete)
        breaks = np.concatenate([tel.attitude_command_rad[0], tel.channels_pct[0]])
        if discrete:
            new, _ = law.step(gains, params, cs, y, hp.setpoint, d)
            nxt = np.concatenate([new.integrator[0], new.filtered[0]])
        else:
            _, d_int, d_filt = law.continuous_dynamics(gains, params, integ, filt, y, hp.setpoint, d)
            nxt = np.concatenate([d_int[0], d_filt[0]])
        return nxt, np.concatenate([cmd[0], breaks])

    z0 = np.concatenate([xc0, u0])
    jx = _jacobian(lambda z: signals(z[:8], z[8:])[0], z0)
    jy = _jacobian(lambda z: signals(z[:8], z[8:])[1], z0)
    return LinearModel(jx[:, :8], jx[:, 8:], jy[:, :8], jy[:, 8:], gains.period_s if discrete else None)


@dataclass(frozen=True)
class LoopModel:
    """A closed loop with break-point injections ``d`` in and break-point signals ``s`` out."""

    A: np.ndarray
    B: np.ndarray  # from d
    C: np.ndarray  # to s
    D: np.ndarray
    dt: float | None


def close_loop(plant: LinearModel, ctrl: LinearModel) -> LoopModel:
    """Interconnect plant (u -> y, no feedthrough) and controller ([y, d] -> [u, s])."""
    if np.abs(plant.D).max() > 0:
        raise ValueError("the plant model must have no feedthrough")
    ny = plant.C.shape[0]
    bc_y, bc_d = ctrl.B[:, :ny], ctrl.B[:, ny:]
    cu, cs = ctrl.C[:4], ctrl.C[4:]
    du_y, du_d = ctrl.D[:4, :ny], ctrl.D[:4, ny:]
    ds_y, ds_d = ctrl.D[4:, :ny], ctrl.D[4:, ny:]
    a = np.block(
        [
            [plant.A + plant.B @ du_y @ plant.C, plant.B @ cu],
            [bc_y @ plant.C, ctrl.A],
        ]
    )
    b = np.vstack([plant.B @ du_d, bc_d])
    c = np.hstack([ds_y @ plant.C, cs])
    return LoopModel(a, b, c, ds_d, ctrl.dt)


def sample_plant(plant: LinearModel, dt: float) -> LinearModel:
    """Zero-order-hold discretisation of the plant at the controller period."""
    ad, bd, cd, dd, _ = cont2discrete((plant.A, plant.B, plant.C, plant.D), dt, method="zoh")
    return LinearModel(ad, bd, cd, dd, dt)


def sampled_data_closed_loop(plant: LinearModel, airframe: Airframe, gains: law.ControlGains) -> LoopModel:
    """The digital closed loop: ZOH plant at the controller period with the discrete controller."""
    return close_loop(sample_plant(plant, gains.period_s), controller_model(airframe, gains, discrete=True))


def continuous_loop(plant: LinearModel, airframe: Airframe, gains: law.ControlGains) -> LoopModel:
    """The continuous-time closed loop assembled from Drake's plant and the controller's linearisation."""
    return close_loop(plant, controller_model(airframe, gains, discrete=False))


def eigenvalue_mismatch(a: np.ndarray, b: np.ndarray) -> float:
    """Largest relative distance between two eigenvalue sets after optimal one-to-one matching."""
    from scipy.optimize import linear_sum_assignment

    a, b = np.asarray(a), np.asarray(b)
    cost = np.abs(a[:, None] - b[None, :])
    rows, cols = linear_sum_assignment(cost)
    return float(np.max(cost[rows, cols] / np.maximum(np.abs(a[rows]), 1e-12)))
