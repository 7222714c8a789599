"""The physical world: airframe, SDF, battery, aerodynamics, the Drake plant and scenarios.

Cheap to import: Drake-dependent names are loaded on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

from swarm.world.airframe import Airframe, MassProperties, preset_names

_LAZY = {
    "simulate_open_loop": "swarm.world.open_loop",
    "OpenLoopResult": "swarm.world.open_loop",
    "Battery": "swarm.world.battery",
    "requirements": "swarm.world.requirements",
}

__all__ = ["Airframe", "MassProperties", "preset_names", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'swarm.world' has no attribute {name!r}")
