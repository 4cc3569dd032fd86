"""The vehicle interface: what follows the swarm controller's position reference.

Interface (the template every vehicle model follows)::

    vehicle = make_vehicle(config, n)
    vehicle.set_reference(state, reference, control_period)   # once per control step
    for _ in range(steps_per_control_period):
        state = vehicle.step(state, dt)                       # once per physics step
    # or all of them in one call (the same results):
    state = vehicle.advance(state, dt, steps_per_control_period)
    # or the reference and the steps in one call (what the simulator does):
    state = vehicle.follow(state, reference, control_period, dt, steps_per_control_period)

* ``config``: the model's configuration, a subclass of :class:`VehicleLimits` tagged by its
  ``model`` field (:class:`Vehicle.config_class`).
* ``state`` (:class:`VehicleState`): ``position`` (N, 3) m, ``velocity`` (N, 3) m/s,
  ``acceleration`` (N, 3) m/s^2 of all N agents, in the world frame.
* ``reference`` (N, 3) m: the controller's desired positions, where each agent should be at
  the next control step (paper eq. desiredPosition).
* ``control_period`` s: time to the next control step, ``t_{c+1} - t_c``.
* ``dt`` s: one physics step (e.g. 0.01 s). ``step`` returns a new state and never mutates
  its argument. ``advance(state, dt, steps, altitude=None)`` is ``steps`` calls of ``step``,
  with z pinned to ``altitude`` (N,) m after each when given (2-D scenarios); the shipped
  models run it as one compiled loop (:mod:`shoal.world.vehicles.kernels`).

Every model keeps ``|v| <= max_speed`` and ``|a| <= max_acceleration`` (vector norms) at
every physics step. Models are vectorised over the N agents: no Python loop over agents.

This module holds the state, the configuration base and the abstract interface. The models
live in :mod:`shoal.world.vehicles.ideal` and :mod:`shoal.world.vehicles.tracker`, the registry that
names them (and :func:`~shoal.world.vehicles.registry.make_vehicle`) in
:mod:`shoal.world.vehicles.registry`; a new model starts from
:mod:`shoal.world.vehicles.vehicle_template`. It is not a rigid-body simulator: attitude, thrust and
motor dynamics are folded into the models' limits and gains.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar, Self

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Field

from shoal.config import MAX_ACCELERATION, MAX_SPEED, ConfigModel

__all__ = ["Vehicle", "VehicleLimits", "VehicleState", "clamp_norm"]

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


class VehicleLimits(ConfigModel):
    """What every vehicle model's configuration has: the model's tag and the limits.

    Each model subclasses this with ``model: Literal["<tag>"]`` (the tag as default) and its
    own settings; :data:`shoal.world.vehicles.VehicleConfig` is the union of the registered ones.
    The limits are vector-norm bounds on the horizontal-and-vertical motion together (the
    real tracker's per-axis boxes are close to these for the mostly horizontal flight of the
    scenarios). Defaults are the MRS 2021 "slow" constraint preset (2 m/s, about 2 m/s^2).
    Unknown settings, non-finite numbers and booleans for numbers are rejected
    (:class:`~shoal.config.ConfigModel`).
    """

    model: str = Field(description="vehicle model: the tag of a registered model [-]")
    max_speed: float = Field(
        2.0,
        gt=0,
        le=MAX_SPEED,
        description="bound on the speed |v| [m/s]; at most 100 m/s (no multirotor flies near it)",
    )
    max_acceleration: float = Field(
        2.0,
        gt=0,
        le=MAX_ACCELERATION,
        description="bound on the acceleration norm |a| [m/s^2]; at most 100 m/s^2 (about 10 g)",
    )


class Vehicle(ABC):
    """A model of N vehicles following position references (see the module docstring).

    Parameters
    ----------
    config : VehicleLimits
        The model's configuration, an instance of its :attr:`config_class`.
    n : int
        Number of vehicles N, >= 0.
    """

    #: The model's configuration class (its ``model`` field names the model's tag).
    config_class: ClassVar[type[VehicleLimits]]

    def __init__(self, config: VehicleLimits, n: int) -> None:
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

    def follow(
        self, state: VehicleState, reference: ArrayLike, control_period: float, dt: float,
        steps: int, altitude: Array | None = None,
    ) -> VehicleState:  # fmt: skip
        """One control period: :meth:`set_reference` of ``reference`` (N, 3) m for
        ``control_period`` s, then :meth:`advance` by ``steps`` physics steps of ``dt`` s
        (``altitude`` as there); what the simulator calls once per control step. A model
        may do both in one compiled call (the tracker does), with the same results.
        ``state`` is not modified."""
        self.set_reference(state, reference, control_period)
        return self.advance(state, dt, steps, altitude)
