"""The env's side of the facade approach: camera frames to the drones' onboard behaviour, and the release.

A wall-mounted request (``wall_standoff_m > 0``, :class:`swarm.scenario.Request`) is not served by hovering
over it: the ground station brings a drone to the approach point and calls
:meth:`swarm.env.delivery.DeliveryEnv.approach_facade`; from then on, each env step, :meth:`FacadeApproaches.steer`

* renders that drone's forward camera when a frame is due (``rates.camera_hz``; only drones in the approach
  are rendered unless ``[camera] in_observations`` puts every frame in the observations anyway),
* gives the frame, the drone's own altitude, pitch, position and speed estimates (never the truth) to
  :mod:`swarm.agents.facade_approach`, and
* replaces that drone's waypoint action with the behaviour's setpoint (the point's height, facing the wall).

When the behaviour releases, :meth:`FacadeApproaches.serve` checks where the parcel went: the request is served
if the drone's body centre was truly within ``RELEASE_WINDOW_M`` of the standoff and ``RELEASE_LATERAL_M``
of the point sideways (else the approach is logged ``missed`` and the request stays open). Every frame's
measured and true standoff is logged for the mission plots (:attr:`FacadeApproaches.frames`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from swarm.agents import facade_approach as fa
from swarm.env.sites import serve
from swarm.errors import SwarmInputError

#: How far from the standoff (truth) a release still lands the parcel in the box, and sideways from the point.
RELEASE_WINDOW_M, RELEASE_LATERAL_M = 0.25, 0.5


@dataclass
class _Active:
    point: fa.WallPoint
    params: fa.FacadeApproach
    state: fa.ApproachState
    started_s: float
    record: dict = field(default_factory=dict)


class FacadeApproaches:
    """Every drone's facade approach in one episode (see the module docstring).

    Args:
        scenario: The scenario (its wall-mounted requests).
        camera: The drones' camera (:class:`swarm.world.camera.CameraConfig`), ``None`` with the camera off.
        params: The behaviour's parameters except the standoff (taken from each request).
    """

    def __init__(self, scenario, camera, params: fa.FacadeApproach | None = None) -> None:
        self.points = fa.wall_points(scenario)
        if self.points and camera is None:
            raise SwarmInputError("camera", f"the scenario's wall-mounted requests {sorted(self.points)} are approached "
                                  "with the camera, which is off", "leave camera=None (the scenario's setting) or True")  # fmt: skip
        self.camera = camera
        self.params = params or fa.FacadeApproach()
        self.active: dict[int, _Active] = {}
        # one row per behaviour frame: time, drone, request, measured standoff (NaN: none), true standoff, phase
        self.frames: list[tuple[float, int, str, float, float, str]] = []
        self.approaches: list[dict] = []  # one per finished (or still running) approach
        self.canny_wall_s = 0.0
        self._last_frame_s: dict[int, float] = {}

    @property
    def wall_requests(self) -> frozenset[str]:
        return frozenset(self.points)

    def command(self, i: int, agent: str, request: str, time_s: float, along_xy: np.ndarray,
                action_mode: str = "waypoint") -> None:  # fmt: skip
        """Start drone ``i``'s final approach to ``request`` (its estimated position ``along_xy``; the env must
        fly ``waypoint`` actions)."""
        if action_mode != "waypoint":
            raise SwarmInputError(
                "action_mode", "the facade approach flies waypoints", "use action_mode='waypoint'"
            )
        if request not in self.points:
            raise SwarmInputError("request", f"{request!r} is not a wall-mounted request",
                                  f"use one of {sorted(self.points)} (wall_standoff_m > 0)")  # fmt: skip
        if self.camera is None:
            raise SwarmInputError("camera", "the facade approach needs the camera", "enable [camera]")
        if i in self.active and self.active[i].point.request == request:
            return
        p = self.points[request]
        params = dataclasses.replace(self.params, standoff_m=p.standoff_m)
        rec = {"drone": agent, "request": request, "standoff_m": p.standoff_m, "started_s": time_s}
        self.active[i] = _Active(p, params, fa.start(float(along_xy @ p.into_wall)), time_s, rec)
        self.approaches.append(rec)
        self._last_frame_s.pop(i, None)

    def steer(self, acts: np.ndarray, states, feedback, alive, time_s: float, camera_image) -> np.ndarray:
        """Run the behaviour on the frames that are due and fly its setpoints (``acts`` is modified).

        ``feedback`` (N, 12) what each drone believes (the controller's feedback: position, attitude,
        velocity), ``alive`` (N,), ``camera_image(i)`` renders drone ``i``'s frame now.
        """
        if not self.active:
            return acts
        fb, t = feedback, time_s
        period = 1.0 / self.camera.rate_hz
        for i, a in list(self.active.items()):
            if not alive[i]:
                self._finish(i, "lost", t)
                continue
            u = a.point.into_wall
            along = float(fb[i, 0:2] @ u)
            last = self._last_frame_s.get(i)
            if last is None or t - last >= period - 1e-9:
                self._last_frame_s[i] = t
                image = camera_image(i)
                t0 = time.perf_counter()
                measured = fa.measure_standoff(image, self.camera, float(fb[i, 2]), float(fb[i, 4]), a.params)
                self.canny_wall_s += time.perf_counter() - t0
                a.state = fa.update(a.state, a.params, measured, along, float(np.linalg.norm(fb[i, 6:9])))
                true = a.point.true_standoff_m(states.array[i, 0:2])
                self.frames.append((t, i, a.point.request, math.nan if measured is None else measured, true,
                                    a.state.phase))  # fmt: skip
            lateral = np.array([-u[1], u[0]])
            xy = a.state.setpoint_m * u + float(a.point.point_m @ lateral) * lateral
            acts[i] = [xy[0], xy[1], a.point.height_m, a.point.yaw_rad]
        return acts

    def serve(self, status, board, states, item_weights, agents, time_s: float) -> list[int]:
        """Released drones: the parcel lands in the box if the drone truly was at the standoff (see above);
        returns the drones whose cargo changed."""
        st, changed = status, []
        for i, a in list(self.active.items()):
            if a.state.phase == "aborted":
                self._finish(i, "aborted", time_s)
                continue
            if a.state.phase != "released":
                continue
            p = a.point
            true = p.true_standoff_m(states.array[i, 0:2])
            lateral = abs(
                float((states.array[i, 0:2] - p.point_m) @ np.array([-p.into_wall[1], p.into_wall[0]]))
            )
            a.record.update(
                release_measured_m=a.state.measured_m, release_true_m=true, release_lateral_m=lateral
            )
            r = board.get(p.request)
            ok = abs(true - p.standoff_m) <= RELEASE_WINDOW_M and lateral <= RELEASE_LATERAL_M
            if ok and serve(st, i, r, board, item_weights, agents[i], time_s):
                changed.append(int(i))
                self._finish(i, "served", time_s)
            else:
                self._finish(i, "missed", time_s)
        return changed

    def _finish(self, i: int, outcome: str, time_s: float) -> None:
        a = self.active.pop(i)
        a.record.update(outcome=outcome, finished_s=time_s, frames=a.state.frames)

    def summary(self) -> list[dict]:
        """One dict per approach: drone, request, standoff, outcome, measured and true standoff at release, and
        the measured-minus-true error over its frames."""
        out = []
        for rec in self.approaches:
            rows = [f for f in self.frames if f[2] == rec["request"] and f[0] >= rec["started_s"]]
            err = np.array([m - t for _, _, _, m, t, _ in rows if np.isfinite(m)])
            out.append({**rec, "outcome": rec.get("outcome", "running"), "valid_frames": int(len(err)),
                        "max_abs_error_m": float(np.max(np.abs(err))) if len(err) else None,
                        "rms_error_m": float(np.sqrt(np.mean(err**2))) if len(err) else None})  # fmt: skip
        return out
