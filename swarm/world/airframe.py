"""The delivery quadrotor's airframe, built from its bill of materials (paper section 3.2, Table 3).

An :class:`Airframe` is a frozen description read from a TOML data file: the components (mass, a simple shape,
a size and a pose each), the plus-configuration rotor geometry, the propulsion (motor, propeller, throttle map)
and the battery. Mass properties are *computed* from the components (shape inertias plus the parallel-axis
theorem); a preset may also state *measured* figures, which then take precedence (``quad_sim`` does: its mass
and inertia are reference [7]'s own), and both are reported.

Frames and conventions (used everywhere in :mod:`swarm`):

* Body frame: x forward, y left, z up; origin at the geometric centre of the hub.
* Plus configuration: rotor 1 front (+x), 2 left (+y), 3 back (-x), 4 right (-y).
* Spin (paper section 2.1): front and back rotors spin clockwise seen from above (spin vector -z), left and
  right counter-clockwise (+z). The air's drag torque on a rotor opposes its spin and is passed to the airframe
  through the motor, so a clockwise rotor pushes the body *counter-clockwise*. The body's yaw torque is therefore
  ``tau_z = k_m (w1^2 - w2^2 + w3^2 - w4^2)`` (positive = counter-clockwise seen from above). Reference [7]'s
  Simulink model writes ``cq(-w1^2 + w2^2 - w3^2 + w4^2)``, i.e. the opposite sign; our ``quad_sim`` preset keeps
  the paper's spin directions, so its yaw torque has our sign (the magnitude ``cq`` is the reference's).
* Roll torque ``tau_x = d k_f (w2^2 - w4^2)``, pitch torque ``tau_y = d k_f (w3^2 - w1^2)``, with ``d`` the arm
  length (both as in reference [7]).

Thrust coefficient ``k_f`` is in N/(rad/s)^2 and drag-torque coefficient ``k_m`` in N m/(rad/s)^2. A preset
gives either the propeller's dimensionless static coefficients (``C_T``, ``C_P``; ``T = C_T rho n^2 D^4`` and
``P = C_P rho n^3 D^5`` with ``n`` in rev/s), from which ``k_f = C_T rho D^4 / (4 pi^2)`` and
``k_m = C_P rho D^5 / (8 pi^3)``, or ``k_f`` and ``k_m`` directly.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from swarm.errors import SwarmInputError

GRAVITY_M_S2 = 9.80665
AIR_DENSITY_KG_M3 = 1.225  # ISA sea level
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)

#: Rotor unit directions in the body frame, in rotor order 1..4 (front, left, back, right).
ROTOR_DIRECTIONS = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
#: Spin sign of each rotor about body +z (paper: front/back clockwise seen from above -> -1).
PAPER_SPIN = (-1, +1, -1, +1)

SHAPES = ("box", "cylinder", "sphere")
PLACEMENTS = ("point", "rotors", "arms", "ring")


def _as_vec(value: Any, n: int, where: str) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise SwarmInputError(
            where, f"expected {n} numbers, got {value!r}", "write a list of numbers"
        ) from None
    if arr.size != n or not np.all(np.isfinite(arr)):
        raise SwarmInputError(
            where, f"expected {n} finite numbers, got {value!r}", f"give exactly {n} numbers"
        )
    return tuple(float(x) for x in arr)


def shape_inertia(shape: str, mass_kg: float, size_m: tuple[float, ...]) -> np.ndarray:
    """Inertia (3x3, kg m^2) of a uniform solid about its own centroid, axes aligned with its size.

    Args:
        shape: ``box`` (size = lx, ly, lz), ``cylinder`` (size = radius, length; axis along z) or
            ``sphere`` (size = radius).
        mass_kg: Mass.
        size_m: Dimensions as above.
    """
    m = mass_kg
    if shape == "box":
        lx, ly, lz = size_m
        return np.diag([m * (ly**2 + lz**2), m * (lx**2 + lz**2), m * (lx**2 + ly**2)]) / 12.0
    if shape == "cylinder":
        r, length = size_m
        ixx = m * (3.0 * r**2 + length**2) / 12.0
        return np.diag([ixx, ixx, 0.5 * m * r**2])
    if shape == "sphere":
        (r,) = size_m
        return np.eye(3) * 0.4 * m * r**2
    raise ValueError(f"unknown shape {shape!r}")


@dataclass(frozen=True)
class MassProperties:
    """Mass, centre of mass (body frame, m) and inertia about the centre of mass (body axes, kg m^2)."""

    mass_kg: float
    com_m: tuple[float, float, float]
    inertia_kg_m2: tuple[tuple[float, float, float], ...]

    @property
    def inertia(self) -> np.ndarray:
        """The inertia tensor as a (3, 3) array."""
        return np.array(self.inertia_kg_m2, dtype=float)

    @property
    def com(self) -> np.ndarray:
        return np.array(self.com_m, dtype=float)


@dataclass(frozen=True)
class Component:
    """One line of the bill of materials, instanced ``count`` times.

    Attributes:
        name: Identifier (unique within the airframe).
        table3: The paper's Table 3 line this realises ("" for parts the table leaves out, e.g. ESCs).
        mass_kg: Mass of one instance.
        shape: ``box``, ``cylinder`` or ``sphere`` (see :func:`shape_inertia`).
        size_m: Shape dimensions of one instance (for ``arms`` placement the box's x is along the arm).
        positions_m: Body-frame centroid of each instance.
        yaws_rad: Rotation about body z of each instance (arms point along their rotor).
        source: Where the mass and size figures come from.
        visual: Whether the SDF draws it (tiny parts are mass only).
    """

    name: str
    table3: str
    mass_kg: float
    shape: str
    size_m: tuple[float, ...]
    positions_m: tuple[tuple[float, float, float], ...]
    yaws_rad: tuple[float, ...]
    source: str
    visual: bool = True

    @property
    def count(self) -> int:
        return len(self.positions_m)

    @property
    def total_mass_kg(self) -> float:
        return self.mass_kg * self.count

    def instance_inertia(self, k: int) -> np.ndarray:
        """Inertia of instance ``k`` about its own centroid in body axes."""
        inertia = shape_inertia(self.shape, self.mass_kg, self.size_m)
        c, s = math.cos(self.yaws_rad[k]), math.sin(self.yaws_rad[k])
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return rot @ inertia @ rot.T


def compute_mass_properties(
    parts: list[tuple[float, np.ndarray, np.ndarray]],
) -> MassProperties:
    """Combine rigid parts ``(mass_kg, position_m (3,), inertia_about_own_com (3,3))``.

    Uses the parallel-axis theorem: ``I = sum(I_i + m_i (|d_i|^2 E - d_i d_i^T))`` with ``d_i`` the part's
    offset from the combined centre of mass.
    """
    masses = np.array([p[0] for p in parts], dtype=float)
    total = float(masses.sum())
    if total <= 0.0:
        raise ValueError("total mass must be positive")
    positions = np.array([p[1] for p in parts], dtype=float).reshape(-1, 3)
    com = (masses[:, None] * positions).sum(axis=0) / total
    inertia = np.zeros((3, 3))
    for (m, _, i_own), pos in zip(parts, positions, strict=True):
        d = pos - com
        inertia += np.asarray(i_own, dtype=float) + m * (float(d @ d) * np.eye(3) - np.outer(d, d))
    inertia = 0.5 * (inertia + inertia.T)
    return MassProperties(total, tuple(com.tolist()), tuple(tuple(r) for r in inertia.tolist()))


THROTTLE_MAPS = ("speed_linear", "thrust_linear")


def rotor_speed_for_throttle(
    throttle: np.ndarray,
    *,
    throttle_map: str,
    zero_throttle_speed_rad_s: float,
    max_rotor_speed_rad_s: float,
    cutoff: float,
) -> np.ndarray:
    """The throttle map (the one of the project): rotor speed (rad/s) for a throttle fraction.

    The throttle is saturated to 0..1 and the motor is off (0 rad/s) below ``cutoff``. ``speed_linear``:
    ``w = w0 + (w_max - w0) u`` (reference [7]'s map); ``thrust_linear``: ``w = w_max sqrt(u)`` (thrust linear in
    the throttle), 0 at zero throttle. Plain numpy arithmetic, so it runs on Drake ``AutoDiffXd`` arrays too
    (no square root of zero).
    """
    u = np.clip(throttle, 0.0, 1.0)
    wmax = max_rotor_speed_rad_s
    if throttle_map == "speed_linear":
        w0 = zero_throttle_speed_rad_s
        w = w0 + (wmax - w0) * u
        off = throttle < cutoff
    else:
        w = wmax * np.sqrt(np.maximum(u, 1e-12))
        off = (throttle < cutoff) | (u <= 0.0)
    return np.where(off, 0.0 * w, w)


def throttle_for_rotor_speed(
    rotor_speed_rad_s: np.ndarray,
    *,
    throttle_map: str,
    zero_throttle_speed_rad_s: float,
    max_rotor_speed_rad_s: float,
) -> np.ndarray:
    """Throttle fraction that commands a rotor speed (the inverse of :func:`rotor_speed_for_throttle`)."""
    wmax = max_rotor_speed_rad_s
    if throttle_map == "speed_linear":
        w0 = zero_throttle_speed_rad_s
        return (rotor_speed_rad_s - w0) / (wmax - w0)
    return (rotor_speed_rad_s / wmax) ** 2


@dataclass(frozen=True)
class Propulsion:
    """Motors, propellers and the throttle map of the four rotors (all identical).

    Attributes:
        thrust_coefficient: ``k_f``, thrust per rotor = ``k_f w^2`` (N/(rad/s)^2).
        drag_torque_coefficient: ``k_m``, drag torque per rotor = ``k_m w^2`` (N m/(rad/s)^2).
        max_rotor_speed_rad_s: Saturation at full throttle and nominal voltage.
        min_rotor_speed_rad_s: Lowest running speed (below ``throttle_cutoff`` the motor stops: 0).
        motor_time_constant_s: First-order lag from commanded to actual rotor speed.
        throttle_map: ``speed_linear`` (rotor speed = w0 + (w_max - w0) * throttle, reference [7]'s map) or
            ``thrust_linear`` (thrust = throttle * max thrust, a thrust-linearised ESC as PX4 uses).
        throttle_zero_rotor_speed_rad_s: ``w0`` of the speed-linear map.
        throttle_cutoff: Throttle fraction below which the motor is off.
        rotor_inertia_kg_m2: Rotor plus motor bell inertia about the spin axis.
        prop_diameter_m: Propeller diameter (rotor disc area for momentum theory; width).
        prop_pitch_m: Propeller pitch (documentation; the coefficients carry its effect).
        motor_kv_rpm_per_v: Motor velocity constant (0 when unknown).
        figure_of_merit: Hover figure of merit of the propeller (ideal power / shaft power).
        motor_esc_efficiency: Electrical-to-shaft efficiency of motor plus ESC.
        source: Where the figures come from.
    """

    thrust_coefficient: float
    drag_torque_coefficient: float
    max_rotor_speed_rad_s: float
    min_rotor_speed_rad_s: float
    motor_time_constant_s: float
    throttle_map: str
    throttle_zero_rotor_speed_rad_s: float
    throttle_cutoff: float
    rotor_inertia_kg_m2: float
    prop_diameter_m: float
    prop_pitch_m: float
    motor_kv_rpm_per_v: float
    figure_of_merit: float
    motor_esc_efficiency: float
    source: str = ""

    @property
    def max_thrust_per_rotor_n(self) -> float:
        return self.thrust_coefficient * self.max_rotor_speed_rad_s**2

    @property
    def disc_area_m2(self) -> float:
        return math.pi * (0.5 * self.prop_diameter_m) ** 2

    @property
    def power_efficiency(self) -> float:
        """Momentum-theory (ideal induced) power over this gives electrical power."""
        return self.figure_of_merit * self.motor_esc_efficiency

    def throttle_for_speed(self, rotor_speed_rad_s: np.ndarray | float) -> np.ndarray:
        """Throttle fraction (0..1) that commands the given rotor speed."""
        return throttle_for_rotor_speed(
            np.asarray(rotor_speed_rad_s, dtype=float),
            throttle_map=self.throttle_map,
            zero_throttle_speed_rad_s=self.throttle_zero_rotor_speed_rad_s,
            max_rotor_speed_rad_s=self.max_rotor_speed_rad_s,
        )

    def speed_for_throttle(self, throttle: np.ndarray | float) -> np.ndarray:
        """Rotor speed (rad/s) for a throttle fraction, saturated to 0..1 and cut below the cutoff."""
        return rotor_speed_for_throttle(
            np.asarray(throttle, dtype=float),
            throttle_map=self.throttle_map,
            zero_throttle_speed_rad_s=self.throttle_zero_rotor_speed_rad_s,
            max_rotor_speed_rad_s=self.max_rotor_speed_rad_s,
            cutoff=self.throttle_cutoff,
        )


@dataclass(frozen=True)
class BatterySpec:
    """A LiPo pack (see :mod:`swarm.world.battery` for the model).

    Attributes:
        cells_series: Cells in series (5 for 5S).
        capacity_ah: Rated capacity.
        internal_resistance_ohm: Pack DC resistance.
        cell_cutoff_v: Open-circuit cell voltage at which the pack counts as empty (state of charge 0).
        avionics_power_w: Constant draw of flight controller, receiver, camera and IMU.
        solar_panel_area_m2: Optional solar panel (the paper's future work); 0 for none.
        solar_efficiency: Panel efficiency.
        source: Where the figures come from.
    """

    cells_series: int
    capacity_ah: float
    internal_resistance_ohm: float
    cell_cutoff_v: float = 3.3
    avionics_power_w: float = 3.0
    solar_panel_area_m2: float = 0.0
    solar_efficiency: float = 0.2
    source: str = ""

    @property
    def nominal_voltage_v(self) -> float:
        return 3.7 * self.cells_series

    @property
    def energy_wh(self) -> float:
        return self.nominal_voltage_v * self.capacity_ah


@dataclass(frozen=True)
class Airframe:
    """A delivery quadrotor: components, rotor geometry, propulsion, battery, drag.

    Build one with :meth:`preset` or :meth:`from_file`; all figures are SI.
    """

    name: str
    description: str
    components: tuple[Component, ...]
    arm_length_m: float
    rotor_height_m: float
    propulsion: Propulsion
    battery: BatterySpec
    linear_drag_n_s_per_m: tuple[float, float, float]
    design_payload_kg: float
    max_payload_kg: float
    spin_directions: tuple[int, int, int, int] = PAPER_SPIN
    measured: MassProperties | None = None
    measured_source: str = ""
    source_file: str = ""

    # ----- construction -------------------------------------------------------------------------------
    @classmethod
    def preset(cls, name: str) -> Airframe:
        """Load a preset shipped with the package (``seed`` or ``quad_sim``; see :func:`preset_names`)."""
        names = preset_names()
        if name not in names:
            raise SwarmInputError("airframe", f"unknown preset {name!r}", f"use one of {', '.join(names)}")
        text = resources.files("swarm.world").joinpath("presets", f"{name}.toml").read_text("utf-8")
        return cls.from_dict(tomllib.loads(text), source=f"preset:{name}")

    @classmethod
    def from_file(cls, path: str | Path) -> Airframe:
        """Load a user's airframe TOML file (same schema as the presets)."""
        from swarm.io import read_toml

        return cls.from_dict(read_toml(path, field="airframe", what="an airframe .toml"), source=str(path))

    @classmethod
    def load(cls, name_or_path: str | Path) -> Airframe:
        """A preset name or a path to a TOML file."""
        if isinstance(name_or_path, str) and name_or_path in preset_names():
            return cls.preset(name_or_path)
        if not Path(name_or_path).is_file():
            raise SwarmInputError(
                "airframe",
                f"{str(name_or_path)!r} is neither a preset nor a file",
                f"use one of {', '.join(preset_names())} or the path of an airframe .toml",
            )
        return cls.from_file(name_or_path)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, source: str = "") -> Airframe:
        """Build from the TOML schema (see ``swarm/world/presets/seed.toml`` for a commented example)."""
        return _parse_airframe(data, source)

    # ----- geometry -----------------------------------------------------------------------------------
    @property
    def rotor_positions_m(self) -> np.ndarray:
        """(4, 3) rotor hub positions in the body frame, order front, left, back, right."""
        xy = ROTOR_DIRECTIONS * self.arm_length_m
        return np.column_stack([xy, np.full(4, self.rotor_height_m)])

    @property
    def width_m(self) -> float:
        """Tip-to-tip width across two opposite rotors (plus configuration)."""
        return 2.0 * self.arm_length_m + self.propulsion.prop_diameter_m

    # ----- mass properties ----------------------------------------------------------------------------
    @functools.cached_property
    def computed_mass_properties(self) -> MassProperties:
        """From the bill of materials (shape inertias plus the parallel-axis theorem)."""
        parts = []
        for comp in self.components:
            for k, pos in enumerate(comp.positions_m):
                parts.append((comp.mass_kg, np.array(pos), comp.instance_inertia(k)))
        return compute_mass_properties(parts)

    @property
    def mass_properties(self) -> MassProperties:
        """The figures the simulation uses: measured where the preset states them, else computed."""
        return self.measured if self.measured is not None else self.computed_mass_properties

    @property
    def mass_kg(self) -> float:
        return self.mass_properties.mass_kg

    @property
    def inertia(self) -> np.ndarray:
        return self.mass_properties.inertia

    def with_payload_mass_properties(self, payload_kg: float) -> MassProperties:
        """Mass properties with a payload (a point mass 5 cm below the centre of mass)."""
        base = self.mass_properties
        if payload_kg <= 0.0:
            return base
        below = base.com + np.array([0.0, 0.0, -0.05])
        return compute_mass_properties(
            [(base.mass_kg, base.com, base.inertia), (payload_kg, below, np.zeros((3, 3)))]
        )

    # ----- propulsion ---------------------------------------------------------------------------------
    def hover_rotor_speed_rad_s(self, payload_kg: float = 0.0) -> float:
        """Rotor speed at which the four rotors carry the weight."""
        weight = (self.mass_kg + payload_kg) * GRAVITY_M_S2
        return math.sqrt(weight / (4.0 * self.propulsion.thrust_coefficient))

    def hover_throttle(self, payload_kg: float = 0.0) -> float:
        """Throttle fraction at hover under the preset's throttle map."""
        return float(self.propulsion.throttle_for_speed(self.hover_rotor_speed_rad_s(payload_kg)))

    def thrust_to_weight(self, payload_kg: float = 0.0) -> float:
        """Maximum total thrust over weight."""
        weight = (self.mass_kg + payload_kg) * GRAVITY_M_S2
        return 4.0 * self.propulsion.max_thrust_per_rotor_n / weight

    @property
    def mixer(self) -> np.ndarray:
        """(4, 4) matrix ``A`` with ``[thrust, tau_x, tau_y, tau_z] = A @ w**2`` (body frame)."""
        kf, km = self.propulsion.thrust_coefficient, self.propulsion.drag_torque_coefficient
        pos = self.rotor_positions_m
        spin = np.asarray(self.spin_directions, dtype=float)
        return np.vstack([np.full(4, kf), kf * pos[:, 1], -kf * pos[:, 0], -km * spin])

    def hover_rotor_speeds_rad_s(self, payload_kg: float = 0.0) -> np.ndarray:
        """(4,) rotor speeds that hover the airframe with zero torque about its centre of mass.

        Unlike :meth:`hover_rotor_speed_rad_s` (equal speeds), this accounts for a centre of mass off the hub
        centre: it solves ``[W, 0, 0, 0] = A_c @ w**2`` with ``A_c`` the mixer about the centre of mass.
        """
        mp = self.with_payload_mass_properties(payload_kg)
        kf, km = self.propulsion.thrust_coefficient, self.propulsion.drag_torque_coefficient
        arm = self.rotor_positions_m - mp.com
        spin = np.asarray(self.spin_directions, dtype=float)
        mixer_c = np.vstack([np.full(4, kf), kf * arm[:, 1], -kf * arm[:, 0], -km * spin])
        w2 = np.linalg.solve(mixer_c, np.array([mp.mass_kg * GRAVITY_M_S2, 0.0, 0.0, 0.0]))
        if np.any(w2 <= 0.0):
            raise ValueError("the centre of mass lies outside the rotor polygon: no hover solution")
        return np.sqrt(w2)

    def to_sdf(self, *, model_name: str = "quadrotor") -> str:
        """The SDF model of this airframe (see :func:`swarm.world.sdf.airframe_to_sdf`)."""
        from swarm.world.sdf import airframe_to_sdf

        return airframe_to_sdf(self, model_name=model_name)

    def replace(self, **changes: Any) -> Airframe:
        """A copy with some fields changed (the dataclass is frozen)."""
        return dataclasses.replace(self, **changes)


# ------------------------------------------------------------------------------------------------------
# parsing
# ------------------------------------------------------------------------------------------------------
def preset_names() -> list[str]:
    """Names of the airframe presets shipped in ``swarm/world/presets``."""
    folder = resources.files("swarm.world").joinpath("presets")
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


_TOP_KEYS = {
    "name", "description", "design_payload_kg", "max_payload_kg", "geometry", "propulsion", "battery",
    "drag", "component", "measured", "spin_directions",
}  # fmt: skip
_PROP_KEYS = {
    "thrust_coefficient_ct", "power_coefficient_cp", "thrust_coefficient_n_per_rad2_s2",
    "drag_torque_coefficient_nm_per_rad2_s2", "max_rotor_speed_rad_s", "max_rotor_speed_rpm",
    "min_rotor_speed_rad_s", "motor_time_constant_s", "throttle_map", "throttle_zero_rotor_speed_rpm",
    "throttle_cutoff", "rotor_inertia_kg_m2", "prop_diameter_m", "prop_pitch_m", "motor_kv_rpm_per_v",
    "motor_resistance_ohm", "motor_no_load_current_a", "figure_of_merit", "motor_esc_efficiency", "source",
}  # fmt: skip
_COMP_KEYS = {
    "name", "table3", "count", "mass_kg", "shape", "size_m", "position_m", "positions_m", "placement",
    "offset_m", "ring_radius_m", "source", "visual",
}  # fmt: skip


def _check_keys(table: Mapping[str, Any], allowed: set[str], where: str) -> None:
    for key in table:
        if key.startswith("_"):
            continue
        if key not in allowed:
            raise SwarmInputError(
                f"{where}.{key}" if where else key, "unknown key", f"use one of {', '.join(sorted(allowed))}"
            )


def _num(
    table: Mapping[str, Any],
    key: str,
    where: str,
    *,
    default: float | None = None,
    positive=False,
    nonneg=False,
):
    if key not in table:
        if default is None:
            raise SwarmInputError(f"{where}.{key}", "missing", "add it")
        return float(default)
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SwarmInputError(f"{where}.{key}", f"expected a number, got {value!r}", "write a number")
    value = float(value)
    if not math.isfinite(value):
        raise SwarmInputError(f"{where}.{key}", "must be finite", "write a finite number")
    if positive and value <= 0.0:
        raise SwarmInputError(f"{where}.{key}", f"must be positive, got {value}", "give a value > 0")
    if nonneg and value < 0.0:
        raise SwarmInputError(f"{where}.{key}", f"must not be negative, got {value}", "give a value >= 0")
    return value


def _parse_propulsion(p: Mapping[str, Any]) -> tuple[Propulsion, tuple[float, float]]:
    """The propulsion table, plus the motor resistance and no-load current for the speed model."""
    w = "propulsion"
    _check_keys(p, _PROP_KEYS, w)
    diameter = _num(p, "prop_diameter_m", w, positive=True)
    rho = AIR_DENSITY_KG_M3
    if "thrust_coefficient_ct" in p:
        ct = _num(p, "thrust_coefficient_ct", w, positive=True)
        cp = _num(p, "power_coefficient_cp", w, positive=True)
        kf = ct * rho * diameter**4 / (4.0 * math.pi**2)
        km = cp * rho * diameter**5 / (8.0 * math.pi**3)
    else:
        kf = _num(p, "thrust_coefficient_n_per_rad2_s2", w, positive=True)
        km = _num(p, "drag_torque_coefficient_nm_per_rad2_s2", w, positive=True)
    kv = _num(p, "motor_kv_rpm_per_v", w, default=0.0, nonneg=True)
    if "max_rotor_speed_rad_s" in p:
        w_max = _num(p, "max_rotor_speed_rad_s", w, positive=True)
    elif "max_rotor_speed_rpm" in p:
        w_max = _num(p, "max_rotor_speed_rpm", w, positive=True) / RPM_PER_RAD_S
    else:
        w_max = 0.0  # derived from the motor model once the battery voltage is known
    throttle_map = p.get("throttle_map", "speed_linear")
    if throttle_map not in THROTTLE_MAPS:
        raise SwarmInputError(
            f"{w}.throttle_map", f"unknown map {throttle_map!r}", "use speed_linear or thrust_linear"
        )
    return Propulsion(
        thrust_coefficient=kf,
        drag_torque_coefficient=km,
        max_rotor_speed_rad_s=w_max,
        min_rotor_speed_rad_s=_num(p, "min_rotor_speed_rad_s", w, default=0.0, nonneg=True),
        motor_time_constant_s=_num(p, "motor_time_constant_s", w, positive=True),
        throttle_map=throttle_map,
        throttle_zero_rotor_speed_rad_s=_num(p, "throttle_zero_rotor_speed_rpm", w, default=0.0, nonneg=True)
        / RPM_PER_RAD_S,
        throttle_cutoff=_num(p, "throttle_cutoff", w, default=0.0, nonneg=True),
        rotor_inertia_kg_m2=_num(p, "rotor_inertia_kg_m2", w, positive=True),
        prop_diameter_m=diameter,
        prop_pitch_m=_num(p, "prop_pitch_m", w, default=0.0, nonneg=True),
        motor_kv_rpm_per_v=kv,
        figure_of_merit=_num(p, "figure_of_merit", w, default=0.6, positive=True),
        motor_esc_efficiency=_num(p, "motor_esc_efficiency", w, default=0.8, positive=True),
        source=str(p.get("source", "")),
    ), (
        _num(p, "motor_resistance_ohm", w, default=0.0, nonneg=True),
        _num(p, "motor_no_load_current_a", w, default=0.0, nonneg=True),
    )


def motor_max_speed_rad_s(
    kv_rpm_per_v: float, resistance_ohm: float, no_load_current_a: float, km: float, volts: float
):
    """Steady speed of a DC motor at full voltage driving a propeller of drag-torque coefficient ``km``.

    Solves ``V = R (km w^2 Kt^-1 + I0) + w Kt`` with ``Kt = 1/Kv`` (SI, V s/rad).
    """
    kv = kv_rpm_per_v / RPM_PER_RAD_S  # rad/s per volt
    a = resistance_ohm * km * kv
    b = 1.0 / kv
    c = resistance_ohm * no_load_current_a - volts
    if a == 0.0:
        return -c / b
    return (-b + math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)


def _placements(comp: Mapping[str, Any], where: str, arm_length: float, rotor_height: float):
    placement = comp.get("placement", "point")
    if placement not in PLACEMENTS:
        raise SwarmInputError(
            f"{where}.placement", f"unknown placement {placement!r}", f"use one of {PLACEMENTS}"
        )
    offset = np.array(_as_vec(comp.get("offset_m", [0, 0, 0]), 3, f"{where}.offset_m"))
    yaw_of = [0.0, 0.5 * math.pi, math.pi, -0.5 * math.pi]
    if placement == "point":
        if "positions_m" in comp:
            pos = [
                np.array(_as_vec(v, 3, f"{where}.positions_m[{k}]"))
                for k, v in enumerate(comp["positions_m"])
            ]
        else:
            pos = [np.array(_as_vec(comp.get("position_m", [0, 0, 0]), 3, f"{where}.position_m"))]
        return [tuple(p.tolist()) for p in pos], [0.0] * len(pos)
    if placement == "rotors":
        pts = [
            np.array([dx * arm_length, dy * arm_length, rotor_height]) + offset for dx, dy in ROTOR_DIRECTIONS
        ]
        return [tuple(p.tolist()) for p in pts], yaw_of
    if placement == "arms":
        pts = [
            np.array([dx * arm_length / 2, dy * arm_length / 2, 0.0]) + offset for dx, dy in ROTOR_DIRECTIONS
        ]
        return [tuple(p.tolist()) for p in pts], yaw_of
    count = int(comp.get("count", 1))
    radius = _num(comp, "ring_radius_m", where, positive=True)
    angles = [2.0 * math.pi * (k + 0.5) / count for k in range(count)]
    pts = [np.array([radius * math.cos(a), radius * math.sin(a), 0.0]) + offset for a in angles]
    return [tuple(p.tolist()) for p in pts], [0.0] * count


def _parse_component(
    comp: Mapping[str, Any], where: str, arm_length: float, rotor_height: float
) -> Component:
    _check_keys(comp, _COMP_KEYS, where)
    name = comp.get("name")
    if not isinstance(name, str) or not name:
        raise SwarmInputError(f"{where}.name", "missing or not a string", "give each component a name")
    where = f"component[{name}]"
    shape = comp.get("shape", "box")
    if shape not in SHAPES:
        raise SwarmInputError(f"{where}.shape", f"unknown shape {shape!r}", f"use one of {', '.join(SHAPES)}")
    n_size = {"box": 3, "cylinder": 2, "sphere": 1}[shape]
    size = _as_vec(comp.get("size_m"), n_size, f"{where}.size_m")
    if min(size) <= 0.0:
        raise SwarmInputError(
            f"{where}.size_m", "sizes must be positive", "give positive dimensions in metres"
        )
    positions, yaws = _placements(comp, where, arm_length, rotor_height)
    count = comp.get("count", len(positions))
    if count != len(positions):
        raise SwarmInputError(
            f"{where}.count",
            f"is {count} but {len(positions)} positions follow from placement",
            "make count match the placement (4 for rotors/arms) or list positions_m",
        )
    return Component(
        name=name,
        table3=str(comp.get("table3", "")),
        mass_kg=_num(comp, "mass_kg", where, positive=True),
        shape=shape,
        size_m=size,
        positions_m=tuple(positions),
        yaws_rad=tuple(yaws),
        source=str(comp.get("source", "")),
        visual=bool(comp.get("visual", True)),
    )


def _parse_airframe(data: Mapping[str, Any], source: str) -> Airframe:
    _check_keys(data, _TOP_KEYS, "")
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise SwarmInputError("name", "missing", "give the airframe a name")
    geo = data.get("geometry", {})
    _check_keys(geo, {"arm_length_m", "rotor_height_m"}, "geometry")
    arm = _num(geo, "arm_length_m", "geometry", positive=True)
    rotor_h = _num(geo, "rotor_height_m", "geometry", default=0.0)
    propulsion, (r_motor, i0) = _parse_propulsion(data.get("propulsion", {}))
    b = data.get("battery", {})
    _check_keys(
        b,
        {"cells_series", "capacity_ah", "internal_resistance_ohm", "cell_cutoff_v", "avionics_power_w",
         "solar_panel_area_m2", "solar_efficiency", "source"},
        "battery",
    )  # fmt: skip
    battery = BatterySpec(
        cells_series=int(_num(b, "cells_series", "battery", positive=True)),
        capacity_ah=_num(b, "capacity_ah", "battery", positive=True),
        internal_resistance_ohm=_num(b, "internal_resistance_ohm", "battery", nonneg=True),
        cell_cutoff_v=_num(b, "cell_cutoff_v", "battery", default=3.3, positive=True),
        avionics_power_w=_num(b, "avionics_power_w", "battery", default=3.0, nonneg=True),
        solar_panel_area_m2=_num(b, "solar_panel_area_m2", "battery", default=0.0, nonneg=True),
        solar_efficiency=_num(b, "solar_efficiency", "battery", default=0.2, nonneg=True),
        source=str(b.get("source", "")),
    )
    if propulsion.max_rotor_speed_rad_s == 0.0:
        if propulsion.motor_kv_rpm_per_v <= 0.0:
            raise SwarmInputError(
                "propulsion.max_rotor_speed_rad_s", "missing", "give it, or motor_kv_rpm_per_v"
            )
        w_max = motor_max_speed_rad_s(
            propulsion.motor_kv_rpm_per_v,
            r_motor,
            i0,
            propulsion.drag_torque_coefficient,
            battery.nominal_voltage_v,
        )
        propulsion = dataclasses.replace(propulsion, max_rotor_speed_rad_s=w_max)
    drag = data.get("drag", {})
    _check_keys(drag, {"linear_drag_n_s_per_m", "source"}, "drag")
    lin = _as_vec(drag.get("linear_drag_n_s_per_m", [0.0, 0.0, 0.0]), 3, "drag.linear_drag_n_s_per_m")
    if min(lin) < 0.0:
        raise SwarmInputError("drag.linear_drag_n_s_per_m", "must not be negative", "give values >= 0")
    comps_raw = data.get("component", [])
    if not comps_raw:
        raise SwarmInputError(
            "component", "no components", "list the bill of materials as [[component]] tables"
        )
    comps = tuple(_parse_component(c, f"component[{k}]", arm, rotor_h) for k, c in enumerate(comps_raw))
    names = [c.name for c in comps]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise SwarmInputError(
            f"component[{sorted(dup)[0]}].name", "appears twice", "give each component a unique name"
        )
    measured = None
    measured_source = ""
    if "measured" in data:
        m = data["measured"]
        _check_keys(m, {"mass_kg", "inertia_kg_m2", "com_m", "source"}, "measured")
        inertia_raw = np.asarray(m.get("inertia_kg_m2"), dtype=float)
        inertia = np.diag(inertia_raw) if inertia_raw.shape == (3,) else inertia_raw
        if inertia.shape != (3, 3) or np.any(np.linalg.eigvalsh(0.5 * (inertia + inertia.T)) <= 0):
            raise SwarmInputError(
                "measured.inertia_kg_m2",
                "must be 3 positive moments or a positive-definite 3x3",
                "fix the inertia",
            )
        measured = MassProperties(
            _num(m, "mass_kg", "measured", positive=True),
            _as_vec(m.get("com_m", [0, 0, 0]), 3, "measured.com_m"),
            tuple(tuple(r) for r in inertia.tolist()),
        )
        measured_source = str(m.get("source", ""))
    spin = tuple(int(s) for s in data.get("spin_directions", PAPER_SPIN))
    if len(spin) != 4 or any(s not in (-1, 1) for s in spin):
        raise SwarmInputError("spin_directions", f"got {spin}", "give four of +1 (counter-clockwise) or -1")
    return Airframe(
        name=name,
        description=str(data.get("description", "")),
        components=comps,
        arm_length_m=arm,
        rotor_height_m=rotor_h,
        propulsion=propulsion,
        battery=battery,
        linear_drag_n_s_per_m=lin,
        design_payload_kg=_num(data, "design_payload_kg", "", default=0.0, nonneg=True),
        max_payload_kg=_num(data, "max_payload_kg", "", default=0.0, nonneg=True),
        spin_directions=spin,  # type: ignore[arg-type]
        measured=measured,
        measured_source=measured_source,
        source_file=source,
    )


__all__ = [
    "Airframe",
    "BatterySpec",
    "Component",
    "MassProperties",
    "Propulsion",
    "compute_mass_properties",
    "motor_max_speed_rad_s",
    "preset_names",
    "shape_inertia",
    "GRAVITY_M_S2",
    "AIR_DENSITY_KG_M3",
]
