"""Relative localisation of neighbours and detection of interferers, for all agents at once.

This is the boundary between the world and the onboard controllers: :meth:`Sensing.observe`
reads the true state (positions, velocities) and returns :class:`Observations`, the only thing
the controllers see. Each observation is a pair (observer ``j``, target ``i``) with the
measured relative position ``p_ji = p_i - p_j`` (m).

Error model (per observation, independent, from the seeded generator):

* range: the sensor sees targets with ``||p_ji|| <= range`` (neighbours: ``r_B`` by default,
  8 m; interferers: 12 m, the paper's detection distance);
* ``dropout``: each observation is missing with this probability (UVDAR markers drop out);
* ``noise``: the error model (:mod:`shoal.world.sensors.errors`, picked by ``noise.model``); the
  default ``gaussian`` (:class:`NoiseConfig`) is an isotropic Gaussian ``sigma`` (m), plus a
  range error of standard deviation ``range_fraction * ||p_ji||`` along the line of sight and
  a lateral error of ``lateral_fraction * ||p_ji||`` across it (UVDAR: about 0.1 and 0.012).
  In 2-D scenarios the error stays in the horizontal plane;
* ``latency`` (s, rounded to whole control steps): the controller at step k receives what was
  measured at step k - L (nothing during the first L steps).

Neighbour velocities are *not* sensed: the controllers estimate them from the sequence of
relative positions (:mod:`shoal.onboard.estimation`). ``velocity: ground_truth`` is an explicit,
documented escape hatch for experiments that want to rule the estimator out; it hands the true
absolute neighbour velocities to the controller.

A ``uvdar`` section in a sensor's configuration (:class:`~shoal.world.sensors.uvdar.UvdarConfig`)
replaces the ideal detection and the ``noise`` model of that sensor by the UVDAR model
(:mod:`shoal.world.sensors.uvdar`: detection probability over distance, the cameras' fields of view,
optional occlusion, marker dropout, blink-code identification delay, UVDAR errors); range,
``dropout`` and ``latency`` still apply. Without it the sensor is the ideal one above, draw for
draw. Other error models plug in as error models (:mod:`shoal.world.sensors.error_template`); other
sensing by subclassing :class:`Sensing`.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_serializer, model_validator

from shoal.boundary import Observations
from shoal.config import MAX_DISTANCE, MAX_LATENCY, ConfigModel
from shoal.world.neighbors import (
    KDTreeSearch,
    NeighborSearch,
    cross_pairs,
    cross_pairs_relative,
    relative_vectors,
)
from shoal.world.sensors.gaussian import NoiseConfig
from shoal.world.sensors.gnss import GnssConfig
from shoal.world.sensors.obstacles import ObstacleSensingConfig
from shoal.world.sensors.registry import ErrorConfig, make_error_model
from shoal.world.sensors.uvdar import REFERENCE_RANGE, UvdarConfig, UvdarSensor

__all__ = [
    "DetectionConfig",
    "LocalizationConfig",
    "NoiseConfig",
    "Observations",
    "Sensing",
    "SensingConfig",
]


#: From this many agents the UVDAR neighbour sensor without occlusion takes each pair's
#: relative position from the positions where its kernels read it (the search's subtraction,
#: the same bits), and the search makes no (P, 3) vectors: 24 B a pair not held through the
#: sense phase (480 MB at 10^6 agents). Below, reading the search's vectors is faster than
#: gathering the two positions (the sensor's kernels about a tenth slower at N = 1,000).
POSITIONS_AGENTS = 50_000


class _Model(ConfigModel):
    """Unknown keys, non-finite numbers and booleans for numbers are rejected (ConfigModel)."""


_UVDAR_DESCRIPTION = (
    "the UVDAR sensor model (shoal.world.sensors.uvdar) with these settings ({} for the defaults); "
    "None: ideal detection with the noise model [-]"
)


class _SensorModel(_Model):
    """What both sensors share: the optional ``uvdar`` section, which excludes ``noise``."""

    @model_validator(mode="after")
    def _uvdar_or_noise(self):  # type: ignore[no-untyped-def]
        if getattr(self, "uvdar", None) is not None and "noise" in self.model_fields_set:
            raise ValueError(
                "uvdar: the UVDAR model has its own errors (uvdar.errors); remove noise"
            )
        return self

    @model_validator(mode="after")
    def _uvdar_ranges_ordered(self):  # type: ignore[no-untyped-def]
        uvdar = getattr(self, "uvdar", None)
        if uvdar is not None:  # an unset range is its default, scaled as the sensor scales it
            uvdar.ranges(self.uvdar_scale())
        return self

    def uvdar_scale(self) -> float:
        """The factor of the UVDAR model's default ranges for this sensor."""
        return 1.0

    # A sensor without uvdar dumps as before, and one with it without the (unused) noise, so
    # resolved scenarios read back unchanged.
    @model_serializer(mode="wrap")
    def _drop_absent_uvdar(self, handler):  # type: ignore[no-untyped-def]
        out = handler(self)
        if isinstance(out, dict):
            if out.get("uvdar", ...) is None:
                del out["uvdar"]
            elif "uvdar" in out:
                out.pop("noise", None)
        return out


