"""The cascaded PID law compiled with numba: one drone's update as a scalar loop (no numpy call overhead).

:func:`control_step_drone` computes, for one drone, exactly what :func:`swarm.agents.control.step`
computes for that drone (every setpoint mode, the shaped reference and its feed-forward, tilt compensation,
the derivative filter, integrator clamps and anti-windup, mixing with prioritised desaturation, the mass-dependent trim and
channel scale, both outer-loop structures ``pd`` and ``reference_7``); :func:`control_step_fleet` loops it over a fleet and :class:`FastCascadedPID` wraps that in
:class:`~swarm.agents.control.CascadedPID`'s API, so either controller can be used.
``tests/test_control_kernel.py`` holds the two paths equal.

The figures the law reads come in two flat float64 arrays built once by :func:`pack`: ``G`` (gains and
rates, :data:`GAINS_LAYOUT`) and ``P`` (airframe parameters, :data:`PARAMS_LAYOUT`). Their slots are named by
the module's index constants (``G_KP``, ``P_MIXING``, ...), in the spirit of Drake's ``NamedView``;
:func:`named_view` reads a packed array back by name.

Fleet data are three float64 row arrays, one row per drone, in the layouts the Drake ports already use:
controller states as :meth:`ControllerState.to_vector` (``C_*`` offsets, :func:`state_rows` /
:func:`controller_state`), setpoints as :meth:`Setpoint.to_vector` (``S_*`` offsets, :func:`setpoint_rows`),
rigid-body states (N, 12). A fused per-drone loop (controller, physics, sensors in one compiled function)
calls :func:`control_step_drone` with those arrays and a drone index; that drone's controller-state row and
command row are updated in place. (Indices, not row views: every array handed to a compiled call costs an
atomic reference count on entry and exit.)

Compilation: every kernel is ``cache=True`` (compiled once per machine and source version into
``__pycache__``): about 8 s of CPU for the serial kernels and 2 s more for the parallel one on this project's
2-core machine, then about 1 s to load. A caller's own compiled loop should pass the same array types
(C-contiguous float64, int64 index) or the drone kernel compiles again for the new signature.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit, prange

from swarm.agents.control import (
    BRAKING_SHARE,
    CONTROLLER_STATE_SIZE,
    SETPOINT_FIELDS,
    SETPOINT_SIZE,
    CascadedPID,
    ControlGains,
    ControllerState,
    ControlParams,
    FeedForward,
    LoopGains,
    Mode,
    Setpoint,
)
from swarm.agents.control.law import DESATURATION_EPS, YAW_HEADROOM
from swarm.errors import SwarmInputError
from swarm.geometry_kernels import wrap_angle_scalar
from swarm.jit import LEAF
from swarm.world.airframe import GRAVITY_M_S2

# ------------------------------------------------------------------------------------------------------
# layouts of the packed arrays
# ------------------------------------------------------------------------------------------------------
#: ``G``: (name, size) per slot group, in order; loop groups are altitude, roll, pitch, yaw.
GAINS_LAYOUT = (
    ("kp", 4),
    ("ki", 4),
    ("kd", 4),
    ("integrator_limit", 4),
    ("position_kp", 1),
    ("position_kd", 1),
    ("command_rate_weight", 1),
    ("max_tilt_rad", 1),
    ("period_s", 1),
    ("half_period_sq", 1),  # dt^2 / 2
    ("sixth_period_cube", 1),  # dt^3 / 6
    ("filter_alpha", 1),  # 1 - exp(-dt / T_f): the derivative filter's exact step
    ("rate_gain", 1),  # alpha / dt: the discrete derivative estimate's factor
    ("ff_enabled", 1),  # 1.0 or 0.0
    ("ff_gain_1_s", 1),
    ("ff_time_constant_s", 1),
    ("ff_accel_time_constant_s", 1),
    ("ff_max_speed_m_s", 1),
    ("ff_max_climb_m_s", 1),
    ("ff_max_accel_m_s2", 1),
    ("ff_max_vertical_accel_m_s2", 1),
    ("ff_leash_m", 1),
    ("outer_reference_7", 1),  # 1.0: reference [7]'s outer loop (gains.outer_structure == "reference_7")
)
#: ``P``: (name, size) per slot group, in order.
PARAMS_LAYOUT = (
    ("mass_kg", 1),
    ("weight_n", 1),  # mass_kg * g (the thrust-to-trim-speed scale's denominator)
    ("trim_rotor_speed_rad_s", 4),
    ("trim_throttle_pct", 4),
    ("mixing", 16),  # row-major (motor, channel)
    ("thrust_linear", 1),  # 1.0 for the thrust-linear throttle map, 0.0 for speed-linear
    ("zero_throttle_speed_rad_s", 1),
    ("max_rotor_speed_rad_s", 1),
    ("throttle_cutoff_pct", 1),
    ("altitude_authority_m_s2_per_pct", 1),
    ("linear_drag_n_s_per_m", 3),
)


def _offsets(layout: tuple[tuple[str, int], ...]) -> dict[str, int]:
    out, k = {}, 0
    for name, size in layout:
        out[name] = k
        k += size
    return out


GAINS_SIZE = sum(n for _, n in GAINS_LAYOUT)
PARAMS_SIZE = sum(n for _, n in PARAMS_LAYOUT)

# Index constants (numba freezes module-level ints into the compiled code). tests check them against the
# layouts above.
G_KP = 0
G_KI = 4
G_KD = 8
G_INTEGRATOR_LIMIT = 12
G_POSITION_KP = 16
G_POSITION_KD = 17
G_COMMAND_RATE_WEIGHT = 18
G_MAX_TILT = 19
G_DT = 20
G_DT2_HALF = 21
G_DT3_SIXTH = 22
G_FILTER_ALPHA = 23
G_RATE_GAIN = 24
G_FF_ENABLED = 25
G_FF_GAIN = 26
G_FF_TIME_CONSTANT = 27
G_FF_ACCEL_TIME_CONSTANT = 28
G_FF_MAX_SPEED = 29
G_FF_MAX_CLIMB = 30
G_FF_MAX_ACCEL = 31
G_FF_MAX_VERTICAL_ACCEL = 32
G_FF_LEASH = 33
G_OUTER_REFERENCE_7 = 34

P_MASS = 0
P_WEIGHT = 1
P_TRIM_SPEED = 2
P_TRIM_THROTTLE = 6
P_MIXING = 10
P_THRUST_LINEAR = 26
P_ZERO_THROTTLE_SPEED = 27
P_MAX_ROTOR_SPEED = 28
P_CUTOFF = 29
P_ALTITUDE_AUTHORITY = 30
P_DRAG = 31

#: Index constant of each layout group (the test holds them to :data:`GAINS_LAYOUT` / :data:`PARAMS_LAYOUT`).
GAINS_INDEX = dict(
    zip(
        (name for name, _ in GAINS_LAYOUT),
        (
            G_KP,
            G_KI,
            G_KD,
            G_INTEGRATOR_LIMIT,
            G_POSITION_KP,
            G_POSITION_KD,
            G_COMMAND_RATE_WEIGHT,
            G_MAX_TILT,
            G_DT,
            G_DT2_HALF,
            G_DT3_SIXTH,
            G_FILTER_ALPHA,
            G_RATE_GAIN,
            G_FF_ENABLED,
            G_FF_GAIN,
            G_FF_TIME_CONSTANT,
            G_FF_ACCEL_TIME_CONSTANT,
            G_FF_MAX_SPEED,
            G_FF_MAX_CLIMB,
            G_FF_MAX_ACCEL,
            G_FF_MAX_VERTICAL_ACCEL,
            G_FF_LEASH,
            G_OUTER_REFERENCE_7,
        ),
    )
)
PARAMS_INDEX = dict(
    zip(
        (name for name, _ in PARAMS_LAYOUT),
        (
            P_MASS,
            P_WEIGHT,
            P_TRIM_SPEED,
            P_TRIM_THROTTLE,
            P_MIXING,
            P_THRUST_LINEAR,
            P_ZERO_THROTTLE_SPEED,
            P_MAX_ROTOR_SPEED,
            P_CUTOFF,
            P_ALTITUDE_AUTHORITY,
            P_DRAG,
        ),
    )
)

# Offsets in one drone's controller-state row (ControllerState.to_vector's layout) and setpoint row
# (Setpoint.to_vector's, SETPOINT_FIELDS); pack() checks them against swarm.agents.control.
C_INTEGRATOR = 0
C_FILTERED = 4
C_REFERENCE = 8
C_MODE = 12
C_INITIALISED = 13
C_REFERENCE_VELOCITY = 14
C_REFERENCE_ACCEL = 18
S_MODE = 0
S_BODY = 1
S_POSITION = 2
S_YAW = 5
S_VELOCITY = 6
S_YAW_RATE = 9
S_ATTITUDE = 10
S_THRUST = 13
S_ROTOR_SPEEDS = 14
#: Setpoint field -> offset constant (held to SETPOINT_FIELDS).
SETPOINT_INDEX = {
    "mode": S_MODE,
    "body_frame": S_BODY,
    "position_m": S_POSITION,
    "yaw_rad": S_YAW,
    "velocity_m_s": S_VELOCITY,
    "yaw_rate_rad_s": S_YAW_RATE,
    "attitude_rad": S_ATTITUDE,
    "thrust_n": S_THRUST,
    "rotor_speed_rad_s": S_ROTOR_SPEEDS,
}
#: Controller-state field -> offset constant (held to ControllerState.to_vector).
CONTROLLER_STATE_INDEX = {
    "integrator": C_INTEGRATOR,
    "filtered": C_FILTERED,
    "reference": C_REFERENCE,
    "mode": C_MODE,
    "initialised": C_INITIALISED,
    "reference_velocity": C_REFERENCE_VELOCITY,
    "reference_accel": C_REFERENCE_ACCEL,
}

MODE_POSITION = int(Mode.POSITION)
MODE_VELOCITY = int(Mode.VELOCITY)
MODE_ATTITUDE_THRUST = int(Mode.ATTITUDE_THRUST)
MODE_ATTITUDE_ALTITUDE = int(Mode.ATTITUDE_ALTITUDE)
MODE_ROTOR_SPEEDS = int(Mode.ROTOR_SPEEDS)
GRAVITY = float(GRAVITY_M_S2)
BRAKING = float(BRAKING_SHARE)
DESAT_EPS = float(DESATURATION_EPS)
YAW_HEAD = float(YAW_HEADROOM)

#: Outer position-loop structures the kernel implements (``ControlGains.outer_structure``; gains without that
#: field are ``pd``).
KERNEL_OUTER_STRUCTURES = ("pd", "reference_7")

#: The fields of the law's inputs the kernel implements. A field added later (a new loop structure) is
#: accepted only at its default value; any other value makes :func:`pack` raise instead of silently ignoring it.
_KNOWN_FIELDS = {
    ControlGains: {
        "name",
        "altitude",
        "roll",
        "pitch",
        "yaw",
        "integrator_limit",
        "position_kp",
        "position_kd",
        "command_rate_weight",
        "max_tilt_rad",
        "derivative_filter_s",
        "rate_hz",
        "notes",
        "feedforward",
        "outer_structure",
    },
    LoopGains: {"kp", "ki", "kd", "integrator_limit"},
    FeedForward: {"enabled", *FeedForward.KEYS},
    ControlParams: {
        "mass_kg",
        "thrust_coefficient",
        "trim_rotor_speed_rad_s",
        "trim_throttle_pct",
        "mixing",
        "throttle_map",
        "zero_throttle_speed_rad_s",
        "max_rotor_speed_rad_s",
        "throttle_cutoff_pct",
        "altitude_authority_m_s2_per_pct",
        "linear_drag_n_s_per_m",
    },
}


def _check_supported(obj: Any, where: str) -> None:
    """Raise :class:`SwarmInputError` naming any field of ``obj`` the kernel does not implement (off default)."""
    known = next((v for k, v in _KNOWN_FIELDS.items() if isinstance(obj, k)), None)
    if known is None:
        return
    for f in dataclasses.fields(obj):
        if f.name in known:
            continue
        default = f.default
        if default is dataclasses.MISSING and f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        value = getattr(obj, f.name)
        if default is dataclasses.MISSING or value != default:
            raise SwarmInputError(
                f"{where}.{f.name}",
                f"the compiled control kernel does not implement {f.name} = {value!r}",
                "use swarm.agents.control.CascadedPID (the numpy law) for these gains",
            )


def _check_row_layouts() -> None:
    """The row offsets must be swarm.agents.control's layouts (they are frozen into the compiled code)."""
    expected = dict(_offsets(SETPOINT_FIELDS))
    probe = ControllerState(
        *(np.full((1, 4), float(k)) for k in range(3)),
        np.array([3]),
        np.array([True]),
        np.full((1, 4), 5.0),
        np.full((1, 3), 6.0),
    ).to_vector()
    at = [probe[k] for k in (C_INTEGRATOR, C_FILTERED, C_REFERENCE, C_MODE, C_INITIALISED)]
    at += [probe[C_REFERENCE_VELOCITY], probe[C_REFERENCE_ACCEL], probe[C_REFERENCE_ACCEL - 1]]
    if (
        expected != SETPOINT_INDEX
        or SETPOINT_SIZE != 18
        or CONTROLLER_STATE_SIZE != 21
        or at != [0.0, 1.0, 2.0, 3.0, 1.0, 5.0, 6.0, 5.0]
    ):
        raise RuntimeError(
            "swarm.agents.control changed the setpoint or controller-state layout: update control_kernel's S_*/C_*"
        )


