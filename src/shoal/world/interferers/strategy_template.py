"""Template of an interferer strategy: copy this file to write a new one.

A strategy decides where one interferer goes. It is part of the simulated world, not onboard
software, so it may read the true state of the swarm. The container
(:class:`~shoal.world.interferers.base.Interferers`) owns the physics (an acceleration-limited point
mass) and enforces the bounds; a strategy only chooses how to steer.

Adding a strategy takes three steps:

1. Copy this file to ``src/shoal/world/interferers/<name>.py``. Rename the config class, its
   ``strategy`` tag (what scenario files write) and the strategy class; give the config its
   fields, each with its unit in its description; write :meth:`TemplateStrategy.limits` and
   :meth:`TemplateStrategy.command` (and the physics-rate hooks if it needs them).
2. Add the strategy class to the registry, ``STRATEGIES`` in
``shoal/world/interferers/__init__.py``:
   scenario files then accept its tag, with its config validated.
3. Write its test, ``tests/test_<name>.py``: its behaviour against a swarm, its bounds, its
   config's validation, and a run of a scenario using it.

Inputs and outputs, with their units:

* built once per run, from

  - ``config``: the validated config (an instance of ``config_type``);
  - ``self.start`` (3,) m: initial position, world frame (``config.start`` resolved in
    ``config.frame``); ``self.origin`` (3,) m: the origin of the config's points (the swarm
    centroid at t = 0 for ``frame: swarm``, else zero), to resolve further points;
  - :meth:`~TemplateStrategy.limits` gets ``swarm_max_speed`` m/s and
    ``swarm_max_acceleration`` m/s^2 and returns this interferer's ``(max_speed m/s,
    max_acceleration m/s^2)``; the container caps both at the swarm's and stores the capped
    values in ``self.max_speed``, ``self.max_acceleration``;

* every control step, :meth:`~TemplateStrategy.command` gets

  - ``time``: float, s;
  - ``own_state.position`` (3,) m and ``own_state.velocity`` (3,) m/s, world frame;
  - ``swarm_view.positions`` (N, 3) m and ``swarm_view.velocities`` (N, 3) m/s, the agents'
    true states, world frame (N may be 0);

  and returns either

  - ``VelocityCommand(velocity)``: (3,) m/s, held until the next control step (zero brakes
    at the acceleration bound, then holds), or
  - ``GoalCommand(goal)``: (3,) m, a point flown with a braking profile evaluated at the
    physics rate, so that the interferer stops on it;

* optionally, around every physics step (override only if needed: a strategy without them
  lets the container run a control period of velocity commands in one compiled call):

  - ``before_step(time s, own_state)`` returns a new goal point (3,) m, or None to keep the
    steering;
  - ``after_step(time s, own_state)``, with time and state already advanced by the step.

This module is not registered: its ``template`` tag is not accepted in scenario files. Its
strategy is a working example: it holds at ``start`` until ``start_time``, then flies at the
constant ``velocity`` (within its bounds).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from shoal.world.interferers.base import (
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

__all__ = ["TemplateInterferer", "TemplateStrategy"]


class TemplateInterferer(StrategyConfig):
    """An interferer flying at a constant velocity from ``start_time``."""

    # ``strategy``, ``start`` and ``frame`` come first in every config: the container reads
    # the last two, the registry tells configs apart by the first.
    strategy: Literal["template"] = Field(description="strategy tag [-]")
    start: Vec3 = Field(description="initial position (frame: see `frame`) [m]")
    frame: Literal["world", "swarm"] = Field(
        "world",
        description="'world': absolute start; 'swarm': offset from the swarm centroid at t = 0 [-]",
    )
    velocity: Vec3 = Field(description="velocity flown from `start_time`, world frame [m/s]")
    start_time: float = Field(0.0, ge=0, description="hold at `start` until this time [s]")
    max_acceleration: float | None = Field(
        None,
        gt=0,
        description="acceleration bound; None: the swarm's; never above the swarm's [m/s^2]",
    )


class TemplateStrategy(Strategy):
    """Flies :class:`TemplateInterferer` (module docstring)."""

    config_type = TemplateInterferer
    config: TemplateInterferer

    def limits(self, swarm_max_speed: float, swarm_max_acceleration: float) -> tuple[float, float]:
        """Speed: the swarm's, m/s (the container caps at it anyway); acceleration:
        ``max_acceleration`` capped at the swarm's, m/s^2."""
        return swarm_max_speed, acceleration_bound(
            self.config.max_acceleration, swarm_max_acceleration
        )

    def command(self, time: float, own_state: OwnState, swarm_view: SwarmView) -> Steering:
        """Hold at ``start`` before ``start_time``, then fly ``velocity`` (m/s)."""
        if time < self.config.start_time:
            return GoalCommand(self.start)
        return VelocityCommand(np.asarray(self.config.velocity, dtype=float))
