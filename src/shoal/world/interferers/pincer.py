"""The ``pincer`` strategy: K interferers that close on the swarm from evenly spread sides.

A pincer is K interferers, each its own ``interferers`` entry with the same ``count`` K and
``bearing``, and its own ``index`` k in 0..K-1. They coordinate by geometry, not by messages:
each reads the swarm's true positions (world side) and computes its own station,

    c + (r + standoff) * (cos theta_k, sin theta_k, 0),   theta_k = bearing + 2 pi k / K,

with ``c`` the swarm's current centroid and ``r`` the horizontal distance from it to the
farthest agent, so the stations lie ``standoff`` metres outside the swarm's edge on evenly
spread sides (K = 2: opposite sides). Each interferer

1. holds at ``start`` until ``start_time``;
2. **station**: flies to its (moving) station with the container's braking profile and holds
   there until ``close_time`` (without one: until it is within :data:`STATION_TOLERANCE` of
   it);
3. **close**: flies straight at the swarm centroid at its speed bound (level, at its
   altitude, unless ``level: false``), from its side, until ``stop_time``, then brakes and
   holds.

Each decides alone when to close in: give the entries of one pincer a common ``close_time``
for a simultaneous close (without it, each closes as soon as it is on its station, so one
that arrives early reaches the centroid before the others have closed). The flight to a
station is a straight line: an interferer whose station is on the far side of the swarm
crosses it on the way (start it on its own side to avoid that).

One entry per interferer (rather than one entry spawning K) keeps the container's design: one
config, one strategy, one row of state per interferer, and each can be placed, timed or
bounded on its own.
"""

from __future__ import annotations

import functools
import math
from typing import Literal, Self

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator

from shoal.config import MAX_DISTANCE, MAX_DURATION
from shoal.jit import jit
from shoal.world.interferers.base import (
    Array,
    FleetSteering,
    GoalCommand,
    OwnState,
    Steering,
    SwarmView,
    VelocityCommand,
)
from shoal.world.interferers.pursuit import (
    Chase,
    ChaseConfig,
    centroid_of,
    direct_pursuit,
    fleet_table,
    level_pursuit,
)

__all__ = ["STATION_TOLERANCE", "Pincer", "PincerInterferer", "pincer_steering", "station"]

#: How close to its station (m) an interferer must come for its close-in to start.
STATION_TOLERANCE = 0.5


@jit
def pincer_steering(time, positions, swarm, lo, hi, closing, table, side, start, level, speed,
                    use_goal, goal, velocity):  # fmt: skip
    """:meth:`Pincer.command` of K interferers at once, the same arithmetic: interferer k at
    ``positions[k]`` (m) sees the swarm rows ``lo[k]`` to ``hi[k] - 1`` of ``swarm`` (m).

    ``closing`` (K,) whether each closes in already (set in place when it begins now);
    ``table`` (K, 4) its ``start_time``, ``stop_time`` (none: inf), ``close_time`` (none:
    NaN) and ``standoff``; ``side`` (K, 3) the unit direction of its station
    (``cos theta_k``, ``sin theta_k``, 0); ``start`` (K, 3) m, ``level`` (K,) and ``speed``
    (K,) m/s as the chase's. Writes the steering into ``use_goal``, ``goal``, ``velocity``.
    """
    for k in range(positions.shape[0]):
        p0, p1, p2 = positions[k, 0], positions[k, 1], positions[k, 2]
        use_goal[k] = True
        if time < table[k, 0]:
            goal[k] = start[k]
            continue
        use_goal[k] = False
        if time >= table[k, 1] or hi[k] == lo[k]:
            velocity[k] = 0.0
            continue
        c0, c1, c2 = centroid_of(swarm, lo[k], hi[k])
        if not closing[k]:
            r = -np.inf
            for i in range(lo[k], hi[k]):
                h = np.hypot(swarm[i, 0] - c0, swarm[i, 1] - c1)
                if h > r or h != h:
                    r = h
                if r != r:
                    break
            out = r + table[k, 3]
            g0, g1, g2 = c0 + out * side[k, 0], c1 + out * side[k, 1], c2 + out * side[k, 2]
            close = table[k, 2]
            if close == close:
                due = time >= close
            else:
                e0, e1, e2 = g0 - p0, g1 - p1, g2 - p2
                due = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2) <= STATION_TOLERANCE
            if not due:
                use_goal[k] = True
                goal[k, 0], goal[k, 1], goal[k, 2] = g0, g1, g2
                continue
            closing[k] = True
        d0, d1, d2 = c0 - p0, c1 - p1, c2 - p2
        if level[k]:
            velocity[k] = level_pursuit(d0, d1, speed[k])
        else:
            velocity[k] = direct_pursuit(d0, d1, d2, speed[k])


@functools.lru_cache(maxsize=64)
def _table(strategies: tuple[Pincer, ...]) -> tuple[Array, Array]:
    c = [s.config for s in strategies]
    table = np.array([
        (x.start_time, np.inf if x.stop_time is None else x.stop_time,
         np.nan if x.close_time is None else x.close_time, x.standoff)
        for x in c
    ], dtype=float).reshape(-1, 4)  # fmt: skip
    theta = [x.bearing + 2.0 * math.pi * x.index / x.count for x in c]
    side = np.array([(math.cos(t), math.sin(t), 0.0) for t in theta], dtype=float)
    return table, side.reshape(-1, 3)


