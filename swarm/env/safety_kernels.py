"""The crash rules compiled (numba): :func:`swarm.env.safety.first_crash` in one pass.

:func:`crash_codes` gives each live drone the index of the first crash reason that holds for it, in the order
of :data:`swarm.env.safety.CRASH_REASONS` (``-1`` for none), from its true position, attitude and velocity,
the buildings' boxes, the moving obstacles, the world's bounds and ceiling, and the scheduled rotor failures.
``tests/test_safety.py`` holds it equal to the numpy rules (``first_crash(..., compiled=False)``).
"""

from __future__ import annotations

import math

import numba


@numba.njit(cache=True)
def crash_codes(
    pos, rpy, vel, center, half, height, cos_yaw, sin_yaw, size_x, size_y, ceiling, obstacles, obstacle_r,
    rotor_failed, rotor_failure_s, time_s, alive, radius_m, airborne_z_m, impact_speed_m_s, tilt_rad,
    pitch_low_rad, grace_s, out,
):  # fmt: skip
    """Fill ``out`` (N,) with each live drone's first crash reason (see the module docstring)."""
    for i in range(pos.shape[0]):
        out[i] = -1
        if not alive[i]:
            continue
        x, y, z = pos[i, 0], pos[i, 1], pos[i, 2]
        low = z < airborne_z_m
        hit = False
        for b in range(height.shape[0]):  # 0: a building's box grown by the collision radius
            dx, dy = x - center[b, 0], y - center[b, 1]
            lx = cos_yaw[b] * dx + sin_yaw[b] * dy
            ly = -sin_yaw[b] * dx + cos_yaw[b] * dy
            if (
                abs(lx) <= half[b, 0] + radius_m
                and abs(ly) <= half[b, 1] + radius_m
                and z <= height[b] + radius_m
            ):
                hit = True
                break
        if hit:
            out[i] = 0
            continue
        for o in range(obstacles.shape[0]):  # 1: a moving obstacle
            d = math.sqrt(
                (x - obstacles[o, 0]) ** 2 + (y - obstacles[o, 1]) ** 2 + (z - obstacles[o, 2]) ** 2
            )
            if d < obstacle_r[o] + radius_m:
                hit = True
                break
        if hit:
            out[i] = 1
            continue
        if x < -1.0 or x > size_x + 1.0 or y < -1.0 or y > size_y + 1.0 or z > ceiling:  # 2: out of bounds
            out[i] = 2
            continue
        speed = math.sqrt(vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1] + vel[i, 2] * vel[i, 2])
        if low and speed > impact_speed_m_s:  # 3: a hard landing
            out[i] = 3
            continue
        if abs(rpy[i, 0]) > tilt_rad or (abs(rpy[i, 1]) > pitch_low_rad and low):  # 4: flipped
            out[i] = 4
            continue
        if rotor_failed[i] and low and time_s > rotor_failure_s[i] + grace_s:  # 5: down on a failed rotor
            out[i] = 5


__all__ = ["crash_codes"]
