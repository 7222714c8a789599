"""The env step's control periods on the fast path in one compiled call: controller, physics, IMU, strapdown.

:meth:`swarm.env.delivery.DeliveryEnv.step` runs ``K = env_step_s * control_hz`` controller periods per step.
On the Drake path (and with the numpy controller) it loops over them in Python, one batched call per stage
and period (the reference). On the fast path (:class:`swarm.world.fleet_physics.FleetPhysics` with the
compiled controller of every group) :func:`control_periods` runs them all in one call, drone after drone
(the drones do not interact within a step: a ``prange`` shares them among the env's ``threads`` of numba's
threads, :func:`swarm.jit.fleet_threads`, each drone with scratch of its own), each period:

1. the controller (:func:`swarm.agents.control_kernel.control_step_drone`, each drone with its own packed
   gains) on the INS nominal state and the bias-corrected gyro (:func:`~swarm.agents.estimation.strapdown.
   nav_feedback_drone`), or on the true state with ``controller_feedback="truth"``; the off and
   rotor-failure masks on its command;
2. the physics' wind periods and substeps (:func:`swarm.world.fleet_physics.drone_periods`, with the broad
   phase of :func:`~swarm.world.fleet_physics.box_candidates` taken once for the step);
3. the IMU: the period's true mean specific force and rate (:func:`~swarm.world.imu_kinematics.
   imu_kinematics_drone`), its noise and bias walk when a sample is due (:func:`~swarm.world.imu_kinematics.
   imu_sample_drone`, from normals pre-drawn in numpy from the perception's Generator in the reference's
   order, so the flight stays seeded and equal);
4. the INS strapdown (:func:`~swarm.agents.estimation.strapdown.strapdown_drone`) and the sums of specific
   force and rate the once-per-step covariance update reads.

On the Drake path the world steps outside numba: each period runs :func:`command_fleet` (steps 1's
controller for every drone), the plant's ``advance``, then :func:`sense_fleet` (steps 3 and 4), the same
per-drone functions (:func:`command_drone`, :func:`sense_drone`) the fast path's loop calls; a period's
sensors and the next period's controller run in one call (:func:`sense_command_fleet`, booked to the clock's
``sensors`` stage).

``tests/test_fleet_loop.py`` holds both fused paths equal to the Python loop (to 1e-9) over seeded flights.
"""

from __future__ import annotations

from collections.abc import Mapping

import numba
import numpy as np

from swarm.agents.control import CONTROLLER_STATE_SIZE
from swarm.agents.control_kernel import (
    GAINS_SIZE,
    PARAMS_SIZE,
    FastCascadedPID,
    control_step_drone,
    controller_state,
    setpoint_rows,
    state_rows,
)
from swarm.agents.estimation.strapdown import nav_feedback_drone, strapdown_drone
from swarm.jit import LEAF
from swarm.world.airframe import GRAVITY_M_S2
from swarm.world.fleet_physics import (
    BROAD_PHASE_MARGIN_M,
    FleetPhysics,
    box_candidates,
    drone_periods,
    state_row,
)
from swarm.world.imu_kinematics import imu_kinematics_drone, imu_sample_drone


