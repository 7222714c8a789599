"""The Drake world: one ``MultibodyPlant`` with N quadrotors, their rotors, motors, drag, wind and the scene.

:func:`make_swarm_diagram` builds one diagram:

* **Plant.** One discrete ``MultibodyPlant`` (SAP contact solver, ``time_step`` 10 ms by default: one step,
  one contact solve, per 100 Hz control period) with one model instance ``drone_i`` per airframe, parsed from
  :func:`swarm.world.sdf.airframe_to_sdf`. SAP's implicit contact is stable at this step for any impact (a
  continuous plant with penalty contact and fixed explicit steps, ``time_step=0``, is as fast in flight and
  kept as an option, but tilted drops from 1-3 m made it diverge); point contact engages once a leg
  penetrates, so an impact sinks by up to one step's travel before it is caught. Free flight is first order
  in the step: 5.8 cm (0.53 %) off an error-controlled RK3 reference after a 2 s, 11 m tumbling manoeuvre at
  10 ms, 2 cm (0.2 %) at 4 ms. A drone at rest with its rotors stopped can be put to sleep
  (:meth:`SwarmDiagram.set_asleep`: its joint locked, its collision geometry out of contact) so a resting
  fleet costs no contact solving; the env's bridge does so (:mod:`swarm.env.physics`).
  :func:`swarm.world.open_loop.simulate_open_loop` uses the same builder with a continuous plant and RK3 at
  1e-9 for reference trajectories. Each drone is a free body (quaternion floating joint) or, with
  ``floating_joint="rpy"``, has a ``RpyFloatingJoint`` to the world (for linearisation; singular at pitch
  +-90 deg).
* **Rotors.** One Drake ``Propeller`` system holding all 4N rotors at the airframes' rotor positions (body
  frame, rotors 1 front, 2 left, 3 back, 4 right). Its command is the rotor speed squared, ``w**2``
  ((rad/s)^2), with ``thrust_ratio = k_f`` (N/(rad/s)^2), so the thrust along body +z is ``k_f w^2``, and
  ``moment_ratio = -spin * k_m`` so the reaction torque about body +z is ``-spin k_m w^2``: a clockwise
  rotor (spin -1, front and back) yaws the body counter-clockwise, giving
  ``tau_z = k_m (w1^2 - w2^2 + w3^2 - w4^2)`` as in :mod:`swarm.world.airframe`.
* **Motors.** A vectorised first-order lag with saturation, :class:`MotorBank`: the commanded speed is clipped
  to ``[min_rotor_speed, max_rotor_speed]`` and held over each ``motor_period_s``; the lag
  ``dw/dt = (u - w) / tau_m`` is solved exactly over the period and the Propeller is fed the exact *mean* of
  ``w**2`` over it, so the rotor impulse per period is exact (no integration error from the motor).
* **Rotor gyroscopics.** Each rotor's angular momentum ``J_r s_i w_i`` along body z (rotor inertia
  ``rotor_inertia_kg_m2``, spin sign ``s_i``, actual speed ``w_i``) turns with the body, which feels
  ``-sum_i s_i J_r w_i (omega x z_B)``: :class:`GyroscopicTorque_`, generalized forces from the plant state and
  the rotor speeds; when the aerodynamics run (drag or wind) :class:`AeroForces` adds it instead, sampled and held
  with the drag (one Python call per sample period, not per plant step).
* **Aerodynamics.** Linear drag ``F_B = -diag(c) R^T (v - v_wind)`` at the centre of mass, body axes per the
  airframe's ``linear_drag_n_s_per_m``, applied as generalized forces; see :class:`AeroForces`. Wind is a steady
  world-frame vector plus per-drone gusts from a first-order Gauss-Markov process (Dryden-like low-pass noise)
  sampled every ``wind.sample_period_s``; drag is evaluated with it at the same period and held (zero-order
  hold; the sample's arithmetic is compiled, :mod:`swarm.world.plant_kernels`, numpy kept as the reference).
  The gust noise of sample ``k`` is a pure function of ``(seed, k)`` (:func:`gust_noise`: blocks of
  1024 samples from ``numpy.random.default_rng([seed, k // 1024])``), so a seed fixes the whole wind
  history regardless of how the simulation is advanced or reset.
* **Scene.** A ground half space at z = 0 and static boxes (buildings, walls) welded to the world, with point
  contact (hydroelastic off). Each drone collides through six proxy shapes (``collision="proxy"``: a
  sphere at each landing-leg tip and two crossed boxes, one along each arm pair, as wide as the propeller
  and spanning the rotor discs, above the legs): it rests on its four legs, and drones and walls stop each
  other. ``collision="components"`` uses the SDF's per-component geometry instead (much slower). The number
  of shapes per drone dominates the cost at 100 drones (one shape instead of six measured 2.5x faster).

Ports of the diagram (``N`` drones, ``nx = 13`` for free bodies, ``12`` with ``floating_joint="rpy"``):

* inputs: ``drone_i.rotor_speed_command`` (4, rad/s) per drone, or one stacked ``rotor_speed_command`` (4N)
  with ``command_ports="stacked"``; with ``actuation="external"`` instead ``generalized_force`` (nv, the
  plant's applied generalized force: the plant alone, its actuation stepped by
  :class:`swarm.world.actuation.FleetActuation`; no ``rotor_speed`` or ``wind_velocity`` outputs then);
* outputs: ``drone_i.state`` (nx) and ``state`` (N*nx, the per-drone blocks one after the other), in the
  plant's layout: free body ``[qw, qx, qy, qz, x, y, z, wx, wy, wz, vx, vy, vz]`` (angular velocity in the
  *world* frame; :func:`unpack_states` converts to body rates and roll-pitch-yaw), rpy joint
  ``[roll, pitch, yaw, x, y, z, wx, wy, wz, vx, vy, vz]``; ``rotor_speed`` (4N, actual rad/s);
  ``wind_velocity`` (3N, m/s, world) when aerodynamics are on; ``query_object`` (SceneGraph, for cameras).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import (
    AddContactMaterial,
    Box,
    HalfSpace,
    ProximityProperties,
    Role,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlant,
    MultibodyPlantConfig,
    Propeller,
    PropellerInfo,
)
from pydrake.multibody.tree import BodyIndex, ModelInstanceIndex, RpyFloatingJoint
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem, LeafSystem_
from pydrake.systems.primitives import Adder, Multiplexer, PassThrough
from pydrake.systems.scalar_conversion import TemplateSystem

from swarm.errors import SwarmInputError
from swarm.world.airframe import GRAVITY_M_S2, Airframe
from swarm.world.rigid_body import rpy_to_rotation
from swarm.world.sdf import airframe_to_sdf

COLLISION_MODES = ("proxy", "components", "none")
#: Default step of the discrete plant (s): the env's 100 Hz control period (one contact solve per period).
DEFAULT_STEP_S = 0.01
#: Default fixed step of the integrator of a continuous plant (``time_step=0``; s), see ``make_simulator``.
CONTINUOUS_STEP_S = 0.004


# ------------------------------------------------------------------------------------------------------
# parameters
# ------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BoxObstacle:
    """A static box (building, wall) welded to the world.

    Attributes:
        center_m: Centre (x, y, z) in the world frame (z up; a building standing on the ground has
            ``z = height / 2``).
        size_m: Edge lengths (x, y, z) before the yaw rotation.
        yaw_rad: Rotation about world z.
        name: Geometry name (unique).
    """

    center_m: tuple[float, float, float]
    size_m: tuple[float, float, float]
    yaw_rad: float = 0.0
    name: str = ""
    color: tuple[float, float, float] = (0.7, 0.7, 0.72)


@dataclass(frozen=True)
class WindParams:
    """Steady wind plus gusts (first-order Gauss-Markov per drone and axis).

    The gust ``g`` of each drone follows ``g[k+1] = phi g[k] + sigma sqrt(1 - phi^2) n[k+1]`` with
    ``phi = exp(-sample_period / time_constant)`` and ``n`` standard normal: a stationary process of standard
    deviation ``sigma`` and autocorrelation ``exp(-|dt| / time_constant)`` (the Dryden model's first-order
    form with ``time_constant = L / V``).

    Attributes:
        steady_m_s: Mean wind (world frame).
        gust_std_m_s: Gust standard deviation per axis (x, y, z).
        gust_time_constant_s: Correlation time of the gusts.
        sample_period_s: Period at which gusts are sampled and drag is evaluated (then held).
    """

    steady_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_time_constant_s: float = 2.0
    sample_period_s: float = 0.01

    def __post_init__(self) -> None:
        if self.gust_time_constant_s <= 0.0:
            raise SwarmInputError("wind.gust_time_constant_s", "must be positive", "give a value > 0 s")
        if self.sample_period_s <= 0.0:
            raise SwarmInputError("wind.sample_period_s", "must be positive", "give a value > 0 s")
        if min(self.gust_std_m_s) < 0.0:
            raise SwarmInputError("wind.gust_std_m_s", "must not be negative", "give values >= 0")

    @property
    def gust_phi(self) -> float:
        """The gusts' per-sample correlation ``phi = exp(-sample_period / time_constant)``."""
        return math.exp(-self.sample_period_s / self.gust_time_constant_s)

    @property
    def gust_innovation_m_s(self) -> np.ndarray:
        """(3,) the standard deviation of a sample's new gust, ``sigma sqrt(1 - phi^2)`` (stationary process)."""
        return np.asarray(self.gust_std_m_s, dtype=float) * math.sqrt(1.0 - self.gust_phi**2)


