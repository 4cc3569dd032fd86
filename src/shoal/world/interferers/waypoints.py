"""The ``waypoints`` strategy: a scripted flight that stops on each waypoint in turn.

The interferer holds at ``start`` until ``start_time``, then flies to each waypoint in turn at
``speed``, slowing so that it stops on each (the container's braking profile for a goal
point), waits the waypoint's pause once within :data:`ARRIVAL_TOLERANCE`, and goes on; after
the last waypoint it holds there. This is the paper's Gazebo interferer, which approaches the
swarm and then stops. It does not read the swarm: its path is fixed by the config.

Arrival and the end of a pause are evaluated at the physics rate (the strategy's
:meth:`~shoal.world.interferers.base.Strategy.before_step` and
:meth:`~shoal.world.interferers.base.Strategy.after_step` hooks), not at the control rate, so that
the interferer stops on its waypoints and its pauses last what they say to a physics step.
"""

from __future__ import annotations

from typing import Annotated, Literal, Self

import numpy as np
from pydantic import Field, model_validator

from shoal.config import MAX_ACCELERATION, MAX_DURATION, MAX_SPEED
from shoal.jit import jit
from shoal.world.interferers.base import (
    DEFAULT_SPEED_RATIO,
    Array,
    GoalCommand,
    OwnState,
    Strategy,
    StrategyConfig,
    SwarmView,
    Vec3,
    acceleration_bound,
    braking_command,
    fresh_state,
    point_mass_steps,
)
from shoal.world.vehicles.base import VehicleState

__all__ = ["ARRIVAL_TOLERANCE", "Waypoints", "WaypointsFleet", "WaypointsInterferer"]

#: Distance to a waypoint (m) at which the interferer counts as arrived and its pause starts.
ARRIVAL_TOLERANCE = 0.01

#: A pause, s: 0 to 24 h.
_Pause = Annotated[float, Field(ge=0, le=MAX_DURATION)]