def pack(gains: ControlGains, params: ControlParams) -> tuple[np.ndarray, np.ndarray]:
    """``(G, P)``: the flat float64 arrays of gains (:data:`GAINS_LAYOUT`) and parameters
    (:data:`PARAMS_LAYOUT`) the kernels read. Derived figures are computed here with the same expressions
    as the numpy law, so both paths use identical constants.

    Raises:
        SwarmInputError: the gains or parameters use a structure the kernel does not implement.
    """
    _check_supported(gains, "gains")
    for loop, g in zip(("altitude", "roll", "pitch", "yaw"), gains.loops()):
        _check_supported(g, f"gains.{loop}")
    _check_supported(gains.feedforward, "gains.feedforward")
    _check_supported(params, "params")
    _check_row_layouts()
    if params.throttle_map not in ("speed_linear", "thrust_linear"):
        raise SwarmInputError(
            "params.throttle_map",
            f"the compiled control kernel does not implement the {params.throttle_map!r} map",
            "use speed_linear or thrust_linear, or swarm.agents.control.CascadedPID",
        )
    structure = getattr(gains, "outer_structure", "pd")
    if structure not in KERNEL_OUTER_STRUCTURES:
        raise SwarmInputError(
            "gains.outer_structure",
            f"the compiled control kernel does not implement the {structure!r} outer loop",
            f"use one of {', '.join(KERNEL_OUTER_STRUCTURES)}, or swarm.agents.control.CascadedPID",
        )
    dt = gains.period_s
    alpha = 1.0 - math.exp(-dt / gains.derivative_filter_s)
    ff = gains.feedforward
    k = gains.loop_array()
    G = np.zeros(GAINS_SIZE)
    G[G_KP : G_KP + 4] = k[0]
    G[G_KI : G_KI + 4] = k[1]
    G[G_KD : G_KD + 4] = k[2]
    G[G_INTEGRATOR_LIMIT : G_INTEGRATOR_LIMIT + 4] = gains.integrator_limits()
    G[G_POSITION_KP] = gains.position_kp
    G[G_POSITION_KD] = gains.position_kd
    G[G_COMMAND_RATE_WEIGHT] = gains.command_rate_weight
    G[G_MAX_TILT] = gains.max_tilt_rad
    G[G_DT] = dt
    G[G_DT2_HALF] = dt * dt / 2.0
    G[G_DT3_SIXTH] = dt**3 / 6.0
    G[G_FILTER_ALPHA] = alpha
    G[G_RATE_GAIN] = (1.0 - math.exp(-dt / gains.derivative_filter_s)) / dt
    G[G_FF_ENABLED] = 1.0 if ff.enabled else 0.0
    G[G_FF_GAIN] = ff.gain_1_s
    G[G_FF_TIME_CONSTANT] = ff.time_constant_s
    G[G_FF_ACCEL_TIME_CONSTANT] = ff.accel_time_constant_s
    G[G_FF_MAX_SPEED] = ff.max_speed_m_s
    G[G_FF_MAX_CLIMB] = ff.max_climb_m_s
    G[G_FF_MAX_ACCEL] = ff.max_accel_m_s2
    G[G_FF_MAX_VERTICAL_ACCEL] = ff.max_vertical_accel_m_s2
    G[G_FF_LEASH] = ff.leash_m
    G[G_OUTER_REFERENCE_7] = 1.0 if structure == "reference_7" else 0.0

    P = np.zeros(PARAMS_SIZE)
    P[P_MASS] = params.mass_kg
    P[P_WEIGHT] = params.mass_kg * GRAVITY_M_S2
    P[P_TRIM_SPEED : P_TRIM_SPEED + 4] = params.trim_rotor_speed_rad_s
    P[P_TRIM_THROTTLE : P_TRIM_THROTTLE + 4] = params.trim_throttle_pct
    P[P_MIXING : P_MIXING + 16] = np.array(params.mixing, dtype=float).reshape(16)
    P[P_THRUST_LINEAR] = 1.0 if params.throttle_map == "thrust_linear" else 0.0
    P[P_ZERO_THROTTLE_SPEED] = params.zero_throttle_speed_rad_s
    P[P_MAX_ROTOR_SPEED] = params.max_rotor_speed_rad_s
    P[P_CUTOFF] = params.throttle_cutoff_pct
    P[P_ALTITUDE_AUTHORITY] = params.altitude_authority_m_s2_per_pct
    P[P_DRAG : P_DRAG + 3] = params.linear_drag_n_s_per_m
    return G, P


