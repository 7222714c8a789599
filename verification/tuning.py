"""How the ``seed`` preset's mission gains are designed (``swarm/agents/gains/seed.toml`` is its output).

Method (loop shaping on the Drake linearisation, checked on the sampled-data loop):

1. **Inner loops** (altitude, roll, pitch): each is a double integrator with authority ``a`` (acceleration per
   throttle percent at hover, :func:`swarm.agents.control.channel_authority`, which the Drake linearisation's
   B matrix reproduces) behind the motor lag, the derivative filter and the 100 Hz sample-and-hold. The PID
   ``kd s^2 + kp s + ki = kd (s + z1)(s + z2)`` puts the loop's crossover at ``wc = a kd`` with its two zeros
   ``z1 = wc / 4`` and ``z2 = wc / 15`` below it, so the derivative dominates at crossover (phase lead
   ``atan 4 + atan 15 - 180 = 76 deg`` before the lags). The crossovers are the fastest that keep 45 deg of
   phase margin on the sampled-data loop after the motor lag (25 rad/s pole) and the hold: attitude 8 rad/s,
   altitude 4 rad/s (``swarm verify`` reports the margins).
2. **Outer loop** (position PD into the attitude loops): with derivative-on-measurement attitude loops the
   roll/pitch *commands* are followed only at ``kp / kd`` of the attitude PID (2.5 rad/s), which is what
   limited reference [7]'s outer loop; so the attitude loops' derivative acts on the error, with the
   command's rate computed from the state (``command_rate_weight = 1``). The outer PD then sees ``g / s^2``
   up to the attitude crossover: ``kd = wo / g`` with ``wo = 2 rad/s`` and its zero at ``wo / 3``.
3. **Feed-forward**: missions fly a shaped reference (third-order, critically damped generator limited to
   5 m/s, 2 m/s climb, 3 m/s^2 and 3 m/s^2) whose acceleration (plus the airframe's drag at the reference
   velocity) is fed forward as tilt and collective and whose jerk as tilt rate; the collective is
   tilt-compensated and payload-aware. The feedback loops only correct the residual, which is why a 1 m step
   settles in about 2 s with no overshoot though the outer loop's crossover is 2 rad/s.
4. **Integrators**: roll and pitch clamp at +-1 rad s (about 2.6 % differential throttle, for
   centre-of-mass offsets); altitude at +-2.5 m s (10 % collective, an unreported payload of about 0.4 kg or
   a throttle-map error); yaw keeps the authority-matched reference [7] gains.

The LQR on the same linearisation (``swarm verify``'s comparison) is the benchmark the report sets the PID
against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from swarm.agents import control as law
from swarm.world.airframe import GRAVITY_M_S2, Airframe


@dataclass(frozen=True)
class LoopShape:
    """Design parameters of the seed's loops (see the module docstring)."""

    attitude_crossover_rad_s: float = 8.0
    altitude_crossover_rad_s: float = 4.0
    outer_crossover_rad_s: float = 2.0
    first_zero_ratio: float = 4.0
    second_zero_ratio: float = 15.0
    outer_zero_ratio: float = 3.0
    max_tilt_deg: float = 28.0
    attitude_integrator_limit: float = 1.0
    altitude_integrator_limit: float = 2.5


#: The shaped-reference generator flown by the seed preset.
SEED_FEEDFORWARD = law.FeedForward(
    enabled=True,
    gain_1_s=1.5,
    time_constant_s=0.2,
    accel_time_constant_s=0.08,
    max_speed_m_s=5.0,
    max_climb_m_s=2.0,
    max_accel_m_s2=3.0,
    max_vertical_accel_m_s2=3.0,
    leash_m=1.0,
)


def shaped_pid(
    authority: float, crossover_rad_s: float, shape: LoopShape, limit: float | None
) -> law.LoopGains:
    """PID ``kd (s + wc/r1)(s + wc/r2)`` with ``kd = wc / authority``."""
    kd = crossover_rad_s / float(authority)
    z1 = crossover_rad_s / shape.first_zero_ratio
    z2 = crossover_rad_s / shape.second_zero_ratio
    return law.LoopGains(_sig4(kd * (z1 + z2)), _sig4(kd * z1 * z2), _sig4(kd), limit)


