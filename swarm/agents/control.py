"""Cascaded PID flight control of N quadrotors (paper section 2.1, Figs 2 and 7-11; reference [7]).

The law, per drone, as reference [7]'s attitude- and position-control models do it:

1. **Outer position loop** (PD, in the heading frame): ``pitch_cmd = kp e_x + kd (v_sp,x - v_x)`` and
   ``roll_cmd = -(kp e_y + kd (v_sp,y - v_y))`` (x forward, y left, z up: a positive pitch tilts the thrust
   forward, a positive roll tilts it to the right), both limited to ``max_tilt_rad``. The velocity term uses
   the measured velocity (derivative on measurement).
2. **Attitude PID** for roll, pitch and yaw and an **altitude PID**, each ``kp e + ki integral(e) + kd
   (r_dot - y_dot_f)`` with ``y_dot_f`` the derivative of the *measurement* through a first-order filter
   (time constant ``derivative_filter_s``) and ``r_dot`` the setpoint's rate (velocity mode only). The
   integrators are clamped to ``+-integrator_limit`` and frozen while any motor saturates (anti-windup).
3. The four loop outputs are **throttle-percent corrections** added to each motor's hover trim throttle (the
   feed-forward: the throttle at which the rotors carry the airframe's weight with zero torque about its centre
   of mass) and **mixed for the plus configuration** (signs from the airframe's mixer: roll on rotors 2/4,
   pitch on 3/1, yaw on 1+3 against 2+4). The throttle is saturated to 0-100 % (the motors' limits), cut below
   the ESC cutoff and mapped to a rotor speed command in rad/s with the airframe's throttle map.

Setpoint modes (:class:`Mode`, one per drone): position (waypoint + yaw), velocity (world or body frame + yaw
rate; the controller integrates a moving reference so velocity is tracked without steady-state error),
attitude + collective thrust, attitude + altitude hold (reference [7]'s attitude-control model), raw rotor
speeds.

Everything here is pure: arrays in, arrays out, no hidden state. The discrete law (:func:`step`) runs at the
controller's rate; :func:`continuous_dynamics` is its continuous-time equivalent (integrators and filters as
ODEs) used for linearisation. All arithmetic is plain numpy, so it also runs on Drake ``AutoDiffXd`` arrays.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from swarm.agents.rigid_body import POS, RPY, VEL, RigidBodyParams
from swarm.errors import SwarmInputError
from swarm.world.airframe import GRAVITY_M_S2, Airframe

#: Loop order of the integrator, filter and channel arrays.
LOOPS = ("altitude", "roll", "pitch", "yaw")


class Mode(enum.IntEnum):
    """Setpoint mode of one drone."""

    POSITION = 0
    VELOCITY = 1
    ATTITUDE_THRUST = 2
    ATTITUDE_ALTITUDE = 3
    ROTOR_SPEEDS = 4


# ------------------------------------------------------------------------------------------------------
# gains
# ------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LoopGains:
    """PID gains of one loop; outputs are throttle percent per unit of error (m or rad).

    ``integrator_limit`` (error times seconds) overrides :attr:`ControlGains.integrator_limit` for this loop.
    """

    kp: float
    ki: float
    kd: float
    integrator_limit: float | None = None

    def scaled(self, factor: float) -> LoopGains:
        return LoopGains(self.kp * factor, self.ki * factor, self.kd * factor, self.integrator_limit)


@dataclass(frozen=True)
class FeedForward:
    """Reference shaping and feed-forward terms (the ``[feedforward]`` table; off unless ``enabled``).

    When enabled, position and velocity modes fly a shaped reference instead of the raw setpoint: a
    third-order generator whose velocity follows ``v_des`` (position mode: ``gain_1_s`` times the distance to
    the waypoint plus the setpoint's velocity; velocity mode: the commanded velocity) with the time constant
    ``time_constant_s`` (the demanded acceleration, limited to ``max_accel_m_s2`` / ``max_vertical_accel_m_s2``),
    the acceleration following that demand with ``accel_time_constant_s`` (bounded jerk, so the tilt the
    attitude loops must follow is continuous); ``v_des`` is limited to ``max_speed_m_s`` / ``max_climb_m_s``. The reference's velocity and acceleration are fed forward (velocity into the
    derivative terms, acceleration and the airframe's drag at the reference velocity as tilt ``a / g`` and as
    altitude throttle ``a_z / authority``), and the collective is divided by ``cos(roll) cos(pitch)`` (tilt
    compensation). In velocity mode the reference is kept within ``leash_m`` of the drone (it cannot run away
    when the drone is slower than commanded). None of this is in the feedback path at hover: the linearised
    loop (and its verification) is the PID cascade's alone; the generator is a stable prefilter.
    """

    enabled: bool = False
    gain_1_s: float = 1.0
    time_constant_s: float = 0.25
    max_speed_m_s: float = 5.0
    max_climb_m_s: float = 2.0
    max_accel_m_s2: float = 4.0
    max_vertical_accel_m_s2: float = 3.0
    leash_m: float = 1.0
    accel_time_constant_s: float = 0.1

    KEYS = (
        "gain_1_s",
        "time_constant_s",
        "accel_time_constant_s",
        "max_speed_m_s",
        "max_climb_m_s",
        "max_accel_m_s2",
        "max_vertical_accel_m_s2",
        "leash_m",
    )


@dataclass(frozen=True)
class ControlGains:
    """All gains and rates of the cascaded controller (one frozen set per airframe preset).

    Attributes:
        name: Identifier (the preset name or the gains file).
        altitude, roll, pitch, yaw: Inner PID loops (throttle percent per m, per rad).
        integrator_limit: Symmetric clamp of each integrator state (error times seconds).
        position_kp: Outer loop, attitude command (rad) per metre of position error.
        position_kd: Outer loop, attitude command (rad) per m/s of velocity error.
        command_rate_weight: How much of the outer loop's command rate the attitude loops' derivative terms
            see (0: derivative on measurement only, reference [7]'s structure; 1: derivative on the error, the
            command rate computed from the state: ``kp (v_ref - v) + kd (a_ref - a)`` with the small-angle
            acceleration ``a = g tilt - drag v / m``). 1 lets the attitude loops follow the outer loop at
            their own bandwidth instead of ``ki / kp``.
        max_tilt_rad: Limit of the roll and pitch commands.
        derivative_filter_s: Time constant of the first-order filter of the derivative on measurement.
        rate_hz: Controller update rate.
        notes: How the gains were obtained.
        feedforward: Reference shaping and feed-forward (:class:`FeedForward`; off by default).
    """

    name: str
    altitude: LoopGains
    roll: LoopGains
    pitch: LoopGains
    yaw: LoopGains
    integrator_limit: float = 1.0
    position_kp: float = 0.32
    position_kd: float = 0.10
    command_rate_weight: float = 0.0
    max_tilt_rad: float = math.radians(12.0)
    derivative_filter_s: float = 0.01
    rate_hz: float = 100.0
    notes: str = ""
    feedforward: FeedForward = field(default_factory=FeedForward)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def loops(self) -> tuple[LoopGains, LoopGains, LoopGains, LoopGains]:
        return (self.altitude, self.roll, self.pitch, self.yaw)

    def integrator_limits(self) -> np.ndarray:
        """(4,) integrator clamps of the altitude, roll, pitch, yaw loops."""
        return np.array(
            [
                self.integrator_limit if g.integrator_limit is None else g.integrator_limit
                for g in self.loops()
            ]
        )

    def loop_array(self) -> np.ndarray:
        """(3, 4) array: rows kp, ki, kd; columns altitude, roll, pitch, yaw."""
        return np.array([[g.kp, g.ki, g.kd] for g in self.loops()]).T

    def replace(self, **changes: Any) -> ControlGains:
        return dataclasses.replace(self, **changes)

    def scaled(self, factor: float) -> ControlGains:
        """All feedback gains (inner and outer loops) multiplied by ``factor`` (for robustness tests)."""
        return self.replace(
            name=f"{self.name} x{factor:g}",
            altitude=self.altitude.scaled(factor),
            roll=self.roll.scaled(factor),
            pitch=self.pitch.scaled(factor),
            yaw=self.yaw.scaled(factor),
            position_kp=self.position_kp * factor,
            position_kd=self.position_kd * factor,
        )

    @classmethod
    def preset(cls, name: str) -> ControlGains:
        """The gains shipped for an airframe preset (``swarm/agents/gains/<name>.toml``)."""
        folder = resources.files("swarm.agents").joinpath("gains")
        names = sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))
        if name not in names:
            raise SwarmInputError("gains", f"no gains for preset {name!r}", f"use one of {', '.join(names)}")
        return cls.from_dict(tomllib.loads(folder.joinpath(f"{name}.toml").read_text("utf-8")), name=name)

    @classmethod
    def from_file(cls, path: str | Path) -> ControlGains:
        """Read a gains TOML file (same schema as the presets)."""
        from swarm.io import read_toml

        return cls.from_dict(read_toml(path, field="gains-file", what="a gains .toml"), name=Path(path).stem)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, name: str = "") -> ControlGains:
        where = name or "gains"
        allowed = {"name", "notes", "loops", "outer", "timing", "integrator_limit", "feedforward"}
        extra = set(data) - allowed
        if extra:
            raise SwarmInputError(
                f"{where}.{sorted(extra)[0]}", "unknown key", f"use {', '.join(sorted(allowed))}"
            )

        def num(table: dict[str, Any], key: str, where_key: str, default: float | None = None) -> float:
            if key not in table:
                if default is None:
                    raise SwarmInputError(where_key, "missing", "add it to the gains file")
                return default
            value = table[key]
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise SwarmInputError(where_key, f"expected a finite number, got {value!r}", "write a number")
            return float(value)

        loops_table = data.get("loops", {})
        loops = {}
        for loop in LOOPS:
            if loop not in loops_table:
                raise SwarmInputError(f"{where}.loops.{loop}", "missing", "give kp, ki, kd for every loop")
            t = loops_table[loop]
            extra_keys = set(t) - {"kp", "ki", "kd", "integrator_limit"}
            if extra_keys:
                raise SwarmInputError(
                    f"{where}.loops.{loop}.{sorted(extra_keys)[0]}",
                    "unknown key",
                    "use kp, ki, kd, integrator_limit",
                )
            limit = None
            if "integrator_limit" in t:
                limit = num(t, "integrator_limit", f"{where}.loops.{loop}.integrator_limit")
                if limit < 0:
                    raise SwarmInputError(f"{where}.loops.{loop}.integrator_limit", "must be >= 0", None)
            loops[loop] = LoopGains(
                *(num(t, k, f"{where}.loops.{loop}.{k}") for k in ("kp", "ki", "kd")), integrator_limit=limit
            )
        outer = data.get("outer", {})
        timing = data.get("timing", {})
        ff_table = data.get("feedforward", {})
        ff_extra = set(ff_table) - {"enabled", *FeedForward.KEYS}
        if ff_extra:
            raise SwarmInputError(
                f"{where}.feedforward.{sorted(ff_extra)[0]}",
                "unknown key",
                f"use enabled, {', '.join(FeedForward.KEYS)}",
            )
        enabled = ff_table.get("enabled", bool(ff_table))
        if not isinstance(enabled, bool):
            raise SwarmInputError(
                f"{where}.feedforward.enabled", f"expected true or false, got {enabled!r}", None
            )
        defaults = FeedForward()
        ff_values = {
            k: num(ff_table, k, f"{where}.feedforward.{k}", getattr(defaults, k)) for k in FeedForward.KEYS
        }
        bad_ff = [k for k, v in ff_values.items() if v <= 0]
        if bad_ff:
            raise SwarmInputError(f"{where}.feedforward.{bad_ff[0]}", "must be positive", "give a value > 0")
        feedforward = FeedForward(enabled=enabled, **ff_values)
        gains = cls(
            name=str(data.get("name", name)),
            notes=str(data.get("notes", "")),
            integrator_limit=num(data, "integrator_limit", f"{where}.integrator_limit", 1.0),
            position_kp=num(outer, "position_kp", f"{where}.outer.position_kp"),
            position_kd=num(outer, "position_kd", f"{where}.outer.position_kd"),
            command_rate_weight=num(outer, "command_rate_weight", f"{where}.outer.command_rate_weight", 0.0),
            max_tilt_rad=math.radians(num(outer, "max_tilt_deg", f"{where}.outer.max_tilt_deg")),
            derivative_filter_s=num(
                timing, "derivative_filter_s", f"{where}.timing.derivative_filter_s", 0.02
            ),
            rate_hz=num(timing, "rate_hz", f"{where}.timing.rate_hz", 100.0),
            feedforward=feedforward,
            **loops,
        )
        if gains.rate_hz <= 0 or gains.derivative_filter_s <= 0:
            raise SwarmInputError(f"{where}.timing", "rate_hz and derivative_filter_s must be positive", None)
        if gains.integrator_limit < 0 or gains.max_tilt_rad <= 0:
            raise SwarmInputError(f"{where}", "integrator_limit >= 0 and max_tilt_deg > 0 required", None)
        return gains

    def to_toml(self) -> str:
        """The gains as a TOML document (round-trips through :meth:`from_dict`)."""
        lines = [f'name = "{self.name}"', f"notes = {_toml_str(self.notes)}"]
        lines.append(f"integrator_limit = {self.integrator_limit!r}")
        lines.append("")
        for loop, g in zip(LOOPS, self.loops()):
            lines.append(f"[loops.{loop}]")
            lines += [f"kp = {g.kp!r}", f"ki = {g.ki!r}", f"kd = {g.kd!r}"]
            if g.integrator_limit is not None:
                lines.append(f"integrator_limit = {g.integrator_limit!r}")
            lines.append("")
        lines += ["[outer]", f"position_kp = {self.position_kp!r}", f"position_kd = {self.position_kd!r}"]
        if self.command_rate_weight:
            lines.append(f"command_rate_weight = {self.command_rate_weight!r}")
        lines += [f"max_tilt_deg = {round(math.degrees(self.max_tilt_rad), 9)!r}", ""]
        lines += [
            "[timing]",
            f"rate_hz = {self.rate_hz!r}",
            f"derivative_filter_s = {self.derivative_filter_s!r}",
        ]
        ff = self.feedforward
        if ff.enabled:
            lines += ["", "[feedforward]", "enabled = true"]
            lines += [f"{k} = {getattr(ff, k)!r}" for k in FeedForward.KEYS]
        return "\n".join(lines) + "\n"


def _toml_str(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", " ") + '"'


def gains_for(airframe: str, gains_file: str | Path | None = None) -> ControlGains:
    """The gains to use: a file if given, else the airframe preset's."""
    return ControlGains.from_file(gains_file) if gains_file else ControlGains.preset(airframe)


