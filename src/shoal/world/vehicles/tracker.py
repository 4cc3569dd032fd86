"""A constrained, jerk-limited position tracker: the stand-in for the MRS MPC tracker.

The paper passes each desired position to the MPC tracker of the MRS UAV system (per-axis
chain position-velocity-acceleration-jerk at 100 Hz, box limits on velocity, acceleration and
jerk). This model keeps what matters for the swarm: a third-order chain driven by jerk at the
physics rate, the same limits, and a well-damped response that lags the reference a little. It
is the default vehicle of the Gazebo-like scenarios because it stands for the tracker the paper
flew with, and its damping (not the swarm model's) decides whether the swarm oscillates. The
``"ideal"`` model (:mod:`shoal.world.vehicles.ideal`) stands for the paper's kinematic simulation.

Equations, for each agent (vectors in R^3, ``T`` the control period)

* Target trajectory of control step k. The controller's desired position
  ``p_ref = p_k + v_k T + 1/2 a T^2`` (paper eq. desiredPosition) implies a constant
  acceleration over the period; the tracker recovers it from its own state ``(p_k, v_k)`` at
  the reference time and follows the arc it defines, less a linear damping ``c``::

      a_k    = 2 (p_ref - p_k - v_k T) / T^2 - c v_k
      p_t(t) = p_k + v_k tau + a_k tau^2 / 2,   v_t(t) = v_k + a_k tau,   tau = t - t_k

  With ``c = 0`` and no limit binding this is the ideal vehicle's motion: the agent reaches
  ``p_ref`` at ``t_{k+1}``. The damping ``c`` (1/s, ``TrackerConfig.damping``) stands for what
  the MPC tracker does with a reference *point*: it plans to stop there, so on a stream of
  references it bleeds velocity. It is the only damping of the whole loop (the swarm model
  has none of its own besides alignment), which is why it is a documented, calibrated
  parameter (``docs/calibration.md``). If no new reference has come by ``t_{k+1}``, the target
  stops at the end of the arc (``v_t = 0``).
* Control law, evaluated at the start of each physics step and held over it::

      a_des = clamp_norm(a_k + K_p (p_t - p) + K_v (v_t - v), max_acceleration)
      j     = clip(K_a (a_des - a), -max_jerk, max_jerk)        (per axis)

  Unconstrained, the position error obeys ``e''' + K_a e'' + K_a K_v e' + K_a K_p e = 0``,
  stable when ``K_a K_v > K_p`` (Routh-Hurwitz, checked by
  :class:`TrackerConfig`). The default gains ``K_p = 3 1/s^2``,
  ``K_v = 3 1/s``, ``K_a = 9 1/s`` place all three poles at ``s = -3 1/s``: critically
  damped, no overshoot for references within the limits.
* Integration over the physics step ``dt`` with constant jerk (exact for the chain)::

      a1 = a + j dt,   v1 = v + a dt + j dt^2 / 2,   p1 = p + v dt + a dt^2 / 2 + j dt^3 / 6

  then ``|a1| <= max_acceleration`` and ``|v1| <= max_speed`` (vector norms). The
  acceleration bound is met by moving ``a1`` onto the acceleration ball and shortening the
  jerk where that moved it too far, so the jerk stays within its per-axis box; the speed bound
  projects ``v1`` onto the speed ball, the position then integrating the straight-line
  velocity of the step.

The physics step is implemented once, compiled, in :mod:`shoal.world.vehicles.kernels`
(:func:`~shoal.world.vehicles.kernels.tracker_steps`, the target arc in
:func:`~shoal.world.vehicles.kernels.tracker_target`); :meth:`TrackerVehicle.step` and
:meth:`TrackerVehicle.advance` call it.

The clamps make the loop nonlinear for large steps of the reference: the tracker then flies at
the limits and brakes on the linear law, which with ``K_p / K_v = 1 1/s`` can hold the
braking line ``v = (K_p / K_v) e`` up to ``max_acceleration / (K_p / K_v)`` = 2 m/s with the
defaults; faster presets overshoot a little unless the gains are slowed.

Not modelled: the MPC's horizon (it anticipates nothing beyond the current target line),
attitude dynamics and the vertical axis's different limits.
"""

from __future__ import annotations

from typing import Literal, Self

import numpy as np
from numpy.typing import ArrayLike
from pydantic import Field, model_validator

from shoal.world.vehicles import kernels
from shoal.world.vehicles.base import Array, Vehicle, VehicleLimits, VehicleState

__all__ = ["TrackerConfig", "TrackerVehicle"]

_TIME_EPS = kernels.TIME_EPS


class TrackerConfig(VehicleLimits):
    """Settings of the tracker (``model: tracker``, the default): limits, damping, gains.

    The gains set the closed loop ``s^3 + K_a s^2 + K_a K_v s + K_a K_p`` of the position
    error (see the module docstring); Routh-Hurwitz requires ``K_v K_a > K_p``, which is
    checked here. The defaults put all three poles at ``s = -3 1/s`` (critically damped: no
    overshoot for small steps, 2 % settling in about 2.5 s).
    """

    model: Literal["tracker"] = Field(
        "tracker",
        description="vehicle model 'tracker': constrained jerk-limited position tracker, "
        "stands for the MRS MPC tracker [-]",
    )
    max_jerk: float = Field(
        20.0,
        gt=0,
        le=10_000.0,
        description="bound on each axis of the jerk [m/s^3]; at most 10,000 (the acceleration "
        "bound reached in 10 ms)",
    )
    damping: float = Field(
        0.5,
        ge=0,
        le=100.0,
        description="c, velocity damping of the tracker: what an MPC that plans to stop at "
        "each reference point bleeds from the velocity [1/s]; at most 100 (stopped in 10 ms)",
    )
    position_gain: float = Field(
        3.0,
        gt=0,
        le=1000.0,
        description="K_p, position error to desired acceleration [1/s^2]; at most 1000",
    )
    velocity_gain: float = Field(
        3.0,
        gt=0,
        le=1000.0,
        description="K_v, velocity error to desired acceleration [1/s]; at most 1000",
    )
    acceleration_gain: float = Field(
        9.0,
        gt=0,
        le=1000.0,
        description="K_a, acceleration error to jerk, inverse time constant of the "
        "acceleration response [1/s]; at most 1000 (a 1 ms response: no UAV's rotors are "
        "faster, and no physics step resolves it)",
    )

    @model_validator(mode="after")
    def _stable(self) -> Self:
        kp, kv, ka = self.position_gain, self.velocity_gain, self.acceleration_gain
        if kv * ka <= kp:
            raise ValueError(
                f"position_gain={kp}, velocity_gain={kv}, acceleration_gain={ka}: the "
                "tracker is unstable; Routh-Hurwitz requires "
                f"velocity_gain * acceleration_gain > position_gain (here {kv * ka:g} <= "
                f"{kp:g})"
            )
        return self