def named_view(packed: np.ndarray, layout: tuple[tuple[str, int], ...]) -> dict[str, np.ndarray | float]:
    """A packed array read back by slot name (scalars as floats, groups as views)."""
    out: dict[str, np.ndarray | float] = {}
    for name, k in _offsets(layout).items():
        size = dict(layout)[name]
        out[name] = float(packed[k]) if size == 1 else packed[k : k + size]
    return out


# ------------------------------------------------------------------------------------------------------
# the kernels
# ------------------------------------------------------------------------------------------------------
_wrap = wrap_angle_scalar  # swarm.geometry.wrap_angle, compiled


@njit(**LEAF)
def _clip(x, lo, hi):
    return min(max(x, lo), hi)


@njit(**LEAF)
def _xy_scale(x, y, xy_max):
    """Factor limiting the norm of (x, y) to ``xy_max`` (1 inside)."""
    n2 = x * x + y * y
    lim2 = xy_max * xy_max
    if n2 > lim2:
        return xy_max / max(n2, lim2) ** 0.5
    return 1.0


@njit(**LEAF)
def _approach_scale(e2, accel, k):
    """The braking curve's factor of ``swarm.agents.control._approach_velocity`` for a squared error."""
    a = BRAKING * accel
    e0 = 2.0 * a / (k * k)
    if e2 > e0 * e0:
        e_n = max(e2, e0 * e0) ** 0.5
        return (2.0 * a * e_n) ** 0.5 / (k * e_n)
    return 1.0