# ------------------------------------------------------------------------------------------------------
# airframe-derived parameters
# ------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ControlParams:
    """What the law needs from the airframe (all floats, precomputed once).

    Attributes:
        mass_kg: Mass (hover feed-forward).
        thrust_coefficient: ``k_f``.
        trim_rotor_speed_rad_s: (4,) hover rotor speeds (zero torque about the centre of mass).
        trim_throttle_pct: (4,) the matching throttle percentages (the feed-forward).
        mixing: (4, 4) motor-by-channel signs, channels altitude, roll, pitch, yaw.
        throttle_map: ``speed_linear`` or ``thrust_linear`` (see :class:`swarm.world.airframe.Propulsion`).
        zero_throttle_speed_rad_s: ``w0`` of the speed-linear map.
        max_rotor_speed_rad_s: Rotor speed at 100 % throttle.
        throttle_cutoff_pct: Below this throttle the motor is off.
        altitude_authority_m_s2_per_pct: Vertical acceleration per collective throttle percent at hover
            (the altitude feed-forward's conversion).
        linear_drag_n_s_per_m: The airframe's linear drag (body x, y, z; the drag feed-forward).
    """

    mass_kg: float
    thrust_coefficient: float
    trim_rotor_speed_rad_s: tuple[float, float, float, float]
    trim_throttle_pct: tuple[float, float, float, float]
    mixing: tuple[tuple[float, ...], ...]
    throttle_map: str
    zero_throttle_speed_rad_s: float
    max_rotor_speed_rad_s: float
    throttle_cutoff_pct: float
    altitude_authority_m_s2_per_pct: float = 0.0
    linear_drag_n_s_per_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def from_airframe(cls, airframe: Airframe) -> ControlParams:
        prop = airframe.propulsion
        trim = RigidBodyParams.from_airframe(airframe).hover_rotor_speeds_rad_s()
        wmax = float(prop.max_rotor_speed_rad_s)
        if prop.throttle_map == "speed_linear":
            dw2_du = 2.0 * trim * (wmax - float(prop.throttle_zero_rotor_speed_rad_s)) / 100.0
        else:
            dw2_du = np.full(4, wmax * wmax / 100.0)
        signs = np.sign(
            np.round(airframe.mixer[1:] / np.abs(airframe.mixer[1:]).max(axis=1, keepdims=True), 6)
        )
        mixing = np.column_stack([np.ones(4), signs.T])
        return cls(
            mass_kg=float(airframe.mass_kg),
            thrust_coefficient=float(prop.thrust_coefficient),
            trim_rotor_speed_rad_s=tuple(float(w) for w in trim),
            trim_throttle_pct=tuple(float(u) for u in 100.0 * prop.throttle_for_speed(trim)),
            mixing=tuple(tuple(float(v) for v in row) for row in mixing),
            throttle_map=prop.throttle_map,
            zero_throttle_speed_rad_s=float(prop.throttle_zero_rotor_speed_rad_s),
            max_rotor_speed_rad_s=float(prop.max_rotor_speed_rad_s),
            throttle_cutoff_pct=100.0 * float(prop.throttle_cutoff),
            altitude_authority_m_s2_per_pct=float(prop.thrust_coefficient * dw2_du.sum() / airframe.mass_kg),
            linear_drag_n_s_per_m=tuple(float(v) for v in airframe.linear_drag_n_s_per_m),
        )

    def speed_for_throttle(self, throttle_pct: np.ndarray) -> np.ndarray:
        """Rotor speed command (rad/s) for throttle percent: saturated to 0-100 %, cut below the cutoff.

        The same map as :meth:`Propulsion.speed_for_throttle`, written so it also runs on AutoDiff arrays.
        """
        u = np.clip(throttle_pct, 0.0, 100.0) / 100.0
        wmax = self.max_rotor_speed_rad_s
        if self.throttle_map == "speed_linear":
            w0 = self.zero_throttle_speed_rad_s
            w = w0 + (wmax - w0) * u
        else:
            w = wmax * np.sqrt(np.maximum(u, 1e-12))
        return np.where(throttle_pct < self.throttle_cutoff_pct, 0.0 * w, w)

    def throttle_for_speed(self, rotor_speed_rad_s: np.ndarray) -> np.ndarray:
        """Throttle percent that commands a rotor speed (inverse of :meth:`speed_for_throttle`)."""
        wmax = self.max_rotor_speed_rad_s
        if self.throttle_map == "speed_linear":
            w0 = self.zero_throttle_speed_rad_s
            return 100.0 * (rotor_speed_rad_s - w0) / (wmax - w0)
        return 100.0 * (rotor_speed_rad_s / wmax) ** 2

    def throttle_per_rotor_thrust(self, thrust_n: np.ndarray) -> np.ndarray:
        """(N, 4) trim-shaped throttle for a collective thrust (N,): rotor speeds scale with sqrt(thrust)."""
        scale = np.sqrt(np.maximum(thrust_n, 0.0) / (self.mass_kg * GRAVITY_M_S2))
        return self.throttle_for_speed(scale[:, None] * np.array(self.trim_rotor_speed_rad_s)[None, :])

    def trim_throttle_for_mass(self, mass_kg: np.ndarray) -> np.ndarray:
        """(N, 4) hover feed-forward throttle for drones of total mass ``mass_kg`` (N,) (airframe + payload).

        The payload hangs below the centre of mass (no lateral offset), so the hover rotor speeds keep the
        airframe's zero-torque shape and scale with ``sqrt(m / m_airframe)``: the trim throttle scales with the
        weight for the ``thrust_linear`` map and affinely with its square root for ``speed_linear``.
        """
        return self.throttle_per_rotor_thrust(np.asarray(mass_kg) * GRAVITY_M_S2)

    def channel_scale(self, mass_kg: np.ndarray) -> np.ndarray:
        """(N, 4) gain schedule that keeps each loop's authority at its airframe-mass value for mass ``mass_kg``.

        A throttle percent changes ``w^2`` by ``d(w^2)/du`` at the trim: constant for ``thrust_linear`` and
        proportional to the trim speed (``sqrt(m)``) for ``speed_linear``. The altitude loop's authority is that
        over the mass, the attitude loops' that over the (unchanged) inertia, so the schedule is
        ``[m/m0, 1, 1, 1]`` (``thrust_linear``) or ``[r, 1/r, 1/r, 1/r]`` with ``r = sqrt(m/m0)``
        (``speed_linear``).
        """
        r = np.sqrt(np.asarray(mass_kg) / self.mass_kg)
        if self.throttle_map == "speed_linear":
            return np.stack([r, 1.0 / r, 1.0 / r, 1.0 / r], axis=1)
        one = 0.0 * r + 1.0
        return np.stack([r * r, one, one, one], axis=1)


