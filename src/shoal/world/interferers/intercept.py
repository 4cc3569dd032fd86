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
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from pydantic import Field

from shoal.jit import jit
from shoal.world.interferers.base import Array, SwarmView
from shoal.world.interferers.pursuit import (
    Chase,
    ChaseConfig,
    _fleet_table,
    nearest_row,
    nearest_rows,
)

__all__ = ["Intercept", "InterceptInterferer", "intercept_point", "intercept_points"]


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


@jit
def intercept_points(positions, swarm, velocities, targets, speed):
    """:func:`intercept_point` of K flyers at once: flyer k at ``positions[k]`` (m) at
    ``speed[k]`` m/s towards agent row ``targets[k]`` of ``swarm`` / ``velocities`` (m,
    m/s); the same arithmetic, (K, 3) m."""
    out = np.empty((positions.shape[0], 3))
    for k in range(positions.shape[0]):
        q, v = swarm[targets[k]], velocities[targets[k]]
        dx, dy = q[0] - positions[k, 0], q[1] - positions[k, 1]
        a = v[0] * v[0] + v[1] * v[1] - speed[k] * speed[k]
        b = 2.0 * (dx * v[0] + dy * v[1])
        c = dx * dx + dy * dy
        t = _root(a, b, c, speed[k] * speed[k])
        for e in range(3):
            out[k, e] = q[e] if t < 0.0 else q[e] + v[e] * t
    return out


@jit
def _root(a, b, c, scale):
    """:func:`_smallest_positive_root`, compiled; -1.0 for None."""
    if c == 0.0:
        return -1.0
    if abs(a) <= 1e-12 * scale:
        return -c / b if b < 0.0 else -1.0
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return -1.0
    h = -0.5 * (b + math.copysign(math.sqrt(disc), b))
    best = np.inf
    for r in (h / a, c / h):
        if r > 0.0 and r < best:
            best = r
    return best if best < np.inf else -1.0


class InterceptInterferer(ChaseConfig):
    """An interferer flying to where the nearest agent will be (horizontally)."""

    strategy: Literal["intercept"] = Field(
        description="aim at the nearest agent's predicted position [-]"
    )


class Intercept(Chase):
    """Flies :class:`InterceptInterferer` (module docstring)."""

    config_type = InterceptInterferer
    config: InterceptInterferer

    @classmethod
    def aims(cls, strategies, positions, swarm, velocities, lo, hi):  # type: ignore[no-untyped-def]
        """Where each one's nearest agent will be."""
        speed = _fleet_table(tuple(strategies))[3]
        targets = nearest_rows(positions, swarm, lo, hi)
        return intercept_points(positions, swarm, velocities, targets, speed)

    def aim(self, position: Array, swarm_view: SwarmView) -> Array:
        """Where the nearest agent will be if it keeps its velocity (m)."""
        swarm = swarm_view.positions
        k = nearest_row(swarm, position[0], position[1], position[2])
        return intercept_point(position, swarm[k], swarm_view.velocities[k], self.max_speed)
