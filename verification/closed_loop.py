"""The closed loop in Drake, built for verification from the airframe's SDF.

One ``MultibodyPlant`` holds N drones, each the SDF's ``body`` link on a ``RpyFloatingJoint`` (roll-pitch-yaw
coordinates, so the linearisation's states are the Euler angles); Drake's ``Propeller`` applies ``k_f w^2``
along each rotor axis and ``-k_m s_i w^2`` about it; first-order motors (a ``SymbolicVectorSystem``: state
``w``, input the command, output ``[w, w^2]``), linear drag at the centre of mass (generalised forces, also
symbolic), the rotors' gyroscopic torque ``-sum_i s_i J_r w_i (Omega x e_z)`` (body axes, from the motor
states) and gravity ``9.80665 m/s^2`` close the plant. The controller is either the discrete
:class:`~swarm.agents.control_system.DiscreteCascadedController` (for simulation) or its continuous-time
equivalent (for ``Linearize``), fed by a symbolic adapter from the plant state to the controller's
measurement layout (position, roll-pitch-yaw, velocity, body rates).

The plant-only diagram (:func:`build_plant`) exports ``rotor_speed_commands`` in and ``drone_states`` out, so the
open loop can be linearised and sampled (zero-order hold) on its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, Propeller, PropellerInfo
from pydrake.multibody.tree import RpyFloatingJoint
from pydrake.symbolic import MakeVectorVariable
from pydrake.systems.framework import BasicVector_, Diagram, DiagramBuilder, LeafSystem_
from pydrake.systems.primitives import SymbolicVectorSystem
from pydrake.systems.scalar_conversion import TemplateSystem

from swarm.agents import control as law
from swarm.agents.control_system import ContinuousCascadedController, DiscreteCascadedController
from swarm.world.airframe import GRAVITY_M_S2, Airframe
from swarm.world.rigid_body import (
    STATE_SIZE,
    RigidBodyParams,
    _cross,
    rotor_gyroscopic_torque,
    rpy_to_rotation,
)
from swarm.world.sdf import airframe_to_sdf


@dataclass
class PlantHandles:
    """Where things are in a built diagram."""

    diagram: Diagram
    plant: object
    n: int
    q_starts: list[int]
    v_starts: list[int]
    motors: object
    adapter: object
    controller: object | None = None

    def plant_state(self, states: np.ndarray) -> np.ndarray:
        """Plant state vector [q; v] for (N, 12) drone states (see :mod:`swarm.world.rigid_body`)."""
        nq, nv = self.plant.num_positions(), self.plant.num_velocities()
        x = np.zeros(nq + nv)
        rot = rpy_to_rotation(states[:, 3:6])
        for i, (qs, vs) in enumerate(zip(self.q_starts, self.v_starts)):
            x[qs : qs + 3] = states[i, 3:6]
            x[qs + 3 : qs + 6] = states[i, 0:3]
            x[nq + vs : nq + vs + 3] = rot[i] @ states[i, 9:12]
            x[nq + vs + 3 : nq + vs + 6] = states[i, 6:9]
        return x


def _motors(rb: RigidBodyParams, n: int) -> SymbolicVectorSystem:
    w = MakeVectorVariable(4 * n, "w")
    u = MakeVectorVariable(4 * n, "u")
    tau = rb.motor_time_constant_s
    with np.errstate(invalid="ignore"):  # numpy probes object arrays of symbolic expressions
        dynamics = (u - w) / tau
        squared = w * w
    return SymbolicVectorSystem(state=w, input=u, dynamics=dynamics, output=[*w, *squared])


@TemplateSystem.define("PlantAdapter_", T_list=(float, AutoDiffXd))
def PlantAdapter_(T):  # noqa: N802 (Drake's template naming)
    class Impl(LeafSystem_[T]):
        """Plant state and rotor speeds in; the controller's measurement (N x 12) and the drag and rotor
        gyroscopic generalised forces out.

        Drag ``-D (R^T v_com)`` acts at the centre of mass; its generalised force on a ``RpyFloatingJoint``
        (velocities: world angular velocity, world velocity of the body origin) is ``[(R c) x F, F]``. The
        rotor gyroscopic torque (:func:`~swarm.world.rigid_body.rotor_gyroscopic_torque`, body axes) enters
        rotated into the world: ``[R tau_g, 0]``.
        """

        def _construct(self, rb, n, q_starts, v_starts, nq, nv, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.rb, self.n, self.q_starts, self.v_starts, self.nq, self.nv = (
                rb,
                n,
                q_starts,
                v_starts,
                nq,
                nv,
            )
            self._x = self.DeclareVectorInputPort("plant_state", BasicVector_[T](nq + nv))
            self._w = self.DeclareVectorInputPort("rotor_speeds", BasicVector_[T](4 * n))
            self.DeclareVectorOutputPort(
                "drone_states",
                BasicVector_[T](n * STATE_SIZE),
                self._states,
                {self.input_port_ticket(self._x.get_index())},
            )
            self.DeclareVectorOutputPort("drag", BasicVector_[T](nv), self._drag)

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self,
                other.rb,
                other.n,
                other.q_starts,
                other.v_starts,
                other.nq,
                other.nv,
                converter=converter,
            )

        def _split(self, context):
            x = self._x.Eval(context)
            qs, vs = np.array(self.q_starts), np.array(self.v_starts) + self.nq
            rpy = np.stack([x[qs + k] for k in range(3)], axis=1)
            pos = np.stack([x[qs + 3 + k] for k in range(3)], axis=1)
            w_world = np.stack([x[vs + k] for k in range(3)], axis=1)
            v_origin = np.stack([x[vs + 3 + k] for k in range(3)], axis=1)
            return rpy, pos, w_world, v_origin, rpy_to_rotation(rpy)

        def _states(self, context, output):
            rpy, pos, w_world, v_origin, rot = self._split(context)
            rates = np.einsum("nji,nj->ni", rot, w_world)
            output.SetFromVector(np.concatenate([pos, rpy, v_origin, rates], axis=1).reshape(-1))

        def _drag(self, context, output):
            rpy, pos, w_world, v_origin, rot = self._split(context)
            r_com = np.einsum("nij,j->ni", rot, self.rb.com)
            v_com = v_origin + _cross(w_world, r_com)
            force = np.einsum(
                "nij,nj->ni",
                rot,
                -np.array(self.rb.linear_drag_n_s_per_m) * np.einsum("nji,nj->ni", rot, v_com),
            )
            rates = np.einsum("nji,nj->ni", rot, w_world)
            gyro = rotor_gyroscopic_torque(
                self.rb, rates, np.asarray(self._w.Eval(context)).reshape(self.n, 4)
            )
            torque = _cross(r_com, force) + np.einsum("nij,nj->ni", rot, gyro)
            gen = [0.0 * force[0, 0]] * self.nv
            for i, vs in enumerate(self.v_starts):
                for k in range(3):
                    gen[vs + k] = torque[i, k]
                    gen[vs + 3 + k] = force[i, k]
            output.SetFromVector(np.array(gen))

    return Impl


def _plant(builder: DiagramBuilder, airframe: Airframe, n: int):
    plant, _ = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -GRAVITY_M_S2])
    text = airframe_to_sdf(airframe, collision=False)
    bodies = []
    for i in range(n):
        parser = Parser(plant)
        parser.SetAutoRenaming(True)
        (model,) = parser.AddModelsFromString(text, "sdf")
        body = plant.GetBodyByName("body", model)
        plant.AddJoint(RpyFloatingJoint(f"rpy_joint_{i}", plant.world_frame(), body.body_frame()))
        bodies.append(body)
    plant.Finalize()
    joints = [plant.GetJointByName(f"rpy_joint_{i}") for i in range(n)]
    return plant, bodies, [j.position_start() for j in joints], [j.velocity_start() for j in joints]


def _plant_and_actuators(builder: DiagramBuilder, airframe: Airframe, n: int):
    rb = RigidBodyParams.from_airframe(airframe)
    plant, bodies, q_starts, v_starts = _plant(builder, airframe, n)
    nq, nv = plant.num_positions(), plant.num_velocities()
    infos = []
    for body in bodies:
        for pos, moment in zip(rb.rotor_positions_m, rb.yaw_moment_per_w2):
            infos.append(
                PropellerInfo(body.index(), RigidTransform(p=np.array(pos)), rb.thrust_coefficient, moment)
            )
    props = builder.AddSystem(Propeller(infos))
    motors = builder.AddSystem(_motors(rb, n))
    from pydrake.systems.primitives import Demultiplexer

    demux = builder.AddSystem(Demultiplexer([4 * n, 4 * n]))
    builder.Connect(motors.get_output_port(), demux.get_input_port())
    builder.Connect(demux.get_output_port(1), props.get_command_input_port())
    builder.Connect(plant.get_body_poses_output_port(), props.get_body_poses_input_port())
    builder.Connect(props.get_spatial_forces_output_port(), plant.get_applied_spatial_force_input_port())
    adapter = builder.AddSystem(PlantAdapter_[None](rb, n, q_starts, v_starts, nq, nv))
    builder.Connect(plant.get_state_output_port(), adapter.GetInputPort("plant_state"))
    builder.Connect(demux.get_output_port(0), adapter.GetInputPort("rotor_speeds"))
    builder.Connect(adapter.GetOutputPort("drag"), plant.get_applied_generalized_force_input_port())
    builder.ExportOutput(adapter.GetOutputPort("drone_states"), "drone_states")
    builder.ExportOutput(demux.get_output_port(0), "rotor_speeds")
    return plant, q_starts, v_starts, motors, adapter


def build_plant(airframe: Airframe, n: int = 1) -> PlantHandles:
    """Plant + motors + propellers + drag; input ``rotor_speed_commands`` (4N), output ``drone_states`` (12N)."""
    builder = DiagramBuilder()
    plant, qs, vs, motors, adapter = _plant_and_actuators(builder, airframe, n)
    builder.ExportInput(motors.get_input_port(), "rotor_speed_commands")
    return PlantHandles(builder.Build(), plant, n, qs, vs, motors, adapter)


def build_closed_loop(
    airframe: Airframe,
    gains: law.ControlGains,
    *,
    n: int = 1,
    continuous: bool = False,
    setpoint: law.Setpoint | None = None,
) -> PlantHandles:
    """Plant + actuators + controller.

    Args:
        airframe: The airframe (its SDF is the plant's body).
        gains: Controller gains.
        n: Number of drones.
        continuous: Use the continuous-time equivalent of the controller (for ``Linearize``); it then needs
            ``setpoint`` (constant). The discrete controller exports its ``setpoint`` input instead.
        setpoint: The constant setpoint of the continuous controller.
    """
    builder = DiagramBuilder()
    plant, qs, vs, motors, adapter = _plant_and_actuators(builder, airframe, n)
    params = law.ControlParams.from_airframe(airframe)
    if continuous:
        if setpoint is None:
            raise ValueError("the continuous controller needs a constant setpoint")
        ctrl = builder.AddSystem(ContinuousCascadedController(gains, params, setpoint))
    else:
        ctrl = builder.AddSystem(DiscreteCascadedController(gains, params, n))
        builder.ExportInput(ctrl.GetInputPort("setpoint"), "setpoint")
    builder.Connect(adapter.GetOutputPort("drone_states"), ctrl.GetInputPort("drone_states"))
    builder.Connect(ctrl.GetOutputPort("rotor_speed_commands"), motors.get_input_port())
    builder.ExportOutput(ctrl.GetOutputPort("rotor_speed_commands"), "rotor_speed_commands")
    return PlantHandles(builder.Build(), plant, n, qs, vs, motors, adapter, ctrl)


def set_hover(handles: PlantHandles, context, states: np.ndarray, rotor_speeds: np.ndarray) -> None:
    """Write (N, 12) drone states and (N, 4) rotor speeds into the context of ``handles.diagram``."""
    diagram = handles.diagram
    plant_ctx = diagram.GetMutableSubsystemContext(handles.plant, context)
    handles.plant.SetPositionsAndVelocities(plant_ctx, handles.plant_state(states))
    motor_ctx = diagram.GetMutableSubsystemContext(handles.motors, context)
    motor_ctx.SetContinuousState(np.asarray(rotor_speeds, dtype=float).reshape(-1))


__all__ = ["PlantHandles", "build_plant", "build_closed_loop", "set_hover", "STATE_SIZE"]
