"""The final approach to a wall-mounted delivery point, flown on the forward camera's Canny wall distance.

The ground station brings the drone to an approach point a few metres out from the facade, at the delivery
point's height and facing the wall, then hands over. From there the drone closes on the wall by itself:

1. **Measure** (each camera frame, :func:`measure_standoff`): Canny edges of the frame
   (:func:`swarm.agents.vision.canny_cv2`), the floor-wall boundary row and from it the distance
   (:func:`swarm.agents.vision.wall_distance`), with the camera's height and pitch taken from the drone's own
   altitude and pitch estimates; plus the mount's forward offset: the distance from the body centre to the
   wall.
2. **Estimate the wall**: each valid fix places the wall at ``s + d`` along the approach axis (``s``: the
   drone's estimated position along it); the wall coordinate is smoothed over fixes (exponential weight
   :attr:`FacadeApproach.smoothing`), and a fix more than :attr:`FacadeApproach.gate_m` from it is refused.
3. **Control**: the position setpoint along the axis moves to ``wall - standoff``, at most
   :attr:`FacadeApproach.max_step_m` ahead of the drone per frame (a proportional law on the measured error,
   saturated: this bounds the closing speed); height and heading are held.
4. **Release** when :attr:`FacadeApproach.settle_frames` fixes in a row are within
   :attr:`FacadeApproach.tolerance_m` of the standoff while the drone is slower than
   :attr:`FacadeApproach.max_speed_m_s`.
5. **No valid estimate** (boundary out of view, too few edge columns, a gated outlier): the drone holds where
   it is (the setpoint stops at its position, phase ``holding``); after :attr:`FacadeApproach.max_lost_frames`
   such frames in a row it gives up (``aborted``) and the ground station backs it off.

Pure functions over a frozen state; the env (:mod:`swarm.env.facade`) feeds the frames and flies the setpoint.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from swarm.agents.vision import canny_cv2, wall_distance
from swarm.errors import SwarmInputError
from swarm.world.camera import CameraConfig

PHASES = ("closing", "holding", "released", "aborted")

#: The approach point lies this far beyond the standoff, out from the wall.
APPROACH_EXTRA_M = 2.0


@dataclass(frozen=True)
class WallPoint:
    """A wall-mounted delivery point: the point on the facade, the axis into the wall, height, standoff."""

    request: str
    point_m: np.ndarray  # (2,)
    into_wall: np.ndarray  # (2,) unit, horizontal
    height_m: float
    standoff_m: float
    building: object

    @property
    def yaw_rad(self) -> float:
        return math.atan2(self.into_wall[1], self.into_wall[0])

    def approach_point(self, distance_m: float | None = None) -> np.ndarray:
        """(x, y, z) ``distance_m`` (default: the standoff + :data:`APPROACH_EXTRA_M`) out from the wall in front
        of the point, at its height."""
        d = self.standoff_m + APPROACH_EXTRA_M if distance_m is None else distance_m
        return np.array([*(self.point_m - d * self.into_wall), self.height_m])

    def true_standoff_m(self, xy: np.ndarray) -> float:
        """Distance from ``xy`` to the facade plane (positive in front of it)."""
        return float(self.building.nearest_face(float(xy[0]), float(xy[1]))[0])


def wall_points(scenario) -> dict[str, WallPoint]:
    """The scenario's wall-mounted requests by name."""
    from swarm.scenario import facade_of

    out = {}
    for r in scenario.requests:
        if r.wall_mounted:
            b, normal = facade_of(scenario, r.position_m)
            out[r.name] = WallPoint(r.name, np.asarray(r.position_m, float), -np.asarray(normal, float),
                                    float(r.wall_height_m), float(r.wall_standoff_m), b)  # fmt: skip
    return out