class WaypointsInterferer(StrategyConfig):
    """An interferer flying a list of waypoints, stopping on each, then holding at the last."""

    strategy: Literal["waypoints"] = Field(description="strategy tag [-]")
    start: Vec3 = Field(description="initial position (frame: see `frame`) [m]")
    waypoints: list[Vec3] = Field(
        min_length=1,
        max_length=100_000,
        description="positions visited in order (frame: see `frame`), at most 100,000 [m]",
    )
    speed: float = Field(
        gt=0, le=MAX_SPEED, description="cruise speed between waypoints, at most 100 [m/s]"
    )
    pauses: list[_Pause] | None = Field(
        None,
        description="wait at each waypoint (at most 24 h), one per waypoint; None: no waits [s]",
    )
    start_time: float = Field(
        0.0, ge=0, le=MAX_DURATION, description="hold at `start` until this time, at most 24 h [s]"
    )
    frame: Literal["world", "swarm"] = Field(
        "world",
        description="'world': absolute positions; 'swarm': offsets from the swarm centroid "
        "at t = 0 [-]",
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
    def _pauses_match(self) -> Self:
        if self.pauses is not None and len(self.pauses) != len(self.waypoints):
            raise ValueError(
                f"pauses={list(self.pauses)!r} has {len(self.pauses)} entries: it must give "
                f"one pause per waypoint ({len(self.waypoints)}), or be omitted"
            )
        return self


class Waypoints(Strategy):
    """Flies :class:`WaypointsInterferer` (module docstring)."""

    config_type = WaypointsInterferer
    config: WaypointsInterferer

    def __init__(self, config, swarm_centroid, swarm_max_speed, swarm_max_acceleration) -> None:
        super().__init__(config, swarm_centroid, swarm_max_speed, swarm_max_acceleration)
        c = self.config
        self.waypoints: Array = np.asarray(c.waypoints, dtype=float) + self.origin
        self.pauses: Array = (
            np.asarray(c.pauses, dtype=float)
            if c.pauses is not None
            else np.zeros(len(c.waypoints))
        )
        self.goal: Array = self.start  # until start_time
        self.index = 0  # the waypoint flown to
        self.arrived_at: float | None = None  # when it reached that waypoint, s

    def limits(self, swarm_max_speed: float, swarm_max_acceleration: float) -> tuple[float, float]:
        """Speed: the least of ``speed``, ``max_speed`` (default 0.9 x the swarm's) and the
        swarm's, m/s; acceleration: ``max_acceleration`` capped at the swarm's, m/s^2."""
        c = self.config
        limit = c.max_speed if c.max_speed is not None else DEFAULT_SPEED_RATIO * swarm_max_speed
        return (
            min(c.speed, limit, swarm_max_speed),
            acceleration_bound(c.max_acceleration, swarm_max_acceleration),
        )

    def command(self, time: float, own_state: OwnState, swarm_view: SwarmView) -> GoalCommand:
        """The goal point of the moment (3,) m; the swarm is not read."""
        return GoalCommand(self.goal)

    def before_step(self, time: float, own_state: OwnState) -> Array:
        """Move on to the next waypoint once the pause at the current one is over."""
        if time >= self.config.start_time:
            k, arrived = self.index, self.arrived_at
            if (
                arrived is not None
                and k < len(self.waypoints) - 1
                and time >= arrived + self.pauses[k]
            ):
                self.index += 1
                self.arrived_at = None
            self.goal = self.waypoints[self.index]
        return self.goal

    def after_step(self, time: float, own_state: OwnState) -> None:
        """Note the arrival at the current waypoint (within :data:`ARRIVAL_TOLERANCE`)."""
        if self.arrived_at is not None or time < self.config.start_time:
            return
        if np.linalg.norm(own_state.position - self.waypoints[self.index]) <= ARRIVAL_TOLERANCE:
            self.arrived_at = time


class WaypointsFleet:
    """K waypoint interferers (those of many replicas) flown together: the hooks of
    :class:`Waypoints` and :meth:`~shoal.world.interferers.base.Interferers.step` as array
    operations over the K, the same arithmetic as K separate containers.

    Parameters
    ----------
    strategies : list of Waypoints
        The K strategies, as built (and capped) by their :class:`Interferers` containers.
    start : ndarray, shape (K, 3)
        Initial positions, m.

    Attributes
    ----------
    state : VehicleState
        Positions, velocities and accelerations (K, 3) m, m/s, m/s^2.
    """

    def __init__(self, strategies: list[Waypoints], start: Array) -> None:
        k = len(strategies)
        width = max((len(s.waypoints) for s in strategies), default=1)
        self.waypoints = np.zeros((k, width, 3))
        self.pauses = np.zeros((k, width))
        self.count = np.zeros(k, dtype=np.int64)
        for q, s in enumerate(strategies):
            w = len(s.waypoints)
            self.waypoints[q, :w] = s.waypoints
            self.pauses[q, :w] = s.pauses
            self.count[q] = w
        self.start_time = np.array([s.config.start_time for s in strategies], dtype=float)
        self.max_speed = np.array([s.max_speed for s in strategies], dtype=float)
        self.max_acceleration = np.array([s.max_acceleration for s in strategies], dtype=float)
        self.index = np.zeros(k, dtype=np.int64)
        self.arrived = np.full(k, np.nan)  # NaN: not arrived (Waypoints.arrived_at None)
        self.goal = np.array(start, dtype=float).reshape(k, 3)
        self.state = VehicleState.at_rest(start)
        self._rows = np.arange(k)

    def advance(self, time: float, dt: float, steps: int) -> None:
        """``steps`` physics steps of ``dt`` s from the control step at ``time`` s (the
        container's clock: reset to ``time``, then summed step by step), in one compiled call
        (:func:`_fleet_steps`) but where an arrival test lies within 1e-9 m of the tolerance:
        that one is decided by ``numpy.linalg.norm`` as :meth:`Waypoints.after_step` decides it.
        """
        t, done = float(time), 0
        self.state = fresh_state(self.state)
        s = self.state
        unsure = np.zeros(len(self.goal), dtype=np.bool_)
        while done < steps:
            n, t = _fleet_steps(
                s.position, s.velocity, s.acceleration, self.goal, self.index, self.arrived,
                self.waypoints, self.pauses, self.count, self.start_time, self.max_speed,
                self.max_acceleration, t, float(dt), steps - done, ARRIVAL_TOLERANCE, unsure,
            )  # fmt: skip
            done += n
            for row in np.flatnonzero(unsure).tolist():
                wp = self.waypoints[row, self.index[row]]
                if np.linalg.norm(s.position[row].copy() - wp) <= ARRIVAL_TOLERANCE:
                    self.arrived[row] = t
            unsure[:] = False


@jit
def _fleet_steps(p, v, a, goal, index, arrived, waypoints, pauses, count, start_time, v_max,
                 a_max, t, dt, steps, tol, unsure):  # fmt: skip
    """Up to ``steps`` physics steps of the fleet in place, from the container's clock ``t``:
    each :meth:`Waypoints.before_step`, the goal branch of
    :meth:`~shoal.world.interferers.base.Interferers.step` (the same arithmetic as
    :func:`~shoal.world.interferers.base.goal_step`), :meth:`Waypoints.after_step`. Returns
    (steps done, clock); stops after a step where an arrival test lies within 1e-9 m of
    ``tol``, those rows flagged in ``unsure`` (their arrival not yet noted)."""
    k = p.shape[0]
    v_cmd = np.empty((k, 3))
    for step in range(steps):
        for q in range(k):  # before_step
            if t >= start_time[q]:
                i = index[q]
                w = arrived[q]
                if w == w and i < count[q] - 1 and t >= w + pauses[q, i]:
                    index[q] = i + 1
                    arrived[q] = np.nan
                goal[q] = waypoints[q, index[q]]
        for q in range(k):  # the goal's braking profile
            braking_command(p, v, goal, a_max, v_max, dt, dt * dt, q, v_cmd)
        point_mass_steps(p, v, a, v_cmd, a_max, v_max, dt, 1)
        t += dt
        stop = False
        for q in range(k):  # after_step
            if arrived[q] == arrived[q] or t < start_time[q]:
                continue
            i = index[q]
            o0, o1, o2 = (
                p[q, 0] - waypoints[q, i, 0],
                p[q, 1] - waypoints[q, i, 1],
                (p[q, 2] - waypoints[q, i, 2]),
            )
            dist = np.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
            if abs(dist - tol) <= 1e-9:
                unsure[q] = True
                stop = True
            elif dist <= tol:
                arrived[q] = t
        if stop:
            return step + 1, t
    return steps, t