@njit(**LEAF)
def _throttle_for_speed(P, w):
    wmax = P[P_MAX_ROTOR_SPEED]
    if P[P_THRUST_LINEAR] > 0.5:
        return 100.0 * (w / wmax) ** 2
    w0 = P[P_ZERO_THROTTLE_SPEED]
    return 100.0 * (w - w0) / (wmax - w0)


@njit(**LEAF)
def _speed_for_throttle(P, throttle):
    u = _clip(throttle, 0.0, 100.0) / 100.0
    wmax = P[P_MAX_ROTOR_SPEED]
    if P[P_THRUST_LINEAR] > 0.5:
        if u <= 0.0:  # the thrust-linear map is off at zero throttle
            return 0.0
        w = wmax * math.sqrt(max(u, 1e-12))
    else:
        w0 = P[P_ZERO_THROTTLE_SPEED]
        w = w0 + (wmax - w0) * u
    if throttle < P[P_CUTOFF]:
        return 0.0
    return w


@njit(**LEAF)
def _reference(G, i, cs, states, sp, fresh):
    """``swarm.agents.control.references`` for drone ``i``: returns the reference in use now (x, y, z, yaw),
    its rate (4), acceleration (3) and jerk (3); writes the next reference into ``cs[i]``."""
    dt = G[G_DT]
    x, y, z, yaw = states[i, 0], states[i, 1], states[i, 2], states[i, 5]
    mode = sp[i, S_MODE]
    is_vel = mode == MODE_VELOCITY
    shaped = is_vel or mode == MODE_POSITION
    ff = G[G_FF_ENABLED] > 0.5
    lead_s = G[G_FF_TIME_CONSTANT] if ff else 0.0
    yaw_rate = sp[i, S_YAW_RATE] if is_vel else 0.0
    vwx, vwy, vwz = sp[i, S_VELOCITY], sp[i, S_VELOCITY + 1], sp[i, S_VELOCITY + 2]
    if sp[i, S_BODY] > 0.5:
        yaw_body = yaw + lead_s * yaw_rate
        cb, sb = math.cos(yaw_body), math.sin(yaw_body)
        vwx = cb * sp[i, S_VELOCITY] - sb * sp[i, S_VELOCITY + 1]
        vwy = sb * sp[i, S_VELOCITY] + cb * sp[i, S_VELOCITY + 1]
    if not shaped:  # attitude, rotor modes: a fixed reference at rest
        if mode == MODE_ATTITUDE_ALTITUDE or mode == MODE_ATTITUDE_THRUST:
            r0, r1, r2, r3 = x, y, sp[i, S_POSITION + 2], sp[i, S_ATTITUDE + 2]
        else:
            r0, r1, r2, r3 = sp[i, S_POSITION], sp[i, S_POSITION + 1], sp[i, S_POSITION + 2], sp[i, S_YAW]
        cs[i, C_REFERENCE], cs[i, C_REFERENCE + 1], cs[i, C_REFERENCE + 2] = r0, r1, r2
        cs[i, C_REFERENCE + 3] = r3 if ff else _wrap(r3 + dt * yaw_rate)
        (
            cs[i, C_REFERENCE_VELOCITY],
            cs[i, C_REFERENCE_VELOCITY + 1],
            cs[i, C_REFERENCE_VELOCITY + 2],
            cs[i, C_REFERENCE_VELOCITY + 3],
        ) = 0.0, 0.0, 0.0, yaw_rate
        cs[i, C_REFERENCE_ACCEL], cs[i, C_REFERENCE_ACCEL + 1], cs[i, C_REFERENCE_ACCEL + 2] = 0.0, 0.0, 0.0
        return r0, r1, r2, r3, 0.0, 0.0, 0.0, yaw_rate, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    if fresh:  # the moving reference (re-)starts at the drone
        m0, m1, m2, m3 = x, y, z, yaw
    else:
        m0, m1, m2, m3 = (
            cs[i, C_REFERENCE],
            cs[i, C_REFERENCE + 1],
            cs[i, C_REFERENCE + 2],
            cs[i, C_REFERENCE + 3],
        )
    if not ff:
        if is_vel:
            r0, r1, r2, r3 = m0, m1, m2, m3
        else:
            r0, r1, r2, r3 = sp[i, S_POSITION], sp[i, S_POSITION + 1], sp[i, S_POSITION + 2], sp[i, S_YAW]
        cs[i, C_REFERENCE], cs[i, C_REFERENCE + 1], cs[i, C_REFERENCE + 2] = (
            r0 + dt * vwx,
            r1 + dt * vwy,
            r2 + dt * vwz,
        )
        cs[i, C_REFERENCE + 3] = _wrap(r3 + dt * yaw_rate)
        (
            cs[i, C_REFERENCE_VELOCITY],
            cs[i, C_REFERENCE_VELOCITY + 1],
            cs[i, C_REFERENCE_VELOCITY + 2],
            cs[i, C_REFERENCE_VELOCITY + 3],
        ) = vwx, vwy, vwz, yaw_rate
        cs[i, C_REFERENCE_ACCEL], cs[i, C_REFERENCE_ACCEL + 1], cs[i, C_REFERENCE_ACCEL + 2] = 0.0, 0.0, 0.0
        return r0, r1, r2, r3, vwx, vwy, vwz, yaw_rate, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    # the shaped reference: a third-order generator
    if fresh:
        rv0, rv1, rv2 = states[i, 6], states[i, 7], states[i, 8]
        ra0, ra1, ra2 = 0.0, 0.0, 0.0
    else:
        rv0, rv1, rv2 = (
            cs[i, C_REFERENCE_VELOCITY],
            cs[i, C_REFERENCE_VELOCITY + 1],
            cs[i, C_REFERENCE_VELOCITY + 2],
        )
        ra0, ra1, ra2 = cs[i, C_REFERENCE_ACCEL], cs[i, C_REFERENCE_ACCEL + 1], cs[i, C_REFERENCE_ACCEL + 2]
    if is_vel:
        d0, d1, d2 = vwx, vwy, vwz
    else:
        k = G[G_FF_GAIN]
        e0, e1, e2 = sp[i, S_POSITION] - m0, sp[i, S_POSITION + 1] - m1, sp[i, S_POSITION + 2] - m2
        s_xy = _approach_scale(e0 * e0 + e1 * e1, G[G_FF_MAX_ACCEL], k)
        s_z = _approach_scale(e2 * e2, G[G_FF_MAX_VERTICAL_ACCEL], k)
        d0 = k * (e0 * s_xy) + sp[i, S_VELOCITY]
        d1 = k * (e1 * s_xy) + sp[i, S_VELOCITY + 1]
        d2 = k * (e2 * s_z) + sp[i, S_VELOCITY + 2]
    sc = _xy_scale(d0, d1, G[G_FF_MAX_SPEED])
    d2 = _clip(d2, -G[G_FF_MAX_CLIMB], G[G_FF_MAX_CLIMB])
    tc = G[G_FF_TIME_CONSTANT]
    a0, a1, a2 = (d0 * sc - rv0) / tc, (d1 * sc - rv1) / tc, (d2 - rv2) / tc
    sa = _xy_scale(a0, a1, G[G_FF_MAX_ACCEL])
    a2 = _clip(a2, -G[G_FF_MAX_VERTICAL_ACCEL], G[G_FF_MAX_VERTICAL_ACCEL])
    atc = G[G_FF_ACCEL_TIME_CONSTANT]
    j0, j1, j2 = (a0 * sa - ra0) / atc, (a1 * sa - ra1) / atc, (a2 - ra2) / atc
    r3 = m3 if is_vel else sp[i, S_YAW]
    h2, h3 = G[G_DT2_HALF], G[G_DT3_SIXTH]
    n0 = m0 + dt * rv0 + h2 * ra0 + h3 * j0
    n1 = m1 + dt * rv1 + h2 * ra1 + h3 * j1
    n2 = m2 + dt * rv2 + h2 * ra2 + h3 * j2
    if is_vel:  # kept on the leash
        leash = G[G_FF_LEASH]
        l0, l1 = n0 - x, n1 - y
        sl = _xy_scale(l0, l1, leash)
        n0, n1, n2 = x + l0 * sl, y + l1 * sl, z + _clip(n2 - z, -leash, leash)
    cs[i, C_REFERENCE], cs[i, C_REFERENCE + 1], cs[i, C_REFERENCE + 2], cs[i, C_REFERENCE + 3] = (
        n0,
        n1,
        n2,
        _wrap(r3 + dt * yaw_rate),
    )
    cs[i, C_REFERENCE_VELOCITY] = rv0 + dt * ra0 + h2 * j0
    cs[i, C_REFERENCE_VELOCITY + 1] = rv1 + dt * ra1 + h2 * j1
    cs[i, C_REFERENCE_VELOCITY + 2] = rv2 + dt * ra2 + h2 * j2
    cs[i, C_REFERENCE_VELOCITY + 3] = yaw_rate
    cs[i, C_REFERENCE_ACCEL], cs[i, C_REFERENCE_ACCEL + 1], cs[i, C_REFERENCE_ACCEL + 2] = (
        ra0 + dt * j0,
        ra1 + dt * j1,
        ra2 + dt * j2,
    )
    return m0, m1, m2, r3, rv0, rv1, rv2, yaw_rate, ra0, ra1, ra2, j0, j1, j2


