"""Generate an SDF model (SDFormat 1.9) of an :class:`~swarm.world.airframe.Airframe`.

The model has one link, ``body``, whose frame is the airframe's body frame (x forward, y left, z up, origin
at the hub centre). Its ``<inertial>`` block is the airframe's ``mass_properties`` (the centre of mass as
the inertial pose, the inertia tensor about it in body axes), so the simulation uses the measured figures
where a preset states them and the bill-of-materials figures otherwise.

Every component with ``visual = true`` gets a visual and (unless ``collision=False``) a collision element of
its own shape, size and pose; propellers are drawn as discs of the propeller diameter (a spinning propeller
sweeps its disc) rather than as the blade bar their mass is modelled with (an airframe without a propeller
line gets the discs at its rotor hubs). Nothing here needs the network; the text
parses with ``pydrake.multibody.parsing.Parser(plant).AddModelsFromString(text, "sdf")``.
"""

from __future__ import annotations

import math
from xml.sax.saxutils import escape

from swarm.world.airframe import Airframe, Component

SDF_VERSION = "1.9"
#: Thickness of the drawn propeller disc (m).
PROP_DISC_THICKNESS_M = 0.004

#: RGBA colour by the first keyword found in a component's name.
_COLOURS: tuple[tuple[str, tuple[float, float, float, float]], ...] = (
    ("propeller_screw", (0.75, 0.75, 0.78, 1.0)),
    ("propeller", (0.15, 0.55, 0.95, 0.35)),
    ("battery", (0.95, 0.75, 0.10, 1.0)),
    ("motor", (0.70, 0.70, 0.74, 1.0)),
    ("camera", (0.05, 0.05, 0.05, 1.0)),
    ("arduino", (0.00, 0.45, 0.55, 1.0)),
    ("receiver", (0.85, 0.35, 0.10, 1.0)),
    ("esc", (0.20, 0.25, 0.75, 1.0)),
    ("separator", (0.80, 0.80, 0.85, 1.0)),
    ("body", (0.12, 0.12, 0.12, 1.0)),
    ("hub", (0.12, 0.12, 0.12, 1.0)),
    ("paw", (0.20, 0.20, 0.20, 1.0)),
    ("arm", (0.20, 0.20, 0.20, 1.0)),
)
_DEFAULT_COLOUR = (0.55, 0.55, 0.55, 1.0)


def component_colour(name: str) -> tuple[float, float, float, float]:
    """RGBA colour used for a component (by keyword in its name)."""
    for key, rgba in _COLOURS:
        if key in name:
            return rgba
    return _DEFAULT_COLOUR


def _fmt(x: float) -> str:
    return f"{float(x):.9g}"


def _vec(values) -> str:
    return " ".join(_fmt(v) for v in values)


def _geometry(comp: Component, prop_diameter_m: float) -> str:
    if _is_propeller(comp):
        return (
            f"<cylinder><radius>{_fmt(0.5 * prop_diameter_m)}</radius>"
            f"<length>{_fmt(PROP_DISC_THICKNESS_M)}</length></cylinder>"
        )
    if comp.shape == "box":
        return f"<box><size>{_vec(comp.size_m)}</size></box>"
    if comp.shape == "cylinder":
        r, length = comp.size_m
        return f"<cylinder><radius>{_fmt(r)}</radius><length>{_fmt(length)}</length></cylinder>"
    (r,) = comp.size_m
    return f"<sphere><radius>{_fmt(r)}</radius></sphere>"


def _is_propeller(comp: Component) -> bool:
    return comp.name.startswith("propeller") and comp.name != "propeller_screw"


def _elements(comp: Component, prop_diameter_m: float, collision: bool, visual: bool = True) -> list[str]:
    geometry = _geometry(comp, prop_diameter_m)
    rgba = _vec(component_colour(comp.name))
    lines: list[str] = []
    for k, (pos, yaw) in enumerate(zip(comp.positions_m, comp.yaws_rad, strict=True)):
        name = escape(f"{comp.name}_{k + 1}" if comp.count > 1 else comp.name)
        pose = f"<pose>{_vec(pos)} 0 0 {_fmt(math.remainder(yaw, 2.0 * math.pi))}</pose>"
        if visual:
            lines += [
                f'      <visual name="{name}_visual">',
                f"        {pose}",
                f"        <geometry>{geometry}</geometry>",
                f"        <material><diffuse>{rgba}</diffuse><ambient>{rgba}</ambient></material>",
                "      </visual>",
            ]
        if collision:
            lines += [
                f'      <collision name="{name}_collision">',
                f"        {pose}",
                f"        <geometry>{geometry}</geometry>",
                "      </collision>",
            ]
    return lines


def airframe_to_sdf(
    airframe: Airframe, *, model_name: str = "quadrotor", collision: bool = True, visual: bool = True
) -> str:
    """The SDF text of ``airframe``.

    Args:
        airframe: The airframe.
        model_name: Name of the ``<model>`` (the Drake model instance name after parsing).
        collision: Whether to emit collision geometry (one element per drawn component instance).
        visual: Whether to emit visual geometry (a simulation without a viewer runs faster without it).

    Returns:
        An SDFormat 1.9 document with one model of one link ``body``.
    """
    mp = airframe.mass_properties
    inertia = mp.inertia
    lines = [
        '<?xml version="1.0"?>',
        f'<sdf version="{SDF_VERSION}">',
        f'  <model name="{escape(model_name)}">',
        '    <link name="body">',
        "      <inertial>",
        f"        <pose>{_vec(mp.com_m)} 0 0 0</pose>",
        f"        <mass>{_fmt(mp.mass_kg)}</mass>",
        "        <inertia>",
        f"          <ixx>{_fmt(inertia[0, 0])}</ixx><ixy>{_fmt(inertia[0, 1])}</ixy>"
        f"<ixz>{_fmt(inertia[0, 2])}</ixz>",
        f"          <iyy>{_fmt(inertia[1, 1])}</iyy><iyz>{_fmt(inertia[1, 2])}</iyz>",
        f"          <izz>{_fmt(inertia[2, 2])}</izz>",
        "        </inertia>",
        "      </inertial>",
    ]
    diameter = airframe.propulsion.prop_diameter_m
    for comp in airframe.components:
        if not comp.visual:
            continue
        lines += _elements(comp, diameter, collision, visual)
    if not any(_is_propeller(c) for c in airframe.components):  # draw the rotor discs anyway
        disc = Component(
            name="propeller_disc", table3="", mass_kg=1.0, shape="cylinder",
            size_m=(0.5 * diameter, PROP_DISC_THICKNESS_M),
            positions_m=tuple(tuple(p) for p in airframe.rotor_positions_m.tolist()),
            yaws_rad=(0.0,) * 4, source="",
        )  # fmt: skip
        lines += _elements(disc, diameter, collision, visual)
    lines += ["    </link>", "  </model>", "</sdf>", ""]
    return "\n".join(lines)


__all__ = ["airframe_to_sdf", "component_colour", "SDF_VERSION"]