class LocalizationConfig(_SensorModel):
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
    uvdar: UvdarConfig | None = Field(None, description=_UVDAR_DESCRIPTION)


class DetectionConfig(_SensorModel):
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
    uvdar: UvdarConfig | None = Field(None, description=_UVDAR_DESCRIPTION)

    def uvdar_scale(self) -> float:
        """The UVDAR model's default ranges scale with the detection range."""
        return self.range / REFERENCE_RANGE


class SensingConfig(_Model):
    neighbors: LocalizationConfig = LocalizationConfig()
    interferers: DetectionConfig = DetectionConfig()
    gnss: GnssConfig | None = Field(
        None,
        description="a GNSS-like fix per agent, the common frame in which alarms share the "
        "detected interferer's position (shoal.world.sensors.gnss); None: no fix, nothing shared",
    )
    obstacles: ObstacleSensingConfig | None = Field(
        None,
        description="the obstacle sensor (shoal.world.sensors.obstacles); None: its defaults "
        "where the world has obstacles (world.obstacles, world.forest), else none [-]",
    )


class Sensing:
    """The sensors of all agents; call :meth:`observe` once per control step.

    Parameters
    ----------
    config : SensingConfig
        Both sensors' settings.
    neighbor_radius : float
        r_B, m: the neighbour sensor's range when ``config.neighbors.range`` is None.
    control_period : float
        Time between :meth:`observe` calls, s.
    rng : numpy.random.Generator
        The sensing generator: every draw of both sensors, neighbours first.
    planar : bool
        Whether the scenario is 2-D.
    search : NeighborSearch or None
        The pair search (default: a k-d tree).
    body_radius : float
        Radius of an agent's body sphere, m (UVDAR occlusion only).
    """

    def __init__(
        self,
        config: SensingConfig,
        neighbor_radius: float,
        control_period: float,
        rng: np.random.Generator,
        planar: bool = True,
        search: NeighborSearch | None = None,
        body_radius: float = 0.0,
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
        self.control_period = control_period
        nb_uv, it_uv = config.neighbors.uvdar, config.interferers.uvdar
        self._nb_uvdar = (
            None
            if nb_uv is None
            else UvdarSensor(
                nb_uv, *nb_uv.ranges(config.neighbors.uvdar_scale()), control_period, planar,
                body_radius, config.neighbors.dropout,
            )
        )  # fmt: skip
        self._it_uvdar = (
            None
            if it_uv is None
            else UvdarSensor(
                it_uv, *it_uv.ranges(config.interferers.uvdar_scale()),
                control_period, planar, body_radius, config.interferers.dropout,
            )
        )  # fmt: skip
        if (
            self._nb_uvdar is not None
            and self._it_uvdar is not None
            and self._it_uvdar.observer_heading.speed == self._nb_uvdar.observer_heading.speed
        ):  # the same headings of the same agents: one update a step for both sensors
            self._it_uvdar.observer_heading = self._nb_uvdar.observer_heading
        self._last_ipos: NDArray[np.float64] | None = None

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
        uv = self._nb_uvdar
        if uv is not None:
            true_rel = occluders = at = None
            if uv.config.occlusion or n < POSITIONS_AGENTS:  # the occlusion reads them
                i, j, true_rel = self.search.pairs_relative(positions, self.neighbor_range)
                occluders = (i, j, true_rel)
            else:  # the sensor takes each pair's relative position from the positions (the
                # search's subtraction): the pairs' (P, 3) vectors are not held
                i, j = self.search.pairs(positions, self.neighbor_range)
                at = (positions, positions)
            heading = uv.observer_heading.update(velocities)
            keep, rel = uv.sense(
                i, j, true_rel, heading, heading, n, self.rng, occluders=occluders,
                observer_trig=uv.observer_heading.trig(), positions=at,
            )  # fmt: skip
            i, j, rel = uv.publish(i, j, rel, keep, positions, n)
        else:
            i, j, true_rel = self.search.pairs_relative(positions, self.neighbor_range)
            if cfg.neighbors.dropout > 0:
                keep = self._survivors(len(i), cfg.neighbors.dropout)
                i, j, true_rel = i[keep], j[keep], true_rel[keep]
            rel = self._nb_error.apply(true_rel, self.rng)
        vel = velocities[j] if cfg.neighbors.velocity == "ground_truth" else None
        self._nb_queue.append((i, j, rel, vel))
        # interferers
        ipos = np.ascontiguousarray(interferer_positions, dtype=np.float64).reshape(-1, 3)
        if self._it_uvdar is not None:
            a, r, true_rel = cross_pairs_relative(positions, ipos, cfg.interferers.range)
            a, r, irel = self._uvdar_interferers(a, r, true_rel, positions, velocities, ipos)
        else:
            a, r = cross_pairs(positions, ipos, cfg.interferers.range)
            if cfg.interferers.dropout > 0:
                keep = self._survivors(len(a), cfg.interferers.dropout)
                a, r = a[keep], r[keep]
            irel = self._it_error.apply(relative_vectors(positions, a, ipos, r), self.rng)
        self._it_queue.append((a, r, irel))

        return self._deliver(time, n)

    def _deliver(self, time: float, n: int) -> Observations:
        """What the controllers receive now: the measurements queued ``latency`` steps ago
        (nothing during the first steps of a latency)."""
        nb = self._nb_queue.popleft() if len(self._nb_queue) > self._nb_delay else None
        it = self._it_queue.popleft() if len(self._it_queue) > self._it_delay else None
        if nb is None or it is None:
            empty = Observations.empty(time, n)
            if nb is None:
                nb = (empty.neighbor_owner, empty.neighbor_id, empty.neighbor_rel, None)
            if it is None:
                it = (empty.interferer_owner, empty.interferer_id, empty.interferer_rel)
        return Observations(time, n, nb[0], nb[1], nb[2], it[0], it[1], it[2], nb[3])

    def _uvdar_interferers(self, a, r, true_rel, positions, velocities, ipos):  # type: ignore[no-untyped-def]
        """The UVDAR interferer sensor on the pairs ``a``, ``r`` in range and their true
        relative positions: interferer headings from their displacement since the last call;
        occluders from a search at the detection range (only when occlusion is on)."""
        uv = self._it_uvdar
        assert uv is not None
        last = self._last_ipos
        if last is None or last.shape != ipos.shape:
            target_heading = uv.target_heading.update(np.zeros_like(ipos))
        else:  # the velocities (ipos - last) / control period, in the headings' pass
            target_heading = uv.target_heading.update_moved(ipos, last, self.control_period)
        self._last_ipos = ipos.copy()
        if self._nb_uvdar is not None and uv.observer_heading is self._nb_uvdar.observer_heading:
            heading = uv.observer_heading.value  # updated this step by the neighbour sensor
        else:
            heading = uv.observer_heading.update(velocities)
        occluders = None
        if uv.config.occlusion and len(a):
            occluders = self.search.pairs_relative(positions, self.config.interferers.range)
        keep, irel = uv.sense(
            a, r, true_rel, heading, target_heading, len(ipos), self.rng,
            occluders=occluders, same_kind=False, observer_trig=uv.observer_heading.trig(),
            target_trig=uv.target_heading.trig(),
        )  # fmt: skip
        return uv.publish(a, r, irel, keep, positions, len(ipos))

    def _survivors(self, count: int, dropout: float) -> NDArray[np.bool_]:
        if dropout <= 0 or count == 0:
            return np.ones(count, dtype=bool)
        return self.rng.random(count) >= dropout
