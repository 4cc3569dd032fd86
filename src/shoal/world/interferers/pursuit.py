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

import functools
from abc import abstractmethod
from typing import Literal, Self

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator

from shoal.config import MAX_ACCELERATION, MAX_DISTANCE, MAX_DURATION
from shoal.jit import jit
from shoal.world.interferers.base import (
    DEFAULT_SPEED_RATIO,
    Array,
    FleetSteering,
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
from shoal.world.vehicles.kernels import dot3

__all__ = [
    "Chase",
    "ChaseConfig",
    "Pursuit",
    "PursuitInterferer",
    "centroid_of",
    "centroids",
    "chase_velocities",
    "direct_pursuit",
    "fleet_table",
    "level_pursuit",
    "nearest_pursuit",
    "nearest_row",
    "nearest_rows",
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


@jit
def nearest_pursuit(swarm, p, level, speed):
    """Velocity command (3,) m/s of a chaser at ``p`` (3,) m towards the nearest row of
    ``swarm`` (N >= 1, 3) m at ``speed`` m/s: :func:`level_pursuit` when ``level``, else
    :func:`direct_pursuit` (:meth:`Pursuit.command` of ``pursue_nearest`` in one call, the
    same arithmetic)."""
    k = nearest_row(swarm, p[0], p[1], p[2])
    d0, d1, d2 = swarm[k, 0] - p[0], swarm[k, 1] - p[1], swarm[k, 2] - p[2]
    if level:
        return level_pursuit(d0, d1, speed)
    return direct_pursuit(d0, d1, d2, speed)


@jit
def chase_velocities(rel, level, speed):
    """Velocity commands (K, 3) m/s of K chasers, each towards its target ``rel[k]`` (m,
    from the chaser): :func:`level_pursuit` where ``level[k]``, else :func:`direct_pursuit`,
    at ``speed[k]`` m/s."""
    out = np.zeros((rel.shape[0], 3))
    for k in range(rel.shape[0]):
        if level[k]:
            out[k] = level_pursuit(rel[k, 0], rel[k, 1], speed[k])
        else:
            out[k] = direct_pursuit(rel[k, 0], rel[k, 1], rel[k, 2], speed[k])
    return out


@jit
def nearest_rows(positions, swarm, lo, hi):
    """For each of K points ``positions`` (K, 3) m, the row of ``swarm`` nearest to it among
    rows ``lo[k]`` to ``hi[k] - 1`` (:func:`nearest_row` of those rows), (K,)."""
    out = np.empty(positions.shape[0], dtype=np.int64)
    for k in range(positions.shape[0]):
        p = positions[k]
        out[k] = lo[k] + nearest_row(swarm[lo[k] : hi[k]], p[0], p[1], p[2])
    return out


@jit
def centroid_of(swarm, lo, hi):
    """The mean of rows ``lo`` to ``hi - 1`` (hi > lo) of ``swarm`` (m), as
    ``swarm[lo:hi].mean(axis=0)`` computes it (the rows summed in order from 0, then divided
    by their count): a tuple of 3 floats."""
    s0 = s1 = s2 = 0.0
    for i in range(lo, hi):
        s0 += swarm[i, 0]
        s1 += swarm[i, 1]
        s2 += swarm[i, 2]
    n = hi - lo
    return s0 / n, s1 / n, s2 / n


@jit
def centroids(swarm, lo, hi):
    """:func:`centroid_of` for K row ranges ``lo[k]`` to ``hi[k] - 1``, (K, 3) m."""
    out = np.empty((lo.shape[0], 3))
    for k in range(lo.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = centroid_of(swarm, lo[k], hi[k])
    return out


@functools.lru_cache(maxsize=64)
def fleet_table(strategies: tuple[Chase, ...]) -> tuple[Array, Array, NDArray, Array, Array]:
    """Start and stop times (s; no stop: inf), level flags, speeds (m/s) and start points
    (K, 3) m of chasers."""
    return (
        np.array([s.config.start_time for s in strategies], dtype=float),
        np.array(
            [np.inf if s.config.stop_time is None else s.config.stop_time for s in strategies]
        ),
        np.array([getattr(s.config, "level", True) for s in strategies], dtype=np.bool_),
        np.array([s.max_speed for s in strategies], dtype=float),
        np.array([s.start for s in strategies], dtype=float).reshape(-1, 3),
    )


@functools.lru_cache(maxsize=64)
def _nearest(strategies: tuple[Pursuit, ...]) -> NDArray[np.bool_]:
    return np.array([s.config.strategy == "pursue_nearest" for s in strategies], dtype=np.bool_)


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

    @classmethod
    def aims(cls, strategies: list, positions: Array, swarm: Array, velocities: Array,
             lo: NDArray[np.int64], hi: NDArray[np.int64]) -> Array | None:  # fmt: skip
        """:meth:`aim` of K chasers of this class at once, each at its swarm's rows ``lo[k]``
        to ``hi[k] - 1`` of ``swarm`` / ``velocities`` (m, m/s), the same values; None: this
        class aims one at a time."""
        return None

    @classmethod
    def fleet_command(cls, strategies: list, time: float, positions: Array, swarm: Array,
                      velocities: Array, lo: NDArray[np.int64],
                      hi: NDArray[np.int64]) -> FleetSteering | None:  # fmt: skip
        """:meth:`command` of K chasers of this class at once (positions (K, 3) m; each
        one's swarm is rows ``lo[k]`` to ``hi[k] - 1``), the same steering; None when the
        class has no :meth:`aims`."""
        k = len(strategies)
        start, stop, level, speed, points = fleet_table(tuple(strategies))
        holding = time < start
        chase = np.flatnonzero(~(holding | (time >= stop) | (lo == hi)))
        vel = np.zeros((k, 3))
        if len(chase):
            sub = strategies if len(chase) == k else [strategies[i] for i in chase]
            aims = cls.aims(sub, positions[chase], swarm, velocities, lo[chase], hi[chase])
            if aims is None:
                return None
            vel[chase] = chase_velocities(aims - positions[chase], level[chase], speed[chase])
        return FleetSteering(holding, points, vel)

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

    @classmethod
    def aims(cls, strategies, positions, swarm, velocities, lo, hi):  # type: ignore[no-untyped-def]
        """The nearest agents, or the swarm centroids."""
        near = _nearest(tuple(strategies))
        if near.all():
            return swarm[nearest_rows(positions, swarm, lo, hi)]
        out = centroids(swarm, lo, hi)
        if near.any():
            out[near] = swarm[nearest_rows(positions[near], swarm, lo[near], hi[near])]
        return out

    def command(self, time: float, own_state: OwnState, swarm_view: SwarmView) -> Steering:
        """:meth:`Chase.command`; while ``pursue_nearest`` chases, in one compiled call
        (:func:`nearest_pursuit`)."""
        c = self.config
        if (
            c.strategy != "pursue_nearest" or time < c.start_time
            or (c.stop_time is not None and time >= c.stop_time)
            or len(swarm_view.positions) == 0
        ):  # fmt: skip
            return super().command(time, own_state, swarm_view)
        return VelocityCommand(
            nearest_pursuit(swarm_view.positions, own_state.position, c.level, self.max_speed)
        )

    def aim(self, position: Array, swarm_view: SwarmView) -> Array:
        """The nearest agent, or the swarm centroid, now (m)."""
        swarm = swarm_view.positions
        if self.config.strategy == "pursue_nearest":
            return swarm[nearest_row(swarm, position[0], position[1], position[2])]
        return swarm.mean(axis=0)
