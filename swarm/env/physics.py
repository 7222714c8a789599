"""The env's bridge to the Drake world: one diagram per scenario, stepped at the controller's rate.

:class:`SwarmPhysics` owns the simulator of :func:`swarm.world.plant.make_swarm_diagram` for a
:class:`~swarm.env.builder.WorldModel` and gives the env vectorised access: ``advance(t, commands)``,
``states()`` (N, 12, :data:`swarm.world.state.STATE`), ``rotor_speeds()``, payload masses and (with the camera
on) each drone's forward camera frame, rendered by a separate render-only scene
(:class:`swarm.world.camera.FleetCameraScene`) posed from the physics' states when a frame is due. :class:`swarm.world.fleet_physics.FleetPhysics` has the same interface.
"""

from __future__ import annotations

import math
import time

import numpy as np

from swarm.world.plant import make_simulator, make_swarm_diagram, unpack_states


class SwarmPhysics:
    """The Drake simulation of a world's fleet (built once; :meth:`reset` rewinds it)."""

    def __init__(self, world) -> None:
        self.world = world
        scenario = world.scenario
        self.airframes = world.airframes
        self.n = len(self.airframes)
        cam = scenario.camera
        self.camera = self._scene = None
        if cam.enabled:  # a render-only scene of its own (see FleetCameraScene: the physics stays free of it)
            from swarm.world.camera import FleetCameraScene, drone_camera

            self.camera = drone_camera(
                cam.width_px, cam.height_px, math.radians(cam.fov_y_deg), scenario.rates.camera_hz
            )
            self._scene = FleetCameraScene(self.airframes, world.buildings, self.camera)
        self.swarm = make_swarm_diagram(
            self.airframes, [tuple(p) for p in world.start_poses], buildings=world.buildings, wind=world.wind,
            command_ports="stacked",
        )  # fmt: skip
        self._frames: dict[int, tuple[float, np.ndarray]] = {}
        self.frames_rendered = 0  # since reset, and the wall time spent rendering them
        self.render_wall_s = 0.0
        self.simulator = make_simulator(self.swarm, initial_rotor_speeds="zero")
        self.context = self.simulator.get_mutable_context()
        self._cmd_port = self.swarm.diagram.GetInputPort("rotor_speed_command")
        self._state_port = self.swarm.diagram.GetOutputPort("state")
        self._rotor_port = self.swarm.diagram.GetOutputPort("rotor_speed")
        self._plant_ctx = self.swarm.plant_context(self.context)
        self._bodies = [self.swarm.plant.get_body(b) for b in self.swarm.body_indices]
        self._base_mass = [af.mass_kg for af in self.airframes]
        self._cmd_port.FixValue(self.context, np.zeros(4 * self.n))
        self._cache_t = -1.0
        self._cache_states: np.ndarray | None = None

    def reset(self, seed: int) -> None:
        """Back to t = 0: drones at their start poses at rest, rotors stopped, gusts reseeded."""
        ctx = self.context
        ctx.SetTime(0.0)
        self.simulator.Initialize()
        for i, pose in enumerate(self.world.start_poses):
            self.swarm.set_drone_state(
                ctx, i, position_m=pose[:3], rpy_rad=(0.0, 0.0, pose[3]), velocity_m_s=np.zeros(3),
                body_rates_rad_s=np.zeros(3),
            )  # fmt: skip
            self.set_payload_mass(i, 0.0)
        self.swarm.set_rotor_speeds(ctx, np.zeros(4 * self.n))
        aero = self.swarm.aero
        if aero is not None:
            aero.reseed(aero.GetMyMutableContextFromRoot(ctx), int(seed))
        self._cmd_port.FixValue(ctx, np.zeros(4 * self.n))
        self.simulator.Initialize()
        self._cache_t = -1.0
        self._frames = {}
        self.frames_rendered, self.render_wall_s = 0, 0.0

    def advance(self, t_end_s: float, rotor_speed_command_rad_s: np.ndarray) -> None:
        """Hold the (N, 4) rotor speed commands and integrate to ``t_end_s``."""
        self._cmd_port.FixValue(self.context, np.asarray(rotor_speed_command_rad_s, dtype=float).reshape(-1))
        self.simulator.AdvanceTo(t_end_s)
        self._cache_t = -1.0

    @property
    def time_s(self) -> float:
        return float(self.context.get_time())

    def states(self) -> np.ndarray:
        """(N, 12): position (m), ZYX roll-pitch-yaw (rad), world velocity (m/s), body rates (rad/s)."""
        t = self.time_s
        if self._cache_t != t or self._cache_states is None:
            raw = self._state_port.Eval(self.context).reshape(self.n, self.swarm.state_size)
            k = unpack_states(raw, self.swarm.floating_joint)
            self._cache_states = np.concatenate(
                [k.position_m, k.rpy_rad, k.velocity_m_s, k.body_rates_rad_s], axis=1
            )
            self._cache_t = t
        return self._cache_states.copy()

    def rotor_speeds(self) -> np.ndarray:
        """(N, 4) actual rotor speeds (rad/s)."""
        return np.asarray(self._rotor_port.Eval(self.context)).reshape(self.n, 4)

    def set_payload_mass(self, i: int, payload_kg: float) -> None:
        """Carry ``payload_kg`` (added to the body's mass; its inertia scales with it)."""
        self._bodies[i].SetMass(self._plant_ctx, self._base_mass[i] + float(payload_kg))
        self._cache_t = -1.0

    def camera_image(self, i: int) -> np.ndarray:
        """Drone ``i``'s forward camera frame (H, W, 3) uint8, rendered at most at the camera's rate."""
        if self.camera is None:
            raise RuntimeError("the camera is off: enable it with camera=True or [camera] enabled = true")
        t = self.time_s
        last = self._frames.get(i)
        if last is None or t - last[0] >= 1.0 / self.camera.rate_hz - 1e-9 or t < last[0]:
            t0 = time.perf_counter()
            self._frames[i] = (t, self._scene.render(i, self.states()))
            self.render_wall_s += time.perf_counter() - t0
            self.frames_rendered += 1
        return self._frames[i][1].copy()