@njit(**LEAF)
def _desaturation_gain(P, col, out, i, lo, hi):
    """``swarm.agents.control.law._desaturation_gain`` for one drone: the shift along mixing column ``col``
    that brings the saturated motors of ``out[i]`` (4 throttles) back to ``[lo, hi]``."""
    k_min, k_max = 0.0, 0.0
    for k in range(4):
        d = P[P_MIXING + 4 * k + col]
        if abs(d) <= DESAT_EPS:
            continue
        if out[i, k] < lo:
            g = (lo - out[i, k]) / d
            k_min, k_max = min(k_min, g), max(k_max, g)
        if out[i, k] > hi:
            g = (hi - out[i, k]) / d
            k_min, k_max = min(k_min, g), max(k_max, g)
    return k_min + k_max


@njit(**LEAF)
def _minimize_saturation(P, col, out, i, lo, hi, reduce_only):
    """``swarm.agents.control.law._minimize_saturation`` for one drone, in place on ``out[i]`` (4 throttles)."""
    k1 = _desaturation_gain(P, col, out, i, lo, hi)
    if reduce_only and k1 > 0.0:
        return
    for k in range(4):
        out[i, k] = out[i, k] + k1 * P[P_MIXING + 4 * k + col]
    k2 = 0.5 * _desaturation_gain(P, col, out, i, lo, hi)
    for k in range(4):
        out[i, k] = out[i, k] + k2 * P[P_MIXING + 4 * k + col]


