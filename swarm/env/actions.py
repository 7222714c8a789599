"""Action modes: one object per mode says its bounds, its default action, how actions become controller
setpoints (once per env step, for the whole fleet) and when a landed drone disarms.

============  =====  ==========================================================================================
mode          shape  meaning and bounds
============  =====  ==========================================================================================
``rotor``     (4,)   normalised rotor commands, 0..1 throttle of each rotor (front, left, back, right) through
                     the airframe's throttle map
``attitude``  (4,)   collective thrust 0..1 of the maximum, roll and pitch -0.5..0.5 rad, yaw rate
                     -2..2 rad/s (integrated once per env step into the yaw setpoint)
``velocity``  (4,)   vx, vy -5..5 m/s, vz -2..2 m/s, yaw rate -1.5..1.5 rad/s (world frame, or the body
                     heading frame with ``velocity_frame="body"``)
``waypoint``  (4,)   x, y within the world, z 0..ceiling m, yaw -pi..pi rad (a position setpoint; at
                     ``DISARM_SETPOINT_Z_M`` or lower a landing: it descends until touch-down, then disarms)
============  =====  ==========================================================================================
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from swarm.agents.control import Setpoint
from swarm.geometry import wrap_angle
from swarm.scenario import Scenario

MAX_TILT_RAD = 0.5
MAX_YAW_RATE_ATTITUDE = 2.0
MAX_XY_SPEED = 5.0
MAX_Z_SPEED = 2.0
MAX_YAW_RATE_VELOCITY = 1.5
#: Waypoint mode: a landed drone with a setpoint this low stops its motors (within float32 rounding: actions
#: often arrive as float32, and float32(0.2) > 0.2).
DISARM_SETPOINT_Z_M = 0.2
_AT_MOST_DISARM_Z = DISARM_SETPOINT_Z_M + 1e-6
#: Waypoint mode: a drone with a setpoint that low (a landing) that believes it has arrived (within LAND_FINAL_M
#: above it and LAND_OVER_M beside it) but has not touched down keeps descending until its legs touch, its height
#: setpoint held LAND_STEP_M below its own height estimate (as PX4's land mode descends until its land detector
#: fires): a height estimate that reads low cannot leave it hovering just above the ground.
LAND_FINAL_M = 0.1
LAND_OVER_M = 0.2
LAND_STEP_M = 0.3


@dataclass
class ActionContext:
    """What a mode needs besides the actions (fleet arrays, updated by the env).

    Attributes:
        hold: (N, 4) where each drone holds (x, y, z, yaw) when it gets no action (its start pose).
        yaw_setpoint: (N,) the attitude mode's integrated yaw setpoint.
        hover_throttle: (N,) throttle fraction that hovers each drone with its current cargo.
        hover_thrust_fraction: (N,) hover thrust over maximum thrust, with the current cargo.
        max_thrust_n: (N,) maximum collective thrust.
        speed_for_throttle: Callable mapping (N, 4) throttle fractions to (N, 4) rotor speeds.
        dt_s: The env step.
        position_m: (N, 3) the position each drone's controller flies on (its estimate, or the truth), set by the
            env every step.
    """

    hold: np.ndarray
    yaw_setpoint: np.ndarray
    hover_throttle: np.ndarray
    hover_thrust_fraction: np.ndarray
    max_thrust_n: np.ndarray
    speed_for_throttle: object
    dt_s: float
    position_m: np.ndarray

    @classmethod
    def start(cls, position: np.ndarray, yaw: np.ndarray, speed_for_throttle, dt_s: float) -> ActionContext:
        """Holding the start poses; the cargo-dependent figures are set by :meth:`set_cargo` per drone."""
        n = len(yaw)
        return cls(hold=np.column_stack([position, yaw]), yaw_setpoint=np.array(yaw, dtype=float),
                   hover_throttle=np.zeros(n), hover_thrust_fraction=np.zeros(n), max_thrust_n=np.zeros(n),
                   speed_for_throttle=speed_for_throttle, dt_s=float(dt_s),
                   position_m=np.array(position, dtype=float))  # fmt: skip

    def set_cargo(self, i: int, airframe, payload_kg: float) -> None:
        """Drone ``i``'s hover throttle and thrust fraction with ``payload_kg`` aboard (two modes' defaults)."""
        self.max_thrust_n[i] = 4 * airframe.propulsion.max_thrust_per_rotor_n
        self.hover_thrust_fraction[i] = 1.0 / airframe.thrust_to_weight(payload_kg)
        self.hover_throttle[i] = float(
            airframe.propulsion.throttle_for_speed(airframe.hover_rotor_speed_rad_s(payload_kg))
        )


class ActionMode(Protocol):
    name: str

    def bounds(self, scenario: Scenario) -> tuple[np.ndarray, np.ndarray]: ...

    def default_actions(self, ctx: ActionContext) -> np.ndarray: ...

    def setpoints(self, actions: np.ndarray, ctx: ActionContext) -> Setpoint: ...

    def disarm(self, actions: np.ndarray, landed: np.ndarray) -> np.ndarray: ...


class RotorMode:
    name = "rotor"

    def bounds(self, scenario):
        return np.zeros(4), np.ones(4)

    def default_actions(self, ctx):
        return np.repeat(ctx.hover_throttle[:, None], 4, axis=1)

    def setpoints(self, actions, ctx):
        return Setpoint.rotor_speeds(ctx.speed_for_throttle(actions))

    def disarm(self, actions, landed):
        return np.zeros(len(actions), dtype=bool)


class AttitudeMode:
    name = "attitude"

    def bounds(self, scenario):
        return (
            np.array([0.0, -MAX_TILT_RAD, -MAX_TILT_RAD, -MAX_YAW_RATE_ATTITUDE]),
            np.array([1.0, MAX_TILT_RAD, MAX_TILT_RAD, MAX_YAW_RATE_ATTITUDE]),
        )

    def default_actions(self, ctx):
        n = len(ctx.hold)
        return np.column_stack([ctx.hover_thrust_fraction, np.zeros(n), np.zeros(n), np.zeros(n)])

    def setpoints(self, actions, ctx):
        yaw = ctx.yaw_setpoint + actions[:, 3] * ctx.dt_s
        ctx.yaw_setpoint[:] = wrap_angle(yaw)
        att = np.column_stack([actions[:, 1], actions[:, 2], ctx.yaw_setpoint])
        return Setpoint.attitude(att, thrust_n=actions[:, 0] * ctx.max_thrust_n)

    def disarm(self, actions, landed):
        return np.zeros(len(actions), dtype=bool)


@dataclass(frozen=True)
class VelocityMode:
    body_frame: bool = False
    name: str = "velocity"

    def bounds(self, scenario):
        return (
            np.array([-MAX_XY_SPEED, -MAX_XY_SPEED, -MAX_Z_SPEED, -MAX_YAW_RATE_VELOCITY]),
            np.array([MAX_XY_SPEED, MAX_XY_SPEED, MAX_Z_SPEED, MAX_YAW_RATE_VELOCITY]),
        )

    def default_actions(self, ctx):
        return np.zeros((len(ctx.hold), 4))

    def setpoints(self, actions, ctx):
        return Setpoint.velocity(actions[:, :3], actions[:, 3], body_frame=self.body_frame)

    def disarm(self, actions, landed):
        """Landed and asked neither to climb nor to move: motors off."""
        return landed & (actions[:, 2] <= 0.0) & (np.hypot(actions[:, 0], actions[:, 1]) < 0.1)


class WaypointMode:
    name = "waypoint"

    def bounds(self, scenario):
        sx, sy = scenario.world.size_m
        return np.array([0.0, 0.0, 0.0, -math.pi]), np.array([sx, sy, scenario.world.ceiling_m, math.pi])

    def default_actions(self, ctx):
        return ctx.hold.copy()

    def setpoints(self, actions, ctx):
        """Position setpoints; a landing (a setpoint at or under :data:`DISARM_SETPOINT_Z_M`) that the drone
        believes within :data:`LAND_FINAL_M` over and :data:`LAND_OVER_M` beside descends until touch-down
        (:data:`LAND_STEP_M`)."""
        target, at = actions[:, :3], ctx.position_m
        final = (target[:, 2] <= _AT_MOST_DISARM_Z) & (at[:, 2] - target[:, 2] < LAND_FINAL_M)
        final &= np.hypot(at[:, 0] - target[:, 0], at[:, 1] - target[:, 1]) < LAND_OVER_M
        if final.any():
            target = target.copy()
            target[final, 2] = np.minimum(target[final, 2], at[final, 2] - LAND_STEP_M)
        return Setpoint.position(target, actions[:, 3])

    def disarm(self, actions, landed):
        """Landed with a setpoint at the ground: motors off."""
        return landed & (actions[:, 2] <= _AT_MOST_DISARM_Z)


ACTION_MODES = ("rotor", "attitude", "velocity", "waypoint")


def make_action_mode(name: str, velocity_frame: str = "world") -> ActionMode:
    if name == "rotor":
        return RotorMode()
    if name == "attitude":
        return AttitudeMode()
    if name == "velocity":
        return VelocityMode(body_frame=velocity_frame == "body")
    if name == "waypoint":
        return WaypointMode()
    raise ValueError(f"action_mode: unknown {name!r}; use one of {', '.join(ACTION_MODES)}")


def take(sp: Setpoint, idx: np.ndarray) -> Setpoint:
    """The setpoints of the drones ``idx``."""
    return Setpoint(**{f.name: np.asarray(getattr(sp, f.name))[idx] for f in dataclasses.fields(sp)})