@dataclass(frozen=True)
class ContactParams:
    """Penalty point contact, tuned to stay stable under fixed explicit steps of a few milliseconds.

    Attributes:
        static_sink_m: How far a drone resting on its four legs sinks into the ground (sets the stiffness
            ``m g / (4 sink)`` per contact point; the ground and buildings are given a stiffness 100 times
            higher, so Drake's series combination is the drone's).
        dissipation_s_per_m: Hunt-Crossley dissipation.
        friction: Coulomb friction of all surfaces.
        stiction_tolerance_m_s: Regularised friction's stiction speed.
    """

    static_sink_m: float = 0.002
    dissipation_s_per_m: float = 3.0
    friction: CoulombFriction = field(default_factory=lambda: CoulombFriction(0.6, 0.5))
    stiction_tolerance_m_s: float = 0.5


@dataclass(frozen=True)
class SwarmDiagram:
    """What :func:`make_swarm_diagram` built.

    Attributes:
        diagram: The diagram (ports named as in the module docstring).
        plant: The MultibodyPlant.
        scene_graph: The SceneGraph.
        airframes: The drones' airframes.
        model_instances: Model instance of ``drone_i``.
        body_indices: Body index of ``drone_i``'s body.
        floating_joint: ``"quaternion"`` or ``"rpy"``.
        state_size: Per-drone state size (13 or 12).
        command_ports: Input port names (one per drone, or one stacked).
        state_ports: Per-drone state output names.
        motor_bank: The motor system (``None`` when motor dynamics are bypassed).
        aero: The drag and wind system (``None`` when off).
    """

    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph
    airframes: tuple[Airframe, ...]
    model_instances: tuple[ModelInstanceIndex, ...]
    body_indices: tuple[BodyIndex, ...]
    floating_joint: str
    state_size: int
    command_ports: tuple[str, ...]
    state_ports: tuple[str, ...]
    motor_bank: LeafSystem | None = None
    aero: LeafSystem | None = None
    hover_rotor_speeds_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: Per drone: its floating joint and its collision geometries with their proximity properties.
    sleep_handles: tuple = ()
    #: Per drone (N,): the body height at which its leg tips touch the ground, and the compliance of its four
    #: leg contacts in parallel (m/N; legs and ground in series): see :meth:`resting_height_m`. NaN without
    #: proxies or ground.
    rest_tip_height_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rest_compliance_m_per_n: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: With ``actuation="external"``: the :class:`swarm.world.actuation.ActuationParams` of the fleet.
    actuation: object | None = None
    #: The contact parameters the plant was built with.
    contact: ContactParams | None = None

    @property
    def num_drones(self) -> int:
        return len(self.airframes)

    def resting_height_m(self, i: int, mass_kg: float) -> float:
        """Drone ``i``'s body height resting level on its four leg proxies on the ground at equilibrium with
        ``mass_kg`` aboard (body plus cargo): its tips' height less the sink ``m g c`` (see
        :func:`leg_contact_compliance_m_per_n`). NaN without leg proxies or ground."""
        return float(self.rest_tip_height_m[i] - mass_kg * GRAVITY_M_S2 * self.rest_compliance_m_per_n[i])

    def plant_context(self, root_context):
        """The plant's context inside ``root_context`` (the root diagram's context)."""
        return self.plant.GetMyMutableContextFromRoot(root_context)

    def set_rotor_speeds(self, root_context, rotor_speed_rad_s: np.ndarray) -> None:
        """Set every rotor's actual (and held commanded) speed, shape (4N,)."""
        if self.motor_bank is None:
            return
        w = np.asarray(rotor_speed_rad_s, dtype=float).reshape(-1)
        self.motor_bank.set_speeds(self.motor_bank.GetMyMutableContextFromRoot(root_context), w)

    def set_drone_state(
        self,
        root_context,
        i: int,
        *,
        position_m=None,
        rpy_rad=None,
        velocity_m_s=None,
        body_rates_rad_s=None,
    ) -> None:
        """Set drone ``i``'s pose and velocity (world-frame velocity, body-frame angular rates)."""
        ctx = self.plant_context(root_context)
        body = self.plant.get_body(self.body_indices[i])
        x_wb = self.plant.EvalBodyPoseInWorld(ctx, body)
        p = x_wb.translation() if position_m is None else np.asarray(position_m, dtype=float)
        rot = x_wb.rotation() if rpy_rad is None else RotationMatrix(RollPitchYaw(np.asarray(rpy_rad, float)))
        v_old = self.plant.EvalBodySpatialVelocityInWorld(ctx, body)
        v = v_old.translational() if velocity_m_s is None else np.asarray(velocity_m_s, dtype=float)
        w_world = (
            v_old.rotational() if body_rates_rad_s is None else rot @ np.asarray(body_rates_rad_s, float)
        )
        if self.floating_joint == "quaternion":
            self.plant.SetFreeBodyPose(ctx, body, RigidTransform(rot, p))
            from pydrake.multibody.math import SpatialVelocity

            self.plant.SetFreeBodySpatialVelocity(ctx, body, SpatialVelocity(w_world, v))
        else:
            joint = self.plant.GetJointByName(f"drone_{i}_floating", self.model_instances[i])
            joint.set_angles(ctx, RollPitchYaw(rot).vector())
            joint.set_translation(ctx, p)
            joint.set_angular_velocity(ctx, w_world)
            joint.set_translational_velocity(ctx, v)

    def is_asleep(self, root_context, i: int) -> bool:
        """Whether drone ``i`` is asleep (see :meth:`set_asleep`)."""
        joint, _ = self.sleep_handles[i]
        return bool(joint.is_locked(self.plant_context(root_context)))

    def set_asleep(self, root_context, i: int, asleep: bool, *, keep_geometry: bool = False) -> None:
        """Put drone ``i`` to sleep (its floating joint locked, its collision geometry out of contact) or wake it.

        A drone at rest on a support with its rotors stopped stays where it is until its rotors spin or
        something touches it; asleep it keeps exactly that pose at zero velocity and costs the contact solver
        nothing (its four leg contacts are the bulk of a resting fleet's step). The caller decides when (see
        :class:`swarm.env.physics.SwarmPhysics`); waking restores the contact geometry, so the next step
        solves the same contact as before it slept. Needs the discrete plant (joint locking is discrete only).

        ``keep_geometry=True`` only locks (or unlocks) the joint and leaves the collision geometry as it is: the
        caller must hold the locked drone clear of every contact (a locked body in contact crashes Drake 1.51's
        SAP solver: a segmentation fault, measured). Taking the geometry out and back costs SceneGraph's
        collision filter work over every other geometry (2.2 ms per wake at 100 drones, against 0.03 ms for the
        joint alone), so a short sleep is cheaper with its geometry kept.
        """
        if self.plant.time_step() <= 0.0:
            raise SwarmInputError("set_asleep", "needs the discrete plant", "build with time_step > 0")
        joint, geometries = self.sleep_handles[i]
        ctx = self.plant_context(root_context)
        if bool(joint.is_locked(ctx)) == bool(asleep):
            return
        if keep_geometry:
            joint.Lock(ctx) if asleep else joint.Unlock(ctx)
            return
        sg_ctx = self.scene_graph.GetMyMutableContextFromRoot(root_context)
        source = self.plant.get_source_id()
        if asleep:
            joint.Lock(ctx)
            for gid, _props in geometries:
                self.scene_graph.RemoveRole(sg_ctx, source, gid, Role.kProximity)
        else:
            joint.Unlock(ctx)
            for gid, props in geometries:
                self.scene_graph.AssignRole(sg_ctx, source, gid, props)

    def states(self, root_context) -> np.ndarray:
        """(N, nx) per-drone states (the ``state`` output port reshaped); any root context containing it."""
        context = self.diagram.GetMyContextFromRoot(root_context)
        port = self.diagram.GetOutputPort("state")
        return port.Eval(context).reshape(self.num_drones, self.state_size)


