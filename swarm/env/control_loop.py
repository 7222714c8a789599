"""The fleet's controllers and an env step's control periods: setpoints in, rotor speeds out.

:class:`FleetControl` holds one controller per airframe group (:func:`swarm.env.builder.make_controllers`),
their states and the velocity the IMU differences. :meth:`FleetControl.run` flies the ``K`` control periods of
one env step. With the compiled controller (the default) in compiled calls
(:class:`swarm.env.fleet_loop.FusedControlLoop`): on the fast path the whole step in one (clock stage
``control_loop``), on the Drake path one call for the fleet's controllers and one for its sensors around each
period's ``advance``. Otherwise (the numpy controller, or ``fused = False``) period by period
(:meth:`FleetControl.period`, the reference the fused calls are held equal to by ``tests/test_fleet_loop.py``):
controller on the navigation solution (or the truth), physics, then the IMU sample and the INS strapdown.
``threads`` of numba's threads run the fast path's compiled call, its drones shared among them
(:func:`swarm.jit.fleet_threads`; the same result for any count).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from swarm.env.actions import take
from swarm.env.builder import WorldModel, make_controllers
from swarm.env.fleet_loop import FusedControlLoop
from swarm.jit import fleet_threads
from swarm.world.state import STATE


class FleetControl:
    """See the module docstring. ``truth_feedback``: the controllers fly on the true state (control studies);
    ``threads``: numba's threads for the fast path's compiled call (0: every one, :func:`swarm.jit.max_threads`)."""

    def __init__(
        self, world: WorldModel, rate_hz: float, periods: int, truth_feedback: bool = False, threads: int = 1
    ) -> None:
        self.world, self.periods, self.dt_s = world, int(periods), 1.0 / float(rate_hz)
        self.truth_feedback, self.threads = bool(truth_feedback), int(threads)
        self.controllers = make_controllers(world, rate_hz)
        self.fused = True  # the compiled call where it applies (False: always the per-period reference)
        self._kernel: FusedControlLoop | bool | None = None
        self.cstate: dict = {}
        self.last_velocity = np.zeros((world.n, 3))

    def reset(self, velocity_m_s: np.ndarray) -> None:
        """Fresh controller states; ``velocity_m_s`` (N, 3) the fleet's true velocity now."""
        self.cstate = {
            name: c.initial_state(len(self.world.groups[name])) for name, c in self.controllers.items()
        }
        self.last_velocity = np.ascontiguousarray(velocity_m_s, dtype=float).copy()

    def disarm(self, rows: np.ndarray) -> None:
        """Re-initialise the controllers of the drones in ``rows`` (N,) (disarmed: no integrator wind-up)."""
        for name, idx in self.world.groups.items():
            if rows[idx].any():
                self.cstate[name] = _reset_rows(self.cstate[name], rows[idx])

    def run(self, physics, perception, sp, mass_kg, off, rotor_failed, alive, t0_s: float, clock):
        """The step's periods from mission time ``t0_s``; returns the (K, N, 4) rotor speeds at their ends and
        the mission time at the end of the last one.

        ``sp`` the fleet's setpoints, ``mass_kg`` (N,) with cargo, ``off`` (N,) motors off, ``rotor_failed``
        (N,) rotor 0 dead, ``alive`` (N,), ``clock`` the env's :class:`~swarm.env.clock.StageClock`.
        """
        if self.fused and self._kernel is None:
            self._kernel = (
                FusedControlLoop.build(physics, self.controllers, self.world.groups, self.world.n) or False
            )
        times, t = [], t0_s
        for _ in range(self.periods):  # the mission clock adds up period by period
            t = t + self.dt_s
            times.append(t)
        if not (self.fused and self._kernel):
            sp_groups = {name: take(sp, idx) for name, idx in self.world.groups.items()}
            speeds = [self.period(physics, perception, sp_groups, mass_kg, off, rotor_failed, alive, t, clock)
                      for t in times]  # fmt: skip
            return np.stack(speeds), times[-1]
        args = (physics, perception, self.cstate, sp, mass_kg, off, rotor_failed, alive, self.last_velocity, times,
                self.dt_s, self.truth_feedback, clock)  # fmt: skip
        if self._kernel.external:  # the Drake path: no parallel kernel to give threads to
            return self._kernel.run(*args), times[-1]
        with fleet_threads(self.threads):
            return self._kernel.run(*args), times[-1]

    def position(self, states: np.ndarray, perception) -> np.ndarray:
        """(N, 3) the position the controllers fly on: the INS's estimate, or the true ``states`` (N, 12)."""
        return states[:, STATE.position].copy() if self.truth_feedback else perception.ins.position_m.copy()

    def period(
        self, physics, perception, sp_groups, mass_kg, off, rotor_failed, alive, t_end_s, clock
    ) -> np.ndarray:
        """One controller period for the whole fleet, ending at ``t_end_s``; the rotor speeds at its end."""
        states = physics.states()
        clock.lap("physics")
        fb = states if self.truth_feedback else perception.feedback(states)
        cmd = np.zeros((self.world.n, 4))
        for name, idx in self.world.groups.items():
            self.cstate[name], cmd[idx] = self.controllers[name].step(
                self.cstate[name], fb[idx], sp_groups[name], mass_kg=mass_kg[idx]
            )
        cmd[off] = 0.0
        cmd[rotor_failed, 0] = 0.0
        clock.lap("controller")
        physics.advance(t_end_s, cmd)
        new = physics.states()
        speeds = physics.rotor_speeds()
        clock.lap("physics")
        accel = (new[:, STATE.velocity] - self.last_velocity) / self.dt_s
        self.last_velocity = np.ascontiguousarray(new[:, STATE.velocity], dtype=float).copy()
        perception.integrate(new, accel, self.dt_s, t_end_s, alive)
        clock.lap("sensors")
        return speeds


def _reset_rows(cstate, rows: np.ndarray):
    """A fleet controller state with the rows of ``rows`` (disarmed drones) re-initialised."""
    fresh = type(cstate).zeros(len(rows))
    fields = {}
    for f in dataclasses.fields(cstate):
        old, new = np.asarray(getattr(cstate, f.name)), np.asarray(getattr(fresh, f.name))
        fields[f.name] = np.where(rows.reshape((-1,) + (1,) * (old.ndim - 1)), new, old)
    return type(cstate)(**fields)
