"""Small geometry helpers every room may import (no other swarm module is imported here).

One angle convention for the whole project: :func:`wrap_angle` maps to ``[-pi, pi)``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

TWO_PI = 2.0 * math.pi
#: Up to this many points, the env's neighbour and collision searches test every pair (a k-d tree costs more
#: to build than it saves for a small fleet); above it they use a k-d tree. Both give the same result
#: (tests/test_env_api.py holds them equal).
BRUTE_FORCE_MAX = 128


def _value(a: Any) -> float:
    """The float value of a number or of a Drake ``AutoDiffXd`` scalar."""
    return float(a.value()) if hasattr(a, "value") else float(a)


def wrap_angle(angle: Any) -> Any:
    """Wrap an angle (float or array, radians) to ``[-pi, pi)``.

    Floats and float arrays: ``(a + pi) mod 2 pi - pi``; a scalar in gives a float out. Object arrays (Drake
    ``AutoDiffXd``, possibly mixed with floats) subtract the same whole number of turns, found from the values,
    so the derivatives pass through unchanged.
    """
    arr = np.asarray(angle)
    if arr.dtype == object:
        turns = np.array([math.floor((_value(a) + math.pi) / TWO_PI) for a in arr.reshape(-1)])
        return arr - TWO_PI * turns.reshape(arr.shape)
    out = (arr.astype(float) + math.pi) % TWO_PI - math.pi
    return out if np.ndim(angle) else float(out)
