"""Cascaded PID flight control of N quadrotors (paper section 2.1, Figs 2 and 7-11; reference [7]).

The law, per drone, as reference [7]'s attitude- and position-control models do it:

1. **Outer position loop**, one of two structures (``[outer] structure`` of the gains file; see
   :func:`~swarm.agents.control.position.attitude_command`): ``pd``, a PD in the heading frame,
   ``pitch_cmd = kp e_x + kd (v_sp,x - v_x)`` and ``roll_cmd = -(kp e_y + kd (v_sp,y - v_y))``; or
   ``reference_7``, reference [7]'s Simulink position controller, ``pitch_cmd = kp (e_x - U) - kd dU/dt`` and
   ``roll_cmd = -(kp (e_y - V) - kd dV/dt)`` with ``U, V`` the body-axis velocity (x forward, y left, z up: a
   positive pitch tilts the thrust forward, a positive roll tilts it to the right; errors rotated by yaw),
   both limited to ``max_tilt_rad``.
2. **Attitude PID** for roll, pitch and yaw and an **altitude PID**, each ``kp e + ki integral(e) + kd
   (r_dot - y_dot_f)`` with ``y_dot_f`` the derivative of the *measurement* through a first-order filter
   (time constant ``derivative_filter_s``) and ``r_dot`` the setpoint's rate (velocity mode only). The
   integrators are clamped to ``+-integrator_limit`` and frozen while any motor saturates (anti-windup).
3. The four loop outputs are **throttle-percent corrections** added to each motor's hover trim throttle (the
   feed-forward: the throttle at which the rotors carry the airframe's weight with zero torque about its centre
   of mass) and **mixed for the plus configuration** (signs from the airframe's mixer: roll on rotors 2/4,
   pitch on 3/1, yaw on 1+3 against 2+4) with **prioritised desaturation** (PX4's mixer with airmode off,
   :func:`desaturate`): where a motor would leave the range from the ESC cutoff to 100 %, the collective is
   lowered (never raised), then roll and pitch give way, and yaw, mixed last, is the first given up. The
   throttle is then saturated to 0-100 % (the motors' limits), cut below the ESC cutoff and mapped to a rotor
   speed command in rad/s with the airframe's throttle map.

Setpoint modes (:class:`Mode`, one per drone): position (waypoint + yaw), velocity (world or body frame + yaw
rate; the controller integrates a moving reference so velocity is tracked without steady-state error),
attitude + collective thrust, attitude + altitude hold (reference [7]'s attitude-control model), raw rotor
speeds.

Everything here is pure: arrays in, arrays out, no hidden state. The discrete law (:func:`step`) runs at the
controller's rate; :func:`continuous_dynamics` is its continuous-time equivalent (integrators and filters as

Modules: :mod:`~.gains` (gains and their files), :mod:`~.params` (airframe figures the law needs),
:mod:`~.setpoint` (setpoints, modes), :mod:`~.state` (controller state), :mod:`~.reference` (the reference
generator), :mod:`~.position` (the outer position loop), :mod:`~.law` (the pure law), :mod:`~.pid` (the
:class:`CascadedPID` object), :mod:`~.protocol` (the :class:`Controller` interface), :mod:`~.tuning`
(authority matching). Every public name is re-exported here.
"""

from swarm.agents.control.gains import LOOPS, OUTER_STRUCTURES, ControlGains, FeedForward, LoopGains
from swarm.agents.control.law import (
    Telemetry,
    channels,
    continuous_dynamics,
    desaturate,
    evaluate,
    loop_errors,
    measured_loops,
    measurement_rate,
    mix,
    rotor_commands,
    step,
)
from swarm.agents.control.params import ControlParams
from swarm.agents.control.pid import CascadedPID
from swarm.agents.control.position import (
    attitude_command,
    attitude_command_rate,
    body_acceleration,
    body_velocity,
    heading_frame,
)
from swarm.agents.control.protocol import Controller
from swarm.agents.control.reference import BRAKING_SHARE, Reference, references
from swarm.agents.control.setpoint import SETPOINT_FIELDS, SETPOINT_SIZE, Mode, Setpoint
from swarm.agents.control.state import CONTROLLER_STATE_SIZE, ControllerState
from swarm.agents.control.tuning import channel_authority, match_authority
from swarm.geometry import wrap_angle

__all__ = [
    "BRAKING_SHARE",
    "CONTROLLER_STATE_SIZE",
    "LOOPS",
    "OUTER_STRUCTURES",
    "SETPOINT_FIELDS",
    "SETPOINT_SIZE",
    "CascadedPID",
    "ControlGains",
    "ControlParams",
    "Controller",
    "ControllerState",
    "FeedForward",
    "LoopGains",
    "Mode",
    "Reference",
    "Setpoint",
    "Telemetry",
    "attitude_command",
    "attitude_command_rate",
    "body_acceleration",
    "body_velocity",
    "channel_authority",
    "channels",
    "continuous_dynamics",
    "desaturate",
    "evaluate",
    "heading_frame",
    "loop_errors",
    "match_authority",
    "measured_loops",
    "measurement_rate",
    "mix",
    "references",
    "rotor_commands",
    "step",
    "wrap_angle",
]
