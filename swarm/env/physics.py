"""The env's bridge to the Drake world: one diagram per scenario, stepped at the controller's rate.

:class:`SwarmPhysics` owns the simulator of :func:`swarm.world.plant.make_swarm_diagram` for a
:class:`~swarm.env.builder.WorldModel` and gives the env vectorised access: ``advance(t, commands)``,
``states()`` (N, 12, :data:`swarm.world.state.STATE`), ``rotor_speeds()``, payload masses and (with the camera
on) each drone's forward camera frame, rendered by a separate render-only scene
(:class:`swarm.world.camera.FleetCameraScene`) posed from the physics' states when a frame is due.
:class:`swarm.world.fleet_physics.FleetPhysics` has the same interface.

The plant steps once per control period (its step is the largest divisor of the period up to
:data:`swarm.world.plant.DEFAULT_STEP_S`). Drones at rest with their rotors stopped sleep
(:meth:`swarm.world.plant.SwarmDiagram.set_asleep`): a drone whose command and rotor speeds have been zero and
whose speed has stayed under :data:`SLEEP_SPEED_M_S` (angular :data:`SLEEP_RATE_RAD_S`) for
:data:`SLEEP_AFTER_S` keeps its pose at zero velocity without contact solving, and wakes before the period in
which its command turns non-zero or a moving drone comes within :data:`WAKE_RADIUS_M` of it. A drone that
starts on the ground (within :data:`START_AT_REST_M` of its resting height) is placed at that height, the
static equilibrium of its leg contacts, and starts asleep: a fleet on its pads costs no contact solving from
the first step (400 resting leg contacts cost about 28 ms per period at 100 drones: Drake builds each
contact's dense Jacobian over the whole fleet's velocities).
"""

from __future__ import annotations

import math
import time

import numpy as np

from swarm.world.fleet_physics import SLEEP_AFTER_S, SLEEP_RATE_RAD_S, SLEEP_SPEED_M_S
from swarm.world.plant import DEFAULT_STEP_S, make_simulator, make_swarm_diagram, unpack_states
from swarm.world.plant_kernels import fleet_rows_from_plant