def station(swarm: Array, index: int, count: int, bearing: float, standoff: float) -> Array:
    """The station (3,) m of interferer ``index`` of ``count`` around the swarm (N >= 1, 3) m.

    At angle ``bearing + 2 pi index / count`` (rad) around the centroid, in the horizontal
    plane through it, ``standoff`` m beyond the farthest agent's horizontal distance from it.
    """
    c = swarm.mean(axis=0)
    r = float(np.hypot(swarm[:, 0] - c[0], swarm[:, 1] - c[1]).max())
    theta = bearing + 2.0 * math.pi * index / count
    return c + (r + standoff) * np.array([math.cos(theta), math.sin(theta), 0.0])


class PincerInterferer(ChaseConfig):
    """Interferer ``index`` of a pincer of ``count``: station outside the swarm, then close."""

    strategy: Literal["pincer"] = Field(description="strategy tag [-]")
    count: int = Field(2, ge=2, le=64, description="K, the interferers of this pincer [-]")
    index: int = Field(ge=0, le=63, description="k, this interferer's place, 0..count-1 [-]")
    bearing: float = Field(
        0.0,
        ge=-2 * math.pi,
        le=2 * math.pi,
        description="angle of interferer 0's side around the swarm centroid, from +x "
        "towards +y, within +-2 pi [rad]",
    )
    standoff: float = Field(
        15.0,
        ge=0,
        le=MAX_DISTANCE,
        description="distance of the stations beyond the swarm's edge (its farthest agent), "
        "at most 1000 [m]",
    )
    close_time: float | None = Field(
        None,
        ge=0,
        le=MAX_DURATION,
        description="hold the station until this time, then close in (on station or not), "
        "at most 24 h; None: close in once on station [s]",
    )
    level: bool = Field(
        True,
        description="true: close in horizontally, at the interferer's altitude; false: "
        "straight at the centroid in 3-D [-]",
    )

    @model_validator(mode="after")
    def _index_in_count(self) -> Self:
        if self.index >= self.count:
            raise ValueError(
                f"index={self.index} is not below count={self.count}: the interferers of a "
                "pincer are numbered 0..count-1"
            )
        return self


class Pincer(Chase):
    """Flies :class:`PincerInterferer` (module docstring).

    Attributes
    ----------
    phase : {"wait", "station", "close"}
        The phase flown now.
    closed_at : float or None
        Time (s) the close-in began; None before.
    """

    config_type = PincerInterferer
    config: PincerInterferer

    def __init__(self, config, swarm_centroid, swarm_max_speed, swarm_max_acceleration) -> None:
        super().__init__(config, swarm_centroid, swarm_max_speed, swarm_max_acceleration)
        self.phase = "wait"
        self.closed_at: float | None = None

    @classmethod
    def fleet_command(cls, strategies: list, time: float, positions: Array, swarm: Array,
                      velocities: Array, lo: NDArray[np.int64],
                      hi: NDArray[np.int64]) -> FleetSteering:  # fmt: skip
        """:meth:`command` of K interferers of this class at once (positions (K, 3) m; each
        one's swarm is rows ``lo[k]`` to ``hi[k] - 1`` of ``swarm``), the same steering and
        phases (:func:`pincer_steering`)."""
        k = len(strategies)
        closing = np.array([s.phase == "close" for s in strategies], dtype=np.bool_)
        before = closing.copy()
        table, side = _table(tuple(strategies))
        _, _, level, speed, start = fleet_table(tuple(strategies))
        use_goal, goal, velocity = np.empty(k, dtype=np.bool_), np.zeros((k, 3)), np.zeros((k, 3))
        time = float(time)
        pincer_steering(
            time, np.ascontiguousarray(positions, dtype=float), swarm, lo, hi, closing, table,
            side, start, level, speed, use_goal, goal, velocity,
        )  # fmt: skip
        for i, s in enumerate(strategies):
            if closing[i] and not before[i]:
                s.phase, s.closed_at = "close", time
            elif not closing[i] and time >= table[i, 0] and time < table[i, 1] and lo[i] < hi[i]:
                s.phase = "station"
        return FleetSteering(use_goal, goal, velocity)

    def aim(self, position: Array, swarm_view: SwarmView) -> Array:
        """The swarm centroid now (m)."""
        return swarm_view.positions.mean(axis=0)

    def command(self, time: float, own_state: OwnState, swarm_view: SwarmView) -> Steering:
        """Hold, fly to the station, close in or brake (module docstring), by time and
        distance."""
        c = self.config
        swarm = swarm_view.positions
        if time < c.start_time:
            return GoalCommand(self.start)
        if (c.stop_time is not None and time >= c.stop_time) or len(swarm) == 0:
            return VelocityCommand(np.zeros(3))
        p = own_state.position
        if self.phase != "close":
            self.phase = "station"
            goal = station(swarm, c.index, c.count, c.bearing, c.standoff)
            if c.close_time is not None:
                due = time >= c.close_time
            else:
                due = float(np.linalg.norm(goal - p)) <= STATION_TOLERANCE
            if not due:
                return GoalCommand(goal)
            self.phase, self.closed_at = "close", time
        d = self.aim(p, swarm_view) - p
        if c.level:
            return VelocityCommand(level_pursuit(d[0], d[1], self.max_speed))
        return VelocityCommand(direct_pursuit(d[0], d[1], d[2], self.max_speed))
