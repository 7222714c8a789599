"""Rendering of the delivery swarm: meshcat live view and replay, and top-down ``rgb_array`` frames.

* ``human``: a Drake :class:`pydrake.geometry.Meshcat` server (open :attr:`SwarmRenderer.url` in a browser)
  draws the ground, buildings, stations, landmarks, requests (orange: open, green: served, hidden until they
  arrive), every drone (hub, arms and rotor discs in its own colour), the planned routes and each drone's SLAM
  map. Every update is also recorded as an animation, so :meth:`SwarmRenderer.replay_html` returns a
  self-contained HTML page of the whole episode that opens without a server.
  The server listens on ``localhost`` only (:data:`DEFAULT_MESHCAT_HOST`): nobody else on the network can open
  the scene. Expose it explicitly with ``host="0.0.0.0"`` (or the ``SWARM_MESHCAT_HOST`` environment variable,
  which ``swarm run --meshcat-host`` sets). Drake's Meshcat always runs its server, also when only the replay is
  recorded, so recording without a server is not possible with it; the loopback binding keeps that server
  private.
* ``rgb_array``: a top-down map drawn with OpenCV (uint8, H x W x 3): buildings, stations, requests, drones
  with their headings, and recent trails.
"""

from __future__ import annotations

import colorsys
import math
import os

import cv2
import numpy as np

DRONE_COLORS = [
    tuple(int(255 * c) for c in colorsys.hsv_to_rgb(h, 0.85, 0.95))
    for h in np.linspace(0, 1, 12, endpoint=False)
]


#: Interface the meshcat server listens on unless told otherwise: loopback only.
DEFAULT_MESHCAT_HOST = "localhost"


def meshcat_host(host: str | None = None) -> str:
    """``host``, else ``$SWARM_MESHCAT_HOST``, else :data:`DEFAULT_MESHCAT_HOST`."""
    return host or os.environ.get("SWARM_MESHCAT_HOST") or DEFAULT_MESHCAT_HOST


def _rgba(rgb, a: float = 1.0):
    from pydrake.geometry import Rgba

    return Rgba(float(rgb[0]), float(rgb[1]), float(rgb[2]), a)


