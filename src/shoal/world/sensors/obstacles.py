"""Onboard sensing of static obstacles: the closest point of every obstacle within a range.

Each agent perceives, for every obstacle of the world (:mod:`shoal.world.obstacles`, the ground in
3-D included) whose closest point lies within ``range``, that point relative to itself
(``closest point - own position``, m), measured with the error model ``noise`` (any
registered model, :mod:`shoal.world.sensors.errors`; the default is exact). The rows reach the
controller as ``Observations.obstacle_owner`` / ``obstacle_rel``, flat and sorted by observer
like the interferer rows, and as ``Perception.obstacle_positions`` per agent. No latency and
no dropout: an obstacle sensor (a depth camera, a lidar) measures the near scene every frame.

The sensor draws from its own generator (the obstacle-sensing stream of the scenario's seed),
so turning obstacles on changes none of the neighbour, interferer or radio draws.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from shoal.config import MAX_DISTANCE, ConfigModel
from shoal.world.obstacles import ObstacleWorld
from shoal.world.sensors.gaussian import NoiseConfig
from shoal.world.sensors.registry import ErrorConfig, make_error_model

__all__ = ["ObstacleSensing", "ObstacleSensingConfig"]


class ObstacleSensingConfig(ConfigModel):
    """The obstacle sensor of every agent (``sensing.obstacles``)."""

    range: float = Field(
        6.0,
        gt=0,
        le=MAX_DISTANCE,
        description="range of the obstacle sensor: obstacles whose closest point is farther "
        "are not perceived [m]; at most 1000 m",
    )
    inside: Literal["zero", "out"] = Field(
        "zero",
        description="what an agent inside an obstacle senses of it: 'zero', a zero vector "
        "(no direction); 'out', minus the vector to the nearest surface point (the way out, "
        "so that the static-obstacle term pushes the agent out; ObstacleWorld.closest) [-]",
    )
    noise: ErrorConfig = Field(
        default_factory=NoiseConfig,
        description="error model of the measured closest points (shoal.world.sensors.errors); "
        "default: exact [-]",
    )


class ObstacleSensing:
    """The obstacle sensors of all agents; call :meth:`observe` once per control step.

    Parameters
    ----------
    config : ObstacleSensingConfig
    world : ObstacleWorld
        The obstacles (the ground included where it is sensed).
    rng : numpy.random.Generator
        The obstacle-sensing generator (every draw of the error model).
    planar : bool
        Whether the scenario is 2-D (errors stay horizontal).
    """

    def __init__(
        self,
        config: ObstacleSensingConfig,
        world: ObstacleWorld,
        rng: np.random.Generator,
        planar: bool = True,
    ) -> None:
        self.config = config
        self.world = world
        self.rng = rng
        self._error = make_error_model(config.noise, planar)

    def observe(self, positions: NDArray[np.float64]) -> tuple[NDArray[np.intp], NDArray]:
        """Measure now from the true ``positions`` (N, 3) m: the observer of each row (P,),
        sorted, and the measured closest points relative to the observer (P, 3) m (for an
        agent inside an obstacle, as ``inside`` says)."""
        owner, _, rel = self.world.closest(positions, self.config.range, self.config.inside)
        return owner, self._error.apply(rel, self.rng)
