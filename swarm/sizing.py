"""The size guard: estimate a scenario's memory and wall time before building its world, and refuse the absurd.

:func:`estimate` is a pure function of the scenario and the physics backend; :func:`check_size` raises one
:class:`~swarm.errors.SwarmInputError` line with the estimate when it does not fit this machine (``swarm run``
and ``swarm demo`` call it; ``--force`` skips it).

Backends:

* ``"drake"``: one Drake diagram with every drone in one MultibodyPlant. Its cost grows with the square of the
  fleet (geometry pairs in the scene graph, the contact and integrator work over the full state). The constants
  are fitted to ``benchmarks/sizing.py`` (CPU time, which is wall time on an idle core; see the JSON in
  ``benchmarks/results/sizing.json``) at 10, 30, 100 and 300 drones, and to the issue-13 report of 7 GB at
  1000 drones.
* ``"fast"``: a batched numpy/numba rigid-body step, about 2-5 us per drone per 10 ms control period (3.5 us
  is used, scaled by ``rates.control_hz``), plus the per-drone sensor, SLAM and controller work that both
  backends share (fitted at small fleets, where Drake's quadratic part is negligible).

Both add the mission log (per step: position, SLAM estimate and charge of every drone) kept for the summary.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass

from swarm.errors import SwarmInputError

BACKENDS = ("drake", "fast")

#: Resident memory of an imported swarm + pydrake + numpy process before any world is built (measured).
BASE_BYTES = 190e6

# Drake: memory a + b n + c n^2 (bytes), build a + b n + c n^2 (s), step b n + c n^2 (s per simulated s)
# Fitted to the CPU times and peak RSS of benchmarks/sizing.py at 10/30/100/300 drones (2026-12-16; 0.26/0.46/
# 1.84/13.3 s build, 1.29/2.66/10.2/60.6 s per simulated s, 29/38/112/707 MB over the import) and the issue-13
# report at 1000 drones (7 GB; 114 s for the build and 0.2 s simulated).
DRAKE_MEM = (20e6, 0.43e6, 6.4e3)
DRAKE_BUILD_S = (0.2, 0.004, 1.1e-4)
DRAKE_STEP_S = (0.74, 0.051, 4.4e-4)

#: The fast backend's rigid-body step per drone per 10 ms control period (the middle of 2-5 us).
FAST_PHYSICS_S_PER_DRONE_PERIOD = 3.5e-6
#: Per-drone memory of the fast backend (state, controller, SLAM map and covariance), bytes.
FAST_BYTES_PER_DRONE = 0.2e6
#: Work both backends share, per drone per simulated second at the default rates (controller, IMU, SLAM,
#: observations, requests), and its fixed part per simulated second: the non-physics share of a profile of the
#: Drake env at 10 and 30 drones (62 % and 58 % of 1.85 and 3.05 s of CPU per simulated second).
SHARED_STEP_S = (0.031, 0.85)
#: Bytes of the mission log per drone per env step (position 3, estimate 3, charge 1 as float64).
LOG_BYTES_PER_DRONE_STEP = 7 * 8

#: Refuse when the estimate exceeds this share of the memory available now.
MEMORY_SHARE = 0.5
#: Refuse when building the world would take longer than this (s).
MAX_BUILD_S = 600.0
#: Refuse when one simulated second would take longer than this (s of wall time).
MAX_WALL_PER_SIM_S = 120.0


@dataclass(frozen=True)
class SizeEstimate:
    """What a scenario will cost on one core.

    Attributes:
        num_drones: Fleet size.
        backend: ``drake`` or ``fast``.
        memory_bytes: Peak resident memory of the process.
        build_wall_s: Building and resetting the world.
        wall_per_sim_s: Wall seconds per simulated second while flying.
        max_duration_s: The episode limit the total is computed for.
    """

    num_drones: int
    backend: str
    memory_bytes: float
    build_wall_s: float
    wall_per_sim_s: float
    max_duration_s: float

    @property
    def total_wall_s(self) -> float:
        """Build plus the whole episode (an upper bound: it ends earlier when every request is served)."""
        return self.build_wall_s + self.wall_per_sim_s * self.max_duration_s

    def to_dict(self) -> dict:
        return {**asdict(self), "total_wall_s": self.total_wall_s}

    def describe(self) -> str:
        """One clause, e.g. ``1000 drones (drake): about 6.9 GB, 250 s to build, 1 100 s per simulated s``."""
        return (
            f"{self.num_drones} drones ({self.backend} physics): about {_bytes(self.memory_bytes)} of memory, "
            f"{_seconds(self.build_wall_s)} to build and {_seconds(self.wall_per_sim_s)} of wall time per "
            f"simulated second (up to {_seconds(self.total_wall_s)} for the {self.max_duration_s:g} s episode)"
        )


def _bytes(b: float) -> str:
    return f"{b / 1e9:.1f} GB" if b >= 1e9 else f"{b / 1e6:.0f} MB"


def _seconds(s: float) -> str:
    if s >= 7200:
        return f"{s / 3600:.1f} h"
    if s >= 120:
        return f"{s / 60:.0f} min"
    return f"{s:.1f} s" if s < 10 else f"{s:.0f} s"


def _poly(coef: tuple[float, float, float], n: float) -> float:
    return coef[0] + coef[1] * n + coef[2] * n * n


def estimate(scenario, backend: str = "drake", *, num_drones: int | None = None) -> SizeEstimate:
    """Estimate memory and wall time of flying ``scenario`` (a :class:`~swarm.scenario.Scenario`).

    Args:
        scenario: The scenario, with its final ``max_duration_s``.
        backend: ``"drake"`` or ``"fast"``.
        num_drones: The fleet size it will be resized to (default: its own), so the estimate comes before the
            (slow, for thousands of drones) placement of the extra drones.
    """
    if backend not in BACKENDS:
        raise SwarmInputError(
            "backend", f"unknown physics backend {backend!r}", f"use one of {', '.join(BACKENDS)}"
        )
    n = len(scenario.drones) if num_drones is None else int(num_drones)
    rates = scenario.rates
    rate_scale = rates.control_hz / 100.0  # the fits are at the default 100 Hz controller
    steps = scenario.max_duration_s / rates.env_step_s
    log_bytes = LOG_BYTES_PER_DRONE_STEP * n * steps
    camera = scenario.camera
    camera_bytes = 4.0 * camera.width_px * camera.height_px * n if camera.enabled else 0.0
    shared = SHARED_STEP_S[1] + SHARED_STEP_S[0] * n * rate_scale
    if backend == "drake":
        memory = BASE_BYTES + _poly(DRAKE_MEM, n)
        build = _poly(DRAKE_BUILD_S, n)
        step = _poly(DRAKE_STEP_S, n) * rate_scale
    else:
        memory = BASE_BYTES + FAST_BYTES_PER_DRONE * n
        build = 0.2 + 1e-3 * n
        step = shared + FAST_PHYSICS_S_PER_DRONE_PERIOD * n * rates.control_hz
    if camera.enabled:  # a rendered frame per drone at camera_hz, ~2 ms each
        step += 2e-3 * n * rates.camera_hz
    return SizeEstimate(
        num_drones=n,
        backend=backend,
        memory_bytes=memory + log_bytes + camera_bytes,
        build_wall_s=build,
        wall_per_sim_s=step,
        max_duration_s=float(scenario.max_duration_s),
    )


def available_memory_bytes() -> float:
    """Memory available to a new allocation now (``MemAvailable``), or the physical memory."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return math.inf


def check_size(
    scenario,
    backend: str = "drake",
    *,
    force: bool = False,
    available_bytes: float | None = None,
    num_drones: int | None = None,
    flag: str = "--num-drones",
) -> SizeEstimate:
    """Return the estimate, or refuse (one line with the estimate) when it does not fit, unless ``force``.

    Refused: memory over half of what is available now, a build over 10 min, or over 120 s of wall time
    per simulated second.
    """
    est = estimate(scenario, backend, num_drones=num_drones)
    if force:
        return est
    avail = available_memory_bytes() if available_bytes is None else available_bytes
    reasons = []
    if est.memory_bytes > MEMORY_SHARE * avail:
        reasons.append(f"over half of the {_bytes(avail)} available")
    if est.build_wall_s > MAX_BUILD_S:
        reasons.append(f"a build over {_seconds(MAX_BUILD_S)}")
    if est.wall_per_sim_s > MAX_WALL_PER_SIM_S:
        reasons.append(f"over {MAX_WALL_PER_SIM_S:g} s per simulated second")
    if reasons:
        raise SwarmInputError(flag, f"too large for this machine: {est.describe()}; {' and '.join(reasons)}",
                              "use fewer drones, or pass --force to run it anyway")  # fmt: skip
    return est
