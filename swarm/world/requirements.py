"""The paper's section 2 requirements as computed figures, each with its limit where the paper states one.

``requirement_rows(airframe, scenario)`` evaluates an airframe flying a scenario against the nine requirements of
section 2 of the paper. Figures that depend on the payload are given at both ends of the paper's "possible load
of 0.5 kg-1 kg" (:data:`PAYLOAD_RANGE_KG`), the empty figure in ``detail``. The cruise height, the mission ceiling,
the sensors and the link come from the scenario (the embedded default when none is given). No number is bent to
pass: a row whose requirement the paper states without a number has no limit and no verdict (``passed is
None``), and a requirement the model does not represent is a row with ``modelled=False`` and the reason.

Throttle convention: the hover throttle is the airframe's own throttle map evaluated at the hover rotor speed
(``speed_linear`` for reference [7], ``thrust_linear`` for the seed). Under a thrust-linear map the hover
throttle is ``1 / (thrust-to-weight)``, so the paper's two ranges (40-50 % throttle and 1.5:1-2:1) meet only at
exactly 50 % and 2:1.

Drop test (requirement 8): a free fall from ``h = 10 ft`` without air drag hits the ground at ``sqrt(2 g h)`` =
7.73 m/s with the energy ``m g h``; drag only lowers both, so these are upper bounds. The paper gives no limit
for either.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

from swarm.world.airframe import AIR_DENSITY_KG_M3, GRAVITY_M_S2, Airframe
from swarm.world.battery import hover_endurance_s

if TYPE_CHECKING:
    from swarm.scenario import Scenario

FT_M = 0.3048
IN_M = 0.0254
PAYLOAD_RANGE_KG = (0.5, 1.0)  # section 2, requirement 7: "for possible load of 0.5kg-1kg"
DROP_HEIGHT_M = 10.0 * FT_M  # section 2, requirement 8: "survive after falling 10 feet"


@dataclass(frozen=True)
class Requirement:
    """One requirement row.

    ``passed`` is ``lower <= value <= upper`` when the paper states a limit (either bound may be open); it is
    ``None`` when the paper states none (both bounds ``None``) or the model does not represent the requirement
    (``modelled=False``, ``value`` NaN, the reason in ``detail``).
    """

    name: str
    value: float
    unit: str
    lower: float | None
    upper: float | None
    detail: str = ""
    number: int = 0  # the requirement's number in section 2 of the paper (1-9)
    modelled: bool = True

    @property
    def passed(self) -> bool | None:
        if not self.modelled or (self.lower is None and self.upper is None):
            return None
        ok_low = self.lower is None or self.value >= self.lower - 1e-12
        ok_high = self.upper is None or self.value <= self.upper + 1e-12
        return bool(ok_low and ok_high and math.isfinite(self.value))

    @property
    def limit(self) -> str:
        if self.lower is not None and self.upper is not None:
            return f"{self.lower:g}-{self.upper:g} {self.unit}"
        if self.lower is not None:
            return f">= {self.lower:g} {self.unit}"
        if self.upper is not None:
            return f"<= {self.upper:g} {self.unit}"
        return "none stated"

    @property
    def verdict(self) -> str:
        """``yes``, ``NO``, ``-`` (no limit stated) or ``not modelled``."""
        if not self.modelled:
            return "not modelled"
        return {True: "yes", False: "NO", None: "-"}[self.passed]

    def to_dict(self) -> dict:
        d = asdict(self)
        if not math.isfinite(self.value):
            d["value"] = None  # strict JSON has no NaN
        d["limit"] = self.limit
        d["pass"] = self.passed
        return d


def isa_density_kg_m3(altitude_m: float) -> float:
    """International Standard Atmosphere density in the troposphere."""
    t = 288.15 - 0.0065 * altitude_m
    return AIR_DENSITY_KG_M3 * (t / 288.15) ** 4.2559


def hover_ceiling_m(airframe: Airframe, payload_kg: float) -> float:
    """Density altitude at which full thrust just equals the weight (thrust scales with density)."""
    ratio = 1.0 / airframe.thrust_to_weight(payload_kg)  # rho / rho0 needed
    if ratio >= 1.0:
        return 0.0
    lo, hi = 0.0, 11000.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if isa_density_kg_m3(mid) / AIR_DENSITY_KG_M3 > ratio:
            lo = mid
        else:
            hi = mid
    return lo


def drop_impact_speed_m_s(height_m: float = DROP_HEIGHT_M) -> float:
    """Speed at the ground after a free fall from rest through ``height_m`` without drag: ``sqrt(2 g h)``."""
    return math.sqrt(2.0 * GRAVITY_M_S2 * height_m)


def drop_impact_energy_j(mass_kg: float, height_m: float = DROP_HEIGHT_M) -> float:
    """Kinetic energy at the ground after that fall: ``m g h`` (= ``m v^2 / 2``)."""
    return mass_kg * GRAVITY_M_S2 * height_m


def requirement_rows(
    airframe: Airframe,
    scenario: Scenario | None = None,
    *,
    cruise_altitude_m: float | None = None,
    payloads_kg: tuple[float, ...] = PAYLOAD_RANGE_KG,
) -> list[Requirement]:
    """Evaluate section 2 of the paper, rows in the paper's order.

    Args:
        airframe: The airframe.
        scenario: The scenario it flies (cruise height, ceiling, sensors, link); ``None`` for the embedded
            default (:meth:`swarm.scenario.Scenario.default`).
        cruise_altitude_m: Overrides the scenario's ``world.cruise_altitude_m``.
        payloads_kg: Payloads at which the payload-dependent figures are given (default: both ends of the
            paper's range).
    """
    if scenario is None:
        from swarm.scenario import Scenario

        scenario = Scenario.default()
    cruise_m = scenario.world.cruise_altitude_m if cruise_altitude_m is None else float(cruise_altitude_m)
    at = [(p, f" with {p:g} kg payload" if p else " (empty)") for p in payloads_kg]
    mass = airframe.mass_kg
    rows: list[Requirement] = []
    endurance_empty = hover_endurance_s(airframe, 0.0) / 60.0
    for p, pl in at:
        rows.append(
            Requirement(
                "battery life (hover)" + pl,
                hover_endurance_s(airframe, p) / 60.0,
                "min",
                10.0,
                None,
                f"empty: {endurance_empty:.1f} min; {airframe.battery.capacity_ah:g} Ah pack from full to cutoff "
                "under momentum-theory power",
                number=1,
            )
        )
    for p, pl in at:
        rows.append(
            Requirement(
                "hover throttle" + pl,
                100.0 * airframe.hover_throttle(p),
                "%",
                40.0,
                50.0,
                f"empty: {100 * airframe.hover_throttle(0.0):.1f} %; {airframe.propulsion.throttle_map} throttle map",
                number=2,
            )
        )
    for p, pl in at:
        rows.append(
            Requirement(
                "thrust-to-weight" + pl,
                airframe.thrust_to_weight(p),
                ":1",
                1.5,
                2.0,
                f"empty: {airframe.thrust_to_weight(0.0):.2f}:1",
                number=2,
            )
        )
    rows += _sensor_rows(airframe, scenario)
    rows.append(
        Requirement(
            "autonomous take-off, hover, traverse, landing",
            math.nan,
            "",
            None,
            None,
            "not an airframe figure: the scripted pilots take off, hover, cruise and land without a human in "
            "`swarm demo` and `swarm run` (a mission outcome, not computed here)",
            number=4,
            modelled=False,
        )
    )
    rows += _link_rows(airframe, scenario)
    rows.append(
        Requirement(
            "maximum width",
            airframe.width_m / IN_M,
            "in",
            None,
            30.0,
            f"{airframe.width_m:.3f} m tip to tip (2 x arm + propeller diameter)",
            number=6,
        )
    )
    rows.append(
        Requirement(
            "total mass (empty)",
            mass,
            "kg",
            None,
            1.5,
            f"computed from the bill of materials: {airframe.computed_mass_properties.mass_kg:.3f} kg",
            number=7,
        )
    )
    top = max(payloads_kg) if payloads_kg else 0.0
    rows.append(
        Requirement(
            "payload capacity (at thrust-to-weight >= 1.5)",
            payload_capacity_kg(airframe),
            "kg",
            top,
            None,
            "largest payload that keeps a 1.5:1 thrust margin; must carry the top of the payload range",
            number=7,
        )
    )
    rows += _drop_rows(airframe, payloads_kg)
    spacing = scenario.world.layer_spacing_m
    low_ft, high_ft = (cruise_m - spacing) / FT_M, (cruise_m + spacing) / FT_M
    layers = f"the scripted pilots' layers +-{spacing:g} m span {low_ft:.2f}-{high_ft:.2f} ft" + (
        ", outside 5-7 ft" if low_ft < 5.0 - 1e-9 or high_ft > 7.0 + 1e-9 else ""
    )
    rows.append(
        Requirement(
            "cruise height",
            cruise_m / FT_M,
            "ft",
            5.0,
            7.0,
            f"{cruise_m:.2f} m: the scenario's world.cruise_altitude_m; {layers}",
            number=9,
        )
    )
    for p, pl in at:
        rows.append(
            Requirement(
                "ceiling" + pl,
                hover_ceiling_m(airframe, p) / FT_M,
                "ft",
                10.0,
                None,
                "ISA density altitude where full thrust equals weight",
                number=9,
            )
        )
    rows.append(
        Requirement(
            "mission ceiling",
            scenario.world.ceiling_m / FT_M,
            "ft",
            10.0,
            None,
            f"{scenario.world.ceiling_m:g} m: the scenario's world.ceiling_m (highest allowed altitude)",
            number=9,
        )
    )
    return rows  # fmt: skip


def _components_named(airframe: Airframe, *words: str) -> list:
    return [c for c in airframe.components if any(w in (c.name + " " + c.table3).lower() for w in words)]


def _sensor_rows(airframe: Airframe, scenario: Scenario) -> list[Requirement]:
    """Requirement 3: "sensors to estimate the relative intervals of distant objects, length and distance"."""
    s, cam = scenario.sensors, scenario.camera
    carried = ", ".join(
        sorted({c.name for c in _components_named(airframe, "camera", "imu", "lidar", "sonar")})
    )
    return [
        Requirement(
            "sensors: range to distant objects (landmark detector)",
            s.detector_range_m,
            "m",
            None,
            None,
            f"range-bearing detections within {s.detector_fov_deg:g} deg, range sigma {s.range_sigma_m:g} m, "
            f"bearing sigma {s.bearing_sigma_deg:g} deg, miss {s.miss_probability:g}, clutter {s.clutter_rate:g}"
            f"/scan; carried: {carried or 'none'}; camera {cam.width_px}x{cam.height_px} px "
            f"{cam.fov_y_deg:g} deg ({'on' if cam.enabled else 'off'}); the paper states no range",
            number=3,
        ),
    ]


def _link_rows(airframe: Airframe, scenario: Scenario) -> list[Requirement]:
    """Requirement 5: "wireless availability"."""
    radios = ", ".join(c.name for c in _components_named(airframe, "receiver", "radio", "telemetry", "wifi"))
    return [
        Requirement(
            "wireless link: range between drones",
            scenario.sensors.communication_radius_m,
            "m",
            None,
            None,
            "the scenario's sensors.communication_radius_m: an ideal link (no loss, latency or bandwidth "
            f"limit is modelled) inside it, none beyond; radio in the bill of materials: {radios or 'none'}; "
            "the paper states no range",
            number=5,
        ),
    ]


def _drop_rows(airframe: Airframe, payloads_kg: tuple[float, ...]) -> list[Requirement]:
    """Requirement 8: "protect the fans ... so that the quadcopter can survive after falling 10 feet"."""
    guards = _components_named(airframe, "guard")
    if guards:
        guard_mass = sum(c.mass_kg * c.count for c in guards)
        guard_row = Requirement(
            "propeller guards (mass)",
            guard_mass,
            "kg",
            None,
            None,
            "components: " + ", ".join(c.name for c in guards) + "; their strength is not modelled",
            number=8,
        )
    else:
        guard_row = Requirement(
            "propeller guards",
            math.nan,
            "",
            None,
            None,
            "no guard in the bill of materials (Table 3 lists none) and none in the collision geometry",
            number=8,
            modelled=False,
        )
    mass = airframe.mass_kg
    loaded = ", ".join(f"{drop_impact_energy_j(mass + p):.1f} J with {p:g} kg" for p in payloads_kg)
    h_ft = DROP_HEIGHT_M / FT_M
    return [
        guard_row,
        Requirement(
            f"drop test: impact speed after {h_ft:g} ft", drop_impact_speed_m_s(), "m/s", None, None,
            f"sqrt(2 g h), h = {DROP_HEIGHT_M:.3f} m, no drag (an upper bound); the paper gives no limit",
            number=8,
        ),
        Requirement(
            f"drop test: impact energy after {h_ft:g} ft (empty)", drop_impact_energy_j(mass), "J", None, None,
            f"m g h with {mass:.3f} kg; {loaded}; whether the frame survives it is not modelled (no structural "
            "model) and the paper gives no limit",
            number=8,
        ),
    ]  # fmt: skip


def payload_capacity_kg(airframe: Airframe, min_thrust_to_weight: float = 1.5) -> float:
    """Largest payload keeping ``thrust-to-weight >= min_thrust_to_weight``."""
    max_thrust = 4.0 * airframe.propulsion.max_thrust_per_rotor_n
    return max(max_thrust / (min_thrust_to_weight * 9.80665) - airframe.mass_kg, 0.0)


def requirements_markdown(rows: list[Requirement]) -> str:
    """A Markdown table of the rows."""
    lines = ["| # | requirement | value | limit | pass | detail |", "|---|---|---|---|---|---|"]
    for r in rows:
        value = f"{r.value:.4g} {r.unit}".strip() if r.modelled else "-"
        lines.append(f"| {r.number} | {r.name} | {value} | {r.limit} | {r.verdict} | {r.detail} |")
    return "\n".join(lines) + "\n"
