"""The vehicle interface: what follows the swarm controller's position reference.

Interface (the template every vehicle model follows)::

    vehicle = make_vehicle(config, n)
    vehicle.set_reference(state, reference, control_period)   # once per control step
    for _ in range(steps_per_control_period):
        state = vehicle.step(state, dt)                       # once per physics step
    # or all of them in one call (what the simulator does; the same results):
    state = vehicle.advance(state, dt, steps_per_control_period)

* ``state`` (:class:`VehicleState`): ``position`` (N, 3) m, ``velocity`` (N, 3) m/s,
  ``acceleration`` (N, 3) m/s^2 of all N agents, in the world frame.
* ``reference`` (N, 3) m: the controller's desired positions, where each agent should be at
  the next control step (paper eq. desiredPosition).
* ``control_period`` s: time to the next control step, ``t_{c+1} - t_c``.
* ``dt`` s: one physics step (e.g. 0.01 s). ``step`` returns a new state and never mutates
  its argument. ``advance(state, dt, steps, altitude=None)`` is ``steps`` calls of ``step``,
  with z pinned to ``altitude`` (N,) m after each when given (2-D scenarios); the shipped
  models run it as one compiled loop (:mod:`shoal.vehicles.kernels`).

Every model keeps ``|v| <= max_speed`` and ``|a| <= max_acceleration`` (vector norms) at
every physics step. Models are vectorised over the N agents: no Python loop over agents.

This module holds the state, the configuration and the abstract interface; the models live in
:mod:`shoal.vehicles.ideal` and :mod:`shoal.vehicles.tracker`. It is not a rigid-body
simulator: attitude, thrust and motor dynamics are folded into the models' limits and gains.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Literal, Self

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = ["Vehicle", "VehicleConfig", "VehicleState", "clamp_norm", "make_vehicle"]

Array = NDArray[np.float64]


def clamp_norm(x: ArrayLike, limit: float | ArrayLike) -> Array:
    """Scale each row of ``x`` down so that its Euclidean norm is at most ``limit``.

    Parameters
    ----------
    x : array_like, shape (..., 3)
        Vectors (any unit).
    limit : float or array_like broadcastable to ``x.shape[:-1]``
        Largest allowed norm, same unit as ``x``, >= 0.

    Returns
    -------
    ndarray, shape of ``x``
        ``x`` where ``|x| <= limit``, else ``x * limit / |x|`` (direction kept).
    """
    x = np.asarray(x, dtype=float)
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    lim = np.asarray(limit, dtype=float)[..., None] if np.ndim(limit) else float(limit)
    scale = np.minimum(1.0, lim / np.maximum(norm, 1e-300))
    return x * scale


@dataclass
class VehicleState:
    """Kinematic state of N vehicles, world frame.

    Attributes
    ----------
    position : ndarray, shape (N, 3)
        Position, m.
    velocity : ndarray, shape (N, 3)
        Linear velocity, m/s.
    acceleration : ndarray, shape (N, 3)
        Linear acceleration, m/s^2.
    """

    position: Array
    velocity: Array
    acceleration: Array

    @classmethod
    def at_rest(cls, position: ArrayLike) -> Self:
        """State at ``position`` (N, 3) m with zero velocity and acceleration."""
        p = np.array(position, dtype=float).reshape(-1, 3)
        return cls(p, np.zeros_like(p), np.zeros_like(p))

    @property
    def n(self) -> int:
        """Number of vehicles N."""
        return int(self.position.shape[0])

    def copy(self) -> VehicleState:
        """A deep copy (the arrays are copied)."""
        return VehicleState(self.position.copy(), self.velocity.copy(), self.acceleration.copy())


class VehicleConfig(BaseModel):
    """Which vehicle model follows the position reference, its limits and its gains.

    The limits are vector-norm bounds on the horizontal-and-vertical motion together (the
    real tracker's per-axis boxes are close to these for the mostly horizontal flight of the
    scenarios). Defaults are the MRS 2021 "slow" constraint preset (2 m/s, about 2 m/s^2).

    The tracker gains set the closed loop ``s^3 + K_a s^2 + K_a K_v s + K_a K_p`` of the
    position error (see :mod:`shoal.vehicles.tracker`); Routh-Hurwitz requires
    ``K_v K_a > K_p``, which is checked here. The defaults put all three poles at
    ``s = -3 1/s`` (critically damped: no overshoot for small steps, 2 % settling in about
    2.5 s).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    model: Literal["ideal", "tracker"] = Field(
        "tracker",
        description="vehicle model: 'ideal' (paper's kinematic simulation) or 'tracker' "
        "(constrained jerk-limited position tracker, stands for the MRS MPC tracker) [-]",
    )
    max_speed: float = Field(2.0, gt=0, description="bound on the speed |v| [m/s]")
    max_acceleration: float = Field(
        2.0, gt=0, description="bound on the acceleration norm |a| [m/s^2]"
    )
    max_jerk: float = Field(
        20.0, gt=0, description="bound on each axis of the jerk (tracker only) [m/s^3]"
    )
    damping: float = Field(
        0.5,
        ge=0,
        description="c, velocity damping of the tracker: what an MPC that plans to stop at "
        "each reference point bleeds from the velocity (tracker) [1/s]",
    )
    position_gain: float = Field(
        3.0, gt=0, description="K_p, position error to desired acceleration (tracker) [1/s^2]"
    )
    velocity_gain: float = Field(
        3.0, gt=0, description="K_v, velocity error to desired acceleration (tracker) [1/s]"
    )
    acceleration_gain: float = Field(
        9.0,
        gt=0,
        description="K_a, acceleration error to jerk, inverse time constant of the "
        "acceleration response (tracker) [1/s]",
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


class Vehicle(ABC):
    """A model of N vehicles following position references (see the module docstring).

    Parameters
    ----------
    config : VehicleConfig
        Model, limits and gains.
    n : int
        Number of vehicles N, >= 0.
    """

    def __init__(self, config: VehicleConfig, n: int) -> None:
        if n < 0:
            raise ValueError(f"n={n}: the number of vehicles must be >= 0")
        self.config = config
        self.n = int(n)

    @abstractmethod
    def set_reference(
        self, state: VehicleState, reference: ArrayLike, control_period: float
    ) -> None:
        """Take the controller's desired positions for the next control step.

        Parameters
        ----------
        state : VehicleState
            Current state of the N vehicles (not modified).
        reference : array_like, shape (N, 3)
            Desired positions at the next control step, m.
        control_period : float
            Time to the next control step ``t_{c+1} - t_c``, s, > 0.
        """

    @abstractmethod
    def step(self, state: VehicleState, dt: float) -> VehicleState:
        """Advance the N vehicles by one physics step.

        Parameters
        ----------
        state : VehicleState
            State at time t (not modified).
        dt : float
            Physics step, s, > 0.

        Returns
        -------
        VehicleState
            New state at time t + dt.
        """

    def advance(
        self, state: VehicleState, dt: float, steps: int, altitude: Array | None = None
    ) -> VehicleState:
        """Advance by ``steps`` physics steps of ``dt`` s (``steps`` calls of :meth:`step`).

        ``altitude`` (N,) m, or None: pins z (position to it, velocity and acceleration to 0)
        after every step, for 2-D scenarios. ``state`` is not modified.
        """
        for _ in range(steps):
            state = self.step(state, dt)
            if altitude is not None:
                state.position[:, 2] = altitude
                state.velocity[:, 2] = 0.0
                state.acceleration[:, 2] = 0.0
        return state


def make_vehicle(config: VehicleConfig, n: int) -> Vehicle:
    """Build the vehicle model named by ``config.model`` for ``n`` agents."""
    # Imported here: the models import this module.
    from shoal.vehicles.ideal import IdealVehicle
    from shoal.vehicles.tracker import TrackerVehicle

    models: dict[str, type[Vehicle]] = {"ideal": IdealVehicle, "tracker": TrackerVehicle}
    return models[config.model](config, n)