@numba.njit(cache=True, parallel=True)
def control_periods(
    n_periods, n_wind, truth_feedback, dt_s, gravity, G, P, cs, sp, mass_kg, off, rotor_failed, fb, cmd, n_sub,
    dt_sub, pos, quat, vel, omega, speed, body_mass, P_com, P_uinertia, P_uinv, P_rotors, P_kf, P_kyaw, P_spin,
    P_jr, P_wmin, P_wmax, P_tau, P_legs, P_k, P_drag, dissipation, mu, v_stiction, steady, gust, phi, gust_gain,
    gust_draws, wind_w, drag_force_w, boxes_c, boxes_h, boxes_cos, boxes_sin, reach_m, accel_max, last_vel,
    q_prev, imu_slot, imu_draws, imu_scales, accel_bias, gyro_bias, accel, gyro, ins_pos, ins_vel, ins_quat,
    ins_accel_bias, ins_gyro_bias, alive, sum_f, sum_w, speeds_out, asleep, rest_s,
):  # fmt: skip
    """``n_periods`` controller periods of ``dt_s`` for every drone (see the module docstring).

    Controller: ``G`` (N, GAINS_SIZE) and ``P`` (N, PARAMS_SIZE) per-drone packed gains, ``cs`` (N, 21)
    states, ``sp`` (N, 18) setpoints, ``mass_kg`` (N,), ``off`` / ``rotor_failed`` (N,) masks, ``fb``
    (N, 12) and ``cmd`` (N, 4) scratch. Physics: :class:`~swarm.world.fleet_physics.FleetPhysics`'s
    arrays, ``n_wind`` wind periods per controller period (``gust_draws`` (n_periods n_wind, N, 3)), its
    sleep ``asleep``, ``rest_s`` (N,) (:func:`~swarm.world.fleet_physics.drone_periods`). Sensors:
    ``last_vel`` (N, 3) the velocity at the previous period's end, ``q_prev`` (N, 4) the attitude there,
    ``imu_slot`` (n_periods,) the sample of ``imu_draws`` each period takes (-1: none, the sample is
    held), the IMU's biases and its latest ``accel``/``gyro``. INS: the nominal state (updated for
    ``alive`` drones), its biases, the sums ``sum_f``/``sum_w`` (N, 3). Every state array is updated in
    place; ``speeds_out`` (n_periods, N, 4) receives the rotor speeds at each period's end.
    """
    n = pos.shape[0]
    now = np.empty((n, 12))
    f_true = np.empty((n, 3))
    w_true = np.empty((n, 3))
    start, index, travel = box_candidates(
        pos, vel, reach_m, accel_max, n_periods * n_wind * n_sub * dt_sub, BROAD_PHASE_MARGIN_M, boxes_c,
        boxes_h, boxes_cos, boxes_sin,
    )  # fmt: skip
    # The drones do not interact within a step: each runs on one of numba's threads (prange), with scratch of
    # its own, and writes only its own rows, so the result does not depend on the number of threads.
    for i in numba.prange(n):
        R = np.empty((3, 3))
        J = np.empty((3, 3))
        Jinv = np.empty((3, 3))
        f_leg = np.empty(3)
        p_leg = np.empty(3)
        v_leg = np.empty(3)
        cmd4 = np.empty(4)
        anchor = np.empty(2)
        anchor[0], anchor[1] = pos[i, 0], pos[i, 1]
        nc = start[i + 1] - start[i]
        cand = index[start[i] :]
        Gi, Pi = G[i], P[i]
        for k in range(n_periods):
            # controller on what the drone believes (or the truth)
            if truth_feedback:
                state_row(i, pos, quat, vel, omega, fb, R)
            else:
                nav_feedback_drone(i, ins_pos, ins_vel, ins_quat, gyro, ins_gyro_bias, fb)
            command_drone(Gi, Pi, i, cs, fb, sp, mass_kg, off, rotor_failed, cmd)
            # physics
            nc = drone_periods(
                i, n_wind, k * n_wind, n_sub, dt_sub, pos, quat, vel, omega, speed, cmd, body_mass, P_com,
                P_uinertia, P_uinv, P_rotors, P_kf, P_kyaw, P_spin, P_jr, P_wmin, P_wmax, P_tau, P_legs, P_k, P_drag,
                dissipation, mu, v_stiction, steady, gust, phi, gust_gain, gust_draws, wind_w, drag_force_w, boxes_c,
                boxes_h, boxes_cos, boxes_sin, cand, nc, anchor, travel[i], gravity, R, J, Jinv, f_leg, p_leg, v_leg,
                cmd4, asleep, rest_s,
            )  # fmt: skip
            for r in range(4):
                speeds_out[k, i, r] = speed[i, r]
            # IMU and INS on the period's true kinematics
            state_row(i, pos, quat, vel, omega, now, R)
            sense_drone(
                i, now, dt_s, gravity, last_vel, q_prev, imu_slot[k], imu_draws, imu_scales, accel_bias, gyro_bias,
                accel, gyro, ins_pos, ins_vel, ins_quat, ins_accel_bias, ins_gyro_bias, alive, sum_f, sum_w, f_true,
                w_true,
            )  # fmt: skip