def _sig4(x: float) -> float:
    return float(f"{x:.4g}")


def design_seed_gains(airframe: Airframe | None = None, shape: LoopShape | None = None) -> law.ControlGains:
    """The seed preset's gains from the airframe's hover authorities, rounded to 4 significant figures.

    Yaw (and the timing) are reference [7]'s, authority-matched to the airframe
    (:func:`swarm.agents.control.match_authority`).
    """
    airframe = airframe or Airframe.preset("seed")
    shape = shape or LoopShape()
    reference = law.match_authority(
        law.ControlGains.preset("quad_sim"), Airframe.preset("quad_sim"), airframe, "seed"
    )
    yaw = reference.yaw
    reference = reference.replace(yaw=law.LoopGains(_sig4(yaw.kp), _sig4(yaw.ki), _sig4(yaw.kd)))
    auth = law.channel_authority(airframe)
    wo = shape.outer_crossover_rad_s
    kd_outer = wo / GRAVITY_M_S2
    return reference.replace(
        name="seed",
        altitude=shaped_pid(auth[0], shape.altitude_crossover_rad_s, shape, shape.altitude_integrator_limit),
        roll=shaped_pid(auth[1], shape.attitude_crossover_rad_s, shape, shape.attitude_integrator_limit),
        pitch=shaped_pid(auth[2], shape.attitude_crossover_rad_s, shape, shape.attitude_integrator_limit),
        position_kp=_sig4(kd_outer * wo / shape.outer_zero_ratio),
        position_kd=_sig4(kd_outer),
        command_rate_weight=1.0,
        max_tilt_rad=math.radians(shape.max_tilt_deg),
        integrator_limit=shape.attitude_integrator_limit,
        feedforward=SEED_FEEDFORWARD,
    )


#: The mission step scenarios flown by :func:`mission_steps` (start hover at 10 m): name, waypoint offset (m).
MISSION_STEPS = (
    ("x 1 m", (1.0, 0.0, 0.0)),
    ("z 1.5 m", (0.0, 0.0, 1.5)),
    ("y 2 m + z 1 m", (0.0, 2.0, 1.0)),
    ("x 70 m leg", (70.0, 0.0, 0.0)),
)


def mission_steps(
    airframe: Airframe | None = None, gains: law.ControlGains | None = None, horizon_s: float = 18.0
):
    """Fly :data:`MISSION_STEPS` at once (pure rigid body, RK4, the discrete controller at its rate).

    Returns:
        One dict per scenario: ``name``, ``axis``, ``settling_time_s`` (2 % of the step), ``overshoot_pct``,
        ``max_speed_m_s`` and ``max_tilt_deg``.
    """
    import numpy as np

    from swarm.agents.step_metrics import overshoot_pct, settling_time
    from swarm.world import rigid_body as rb
    from verification.stability import simulate_nonlinear

    airframe = airframe or Airframe.preset("seed")
    gains = gains or law.ControlGains.preset(airframe.name)
    start = np.array([0.0, 0.0, 10.0])
    offsets = np.array([o for _, o in MISSION_STEPS])
    states = rb.hover_state(len(offsets), start)
    _, _, log = simulate_nonlinear(
        airframe, gains, states, law.Setpoint.position(start + offsets), horizon_s, record=True
    )
    x = np.array([entry[0] for entry in log])
    t = np.arange(len(x)) * gains.period_s
    rows = []
    for i, (name, off) in enumerate(MISSION_STEPS):
        axis = int(np.argmax(np.abs(off)))
        y = x[:, i, axis]
        rows.append(
            {
                "name": name,
                "axis": "xyz"[axis],
                "settling_time_s": float(settling_time(t, y, start[axis] + off[axis], start[axis])),
                "overshoot_pct": float(overshoot_pct(y, start[axis] + off[axis], start[axis])),
                "max_speed_m_s": float(np.linalg.norm(x[:, i, 6:9], axis=1).max()),
                "max_tilt_deg": float(np.degrees(np.abs(x[:, i, 3:5]).max())),
            }
        )
    return rows


if __name__ == "__main__":
    for row in mission_steps():
        print(row)