# ------------------------------------------------------------------------------------------------------
# setpoints and controller state
# ------------------------------------------------------------------------------------------------------
#: Layout of one drone's setpoint in the flat vector of :meth:`Setpoint.to_vector`.
SETPOINT_FIELDS = (
    ("mode", 1),
    ("body_frame", 1),
    ("position_m", 3),
    ("yaw_rad", 1),
    ("velocity_m_s", 3),
    ("yaw_rate_rad_s", 1),
    ("attitude_rad", 3),
    ("thrust_n", 1),
    ("rotor_speed_rad_s", 4),
)
SETPOINT_SIZE = sum(n for _, n in SETPOINT_FIELDS)


@dataclass(frozen=True)
class Setpoint:
    """Setpoints of N drones: a mode per drone plus the arrays every mode reads from.

    Attributes:
        mode: (N,) :class:`Mode` values.
        body_frame: (N,) velocity mode: the velocity is in the body heading frame (x forward, y left).
        position_m: (N, 3) waypoint (position mode) and altitude (``[:, 2]``, attitude-altitude mode).
        yaw_rad: (N,) heading (position and velocity modes' initial yaw comes from the reference).
        velocity_m_s: (N, 3) velocity setpoint (velocity mode; also a feed-forward in position mode).
        yaw_rate_rad_s: (N,) velocity mode.
        attitude_rad: (N, 3) roll, pitch, yaw (attitude modes).
        thrust_n: (N,) collective thrust (attitude-thrust mode).
        rotor_speed_rad_s: (N, 4) raw rotor speed commands (rotor mode).
    """

    mode: np.ndarray
    body_frame: np.ndarray
    position_m: np.ndarray
    yaw_rad: np.ndarray
    velocity_m_s: np.ndarray
    yaw_rate_rad_s: np.ndarray
    attitude_rad: np.ndarray
    thrust_n: np.ndarray
    rotor_speed_rad_s: np.ndarray

    @property
    def n(self) -> int:
        return int(np.shape(self.mode)[0])

    @classmethod
    def empty(cls, n: int) -> Setpoint:
        return cls(
            mode=np.zeros(n, dtype=int),
            body_frame=np.zeros(n, dtype=bool),
            position_m=np.zeros((n, 3)),
            yaw_rad=np.zeros(n),
            velocity_m_s=np.zeros((n, 3)),
            yaw_rate_rad_s=np.zeros(n),
            attitude_rad=np.zeros((n, 3)),
            thrust_n=np.zeros(n),
            rotor_speed_rad_s=np.zeros((n, 4)),
        )

    @classmethod
    def position(cls, position_m: np.ndarray, yaw_rad: np.ndarray | float = 0.0) -> Setpoint:
        """Waypoints (N, 3) with headings."""
        p = np.atleast_2d(np.asarray(position_m, dtype=float))
        base = cls.empty(p.shape[0])
        return dataclasses.replace(
            base, position_m=p, yaw_rad=np.broadcast_to(yaw_rad, (p.shape[0],)).astype(float)
        )

    @classmethod
    def velocity(
        cls, velocity_m_s: np.ndarray, yaw_rate_rad_s: np.ndarray | float = 0.0, *, body_frame: bool = False
    ) -> Setpoint:
        v = np.atleast_2d(np.asarray(velocity_m_s, dtype=float))
        n = v.shape[0]
        return dataclasses.replace(
            cls.empty(n),
            mode=np.full(n, int(Mode.VELOCITY)),
            body_frame=np.full(n, bool(body_frame)),
            velocity_m_s=v,
            yaw_rate_rad_s=np.broadcast_to(yaw_rate_rad_s, (n,)).astype(float),
        )

    @classmethod
    def attitude(cls, attitude_rad: np.ndarray, *, thrust_n=None, altitude_m=None) -> Setpoint:
        """Attitude (N, 3) with a collective thrust (N,) or an altitude to hold (N,), exactly one of them."""
        att = np.atleast_2d(np.asarray(attitude_rad, dtype=float))
        n = att.shape[0]
        if (thrust_n is None) == (altitude_m is None):
            raise SwarmInputError("setpoint", "give exactly one of thrust_n and altitude_m", None)
        base = dataclasses.replace(cls.empty(n), attitude_rad=att)
        if thrust_n is not None:
            return dataclasses.replace(
                base,
                mode=np.full(n, int(Mode.ATTITUDE_THRUST)),
                thrust_n=np.broadcast_to(thrust_n, (n,)) * 1.0,
            )
        pos = np.zeros((n, 3))
        pos[:, 2] = altitude_m
        return dataclasses.replace(base, mode=np.full(n, int(Mode.ATTITUDE_ALTITUDE)), position_m=pos)

    @classmethod
    def rotor_speeds(cls, rotor_speed_rad_s: np.ndarray) -> Setpoint:
        w = np.atleast_2d(np.asarray(rotor_speed_rad_s, dtype=float))
        return dataclasses.replace(
            cls.empty(w.shape[0]), mode=np.full(w.shape[0], int(Mode.ROTOR_SPEEDS)), rotor_speed_rad_s=w
        )

    def to_vector(self) -> np.ndarray:
        """Flat (N * SETPOINT_SIZE,) vector, drone-major (the Drake input port's layout)."""
        parts = [
            np.asarray(getattr(self, name), dtype=float).reshape(self.n, size)
            for name, size in SETPOINT_FIELDS
        ]
        return np.concatenate(parts, axis=1).reshape(-1)

    @classmethod
    def from_vector(cls, vector: np.ndarray, n: int) -> Setpoint:
        rows = np.asarray(vector, dtype=float).reshape(n, SETPOINT_SIZE)
        out, k = {}, 0
        for name, size in SETPOINT_FIELDS:
            block = rows[:, k : k + size]
            out[name] = block[:, 0] if size == 1 else block
            k += size
        out["mode"] = np.rint(out["mode"]).astype(int)
        out["body_frame"] = out["body_frame"] > 0.5
        return cls(**out)

    def validate(self, n: int | None = None) -> None:
        """Raise :class:`SwarmInputError` for unknown modes or non-finite values."""
        if n is not None and self.n != n:
            raise SwarmInputError(
                "setpoint", f"{self.n} drones given, controller has {n}", "give one per drone"
            )
        bad = ~np.isin(self.mode, [int(m) for m in Mode])
        if np.any(bad):
            raise SwarmInputError(
                f"setpoint.mode[{int(np.argmax(bad))}]", "unknown mode", "use swarm.agents.control.Mode"
            )
        for name, _ in SETPOINT_FIELDS:
            if not np.all(np.isfinite(np.asarray(getattr(self, name), dtype=float))):
                raise SwarmInputError(f"setpoint.{name}", "not finite", "give finite numbers")