class SwarmRenderer:
    """Draws an env; see the module docstring.

    Args:
        env: The :class:`~swarm.env.delivery.DeliveryEnv`.
        meshcat: Start a meshcat server (live view and recording).
        frame_size_px: Size of the ``rgb_array`` frames (square).
        host: Interface the server listens on (default: :func:`meshcat_host`, loopback).
    """

    def __init__(
        self, env, *, meshcat: bool = True, frame_size_px: int = 480, host: str | None = None
    ) -> None:
        self.frame_size_px = frame_size_px
        self.meshcat = None
        if meshcat:
            from pydrake.geometry import Meshcat, MeshcatParams

            params = MeshcatParams()
            params.host = meshcat_host(host)
            params.port = None  # first free port from 7000
            self.meshcat = Meshcat(params)
        self._trails: list[list[tuple[float, float]]] = []
        self._slam_drawn: dict[int, int] = {}
        self.routes: dict[str, np.ndarray] = {}

    @property
    def url(self) -> str | None:
        return None if self.meshcat is None else self.meshcat.web_url()

    # ----- meshcat -----------------------------------------------------------------------------------
    def reset(self, env) -> None:
        self._trails = [[] for _ in range(env.n)]
        self._slam_drawn = {}
        if self.meshcat is None:
            return
        from pydrake.geometry import Box, Cylinder, Sphere
        from pydrake.math import RigidTransform

        mc = self.meshcat
        mc.Delete()
        mc.DeleteRecording()
        sc = env.scenario
        sx, sy = sc.world.size_m
        mc.SetProperty("/Grid", "visible", False)
        mc.SetProperty("/Axes", "visible", False)
        mc.SetProperty("/Lights/AmbientLight/<object>", "intensity", 0.9)
        mc.SetProperty("/Lights/FillLight/<object>", "intensity", 0.6)
        target = np.array([0.5 * sx, 0.5 * sy, 0.0])
        mc.SetCameraTarget(target)
        mc.SetCameraPose(np.array([0.5 * sx, -0.25 * sy, 0.75 * max(sx, sy)]), target)
        mc.SetObject("/world/ground", Box(sx, sy, 0.02), _rgba((0.45, 0.6, 0.42)))
        mc.SetTransform("/world/ground", RigidTransform([sx / 2, sy / 2, -0.01]))
        for b in sc.buildings:
            path = f"/world/buildings/{b.name}"
            mc.SetObject(path, Box(*b.size_m), _rgba(b.color))
            from pydrake.math import RollPitchYaw

            mc.SetTransform(
                path,
                RigidTransform(RollPitchYaw(0, 0, math.radians(b.yaw_deg)), [*b.center_m, b.size_m[2] / 2]),
            )
        for s in sc.stations:
            path = f"/world/stations/{s.name}"
            mc.SetObject(path, Cylinder(1.5, 0.05), _rgba((0.2, 0.2, 0.25)))
            mc.SetTransform(path, RigidTransform([s.position_m[0], s.position_m[1], 0.025]))
        from swarm.env.builder import world_landmarks

        for k, p in enumerate(world_landmarks(sc)):
            path = f"/world/landmarks/{k}"
            mc.SetObject(path, Cylinder(0.1, 3.0), _rgba((0.95, 0.95, 0.95)))
            mc.SetTransform(path, RigidTransform([p[0], p[1], 1.5]))
        for r in env.board.requests:
            path = f"/requests/{r.name}"
            mc.SetObject(path, Sphere(0.5), _rgba((1.0, 0.55, 0.1), 0.9))
            mc.SetTransform(path, RigidTransform([r.position_m[0], r.position_m[1], 0.5]))
        for k, m in enumerate(sc.moving_obstacles):
            mc.SetObject(f"/obstacles/{k}", Sphere(m.radius_m), _rgba((0.9, 0.1, 0.6), 0.8))
        for i in range(env.n):
            color = np.array(DRONE_COLORS[i % len(DRONE_COLORS)]) / 255.0
            af = env.world.airframes[i]
            base = f"/drones/drone_{i}"
            mc.SetObject(f"{base}/hub", Box(0.16, 0.16, 0.06), _rgba(color))
            for k, p in enumerate(af.rotor_positions_m):
                arm = f"{base}/arm{k}"
                mc.SetObject(arm, Box(af.arm_length_m if k % 2 == 0 else 0.02, 0.02 if k % 2 == 0 else af.arm_length_m, 0.02),
                             _rgba((0.15, 0.15, 0.15)))  # fmt: skip
                mc.SetTransform(arm, RigidTransform(p * np.array([0.5, 0.5, 0.0])))
                disc = f"{base}/rotor{k}"
                mc.SetObject(disc, Cylinder(af.propulsion.prop_diameter_m / 2, 0.01), _rgba(color, 0.5))
                mc.SetTransform(disc, RigidTransform(p))
        mc.StartRecording(
            frames_per_second=env.metadata["render_fps"], set_visualizations_while_recording=True
        )
        self.update(env)

    def update(self, env) -> None:
        states = env.true_states().array
        for i in range(env.n):
            self._trails[i].append((float(states[i, 0]), float(states[i, 1])))
            del self._trails[i][:-200]
        if self.meshcat is None:
            return
        from pydrake.geometry import Sphere
        from pydrake.math import RigidTransform, RollPitchYaw

        mc = self.meshcat
        t = float(env.time_s)
        for i in range(env.n):
            x = RigidTransform(RollPitchYaw(states[i, 3:6]), states[i, 0:3])
            mc.SetTransform(f"/drones/drone_{i}", x, t)
        for k, (p, _) in enumerate(env.moving_obstacles()):
            mc.SetTransform(f"/obstacles/{k}", RigidTransform(p), t)
        for r in env.board.requests:
            path = f"/requests/{r.name}"
            mc.SetProperty(path, "visible", bool(r.arrival_s <= env.time_s), t)
            mc.SetProperty(path, "color", [0.2, 0.8, 0.3, 0.9] if not r.open else [1.0, 0.55, 0.1, 0.9], t)
        for i in range(env.n):
            lms = env.perception.map_estimate(i)
            color = np.array(DRONE_COLORS[i % len(DRONE_COLORS)]) / 255.0
            for k in range(self._slam_drawn.get(i, 0), len(lms)):
                mc.SetObject(f"/slam/drone_{i}/{k}", Sphere(0.25), _rgba(color, 0.8))
            self._slam_drawn[i] = max(self._slam_drawn.get(i, 0), len(lms))
            for k, p in enumerate(lms):
                mc.SetTransform(f"/slam/drone_{i}/{k}", RigidTransform([p[0], p[1], 3.2]), t)
        for agent, pts in self.routes.items():
            if len(pts) >= 2:
                mc.SetLine(f"/routes/{agent}", np.asarray(pts, dtype=float).T, 2.0, _rgba((0.1, 0.1, 0.1)))

    def set_routes(self, routes: dict[str, np.ndarray]) -> None:
        """Planned routes to draw: agent -> (K, 3) waypoints."""
        self.routes = dict(routes)

    def replay_html(self) -> str:
        """A self-contained HTML page of the recorded episode (opens without a server)."""
        if self.meshcat is None:
            raise RuntimeError("replay needs a meshcat renderer")
        self.meshcat.StopRecording()
        self.meshcat.PublishRecording()
        return self.meshcat.StaticHtml()

    def close(self) -> None:
        self.meshcat = None

    # ----- rgb_array ---------------------------------------------------------------------------------
    def rgb_array(self, env) -> np.ndarray:
        """A top-down frame (uint8, H x W x 3)."""
        n = self.frame_size_px
        sc = env.scenario
        sx, sy = sc.world.size_m
        scale = (n - 20) / max(sx, sy)
        img = np.full((n, n, 3), (150, 165, 150), dtype=np.uint8)

        def px(x, y):
            return int(round(10 + x * scale)), int(round(n - 10 - y * scale))

        for b in sc.buildings:
            pts = np.array([px(*c) for c in b.corners_m()], dtype=np.int32)
            cv2.fillPoly(img, [pts], tuple(int(255 * c) for c in b.color))
            cv2.polylines(img, [pts], True, (40, 40, 40), 1)
        for s in sc.stations:
            cv2.circle(img, px(*s.position_m[:2]), max(int(1.5 * scale), 3), (50, 50, 60), -1)
        for r in env.board.visible():
            color = (60, 200, 80) if not r.open else (255, 140, 25)
            cv2.drawMarker(img, px(*r.position_m), color, cv2.MARKER_DIAMOND, max(int(2 * scale), 6), 2)
        for p, r in env.moving_obstacles():
            cv2.circle(img, px(p[0], p[1]), max(int(r * scale), 3), (230, 25, 150), -1)
        states = env.true_states().array
        for i in range(env.n):
            color = DRONE_COLORS[i % len(DRONE_COLORS)]
            trail = self._trails[i] if self._trails else []
            if len(trail) > 1:
                cv2.polylines(img, [np.array([px(*p) for p in trail], dtype=np.int32)], False, color, 1)
            c = px(states[i, 0], states[i, 1])
            alive = bool(env.status.alive[i])
            cv2.circle(img, c, max(int(0.6 * scale), 3), color if alive else (90, 90, 90), -1)
            yaw = states[i, 5]
            tip = px(states[i, 0] + 1.5 * math.cos(yaw), states[i, 1] + 1.5 * math.sin(yaw))
            cv2.line(img, c, tip, (20, 20, 20), 1)
        cv2.putText(img, f"t = {env.time_s:6.1f} s", (12, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1)
        return img
