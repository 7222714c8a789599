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
contact's dense Jacobian over the whole fleet's velocities). A fleet asleep to the last drone is not stepped: its
locked joints would hold the state exactly, so only the clock and the gusts move.

The plant is built with ``actuation="external"`` (:mod:`swarm.world.actuation`) where the wind is sampled at the
plant's step (the default): the diagram holds the plant alone, and the motors, rotors, drag, gusts and rotor
gyroscopics are computed beside it in compiled calls once per step, in the order Drake runs the systems' events
(``tests/test_actuation.py`` holds the two equal); ``SwarmPhysics(world, actuation="systems")`` keeps them as
diagram systems.
"""

from __future__ import annotations

import math
import time

import numpy as np

from swarm.errors import SwarmInputError
from swarm.world.actuation import FleetActuation
from swarm.world.fleet_physics import SLEEP_AFTER_S, SLEEP_RATE_RAD_S, SLEEP_SPEED_M_S
from swarm.world.plant import DEFAULT_STEP_S, make_simulator, make_swarm_diagram
from swarm.world.plant_kernels import fleet_rows_from_state, rest_after_step, wake_before_step

#: A moving or commanded drone within this distance (m, centre to centre) wakes a sleeping one (two drones
#: of the default airframe touch at about 0.6 m; at 10 m/s a drone covers 0.1 m per period).
WAKE_RADIUS_M = 1.0
#: A drone whose start height is within this of its resting height on the ground
#: (:meth:`swarm.world.plant.SwarmDiagram.resting_height_m`) starts there, at rest and asleep.
START_AT_REST_M = 0.01


class SwarmPhysics:
    """The Drake simulation of a world's fleet (built once; :meth:`reset` rewinds it)."""

    def __init__(self, world, actuation: str = "auto") -> None:
        """``actuation``: ``"external"`` (:mod:`swarm.world.actuation`: the plant alone, the motors, rotors and
        aerodynamics stepped in compiled calls beside it), ``"systems"`` (as diagram systems) or ``"auto"``
        (external where it applies: the wind sampled at the plant's step)."""
        if actuation not in ("auto", "external", "systems"):
            raise SwarmInputError(
                "actuation", f"unknown {actuation!r}", "use 'auto', 'external' or 'systems'"
            )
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
        wind = world.wind
        if actuation == "auto":  # the external actuation where it applies (see swarm.world.actuation)
            same_rate = wind is not None and abs(wind.sample_period_s - self.time_step_s) <= 1e-12
            actuation = "external" if same_rate else "systems"
        self.actuation_mode = actuation
        self.swarm = make_swarm_diagram(
            self.airframes, [tuple(p) for p in world.start_poses], buildings=world.buildings, wind=wind,
            command_ports="stacked", time_step=self.time_step_s, actuation=actuation,
        )  # fmt: skip
        self._frames: dict[int, tuple[float, np.ndarray]] = {}
        self.frames_rendered = 0  # since reset, and the wall time spent rendering them
        self.render_wall_s = 0.0
        self.simulator = make_simulator(self.swarm, initial_rotor_speeds="zero")
        self.context = self.simulator.get_mutable_context()
        plant = self.swarm.plant
        self._plant_ctx = self.swarm.plant_context(self.context)
        self._bodies = [plant.get_body(b) for b in self.swarm.body_indices]
        self._base_mass = [af.mass_kg for af in self.airframes]
        self._nq = plant.num_positions()
        self._q_starts = np.array([b.floating_positions_start() for b in self._bodies], dtype=np.int64)
        self._v_starts = np.array([b.floating_velocities_start_in_v() for b in self._bodies], dtype=np.int64)
        self.actuation = None
        if actuation == "external":
            self.actuation = FleetActuation(self.swarm.actuation)
            self._input_port = self.swarm.diagram.GetInputPort("generalized_force")
            self._input_value = self._input_port.FixValue(self.context, np.zeros(plant.num_velocities()))
        else:
            self._input_port = self.swarm.diagram.GetInputPort("rotor_speed_command")
            self._input_value = self._input_port.FixValue(self.context, np.zeros(4 * self.n))
            self._rotor_port = self.swarm.diagram.GetOutputPort("rotor_speed")
        self._cache_t = -1.0
        self._x = np.zeros(self._nq + plant.num_velocities())
        self._rows = np.zeros((self.n, 12))
        self.asleep = np.zeros(self.n, dtype=bool)
        self._all_asleep = False
        self._rest_s = np.zeros(self.n)
        self._wake = np.zeros(self.n, dtype=bool)
        self._thawed = True  # False after the clock moved past the simulator (a frozen fleet)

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
        if self.actuation is not None:
            self.actuation.reset(int(seed))
            self._input_value = self._input_port.FixValue(ctx, np.zeros(self.swarm.plant.num_velocities()))
        else:
            self.swarm.set_rotor_speeds(ctx, np.zeros(4 * self.n))
            aero = self.swarm.aero
            if aero is not None:
                aero.reseed(aero.GetMyMutableContextFromRoot(ctx), int(seed))
            self._input_value = self._input_port.FixValue(ctx, np.zeros(4 * self.n))
        self.simulator.Initialize()
        self._set_asleep(resting)  # at rest on the ground, rotors stopped: asleep from the start
        self._cache_t = -1.0
        self._thawed = True
        self._frames = {}
        self.frames_rendered, self.render_wall_s = 0, 0.0

    def advance(self, t_end_s: float, rotor_speed_command_rad_s: np.ndarray) -> None:
        """Hold the (N, 4) rotor speed commands and integrate to ``t_end_s``."""
        cmd = rotor_speed_command_rad_s
        if not (isinstance(cmd, np.ndarray) and cmd.dtype == np.float64 and cmd.shape == (self.n, 4)):
            cmd = np.asarray(cmd, dtype=float).reshape(self.n, 4)
        cmd = np.ascontiguousarray(cmd)
        t0 = self.time_s
        self._read_state(t0, fresh=True)  # the state may have been set since it was read
        if wake_before_step(cmd, self.asleep, self._rest_s, self._rows, WAKE_RADIUS_M**2, self._wake):
            self._set_asleep(self.asleep & ~self._wake)
            self._rest_s[self._wake] = 0.0
        flat = cmd.reshape(-1)
        if self.actuation is None:
            self._input_value.GetMutableData().get_mutable_value().SetFromVector(flat)
            self.simulator.AdvanceTo(t_end_s)
        else:  # one actuation step per plant step (the command held)
            h = self.time_step_s
            steps = max(1, int(round((t_end_s - t0) / h)))
            # A fleet asleep to the last drone has every joint locked: the plant step would leave its state as
            # it is (held exactly, tests/test_env_physics.py), so only the clock and the actuation move.
            frozen = self._all_asleep
            value = None if frozen else self._input_value.GetMutableData().get_mutable_value()
            for k in range(steps):
                t = t0 + k * h
                t_next = t_end_s if k == steps - 1 else t + h
                if frozen:
                    self.context.SetTime(t_next)
                    self._cache_t = t_next
                    self._thawed = False
                else:
                    if not self._thawed:  # the clock moved without the simulator: it re-reads its events
                        self.simulator.Initialize()
                        self._thawed = True
                    if k:
                        self._read_state(t, fresh=True)
                    value.SetFromVector(self.actuation.forces(self._x))
                    self.simulator.AdvanceTo(t_next)
                    self._read_state(t_next, fresh=True)
                self.actuation.update(self._x, t, flat)
        t1 = self.time_s
        self._read_state(t1)
        # Who is at rest with the rotors stopped (and has been for SLEEP_AFTER_S) goes to sleep.
        if rest_after_step(cmd, self._rows, self._speeds_view(), self._rest_s, t1 - t0, SLEEP_SPEED_M_S**2,
                           SLEEP_RATE_RAD_S**2, SLEEP_AFTER_S, self.asleep, self._wake):  # fmt: skip
            self._set_asleep(self.asleep | self._wake)

    def _set_asleep(self, asleep: np.ndarray) -> None:
        for i in np.flatnonzero(asleep != self.asleep):
            self.swarm.set_asleep(self.context, int(i), bool(asleep[i]))
        self.asleep = asleep.copy()
        self._all_asleep = bool(asleep.all())
        self._cache_t = -1.0

    @property
    def time_s(self) -> float:
        return float(self.context.get_time())

    def _read_state(self, t: float, fresh: bool = False) -> None:
        """The plant's state vector and the fleet rows at the context's time ``t`` (cached per time, unless
        ``fresh``; whatever sets the plant's state resets the cache)."""
        if fresh or self._cache_t != t:
            self._x[:] = self.swarm.plant.GetPositionsAndVelocities(self._plant_ctx)
            fleet_rows_from_state(self._x, self._nq, self._q_starts, self._v_starts, self._rows)
            self._cache_t = t

    def _states_view(self) -> np.ndarray:
        self._read_state(self.time_s)
        return self._rows

    def _speeds_view(self) -> np.ndarray:
        if self.actuation is not None:
            return self.actuation.speed.reshape(self.n, 4)
        return np.asarray(self._rotor_port.Eval(self.context)).reshape(self.n, 4)

    def states(self) -> np.ndarray:
        """(N, 12): position (m), ZYX roll-pitch-yaw (rad), world velocity (m/s), body rates (rad/s)."""
        return self._states_view().copy()

    def rotor_speeds(self) -> np.ndarray:
        """(N, 4) actual rotor speeds (rad/s)."""
        return self._speeds_view().copy()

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