# ------------------------------------------------------------------------------------------------------
# pure functions
# ------------------------------------------------------------------------------------------------------
def motor_step(
    speed: np.ndarray, command: np.ndarray, period_s: float, time_constant_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Exact solution of ``dw/dt = (u - w) / tau`` over one period with ``u`` held.

    Returns:
        The speed at the end of the period and the mean of ``w**2`` over it:
        ``u^2 + 2 u d (tau/T)(1 - e) + d^2 (tau/2T)(1 - e^2)`` with ``d = w0 - u`` and ``e = exp(-T/tau)``.
    """
    e = np.exp(-period_s / time_constant_s)
    d = speed - command
    end = command + d * e
    r = time_constant_s / period_s
    mean_sq = command**2 + 2.0 * command * d * r * (1.0 - e) + d**2 * 0.5 * r * (1.0 - e * e)
    return end, mean_sq


def motor_period_coefficients(time_constant_s: np.ndarray, period_s: float) -> tuple[np.ndarray, ...]:
    """``(e, a1, a2)`` of the exact motor period (:func:`swarm.world.plant_kernels.motor_update`): the decay
    ``e = exp(-h / tau)`` and the mean-square terms ``a1 = 2 r (1 - e)``, ``a2 = r (1 - e^2) / 2`` with
    ``r = tau / h``, so the mean of ``w^2`` over the period is ``u (u + a1 d) + a2 d^2`` (``d = w - u``)."""
    tau = np.asarray(time_constant_s, dtype=float)
    e = np.exp(-period_s / tau)
    r = tau / period_s
    return e, 2.0 * r * (1.0 - e), 0.5 * r * (1.0 - e * e)


def _quaternion_tensor() -> np.ndarray:
    """(9, 16) matrix T with ``vec(R) = T @ vec(q q^T)`` for a unit quaternion q = (w, x, y, z)."""
    t = np.zeros((3, 3, 4, 4))
    w, x, y, z = range(4)

    def put(i, j, terms):
        for coef, a, b in terms:
            t[i, j, a, b] += coef

    # R = (w^2 + x^2 - y^2 - z^2 ...) written with squares so that no "1 -" term is needed.
    put(0, 0, [(1, w, w), (1, x, x), (-1, y, y), (-1, z, z)])
    put(1, 1, [(1, w, w), (-1, x, x), (1, y, y), (-1, z, z)])
    put(2, 2, [(1, w, w), (-1, x, x), (-1, y, y), (1, z, z)])
    put(0, 1, [(2, x, y), (-2, w, z)])
    put(0, 2, [(2, x, z), (2, w, y)])
    put(1, 0, [(2, x, y), (2, w, z)])
    put(1, 2, [(2, y, z), (-2, w, x)])
    put(2, 0, [(2, x, z), (-2, w, y)])
    put(2, 1, [(2, y, z), (2, w, x)])
    return t.reshape(9, 16)


_QUAT_TENSOR_T = _quaternion_tensor().T.copy()


def quaternion_to_rotation(quat_wxyz: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices (body to world) from (N, 4) quaternions (w, x, y, z), normalised here."""
    q = np.asarray(quat_wxyz, dtype=float).reshape(-1, 4)
    outer = (q[:, :, None] * q[:, None, :]).reshape(-1, 16)
    norm2 = outer[:, ::5].sum(axis=1)
    return (outer @ _QUAT_TENSOR_T / norm2[:, None]).reshape(-1, 3, 3)


def rotation_to_rpy(rot: np.ndarray) -> np.ndarray:
    """(N, 3) ZYX roll-pitch-yaw of (N, 3, 3) rotation matrices."""
    rot = np.asarray(rot, dtype=float)
    roll = np.arctan2(rot[..., 2, 1], rot[..., 2, 2])
    pitch = np.arcsin(np.clip(-rot[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(rot[..., 1, 0], rot[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


@dataclass(frozen=True)
class DroneKinematics:
    """Per-drone kinematics unpacked from states: arrays with a leading drone axis."""

    position_m: np.ndarray  # (N, 3)
    rotation: np.ndarray  # (N, 3, 3) body to world
    rpy_rad: np.ndarray  # (N, 3)
    velocity_m_s: np.ndarray  # (N, 3) world
    angular_velocity_world_rad_s: np.ndarray  # (N, 3)
    body_rates_rad_s: np.ndarray  # (N, 3) body frame


def unpack_states(states: np.ndarray, floating_joint: str = "quaternion") -> DroneKinematics:
    """Convert (N, nx) plant-layout states (``state`` port reshaped) to positions, attitudes and rates."""
    x = np.atleast_2d(np.asarray(states, dtype=float))
    if floating_joint == "quaternion":
        rot = quaternion_to_rotation(x[:, 0:4])
        pos, w_world, vel = x[:, 4:7], x[:, 7:10], x[:, 10:13]
        rpy = rotation_to_rpy(rot)
    else:
        rpy = x[:, 0:3]
        rot = rpy_to_rotation(rpy)
        pos, w_world, vel = x[:, 3:6], x[:, 6:9], x[:, 9:12]
    body_rates = np.einsum("nji,nj->ni", rot, w_world)
    return DroneKinematics(pos, rot, rpy, vel, w_world, body_rates)


def drag_forces(
    rotation: np.ndarray,
    velocity_m_s: np.ndarray,
    wind_m_s: np.ndarray,
    drag_n_s_per_m: np.ndarray,
    com_body_m: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Linear drag on N bodies: world force at the centre of mass, and its moment about the body origin.

    ``F_W = -R diag(c) R^T (v - v_wind)`` (``c`` per body axis), moment ``(R p_com) x F_W``.
    """
    v_rel_body = np.einsum("nji,nj->ni", rotation, velocity_m_s - wind_m_s)
    force = -np.einsum("nij,nj->ni", rotation, drag_n_s_per_m * v_rel_body)
    moment = _cross(np.einsum("nij,nj->ni", rotation, com_body_m), force)
    return force, moment


#: Gust noise is drawn in blocks of this many samples (one generator per block).
GUST_BLOCK = 1024


def gust_noise(seed: int, k: int, n_drones: int, _cache: dict | None = None) -> np.ndarray:
    """Standard normal (N, 3) for gust sample ``k``: a pure function of ``seed``, ``k`` and ``n_drones``.

    Samples come in blocks of :data:`GUST_BLOCK` from ``numpy.random.default_rng([seed, k // GUST_BLOCK])``
    (``_cache`` keeps the current block so a simulation draws one generator per block).
    """
    block = int(k) // GUST_BLOCK
    if _cache is not None and _cache.get("key") == (seed, block, n_drones):
        values = _cache["values"]
    else:
        values = np.random.default_rng([int(seed), block]).standard_normal((GUST_BLOCK, n_drones, 3))
        if _cache is not None:
            _cache.update(key=(seed, block, n_drones), values=values)
    return values[int(k) % GUST_BLOCK]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty_like(b)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


# ------------------------------------------------------------------------------------------------------
# systems
# ------------------------------------------------------------------------------------------------------
class MotorBank(LeafSystem):
    """First-order motors with saturation for 4N rotors, solved exactly per period (see :func:`motor_step`).

    Input ``rotor_speed_command`` (4N, rad/s). Outputs (C++ state ports, no Python per evaluation):
    ``rotor_speed`` (4N, rad/s, at the latest update, at most one period old) and ``mean_square_speed`` (4N, (rad/s)^2, the mean of
    ``w**2`` over the current period; the Propeller command). ``compiled``: the period's arithmetic in one
    compiled pass (:func:`swarm.world.plant_kernels.motor_update`), else numpy (the reference).
    """

    def __init__(
        self,
        airframes: Sequence[Airframe],
        period_s: float,
        initial_speed_rad_s: np.ndarray,
        compiled: bool = True,
    ):
        super().__init__()
        n = 4 * len(airframes)
        self._kernel = None
        if compiled:  # numba loads here, not when this module is imported
            from swarm.world.plant_kernels import motor_update

            self._kernel = motor_update
        self._period = float(period_s)
        self._tau = np.repeat([a.propulsion.motor_time_constant_s for a in airframes], 4)
        self._lo = np.repeat([a.propulsion.min_rotor_speed_rad_s for a in airframes], 4)
        self._hi = np.repeat([a.propulsion.max_rotor_speed_rad_s for a in airframes], 4)
        w0 = np.asarray(initial_speed_rad_s, dtype=float)
        self._e, self._a1, self._a2 = motor_period_coefficients(self._tau, self._period)
        self._cmd = self.DeclareVectorInputPort("rotor_speed_command", n)
        self._speed = self.DeclareDiscreteState(w0)
        self._held = self.DeclareDiscreteState(w0)
        self._mean_sq = self.DeclareDiscreteState(w0**2)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)
        self.DeclareStateOutputPort("rotor_speed", self._speed)
        self.DeclareStateOutputPort("mean_square_speed", self._mean_sq)

    def _update(self, context, discrete_state) -> None:
        # ``discrete_state`` arrives holding the current values; update it in place.
        speed = discrete_state.get_mutable_value(self._speed)
        held = discrete_state.get_mutable_value(self._held)
        if self._kernel is not None:
            self._kernel(speed, held, self._cmd.Eval(context), self._lo, self._hi, self._e, self._a1, self._a2,
                         discrete_state.get_mutable_value(self._mean_sq))  # fmt: skip
            return
        # Speed now: the previous period's held command applied to the previous speed (motor_step, inlined).
        speed[:] = held + (speed - held) * self._e
        command = np.clip(self._cmd.Eval(context), self._lo, self._hi)
        d = speed - command
        held[:] = command
        discrete_state.get_mutable_value(self._mean_sq)[:] = (
            command * (command + self._a1 * d) + self._a2 * d * d
        )

    @property
    def period_s(self) -> float:
        return self._period

    def set_speeds(self, context, speed: np.ndarray) -> None:
        """Set actual and held speeds (no transient)."""
        context.get_mutable_discrete_state(self._speed).set_value(speed)
        context.get_mutable_discrete_state(self._held).set_value(speed)
        context.get_mutable_discrete_state(self._mean_sq).set_value(speed**2)


@TemplateSystem.define("Square_")
def Square_(T):  # noqa: N802 (Drake's template naming)
    """Elementwise square ``y = u**2`` (rotor speed to Propeller command when motor dynamics are bypassed).

    Scalar-convertible (double, AutoDiffXd, Expression), so a diagram built with ``motor_dynamics=False``,
    no drag and no wind can be linearised with ``pydrake.systems.primitives.Linearize``.
    """

    class Impl(LeafSystem_[T]):
        def _construct(self, size: int, converter=None) -> None:
            LeafSystem_[T].__init__(self, converter)
            self._size = size
            self._u = self.DeclareVectorInputPort("u", size)
            self.DeclareVectorOutputPort("y", size, self._calc)

        def _construct_copy(self, other, converter=None) -> None:
            Impl._construct(self, other._size, converter=converter)

        def _calc(self, context, output) -> None:
            u = self._u.Eval(context)
            with np.errstate(invalid="ignore"):  # Drake probes the output with NaN inputs while building
                output.SetFromVector(u * u)

    return Impl


Square = Square_[None]


@TemplateSystem.define("GyroscopicTorque_")
def GyroscopicTorque_(T):  # noqa: N802 (Drake's template naming)
    """The rotors' gyroscopic torque on every drone, as generalized forces of the floating joints.

    Rotor ``i`` of a drone holds the angular momentum ``J_r s_i w_i`` along body z (``s_i`` +1
    counter-clockwise seen from above); turning it with the body at ``omega`` costs the body
    ``-sum_i s_i J_r w_i (omega x z_B)`` (world axes; in body axes ``-sum_i s_i J_r w_i (Omega x e_z)``, as
    :func:`swarm.world.rigid_body.rotor_gyroscopic_torque`). Inputs ``state`` (the plant's state) and
    ``rotor_speed`` (4N, rad/s); output ``generalized_force`` (nv, on each joint's angular-velocity rows).
    Scalar-convertible (double, AutoDiffXd, Expression), so a diagram holding it can still be linearised.
    """

    class Impl(LeafSystem_[T]):
        def _construct(self, nq, nv, q_starts, v_starts, floating_joint, weights, converter=None) -> None:
            LeafSystem_[T].__init__(self, converter)
            weights = np.asarray(weights, dtype=float)
            self._args = (nq, nv, tuple(q_starts), tuple(v_starts), floating_joint, weights)
            n = len(q_starts)
            self._n, self._nq, self._quat = n, nq, floating_joint == "quaternion"
            self._weights = weights.reshape(n, 4)  # J_r s_i per rotor
            self._q_rows = np.asarray(q_starts)[:, None] + np.arange(4 if self._quat else 3)
            self._w_rows = nq + np.asarray(v_starts)[:, None] + np.arange(3)
            self._out_rows = (np.asarray(v_starts)[:, None] + np.arange(3)).reshape(-1)
            self._state = self.DeclareVectorInputPort("state", nq + nv)
            self._speed = self.DeclareVectorInputPort("rotor_speed", 4 * n)
            self.DeclareVectorOutputPort("generalized_force", nv, self._calc)

        def _construct_copy(self, other, converter=None) -> None:
            Impl._construct(self, *other._args, converter=converter)

        def _calc(self, context, output) -> None:
            with np.errstate(invalid="ignore"):  # Drake probes the output with NaN inputs while building
                output.SetFromVector(self._torque(context))

        def _torque(self, context) -> np.ndarray:
            x = self._state.Eval(context)
            big_w = (self._weights * self._speed.Eval(context).reshape(self._n, 4)).sum(axis=1)
            q = x[self._q_rows]
            if self._quat:  # third column of the rotation of the (normalised) quaternion
                qw, qx, qy, qz = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
                norm2 = qw * qw + qx * qx + qy * qy + qz * qz
                z_b = (
                    np.stack(
                        [
                            2 * (qx * qz + qw * qy),
                            2 * (qy * qz - qw * qx),
                            qw * qw - qx * qx - qy * qy + qz * qz,
                        ],
                        axis=1,
                    )
                    / norm2[:, None]
                )
            else:
                cr, sr, cp, sp = np.cos(q[:, 0]), np.sin(q[:, 0]), np.cos(q[:, 1]), np.sin(q[:, 1])
                cy, sy = np.cos(q[:, 2]), np.sin(q[:, 2])
                z_b = np.stack([cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr], axis=1)
            om = x[self._w_rows]
            torque = -big_w[:, None] * np.stack(
                [
                    om[:, 1] * z_b[:, 2] - om[:, 2] * z_b[:, 1],
                    om[:, 2] * z_b[:, 0] - om[:, 0] * z_b[:, 2],
                    om[:, 0] * z_b[:, 1] - om[:, 1] * z_b[:, 0],
                ],
                axis=1,
            )
            gen = 0.0 * x[self._nq :]
            gen[self._out_rows] = torque.reshape(-1)
            return gen

    return Impl


GyroscopicTorque = GyroscopicTorque_[None]


class AeroForces(LeafSystem):
    """Wind (steady plus Gauss-Markov gusts) and linear drag for all drones, sampled and held.

    Input ``state`` (the plant's full state). Outputs: ``generalized_force`` (nv; to the plant's applied
    generalized force input) and ``wind_velocity`` (3N, world). Both are state output ports: Python runs
    once per sample period only. With ``rotor_weights`` (4N, ``J_r s_i`` per rotor) it also has the input
    ``rotor_speed`` (4N, rad/s) and adds the rotors' gyroscopic torque (:class:`GyroscopicTorque_`), sampled
    and held with the drag.
    """

    def __init__(
        self,
        plant: MultibodyPlant,
        airframes: Sequence[Airframe],
        q_starts: Sequence[int],
        v_starts: Sequence[int],
        floating_joint: str,
        wind: WindParams,
        seed: int,
        drag: bool,
        rotor_weights: np.ndarray | None = None,
        backend: str = "compiled",
    ):
        super().__init__()
        if backend not in ("compiled", "numpy"):
            raise SwarmInputError("backend", f"unknown {backend!r}", "use 'compiled' or 'numpy'")
        n = len(airframes)
        # The compiled kernel (swarm.world.plant_kernels.aero_update) serves free bodies; numpy is the reference.
        self.backend = backend if floating_joint == "quaternion" else "numpy"
        self._n = n
        self._nq, self._nv = plant.num_positions(), plant.num_velocities()
        self._q0 = np.asarray(q_starts, dtype=int)
        self._v0 = np.asarray(v_starts, dtype=int)
        self._joint = floating_joint
        self._wind = wind
        self._seed = int(seed)
        self._phi = wind.gust_phi
        self._sigma = np.asarray(wind.gust_std_m_s, dtype=float)
        self._steady = np.asarray(wind.steady_m_s, dtype=float)
        c = np.array([a.linear_drag_n_s_per_m for a in airframes], dtype=float)
        self._drag = c if drag else np.zeros_like(c)
        self._com = np.array([a.mass_properties.com for a in airframes], dtype=float)
        self._state = self.DeclareVectorInputPort("state", self._nq + self._nv)
        self._rotor_weights = None
        if rotor_weights is not None:
            self._rotor_weights = np.asarray(rotor_weights, dtype=float).reshape(n, 4)
            self._rotor = self.DeclareVectorInputPort("rotor_speed", 4 * n)
        self._noise_cache: dict = {}
        self._q_rows = self._q0[:, None] + np.arange(4 if floating_joint == "quaternion" else 3)
        self._v_rows = self._v0[:, None] + np.arange(3, 6)
        self._gust_gain = np.tile(wind.gust_innovation_m_s, n)
        self._steady_flat = np.tile(self._steady, n)
        self._rows_w = (self._v0[:, None] + np.arange(3)).reshape(-1)
        self._rows_v = (self._v0[:, None] + np.arange(3, 6)).reshape(-1)
        gust0 = self._sigma * gust_noise(self._seed, 0, n)
        self._wind_idx = self.DeclareDiscreteState((self._steady + gust0).reshape(-1))
        self._gust_idx = self.DeclareDiscreteState(gust0.reshape(-1))
        self._force_idx = self.DeclareDiscreteState(np.zeros(self._nv))
        self._q_starts = np.ascontiguousarray(self._q0, dtype=np.int64)
        self._v_starts = np.ascontiguousarray(self._v0, dtype=np.int64)
        self._rotor_w = np.zeros((0, 4)) if self._rotor_weights is None else self._rotor_weights.copy()
        self._no_speed = np.zeros(0)
        self._kernel = None
        if self.backend == "compiled":  # numba loads here, not when this module is imported
            from swarm.world.plant_kernels import aero_update

            self._kernel = aero_update
        self.DeclarePeriodicDiscreteUpdateEvent(wind.sample_period_s, 0.0, self._update)
        self.DeclareStateOutputPort("generalized_force", self._force_idx)
        self.DeclareStateOutputPort("wind_velocity", self._wind_idx)

    def reseed(self, context, seed: int) -> None:
        """Restart the gust process from ``seed`` (its state in ``context`` is set to sample 0)."""
        self._seed = int(seed)
        gust0 = self._sigma * gust_noise(self._seed, 0, self._n)
        context.get_mutable_discrete_state(self._gust_idx).set_value(gust0.reshape(-1))
        context.get_mutable_discrete_state(self._wind_idx).set_value((self._steady + gust0).reshape(-1))
        context.get_mutable_discrete_state(self._force_idx).set_value(np.zeros(self._nv))

    def _kinematics(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q, v = x[: self._nq], x[self._nq :]
        if self._joint == "quaternion":
            rot = quaternion_to_rotation(q[self._q_rows])
        else:
            rot = rpy_to_rotation(q[self._q_rows])
        vel = v[self._v_rows]
        return rot, vel

    def _update(self, context, discrete_state) -> None:
        k = int(round(context.get_time() / self._wind.sample_period_s)) + 1
        gust = discrete_state.get_mutable_value(self._gust_idx)
        noise = gust_noise(self._seed, k, self._n, self._noise_cache).reshape(-1)
        if self._kernel is not None:
            speed = self._no_speed if self._rotor_weights is None else self._rotor.Eval(context)
            self._kernel(
                self._state.Eval(context), self._nq, self._q_starts, self._v_starts, self._phi, gust,
                self._gust_gain, noise, self._steady, discrete_state.get_mutable_value(self._wind_idx),
                self._drag, self._com, self._rotor_w, speed, discrete_state.get_mutable_value(self._force_idx),
            )  # fmt: skip
            return
        gust[:] = self._phi * gust + self._gust_gain * noise
        wind = discrete_state.get_mutable_value(self._wind_idx)
        wind[:] = self._steady_flat + gust
        x = self._state.Eval(context)
        rot, vel = self._kinematics(x)
        force, moment = drag_forces(rot, vel, wind.reshape(self._n, 3), self._drag, self._com)
        if self._rotor_weights is not None:  # -J_r W (omega x z_B), world axes
            big_w = (self._rotor_weights * self._rotor.Eval(context).reshape(self._n, 4)).sum(axis=1)
            omega = x[self._nq + self._v0[:, None] + np.arange(3)]
            moment = moment - big_w[:, None] * _cross(omega, np.ascontiguousarray(rot[:, :, 2]))
        gen = discrete_state.get_mutable_value(self._force_idx)
        gen[self._rows_w] = moment.reshape(-1)
        gen[self._rows_v] = force.reshape(-1)


# ------------------------------------------------------------------------------------------------------
# the factory
# ------------------------------------------------------------------------------------------------------
def _pose(value) -> RigidTransform:
    if isinstance(value, RigidTransform):
        return value
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.size == 3:
        return RigidTransform(v)
    if v.size == 4:
        return RigidTransform(RollPitchYaw(0.0, 0.0, v[3]), v[:3])
    if v.size == 6:
        return RigidTransform(RollPitchYaw(v[3:6]), v[:3])
    raise SwarmInputError(
        "start_poses", f"a pose needs 3, 4 or 6 numbers, got {v.size}", "give (x, y, z, yaw)"
    )


def _contact_properties(stiffness_n_per_m: float, dissipation_s_per_m: float, friction: CoulombFriction):
    props = ProximityProperties()
    AddContactMaterial(dissipation_s_per_m, stiffness_n_per_m, friction, props)
    return props


def _add_cameras(builder, plant, scene_graph, bodies, camera) -> None:
    """One forward ``RgbdSensor`` per drone (see :func:`swarm.world.camera.add_camera`); exports ``drone_i.camera_rgb``."""
    from swarm.world.camera import add_camera

    for i, body in enumerate(bodies):
        sensor = add_camera(
            builder, scene_graph, plant.GetBodyFrameIdOrThrow(body.index()), camera, name=f"camera_{i}"
        )
        builder.ExportOutput(sensor.color_image_output_port(), f"drone_{i}.camera_rgb")


def lowest_point_m(airframe: Airframe) -> float:
    """Lowest body-frame z of the drawn components (the landing legs' tips), at most 0."""
    half_height = {"box": lambda s: s[2] / 2, "cylinder": lambda s: s[1] / 2, "sphere": lambda s: s[0]}
    bottom = 0.0
    for comp in airframe.components:
        if comp.visual:
            for pos in comp.positions_m:
                bottom = min(bottom, pos[2] - half_height[comp.shape](comp.size_m))
    return bottom


def leg_contact_compliance_m_per_n(
    airframe: Airframe, contact: ContactParams, ground_stiffness_n_per_m: float
) -> float:
    """Compliance (m/N) of ``airframe``'s four leg proxies standing level on the ground.

    Each leg's point contact has stiffness ``k_leg = m0 g / (4 static_sink)`` (``m0`` the airframe's own mass,
    :func:`_register_proxy_collision`) in series with the ground's ``k_g`` (Drake combines point-contact
    stiffnesses as ``k_leg k_g / (k_leg + k_g)``); four in parallel. A weight ``W`` sinks the legs by
    ``W`` times this below their tips' height: the empty airframe by ``static_sink (1 + k_leg / k_g)``.
    """
    k_leg = airframe.mass_kg * GRAVITY_M_S2 / (4.0 * contact.static_sink_m)
    return (1.0 / k_leg + 1.0 / ground_stiffness_n_per_m) / 4.0


def proxy_bounding_radius_m(airframe: Airframe) -> float:
    """Radius of the sphere about the body origin that holds every proxy shape of ``airframe`` (see
    :func:`_register_proxy_collision`: the leg spheres and the crossed arm boxes)."""
    half_span = airframe.arm_length_m + 0.5 * airframe.propulsion.prop_diameter_m
    half_width = 0.5 * airframe.propulsion.prop_diameter_m
    z_extent = max(-lowest_point_m(airframe), max(airframe.rotor_height_m, 0.0) + 0.01)
    legs = max(float(np.hypot(p[0], p[1])) for p in airframe.rotor_positions_m) + 0.006
    return float(np.sqrt(max(half_span**2 + half_width**2, legs**2) + z_extent**2))


def _register_proxy_collision(
    plant: MultibodyPlant, body, airframe: Airframe, contact: ContactParams
) -> None:
    """Four leg-tip spheres and two crossed boxes above them (six shapes: fast; rests on four points)."""
    rotors = airframe.rotor_positions_m
    bottom = lowest_point_m(airframe)
    leg_r = 0.006
    # Stiffness per contact point such that the weight on four points sinks by `static_sink_m`.
    k = airframe.mass_kg * GRAVITY_M_S2 / (4.0 * contact.static_sink_m)
    props = _contact_properties(k, contact.dissipation_s_per_m, contact.friction)
    for i, p in enumerate(rotors):
        plant.RegisterCollisionGeometry(
            body, RigidTransform([p[0], p[1], bottom + leg_r]), Sphere(leg_r), f"leg_{i + 1}", props
        )
    # Two crossed boxes cover the arms and the rotor discs (square ends of the propeller diameter) and the
    # hub, from just above the leg tips to just above the propeller plane.
    span = 2.0 * airframe.arm_length_m + airframe.propulsion.prop_diameter_m
    z_lo = bottom + 2.0 * leg_r + 0.004
    z_hi = max(airframe.rotor_height_m, 0.0) + 0.01
    width = airframe.propulsion.prop_diameter_m
    centre = RigidTransform([0.0, 0.0, 0.5 * (z_lo + z_hi)])
    plant.RegisterCollisionGeometry(body, centre, Box(span, width, z_hi - z_lo), "cross_x", props)
    plant.RegisterCollisionGeometry(body, centre, Box(width, span, z_hi - z_lo), "cross_y", props)


def make_swarm_diagram(
    airframes: Sequence[Airframe],
    start_poses: Sequence,
    *,
    buildings: Sequence[BoxObstacle | tuple] = (),
    wind: WindParams | None = None,
    seed: int = 0,
    floating_joint: str = "quaternion",
    ground: bool = True,
    drag: bool = True,
    motor_dynamics: bool = True,
    motor_period_s: float | None = None,
    command_ports: str = "per_drone",
    collision: str = "proxy",
    visual: bool = False,
    camera=None,
    time_step: float = DEFAULT_STEP_S,
    contact: ContactParams | None = None,
    aero_backend: str = "compiled",
    actuation: str = "systems",
) -> SwarmDiagram:
    """Build the swarm's Drake diagram (see the module docstring for the model and the ports).

    Args:
        airframes: One airframe per drone.
        start_poses: One pose per drone: (x, y, z), (x, y, z, yaw), (x, y, z, roll, pitch, yaw) or a
            RigidTransform.
        buildings: Static boxes: :class:`BoxObstacle` or ``(center_m, size_m, yaw_rad)`` tuples.
        wind: Wind parameters; ``None`` for still air.
        seed: Seeds the gusts (the only randomness in the world).
        floating_joint: ``"quaternion"`` (free bodies) or ``"rpy"`` (``RpyFloatingJoint``, for linearisation).
        ground: Add the ground half space at z = 0.
        drag: Apply the airframes' linear drag (relative to the wind).
        motor_dynamics: ``False`` bypasses the motors: the commanded speeds act at once (open-loop checks).
        motor_period_s: Period of the exact motor solution (the command is sampled at this rate); default
            ``time_step`` (or 4 ms for a continuous plant).
        command_ports: ``"per_drone"`` (``drone_i.rotor_speed_command``) or ``"stacked"``
            (``rotor_speed_command``, 4N).
        aero_backend: ``"compiled"`` (:mod:`swarm.world.plant_kernels`: :func:`~swarm.world.plant_kernels.
            aero_update` for free bodies, :func:`~swarm.world.plant_kernels.motor_update`) or ``"numpy"`` (the
            reference they are held equal to) for :class:`AeroForces` and :class:`MotorBank`.
        collision: ``"proxy"`` (four leg-tip spheres and two crossed arm boxes, point contact),
            ``"components"`` (the SDF's per-component geometry; slow) or ``"none"``.
        visual: Register the SDF's visual geometry (for Meshcat and cameras; costs speed).
        camera: A :class:`swarm.world.camera.CameraConfig` to mount one forward ``RgbdSensor`` per drone
            (``RenderEngineVtk``; output ``drone_i.camera_rgb``); needs ``visual=True`` to see the drones.
        time_step: Step of the discrete SAP plant (default 10 ms); 0 for a continuous plant (penalty contact,
            needs an integrator: see :func:`make_simulator`).
        contact: Contact parameters (defaults: :class:`ContactParams`).
        actuation: ``"systems"`` (the motor bank, ``Propeller`` and aerodynamics as systems of the diagram)
            or ``"external"``: the plant alone, with the input ``generalized_force`` (nv) that
            :class:`swarm.world.actuation.FleetActuation` fills before each step with the same actuation
            (``SwarmDiagram.actuation`` holds its parameters; see :mod:`swarm.world.actuation` for what it
            needs).

    Returns:
        The :class:`SwarmDiagram`.
    """
    airframes = tuple(airframes)
    n = len(airframes)
    if n == 0:
        raise SwarmInputError("airframes", "no drones", "give at least one airframe")
    if len(start_poses) != n:
        raise SwarmInputError(
            "start_poses", f"{len(start_poses)} poses for {n} drones", "give one pose per drone"
        )
    if floating_joint not in ("quaternion", "rpy"):
        raise SwarmInputError("floating_joint", f"unknown {floating_joint!r}", "use 'quaternion' or 'rpy'")
    if command_ports not in ("per_drone", "stacked"):
        raise SwarmInputError("command_ports", f"unknown {command_ports!r}", "use 'per_drone' or 'stacked'")
    if actuation not in ("systems", "external"):
        raise SwarmInputError("actuation", f"unknown {actuation!r}", "use 'systems' or 'external'")
    if actuation == "external" and (floating_joint != "quaternion" or not motor_dynamics):
        raise SwarmInputError(
            "actuation", "'external' needs free bodies with motor dynamics",
            "use floating_joint='quaternion' and motor_dynamics=True, or actuation='systems'",
        )  # fmt: skip
    if collision not in COLLISION_MODES:
        raise SwarmInputError(
            "collision", f"unknown {collision!r}", f"use one of {', '.join(COLLISION_MODES)}"
        )

    contact = contact or ContactParams()
    if time_step < 0:
        raise SwarmInputError("time_step", "must not be negative", "give 0 (continuous) or a step in seconds")
    if motor_period_s is None:
        motor_period_s = time_step if time_step > 0 else CONTINUOUS_STEP_S
    builder = DiagramBuilder()
    config = MultibodyPlantConfig(
        time_step=time_step,
        contact_model="point",
        stiction_tolerance=contact.stiction_tolerance_m_s,
        discrete_contact_approximation="sap" if time_step > 0 else "",
        # With the actuation outside, nothing reads the plant's sampled outputs (contact results, reaction
        # forces): computed on demand instead, a step costs 8 % less (10 drones flying).
        use_sampled_output_ports=actuation != "external",
    )
    plant, scene_graph = AddMultibodyPlant(config, builder)
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -GRAVITY_M_S2])
    parser = Parser(plant)
    instances, bodies = [], []
    sdf_cache: dict[int, str] = {}
    for i, airframe in enumerate(airframes):
        key = id(airframe)
        if key not in sdf_cache:
            sdf_cache[key] = airframe_to_sdf(
                airframe, model_name="__drone__", collision=collision == "components", visual=visual
            )
        (instance,) = parser.AddModelsFromString(sdf_cache[key].replace("__drone__", f"drone_{i}", 1), "sdf")
        body = plant.GetBodyByName("body", instance)
        if collision == "proxy":
            _register_proxy_collision(plant, body, airframe, contact)
        pose = _pose(start_poses[i])
        if floating_joint == "rpy":
            joint = plant.AddJoint(
                RpyFloatingJoint(f"drone_{i}_floating", plant.world_frame(), body.body_frame())
            )
            joint.set_default_angles(RollPitchYaw(pose.rotation()).vector())
            joint.set_default_translation(pose.translation())
        else:
            plant.SetDefaultFloatingBaseBodyPose(body, pose)
        instances.append(instance)
        bodies.append(body)
    ground_k = 100.0 * max(a.mass_kg for a in airframes) * GRAVITY_M_S2 / contact.static_sink_m
    hard = _contact_properties(ground_k, contact.dissipation_s_per_m, contact.friction)
    legs = ground and collision == "proxy"
    rest_tip = np.array([-lowest_point_m(a) if legs else np.nan for a in airframes])
    rest_c = np.array(
        [leg_contact_compliance_m_per_n(a, contact, ground_k) if legs else np.nan for a in airframes]
    )
    if ground:
        plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform(), HalfSpace(), "ground", hard)
        if visual:
            plant.RegisterVisualGeometry(
                plant.world_body(),
                RigidTransform([0, 0, -0.05]),
                Box(200, 200, 0.1),
                "ground",
                [0.55, 0.6, 0.5, 1],
            )
    for k, b in enumerate(buildings):
        if not isinstance(b, BoxObstacle):
            b = BoxObstacle(tuple(b[0]), tuple(b[1]), float(b[2]) if len(b) > 2 else 0.0)
        size = np.asarray(b.size_m, dtype=float)
        if np.any(size <= 0):
            raise SwarmInputError(
                f"buildings[{k}].size_m", "sizes must be positive", "give positive edge lengths"
            )
        x_wb = RigidTransform(RollPitchYaw(0, 0, b.yaw_rad), np.asarray(b.center_m, dtype=float))
        name = b.name or f"building_{k}"
        plant.RegisterCollisionGeometry(plant.world_body(), x_wb, Box(*size), name, hard)
        if visual:
            plant.RegisterVisualGeometry(plant.world_body(), x_wb, Box(*size), name, [*b.color, 1.0])
    plant.Finalize()

    if floating_joint == "quaternion":
        q_starts = [b.floating_positions_start() for b in bodies]
        v_starts = [b.floating_velocities_start_in_v() for b in bodies]
    else:
        joints = [plant.GetJointByName(f"drone_{i}_floating", instances[i]) for i in range(n)]
        q_starts = [j.position_start() for j in joints]
        v_starts = [j.velocity_start() for j in joints]

    hover_of: dict[int, np.ndarray] = {}
    for a in airframes:  # mass properties are recomputed on every access: once per distinct airframe
        if id(a) not in hover_of:
            hover_of[id(a)] = a.hover_rotor_speeds_rad_s()
    hover = np.concatenate([hover_of[id(a)] for a in airframes])
    motor_bank = aero = params = None
    cmd_names: tuple[str, ...] = ()
    if actuation == "external":
        from swarm.world.actuation import actuation_params

        params = actuation_params(
            airframes, nq=plant.num_positions(), nv=plant.num_velocities(), q_starts=q_starts,
            v_starts=v_starts, time_step_s=time_step, wind=wind, drag=drag, motor_period_s=motor_period_s,
        )  # fmt: skip
        builder.ExportInput(plant.get_applied_generalized_force_input_port(), "generalized_force")
    else:
        # Rotors: one Propeller system for all 4N rotors, command = w^2.
        infos = []
        for airframe, body in zip(airframes, bodies, strict=True):
            kf, km = airframe.propulsion.thrust_coefficient, airframe.propulsion.drag_torque_coefficient
            for pos, spin in zip(airframe.rotor_positions_m, airframe.spin_directions, strict=True):
                infos.append(PropellerInfo(body.index(), RigidTransform(pos), kf, -float(spin) * km))
        propeller = builder.AddNamedSystem("propellers", Propeller(infos))
        builder.Connect(plant.get_body_poses_output_port(), propeller.get_body_poses_input_port())
        builder.Connect(
            propeller.get_spatial_forces_output_port(), plant.get_applied_spatial_force_input_port()
        )

        if motor_dynamics:
            motor_bank = builder.AddNamedSystem(
                "motors", MotorBank(airframes, motor_period_s, hover, compiled=aero_backend == "compiled")
            )
            builder.Connect(motor_bank.GetOutputPort("mean_square_speed"), propeller.get_command_input_port())
            command_sink = motor_bank.get_input_port(0)
            builder.ExportOutput(motor_bank.GetOutputPort("rotor_speed"), "rotor_speed")
            rotor_speed = motor_bank.GetOutputPort("rotor_speed")
        else:
            square = builder.AddNamedSystem("rotor_square", Square(4 * n))
            builder.Connect(square.get_output_port(0), propeller.get_command_input_port())
            through = builder.AddNamedSystem("rotor_speed", PassThrough(4 * n))
            builder.Connect(through.get_output_port(), square.get_input_port(0))
            command_sink = through.get_input_port()
            rotor_speed = through.get_output_port()

        if command_ports == "stacked":
            builder.ExportInput(command_sink, "rotor_speed_command")
            cmd_names = ("rotor_speed_command",)
        else:
            mux = builder.AddNamedSystem("command_mux", Multiplexer([4] * n))
            builder.Connect(mux.get_output_port(0), command_sink)
            cmd_names = tuple(f"drone_{i}.rotor_speed_command" for i in range(n))
            for i, name in enumerate(cmd_names):
                builder.ExportInput(mux.get_input_port(i), name)

        # Rotor gyroscopic torque (J_r s_i per rotor): sampled with the aerodynamics when they run, else continuous.
        gyro_weights = np.concatenate(
            [a.propulsion.rotor_inertia_kg_m2 * np.asarray(a.spin_directions, dtype=float) for a in airframes]
        )
        has_gyro = bool(np.any(gyro_weights != 0.0))
        any_drag = drag and any(max(a.linear_drag_n_s_per_m) > 0 for a in airframes)
        if wind is not None or any_drag:
            aero = builder.AddNamedSystem(
                "aero",
                AeroForces(
                    plant, airframes, q_starts, v_starts, floating_joint, wind or WindParams(), seed, drag,
                    rotor_weights=gyro_weights if has_gyro else None, backend=aero_backend,
                ),
            )  # fmt: skip
            builder.Connect(plant.get_state_output_port(), aero.get_input_port(0))
            if has_gyro:
                builder.Connect(rotor_speed, aero.GetInputPort("rotor_speed"))
            builder.ExportOutput(aero.GetOutputPort("wind_velocity"), "wind_velocity")
        gen_sources = [] if aero is None else [aero.GetOutputPort("generalized_force")]
        if has_gyro and aero is None:  # no sampled aerodynamics: the continuous (scalar-convertible) system
            gyro = builder.AddNamedSystem(
                "rotor_gyroscopic",
                GyroscopicTorque(
                    plant.num_positions(),
                    plant.num_velocities(),
                    q_starts,
                    v_starts,
                    floating_joint,
                    gyro_weights,
                ),
            )
            builder.Connect(plant.get_state_output_port(), gyro.GetInputPort("state"))
            builder.Connect(rotor_speed, gyro.GetInputPort("rotor_speed"))
            gen_sources.append(gyro.GetOutputPort("generalized_force"))
        if len(gen_sources) == 1:
            builder.Connect(gen_sources[0], plant.get_applied_generalized_force_input_port())
        elif gen_sources:
            total = builder.AddNamedSystem(
                "generalized_forces", Adder(len(gen_sources), plant.num_velocities())
            )
            for k, port in enumerate(gen_sources):
                builder.Connect(port, total.get_input_port(k))
            builder.Connect(total.get_output_port(), plant.get_applied_generalized_force_input_port())

    inspector = scene_graph.model_inspector()
    sleep_handles = []
    for i, body in enumerate(bodies):
        if floating_joint == "quaternion":
            (joint_index,) = [
                j for j in plant.GetJointIndices(instances[i]) if plant.get_joint(j).num_velocities() == 6
            ]
            joint = plant.get_joint(joint_index)
        else:
            joint = joints[i]
        geometries = tuple(
            (g, ProximityProperties(inspector.GetProximityProperties(g)))
            for g in plant.GetCollisionGeometriesForBody(body)
        )
        sleep_handles.append((joint, geometries))

    nx = 13 if floating_joint == "quaternion" else 12
    state_mux = builder.AddNamedSystem("state_mux", Multiplexer([nx] * n))
    state_names = tuple(f"drone_{i}.state" for i in range(n))
    for i, instance in enumerate(instances):
        port = plant.get_state_output_port(instance)
        builder.Connect(port, state_mux.get_input_port(i))
        builder.ExportOutput(port, state_names[i])
    builder.ExportOutput(state_mux.get_output_port(0), "state")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    if camera is not None:
        _add_cameras(builder, plant, scene_graph, bodies, camera)
    diagram = builder.Build()
    diagram.set_name("swarm")
    return SwarmDiagram(
        diagram=diagram,
        plant=plant,
        scene_graph=scene_graph,
        airframes=airframes,
        model_instances=tuple(instances),
        body_indices=tuple(b.index() for b in bodies),
        floating_joint=floating_joint,
        state_size=nx,
        command_ports=cmd_names,
        state_ports=state_names,
        motor_bank=motor_bank,
        aero=aero,
        hover_rotor_speeds_rad_s=hover,
        sleep_handles=tuple(sleep_handles),
        rest_tip_height_m=rest_tip,
        rest_compliance_m_per_n=rest_c,
        actuation=params,
        contact=contact,
    )


def make_simulator(
    swarm: SwarmDiagram,
    *,
    integrator: str = "semi_explicit_euler",
    step_s: float = CONTINUOUS_STEP_S,
    accuracy: float | None = None,
    initial_rotor_speeds: str | np.ndarray = "hover",
    diagram: Diagram | None = None,
) -> Simulator:
    """A Simulator for ``swarm`` (or for ``diagram``, a larger diagram containing it).

    With the default discrete plant every state is discrete and the integrator is idle. For a continuous
    plant (``time_step=0``) the default is a fixed-step semi-explicit (symplectic) Euler integrator at 4 ms
    (as accurate as the discrete plant in flight: 2 cm after an 11 m manoeuvre against RK3); pass
    ``accuracy`` for an error-controlled integrator (``integrator="runge_kutta3"`` or ``"runge_kutta5"``;
    ``step_s`` is then the maximum step).

    Args:
        swarm: The swarm diagram.
        integrator: A ``ResetIntegratorFromFlags`` scheme name.
        step_s: Fixed step (or maximum step with ``accuracy``).
        accuracy: Target accuracy for error control; ``None`` for fixed steps.
        initial_rotor_speeds: ``"hover"`` (each drone's hover speeds), ``"zero"`` or a (4N,) array.
        diagram: The root diagram if ``swarm.diagram`` is a subsystem of a larger one.
    """
    root = diagram or swarm.diagram
    simulator = Simulator(root)
    ResetIntegratorFromFlags(simulator, integrator, step_s)
    integ = simulator.get_mutable_integrator()
    if accuracy is None:
        integ.set_fixed_step_mode(True)
    else:
        integ.set_target_accuracy(accuracy)
    context = simulator.get_mutable_context()
    if isinstance(initial_rotor_speeds, str):
        if initial_rotor_speeds not in ("hover", "zero"):
            raise SwarmInputError(
                "initial_rotor_speeds", f"unknown {initial_rotor_speeds!r}", "use hover or zero"
            )
        w0 = (
            swarm.hover_rotor_speeds_rad_s
            if initial_rotor_speeds == "hover"
            else np.zeros(4 * swarm.num_drones)
        )
    else:
        w0 = np.asarray(initial_rotor_speeds, dtype=float)
    swarm.set_rotor_speeds(context, w0)
    return simulator


__all__ = [
    "BoxObstacle",
    "ContactParams",
    "DroneKinematics",
    "MotorBank",
    "SwarmDiagram",
    "WindParams",
    "AeroForces",
    "drag_forces",
    "gust_noise",
    "lowest_point_m",
    "make_simulator",
    "make_swarm_diagram",
    "motor_period_coefficients",
    "motor_step",
    "leg_contact_compliance_m_per_n",
    "quaternion_to_rotation",
    "rotation_to_rpy",
    "rpy_to_rotation",
    "unpack_states",
]
