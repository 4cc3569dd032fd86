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

import math
from typing import Literal, Self

import numpy as np
from pydantic import Field, model_validator

from shoal.config import MAX_DISTANCE, MAX_DURATION
from shoal.world.interferers.base import (
    Array,
    GoalCommand,
    OwnState,
    Steering,
    SwarmView,
    VelocityCommand,
)
from shoal.world.interferers.pursuit import Chase, ChaseConfig, direct_pursuit, level_pursuit

__all__ = ["STATION_TOLERANCE", "Pincer", "PincerInterferer", "station"]

#: How close to its station (m) an interferer must come for its close-in to start.
STATION_TOLERANCE = 0.5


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