@njit(**LEAF)
def _mix(P, i, v0, v1, v2, v3, mode, thrust_n, sp, mix_mass, mass_trim, cmd_out):
    """``mix``, ``desaturate`` and ``rotor_commands`` for drone ``i``: writes its rotor commands, returns
    whether any motor of the plain mix saturates (throttle above 100 % or below the cutoff; the anti-windup
    rule)."""
    thrust_mode = mode == MODE_ATTITUDE_THRUST
    scale = 1.0
    if thrust_mode:
        scale = math.sqrt(max(thrust_n, 0.0) / P[P_WEIGHT])
        v0 = 0.0
    elif mass_trim:
        scale = math.sqrt(max(mix_mass * GRAVITY, 0.0) / P[P_WEIGHT])
    rotor_mode = mode == MODE_ROTOR_SPEEDS
    saturated = False
    lo, hi = P[P_CUTOFF], 100.0
    out = cmd_out  # row i holds the throttles until they become rotor speeds (no scratch to allocate)
    for k in range(4):
        if thrust_mode or mass_trim:
            trim = _throttle_for_speed(P, scale * P[P_TRIM_SPEED + k])
        else:
            trim = P[P_TRIM_THROTTLE + k]
        row = P_MIXING + 4 * k
        throttle = trim + (((v0 * P[row] + v1 * P[row + 1]) + v2 * P[row + 2]) + v3 * P[row + 3])
        if throttle > hi or throttle < lo:
            saturated = True
        out[i, k] = trim + ((v0 * P[row] + v1 * P[row + 1]) + v2 * P[row + 2])
    # prioritised desaturation (PX4's airmode off): collective down only, roll, pitch; then yaw, collective
    _minimize_saturation(P, 0, out, i, lo, hi, True)
    _minimize_saturation(P, 1, out, i, lo, hi, False)
    _minimize_saturation(P, 2, out, i, lo, hi, False)
    for k in range(4):
        out[i, k] = out[i, k] + v3 * P[P_MIXING + 4 * k + 3]
    _minimize_saturation(P, 3, out, i, lo, hi + YAW_HEAD * (hi - lo), False)
    _minimize_saturation(P, 0, out, i, lo, hi, True)
    for k in range(4):
        if rotor_mode:
            cmd_out[i, k] = _clip(sp[i, S_ROTOR_SPEEDS + k], 0.0, P[P_MAX_ROTOR_SPEED])
        else:
            cmd_out[i, k] = _speed_for_throttle(P, out[i, k])
    return saturated


@njit(**LEAF)
def _reference_7_command(P, states, i, vd0, vd1, mass, kp, kd):
    """(pitch, roll) of reference [7]'s position controller for drone ``i`` (before the feed-forward and the
    limit): ``kp (v_des - U) - kd dU/dt`` with the body-axis velocity ``U, V`` (``R^T v``) and its rate
    ``R^T a - w x R^T v`` from gravity and drag (``swarm.agents.control.position``)."""
    cr, sr = math.cos(states[i, 3]), math.sin(states[i, 3])
    cp, sp = math.cos(states[i, 4]), math.sin(states[i, 4])
    cy, sy = math.cos(states[i, 5]), math.sin(states[i, 5])
    vx, vy, vz = states[i, 6], states[i, 7], states[i, 8]
    wx, wy, wz = states[i, 9], states[i, 10], states[i, 11]
    r20, r21 = -sp, cp * sr
    u = cy * cp * vx + sy * cp * vy + r20 * vz
    v = (cy * sp * sr - sy * cr) * vx + (sy * sp * sr + cy * cr) * vy + r21 * vz
    w = (cy * sp * cr + sy * sr) * vx + (sy * sp * cr - cy * sr) * vy + cp * cr * vz
    du = -GRAVITY * r20 - (wy * w - wz * v) - P[P_DRAG] * u / mass
    dv = -GRAVITY * r21 - (wz * u - wx * w) - P[P_DRAG + 1] * v / mass
    return kp * (vd0 - u) - kd * du, -(kp * (vd1 - v) - kd * dv)