#: Layout of one drone's controller state in the flat vector of :meth:`ControllerState.to_vector`.
CONTROLLER_STATE_SIZE = 4 + 4 + 4 + 1 + 1 + 4 + 3


@dataclass(frozen=True)
class ControllerState:
    """Internal state of N controllers.

    Attributes:
        integrator: (N, 4) integrals of the altitude, roll, pitch, yaw errors (clamped).
        filtered: (N, 4) first-order filtered measurements of z, roll, pitch, yaw (derivative filter states).
        reference: (N, 4) moving reference x, y, z, yaw (velocity mode integrates it; other modes track the
            current setpoint).
        mode: (N,) the mode of the previous update (a change re-seeds the reference).
        initialised: (N,) False until the first update seeds the filters with the measurement.
        reference_velocity: (N, 4) the shaped reference's velocity (world x, y, z; yaw rate) when
            :class:`FeedForward` is enabled; ``None`` reads as zeros.
        reference_accel: (N, 3) the shaped reference's acceleration (world); ``None`` reads as zeros.
    """

    integrator: np.ndarray
    filtered: np.ndarray
    reference: np.ndarray
    mode: np.ndarray
    initialised: np.ndarray
    reference_velocity: np.ndarray | None = None
    reference_accel: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = int(np.shape(self.mode)[0])
        if self.reference_velocity is None:
            object.__setattr__(self, "reference_velocity", np.zeros((n, 4)))
        if self.reference_accel is None:
            object.__setattr__(self, "reference_accel", np.zeros((n, 3)))

    @classmethod
    def zeros(cls, n: int) -> ControllerState:
        return cls(
            np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4)), np.full(n, -1), np.zeros(n, dtype=bool)
        )

    @classmethod
    def settled(cls, integrator: np.ndarray, filtered: np.ndarray, sp: Setpoint) -> ControllerState:
        """A controller that has been tracking the (constant) setpoint ``sp``: reference at the setpoint, at rest
        (the state the continuous-time equivalent and the linearisations assume)."""
        n = sp.n
        ref = np.concatenate(
            [np.asarray(sp.position_m, dtype=float), np.asarray(sp.yaw_rad)[:, None]], axis=1
        )
        return cls(integrator, filtered, ref, np.asarray(sp.mode).copy(), np.ones(n, dtype=bool))

    @property
    def n(self) -> int:
        return int(np.shape(self.mode)[0])

    def to_vector(self) -> np.ndarray:
        cols = [
            self.integrator,
            self.filtered,
            self.reference,
            self.mode[:, None],
            self.initialised[:, None],
            self.reference_velocity,
            self.reference_accel,
        ]
        return np.concatenate([np.asarray(c, dtype=float) for c in cols], axis=1).reshape(-1)

    @classmethod
    def from_vector(cls, vector: np.ndarray, n: int) -> ControllerState:
        rows = np.asarray(vector, dtype=float).reshape(n, CONTROLLER_STATE_SIZE)
        return cls(
            rows[:, 0:4].copy(),
            rows[:, 4:8].copy(),
            rows[:, 8:12].copy(),
            np.rint(rows[:, 12]).astype(int),
            rows[:, 13] > 0.5,
            rows[:, 14:18].copy(),
            rows[:, 18:21].copy(),
        )


