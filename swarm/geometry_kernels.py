"""The compiled twin of :func:`swarm.geometry.wrap_angle` for the numba kernels of every room.

One range, ``[-pi, pi)``, by the same arithmetic: ``(a + pi) mod 2 pi - pi`` with Python's floored modulo (numba
follows it), so a kernel and the numpy reference wrap an angle to the same float. numba caches a caller with
this function compiled into it: after a change here, clear the callers' caches (``__pycache__/*.nbi``,
``*.nbc``).
"""

from __future__ import annotations

import math

import numba

from swarm.geometry import TWO_PI
from swarm.jit import LEAF


@numba.njit(**LEAF)
def wrap_angle_scalar(a):
    """One angle (rad) to ``[-pi, pi)``, as :func:`swarm.geometry.wrap_angle`."""
    return (a + math.pi) % TWO_PI - math.pi
