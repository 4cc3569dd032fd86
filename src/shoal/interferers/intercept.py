"""The ``intercept`` strategy: level flight towards where the nearest agent will be.

From ``start_time``, the interferer aims at the nearest agent's predicted position: with the
agent at ``p_t`` moving at ``v_t`` (its current, true state) and the interferer at ``p_i``
flying at ``s = speed_ratio * swarm_max_speed``, the interception time is the smallest
positive root of ``|p_t + v_t t - p_i| = s t`` (:func:`intercept_point`), and the interferer
flies horizontally towards ``p_t + v_t t`` at ``s``, keeping its altitude as the pursuit
strategies do. With no positive root (a target it cannot catch at constant velocity) it aims
at the target's current position, i.e. it falls back to pure pursuit. From ``stop_time`` it
brakes and holds; before ``start_time`` it holds at ``start``.

The prediction assumes the target keeps its velocity; it is redone at every control step, so
a manoeuvring target is tracked with a lag of one control step. The nearest agent is chosen
by current distance, as ``pursue_nearest`` does, not by the earliest interception.
"""

from __future__ import annotations

import math
from typing import Literal, Self

import numpy as np
from numpy.typing import ArrayLike
from pydantic import Field, model_validator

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
from shoal.interferers.pursuit import level_pursuit, nearest_row

__all__ = ["Intercept", "InterceptInterferer", "intercept_point"]


def intercept_point(
    position: ArrayLike, target_position: ArrayLike, target_velocity: ArrayLike, speed: float
) -> Array:
    """Where a level flyer at ``speed`` meets a target moving at constant velocity.

    Solves ``|d + v t| = speed t`` for the smallest ``t > 0``, with ``d`` and ``v`` the
    horizontal parts of the target's offset and velocity: the flyer keeps its altitude, so
    only horizontal distance can be closed. That is ``(v.v - s^2) t^2 + 2 (d.v) t + d.d = 0``.

    Parameters
    ----------
    position : array_like, shape (3,)
        The flyer's position, m.
    target_position : array_like, shape (3,)
        The target's position, m.
    target_velocity : array_like, shape (3,)
        The target's velocity, m/s.
    speed : float
        The flyer's speed, m/s (> 0).

    Returns
    -------
    ndarray, shape (3,)
        ``target_position + target_velocity * t``, m; ``target_position`` itself when there is
        no positive root (the target cannot be caught, or is already reached).
    """
    p = np.asarray(position, dtype=float)
    q = np.asarray(target_position, dtype=float)
    v = np.asarray(target_velocity, dtype=float)
    dx, dy = float(q[0] - p[0]), float(q[1] - p[1])
    vx, vy = float(v[0]), float(v[1])
    a = vx * vx + vy * vy - speed * speed
    b = 2.0 * (dx * vx + dy * vy)
    c = dx * dx + dy * dy
    t = _smallest_positive_root(a, b, c, speed * speed)
    return q.copy() if t is None else q + v * t


def _smallest_positive_root(a: float, b: float, c: float, scale: float) -> float | None:
    """Smallest t > 0 with a t^2 + b t + c = 0 (c >= 0), or None; ``scale`` m^2/s^2 sets what
    counts as a = 0 (target as fast as the flyer: the equation is then linear)."""
    if c == 0.0:
        return None  # on the target already
    if abs(a) <= 1e-12 * scale:
        return -c / b if b < 0.0 else None
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return None
    # The cancellation-free pair of roots: q / a and c / q.
    h = -0.5 * (b + math.copysign(math.sqrt(disc), b))
    roots = [r for r in (h / a, c / h) if r > 0.0]
    return min(roots) if roots else None


class InterceptInterferer(StrategyConfig):
    """An interferer flying to where the nearest agent will be (horizontally)."""

    strategy: Literal["intercept"] = Field(
        description="aim at the nearest agent's predicted position [-]"
    )
    start: Vec3 = Field(description="initial position (frame: see `frame`) [m]")
    speed_ratio: float = Field(
        DEFAULT_SPEED_RATIO,
        gt=0,
        le=1,
        description="flight speed as a fraction of the swarm's max speed (paper: 0.9) [-]",
    )
    start_time: float = Field(0.0, ge=0, description="hold at `start` until this time [s]")
    stop_time: float | None = Field(
        None, ge=0, description="from this time brake and hold; None: never [s]"
    )
    frame: Literal["world", "swarm"] = Field(
        "world",
        description="'world': absolute start; 'swarm': offset from the swarm centroid at t = 0 [-]",
    )
    max_acceleration: float | None = Field(
        None,
        gt=0,
        description="acceleration bound; None: the swarm's; never above the swarm's [m/s^2]",
    )

    @model_validator(mode="after")
    def _stop_after_start(self) -> Self:
        if self.stop_time is not None and self.stop_time < self.start_time:
            raise ValueError(
                f"stop_time={self.stop_time} is before start_time={self.start_time}: "
                "stop_time must be >= start_time, or omitted"
            )
        return self


class Intercept(Strategy):
    """Flies :class:`InterceptInterferer` (module docstring)."""

    config_type = InterceptInterferer
    config: InterceptInterferer

    def limits(self, swarm_max_speed: float, swarm_max_acceleration: float) -> tuple[float, float]:
        """Speed: ``speed_ratio`` x the swarm's, m/s; acceleration: ``max_acceleration``
        capped at the swarm's, m/s^2."""
        c = self.config
        return (
            c.speed_ratio * swarm_max_speed,
            acceleration_bound(c.max_acceleration, swarm_max_acceleration),
        )

    def command(self, time: float, own_state: OwnState, swarm_view: SwarmView) -> Steering:
        """Hold at ``start``, fly towards the interception point, or brake, by the time (s)."""
        c = self.config
        if time < c.start_time:
            return GoalCommand(self.start)
        swarm = swarm_view.positions
        if (c.stop_time is not None and time >= c.stop_time) or len(swarm) == 0:
            return VelocityCommand(np.zeros(3))
        p = own_state.position
        k = nearest_row(swarm, p[0], p[1], p[2])
        aim = intercept_point(p, swarm[k], swarm_view.velocities[k], self.max_speed)
        return VelocityCommand(level_pursuit(aim[0] - p[0], aim[1] - p[1], self.max_speed))
