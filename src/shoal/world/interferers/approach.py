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

import functools
from typing import Literal, Self

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator

from shoal.config import MAX_ACCELERATION, MAX_DISTANCE, MAX_DURATION, MAX_SPEED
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
from shoal.world.interferers.pursuit import centroid_of, nearest_row

__all__ = ["STOP_TOLERANCE", "Approach", "ApproachInterferer", "approach_steering"]

#: How close to ``stop_distance`` (m) the nearest agent must be for the hold to start.
STOP_TOLERANCE = 0.05

#: The phases, in the order they are flown (their codes in :func:`approach_steering`).
PHASES = ("wait", "approach", "hold", "leave", "done")


@jit
def approach_steering(time, positions, swarm, lo, hi, phase, hold_start, hover, table, start,
                      use_goal, goal, velocity):  # fmt: skip
    """:meth:`Approach.command` of K interferers at once, the same arithmetic: interferer k
    at ``positions[k]`` (m) sees the swarm rows ``lo[k]`` to ``hi[k] - 1`` of ``swarm`` (m).

    ``phase`` (K,) codes of :data:`PHASES`, ``hold_start`` (K,) s and ``hover`` (K, 3) m are
    its state, advanced in place (a phase entered now begins at ``time``); ``table`` (K, 5)
    holds ``start_time``, ``stop_distance``, ``hold``, ``leave_distance`` and the speed bound
    of each, ``start`` (K, 3) m its start. Writes the steering into ``use_goal`` (K,),
    ``goal`` and ``velocity`` (K, 3).
    """
    for k in range(positions.shape[0]):
        p0, p1, p2 = positions[k, 0], positions[k, 1], positions[k, 2]
        n = hi[k] - lo[k]
        use_goal[k] = True
        if phase[k] == 0:
            if time < table[k, 0] or n == 0:
                goal[k] = start[k]
                continue
            phase[k] = 1
        if n == 0:
            use_goal[k] = False
            velocity[k] = 0.0
            continue
        q = swarm[lo[k] + nearest_row(swarm[lo[k] : hi[k]], p0, p1, p2)]
        e0, e1, e2 = q[0] - p0, q[1] - p1, q[2] - p2
        nearest = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        c0, c1, c2 = centroid_of(swarm, lo[k], hi[k])
        if phase[k] == 1:
            gap = nearest - table[k, 1]
            if gap > STOP_TOLERANCE:
                t0, t1, t2 = c0 - p0, c1 - p1, c2 - p2
                length = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
                if length > 0.0:
                    m = length if length < gap else gap
                    goal[k, 0] = p0 + t0 / length * m
                    goal[k, 1] = p1 + t1 / length * m
                    goal[k, 2] = p2 + t2 / length * m
                    continue
            phase[k], hold_start[k] = 2, time
            hover[k] = positions[k]
        if phase[k] == 2:
            if time < hold_start[k] + table[k, 2]:
                goal[k] = hover[k]
                continue
            phase[k] = 3
        if phase[k] == 3:
            if nearest < table[k, 3]:
                a0, a1, a2 = p0 - c0, p1 - c1, p2 - c2
                length = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
                if length > 0.0:
                    a0, a1, a2 = a0 / length, a1 / length, a2 / length
                else:
                    a0, a1, a2 = 1.0, 0.0, 0.0
                use_goal[k] = False
                s = table[k, 4]
                velocity[k, 0], velocity[k, 1], velocity[k, 2] = a0 * s, a1 * s, a2 * s
                continue
            phase[k] = 4
            hover[k] = positions[k]
        goal[k] = hover[k]


@functools.lru_cache(maxsize=64)
def _table(strategies: tuple[Approach, ...]) -> tuple[Array, Array]:
    c = [s.config for s in strategies]
    table = np.array([
        (x.start_time, x.stop_distance, x.hold, x.leave_distance, s.max_speed)
        for x, s in zip(c, strategies, strict=True)
    ], dtype=float).reshape(-1, 5)  # fmt: skip
    return table, np.array([s.start for s in strategies], dtype=float).reshape(-1, 3)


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

    @classmethod
    def fleet_command(cls, strategies: list, time: float, positions: Array, swarm: Array,
                      velocities: Array, lo: NDArray[np.int64],
                      hi: NDArray[np.int64]) -> FleetSteering:  # fmt: skip
        """:meth:`command` of K interferers of this class at once (positions (K, 3) m; each
        one's swarm is rows ``lo[k]`` to ``hi[k] - 1`` of ``swarm``), the same steering and
        the same phases (:func:`approach_steering`)."""
        k = len(strategies)
        code = {name: i for i, name in enumerate(PHASES)}
        phase = np.array([code[s.phase] for s in strategies], dtype=np.int64)
        hold_start = np.array([s.phases.get("hold", np.nan) for s in strategies])
        hover = np.zeros((k, 3))
        for i, s in enumerate(strategies):
            if s._hover is not None:
                hover[i] = s._hover
        before = phase.copy()
        use_goal, goal, velocity = np.empty(k, dtype=np.bool_), np.zeros((k, 3)), np.zeros((k, 3))
        table, start = _table(tuple(strategies))
        approach_steering(
            float(time), np.ascontiguousarray(positions, dtype=float), swarm, lo, hi, phase,
            hold_start, hover, table, start, use_goal, goal, velocity,
        )  # fmt: skip
        for i in np.flatnonzero(phase != before).tolist():
            s = strategies[i]
            for entered in PHASES[before[i] + 1 : phase[i] + 1]:
                s._enter(entered, float(time))
                if entered in ("hold", "done"):
                    s._hover = hover[i].copy()
        return FleetSteering(use_goal, goal, velocity)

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