@njit(**LEAF)
def control_step_drone(G, P, i, cs, states, sp, mass_kg, mass_given, cmd_out):
    """Drone ``i``'s discrete update (``swarm.agents.control.step`` for row ``i``), in place on the fleet
    arrays.

    Args:
        G, P: :func:`pack`'s arrays.
        i: the drone's row.
        cs: (N, CONTROLLER_STATE_SIZE) controller states, rows laid out as
            :meth:`swarm.agents.control.ControllerState.to_vector` (``C_*`` offsets); row ``i`` is updated.
        states: (N, 12) rigid-body states (:mod:`swarm.agents.rigid_body`).
        sp: (N, SETPOINT_SIZE) setpoints, rows laid out as :meth:`swarm.agents.control.Setpoint.to_vector`
            (``S_*`` offsets).
        mass_kg: (N,) current total masses; read only when ``mass_given`` (else the airframe's mass and trim
            are used, as the numpy law does for ``mass_kg=None``).
        cmd_out: (N, 4) row ``i`` receives the rotor speed commands (rad/s).
    """
    dt = G[G_DT]
    z = states[i, 2]
    roll, pitch, yaw = states[i, 3], states[i, 4], states[i, 5]
    vx, vy = states[i, 6], states[i, 7]
    m_now = sp[i, S_MODE]
    shaped = m_now == MODE_VELOCITY or m_now == MODE_POSITION
    ff = G[G_FF_ENABLED] > 0.5
    mass = mass_kg[i] if mass_given else P[P_MASS]
    was_init = cs[i, C_INITIALISED] > 0.5
    fresh = cs[i, C_MODE] != m_now or not was_init
    r0, r1, r2, r3, q0, q1, q2, q3, acc0, acc1, acc2, j0, j1, j2 = _reference(G, i, cs, states, sp, fresh)

    # ---- outer loop (attitude_command), with the drag-corrected acceleration feed-forward
    c, s = math.cos(yaw), math.sin(yaw)
    ex, ey = r0 - states[i, 0], r1 - states[i, 1]
    eh0, eh1 = c * ex + s * ey, -s * ex + c * ey
    wx, wy = q0 - vx, q1 - vy
    vh0, vh1 = c * wx + s * wy, -s * wx + c * wy
    kp_o, kd_o = G[G_POSITION_KP], G[G_POSITION_KD]
    lim = G[G_MAX_TILT]
    reference_7 = G[G_OUTER_REFERENCE_7] > 0.5
    if reference_7:  # reference [7]'s loop: P on the body-velocity error, D on the body acceleration
        pitch_c, roll_c = _reference_7_command(
            P, states, i, eh0 + (c * q0 + s * q1), eh1 + (-s * q0 + c * q1), mass, kp_o, kd_o
        )
    else:
        pitch_c = kp_o * eh0 + kd_o * vh0
        roll_c = -(kp_o * eh1 + kd_o * vh1)
    f2 = 0.0
    if ff:
        drag_xy = 0.5 * (P[P_DRAG] + P[P_DRAG + 1])
        f0 = acc0 + drag_xy * q0 / mass
        f1 = acc1 + drag_xy * q1 / mass
        f2 = acc2 + P[P_DRAG + 2] * q2 / mass
        lift = max(GRAVITY + f2, 0.5 * GRAVITY)
        pitch_c = pitch_c + (c * f0 + s * f1) / lift
        roll_c = roll_c - (-s * f0 + c * f1) / lift
    pitch_c = _clip(pitch_c, -lim, lim)
    roll_c = _clip(roll_c, -lim, lim)
    if not shaped:
        roll_c, pitch_c = sp[i, S_ATTITUDE], sp[i, S_ATTITUDE + 1]

    # ---- loop errors and the filtered measurement rate
    e_0 = r2 - z
    e_1 = roll_c - roll
    e_2 = pitch_c - pitch
    e_3 = _wrap(r3 - yaw)
    if was_init:
        y0, y1, y2, y3 = (
            cs[i, C_FILTERED],
            cs[i, C_FILTERED + 1],
            cs[i, C_FILTERED + 2],
            cs[i, C_FILTERED + 3],
        )
    else:
        y0, y1, y2, y3 = z, roll, pitch, yaw
    dy0, dy1, dy2, dy3 = z - y0, roll - y1, pitch - y2, _wrap(yaw - y3)
    rg = G[G_RATE_GAIN]

    # ---- the attitude loops' setpoint rate (attitude_command_rate and the jerk feed-forward)
    t_roll = 0.0
    t_pitch = 0.0
    w_cr = G[G_COMMAND_RATE_WEIGHT]
    inside_r = abs(roll_c) < lim - 1e-9
    inside_p = abs(pitch_c) < lim - 1e-9
    if w_cr != 0.0 and shaped and not reference_7:
        vbx, vby = c * vx + s * vy, -s * vx + c * vy
        ae0 = (c * acc0 + s * acc1) - (GRAVITY * pitch - P[P_DRAG] * vbx / mass)
        ae1 = (-s * acc0 + c * acc1) - (-GRAVITY * roll - P[P_DRAG + 1] * vby / mass)
        if inside_r:
            t_roll = w_cr * -(kp_o * vh1 + kd_o * ae1)
        if inside_p:
            t_pitch = w_cr * (kp_o * vh0 + kd_o * ae0)
    if ff:
        if inside_r:
            t_roll = t_roll + -((-s * j0 + c * j1) / GRAVITY)
        if inside_p:
            t_pitch = t_pitch + (c * j0 + s * j1) / GRAVITY

    # ---- PID channels, tilt compensation, the mass schedule
    v0 = G[G_KP] * e_0 + G[G_KI] * cs[i, C_INTEGRATOR] + G[G_KD] * (q2 - dy0 * rg)
    v1 = G[G_KP + 1] * e_1 + G[G_KI + 1] * cs[i, C_INTEGRATOR + 1] + G[G_KD + 1] * (t_roll - dy1 * rg)
    v2 = G[G_KP + 2] * e_2 + G[G_KI + 2] * cs[i, C_INTEGRATOR + 2] + G[G_KD + 2] * (t_pitch - dy2 * rg)
    v3 = G[G_KP + 3] * e_3 + G[G_KI + 3] * cs[i, C_INTEGRATOR + 3] + G[G_KD + 3] * (q3 - dy3 * rg)
    mix_mass = mass
    if ff:
        flying = 1.0 if shaped else 0.0
        tilt = max(math.cos(roll) * math.cos(pitch), 0.5)
        v0 = (v0 + flying * f2 / P[P_ALTITUDE_AUTHORITY]) / tilt
        mix_mass = mass / tilt
    if mass_given:
        rm = math.sqrt(mass / P[P_MASS])
        sc = rm * rm if P[P_THRUST_LINEAR] > 0.5 else rm  # ControlParams.channel_scale
        v0, v1, v2, v3 = v0 * sc, v1 * sc, v2 * sc, v3 * sc
    saturated = _mix(P, i, v0, v1, v2, v3, m_now, sp[i, S_THRUST], sp, mix_mass, ff or mass_given, cmd_out)

    # ---- integrators (anti-windup) and the derivative filter (step)
    run = not saturated and m_now != MODE_ROTOR_SPEEDS
    a = 1.0 if run and m_now != MODE_ATTITUDE_THRUST else 0.0
    b = 1.0 if run else 0.0
    li = G_INTEGRATOR_LIMIT
    cs[i, C_INTEGRATOR] = _clip(cs[i, C_INTEGRATOR] + dt * (e_0 * a), -G[li], G[li])
    cs[i, C_INTEGRATOR + 1] = _clip(cs[i, C_INTEGRATOR + 1] + dt * (e_1 * b), -G[li + 1], G[li + 1])
    cs[i, C_INTEGRATOR + 2] = _clip(cs[i, C_INTEGRATOR + 2] + dt * (e_2 * b), -G[li + 2], G[li + 2])
    cs[i, C_INTEGRATOR + 3] = _clip(cs[i, C_INTEGRATOR + 3] + dt * (e_3 * b), -G[li + 3], G[li + 3])
    alpha = G[G_FILTER_ALPHA]
    cs[i, C_FILTERED] = y0 + alpha * dy0
    cs[i, C_FILTERED + 1] = y1 + alpha * dy1
    cs[i, C_FILTERED + 2] = y2 + alpha * dy2
    cs[i, C_FILTERED + 3] = _wrap(y3 + alpha * dy3)
    cs[i, C_MODE] = m_now
    cs[i, C_INITIALISED] = 1.0


