"""The ``pursue_nearest`` and ``pursue_centroid`` strategies: pure pursuit, level or in 3-D.

From ``start_time``, the interferer flies horizontally towards the nearest agent
(``pursue_nearest``) or the swarm centroid (``pursue_centroid``) at
``speed_ratio * swarm_max_speed`` (the paper: 0.9); from ``stop_time`` it brakes and holds.
Before ``start_time`` it holds at ``start``; with ``outside`` set, ``start`` only gives the side
(its direction from the swarm centroid) and the interferer starts ``outside`` metres beyond the
farthest agent on that side, so that it starts outside the swarm whatever its size. By default
(``level: true``) pursuit keeps the interferer's altitude (the z of ``start``): the swarms of
the paper's scenarios fly level and a change of height would only blur the horizontal chase.
With ``level: false`` it flies straight at the target in 3-D (:func:`direct_pursuit`), so it
climbs or descends with a 3-D swarm; the container's speed and acceleration bounds hold
either way. It aims at where the target is, not
where it will be (no lead); the direction is set once per control step.
"""

from __future__ import annotations

from abc import abstractmethod
from typing import Literal, Self

import numpy as np
from pydantic import Field, model_validator

from shoal.config import MAX_ACCELERATION, MAX_DISTANCE, MAX_DURATION
from shoal.interferers.base import (
    DEFAULT_SPEED_RATIO,
    Array,
    GoalCommand,
    OwnState,
    Steering,
    Strategy,
    StrategyConfig,
    SwarmView,
    Vec3,
    VelocityCommand,
    acceleration_bound,
)
from shoal.jit import jit
from shoal.vehicles.kernels import dot3

__all__ = [
    "Chase",
    "ChaseConfig",
    "Pursuit",
    "PursuitInterferer",
    "direct_pursuit",
    "level_pursuit",
    "nearest_row",
]


@jit
def nearest_row(points, x, y, z):
    """Index of the row of ``points`` (N >= 1, 3) m nearest to (x, y, z) m; the first on ties.

    O(N), no neighbour search: one interferer against N agents once per control step.
    """
    best, at = np.inf, 0
    for k in range(points.shape[0]):
        dx, dy, dz = points[k, 0] - x, points[k, 1] - y, points[k, 2] - z
        q = dot3(dx, dy, dz, dx, dy, dz)
        if q < best:
            best, at = q, k
    return at


@jit
def level_pursuit(dx, dy, speed):
    """Velocity command (3,) m/s towards a target ``(dx, dy)`` m away horizontally at ``speed``
    m/s: level flight keeps the interferer's altitude; zero on the target."""
    dist = np.hypot(dx, dy)
    out = np.zeros(3)
    if dist > 0.0:
        out[0], out[1] = dx / dist * speed, dy / dist * speed
    return out


@jit
def direct_pursuit(dx, dy, dz, speed):
    """Velocity command (3,) m/s towards a target ``(dx, dy, dz)`` m away at ``speed`` m/s, in
    3-D (the interferer climbs or descends towards it); zero on the target."""
    dist = np.sqrt(dot3(dx, dy, dz, dx, dy, dz))
    out = np.zeros(3)
    if dist > 0.0:
        out[0], out[1], out[2] = dx / dist * speed, dy / dist * speed, dz / dist * speed
    return out