class TrackerVehicle(Vehicle):
    """Jerk-limited third-order position tracker (see the module docstring).

    Parameters
    ----------
    config : TrackerConfig
        Limits ``max_speed`` m/s, ``max_acceleration`` m/s^2, ``max_jerk`` m/s^3, damping
        ``damping`` 1/s and gains ``position_gain`` 1/s^2, ``velocity_gain`` 1/s,
        ``acceleration_gain`` 1/s.
    n : int
        Number of agents N.
    """

    config_class = TrackerConfig
    config: TrackerConfig

    def __init__(self, config: TrackerConfig, n: int) -> None:
        super().__init__(config, n)
        self._p0: Array | None = None  # p_k, m
        self._v0 = np.zeros((self.n, 3))  # v_k, m/s
        self._a = np.zeros((self.n, 3))  # a_k, m/s^2
        self._elapsed = 0.0  # t - t_k, s
        self._period = 0.0  # T, s

    def set_reference(
        self, state: VehicleState, reference: ArrayLike, control_period: float
    ) -> None:
        """Start the arc that reaches ``reference`` at the next control step.

        See :meth:`Vehicle.set_reference`; ``reference`` (N, 3) m, ``control_period`` T s.
        """
        t = float(control_period)
        ref = np.asarray(reference, dtype=float).reshape(state.position.shape)
        if self._p0 is None or self._p0.shape != ref.shape:
            # the arc's buffers, the tracker's own: written in place, step after step
            self._p0, self._v0, self._a = (np.empty(ref.shape) for _ in range(3))
        kernels.tracker_arc_into(
            state.position, state.velocity, ref, t, float(self.config.damping), self._p0,
            self._v0, self._a,
        )  # fmt: skip
        self._elapsed = 0.0
        self._period = t

    def target(self, state: VehicleState) -> tuple[Array, Array, Array]:
        """Target position (N, 3) m, velocity m/s and feed-forward acceleration m/s^2 now.

        Before the first reference the target is the current state held still; after the end
        of a period without a new reference, the end of the arc held still.
        """
        if self._p0 is None:
            zero = np.zeros_like(state.position)
            return state.position, zero, zero
        return kernels.tracker_target(
            state.position, self._p0, self._v0, self._a, self._elapsed, self._period, _TIME_EPS
        )

    def step(self, state: VehicleState, dt: float) -> VehicleState:
        """One physics step of ``dt`` s (see :meth:`Vehicle.step`)."""
        return self.advance(state, dt, 1)

    def follow(
        self, state: VehicleState, reference: ArrayLike, control_period: float, dt: float,
        steps: int, altitude: Array | None = None,
    ) -> VehicleState:  # fmt: skip
        """:meth:`set_reference` and :meth:`advance` in one compiled call
        (:func:`~shoal.world.vehicles.kernels.tracker_follow`; see :meth:`Vehicle.follow`)."""
        t = float(control_period)
        ref = np.asarray(reference, dtype=float).reshape(state.position.shape)
        if self._p0 is None or self._p0.shape != ref.shape:
            self._p0, self._v0, self._a = (np.empty(ref.shape) for _ in range(3))
        cfg = self.config
        p, v, a, planar, alt = kernels.kernel_inputs(state, altitude)
        self._elapsed = kernels.tracker_follow(
            p, v, a, ref, float(cfg.damping), self._p0, self._v0, self._a, t, float(dt),
            int(steps), _TIME_EPS, cfg.position_gain, cfg.velocity_gain, cfg.acceleration_gain,
            cfg.max_acceleration, cfg.max_jerk, cfg.max_speed, planar, alt,
        )  # fmt: skip
        self._period = t
        return VehicleState(position=p, velocity=v, acceleration=a)

    def advance(
        self, state: VehicleState, dt: float, steps: int, altitude: Array | None = None
    ) -> VehicleState:
        """``steps`` physics steps in one compiled call (see :meth:`Vehicle.advance`)."""
        cfg = self.config
        p, v, a, planar, alt = kernels.kernel_inputs(state, altitude)
        has_ref = self._p0 is not None
        p0 = self._p0 if self._p0 is not None else self._v0  # unused without a reference
        self._elapsed = kernels.tracker_steps(
            p, v, a, p0, self._v0, self._a, has_ref, float(self._elapsed), float(self._period),
            float(dt), int(steps), _TIME_EPS, cfg.position_gain, cfg.velocity_gain,
            cfg.acceleration_gain, cfg.max_acceleration, cfg.max_jerk, cfg.max_speed, planar, alt,
        )  # fmt: skip
        return VehicleState(position=p, velocity=v, acceleration=a)
