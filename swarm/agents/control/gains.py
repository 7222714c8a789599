"""Gains of the cascaded controller and their TOML files (``swarm/agents/gains/<preset>.toml``)."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from swarm.errors import SwarmInputError

#: Loop order of the integrator, filter and channel arrays.
LOOPS = ("altitude", "roll", "pitch", "yaw")

#: Structures of the outer position loop (``[outer] structure`` in a gains file; see
#: :func:`swarm.agents.control.position.attitude_command`): ``pd``, a PD on the position error in the heading
#: frame; ``reference_7``, reference [7]'s Simulink "Position Controller" (the body-frame position error is the
#: desired body velocity; P on the body-velocity error, D on the measured body velocity).
OUTER_STRUCTURES = ("pd", "reference_7")
#: Keys of the ``[outer]`` table.
OUTER_KEYS = ("structure", "position_kp", "position_kd", "command_rate_weight", "max_tilt_deg")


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
        position_kp: Outer loop: ``pd``, attitude command (rad) per metre of position error; ``reference_7``,
            rad per m/s of body-velocity error, the desired body velocity being the body-frame position error
            (unit gain, 1/s), so also rad per metre.
        position_kd: Outer loop: ``pd``, rad per m/s of velocity error; ``reference_7``, rad per m/s^2 of
            measured body acceleration (the derivative block on the body velocity).
        outer_structure: ``pd`` or ``reference_7`` (:data:`OUTER_STRUCTURES`).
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
    outer_structure: str = "pd"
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
        outer_extra = set(outer) - set(OUTER_KEYS)
        if outer_extra:
            raise SwarmInputError(
                f"{where}.outer.{sorted(outer_extra)[0]}", "unknown key", f"use {', '.join(OUTER_KEYS)}"
            )
        structure = outer.get("structure", "pd")
        if structure not in OUTER_STRUCTURES:
            raise SwarmInputError(
                f"{where}.outer.structure",
                f"unknown structure {structure!r}",
                f"use {' or '.join(OUTER_STRUCTURES)}",
            )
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
            outer_structure=structure,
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
        if gains.outer_structure == "reference_7" and gains.command_rate_weight:
            raise SwarmInputError(
                f"{where}.outer.command_rate_weight",
                "the reference_7 structure has no command-rate feed-forward",
                'remove command_rate_weight or use structure = "pd"',
            )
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
        lines += ["[outer]"]
        if self.outer_structure != "pd":
            lines.append(f'structure = "{self.outer_structure}"')
        lines += [f"position_kp = {self.position_kp!r}", f"position_kd = {self.position_kd!r}"]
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
