"""Gains of one airframe from another's: the loops' authorities at hover (used to tune the seed preset)."""

from __future__ import annotations

import numpy as np

from swarm.agents.control.gains import ControlGains
from swarm.agents.control.params import ControlParams
from swarm.world.airframe import Airframe
from swarm.world.rigid_body import RigidBodyParams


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