#: A moving or commanded drone within this distance (m, centre to centre) wakes a sleeping one (two drones
#: of the default airframe touch at about 0.6 m; at 10 m/s a drone covers 0.1 m per period).
WAKE_RADIUS_M = 1.0
#: A drone whose start height is within this of its resting height on the ground
#: (:meth:`swarm.world.plant.SwarmDiagram.resting_height_m`) starts there, at rest and asleep.
START_AT_REST_M = 0.01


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
        control_s = 1.0 / scenario.rates.control_hz
        self.time_step_s = control_s / math.ceil(control_s / DEFAULT_STEP_S - 1e-9)
        self.swarm = make_swarm_diagram(
            self.airframes, [tuple(p) for p in world.start_poses], buildings=world.buildings, wind=world.wind,
            command_ports="stacked", time_step=self.time_step_s,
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
        # the command's fixed value, written in place each period (half the cost of a new FixValue)
        self._cmd_value = self._cmd_port.FixValue(self.context, np.zeros(4 * self.n))
        self._cache_t = -1.0
        self._cache_states: np.ndarray | None = None
        self.asleep = np.zeros(self.n, dtype=bool)
        self._rest_s = np.zeros(self.n)

    def reset(self, seed: int) -> None:
        """Back to t = 0: drones at their start poses at rest, rotors stopped, gusts reseeded."""
        ctx = self.context
        ctx.SetTime(0.0)
        self._set_asleep(np.zeros(self.n, dtype=bool))
        self._rest_s[:] = 0.0
        self.simulator.Initialize()
        rest_z = np.array([self.swarm.resting_height_m(i, m) for i, m in enumerate(self._base_mass)])
        resting = np.abs(self.world.start_poses[:, 2] - rest_z) <= START_AT_REST_M  # NaN: never
        for i, pose in enumerate(self.world.start_poses):
            z = rest_z[i] if resting[i] else pose[2]
            self.swarm.set_drone_state(
                ctx, i, position_m=(pose[0], pose[1], z), rpy_rad=(0.0, 0.0, pose[3]), velocity_m_s=np.zeros(3),
                body_rates_rad_s=np.zeros(3),
            )  # fmt: skip
            self.set_payload_mass(i, 0.0)
        self.swarm.set_rotor_speeds(ctx, np.zeros(4 * self.n))
        aero = self.swarm.aero
        if aero is not None:
            aero.reseed(aero.GetMyMutableContextFromRoot(ctx), int(seed))
        self._cmd_value = self._cmd_port.FixValue(ctx, np.zeros(4 * self.n))
        self.simulator.Initialize()
        self._set_asleep(resting)  # at rest on the ground, rotors stopped: asleep from the start
        self._cache_t = -1.0
        self._frames = {}
        self.frames_rendered, self.render_wall_s = 0, 0.0

    def advance(self, t_end_s: float, rotor_speed_command_rad_s: np.ndarray) -> None:
        """Hold the (N, 4) rotor speed commands and integrate to ``t_end_s``."""
        cmd = rotor_speed_command_rad_s
        if not (isinstance(cmd, np.ndarray) and cmd.dtype == np.float64 and cmd.shape == (self.n, 4)):
            cmd = np.asarray(cmd, dtype=float).reshape(self.n, 4)
        commanded = cmd.any(axis=1)  # non-zero (NaN counts as commanded, as != 0 does)
        if self.asleep.any():
            wake = self.asleep & commanded
            movers = ~self.asleep & (commanded | (self._rest_s == 0.0))
            if movers.any():
                pos = self.states()[:, :3]
                d2 = ((pos[self.asleep, None, :] - pos[None, movers, :]) ** 2).sum(axis=2)
                wake[self.asleep] |= (d2 < WAKE_RADIUS_M**2).any(axis=1)
            if wake.any():
                self._set_asleep(self.asleep & ~wake)
                self._rest_s[wake] = 0.0
        t0 = self.time_s
        self._cmd_value.GetMutableData().get_mutable_value().SetFromVector(cmd.reshape(-1))
        self.simulator.AdvanceTo(t_end_s)
        self._cache_t = -1.0
        if commanded.all():  # every drone commanded: none at rest
            self._rest_s[:] = 0.0
            return
        # Who is at rest with the rotors stopped (and has been for SLEEP_AFTER_S) goes to sleep.
        x = self.states()
        still = (
            ~commanded
            & (np.abs(self.rotor_speeds()).max(axis=1) < 1.0)
            & ((x[:, 6:9] ** 2).sum(axis=1) < SLEEP_SPEED_M_S**2)
            & ((x[:, 9:12] ** 2).sum(axis=1) < SLEEP_RATE_RAD_S**2)
        )
        self._rest_s = np.where(still, self._rest_s + (self.time_s - t0), 0.0)
        fall = ~self.asleep & (self._rest_s >= SLEEP_AFTER_S - 1e-9)
        if fall.any():
            self._set_asleep(self.asleep | fall)

    def _set_asleep(self, asleep: np.ndarray) -> None:
        for i in np.flatnonzero(asleep != self.asleep):
            self.swarm.set_asleep(self.context, int(i), bool(asleep[i]))
        self.asleep = asleep.copy()
        self._cache_t = -1.0

    @property
    def time_s(self) -> float:
        return float(self.context.get_time())

    def states(self) -> np.ndarray:
        """(N, 12): position (m), ZYX roll-pitch-yaw (rad), world velocity (m/s), body rates (rad/s)."""
        t = self.time_s
        if self._cache_t != t or self._cache_states is None:
            raw = self._state_port.Eval(self.context).reshape(self.n, self.swarm.state_size)
            if self.swarm.floating_joint == "quaternion":
                out = np.empty((self.n, 12))
                fleet_rows_from_plant(np.ascontiguousarray(raw), out)
                self._cache_states = out
            else:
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
        """Carry ``payload_kg`` (added to the body's mass; its inertia scales with it).

        A drone asleep on the ground settles to its resting height with the new weight (the sink its legs take
        awake), so it wakes in equilibrium."""
        body = self._bodies[i]
        old_kg = body.get_mass(self._plant_ctx)
        new_kg = self._base_mass[i] + float(payload_kg)
        body.SetMass(self._plant_ctx, new_kg)
        if self.asleep[i] and new_kg != old_kg:
            p = self.states()[i, :3]
            if abs(p[2] - self.swarm.resting_height_m(i, old_kg)) <= START_AT_REST_M:
                self.swarm.set_drone_state(
                    self.context, i, position_m=(p[0], p[1], self.swarm.resting_height_m(i, new_kg))
                )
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
