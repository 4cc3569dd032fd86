"""The interferers: the objects that chase the swarm (paper section 2, "a flying interferer
that is actively pursuing the swarming UAVs"), and the registry of their strategies.

Each interferer is part of the simulated world, not onboard software: its strategy may read the
true state of the swarm. The paper assumes it flies at most 90 % of the swarm's maximum speed
with the same or tighter dynamic constraints; :class:`Interferers` enforces that (an interferer
is never faster than ``swarm_max_speed`` nor more agile than ``swarm_max_acceleration``,
whatever its config says).

The package is laid out as a plug-in point:

* :mod:`~shoal.world.interferers.base`: the point-mass physics, the strategy interface
  (:class:`Strategy`, :class:`StrategyConfig`) and the container :class:`Interferers`;
* one module per strategy (its config, its bounds, its steering; each module's docstring says
  what it does);
* :mod:`~shoal.world.interferers.strategy_template`: the documented template a new strategy starts
  from, with the three steps to add one;
* here, the registry :data:`STRATEGIES`, one line per strategy, from which
  :data:`InterfererConfig`, the discriminated union (on ``strategy``) of their configs that
  scenario files are validated against, is built.

``frame: swarm`` makes ``start`` (and a strategy's other points) offsets from the swarm
centroid at t = 0; ``outside`` (the pursuit strategies and ``approach``) places the start
beyond the farthest agent instead, so that it lies outside the swarm for any size. Several
interferers coordinate through the ``pincer`` strategy: K entries with the same ``count``
close on the swarm from evenly spread sides, each computing its side from the swarm's state
(no messages between them). Not modelled: evasion by the interferer, obstacles, detection
of the interferer (that is the sensing module's job).
"""

from __future__ import annotations

from shoal.world.interferers.approach import Approach, ApproachInterferer
from shoal.world.interferers.base import (
    DEFAULT_SPEED_RATIO,
    GoalCommand,
    Interferers,
    OwnState,
    Steering,
    Strategy,
    StrategyConfig,
    SwarmView,
    VelocityCommand,
    config_union,
)
from shoal.world.interferers.intercept import Intercept
from shoal.world.interferers.pincer import Pincer, PincerInterferer
from shoal.world.interferers.pursuit import Pursuit, PursuitInterferer
from shoal.world.interferers.waypoints import ARRIVAL_TOLERANCE, Waypoints, WaypointsInterferer

__all__ = [
    "ARRIVAL_TOLERANCE",
    "DEFAULT_SPEED_RATIO",
    "STRATEGIES",
    "ApproachInterferer",
    "GoalCommand",
    "InterfererConfig",
    "Interferers",
    "OwnState",
    "PincerInterferer",
    "PursuitInterferer",
    "Steering",
    "Strategy",
    "StrategyConfig",
    "SwarmView",
    "VelocityCommand",
    "WaypointsInterferer",
    "config_union",
]

#: The registry: every strategy a scenario file may name, one line each.
STRATEGIES: tuple[type[Strategy], ...] = (
    Waypoints,
    Pursuit,
    Intercept,
    Approach,
    Pincer,
)

#: One interferer's configuration; ``strategy`` selects the class.
InterfererConfig = config_union(STRATEGIES)
