"""Drake systems wrapping the pure control law of :mod:`swarm.agents.control`.

* :class:`DiscreteCascadedController`: the digital controller as flown: a periodic discrete update at the
  controller rate (default 100 Hz) that runs :func:`swarm.agents.control.step` for all N drones at once and
  holds the rotor commands until the next update (zero-order hold).
* :data:`ContinuousCascadedController_`: the continuous-time equivalent (integrators and derivative filters as
  ODEs, :func:`swarm.agents.control.continuous_dynamics`), templated on the scalar type so that
  ``pydrake.systems.primitives.Linearize`` can differentiate a closed loop that contains it.

Ports (both): ``drone_states`` in (N x 12 stacked, the layout of :mod:`swarm.world.rigid_body`),
``rotor_speed_commands`` out (N x 4, rad/s). The discrete one also has a ``setpoint`` input
(N x :data:`~swarm.agents.control.SETPOINT_SIZE`, :meth:`Setpoint.to_vector`) and an optional ``mass_kg`` input
(N: each drone's current total mass, airframe plus payload; left unconnected it is the airframe's mass); the
continuous one takes its (constant) setpoint and masses at construction.
"""

from __future__ import annotations

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import BasicVector, BasicVector_, LeafSystem, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from swarm.agents import control as law
from swarm.world.rigid_body import STATE_SIZE


class DiscreteCascadedController(LeafSystem):
    """The cascaded PID law for N drones, updated periodically at ``gains.rate_hz``.

    Discrete state: the controller state (:meth:`ControllerState.to_vector`) followed by the held commands.
    """

    def __init__(self, gains: law.ControlGains, params: law.ControlParams, n: int) -> None:
        super().__init__()
        self.gains, self.params, self.n = gains, params, n
        self._states = self.DeclareVectorInputPort("drone_states", BasicVector(n * STATE_SIZE))
        self._setpoint = self.DeclareVectorInputPort("setpoint", BasicVector(n * law.SETPOINT_SIZE))
        self._mass = self.DeclareVectorInputPort("mass_kg", BasicVector(n))
        initial = np.concatenate(
            [law.ControllerState.zeros(n).to_vector(), np.tile(params.trim_rotor_speed_rad_s, n)]
        )
        self._ns = n * law.CONTROLLER_STATE_SIZE
        self._xd = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(gains.period_s, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "rotor_speed_commands", BasicVector(4 * n), self._output, prerequisites_of_calc={self.xd_ticket()}
        )

    def _update(self, context, discrete_state) -> None:
        x = context.get_discrete_state(self._xd).get_value()
        cstate = law.ControllerState.from_vector(x[: self._ns], self.n)
        states = self._states.Eval(context).reshape(self.n, STATE_SIZE)
        sp = law.Setpoint.from_vector(self._setpoint.Eval(context), self.n)
        mass = np.asarray(self._mass.Eval(context)) if self._mass.HasValue(context) else None
        new, cmd = law.step(self.gains, self.params, cstate, states, sp, mass_kg=mass)
        discrete_state.get_mutable_vector(self._xd).SetFromVector(
            np.concatenate([new.to_vector(), cmd.reshape(-1)])
        )

    def _output(self, context, output) -> None:
        output.SetFromVector(context.get_discrete_state(self._xd).get_value()[self._ns :])

    def controller_state(self, context) -> law.ControllerState:
        """The controller state held in ``context``."""
        return law.ControllerState.from_vector(
            context.get_discrete_state(self._xd).get_value()[: self._ns], self.n
        )


@TemplateSystem.define("ContinuousCascadedController_", T_list=(float, AutoDiffXd))
def ContinuousCascadedController_(T):  # noqa: N802 (Drake's template naming)
    class Impl(LeafSystem_[T]):
        """Continuous-time equivalent of the law (state: integrators then filters, N x 8)."""

        def _construct(self, gains, params, setpoint, mass_kg=None, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.gains, self.params, self.setpoint = gains, params, setpoint
            self.mass_kg = None if mass_kg is None else np.asarray(mass_kg, dtype=float).reshape(setpoint.n)
            n = self.n = setpoint.n
            if np.any(setpoint.mode == int(law.Mode.VELOCITY)):
                raise ValueError("the continuous-time equivalent supports position and attitude modes only")
            self._states = self.DeclareVectorInputPort("drone_states", BasicVector_[T](n * STATE_SIZE))
            self.DeclareContinuousState(8 * n)
            self.DeclareVectorOutputPort("rotor_speed_commands", BasicVector_[T](4 * n), self._output)

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self, other.gains, other.params, other.setpoint, other.mass_kg, converter=converter
            )

        def _split(self, context):
            x = context.get_continuous_state_vector().CopyToVector().reshape(self.n, 8)
            states = self._states.Eval(context).reshape(self.n, STATE_SIZE)
            return x[:, :4], x[:, 4:], states

        def DoCalcTimeDerivatives(self, context, derivatives):  # noqa: N802 (Drake override)
            integ, filt, states = self._split(context)
            _, d_int, d_filt = law.continuous_dynamics(
                self.gains, self.params, integ, filt, states, self.setpoint, mass_kg=self.mass_kg
            )
            derivatives.get_mutable_vector().SetFromVector(
                np.concatenate([d_int, d_filt], axis=1).reshape(-1)
            )

        def _output(self, context, output):
            integ, filt, states = self._split(context)
            cmd, _, _ = law.continuous_dynamics(
                self.gains, self.params, integ, filt, states, self.setpoint, mass_kg=self.mass_kg
            )
            output.SetFromVector(cmd.reshape(-1))

    return Impl


ContinuousCascadedController = ContinuousCascadedController_[None]
