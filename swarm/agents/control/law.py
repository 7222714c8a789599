"""The cascaded PID law itself: pure functions, arrays in, arrays out (see :mod:`swarm.agents.control`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.agents.control.gains import ControlGains
from swarm.agents.control.params import ControlParams
from swarm.agents.control.position import attitude_command, attitude_command_rate, heading_frame
from swarm.agents.control.reference import Reference, references
from swarm.agents.control.setpoint import Mode, Setpoint
from swarm.agents.control.state import ControllerState
from swarm.geometry import wrap_angle
from swarm.world.airframe import GRAVITY_M_S2
from swarm.world.state import STATE


def measured_loops(states: np.ndarray) -> np.ndarray:
    """(N, 4) the inner loops' measurements: z, roll, pitch, yaw."""
    return np.concatenate([states[:, STATE.z, None], states[:, STATE.rpy]], axis=1)


def loop_errors(
    gains: ControlGains, states: np.ndarray, ref: np.ndarray, att_cmd: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4) errors (setpoint minus measurement; yaw wrapped) and the (N, 4) setpoints of the inner loops."""
    target = np.concatenate([ref[:, 2:3], att_cmd, ref[:, 3:4]], axis=1)
    err = target - measured_loops(states)
    err = np.concatenate([err[:, :3], wrap_angle(err[:, 3:4])], axis=1)
    return err, target


def measurement_rate(
    gains: ControlGains, states: np.ndarray, filtered: np.ndarray, *, continuous: bool = False
) -> np.ndarray:
    """(N, 4) filtered derivative of the inner loops' measurements (yaw wrapped).

    Continuous time: ``(y - y_f) / T_f`` with ``y_f' = (y - y_f) / T_f``. Discrete (the update at period
    ``dt``, ``y_f`` advanced by the exact step ``alpha = 1 - exp(-dt / T_f)``): ``alpha (y - y_f) / dt``, which
    reads a ramp's slope exactly (``(y - y_f) / T_f`` would read it ``dt / (alpha T_f)`` times too steep: 1.58
    at ``T_f = dt``) and tends to the continuous form for ``T_f >> dt`` and to the backward difference for
    ``T_f << dt``.
    """
    diff = measured_loops(states) - filtered
    diff = np.concatenate([diff[:, :3], wrap_angle(diff[:, 3:4])], axis=1)
    if continuous:
        return diff / gains.derivative_filter_s
    dt = gains.period_s
    return diff * ((1.0 - math.exp(-dt / gains.derivative_filter_s)) / dt)


def channels(
    gains: ControlGains,
    err: np.ndarray,
    integrator: np.ndarray,
    meas_rate: np.ndarray,
    ref_rate: np.ndarray,
    tilt_rate_ff: np.ndarray | None = None,
) -> np.ndarray:
    """(N, 4) PID outputs (throttle percent) of the altitude, roll, pitch, yaw loops.

    The derivative terms act on the measurement; their setpoint rate is the reference's climb and yaw rates
    and, for roll and pitch, ``tilt_rate_ff`` (N, 2) (the rate of the tilt feed-forward; zero without it).
    """
    k = gains.loop_array()
    tilt_rate = 0.0 * ref_rate[:, :2] if tilt_rate_ff is None else tilt_rate_ff
    setpoint_rate = np.concatenate([ref_rate[:, 2:3], tilt_rate, ref_rate[:, 3:4]], axis=1)
    return k[0] * err + k[1] * integrator + k[2] * (setpoint_rate - meas_rate)


#: How far past 100 % (a share of the throttle range) yaw may push a motor before the collective makes room for
#: it (PX4's multicopter mixer with airmode off: ``mix_yaw`` desaturates yaw against an upper bound of 1.15).
YAW_HEADROOM = 0.15
DESATURATION_EPS = 1e-9  # mixing entries smaller than this do not move a motor


def _trim_and_channels(
    params: ControlParams, v: np.ndarray, sp: Setpoint, mass_kg: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4) per-motor feed-forward throttle and the (N, 4) channels to mix on it (collective zeroed in
    attitude-thrust mode, whose collective is the feed-forward)."""
    if mass_kg is None:
        trim = np.tile(np.array(params.trim_throttle_pct), (sp.n, 1))
    else:
        trim = params.trim_throttle_for_mass(mass_kg)
    thrust_mode = (sp.mode == int(Mode.ATTITUDE_THRUST))[:, None]
    if np.any(thrust_mode):
        trim = np.where(thrust_mode, params.throttle_per_rotor_thrust(sp.thrust_n), trim)
    v = np.concatenate([np.where(thrust_mode, 0.0 * v[:, :1], v[:, :1]), v[:, 1:]], axis=1)
    return trim, v


