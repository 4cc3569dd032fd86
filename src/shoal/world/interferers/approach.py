"""The ``approach`` strategy: come close to the swarm, hold, leave, all by the swarm's extent.

This is the interferer of the paper's kinematic simulation (section 5.1): it approaches a
frozen swarm until the nearest agent detects it, waits, and leaves to a safe distance, so that
the alarm spreads and then the all-clear. Its path is defined by distances to the *nearest*
agent, not by fixed points, so the detection happens for every swarm size, shape and seed:

1. **approach**: from ``start_time``, fly from the start towards the swarm's current centroid
   (in 3-D) at ``speed`` until the nearest agent is ``stop_distance`` away; the goal of each
   control step is the point ``nearest distance - stop_distance`` ahead on the line to the
   centroid, flown with the container's braking profile, so it slows down and never comes
   closer than ``stop_distance`` to any agent (it arrives within :data:`STOP_TOLERANCE`);
2. **hold**: hover where it stopped for ``hold`` s;
3. **leave**: fly away from the centroid (along the line from the centroid through the
   interferer) at ``speed`` until the nearest agent is at least ``leave_distance`` away, then
   brake and hold there.

With ``outside`` set the start is ``outside`` metres beyond the farthest agent along the
direction from the centroid to ``start`` (:meth:`~shoal.world.interferers.base.Strategy.place`).
The phase switches are evaluated at the control rate, from the swarm's true positions (world
side: the strategy may read them); the time of each switch is kept in :attr:`Approach.phases`.
"""

from __future__ import annotations

from typing import Literal, Self

import numpy as np
from pydantic import Field, model_validator

from shoal.config import MAX_ACCELERATION, MAX_DISTANCE, MAX_DURATION, MAX_SPEED
from shoal.world.interferers.base import (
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
from shoal.world.interferers.pursuit import nearest_row

__all__ = ["STOP_TOLERANCE", "Approach", "ApproachInterferer"]

#: How close to ``stop_distance`` (m) the nearest agent must be for the hold to start.
STOP_TOLERANCE = 0.05


class ApproachInterferer(StrategyConfig):
    """An interferer that approaches the swarm to ``stop_distance``, holds, then leaves."""

    strategy: Literal["approach"] = Field(description="strategy tag [-]")
    start: Vec3 = Field(
        description="initial position (frame: see `frame`); with `outside`, only its "
        "direction from the swarm centroid counts [m]"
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
        "from the swarm centroid to `start`, at most 1000; None: start at `start` [m]",
    )
    speed: float = Field(
        gt=0, le=MAX_SPEED, description="cruise speed of the approach and the retreat [m/s]"
    )
    stop_distance: float = Field(
        6.0,
        gt=0,
        le=MAX_DISTANCE,
        description="stop when the nearest agent is this far (below d_E1 = 8 m, so it is "
        "detected) [m]",
    )
    hold: float = Field(
        3.0, ge=0, le=MAX_DURATION, description="hover this long once stopped, at most 24 h [s]"
    )
    leave_distance: float = Field(
        15.0,
        gt=0,
        le=MAX_DISTANCE,
        description="retreat until the nearest agent is at least this far (beyond d_E2 = "
        "10 m, so the all-clear starts), then hold [m]",
    )
    start_time: float = Field(
        0.0,
        ge=0,
        le=MAX_DURATION,
        description="hold at the start until this time, at most 24 h [s]",
    )
    max_speed: float | None = Field(
        None,
        gt=0,
        le=MAX_SPEED,
        description="speed bound, at most 100; None: 0.9 x the swarm's max speed; never above "
        "the swarm's [m/s]",
    )
    max_acceleration: float | None = Field(
        None,
        gt=0,
        le=MAX_ACCELERATION,
        description="acceleration bound, at most 100; None: the swarm's; never above the "
        "swarm's [m/s^2]",
    )

    @model_validator(mode="after")
    def _leave_beyond_stop(self) -> Self:
        if self.leave_distance <= self.stop_distance:
            raise ValueError(
                f"leave_distance={self.leave_distance} is not beyond stop_distance="
                f"{self.stop_distance}: the retreat must end farther from the swarm than the "
                "approach stops"
            )
        return self


class Approach(Strategy):
    """Flies :class:`ApproachInterferer` (module docstring).

    Attributes
    ----------
    phase : {"wait", "approach", "hold", "leave", "done"}
        The phase flown now.
    phases : dict of str to float
        Time (s) at which each phase after "wait" began, as they happen.
    """

    config_type = ApproachInterferer
    config: ApproachInterferer

    def __init__(self, config, swarm_centroid, swarm_max_speed, swarm_max_acceleration) -> None:
        super().__init__(config, swarm_centroid, swarm_max_speed, swarm_max_acceleration)
        self.phase = "wait"
        self.phases: dict[str, float] = {}
        self._hover: Array | None = None

    def limits(self, swarm_max_speed: float, swarm_max_acceleration: float) -> tuple[float, float]:
        """Speed: the least of ``speed``, ``max_speed`` (default 0.9 x the swarm's) and the
        swarm's, m/s; acceleration: ``max_acceleration`` capped at the swarm's, m/s^2."""
        c = self.config
        limit = c.max_speed if c.max_speed is not None else DEFAULT_SPEED_RATIO * swarm_max_speed
        return (
            min(c.speed, limit, swarm_max_speed),
            acceleration_bound(c.max_acceleration, swarm_max_acceleration),
        )

    def _enter(self, phase: str, time: float) -> None:
        self.phase = phase
        self.phases[phase] = time

    def command(self, time: float, own_state: OwnState, swarm_view: SwarmView) -> Steering:
        """The steering of the phase (module docstring), from the swarm's true positions."""
        c = self.config
        swarm = swarm_view.positions
        p = own_state.position
        if self.phase == "wait":
            if time < c.start_time or len(swarm) == 0:
                return GoalCommand(self.start)
            self._enter("approach", time)
        if len(swarm) == 0:
            return VelocityCommand(np.zeros(3))
        nearest = float(np.linalg.norm(swarm[nearest_row(swarm, p[0], p[1], p[2])] - p))
        centroid = swarm.mean(axis=0)
        if self.phase == "approach":
            gap = nearest - c.stop_distance
            if gap > STOP_TOLERANCE:
                to_centre = centroid - p
                length = float(np.linalg.norm(to_centre))
                if length > 0.0:
                    # The nearest distance shrinks at most as fast as the interferer flies,
                    # so a goal `gap` ahead never brings any agent inside stop_distance.
                    return GoalCommand(p + to_centre / length * min(gap, length))
            self._enter("hold", time)
            self._hover = p.copy()
        if self.phase == "hold":
            if time < self.phases["hold"] + c.hold:
                return GoalCommand(self._hover)
            self._enter("leave", time)
        if self.phase == "leave":
            if nearest < c.leave_distance:
                away = p - centroid
                length = float(np.linalg.norm(away))
                u = away / length if length > 0.0 else np.array([1.0, 0.0, 0.0])
                return VelocityCommand(u * self.max_speed)
            self._enter("done", time)
            self._hover = p.copy()
        return GoalCommand(self._hover)
