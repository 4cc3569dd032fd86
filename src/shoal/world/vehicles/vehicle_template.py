"""Template of a vehicle model: copy this file to add one.

A vehicle model turns the controller's desired positions into motion of all N agents. This
template is a complete, working model (a first-order velocity follower) so that a copy runs
before it is changed; it is not registered, so scenarios cannot name it.

Adding a model ``<name>``
-------------------------
1. Copy this file to ``src/shoal/world/vehicles/<name>.py``; rename :class:`TemplateConfig` and
   :class:`TemplateVehicle`, set the tag (``model: Literal["<name>"] = Field("<name>", ...)``),
   replace the settings and the physics, and rewrite this docstring (equations, units,
   what the model does not model).
2. Add its line to :mod:`shoal.world.vehicles.registry`:
   ``VEHICLES.register("shoal.world.vehicles.<name>:<Name>Vehicle")``. Scenarios then take
   ``swarm.vehicle: {model: <name>, ...}``. (Code outside the package calls
   :func:`~shoal.world.vehicles.registry.register_vehicle` with the class instead.)
3. Write ``tests/test_vehicle_<name>.py``: the limits at every physics step, that ``step``
   does not mutate its input, the (N, 3) shapes for N = 0, 1, 1000, that ``advance`` equals
   repeated ``step``, and what is particular to the model (``tests/test_vehicles.py`` has
   these checks for the shipped models and for this template).

Nothing else changes: the simulator reads only this interface.

Inputs and outputs (all agents at once, world frame)
----------------------------------------------------
Configuration (:class:`TemplateConfig`, validated from ``swarm.vehicle``):

* ``model`` [-]: the tag; ``max_speed`` m/s and ``max_acceleration`` m/s^2: bounds on the
  vector norms ``|v|`` and ``|a|`` that the model must keep at every physics step (the
  interferers' limits are derived from them too);
* the model's own settings, here ``time_constant`` s.

Constructor ``TemplateVehicle(config, n)``: the configuration and the number of agents N.

:meth:`~TemplateVehicle.set_reference` ``(state, reference, control_period)``, once per
control step:

* ``state`` (:class:`~shoal.world.vehicles.base.VehicleState`): ``position`` (N, 3) m,
  ``velocity`` (N, 3) m/s, ``acceleration`` (N, 3) m/s^2 now (read only);
* ``reference`` (N, 3) m: where each agent should be at the next control step;
* ``control_period`` s: time to the next control step.

It returns nothing; the model keeps what it needs until the next call.

:meth:`~TemplateVehicle.step` ``(state, dt)``, once per physics step ``dt`` s: returns the
new :class:`~shoal.world.vehicles.base.VehicleState` at ``t + dt`` (new arrays, ``state`` not
modified). :meth:`~shoal.world.vehicles.base.Vehicle.advance` ``(state, dt, steps, altitude)``
runs ``steps`` of them and pins z to ``altitude`` (N,) m in 2-D scenarios, and
:meth:`~shoal.world.vehicles.base.Vehicle.follow` ``(state, reference, control_period, dt,
steps, altitude)`` (what the simulator calls, once per control period) is ``set_reference``
then ``advance``; override them only for speed, with the same results (the shipped models
run ``advance`` compiled, the tracker ``follow`` in one call,
:mod:`shoal.world.vehicles.kernels`).

The template's model
--------------------
Each control step sets the velocity command that reaches the reference in one control
period, ``v_cmd = (p_ref - p) / T``. Each physics step::

    a  = clamp_norm((v_cmd - v) / max(tau, dt), max_acceleration)
    v1 = clamp_norm(v + a dt, max_speed)
    p1 = p + (v + v1) dt / 2,      a1 = (v1 - v) / dt

``|a1| <= max_acceleration`` holds because projecting onto the speed ball does not lengthen
the change of velocity. Before the first reference ``v_cmd = 0`` (the agents brake).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from pydantic import Field

from shoal.world.vehicles.base import Vehicle, VehicleLimits, VehicleState, clamp_norm

__all__ = ["TemplateConfig", "TemplateVehicle"]


class TemplateConfig(VehicleLimits):
    """Settings of the template model: the shared limits and its own ``time_constant``.

    Every field has a default and a description ending in its unit in brackets.
    """

    model: Literal["template"] = Field(
        "template", description="vehicle model 'template': first-order velocity follower [-]"
    )
    time_constant: float = Field(
        0.5, gt=0, description="tau, time for the velocity to follow its command [s]"
    )


class TemplateVehicle(Vehicle):
    """First-order velocity follower (see the module docstring).

    Parameters
    ----------
    config : TemplateConfig
        Limits ``max_speed`` m/s, ``max_acceleration`` m/s^2 and ``time_constant`` s.
    n : int
        Number of agents N.
    """

    config_class = TemplateConfig
    config: TemplateConfig

    def __init__(self, config: TemplateConfig, n: int) -> None:
        super().__init__(config, n)
        self._v_cmd = np.zeros((self.n, 3))  # velocity command, m/s

    def set_reference(
        self, state: VehicleState, reference: ArrayLike, control_period: float
    ) -> None:
        """Command ``v_cmd = (reference - position) / control_period``.

        See :meth:`Vehicle.set_reference`; ``reference`` (N, 3) m, ``control_period`` s.
        """
        ref = np.asarray(reference, dtype=float).reshape(state.position.shape)
        self._v_cmd = (ref - state.position) / float(control_period)

    def step(self, state: VehicleState, dt: float) -> VehicleState:
        """One physics step of ``dt`` s (see :meth:`Vehicle.step`)."""
        cfg = self.config
        v = state.velocity
        a = clamp_norm((self._v_cmd - v) / max(cfg.time_constant, dt), cfg.max_acceleration)
        v1 = clamp_norm(v + a * dt, cfg.max_speed)
        return VehicleState(
            position=state.position + 0.5 * (v + v1) * dt,
            velocity=v1,
            acceleration=(v1 - v) / dt,
        )
