"""The ideal vehicle: the paper's kinematic simulation.

Each agent flies the constant acceleration that takes it from its current position ``p`` and
velocity ``v`` to the desired position ``p_ref`` in exactly one control period ``T``::

    a = clamp_norm(2 (p_ref - p - v T) / T^2, max_acceleration)

held for the control period and integrated exactly at the physics rate (``v += a dt``,
``p += v_old dt + a dt^2 / 2``). When no limit binds the agent is at ``p_ref`` at the next
control step, as in the paper's simulation of the swarm model. The speed norm is clamped to
``max_speed``: the velocity at the end of a physics step is projected onto the speed ball and
the position integrates the straight-line velocity between the two ends, so the position stays
the integral of the velocity and ``|a| <= max_acceleration`` still holds (the projection onto a
ball does not lengthen the velocity change). If the control period ends and no new reference
has come, the agent coasts at constant velocity.

The physics step is implemented once, compiled, in :mod:`shoal.world.vehicles.kernels`
(:func:`~shoal.world.vehicles.kernels.ideal_steps`); :meth:`IdealVehicle.step` and
:meth:`IdealVehicle.advance` call it.

This is the model of the large-swarm experiments; it has no attitude or tracker lag. The
Gazebo-like scenarios use :class:`~shoal.world.vehicles.tracker.TrackerVehicle` instead.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from pydantic import Field

from shoal.world.vehicles import kernels
from shoal.world.vehicles.base import Array, Vehicle, VehicleLimits, VehicleState, clamp_norm

__all__ = ["IdealConfig", "IdealVehicle"]

_TIME_EPS = kernels.TIME_EPS


class IdealConfig(VehicleLimits):
    """Settings of the ideal vehicle (``model: ideal``): the limits only."""

    model: Literal["ideal"] = Field(
        "ideal", description="vehicle model 'ideal': the paper's kinematic simulation [-]"
    )


class IdealVehicle(Vehicle):
    """Constant acceleration per control period, reaching the reference unless clamped.

    Parameters
    ----------
    config : IdealConfig
        Limits ``max_speed`` m/s and ``max_acceleration`` m/s^2.
    n : int
        Number of agents N.
    """

    config_class = IdealConfig
    config: IdealConfig

    def __init__(self, config: IdealConfig, n: int) -> None:
        super().__init__(config, n)
        self._accel = np.zeros((self.n, 3))  # commanded acceleration, m/s^2
        self._remaining = 0.0  # time left of the current control period, s

    def set_reference(
        self, state: VehicleState, reference: ArrayLike, control_period: float
    ) -> None:
        """Command ``a = clamp_norm(2 (p_ref - p - v T) / T^2, max_acceleration)``.

        See :meth:`Vehicle.set_reference`; ``reference`` (N, 3) m, ``control_period`` T s.
        """
        t = float(control_period)
        ref = np.asarray(reference, dtype=float).reshape(state.position.shape)
        a = 2.0 * (ref - state.position - state.velocity * t) / t**2
        self._accel = clamp_norm(a, self.config.max_acceleration)
        self._remaining = t

    def step(self, state: VehicleState, dt: float) -> VehicleState:
        """One physics step of ``dt`` s (see :meth:`Vehicle.step`)."""
        return self.advance(state, dt, 1)

    def advance(
        self, state: VehicleState, dt: float, steps: int, altitude: Array | None = None
    ) -> VehicleState:
        """``steps`` physics steps in one compiled call (see :meth:`Vehicle.advance`)."""
        p, v, a, planar, alt = kernels.kernel_inputs(state, altitude)
        self._remaining = kernels.ideal_steps(
            p, v, a, self._accel, float(self._remaining), float(dt), int(steps), _TIME_EPS,
            self.config.max_speed, planar, alt,
        )  # fmt: skip
        return VehicleState(position=p, velocity=v, acceleration=a)
