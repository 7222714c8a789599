"""``swarm airframe [--airframe NAME|PATH] [--scenario FILE] [--json]``: mass properties, propulsion and section 2.

The section 2 rows take the cruise height, ceiling, sensors and link from the scenario (the embedded default
unless ``--scenario`` names a file).
"""

from __future__ import annotations

import argparse
import json
import sys

from swarm.commands import _checks


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--airframe", default="seed", help="preset name (seed, quad_sim) or airframe TOML path"
    )
    parser.add_argument(
        "--scenario",
        default=None,
        metavar="FILE",
        help="scenario TOML whose cruise height, ceiling, sensors and link the requirements use (default: embedded)",
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of Markdown")


def summary(airframe, scenario=None) -> dict:
    """Everything the command prints, as plain data."""
    from swarm.world.battery import hover_power_w
    from swarm.world.requirements import requirement_rows

    computed = airframe.computed_mass_properties
    used = airframe.mass_properties
    prop = airframe.propulsion
    return {
        "name": airframe.name,
        "mass_kg": used.mass_kg,
        "inertia_kg_m2": used.inertia,
        "com_m": used.com,
        "mass_source": "measured" if airframe.measured else "computed",
        "computed": {"mass_kg": computed.mass_kg, "com_m": computed.com, "inertia_kg_m2": computed.inertia},
        "components": [
            {"name": c.name, "table3": c.table3, "count": c.count, "mass_kg": c.mass_kg, "source": c.source}
            for c in airframe.components
        ],
        "propulsion": {
            "thrust_coefficient_n_per_rad2_s2": prop.thrust_coefficient,
            "drag_torque_coefficient_nm_per_rad2_s2": prop.drag_torque_coefficient,
            "max_rotor_speed_rad_s": prop.max_rotor_speed_rad_s,
            "max_rotor_speed_rpm": prop.max_rotor_speed_rad_s * 60 / (2 * 3.141592653589793),
            "motor_time_constant_s": prop.motor_time_constant_s,
            "throttle_map": prop.throttle_map,
            "hover_rotor_speed_rad_s": airframe.hover_rotor_speed_rad_s(),
            "hover_power_w": hover_power_w(airframe),
        },
        "requirements": [r.to_dict() for r in requirement_rows(airframe, scenario)],
    }


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from swarm.io import _json_default
    from swarm.scenario import Scenario
    from swarm.world.requirements import requirement_rows, requirements_markdown

    airframe = _checks.load_airframe(args.airframe)
    scenario = Scenario.load(args.scenario)
    data = summary(airframe, scenario)
    if args.json:
        json.dump(data, sys.stdout, indent=2, default=_json_default)
        print()
        return 0
    computed = airframe.computed_mass_properties
    print(f"# Airframe `{airframe.name}`: {airframe.description}\n")
    print("| component | Table 3 | count | mass each (kg) | source |\n|---|---|---|---|---|")
    for c in airframe.components:
        print(f"| {c.name} | {c.table3 or '(not in Table 3)'} | {c.count} | {c.mass_kg:.4f} | {c.source} |")
    print(f"\nComputed from the bill of materials: mass {computed.mass_kg:.4f} kg, centre of mass "
          f"{np.round(computed.com, 4).tolist()} m, inertia diag {np.round(np.diag(computed.inertia), 6).tolist()} kg m^2")  # fmt: skip
    if airframe.measured:
        m = airframe.measured
        print(f"Measured (used): mass {m.mass_kg:.4f} kg, inertia diag {np.round(np.diag(m.inertia), 6).tolist()} "
              f"kg m^2 ({airframe.measured_source})")  # fmt: skip
    p = data["propulsion"]
    print(f"Propulsion: k_f {p['thrust_coefficient_n_per_rad2_s2']:.4e} N/(rad/s)^2, k_m "
          f"{p['drag_torque_coefficient_nm_per_rad2_s2']:.4e} N m/(rad/s)^2, max {p['max_rotor_speed_rpm']:.0f} rpm, "
          f"hover {p['hover_rotor_speed_rad_s'] * 60 / 6.283185307:.0f} rpm, hover power {p['hover_power_w']:.0f} W\n")  # fmt: skip
    where = args.scenario or "the embedded default scenario"
    print(f"Section 2 requirements (payload-dependent rows at both ends of 0.5-1 kg; scenario: {where}):\n")
    print(requirements_markdown(requirement_rows(airframe, scenario)))
    return 0
