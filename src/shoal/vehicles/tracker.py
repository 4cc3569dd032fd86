"""A constrained, jerk-limited position tracker: the stand-in for the MRS MPC tracker.

The paper passes each desired position to the MPC tracker of the MRS UAV system (per-axis
chain position-velocity-acceleration-jerk at 100 Hz, box limits on velocity, acceleration and
jerk). This model keeps what matters for the swarm: a third-order chain driven by jerk at the
physics rate, the same limits, and a well-damped response that lags the reference a little. It
is the default vehicle of the Gazebo-like scenarios because it stands for the tracker the paper
flew with, and its damping (not the swarm model's) decides whether the swarm oscillates. The
``"ideal"`` model (:mod:`shoal.vehicles.ideal`) stands for the paper's kinematic simulation.

Equations, for each agent (vectors in R^3, ``T`` the control period)

* Target trajectory of control step k, from the references ``p_ref_k`` (this step) and
  ``p_ref_{k-1}`` (the previous one; at the first step ``v_t = 0``)::

      v_t    = (p_ref_k - p_ref_{k-1}) / T
      p_t(t) = p_ref_k - v_t (t_{k+1} - t),      t_k <= t <= t_{k+1}

  a straight line that reaches ``p_ref_k`` at the next control step. If no new reference has
  come by ``t_{k+1}``, the target stops there (``p_t = p_ref_k``, ``v_t = 0``).
* Control law, evaluated at the start of each physics step and held over it::

      a_des = clamp_norm(K_p (p_t - p) + K_v (v_t - v), max_acceleration)
      j     = clip(K_a (a_des - a), -max_jerk, max_jerk)        (per axis)

  Unconstrained, the position error obeys ``e''' + K_a e'' + K_a K_v e' + K_a K_p e = 0``,
  stable when ``K_a K_v > K_p`` (Routh-Hurwitz, checked by
  :class:`~shoal.vehicles.base.VehicleConfig`). The default gains ``K_p = 3 1/s^2``,
  ``K_v = 3 1/s``, ``K_a = 9 1/s`` place all three poles at ``s = -3 1/s``: critically
  damped, no overshoot for references within the limits.
* Integration over the physics step ``dt`` with constant jerk (exact for the chain)::

      a1 = a + j dt,   v1 = v + a dt + j dt^2 / 2,   p1 = p + v dt + a dt^2 / 2 + j dt^3 / 6

  then ``|a1| <= max_acceleration`` and ``|v1| <= max_speed`` (vector norms). The
  acceleration bound is met by moving ``a1`` onto the acceleration ball and shortening the
  jerk where that moved it too far, so the jerk stays within its per-axis box; the speed bound
  projects ``v1`` onto the speed ball, the position then integrating the straight-line
  velocity of the step.

The clamps make the loop nonlinear for large steps of the reference: the tracker then flies at
the limits and brakes on the linear law, which with ``K_p / K_v = 1 1/s`` can hold the
braking line ``v = (K_p / K_v) e`` up to ``max_acceleration / (K_p / K_v)`` = 2 m/s with the
defaults; faster presets overshoot a little unless the gains are slowed.

Not modelled: the MPC's horizon (it anticipates nothing beyond the current target line),
attitude dynamics and the vertical axis's different limits.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from shoal.vehicles.base import Array, Vehicle, VehicleConfig, VehicleState, clamp_norm

__all__ = ["TrackerVehicle"]

# Below this (s), what is left of a control period is rounding from summing physics steps.
_TIME_EPS = 1e-12


def _segment_in_ball(start: Array, delta: Array, radius: float) -> Array:
    """Largest ``s`` in [0, 1] per row with ``|start + s delta| <= radius``.

    ``start`` (N, 3) m/s^2, ``delta`` (N, 3) m/s^2. A row whose start is already outside the
    ball (a state handed in beyond the limit) keeps its full ``delta``.
    """
    a = np.einsum("ij,ij->i", delta, delta)
    b = np.einsum("ij,ij->i", start, delta)
    c = np.einsum("ij,ij->i", start, start) - radius**2  # <= 0 inside the ball
    disc = np.maximum(b * b - a * c, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(a > 0.0, (-b + np.sqrt(disc)) / a, 1.0)
    return np.where(c > 0.0, 1.0, np.clip(s, 0.0, 1.0))


class TrackerVehicle(Vehicle):
    """Jerk-limited third-order position tracker (see the module docstring).

    Parameters
    ----------
    config : VehicleConfig
        Limits ``max_speed`` m/s, ``max_acceleration`` m/s^2, ``max_jerk`` m/s^3 and gains
        ``position_gain`` 1/s^2, ``velocity_gain`` 1/s, ``acceleration_gain`` 1/s.
    n : int
        Number of agents N.
    """

    def __init__(self, config: VehicleConfig, n: int) -> None:
        super().__init__(config, n)
        self._ref: Array | None = None  # p_ref_k, m
        self._v_target = np.zeros((self.n, 3))  # v_t, m/s
        self._remaining = 0.0  # t_{k+1} - t, s

    def set_reference(
        self, state: VehicleState, reference: ArrayLike, control_period: float
    ) -> None:
        """Start the straight-line target from the previous reference to ``reference``.

        See :meth:`Vehicle.set_reference`; ``reference`` (N, 3) m, ``control_period`` T s.
        """
        t = float(control_period)
        ref = np.array(reference, dtype=float).reshape(state.position.shape)
        if self._ref is None or self._ref.shape != ref.shape:
            self._v_target = np.zeros_like(ref)
        else:
            self._v_target = (ref - self._ref) / t
        self._ref = ref
        self._remaining = t

    def target(self, state: VehicleState) -> tuple[Array, Array]:
        """Target position (N, 3) m and velocity (N, 3) m/s at the current time.

        Before the first reference the target is the current state held still.
        """
        if self._ref is None:
            return state.position, np.zeros_like(state.position)
        if self._remaining > _TIME_EPS:
            return self._ref - self._v_target * self._remaining, self._v_target
        return self._ref, np.zeros_like(self._ref)

    def step(self, state: VehicleState, dt: float) -> VehicleState:
        """One physics step of ``dt`` s (see :meth:`Vehicle.step`)."""
        cfg = self.config
        amax, jmax = cfg.max_acceleration, cfg.max_jerk
        p, v, a = state.position, state.velocity, state.acceleration
        p_t, v_t = self.target(state)
        self._remaining = max(0.0, self._remaining - dt)

        a_des = clamp_norm(cfg.position_gain * (p_t - p) + cfg.velocity_gain * (v_t - v), amax)
        da = np.clip(cfg.acceleration_gain * (a_des - a), -jmax, jmax) * dt
        # Keep |a1| <= amax with the jerk still in its box: slide along the ball (projection),
        # re-clip the change per axis, and shorten it if that left the ball again.
        da = np.clip(clamp_norm(a + da, amax) - a, -jmax * dt, jmax * dt)
        da = da * _segment_in_ball(a, da, amax)[:, None]
        j = da / dt
        a1 = a + da
        v_free = v + a * dt + 0.5 * da * dt
        v1 = clamp_norm(v_free, cfg.max_speed)
        p_free = p + v * dt + 0.5 * a * dt**2 + j * dt**3 / 6.0
        over = np.linalg.norm(v_free, axis=1) > cfg.max_speed
        p1 = np.where(over[:, None], p + 0.5 * (v + v1) * dt, p_free)
        return VehicleState(position=p1, velocity=v1, acceleration=a1)