# ------------------------------------------------------------------------------------------------------
# the law
# ------------------------------------------------------------------------------------------------------
def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap to (-pi, pi] (AutoDiff-safe: no modulo)."""
    angle = np.asarray(angle)
    if angle.dtype == object:  # AutoDiff arrays may hold plain floats too (np.where of mixed inputs)
        flat = [_wrap_scalar(a) for a in angle.reshape(-1)]
        out = np.empty(len(flat), dtype=object)
        out[:] = flat
        return out.reshape(angle.shape)
    return np.arctan2(np.sin(angle), np.cos(angle))


def _wrap_scalar(a: Any) -> Any:
    if isinstance(a, int | float | np.floating | np.integer):
        return math.atan2(math.sin(a), math.cos(a))
    one = np.array([a], dtype=object)
    return np.arctan2(np.sin(one), np.cos(one))[0]


def measured_loops(states: np.ndarray) -> np.ndarray:
    """(N, 4) the inner loops' measurements: z, roll, pitch, yaw."""
    return np.concatenate([states[:, 2:3], states[:, RPY]], axis=1)


def _heading(yaw: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """World x-y of (N, 3) vectors rotated into the heading frame (N, 2)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * vec[:, 0] + s * vec[:, 1], -s * vec[:, 0] + c * vec[:, 1]], axis=1)


@dataclass(frozen=True)
class Reference:
    """The reference the loops track at one update, and the generator's next state.

    Attributes:
        position: (N, 4) x, y, z, yaw in use now.
        rate: (N, 4) its rate (world velocity, yaw rate): the derivative terms' setpoint rate.
        accel: (N, 3) world acceleration feed-forward (zero unless :class:`FeedForward` is enabled).
        jerk: (N, 3) the acceleration's rate (the tilt-rate feed-forward of the attitude loops).
        next_position: (N, 4) the reference at the next update.
        next_rate: (N, 4) its rate at the next update.
        next_accel: (N, 3) the acceleration at the next update.
    """

    position: np.ndarray
    rate: np.ndarray
    accel: np.ndarray
    next_position: np.ndarray
    next_rate: np.ndarray
    jerk: np.ndarray | None = None
    next_accel: np.ndarray | None = None


def _limit_xy_z(vec: np.ndarray, xy_max: float, z_max: float) -> np.ndarray:
    """(N, 3) vectors with the horizontal part's norm limited to ``xy_max`` and z clipped to ``+-z_max``.

    AutoDiff-safe: no square root of zero (the scale is 1 below the limit).
    """
    n2 = vec[:, 0] * vec[:, 0] + vec[:, 1] * vec[:, 1]
    scale = np.where(n2 > xy_max * xy_max, xy_max / np.maximum(n2, xy_max * xy_max) ** 0.5, 1.0 + 0.0 * n2)
    return np.stack([vec[:, 0] * scale, vec[:, 1] * scale, np.clip(vec[:, 2], -z_max, z_max)], axis=1)


#: Share of the acceleration limit the generator plans its braking with (the rest covers its own lag).
BRAKING_SHARE = 0.7


def _approach_velocity(ff: FeedForward, err: np.ndarray) -> np.ndarray:
    """(N, 3) velocity toward a waypoint ``err`` (N, 3) away: ``gain_1_s * err`` near it, and beyond
    ``e0 = 2 a / k^2`` the braking curve ``sqrt(2 a |e|)`` (``a`` = :data:`BRAKING_SHARE` of the acceleration
    limit), so the reference can stop in time from any speed (horizontal and vertical separately).

    AutoDiff-safe: linear (no square root) inside ``e0``, which contains the hover equilibrium.
    """
    k = ff.gain_1_s

    def scale(e2: np.ndarray, accel: float) -> np.ndarray:
        a = BRAKING_SHARE * accel
        e0 = 2.0 * a / (k * k)
        e_n = np.maximum(e2, e0 * e0) ** 0.5
        return np.where(e2 > e0 * e0, (2.0 * a * e_n) ** 0.5 / (k * e_n), 1.0 + 0.0 * e2)

    s_xy = scale(err[:, 0] * err[:, 0] + err[:, 1] * err[:, 1], ff.max_accel_m_s2)
    s_z = scale(err[:, 2] * err[:, 2], ff.max_vertical_accel_m_s2)
    return k * np.stack([err[:, 0] * s_xy, err[:, 1] * s_xy, err[:, 2] * s_z], axis=1)


def references(gains: ControlGains, cstate: ControllerState, states: np.ndarray, sp: Setpoint) -> Reference:
    """The reference (x, y, z, yaw) in use now, its rate and acceleration, and its next state.

    Position mode: the waypoint and the velocity feed-forward, or with :class:`FeedForward` enabled the
    shaped (velocity- and acceleration-limited, critically damped) path from where the drone was when the
    mode began to the waypoint. Velocity mode: a moving reference (re-seeded at the measured pose when the mode
    changes) moving at the commanded velocity (rotated into world axes when it is given in the body heading
    frame), or with shaping its acceleration-limited approach to it, kept within the leash of the drone.
    """
    n = sp.n
    dt = gains.period_s
    mode = sp.mode
    yaw_meas = states[:, 5]
    vel_sp = sp.velocity_m_s
    ff = gains.feedforward
    # a body-frame velocity turns with the yaw rate: with shaping, lead it by the generator's lag
    lead_s = ff.time_constant_s if ff.enabled else 0.0
    yaw_body = yaw_meas + lead_s * np.where(mode == int(Mode.VELOCITY), sp.yaw_rate_rad_s, 0.0)
    c, s = np.cos(yaw_body), np.sin(yaw_body)
    vel_world = np.stack(
        [c * vel_sp[:, 0] - s * vel_sp[:, 1], s * vel_sp[:, 0] + c * vel_sp[:, 1], vel_sp[:, 2]], axis=1
    )
    vel_world = np.where(sp.body_frame[:, None], vel_world, vel_sp)
    is_vel = (mode == int(Mode.VELOCITY))[:, None]
    is_pos = (mode == int(Mode.POSITION))[:, None]
    fresh = ((cstate.mode != mode) | ~cstate.initialised)[:, None]
    seeded = np.concatenate([states[:, POS], yaw_meas[:, None]], axis=1)
    moving = np.where(fresh, seeded, cstate.reference)
    fixed = np.concatenate([sp.position_m, sp.yaw_rad[:, None]], axis=1)
    att_alt = np.concatenate([states[:, 0:2], sp.position_m[:, 2:3], sp.attitude_rad[:, 2:3]], axis=1)
    is_att = ((mode == int(Mode.ATTITUDE_ALTITUDE)) | (mode == int(Mode.ATTITUDE_THRUST)))[:, None]
    yaw_rate = np.where(mode == int(Mode.VELOCITY), sp.yaw_rate_rad_s, 0.0 * sp.yaw_rate_rad_s)
    if not ff.enabled:
        ref = np.where(is_vel, moving, np.where(is_att, att_alt, fixed))
        rate = np.concatenate([vel_world, sp.yaw_rate_rad_s[:, None]], axis=1)
        rate = np.where(is_vel | is_pos, rate, np.zeros((n, 4)))
        rate[:, 3] = yaw_rate
        nxt = ref + dt * rate
        nxt[:, 3] = wrap_angle(nxt[:, 3])
        return Reference(ref, rate, np.zeros((n, 3)), nxt, rate)

    # shaped reference: a third-order generator per drone
    meas_rate = np.concatenate([states[:, VEL], np.zeros((n, 1))], axis=1)
    r = moving
    rv = np.where(fresh, meas_rate, cstate.reference_velocity)

    acc = np.where(fresh[:, :3], np.zeros((n, 3)), cstate.reference_accel)
    v_des = np.where(is_vel, vel_world, _approach_velocity(ff, sp.position_m - r[:, :3]) + vel_sp)
    v_des = _limit_xy_z(v_des, ff.max_speed_m_s, ff.max_climb_m_s)
    acc_des = _limit_xy_z(
        (v_des - rv[:, :3]) / ff.time_constant_s, ff.max_accel_m_s2, ff.max_vertical_accel_m_s2
    )
    jerk = (acc_des - acc) / ff.accel_time_constant_s
    shaped = is_vel | is_pos
    ref_yaw = np.where(mode == int(Mode.VELOCITY), r[:, 3], sp.yaw_rad)
    shaped_ref = np.concatenate([r[:, :3], ref_yaw[:, None]], axis=1)
    ref = np.where(shaped, shaped_ref, np.where(is_att, att_alt, fixed))
    rate = np.concatenate([rv[:, :3], yaw_rate[:, None]], axis=1)
    rate = np.where(shaped, rate, np.zeros((n, 4)))
    acc = np.where(shaped, acc, np.zeros((n, 3)))
    jerk = np.where(shaped, jerk, np.zeros((n, 3)))
    next_xyz = r[:, :3] + dt * rv[:, :3] + (dt * dt / 2.0) * acc + (dt**3 / 6.0) * jerk
    lead = _limit_xy_z(next_xyz - states[:, POS], ff.leash_m, ff.leash_m)
    next_xyz = np.where(is_vel, states[:, POS] + lead, next_xyz)
    next_yaw = wrap_angle(ref[:, 3] + dt * yaw_rate)
    nxt = np.concatenate([next_xyz, next_yaw[:, None]], axis=1)
    nxt = np.where(shaped, nxt, ref)
    next_rate = np.concatenate([rv[:, :3] + dt * acc + (dt * dt / 2.0) * jerk, yaw_rate[:, None]], axis=1)
    return Reference(ref, rate, acc, nxt, np.where(shaped, next_rate, rate), jerk, acc + dt * jerk)


def attitude_command(
    gains: ControlGains,
    states: np.ndarray,
    ref: np.ndarray,
    ref_rate: np.ndarray,
    sp: Setpoint,
    accel_ff: np.ndarray | None = None,
) -> np.ndarray:
    """(N, 2) roll and pitch commands: the outer PD loop (position/velocity modes) or the setpoint.

    ``accel_ff`` (N, 3): world acceleration to feed forward as tilt (``a_h / (g + a_z)`` in the heading frame).
    See :func:`attitude_command_rate` for the commands' rate.
    """
    err = _heading(states[:, 5], np.concatenate([ref[:, :2] - states[:, 0:2], np.zeros((sp.n, 1))], axis=1))
    verr = _heading(states[:, 5], ref_rate[:, :3] - states[:, VEL])
    lim = gains.max_tilt_rad
    pitch = gains.position_kp * err[:, 0] + gains.position_kd * verr[:, 0]
    roll = -(gains.position_kp * err[:, 1] + gains.position_kd * verr[:, 1])
    if accel_ff is not None:  # tilt for a horizontal acceleration while the thrust also carries g + a_z
        lift = np.maximum(GRAVITY_M_S2 + accel_ff[:, 2], 0.5 * GRAVITY_M_S2)
        a = _heading(states[:, 5], accel_ff) / lift[:, None]
        pitch, roll = pitch + a[:, 0], roll - a[:, 1]
    pitch, roll = np.clip(pitch, -lim, lim), np.clip(roll, -lim, lim)
    outer = (sp.mode == int(Mode.POSITION)) | (sp.mode == int(Mode.VELOCITY))
    return np.where(outer[:, None], np.stack([roll, pitch], axis=1), sp.attitude_rad[:, :2])


def attitude_command_rate(
    gains: ControlGains,
    params: ControlParams,
    states: np.ndarray,
    ref_rate: np.ndarray,
    ref_accel: np.ndarray,
    att_cmd: np.ndarray,
    sp: Setpoint,
    mass_kg: np.ndarray | float,
) -> np.ndarray:
    """(N, 2) rate of the outer loop's roll and pitch commands, weighted by ``command_rate_weight``.

    ``d/dt (kp e + kd (v_ref - v)) = kp (v_ref - v) + kd (a_ref - a)`` in the heading frame with the drone's
    acceleration from the small-angle model ``a_x = g pitch - D v_x / m``, ``a_y = -g roll - D v_y / m``; zero
    while the command is at the tilt limit and outside position and velocity modes.
    """
    w = gains.command_rate_weight
    if not w:
        return np.zeros((sp.n, 2))
    drag = np.array(params.linear_drag_n_s_per_m)
    v_h = _heading(states[:, 5], states[:, VEL])
    m = np.asarray(mass_kg) * np.ones(sp.n)
    a_meas = np.stack(
        [
            GRAVITY_M_S2 * states[:, 4] - drag[0] * v_h[:, 0] / m,
            -GRAVITY_M_S2 * states[:, 3] - drag[1] * v_h[:, 1] / m,
        ],
        axis=1,
    )
    verr = _heading(states[:, 5], ref_rate[:, :3] - states[:, VEL])
    aerr = _heading(states[:, 5], ref_accel) - a_meas
    pitch_rate = gains.position_kp * verr[:, 0] + gains.position_kd * aerr[:, 0]
    roll_rate = -(gains.position_kp * verr[:, 1] + gains.position_kd * aerr[:, 1])
    lim = gains.max_tilt_rad
    inside = (np.abs(att_cmd) < lim - 1e-9) & (
        (sp.mode == int(Mode.POSITION)) | (sp.mode == int(Mode.VELOCITY))
    )[:, None]
    rate = w * np.stack([roll_rate, pitch_rate], axis=1)
    return np.where(inside, rate, 0.0 * rate)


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


def mix(params: ControlParams, v: np.ndarray, sp: Setpoint, mass_kg: np.ndarray | None = None) -> np.ndarray:
    """(N, 4) motor throttle percent (unsaturated) from the channel outputs, per mode's feed-forward.

    The hover feed-forward is the airframe's trim, or with ``mass_kg`` (N,) the trim of each drone's current
    mass (:meth:`ControlParams.trim_throttle_for_mass`).
    """
    m = np.array(params.mixing)
    if mass_kg is None:
        trim = np.tile(np.array(params.trim_throttle_pct), (sp.n, 1))
    else:
        trim = params.trim_throttle_for_mass(mass_kg)
    thrust_mode = (sp.mode == int(Mode.ATTITUDE_THRUST))[:, None]
    if np.any(thrust_mode):
        trim = np.where(thrust_mode, params.throttle_per_rotor_thrust(sp.thrust_n), trim)
    v = np.concatenate([np.where(thrust_mode, 0.0 * v[:, :1], v[:, :1]), v[:, 1:]], axis=1)
    return trim + v @ m.T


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
    att = attitude_command(gains, states, ref, ref_rate, sp, accel)
    att_in = att if injection is None else att + injection[:, :2]
    err, _ = loop_errors(gains, states, ref, att_in)
    rate = measurement_rate(gains, states, filtered, continuous=continuous)
    m_now = params.mass_kg if mass_kg is None else mass_kg
    tilt_rate = attitude_command_rate(gains, params, states, ref_rate, reference.accel, att, sp, m_now)
    if ff.enabled:  # the jerk's tilt rate, like the feedback's, only while the command is inside the limit
        j = _heading(states[:, 5], reference.jerk) / GRAVITY_M_S2
        inside = np.abs(att) < gains.max_tilt_rad - 1e-9
        jerk_rate = np.stack([-j[:, 1], j[:, 0]], axis=1)
        tilt_rate = tilt_rate + np.where(inside, jerk_rate, 0.0 * jerk_rate)
    v = channels(gains, err, cstate.integrator, rate, ref_rate, tilt_rate)
    mix_mass = mass_kg
    if ff.enabled:
        flying = ((sp.mode == int(Mode.POSITION)) | (sp.mode == int(Mode.VELOCITY))).astype(float)
        v_alt = v[:, 0] + flying * accel[:, 2] / params.altitude_authority_m_s2_per_pct
        tilt = np.maximum(np.cos(states[:, 3]) * np.cos(states[:, 4]), 0.5)
        v = np.concatenate([(v_alt / tilt)[:, None], v[:, 1:]], axis=1)
        mix_mass = (params.mass_kg if mass_kg is None else mass_kg) / tilt
    if mass_kg is not None:
        v = v * params.channel_scale(mass_kg)
    throttle = mix(params, v if injection is None else v + injection[:, 2:], sp, mix_mass)
    cmd = rotor_commands(params, throttle, sp)
    mask = _integrating(sp, throttle, params)
    return cmd, err * mask.astype(float), ref, Telemetry(att, err, v, throttle, cmd, reference)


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


# ------------------------------------------------------------------------------------------------------
# object interface
# ------------------------------------------------------------------------------------------------------
class Controller(Protocol):
    """What the env and the Drake wrapper need from a flight controller."""

    rate_hz: float

    def initial_state(self, n: int) -> ControllerState: ...

    def step(
        self,
        cstate: ControllerState,
        states: np.ndarray,
        setpoint: Setpoint,
        *,
        mass_kg: np.ndarray | None = None,
    ) -> tuple[ControllerState, np.ndarray]:
        """One update: (N, 12) states (see :mod:`swarm.agents.rigid_body`) -> new state, (N, 4) rad/s.

        ``mass_kg`` (N,): each drone's current total mass (airframe plus payload), default the airframe's.
        """
        ...


@dataclass(frozen=True)
class CascadedPID:
    """The cascaded PID controller of an airframe (a :class:`Controller`)."""

    gains: ControlGains
    params: ControlParams
    airframe_name: str = ""
    rate_hz: float = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "rate_hz", self.gains.rate_hz)

    @classmethod
    def for_airframe(cls, airframe: Airframe, gains: ControlGains | None = None) -> CascadedPID:
        return cls(
            gains or ControlGains.preset(airframe.name), ControlParams.from_airframe(airframe), airframe.name
        )

    def initial_state(self, n: int) -> ControllerState:
        return ControllerState.zeros(n)

    @property
    def airframe_mass_kg(self) -> float:
        """The empty airframe's mass (the default of ``mass_kg``)."""
        return self.params.mass_kg

    def mass_with_payload(self, payload_kg: np.ndarray | float, n: int | None = None) -> np.ndarray:
        """(N,) total masses for payloads (kg, scalar or (N,)), checked: finite and non-negative."""
        payload = np.asarray(payload_kg, dtype=float)
        if n is not None and payload.shape in ((), (1,), (n,)):
            payload = np.broadcast_to(payload, (n,))
        if (
            payload.ndim != 1
            or (n is not None and payload.shape != (n,))
            or not np.all(np.isfinite(payload))
            or np.any(payload < 0.0)
        ):
            raise SwarmInputError(
                "payload_kg",
                f"expected finite non-negative kg per drone, got {payload_kg!r}",
                "give (N,) kg >= 0",
            )
        return self.params.mass_kg + payload

    def step(
        self,
        cstate: ControllerState,
        states: np.ndarray,
        setpoint: Setpoint,
        *,
        mass_kg: np.ndarray | float | None = None,
        payload_kg: np.ndarray | float | None = None,
    ) -> tuple[ControllerState, np.ndarray]:
        """One update for N drones; give each drone's current ``mass_kg`` (total) or ``payload_kg`` (not both).

        Without either the hover feed-forward is the empty airframe's (a drone carrying cargo then sinks).
        """
        n = setpoint.n
        if mass_kg is not None and payload_kg is not None:
            raise SwarmInputError("mass_kg", "both mass_kg and payload_kg given", "give one of them")
        mass = None
        if payload_kg is not None:
            mass = self.mass_with_payload(payload_kg, n)
        elif mass_kg is not None:
            mass = np.asarray(mass_kg, dtype=float)
            if mass.shape in ((), (1,)):
                mass = np.full(n, float(mass.reshape(-1)[0]))
            if mass.shape != (n,) or not np.all(np.isfinite(mass)) or np.any(mass <= 0.0):
                raise SwarmInputError(
                    "mass_kg", f"expected finite positive kg per drone, got {mass_kg!r}", "give (N,) kg > 0"
                )
        return step(self.gains, self.params, cstate, np.asarray(states, dtype=float), setpoint, mass_kg=mass)


# ------------------------------------------------------------------------------------------------------
# tuning of the seed preset
# ------------------------------------------------------------------------------------------------------
def channel_authority(airframe: Airframe) -> np.ndarray:
    """(4,) linear acceleration per throttle percent at hover: m/s^2 (altitude), rad/s^2 (roll, pitch, yaw).

    The derivative of the airframe's force/torque about the centre of mass with respect to each channel of the
    mixer, divided by mass or the principal inertia.
    """
    params = ControlParams.from_airframe(airframe)
    rb = RigidBodyParams.from_airframe(airframe)
    trim_u = np.array(params.trim_throttle_pct)
    eps = 1e-3
    w_plus = params.speed_for_throttle(trim_u + eps)
    w_minus = params.speed_for_throttle(trim_u - eps)
    dw2_du = (w_plus**2 - w_minus**2) / (2 * eps)  # per rotor
    alloc = rb.allocation_about_com()
    m = np.array(params.mixing)
    effect = alloc @ (dw2_du[:, None] * m)  # (4 wrench, 4 channels)
    scale = np.array([rb.mass_kg, *np.diag(rb.inertia)])
    return np.diag(effect) / scale


def match_authority(
    reference: ControlGains, reference_airframe: Airframe, target: Airframe, name: str
) -> ControlGains:
    """Gains for ``target`` that give the reference loops' dynamics: each loop's PID scaled by the ratio of
    the two airframes' channel authorities (:func:`channel_authority`); outer loop unchanged (its plant is
    ``g`` for every airframe)."""
    ratio = channel_authority(reference_airframe) / channel_authority(target)
    loops = [g.scaled(float(r)) for g, r in zip(reference.loops(), ratio)]
    return reference.replace(name=name, altitude=loops[0], roll=loops[1], pitch=loops[2], yaw=loops[3])
