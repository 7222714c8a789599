"""The paper's section 2 requirements as computed figures, each with its limit.

``requirement_rows(airframe)`` evaluates an airframe against the list in section 2 of the paper. Figures that
depend on the payload are given at the airframe's design payload (the seed: 0.5 kg, the low end of the paper's
"possible load of 0.5-1 kg"); the empty figures are reported alongside in ``detail``. No number is bent to pass.

Throttle convention: the hover throttle is the airframe's own throttle map evaluated at the hover rotor speed
(``speed_linear`` for reference [7], ``thrust_linear`` for the seed). Under a thrust-linear map the hover
throttle is ``1 / (thrust-to-weight)``, so the paper's two ranges (40-50 % throttle and 1.5:1-2:1) meet only at
exactly 50 % and 2:1.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from swarm.world.airframe import AIR_DENSITY_KG_M3, Airframe
from swarm.world.battery import hover_endurance_s

FT_M = 0.3048
IN_M = 0.0254


@dataclass(frozen=True)
class Requirement:
    """One requirement row: ``passed`` is ``lower <= value <= upper`` (either bound may be open)."""

    name: str
    value: float
    unit: str
    lower: float | None
    upper: float | None
    detail: str = ""

    @property
    def passed(self) -> bool:
        ok_low = self.lower is None or self.value >= self.lower - 1e-12
        ok_high = self.upper is None or self.value <= self.upper + 1e-12
        return bool(ok_low and ok_high and math.isfinite(self.value))

    @property
    def limit(self) -> str:
        if self.lower is not None and self.upper is not None:
            return f"{self.lower:g}-{self.upper:g} {self.unit}"
        if self.lower is not None:
            return f">= {self.lower:g} {self.unit}"
        return f"<= {self.upper:g} {self.unit}"

    def to_dict(self) -> dict:
        d = asdict(self)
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


def requirement_rows(airframe: Airframe, *, cruise_altitude_m: float = 1.8) -> list[Requirement]:
    """Evaluate section 2 of the paper.

    Args:
        airframe: The airframe.
        cruise_altitude_m: The mission's cruise height (the default scenario flies at 1.8 m = 5.9 ft).
    """
    payload = airframe.design_payload_kg
    pl = f" with {payload:g} kg payload" if payload else ""
    endurance_min = hover_endurance_s(airframe, payload) / 60.0
    endurance_empty = hover_endurance_s(airframe, 0.0) / 60.0
    rows = [
        Requirement(
            "battery life (hover)" + pl, endurance_min, "min", 10.0, None,
            f"empty: {endurance_empty:.1f} min; 4 Ah pack from full to cutoff under momentum-theory power",
        ),
        Requirement(
            "hover throttle" + pl, 100.0 * airframe.hover_throttle(payload), "%", 40.0, 50.0,
            f"empty: {100 * airframe.hover_throttle(0.0):.1f} %; {airframe.propulsion.throttle_map} throttle map",
        ),
        Requirement(
            "thrust-to-weight" + pl, airframe.thrust_to_weight(payload), ":1", 1.5, 2.0,
            f"empty: {airframe.thrust_to_weight(0.0):.2f}:1",
        ),
        Requirement(
            "maximum width", airframe.width_m / IN_M, "in", None, 30.0,
            f"{airframe.width_m:.3f} m tip to tip (2 x arm + propeller diameter)",
        ),
        Requirement(
            "total mass (empty)", airframe.mass_kg, "kg", None, 1.5,
            f"computed from the bill of materials: {airframe.computed_mass_properties.mass_kg:.3f} kg",
        ),
        Requirement(
            "payload capacity (at thrust-to-weight >= 1.5)", payload_capacity_kg(airframe), "kg", 0.5, None,
            "largest payload that keeps a 1.5:1 thrust margin",
        ),
        Requirement(
            "cruise height", cruise_altitude_m / FT_M, "ft", 5.0, 7.0, f"{cruise_altitude_m:.2f} m mission setpoint"
        ),
        Requirement(
            "ceiling" + pl, hover_ceiling_m(airframe, payload) / FT_M, "ft", 10.0, None,
            "ISA density altitude where full thrust equals weight",
        ),
    ]  # fmt: skip
    return rows


def payload_capacity_kg(airframe: Airframe, min_thrust_to_weight: float = 1.5) -> float:
    """Largest payload keeping ``thrust-to-weight >= min_thrust_to_weight``."""
    max_thrust = 4.0 * airframe.propulsion.max_thrust_per_rotor_n
    return max(max_thrust / (min_thrust_to_weight * 9.80665) - airframe.mass_kg, 0.0)


def requirements_markdown(rows: list[Requirement]) -> str:
    """A Markdown table of the rows."""
    lines = ["| requirement | value | limit | pass | detail |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r.name} | {r.value:.4g} {r.unit} | {r.limit} | {'yes' if r.passed else 'NO'} | {r.detail} |"
        )
    return "\n".join(lines) + "\n"