@numba.njit(**LEAF)
def command_drone(Gi, Pi, i, cs, fb, sp, mass_kg, off, rotor_failed, cmd):
    """Drone ``i``'s controller update on its feedback row ``fb[i]`` (gains ``Gi``, ``Pi``), then the off and
    rotor-failure masks on its command ``cmd[i]``."""
    # the law with its prioritised desaturating mixer (numba's cache does not see edits to the callee's
    # module: this file must change with control_kernel's kernels, or a stale compiled loop is loaded)
    control_step_drone(Gi, Pi, i, cs, fb, sp, mass_kg, True, cmd)
    if off[i]:
        for r in range(4):
            cmd[i, r] = 0.0
    if rotor_failed[i]:
        cmd[i, 0] = 0.0


@numba.njit(**LEAF)
def sense_drone(
    i, now, dt_s, gravity, last_vel, q_prev, m, imu_draws, imu_scales, accel_bias, gyro_bias, accel, gyro, ins_pos,
    ins_vel, ins_quat, ins_accel_bias, ins_gyro_bias, alive, sum_f, sum_w, f_true, w_true,
):  # fmt: skip
    """Drone ``i``'s IMU and INS at a period's end from its true row ``now[i]`` (N, 12): the period's true
    mean specific force and rate (the acceleration by differencing ``last_vel``, as the reference), sample
    ``m`` of ``imu_draws`` (``m < 0``: none, the last sample is held), the strapdown and the step's sums."""
    ax = (now[i, 6] - last_vel[i, 0]) / dt_s
    ay = (now[i, 7] - last_vel[i, 1]) / dt_s
    az = (now[i, 8] - last_vel[i, 2]) / dt_s
    last_vel[i, 0], last_vel[i, 1], last_vel[i, 2] = now[i, 6], now[i, 7], now[i, 8]
    imu_kinematics_drone(
        i, q_prev, now[i, 3], now[i, 4], now[i, 5], ax, ay, az, dt_s, gravity, f_true, w_true, q_prev
    )
    if m >= 0:
        imu_sample_drone(i, f_true, w_true, accel_bias, gyro_bias, imu_draws, m, imu_scales, accel, gyro)
    if alive[i]:
        strapdown_drone(
            i, ins_pos, ins_vel, ins_quat, ins_accel_bias, ins_gyro_bias, accel, gyro, dt_s, gravity
        )
    for r in range(3):
        sum_f[i, r] += accel[i, r] * dt_s
        sum_w[i, r] += gyro[i, r] * dt_s


@numba.njit(cache=True)
def command_fleet(truth_feedback, G, P, cs, states, sp, mass_kg, off, rotor_failed, ins_pos, ins_vel, ins_quat, gyro,
                  ins_gyro_bias, fb, cmd):  # fmt: skip
    """One controller period of every drone on an external world (the Drake path): the feedback rows ``fb``
    (N, 12) from the true ``states`` (N, 12) or the INS, then :func:`command_drone` into ``cmd`` (N, 4)."""
    for i in range(states.shape[0]):
        if truth_feedback:
            for c in range(12):
                fb[i, c] = states[i, c]
        else:
            nav_feedback_drone(i, ins_pos, ins_vel, ins_quat, gyro, ins_gyro_bias, fb)
        command_drone(G[i], P[i], i, cs, fb, sp, mass_kg, off, rotor_failed, cmd)


@numba.njit(cache=True)
def sense_fleet(now, dt_s, gravity, last_vel, q_prev, m, imu_draws, imu_scales, accel_bias, gyro_bias, accel, gyro,
                ins_pos, ins_vel, ins_quat, ins_accel_bias, ins_gyro_bias, alive, sum_f, sum_w, f_true, w_true):  # fmt: skip
    """:func:`sense_drone` for every drone at a period's end, from the external world's true rows ``now``."""
    for i in range(now.shape[0]):
        sense_drone(i, now, dt_s, gravity, last_vel, q_prev, m, imu_draws, imu_scales, accel_bias, gyro_bias, accel,
                    gyro, ins_pos, ins_vel, ins_quat, ins_accel_bias, ins_gyro_bias, alive, sum_f, sum_w, f_true,
                    w_true)  # fmt: skip


