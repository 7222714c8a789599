"""The env's bridge to the Drake world: one diagram per scenario, stepped at the controller's rate.

:class:`SwarmPhysics` owns the simulator of :func:`swarm.world.plant.make_swarm_diagram` for a
:class:`~swarm.env.builder.WorldModel` and gives the env vectorised access: ``advance(t, commands)``,
``states()`` (N, 12, :data:`swarm.world.state.STATE`), ``rotor_speeds()``, payload masses and (with the camera
on) each drone's forward camera frame, rendered by a separate render-only scene
(:class:`swarm.world.camera.FleetCameraScene`) posed from the physics' states when a frame is due.
:class:`swarm.world.fleet_physics.FleetPhysics` has the same interface.

The plant steps once per control period (its step is the largest divisor of the period up to
:data:`swarm.world.plant.DEFAULT_STEP_S`). Drones at rest sleep
(:meth:`swarm.world.plant.SwarmDiagram.set_asleep`): a drone whose speed has stayed under
:data:`SLEEP_SPEED_M_S` (angular :data:`SLEEP_RATE_RAD_S`) for :data:`SLEEP_AFTER_S` with its command and rotor
speeds zero, or with its rotors turning but level on its legs on a support (the ground or a roof) while their
statics hold (armed sleep: the legs carry what the rotors leave of the weight with every leg keeping
:data:`LEG_LOAD_MARGIN` of its share, friction holds the drag and the rotors' yaw torque within
:data:`FRICTION_MARGIN` of its limit; :func:`swarm.world.plant_kernels.legs_hold`, checked every period with
the forces the coming step applies), keeps its pose at zero velocity without contact solving. It wakes before
the period in which its legs stop holding it (or, with its rotors stopped, its command turns non-zero), or a
moving drone comes within :data:`WAKE_RADIUS_M` of it; a drone woken on its legs starts at the equilibrium of
the load left on them (their sink under the full weight is 2 mm). A take-off thus costs no contact solving
until the rotors carry most of the weight: the flight is the one without armed sleep to 6 mm after a 1.4 m
open-loop climb (``tests/test_sleep.py``). A drone level and clear of every wall and other drone sleeps
*light*: its joint locked and its body held :data:`LIGHT_SLEEP_LIFT_M` above its resting pose, clear of its
contacts, its collision geometry kept (the states report the resting pose, and it wakes exactly there). After
:data:`DEEP_SLEEP_AFTER_S` of sleep in stepped periods, and at once where light sleep does not apply, it
sleeps *deep*: its collision geometry taken out of SceneGraph. Deep sleep costs nothing per period but its wake
costs SceneGraph's collision filter work over every other geometry (2.2 ms per drone at 100 drones: a fleet's
take-off from deep sleep took longer than its first second of flight); a light sleeper costs about 4 us per
period at 100 drones and wakes in 0.03 ms. A drone that starts on the ground (within :data:`START_AT_REST_M`
of its resting height) is placed at that height, the static equilibrium of its leg contacts, and starts
asleep: a fleet on its pads costs no contact solving from the first step (400 resting leg contacts cost about
28 ms per period at 100 drones: Drake builds each contact's dense Jacobian over the whole fleet's velocities).
A fleet asleep to the last drone is not stepped: its locked joints would hold the state exactly, so only the
clock and the gusts move.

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

from swarm.env.perception_kernels import contact_switches
from swarm.errors import SwarmInputError
from swarm.world.actuation import FleetActuation
from swarm.world.airframe import GRAVITY_M_S2
from swarm.world.fleet_physics import SLEEP_AFTER_S, SLEEP_RATE_RAD_S, SLEEP_SPEED_M_S, Boxes
from swarm.world.plant import (
    DEFAULT_STEP_S,
    lowest_point_m,
    make_simulator,
    make_swarm_diagram,
    proxy_bounding_radius_m,
)
from swarm.world.plant_kernels import fleet_rows_from_state, legs_hold, rest_after_step, wake_before_step
from swarm.world.state import STATE

#: A moving or commanded drone within this distance (m, centre to centre) wakes a sleeping one (two drones
#: of the default airframe touch at about 0.6 m; at 10 m/s a drone covers 0.1 m per period).
WAKE_RADIUS_M = 1.0
#: A drone whose start height is within this of its resting height on the ground
#: (:meth:`swarm.world.plant.SwarmDiagram.resting_height_m`) starts there, at rest and asleep.
START_AT_REST_M = 0.01
#: A light sleeper's locked body is held this far (m) above its resting pose, clear of its contacts.
LIGHT_SLEEP_LIFT_M = 0.02
#: Light sleep needs the drone level (roll and pitch under this, rad) and its proxies' bounding sphere this much
#: (m) clear of every building it does not stand on and of every other drone's sphere.
LIGHT_SLEEP_TILT_RAD = 0.05
LIGHT_SLEEP_CLEARANCE_M = 0.05
#: A light sleeper that has slept this long (s, counted in stepped periods) goes to deep sleep.
DEEP_SLEEP_AFTER_S = 5.0
#: With its rotors turning, a drone level on its legs sleeps while the statics of its legs hold
#: (:func:`swarm.world.plant_kernels.legs_hold`): every leg keeps this share of its part of the weight or more,
#: and friction holds the horizontal force and the yaw torque within this fraction of the Coulomb limit.
#: The load check is exact for the coming step (its held force), so the margin is small: a drone wakes when its
#: rotors carry 98 % of its share on some leg, close to lift-off. With 0.1 a 100-drone fleet's take-off from
#: its pads solved 1404 leg contacts over 10 periods; with 0.02 (the same as 0.0) it solves 784, and the
#: take-off is the one without armed sleep to 5.5 mm (``tests/test_sleep.py``; 5.1 mm with 0.1).
LEG_LOAD_MARGIN = 0.02
FRICTION_MARGIN = 0.5
#: Its leg tips within this of a support (the ground or a roof under it; m) for it to sleep so.
SUPPORT_TOLERANCE_M = 0.005


class SwarmPhysics:
    """The Drake simulation of a world's fleet (built once; :meth:`reset` rewinds it)."""

    def __init__(self, world, actuation: str = "auto", armed_sleep: bool = True) -> None:
        """``actuation``: ``"external"`` (:mod:`swarm.world.actuation`: the plant alone, the motors, rotors and
        aerodynamics stepped in compiled calls beside it), ``"systems"`` (as diagram systems) or ``"auto"``
        (external where it applies: the wind sampled at the plant's step). ``armed_sleep``: with the external
        actuation, a drone level on its legs may also sleep with its rotors turning while the statics of its
        legs hold (see the module docstring); ``False`` keeps sleep to drones with their rotors stopped."""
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
        self._mass_kg = np.array(self._base_mass, dtype=float)  # with the cargo aboard
        self._nq = plant.num_positions()
        self._q_starts = np.array([b.floating_positions_start() for b in self._bodies], dtype=np.int64)
        self._v_starts = np.array([b.floating_velocities_start_in_v() for b in self._bodies], dtype=np.int64)
        self.actuation = None
        self._speed_view = None
        if actuation == "external":
            self.actuation = FleetActuation(self.swarm.actuation)
            self._speed_view = self.actuation.speed.reshape(self.n, 4)  # updated in place by the actuation
            self._input_port = self.swarm.diagram.GetInputPort("generalized_force")
            self._input_value = self._input_port.FixValue(self.context, np.zeros(plant.num_velocities()))
        else:
            self._input_port = self.swarm.diagram.GetInputPort("rotor_speed_command")
            self._input_value = self._input_port.FixValue(self.context, np.zeros(4 * self.n))
            self._rotor_port = self.swarm.diagram.GetOutputPort("rotor_speed")
        self._cache_t = -1.0
        self._force_t = -1.0  # the time of the state the actuation's force was computed from
        self._x = np.zeros(self._nq + plant.num_velocities())
        self._rows = np.zeros((self.n, 12))
        self.asleep = np.zeros(self.n, dtype=bool)
        self._all_asleep = False
        # Light sleep (the joint locked, the body held LIGHT_SLEEP_LIFT_M above its resting pose ``_rest_q``,
        # its geometry kept) and the time each sleeper has slept in stepped periods.
        self.lifted = np.zeros(self.n, dtype=bool)
        self._rest_q = np.zeros((self.n, 7))
        self._lift_cols = np.zeros(0, dtype=np.int64)
        self._lift_vals = np.zeros(0)
        self._slept_s = np.zeros(self.n)
        self._boxes = Boxes.from_obstacles(list(world.buildings))
        b = self._boxes
        self._box_top = b.center_m[:, 2] + b.half_m[:, 2]
        # The buildings as the legs' contact switches read them (perception_kernels.contact_switches).
        self._switch_boxes = tuple(np.ascontiguousarray(a, dtype=float) for a in (
            b.center_m[:, :2], b.cos_yaw, b.sin_yaw, b.half_m[:, :2], self._box_top))  # fmt: skip
        self._radius_m = np.array([proxy_bounding_radius_m(a) for a in self.airframes])
        self._tip_m = np.array([lowest_point_m(a) for a in self.airframes])
        self._holds = np.zeros(self.n, dtype=bool)
        self._no_holds = np.zeros(self.n, dtype=bool)
        self._any_asleep, self._any_slow = False, True
        self._sleep_load_n = np.zeros(self.n)  # the legs' load at the pose a sleeper is locked in
        self.armed_sleep = bool(armed_sleep) and self.actuation is not None
        if self.armed_sleep:  # the legs' statics (legs_hold): supports under the rotors
            p = self.swarm.actuation
            a = np.concatenate(
                [np.ones((self.n, 1, 4)), np.transpose(p.rotor_positions_m[:, :, :2], (0, 2, 1))], 1
            )
            self._leg_pinv = np.ascontiguousarray(np.linalg.pinv(a))
            self._leg_null = np.ascontiguousarray(np.linalg.svd(a)[2][:, 3, :])
            r = np.hypot(p.rotor_positions_m[:, :, 0], p.rotor_positions_m[:, :, 1])
            self._leg_r_min, self._leg_r_max = r.min(axis=1), r.max(axis=1)
            self._friction = float(self.swarm.contact.friction.dynamic_friction())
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
        self._any_slow = True  # the legs' statics are checked in the first period
        self._cache_t = -1.0
        self._thawed = True
        self._frames = {}
        self.frames_rendered, self.render_wall_s = 0, 0.0

    def advance(self, t_end_s: float, rotor_speed_command_rad_s: np.ndarray) -> None:
        """Hold the (N, 4) rotor speed commands and integrate to ``t_end_s``."""
        cmd = rotor_speed_command_rad_s
        if not (isinstance(cmd, np.ndarray) and cmd.dtype == np.float64 and cmd.shape == (self.n, 4)
                and cmd.flags.c_contiguous):  # fmt: skip
            cmd = np.ascontiguousarray(np.asarray(cmd, dtype=float).reshape(self.n, 4))
        t0 = self.time_s
        if self._cache_t != t0:  # whatever sets the state resets the cache
            self._read_state(t0)
        holds = self._legs_hold() if self._any_asleep or self._any_slow else self._no_holds
        if self._any_asleep and wake_before_step(
            cmd, self.asleep, self._rest_s, self._rows, WAKE_RADIUS_M**2, self._wake, holds
        ):
            self._set_asleep(self.asleep & ~self._wake)
            self._rest_s[self._wake] = 0.0
        flat = cmd.reshape(-1)
        act = self.actuation
        frozen = act is not None and self._all_asleep  # see below
        if act is None:
            self._input_value.GetMutableData().get_mutable_value().SetFromVector(flat)
            self.simulator.AdvanceTo(t_end_s)
        else:  # one actuation step per plant step (the command held)
            h = self.time_step_s
            steps = max(1, int(round((t_end_s - t0) / h)))
            # A fleet asleep to the last drone has every joint locked: the plant step would leave its state as
            # it is (held exactly, tests/test_env_physics.py), so only the clock and the actuation move.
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
                    if self._cache_t != t:  # the state was set (a wake): read again, the force with it
                        self._read_state(t)
                    if self._force_t != t:  # the last update's force is for another state: recomputed
                        act.forces(self._x)
                    value.SetFromVector(act.force)
                    self.simulator.AdvanceTo(t_next)
                    self._read_state(t_next, fresh=True)
                act.update(self._x, t, flat)  # and the next step's force, from the stepped state
                self._force_t = t_next
        t1 = t_end_s  # the context's time now (AdvanceTo and SetTime stop exactly there)
        if self._cache_t != t1:
            self._read_state(t1)
        # Who is at rest with the rotors stopped (and has been for SLEEP_AFTER_S) goes to sleep.
        rest = rest_after_step(cmd, self._rows, self._speed_rows, self._rest_s, t1 - t0, SLEEP_SPEED_M_S**2,
                               SLEEP_RATE_RAD_S**2, SLEEP_AFTER_S, self.asleep, self._wake, holds)  # fmt: skip
        self._any_slow = bool(rest & 2)
        if rest & 1:
            fall = self._wake
            armed = fall & np.any(cmd != 0.0, axis=1)
            if armed.any():  # at rest with its rotors turning: only standing on its legs
                idx = np.flatnonzero(armed)
                fall[idx[~self._on_support(idx)]] = False
            if fall.any():
                self._set_asleep(self.asleep | fall)
        if not frozen and self._lift_cols.size:  # long light sleeps go deep (someone sleeps light)
            self._slept_s[self.lifted] += t1 - t0
            deep = np.flatnonzero(self.lifted & (self._slept_s >= DEEP_SLEEP_AFTER_S - 1e-9))
            if deep.size:
                self._deepen(deep)

    def _set_asleep(self, asleep: np.ndarray) -> None:
        """Sleep or wake the drones whose flag changes. A sleeper that is level and clear of everything but
        what it stands on sleeps light (:meth:`_light_sleep_ok`): its joint locked and its body lifted clear of
        its contacts, its geometry kept, so waking it costs no SceneGraph work; the others sleep deep (their
        collision geometry taken out, :meth:`swarm.world.plant.SwarmDiagram.set_asleep`). Either way the
        states report the exact resting pose, and a woken drone resumes from it."""
        changed = np.flatnonzero(asleep != self.asleep)
        if changed.size:
            self._read_state(self.time_s)
            going = changed[asleep[changed]]
            light = set(going[self._light_sleep_ok(going)].tolist())
            for i in map(int, changed):
                if not asleep[i]:
                    # Woken level on its legs under another load (its rotors took some of its weight): it
                    # wakes at that load's equilibrium (the legs' linear compliance), as it would have risen.
                    dz = 0.0
                    if np.all(np.abs(self._rows[i, 3:5]) <= LIGHT_SLEEP_TILT_RAD):
                        c = self.swarm.rest_compliance_m_per_n[i]
                        dz = c * (self._sleep_load_n[i] - self._leg_load_n(i))
                    dz = dz if math.isfinite(dz) else 0.0
                    q0 = self._q_starts[i]
                    q = (self._rest_q[i] if self.lifted[i] else self._x[q0 : q0 + 7]).copy()
                    q[6] += dz
                    if self.lifted[i]:
                        self._put_q(i, q)
                        self.swarm.set_asleep(self.context, i, False, keep_geometry=True)
                        self.lifted[i] = False
                    else:
                        self.swarm.set_asleep(self.context, i, False)
                        if dz != 0.0:
                            self._put_q(i, q)
                    continue
                self._sleep_load_n[i] = self._leg_load_n(i)
                if i in light:
                    q0 = self._q_starts[i]
                    self._rest_q[i] = self._x[q0 : q0 + 7]
                    self.swarm.set_asleep(self.context, i, True, keep_geometry=True)  # velocities zeroed
                    self._hold_lifted(i)
                    self.lifted[i] = True
                else:
                    self.swarm.set_asleep(self.context, i, True)
            self._slept_s[changed] = 0.0
            self._lifted_changed()
        self.asleep = asleep.copy()
        self._all_asleep = bool(asleep.all())
        self._any_asleep = bool(asleep.any())
        self._cache_t = -1.0

    def _legs_hold(self) -> np.ndarray:
        """(N,) whose legs hold them through the coming step (:func:`~swarm.world.plant_kernels.legs_hold`,
        with the rotor speeds and aerodynamic forces the step applies); none without the external actuation."""
        if not self.armed_sleep:
            return self._holds
        act, p = self.actuation, self.swarm.actuation
        legs_hold(self._rows, act.mean_sq, act.held_force, p.v_starts, p.thrust_coefficient, p.yaw_moment_per_w2,
                  p.rotor_positions_m, p.com_m, self._mass_kg, self._tip_m, self._leg_pinv, self._leg_null,
                  self._leg_r_min, self._leg_r_max, GRAVITY_M_S2, self._friction, LEG_LOAD_MARGIN, FRICTION_MARGIN,
                  LIGHT_SLEEP_TILT_RAD, self._holds)  # fmt: skip
        return self._holds

    def _leg_load_n(self, i: int) -> float:
        """What drone ``i``'s legs carry in the coming step, level and at rest: its weight less its rotors'
        thrust (N)."""
        if self.actuation is None:
            return self._mass_kg[i] * GRAVITY_M_S2
        w2 = float(self.actuation.mean_sq[4 * i : 4 * i + 4].sum())
        return self._mass_kg[i] * GRAVITY_M_S2 - self.swarm.actuation.thrust_coefficient[i] * w2

    def _on_support(self, idx: np.ndarray) -> np.ndarray:
        """Which drones ``idx`` stand with their leg tips on a support, the ground or a roof under them: their
        legs' contact switches (:func:`swarm.env.perception_kernels.contact_switches`) at
        :data:`SUPPORT_TOLERANCE_M`."""
        out = np.empty(len(idx), dtype=bool)
        contact_switches(self._rows[idx], self._tip_m[idx], *self._switch_boxes, SUPPORT_TOLERANCE_M, out)
        return out

    def _light_sleep_ok(self, idx: np.ndarray) -> np.ndarray:
        """Which drones ``idx`` may sleep light: level, their proxies' bounding sphere (lifted) clear of every
        other drone's and of every building but one they stand on (leg tips at or above its top)."""
        rows = self._rows[idx]
        ok = np.all(np.abs(rows[:, STATE.roll_pitch]) <= LIGHT_SLEEP_TILT_RAD, axis=1)
        centre = rows[:, STATE.position] + [0.0, 0.0, LIGHT_SLEEP_LIFT_M]
        r = self._radius_m[idx]
        if len(self._boxes.center_m):
            below = (rows[:, STATE.z] + self._tip_m[idx])[:, None] >= self._box_top[
                None
            ] - SUPPORT_TOLERANCE_M
            far = self._boxes.distance_m(centre) > (r + LIGHT_SLEEP_CLEARANCE_M)[:, None]
            ok &= np.all(below | far, axis=1)
        d = np.linalg.norm(self._rows[None, :, STATE.position] - rows[:, None, STATE.position], axis=2)
        d[np.arange(len(idx)), idx] = np.inf
        ok &= np.all(d > (r[:, None] + self._radius_m[None] + LIGHT_SLEEP_CLEARANCE_M), axis=1)
        return ok

    def _deepen(self, idx: np.ndarray) -> None:
        """Light sleepers ``idx`` go to deep sleep at their resting pose (a long sleep costs less deep)."""
        for i in map(int, idx):
            self._put_q(i, self._rest_q[i])
            self.swarm.set_asleep(self.context, i, False, keep_geometry=True)
            self.swarm.set_asleep(self.context, i, True)
            self.lifted[i] = False
        self._lifted_changed()
        self._cache_t = -1.0

    def _put_q(self, i: int, q: np.ndarray) -> None:
        self.swarm.plant.SetPositions(self._plant_ctx, self.swarm.model_instances[i], q)

    def _hold_lifted(self, i: int) -> None:
        """Light sleeper ``i``'s locked body at :data:`LIGHT_SLEEP_LIFT_M` above its resting pose."""
        q = self._rest_q[i].copy()
        q[6] += LIGHT_SLEEP_LIFT_M
        self._put_q(i, q)

    def _lifted_changed(self) -> None:
        """The plant state's entries the light sleepers' resting poses replace when it is read."""
        idx = np.flatnonzero(self.lifted)
        self._lift_cols = (self._q_starts[idx][:, None] + np.arange(7)[None]).reshape(-1)
        self._lift_vals = self._rest_q[idx].reshape(-1).copy()

    @property
    def time_s(self) -> float:
        return float(self.context.get_time())

    def _read_state(self, t: float, fresh: bool = False) -> None:
        """The plant's state vector and the fleet rows at the context's time ``t`` (cached per time, unless
        ``fresh``; whatever sets the plant's state resets the cache)."""
        if fresh or self._cache_t != t:
            self._x[:] = self.swarm.plant.GetPositionsAndVelocities(self._plant_ctx)
            if self._lift_cols.size:  # light sleepers are held lifted: their state is their resting pose
                self._x[self._lift_cols] = self._lift_vals
            fleet_rows_from_state(self._x, self._nq, self._q_starts, self._v_starts, self._rows)
            self._cache_t = t
            self._force_t = -1.0  # the actuation's force was for the state before this read

    def _states_view(self) -> np.ndarray:
        self._read_state(self.time_s)
        return self._rows

    @property
    def _speed_rows(self) -> np.ndarray:
        """(N, 4) actual rotor speeds: a view of the external actuation's, or the systems' output port."""
        if self._speed_view is not None:
            return self._speed_view
        return np.asarray(self._rotor_port.Eval(self.context)).reshape(self.n, 4)

    def states(self) -> np.ndarray:
        """(N, 12): position (m), ZYX roll-pitch-yaw (rad), world velocity (m/s), body rates (rad/s)."""
        return self._states_view().copy()

    def state_rows_view(self) -> np.ndarray:
        """:meth:`states` without the copy: the bridge's own (N, 12) buffer, to read before the next
        :meth:`advance` or state change (the fused control loop's per-period read)."""
        return self._states_view()

    def rotor_speeds_view(self) -> np.ndarray:
        """:meth:`rotor_speeds` without the copy (read it before the next :meth:`advance`)."""
        return self._speed_rows

    def rotor_speeds(self) -> np.ndarray:
        """(N, 4) actual rotor speeds (rad/s)."""
        return self._speed_rows.copy()

    def set_payload_mass(self, i: int, payload_kg: float) -> None:
        """Carry ``payload_kg`` (added to the body's mass; its inertia scales with it).

        A drone asleep on the ground settles to its resting height with the new weight (the sink its legs take
        awake), so it wakes in equilibrium."""
        body = self._bodies[i]
        old_kg = body.get_mass(self._plant_ctx)
        new_kg = self._base_mass[i] + float(payload_kg)
        body.SetMass(self._plant_ctx, new_kg)
        self._mass_kg[i] = new_kg
        if self.asleep[i] and new_kg != old_kg:
            p = self.states()[i, :3]
            if abs(p[2] - self.swarm.resting_height_m(i, old_kg)) <= START_AT_REST_M:
                z = self.swarm.resting_height_m(i, new_kg)
                self._sleep_load_n[i] = new_kg * GRAVITY_M_S2  # the equilibrium of the whole weight
                if self.lifted[i]:  # the resting pose moves; the locked body stays lifted above it
                    self._rest_q[i, 6] = z
                    self._hold_lifted(i)
                    self._lifted_changed()
                else:
                    self.swarm.set_drone_state(self.context, i, position_m=(p[0], p[1], z))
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
