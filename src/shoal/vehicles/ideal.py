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

This is the model of the large-swarm experiments; it has no attitude or tracker lag. The
Gazebo-like scenarios use :class:`~shoal.vehicles.tracker.TrackerVehicle` instead.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from shoal.vehicles.base import Vehicle, VehicleConfig, VehicleState, clamp_norm

__all__ = ["IdealVehicle"]

# Below this (s), what is left of a control period is rounding from summing physics steps.
_TIME_EPS = 1e-12


class IdealVehicle(Vehicle):
    """Constant acceleration per control period, reaching the reference unless clamped.

    Parameters
    ----------
    config : VehicleConfig
        Uses ``max_speed`` (m/s) and ``max_acceleration`` (m/s^2); gains and jerk unused.
    n : int
        Number of agents N.
    """

    def __init__(self, config: VehicleConfig, n: int) -> None:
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
        vmax = self.config.max_speed
        p, v = state.position, state.velocity
        # Part of the step still inside the control period (constant a), the rest coasts.
        t1 = min(dt, self._remaining) if self._remaining > _TIME_EPS else 0.0
        self._remaining = max(0.0, self._remaining - dt)

        v_free = v + self._accel * t1
        v1 = clamp_norm(v_free, vmax)
        clamped = np.linalg.norm(v_free, axis=1) > vmax
        # Trapezoid: exact for the constant (possibly reduced) acceleration of the segment.
        p1 = p + 0.5 * (v + v1) * t1 + v1 * (dt - t1)
        if t1 > 0.0:
            a_seg = np.where(clamped[:, None], (v1 - v) / t1, self._accel)
        else:
            a_seg = np.zeros_like(v)
        return VehicleState(position=p1, velocity=v1, acceleration=a_seg * (t1 / dt))