@numba.njit(cache=True)
def sense_command_fleet(now, dt_s, gravity, last_vel, q_prev, m, imu_draws, imu_scales, accel_bias, gyro_bias, accel,
                        gyro, ins_pos, ins_vel, ins_quat, ins_accel_bias, ins_gyro_bias, alive, sum_f, sum_w, f_true,
                        w_true, truth_feedback, G, P, cs, sp, mass_kg, off, rotor_failed, fb, cmd):  # fmt: skip
    """:func:`sense_fleet` at a period's end, then :func:`command_fleet` for the next period, in one call."""
    sense_fleet(now, dt_s, gravity, last_vel, q_prev, m, imu_draws, imu_scales, accel_bias, gyro_bias, accel, gyro,
                ins_pos, ins_vel, ins_quat, ins_accel_bias, ins_gyro_bias, alive, sum_f, sum_w, f_true, w_true)  # fmt: skip
    command_fleet(truth_feedback, G, P, cs, now, sp, mass_kg, off, rotor_failed, ins_pos, ins_vel, ins_quat, gyro,
                  ins_gyro_bias, fb, cmd)  # fmt: skip


class FusedControlLoop:
    """An env step's control periods with the compiled controller of every group, in compiled calls.

    On the fast path (:class:`~swarm.world.fleet_physics.FleetPhysics`) the whole step is one
    :func:`control_periods` call. On an external world (the Drake plant) each period is :func:`command_fleet`,
    the world's ``advance``, :func:`sense_fleet` (the world steps between the controller and the sensors),
    with the sensors of one period and the controller of the next in one call (:func:`sense_command_fleet`). Built by :meth:`build` once per env (the per-drone packed gains); :meth:`run`
    reads the physics' and perception's arrays afresh on every call (a reset replaces them).
    """

    def __init__(
        self, G: np.ndarray, P: np.ndarray, groups: Mapping[str, np.ndarray], external: bool
    ) -> None:
        self.G, self.P = G, P
        self.groups = {name: np.asarray(idx) for name, idx in groups.items()}
        self.external = bool(external)

    @classmethod
    def build(cls, physics, controllers: Mapping, groups: Mapping[str, np.ndarray], n: int):
        """The fused loop, or ``None`` where it does not apply (a numpy controller)."""
        if not all(isinstance(c, FastCascadedPID) for c in controllers.values()):
            return None
        G, P = np.zeros((n, GAINS_SIZE)), np.zeros((n, PARAMS_SIZE))
        for name, idx in groups.items():
            G[idx], P[idx] = controllers[name].packed
        return cls(G, P, groups, external=not isinstance(physics, FleetPhysics))

    def run(self, physics, perception, cstate: dict, sp, mass_kg: np.ndarray, off: np.ndarray,
            rotor_failed: np.ndarray, alive: np.ndarray, last_velocity: np.ndarray, times_s: list[float], dt_s: float,
            truth_feedback: bool, clock) -> np.ndarray:  # fmt: skip
        """The periods ending at ``times_s``; returns the (K, N, 4) rotor speeds at their ends.

        ``cstate`` (group name -> :class:`~swarm.agents.control.ControllerState`) is replaced with the
        states after the step; ``last_velocity`` (N, 3, C-contiguous) is updated in place; the physics'
        clock moves to ``times_s[-1]``; ``clock`` (:class:`~swarm.env.clock.StageClock`) receives the
        stages' laps.
        """
        n = physics.n
        cs = np.empty((n, CONTROLLER_STATE_SIZE))
        for name, idx in self.groups.items():
            cs[idx] = state_rows(cstate[name])
        args = (self, physics, perception, cs, setpoint_rows(sp), np.ascontiguousarray(mass_kg, dtype=float),
                np.ascontiguousarray(off, dtype=bool), np.ascontiguousarray(rotor_failed, dtype=bool),
                np.ascontiguousarray(alive, dtype=bool), last_velocity, times_s, float(dt_s), bool(truth_feedback))  # fmt: skip
        if self.external:
            speeds = _run_external(*args, clock)
        else:
            speeds = _run_fast(*args)
            clock.lap("control_loop")
        for name, idx in self.groups.items():
            cstate[name] = controller_state(cs[idx])
        return speeds


