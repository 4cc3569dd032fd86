"""Relative localisation of neighbours and detection of interferers, for all agents at once.

This is the boundary between the world and the onboard controllers: :meth:`Sensing.observe`
reads the true state (positions, velocities) and returns :class:`Observations`, the only thing
the controllers see. Each observation is a pair (observer ``j``, target ``i``) with the
measured relative position ``p_ji = p_i - p_j`` (m).

Error model (per observation, independent, from the seeded generator):

* range: the sensor sees targets with ``||p_ji|| <= range`` (neighbours: ``r_B`` by default,
  8 m; interferers: 12 m, the paper's detection distance);
* ``dropout``: each observation is missing with this probability (UVDAR markers drop out);
* ``noise``: the error model (:mod:`shoal.sensors.errors`, picked by ``noise.model``); the
  default ``gaussian`` (:class:`NoiseConfig`) is an isotropic Gaussian ``sigma`` (m), plus a
  range error of standard deviation ``range_fraction * ||p_ji||`` along the line of sight and
  a lateral error of ``lateral_fraction * ||p_ji||`` across it (UVDAR: about 0.1 and 0.012).
  In 2-D scenarios the error stays in the horizontal plane;
* ``latency`` (s, rounded to whole control steps): the controller at step k receives what was
  measured at step k - L (nothing during the first L steps).

Neighbour velocities are *not* sensed: the controllers estimate them from the sequence of
relative positions (:mod:`shoal.estimation`). ``velocity: ground_truth`` is an explicit,
documented escape hatch for experiments that want to rule the estimator out; it hands the true
absolute neighbour velocities to the controller.

Richer, UVDAR-specific error models (bearing-only band, marker counts) plug in as error
models (:mod:`shoal.sensors.error_template`); other sensing by subclassing :class:`Sensing`.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from shoal.boundary import Observations
from shoal.config import MAX_DISTANCE, MAX_LATENCY, ConfigModel
from shoal.neighbors import KDTreeSearch, NeighborSearch, cross_pairs, relative_vectors
from shoal.sensors.gaussian import NoiseConfig
from shoal.sensors.registry import ErrorConfig, make_error_model

__all__ = [
    "DetectionConfig",
    "LocalizationConfig",
    "NoiseConfig",
    "Observations",
    "Sensing",
    "SensingConfig",
]


class _Model(ConfigModel):
    """Unknown keys, non-finite numbers and booleans for numbers are rejected (ConfigModel)."""


class LocalizationConfig(_Model):
    """Relative localisation of neighbours (UVDAR-like)."""

    range: float | None = Field(
        None,
        gt=0,
        le=MAX_DISTANCE,
        description="localisation range [m]; None: the neighbour radius r_B; at most 1000 m",
    )
    noise: ErrorConfig = NoiseConfig()
    dropout: float = Field(0.0, ge=0, lt=1, description="probability an observation is missing")
    latency: float = Field(
        0.0,
        ge=0,
        le=MAX_LATENCY,
        description="measurement age when delivered [s]; at most 60 s (each step of latency "
        "holds a step of observations in memory)",
    )
    velocity: str = Field(
        "estimated",
        pattern="^(estimated|ground_truth)$",
        description="'estimated' (onboard filter) or 'ground_truth' (explicit option)",
    )


class DetectionConfig(_Model):
    """Detection of interferers."""

    range: float = Field(
        12.0,
        gt=0,
        le=MAX_DISTANCE,
        description="detection range [m] (paper: 12 m); at most 1000 m",
    )
    noise: ErrorConfig = NoiseConfig()
    dropout: float = Field(0.0, ge=0, lt=1, description="probability a detection is missing")
    latency: float = Field(
        0.0, ge=0, le=MAX_LATENCY, description="measurement age when delivered [s]; at most 60 s"
    )


class SensingConfig(_Model):
    neighbors: LocalizationConfig = LocalizationConfig()
    interferers: DetectionConfig = DetectionConfig()


class Sensing:
    """The sensors of all agents; call :meth:`observe` once per control step."""

    def __init__(
        self,
        config: SensingConfig,
        neighbor_radius: float,
        control_period: float,
        rng: np.random.Generator,
        planar: bool = True,
        search: NeighborSearch | None = None,
    ) -> None:
        self.config = config
        self.neighbor_range = config.neighbors.range or neighbor_radius
        self.rng = rng
        self.planar = planar
        self.search = search or KDTreeSearch()
        self._nb_error = make_error_model(config.neighbors.noise, planar)
        self._it_error = make_error_model(config.interferers.noise, planar)
        self._nb_delay = round(config.neighbors.latency / control_period)
        self._it_delay = round(config.interferers.latency / control_period)
        self._nb_queue: deque[tuple] = deque()
        self._it_queue: deque[tuple] = deque()

    def observe(
        self,
        time: float,
        positions: NDArray[np.float64],
        velocities: NDArray[np.float64],
        interferer_positions: NDArray[np.float64],
    ) -> Observations:
        """Measure now; return what the controllers receive now (after latency)."""
        cfg = self.config
        n = len(positions)
        # neighbours
        positions = np.ascontiguousarray(positions, dtype=np.float64)
        i, j, true_rel = self.search.pairs_relative(positions, self.neighbor_range)
        if cfg.neighbors.dropout > 0:
            keep = self._survivors(len(i), cfg.neighbors.dropout)
            i, j, true_rel = i[keep], j[keep], true_rel[keep]
        rel = self._nb_error.apply(true_rel, self.rng)
        vel = velocities[j] if cfg.neighbors.velocity == "ground_truth" else None
        self._nb_queue.append((i, j, rel, vel))
        # interferers
        ipos = np.ascontiguousarray(interferer_positions, dtype=np.float64).reshape(-1, 3)
        a, r = cross_pairs(positions, ipos, cfg.interferers.range)
        if cfg.interferers.dropout > 0:
            keep = self._survivors(len(a), cfg.interferers.dropout)
            a, r = a[keep], r[keep]
        irel = self._it_error.apply(relative_vectors(positions, a, ipos, r), self.rng)
        self._it_queue.append((a, r, irel))

        empty = Observations.empty(time, n)
        nb = (
            self._nb_queue.popleft()
            if len(self._nb_queue) > self._nb_delay
            else (empty.neighbor_owner, empty.neighbor_id, empty.neighbor_rel, None)
        )
        it = (
            self._it_queue.popleft()
            if len(self._it_queue) > self._it_delay
            else (empty.interferer_owner, empty.interferer_id, empty.interferer_rel)
        )
        return Observations(time, n, nb[0], nb[1], nb[2], it[0], it[1], it[2], nb[3])

    def _survivors(self, count: int, dropout: float) -> NDArray[np.bool_]:
        if dropout <= 0 or count == 0:
            return np.ones(count, dtype=bool)
        return self.rng.random(count) >= dropout