def mix(params: ControlParams, v: np.ndarray, sp: Setpoint, mass_kg: np.ndarray | None = None) -> np.ndarray:
    """(N, 4) motor throttle percent (unsaturated) from the channel outputs, per mode's feed-forward.

    The hover feed-forward is the airframe's trim, or with ``mass_kg`` (N,) the trim of each drone's current
    mass (:meth:`ControlParams.trim_throttle_for_mass`). This is the plain linear mix (the anti-windup rule reads
    it); the motors are commanded :func:`desaturate`'s throttle.
    """
    return _linear_mix(params, *_trim_and_channels(params, v, sp, mass_kg))


def _linear_mix(params: ControlParams, trim: np.ndarray, v: np.ndarray) -> np.ndarray:
    m = np.array(params.mixing)
    return trim + (((v[:, :1] * m[:, 0] + v[:, 1:2] * m[:, 1]) + v[:, 2:3] * m[:, 2]) + v[:, 3:4] * m[:, 3])


def _desaturation_gain(d: np.ndarray, out: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(N,) the shift along the motor vector ``d`` (4,) that brings the saturated motors of ``out`` (N, 4) back
    to ``[lo, hi]``: the most negative plus the most positive of the per-motor shifts (PX4's
    ``compute_desaturation_gain``; zero when no motor is saturated)."""
    use = np.abs(d) > DESATURATION_EPS
    den = np.where(use, d, 1.0)
    k_lo = np.where(use & (out < lo), (lo - out) / den, 0.0)
    k_hi = np.where(use & (out > hi), (hi - out) / den, 0.0)
    k_min = np.minimum(np.minimum(k_lo.min(axis=1), k_hi.min(axis=1)), 0.0)
    k_max = np.maximum(np.maximum(k_lo.max(axis=1), k_hi.max(axis=1)), 0.0)
    return k_min + k_max


def _minimize_saturation(
    d: np.ndarray, out: np.ndarray, lo: float, hi: float, reduce_only: bool = False
) -> np.ndarray:
    """``out`` shifted along ``d`` to unsaturate it, then by half the remaining gain (which splits a range
    wider than ``[lo, hi]`` evenly between the two bounds); ``reduce_only``: never a positive shift (PX4's
    ``minimize_saturation``)."""
    k1 = _desaturation_gain(d, out, lo, hi)
    skip = (k1 > 0.0) if reduce_only else np.zeros(len(out), dtype=bool)
    out1 = out + k1[:, None] * d
    k2 = 0.5 * _desaturation_gain(d, out1, lo, hi)
    out2 = out1 + k2[:, None] * d
    return np.where(skip[:, None], out, out2)


def desaturate(
    params: ControlParams, v: np.ndarray, sp: Setpoint, mass_kg: np.ndarray | None = None
) -> np.ndarray:
    """(N, 4) motor throttle percent with prioritised desaturation: what the motors are commanded.

    PX4's multicopter mixer with airmode off, in throttle percent between the ESC cutoff and 100 %: the
    collective and roll and pitch are mixed first; the collective is lowered (never raised) to bring motors
    above 100 % back; then roll, then pitch give up what still saturates; yaw is added last and is the first
    sacrificed (desaturated against 100 % plus :data:`YAW_HEADROOM` of the range), and the collective is
    lowered once more for what yaw kept. Without saturation it is :func:`mix`. Arguments as :func:`mix`.
    """
    return _desaturated_mix(params, *_trim_and_channels(params, v, sp, mass_kg))


def _desaturated_mix(params: ControlParams, trim: np.ndarray, v: np.ndarray) -> np.ndarray:
    m = np.array(params.mixing)
    c, r, p, y = m[:, 0], m[:, 1], m[:, 2], m[:, 3]
    lo, hi = float(params.throttle_cutoff_pct), 100.0
    out = trim + ((v[:, :1] * c + v[:, 1:2] * r) + v[:, 2:3] * p)
    out = _minimize_saturation(c, out, lo, hi, reduce_only=True)
    out = _minimize_saturation(r, out, lo, hi)
    out = _minimize_saturation(p, out, lo, hi)
    out = out + v[:, 3:4] * y
    out = _minimize_saturation(y, out, lo, hi + YAW_HEADROOM * (hi - lo))
    return _minimize_saturation(c, out, lo, hi, reduce_only=True)


def rotor_commands(params: ControlParams, throttle_pct: np.ndarray, sp: Setpoint) -> np.ndarray:
    """(N, 4) rotor speed commands (rad/s) within the motors' limits."""
    w = params.speed_for_throttle(throttle_pct)
    raw = np.clip(sp.rotor_speed_rad_s, 0.0, params.max_rotor_speed_rad_s)
    return np.where((sp.mode == int(Mode.ROTOR_SPEEDS))[:, None], raw, w)


def _integrating(sp: Setpoint, throttle_pct: np.ndarray, params: ControlParams) -> np.ndarray:
    """(N, 4) mask of loops whose integrators run: active loops, no motor saturated (anti-windup)."""
    sat = np.any((throttle_pct > 100.0) | (throttle_pct < params.throttle_cutoff_pct), axis=1)
    active = np.ones((sp.n, 4), dtype=bool)
    active[:, 0] = sp.mode != int(Mode.ATTITUDE_THRUST)
    active &= (sp.mode != int(Mode.ROTOR_SPEEDS))[:, None]
    return active & ~sat[:, None]


@dataclass(frozen=True)
class Telemetry:
    """Intermediate signals of one update (for plots and loop analysis)."""

    attitude_command_rad: np.ndarray
    errors: np.ndarray
    channels_pct: np.ndarray
    throttle_pct: np.ndarray
    rotor_command_rad_s: np.ndarray
    reference: Reference | None = None
    mixed_pct: np.ndarray | None = None  # the plain linear mix before desaturation (throttle_pct is after)


def evaluate(
    gains: ControlGains,
    params: ControlParams,
    cstate: ControllerState,
    states: np.ndarray,
    sp: Setpoint,
    injection: np.ndarray | None = None,
    *,
    mass_kg: np.ndarray | None = None,
    continuous: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, Telemetry]:
    """The law's algebraic part at one instant (of the discrete update, or with ``continuous`` of the
    continuous-time equivalent: they differ in the derivative estimate, see :func:`measurement_rate`).

    ``injection`` (N, 6), for loop-at-a-time analysis only, is added to the roll and pitch commands and to the
    four channel outputs (the loops' break points); the telemetry holds those signals before the injection.

    ``mass_kg`` (N,): each drone's current total mass (airframe plus payload); ``None`` means the airframe's
    mass. It sets the hover feed-forward (:meth:`ControlParams.trim_throttle_for_mass`) and schedules the
    channel gains so each loop keeps its airframe-mass dynamics (:meth:`ControlParams.channel_scale`).

    Returns:
        ``(rotor_commands (N, 4), error (N, 4), reference (N, 4), telemetry)``; the integrators integrate
        ``error`` masked by the anti-windup rule (see :func:`step` and :func:`continuous_dynamics`).
    """
    filtered = np.where(cstate.initialised[:, None], cstate.filtered, measured_loops(states))
    reference = references(gains, cstate, states, sp)
    ref, ref_rate = reference.position, reference.rate
    ff = gains.feedforward
    accel = None
    if ff.enabled:
        m = params.mass_kg if mass_kg is None else mass_kg
        drag = np.array(params.linear_drag_n_s_per_m)
        drag_xy = 0.5 * (drag[0] + drag[1])
        drag_acc = np.stack(
            [drag_xy * ref_rate[:, 0], drag_xy * ref_rate[:, 1], drag[2] * ref_rate[:, 2]], axis=1
        )
        accel = reference.accel + drag_acc / (np.asarray(m) * np.ones(sp.n))[:, None]
    att = attitude_command(gains, states, ref, ref_rate, sp, accel, params=params, mass_kg=mass_kg)
    att_in = att if injection is None else att + injection[:, :2]
    err, _ = loop_errors(gains, states, ref, att_in)
    rate = measurement_rate(gains, states, filtered, continuous=continuous)
    m_now = params.mass_kg if mass_kg is None else mass_kg
    tilt_rate = attitude_command_rate(gains, params, states, ref_rate, reference.accel, att, sp, m_now)
    if ff.enabled:  # the jerk's tilt rate, like the feedback's, only while the command is inside the limit
        j = heading_frame(states[:, STATE.yaw], reference.jerk) / GRAVITY_M_S2
        inside = np.abs(att) < gains.max_tilt_rad - 1e-9
        jerk_rate = np.stack([-j[:, 1], j[:, 0]], axis=1)
        tilt_rate = tilt_rate + np.where(inside, jerk_rate, 0.0 * jerk_rate)
    v = channels(gains, err, cstate.integrator, rate, ref_rate, tilt_rate)
    mix_mass = mass_kg
    if ff.enabled:
        flying = ((sp.mode == int(Mode.POSITION)) | (sp.mode == int(Mode.VELOCITY))).astype(float)
        v_alt = v[:, 0] + flying * accel[:, 2] / params.altitude_authority_m_s2_per_pct
        tilt = np.maximum(np.cos(states[:, STATE.roll]) * np.cos(states[:, STATE.pitch]), 0.5)
        v = np.concatenate([(v_alt / tilt)[:, None], v[:, 1:]], axis=1)
        mix_mass = (params.mass_kg if mass_kg is None else mass_kg) / tilt
    if mass_kg is not None:
        v = v * params.channel_scale(mass_kg)
    v_in = v if injection is None else v + injection[:, 2:]
    trim, channels_in = _trim_and_channels(params, v_in, sp, mix_mass)  # once for both mixes
    mixed = _linear_mix(params, trim, channels_in)
    throttle = _desaturated_mix(params, trim, channels_in)
    cmd = rotor_commands(params, throttle, sp)
    mask = _integrating(sp, mixed, params)
    return cmd, err * mask.astype(float), ref, Telemetry(att, err, v, throttle, cmd, reference, mixed)


def step(
    gains: ControlGains,
    params: ControlParams,
    cstate: ControllerState,
    states: np.ndarray,
    sp: Setpoint,
    injection: np.ndarray | None = None,
    *,
    mass_kg: np.ndarray | None = None,
) -> tuple[ControllerState, np.ndarray]:
    """One discrete update at the controller period: new controller state and rotor commands (N, 4) rad/s.

    The command is computed from the state before the update and held until the next one (zero-order hold);
    integrators advance by forward Euler and the derivative filter by its exact discretisation. ``mass_kg``
    (N,) is each drone's current total mass (default the airframe's; see :func:`evaluate`).
    """
    dt = gains.period_s
    cmd, err, _, tel = evaluate(gains, params, cstate, states, sp, injection, mass_kg=mass_kg)
    lim = gains.integrator_limits()
    integ = np.clip(cstate.integrator + dt * err, -lim, lim)
    y = measured_loops(states)
    filtered = np.where(cstate.initialised[:, None], cstate.filtered, y)
    alpha = 1.0 - math.exp(-dt / gains.derivative_filter_s)
    diff = y - filtered
    diff[:, 3] = wrap_angle(diff[:, 3])
    filtered = filtered + alpha * diff
    filtered[:, 3] = wrap_angle(filtered[:, 3])
    reference = tel.reference
    new = ControllerState(
        integ,
        filtered,
        reference.next_position,
        np.asarray(sp.mode).copy(),
        np.ones(sp.n, dtype=bool),
        reference.next_rate,
        reference.next_accel,
    )
    return new, cmd


def continuous_dynamics(
    gains: ControlGains,
    params: ControlParams,
    integrator: np.ndarray,
    filtered: np.ndarray,
    states: np.ndarray,
    sp: Setpoint,
    injection: np.ndarray | None = None,
    *,
    mass_kg: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous-time equivalent of the law (for linearisation): integrators and filters as ODEs.

    Position and attitude modes only (the moving reference of velocity mode is not a state here).
    ``mass_kg`` as in :func:`evaluate`.

    Returns:
        ``(rotor_commands (N, 4), d integrator/dt (N, 4), d filtered/dt (N, 4))``.
    """
    cstate = ControllerState.settled(integrator, filtered, sp)
    cmd, err, _, _ = evaluate(gains, params, cstate, states, sp, injection, mass_kg=mass_kg, continuous=True)
    diff = measured_loops(states) - filtered
    diff = np.concatenate([diff[:, :3], wrap_angle(diff[:, 3:4])], axis=1)
    return cmd, err, diff / gains.derivative_filter_s