def _run_fast(loop, physics, perception, cs, sp, mass_kg, off, rotor_failed, alive, last_velocity, times_s, dt_s,
              truth_feedback) -> np.ndarray:  # fmt: skip
    n, k = physics.n, len(times_s)
    n_wind = physics.wind_periods(times_s)
    gust_draws = physics.gust_samples(k * n_wind)
    physics.time_s = float(times_s[-1])
    imu = perception.begin_periods(times_s, dt_s)
    ins = perception.ins
    speeds = np.empty((k, n, 4))
    Pp, B, c = physics.params, physics.boxes, physics.contact
    control_periods(
        k, n_wind, truth_feedback, dt_s, GRAVITY_M_S2, loop.G, loop.P, cs, sp, mass_kg, off, rotor_failed,
        np.empty((n, 12)), np.empty((n, 4)), physics.n_sub, physics.substep_s, physics.pos, physics.quat, physics.vel,
        physics.omega, physics.speed, physics._mass, Pp.com_m, Pp.unit_inertia_m2, Pp.unit_inertia_inv,
        Pp.rotor_positions_m, Pp.thrust_coefficient, Pp.yaw_moment_per_w2, Pp.spin, Pp.rotor_inertia_kg_m2,
        Pp.min_rotor_speed_rad_s, Pp.max_rotor_speed_rad_s, Pp.motor_time_constant_s, Pp.legs_m,
        Pp.contact_stiffness_n_per_m, Pp.drag_n_s_per_m, c.dissipation_s_per_m, c.friction.dynamic_friction(),
        physics.stiction_speed_m_s, physics._steady, physics.gust, physics._phi, physics._gust_gain, gust_draws,
        physics.wind_w, physics.drag_force_w, B.center_m, B.half_m, B.cos_yaw, B.sin_yaw, physics.reach_m,
        physics.accel_max_m_s2, last_velocity, imu.q_prev, imu.slot, imu.draws, imu.scales, imu.accel_bias,
        imu.gyro_bias, imu.accel, imu.gyro, ins.position_m, ins.velocity_m_s, ins.quat_wxyz,
        np.ascontiguousarray(ins.accel_bias_m_s2, dtype=float), np.ascontiguousarray(ins.gyro_bias_rad_s, dtype=float),
        alive, imu.sum_f, imu.sum_w, speeds, physics.asleep, physics.rest_s,
    )  # fmt: skip
    return speeds


def _run_external(loop, physics, perception, cs, sp, mass_kg, off, rotor_failed, alive, last_velocity, times_s, dt_s,
                  truth_feedback, clock) -> np.ndarray:  # fmt: skip
    n, k = physics.n, len(times_s)
    imu = perception.begin_periods(times_s, dt_s)
    ins = perception.ins
    ins_ab = np.ascontiguousarray(ins.accel_bias_m_s2, dtype=float)
    ins_gb = np.ascontiguousarray(ins.gyro_bias_rad_s, dtype=float)
    fb, cmd = np.empty((n, 12)), np.empty((n, 4))
    f_true, w_true = np.empty((n, 3)), np.empty((n, 3))
    speeds = np.empty((k, n, 4))
    states = physics.state_rows_view()  # read in place each period (the bridge's buffer, updated by advance)
    clock.lap("physics")
    command_fleet(truth_feedback, loop.G, loop.P, cs, states, sp, mass_kg, off, rotor_failed, ins.position_m,
                  ins.velocity_m_s, ins.quat_wxyz, imu.gyro, ins_gb, fb, cmd)  # fmt: skip
    clock.lap("controller")
    for j, t_s in enumerate(times_s):
        physics.advance(t_s, cmd)
        states = physics.state_rows_view()
        speeds[j] = physics.rotor_speeds_view()
        clock.lap("physics")
        sensed = (states, dt_s, GRAVITY_M_S2, last_velocity, imu.q_prev, int(imu.slot[j]), imu.draws, imu.scales,
                  imu.accel_bias, imu.gyro_bias, imu.accel, imu.gyro, ins.position_m, ins.velocity_m_s, ins.quat_wxyz,
                  ins_ab, ins_gb, alive, imu.sum_f, imu.sum_w, f_true, w_true)  # fmt: skip
        if j + 1 < k:  # this period's sensors and the next one's controller in one call (booked to sensors)
            sense_command_fleet(
                *sensed, truth_feedback, loop.G, loop.P, cs, sp, mass_kg, off, rotor_failed, fb, cmd
            )
        else:
            sense_fleet(*sensed)
        clock.lap("sensors")
    return speeds