@njit(cache=True)
def control_step_fleet(G, P, cs, states, sp, mass_kg, mass_given, cmd_out):
    """:func:`control_step_drone` for every drone, in place (arguments as there, without ``i``)."""
    for i in range(states.shape[0]):
        control_step_drone(G, P, i, cs, states, sp, mass_kg, mass_given, cmd_out)


@njit(cache=True, parallel=True)
def control_step_fleet_parallel(G, P, cs, states, sp, mass_kg, mass_given, cmd_out):
    """:func:`control_step_fleet` with the drones spread over numba's threads (``prange``)."""
    for i in prange(states.shape[0]):  # prange's index is unsigned: cast, or the drone kernel compiles twice
        control_step_drone(G, P, np.int64(i), cs, states, sp, mass_kg, mass_given, cmd_out)


# ------------------------------------------------------------------------------------------------------
# array conversion and the object interface
# ------------------------------------------------------------------------------------------------------
def state_rows(cstate: ControllerState) -> np.ndarray:
    """(N, CONTROLLER_STATE_SIZE) fresh float64 rows of a controller state (the kernels' ``cs``; the layout of
    :meth:`ControllerState.to_vector`)."""
    out = np.empty((cstate.n, CONTROLLER_STATE_SIZE))
    out[:, C_INTEGRATOR : C_INTEGRATOR + 4] = cstate.integrator
    out[:, C_FILTERED : C_FILTERED + 4] = cstate.filtered
    out[:, C_REFERENCE : C_REFERENCE + 4] = cstate.reference
    out[:, C_MODE] = cstate.mode
    out[:, C_INITIALISED] = cstate.initialised
    out[:, C_REFERENCE_VELOCITY : C_REFERENCE_VELOCITY + 4] = cstate.reference_velocity
    out[:, C_REFERENCE_ACCEL : C_REFERENCE_ACCEL + 3] = cstate.reference_accel
    return out


def controller_state(rows: np.ndarray) -> ControllerState:
    """The :class:`ControllerState` of kernel rows (float fields are views of ``rows``)."""
    return ControllerState(
        rows[:, C_INTEGRATOR : C_INTEGRATOR + 4],
        rows[:, C_FILTERED : C_FILTERED + 4],
        rows[:, C_REFERENCE : C_REFERENCE + 4],
        np.rint(rows[:, C_MODE]).astype(np.int64),
        rows[:, C_INITIALISED] > 0.5,
        rows[:, C_REFERENCE_VELOCITY : C_REFERENCE_VELOCITY + 4],
        rows[:, C_REFERENCE_ACCEL : C_REFERENCE_ACCEL + 3],
    )


def setpoint_rows(sp: Setpoint) -> np.ndarray:
    """(N, SETPOINT_SIZE) float64 rows of a setpoint (the kernels' ``sp``; the layout of
    :meth:`Setpoint.to_vector`)."""
    out = np.empty((np.shape(sp.mode)[0], SETPOINT_SIZE))
    out[:, S_MODE] = sp.mode
    out[:, S_BODY] = sp.body_frame
    out[:, S_POSITION : S_POSITION + 3] = sp.position_m
    out[:, S_YAW] = sp.yaw_rad
    out[:, S_VELOCITY : S_VELOCITY + 3] = sp.velocity_m_s
    out[:, S_YAW_RATE] = sp.yaw_rate_rad_s
    out[:, S_ATTITUDE : S_ATTITUDE + 3] = sp.attitude_rad
    out[:, S_THRUST] = sp.thrust_n
    out[:, S_ROTOR_SPEEDS : S_ROTOR_SPEEDS + 4] = sp.rotor_speed_rad_s
    return out


@dataclass(frozen=True)
class FastCascadedPID(CascadedPID):
    """:class:`~swarm.agents.control.CascadedPID` with its update compiled (:func:`control_step_fleet`).

    Same constructor, ``for_airframe``, ``initial_state`` and ``step`` (same arguments, same errors, the same
    results to rounding); ``parallel=True`` spreads the drones over numba's threads. The gains must use a
    structure the kernel implements (:func:`pack` raises otherwise).
    """

    parallel: bool = False
    packed: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "packed", pack(self.gains, self.params))

    def step(
        self,
        cstate: ControllerState,
        states: np.ndarray,
        setpoint: Setpoint,
        *,
        mass_kg: np.ndarray | float | None = None,
        payload_kg: np.ndarray | float | None = None,
    ) -> tuple[ControllerState, np.ndarray]:
        """One update for N drones (see :meth:`CascadedPID.step`); the input state is not modified."""
        n = setpoint.n
        mass = self.resolve_mass(n, mass_kg, payload_kg)
        given = mass is not None
        if mass is None:
            mass = np.full(n, self.params.mass_kg)
        x = np.ascontiguousarray(states, dtype=np.float64)
        if x.shape != (n, 12):
            raise SwarmInputError("states", f"expected ({n}, 12) states, got {x.shape}", "one row per drone")
        cs = state_rows(cstate)
        cmd = np.empty((n, 4))
        kernel = control_step_fleet_parallel if self.parallel else control_step_fleet
        G, P = self.packed
        kernel(G, P, cs, x, setpoint_rows(setpoint), mass, given, cmd)
        return controller_state(cs), cmd