@dataclass(frozen=True)
class FacadeApproach:
    """Parameters of the final approach.

    Attributes:
        standoff_m: Distance to hold between the body centre and the wall.
        tolerance_m: Release band around the standoff.
        max_step_m: How far ahead of the drone the setpoint may lead (bounds the closing speed).
        smoothing: Weight of a new fix in the wall's position estimate (1: the last fix only).
        gate_m: A fix this far from the wall estimate is an outlier (not used).
        settle_frames: Fixes in a row within the tolerance before the release.
        max_speed_m_s: The drone must be slower than this to release.
        max_lost_frames: Frames in a row without a valid fix before the approach is aborted.
        canny_sigma: Gaussian smoothing of the Canny stage (pixels).
        canny_low: Lower hysteresis threshold (Sobel magnitude).
        canny_high: Upper hysteresis threshold.
    """

    standoff_m: float = 1.0
    tolerance_m: float = 0.1
    max_step_m: float = 0.35
    smoothing: float = 0.5
    gate_m: float = 0.6
    settle_frames: int = 3
    max_speed_m_s: float = 0.25
    max_lost_frames: int = 10
    canny_sigma: float = 1.4
    canny_low: float = 20.0
    canny_high: float = 50.0

    def __post_init__(self) -> None:
        for name in ("standoff_m", "tolerance_m", "max_step_m", "gate_m", "max_speed_m_s", "canny_sigma"):
            if not getattr(self, name) > 0:
                raise SwarmInputError(
                    f"facade_approach.{name}", f"must be positive, got {getattr(self, name)}"
                )
        if not 0.0 < self.smoothing <= 1.0:
            raise SwarmInputError("facade_approach.smoothing", f"must be in (0, 1], got {self.smoothing}")
        if self.settle_frames < 1 or self.max_lost_frames < 1:
            raise SwarmInputError(
                "facade_approach.settle_frames", "settle_frames and max_lost_frames must be >= 1"
            )


@dataclass(frozen=True)
class ApproachState:
    """Where one drone's final approach stands (coordinates along the approach axis, in the drone's nav frame).

    Attributes:
        phase: One of :data:`PHASES`.
        setpoint_m: Position setpoint along the axis.
        wall_m: Estimated wall coordinate along the axis (NaN before the first fix).
        measured_m: The last frame's measured standoff (NaN: no valid fix).
        settled: Fixes in a row within the tolerance.
        lost: Frames in a row without a valid fix.
        frames: Frames processed.
    """

    phase: str
    setpoint_m: float
    wall_m: float = math.nan
    measured_m: float = math.nan
    settled: int = 0
    lost: int = 0
    frames: int = 0

    @property
    def done(self) -> bool:
        return self.phase in ("released", "aborted")


def start(along_m: float) -> ApproachState:
    """The approach begins where the drone is (its estimated position along the axis)."""
    return ApproachState("closing", float(along_m))


def measure_standoff(
    image: np.ndarray, camera: CameraConfig, altitude_m: float, pitch_rad: float, params: FacadeApproach
) -> float | None:
    """Body-centre-to-wall distance from one frame (None: no floor-wall boundary found).

    Args:
        image: The forward camera's RGB frame.
        camera: Its description (intrinsics and mount on the body).
        altitude_m: The drone's altitude estimate (body origin above the ground).
        pitch_rad: The drone's pitch estimate (positive: nose down, as the ZYX angles of the FLU body).
    """
    mx, _, mz = camera.mount_xyz_m
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    camera_height_m = altitude_m + mz * c - mx * s
    if camera_height_m <= 0.0:
        return None
    edges = canny_cv2(image, params.canny_sigma, params.canny_low, params.canny_high)
    d = wall_distance(
        edges,
        camera_height_m=camera_height_m,
        focal_px=camera.focal_px,
        c_y=camera.center_px[1],
        pitch_rad=camera.mount_pitch_rad + pitch_rad,
    )
    return None if d is None else d + mx * c + mz * s


def update(
    state: ApproachState, params: FacadeApproach, measured_m: float | None, along_m: float, speed_m_s: float
) -> ApproachState:
    """One camera frame of the approach (see the module docstring); a finished approach stays as it is."""
    if state.done:
        return state
    frames = state.frames + 1
    wall = along_m + measured_m if measured_m is not None and np.isfinite(measured_m) else math.nan
    if np.isfinite(wall) and np.isfinite(state.wall_m) and abs(wall - state.wall_m) > params.gate_m:
        wall = math.nan  # an outlier: a stray edge below the wall's foot, a glimpse of something else
    if not np.isfinite(wall):
        lost = state.lost + 1
        phase = "aborted" if lost >= params.max_lost_frames else "holding"
        hold = min(state.setpoint_m, along_m) if np.isfinite(state.wall_m) else along_m
        return dataclasses.replace(
            state, phase=phase, setpoint_m=hold, measured_m=math.nan, settled=0, lost=lost, frames=frames
        )
    wall_m = (
        wall
        if not np.isfinite(state.wall_m)
        else (1 - params.smoothing) * state.wall_m + params.smoothing * wall
    )
    target = wall_m - params.standoff_m
    setpoint = along_m + float(np.clip(target - along_m, -params.max_step_m, params.max_step_m))
    ok = abs(measured_m - params.standoff_m) <= params.tolerance_m and speed_m_s <= params.max_speed_m_s
    settled = state.settled + 1 if ok else 0
    phase = "released" if settled >= params.settle_frames else "closing"
    return ApproachState(phase, setpoint, wall_m, float(measured_m), settled, 0, frames)