class ChaseConfig(StrategyConfig):
    """What every chasing strategy is configured by: where it waits, when it chases and
    stops, how fast; a subclass adds its ``strategy`` tag (and any fields of its own)."""

    strategy: str = Field(description="strategy tag [-]")
    start: Vec3 = Field(description="initial position (frame: see `frame`) [m]")
    speed_ratio: float = Field(
        DEFAULT_SPEED_RATIO,
        gt=0,
        le=1,
        description="flight speed as a fraction of the swarm's max speed (paper: 0.9) [-]",
    )
    start_time: float = Field(
        0.0, ge=0, le=MAX_DURATION, description="hold at `start` until this time, at most 24 h [s]"
    )
    stop_time: float | None = Field(
        None,
        ge=0,
        le=MAX_DURATION,
        description="from this time brake and hold, at most 24 h; None: never [s]",
    )
    frame: Literal["world", "swarm"] = Field(
        "world",
        description="'world': absolute start; 'swarm': offset from the swarm centroid at t = 0 [-]",
    )
    outside: float | None = Field(
        None,
        ge=0,
        le=MAX_DISTANCE,
        description="start this far beyond the farthest agent at t = 0, along the direction "
        "from the swarm centroid to `start` (so at least this far from every agent, for any "
        "N), at most 1000; None: start at `start` [m]",
    )
    max_acceleration: float | None = Field(
        None,
        gt=0,
        le=MAX_ACCELERATION,
        description="acceleration bound, at most 100; None: the swarm's; never above the "
        "swarm's [m/s^2]",
    )

    @model_validator(mode="after")
    def _stop_after_start(self) -> Self:
        if self.stop_time is not None and self.stop_time < self.start_time:
            raise ValueError(
                f"stop_time={self.stop_time} is before start_time={self.start_time}: "
                "stop_time must be >= start_time, or omitted"
            )
        return self


class Chase(Strategy):
    """A chase (a :class:`ChaseConfig`): hold at ``start`` until ``start_time``, then fly
    horizontally (or, for a config with ``level: false``, in 3-D) at ``speed_ratio`` x the
    swarm's top speed towards :meth:`aim`, from ``stop_time`` brake and hold. A
    subclass says where to aim."""

    config: ChaseConfig

    def limits(self, swarm_max_speed: float, swarm_max_acceleration: float) -> tuple[float, float]:
        """Speed: ``speed_ratio`` x the swarm's, m/s; acceleration: ``max_acceleration``
        capped at the swarm's, m/s^2."""
        c = self.config
        return (
            c.speed_ratio * swarm_max_speed,
            acceleration_bound(c.max_acceleration, swarm_max_acceleration),
        )

    @abstractmethod
    def aim(self, position: Array, swarm_view: SwarmView) -> Array:
        """The point (3,) m to fly towards from ``position`` (3,) m, given the swarm (N >= 1)."""

    def command(self, time: float, own_state: OwnState, swarm_view: SwarmView) -> Steering:
        """Hold at ``start``, chase, or brake (a zero velocity), by the time (s)."""
        c = self.config
        if time < c.start_time:
            return GoalCommand(self.start)
        if (c.stop_time is not None and time >= c.stop_time) or len(swarm_view.positions) == 0:
            return VelocityCommand(np.zeros(3))
        p = own_state.position
        d = self.aim(p, swarm_view) - p
        if getattr(c, "level", True):
            return VelocityCommand(level_pursuit(d[0], d[1], self.max_speed))
        return VelocityCommand(direct_pursuit(d[0], d[1], d[2], self.max_speed))


class PursuitInterferer(ChaseConfig):
    """An interferer chasing the nearest agent or the swarm centroid (level or in 3-D)."""

    strategy: Literal["pursue_nearest", "pursue_centroid"] = Field(
        description="chase the nearest agent or the swarm centroid [-]"
    )
    level: bool = Field(
        True,
        description="true: fly horizontally, keeping the start's altitude; false: fly "
        "straight at the target in 3-D [-]",
    )


class Pursuit(Chase):
    """Flies :class:`PursuitInterferer` (module docstring)."""

    config_type = PursuitInterferer
    config: PursuitInterferer

    def aim(self, position: Array, swarm_view: SwarmView) -> Array:
        """The nearest agent, or the swarm centroid, now (m)."""
        swarm = swarm_view.positions
        if self.config.strategy == "pursue_nearest":
            return swarm[nearest_row(swarm, position[0], position[1], position[2])]
        return swarm.mean(axis=0)
