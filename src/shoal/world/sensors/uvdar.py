"""A UVDAR-like sensor: which (observer, target) pairs are reported, and their measurement error.

UVDAR (UltraViolet Direction And Ranging) is the relative localisation of the paper's Gazebo
experiments and real flights: UV-sensitive fisheye cameras on each UAV observe the blinking UV
LED markers on the arms of the others, and each UAV is identified by the blink code of its
markers. ``docs/uvdar.md`` gives every default below with its source and says which choices are
shoal's own.

This module is world-side (it reads true positions and velocities). It has two parts:

* :class:`UvdarError` (tag ``uvdar``, registered in :mod:`shoal.world.sensors.registry`): the error
  model, usable alone as ``noise: {model: uvdar}``: a precise bearing (angular std
  ``bearing_std`` rad, a few camera pixels) and a distance error of std ``range_fraction * d``
  (three markers seen) or ``range_fraction_two * d`` (two markers seen) along the line of
  sight. Alone, it takes every observation as a three-marker one.
* :class:`UvdarSensor`, built by :class:`~shoal.world.sensors.localization.Sensing` when a sensor's
  configuration has a ``uvdar`` section (:class:`UvdarConfig`): per control step and per pair
  in range, the detection probability ``p(d)``, the cameras' fields of view, optional
  occlusion by other agents' body spheres, the per-marker dropout, the identification delay
  (blink-code decoding, per-pair tracks) and the error above; optionally (``filter``,
  :class:`UvdarFilterConfig`) UVDAR's filter stage, :class:`UvdarTracks`: a Kalman filter per
  identity whose published estimates replace the raw readings.

The per-pair work runs in compiled kernels (:mod:`shoal.world.sensors.uvdar_kernels`) that give the
bits of the numpy code they replaced.

Draws, per sensor per call with P pairs in range (P only decides their number), from the
sensing generator in this order: detection ``u_d`` (P,), markers ``u_m`` (P, 3), distance
error ``n_r`` (P, 1) and bearing error ``n_b`` (P, 3) (both skipped when every error setting is
0), the plain per-observation ``dropout`` ``u_o`` (P,) (skipped when it is 0). From a numpy
Generator on PCG64 (the simulation's) the kernel makes these draws itself from the generator's
state (:mod:`shoal.world.pcg64`): the same values, the generator left at the same position, and
the values that cannot change the result (a detection draw where the probability is 0 or 1)
skipped rather than computed.

Not modelled: the bearing-only sightings past the full-estimate range (not reported: shoal's
controller needs positions), ghost detections, reflections, the markers' own view angle,
identity mix-ups, interferer bodies as occluders.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_serializer, model_validator

from shoal.config import MAX_DISTANCE, MAX_SPEED, ConfigModel
from shoal.jit import jit
from shoal.world import pcg64
from shoal.world.neighbors import relative_vectors
from shoal.world.sensors import uvdar_kernels as kernels
from shoal.world.sensors.errors import BaseErrorConfig, ErrorModel

__all__ = [
    "IN_PLACE_TRACKS",
    "REFERENCE_RANGE",
    "CameraConfig",
    "UvdarConfig",
    "UvdarError",
    "UvdarErrorConfig",
    "UvdarFilterConfig",
    "UvdarSensor",
    "UvdarTracks",
    "detection_probability",
]

#: Full estimates (two markers or more) up to this distance, m (uvdar_multirobot_simulator).
FULL_RANGE = 12.0
#: Nothing is seen past this distance, m (uvdar_core: image width / 50 = 752 / 50 = 15.04 m).
MAX_RANGE = 15.0
#: The detection distance the defaults belong to, m (the paper's 12 m): an interferer sensor of
#: range ``r`` gets ``FULL_RANGE * r / REFERENCE_RANGE`` and ``MAX_RANGE * r / REFERENCE_RANGE``.
REFERENCE_RANGE = 12.0
#: Band of the angle between the target's heading and the line of sight (modulo 90 degrees) in
#: which three of the four arm markers are in view, else two, rad (20 to 70 degrees).
THREE_MARKER_BAND = (0.349, 1.222)
_EPS = 1e-9
#: More identification tracks than this are merged in place, in buffers at most an eighth
#: larger than the tracks (16 B a track; :func:`shoal.world.sensors.uvdar_kernels.identify`
#: with buffers), fewer into new arrays each step.
IN_PLACE_TRACKS = 2**21
# the kernels' "none" arguments (empty arrays of the types they take)
_NO_ROWS = np.zeros(0)
_NO_ROWS_1 = np.zeros((0, 1))
_NO_ROWS_3 = np.zeros((0, 3))
_NO_FLAGS = np.zeros(0, dtype=bool)
_NO_IDS = np.zeros(0, dtype=np.int64)
_NO_KEPT = np.zeros(0, dtype=np.int32)  # the kept pairs' ids: int32
#: Most agents or targets a sensor step takes: the kept pairs' observer and target ids are
#: int32.
MAX_IDS = 2**31 - 1
_NO_STATE = np.zeros((0, 2), dtype=np.uint64)
_NO_INC = np.zeros(2, dtype=np.uint64)
_NO_BUFFERS = (_NO_IDS, np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.int32))
#: the cosines of the three-marker band's edges for an aspect angle in [0, pi] (the band and
#: the band shifted by 90 degrees; the kernel ``geometry`` decides on the cosine) and the
#: margin within which numpy's ``arccos`` decides instead (numba's is not numpy's everywhere;
#: both are within a few 1e-16 of the true angle, the edges' slopes at most 3 rad per unit)
_ASPECT_EDGES = np.array(
    [
        math.cos(THREE_MARKER_BAND[0]),
        math.cos(THREE_MARKER_BAND[1]),
        math.cos(THREE_MARKER_BAND[0] + np.pi / 2),
        math.cos(THREE_MARKER_BAND[1] + np.pi / 2),
    ]
)
_ASPECT_MARGIN = 1e-9


class UvdarErrorConfig(BaseErrorConfig):
    """Settings of the ``uvdar`` error model: bearing and distance standard deviations."""

    model: Literal["uvdar"] = Field(
        "uvdar", description="error model 'uvdar': precise bearing, distance error ~ d [-]"
    )
    range_fraction: float = Field(
        0.1,
        ge=0,
        le=10.0,
        description="distance error std as a fraction of the distance, three markers seen [-]",
    )
    range_fraction_two: float = Field(
        0.2,
        ge=0,
        le=10.0,
        description="distance error std as a fraction of the distance, two markers seen [-]",
    )
    bearing_std: float = Field(
        0.012,
        ge=0,
        le=math.pi,
        description="bearing error std (across the line of sight) [rad]; 3 pixels of 4 mrad",
    )

    @property
    def enabled(self) -> bool:
        """Whether any error is added."""
        return self.range_fraction > 0 or self.range_fraction_two > 0 or self.bearing_std > 0


class UvdarError(ErrorModel):
    """Precise bearing, distance error growing with the distance (see the module docstring).

    Parameters
    ----------
    config : UvdarErrorConfig
        ``range_fraction``, ``range_fraction_two`` [-] and ``bearing_std`` rad.
    planar : bool
        Whether the scenario is 2-D (the error then stays horizontal).
    """

    config_class = UvdarErrorConfig
    config: UvdarErrorConfig

    def apply(self, relative: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
        """``relative`` (P, 3) m plus the three-marker error; draws ``n_r`` (P, 1), ``n_b``
        (P, 3), none when every setting is 0 or P = 0."""
        return self.apply_markers(relative, None, rng)

    def apply_markers(
        self,
        relative: NDArray[np.float64],
        three: NDArray[np.bool_] | None,
        rng: np.random.Generator,
    ) -> NDArray[np.float64]:
        """Measure ``relative`` with the error of the markers seen.

        Parameters
        ----------
        relative : ndarray, shape (P, 3)
            True relative positions, m (not modified).
        three : ndarray of bool, shape (P,), or None
            Whether three markers (else two) are seen; None: three for every row.
        rng : numpy.random.Generator
            Source of ``n_r`` (P, 1) then ``n_b`` (P, 3), standard normal.

        Returns
        -------
        ndarray, shape (P, 3)
            ``relative + n_r * f * d * u + bearing_std * d * (n_b - (n_b . u) u)``, ``u`` the
            line of sight, ``d`` the distance, ``f`` the fraction of the markers seen; z of
            the error and of ``n_b`` zero in 2-D. ``relative`` itself without error.
        """
        cfg, rel = self.config, relative
        if not cfg.enabled or len(rel) == 0:
            return rel
        n_r = rng.standard_normal((len(rel), 1))
        lateral = rng.standard_normal(rel.shape)
        return kernels.marker_error(
            np.ascontiguousarray(rel, dtype=np.float64),
            np.ones(len(rel), dtype=bool) if three is None else three,
            n_r, lateral, cfg.range_fraction, cfg.range_fraction_two, cfg.bearing_std,
            self.planar,
        )  # fmt: skip


class CameraConfig(ConfigModel):
    """One UV camera: its optical axis in the body frame and the half-angle of its cone."""

    azimuth: float = Field(
        ge=-2 * math.pi,
        le=2 * math.pi,
        description="axis azimuth in the body frame, from the heading, counter-clockwise [rad]",
    )
    elevation: float = Field(
        0.0,
        ge=-math.pi / 2,
        le=math.pi / 2,
        description="axis elevation over the body plane [rad]",
    )
    half_angle: float = Field(
        math.pi / 2, gt=0, le=math.pi, description="half-angle of the field-of-view cone [rad]"
    )


#: uvdar_core launch/sim_three_sided.launch: left and right cameras 70 degrees off the nose,
#: one looking back; fisheye lenses of about 180 degrees (uvdar_core README).
DEFAULT_CAMERAS = (
    CameraConfig(azimuth=math.radians(70.0)),
    CameraConfig(azimuth=math.radians(-70.0)),
    CameraConfig(azimuth=math.pi),
)


class UvdarFilterConfig(ConfigModel):
    """UVDAR's filter stage (uvdar_core ``filter.cpp``): a Kalman filter per identity over the
    target's position (and velocity) in the observer's odometry frame (docs/uvdar.md)."""

    model: Literal["constant_position", "constant_velocity"] = Field(
        "constant_position",
        description="'constant_position' (UVDAR's default, use_velocity false) or "
        "'constant_velocity' (a velocity state, white acceleration noise) [-]",
    )
    position_noise: float = Field(
        2.0,
        ge=0,
        le=100.0,
        description="constant position: UVDAR's sn (2 with odometry); process noise rate "
        "0.5 sn^2 + v^2 dt^2 / 6 per axis [m/s^0.5]",
    )
    lateral_speed: float = Field(
        2.0, ge=0, le=MAX_SPEED, description="UVDAR's vl (outdoor 2 m/s) [m/s]"
    )
    vertical_speed: float = Field(
        1.0, ge=0, le=MAX_SPEED, description="UVDAR's vv (outdoor 1 m/s) [m/s]"
    )
    acceleration_noise: float = Field(
        1.0,
        ge=0,
        le=1e4,
        description="constant velocity: density of the white acceleration noise [m^2/s^3]",
    )
    initial_speed: float = Field(
        2.0,
        ge=0,
        le=MAX_SPEED,
        description="constant velocity: std of a new track's velocity (the UAVs' top speed) [m/s]",
    )
    validation_updates: int = Field(
        10,
        ge=0,
        le=10_000,
        description="a track is published once it has this many corrections (UVDAR: 10; "
        "before that it is 'tentative', not given to the controller) [-]",
    )
    timeout: float = Field(
        3.0, ge=0, le=600.0, description="a validated track unseen longer ends [s] (UVDAR: 3)"
    )
    tentative_timeout: float = Field(
        1.0, ge=0, le=600.0, description="a tentative track unseen longer ends [s] (UVDAR: 1)"
    )
    match_level: bool = Field(
        False,
        description="UVDAR's match-level weighting (filter.cpp correctWithMeasurement): a "
        "reading's covariance divided by its overlap exp(-m^2 / 2) with the track (m its "
        "Mahalanobis distance), the track's covariance widened by its smallest eigenvalue "
        "times the overlap after each correction; off: a plain Kalman correction [-]",
    )
    covariance: UvdarErrorConfig | None = Field(
        None,
        description="the covariance the pose calculator reports with each reading, as "
        "standard deviations (range_fraction, range_fraction_two, bearing_std); None: the "
        "readings' own error model (the sensor's errors) [-]",
    )

    # without a reported covariance or the match level the section dumps as before
    @model_serializer(mode="wrap")
    def _drop_absent_covariance(self, handler):  # type: ignore[no-untyped-def]
        out = handler(self)
        if isinstance(out, dict) and out.get("covariance", ...) is None:
            del out["covariance"]
        if isinstance(out, dict) and out.get("match_level", ...) is False:
            del out["match_level"]
        return out


class UvdarConfig(ConfigModel):
    """The UVDAR model of one sensor (``sensing.neighbors.uvdar`` or ``.interferers.uvdar``)."""

    full_range: float | None = Field(
        None,
        gt=0,
        le=MAX_DISTANCE,
        description="detection probability 1 up to here [m]; None: 12 m (interferers: 12 m "
        "times range / 12 m)",
    )
    max_range: float | None = Field(
        None,
        gt=0,
        le=MAX_DISTANCE,
        description="detection probability 0 from here [m]; None: 15 m (interferers: 15 m "
        "times range / 12 m)",
    )
    marker_dropout: float = Field(
        0.05, ge=0, lt=1, description="probability one marker is missed in a frame [-]"
    )
    cameras: tuple[CameraConfig, ...] = Field(
        DEFAULT_CAMERAS, min_length=1, max_length=16, description="the cameras [-]"
    )
    heading_speed: float = Field(
        0.1,
        ge=0,
        le=MAX_SPEED,
        description="body heading follows the horizontal velocity above this speed [m/s]",
    )
    occlusion: bool = Field(
        False, description="other agents' body spheres hide what is behind them [-]"
    )
    decode_time: float = Field(
        0.3,
        ge=0,
        le=60.0,
        description="time a new target must be seen before it is identified [s]",
    )
    track_timeout: float = Field(
        3.0,
        ge=0,
        le=600.0,
        description="a target unseen longer than this must be identified again [s]",
    )
    errors: UvdarErrorConfig = UvdarErrorConfig()
    bearing_only: bool = Field(
        False,
        description="sightings without a full estimate (one marker left, or beyond "
        "full_range) correct the bearing of the identity's filter track; needs filter [-]",
    )
    filter: UvdarFilterConfig | None = Field(
        None,
        description="UVDAR's per-identity Kalman filter (published estimates, not raw "
        "readings; UvdarFilterConfig, {} for its defaults); None: raw readings [-]",
    )

    # without bearing-only sightings the section dumps as before
    @model_serializer(mode="wrap")
    def _drop_defaults(self, handler):  # type: ignore[no-untyped-def]
        out = handler(self)
        if isinstance(out, dict):
            if out.get("filter", ...) is None:
                del out["filter"]
            if out.get("bearing_only", ...) is False:
                del out["bearing_only"]
        return out

    @model_validator(mode="after")
    def _bearing_needs_filter(self) -> UvdarConfig:
        if self.bearing_only and self.filter is None:
            raise ValueError(
                "uvdar.bearing_only needs uvdar.filter: a bearing without a distance only "
                "corrects a filter track"
            )
        return self

    @model_validator(mode="after")
    def _ranges_ordered(self) -> UvdarConfig:
        if self.full_range is not None and self.max_range is not None:
            if self.max_range <= self.full_range:
                raise ValueError(
                    f"max_range ({self.max_range:g} m) must exceed full_range "
                    f"({self.full_range:g} m)"
                )
        return self

    def ranges(self, scale: float = 1.0) -> tuple[float, float]:
        """``(full_range, max_range)`` m; an unset one is the default times ``scale``."""
        full = self.full_range if self.full_range is not None else FULL_RANGE * scale
        far = self.max_range if self.max_range is not None else MAX_RANGE * scale
        if far <= full:
            far_is = "" if self.max_range is not None else ", its default"
            full_is = "" if self.full_range is not None else ", its default"
            raise ValueError(
                f"uvdar: max_range ({far:g} m{far_is}) must exceed full_range "
                f"({full:g} m{full_is})"
            )
        return full, far


def detection_probability(
    distance: NDArray[np.float64], full_range: float, max_range: float
) -> NDArray[np.float64]:
    """Probability of a full estimate at ``distance`` (any shape) m.

    1 up to ``full_range``, 0 from ``max_range``, between them the half cosine
    ``(1 + cos(pi (d - full_range) / (max_range - full_range))) / 2`` (continuous, with a
    continuous slope, monotone).
    """
    shape = np.shape(distance)
    d = np.asarray(distance, dtype=np.float64).reshape(-1)
    p = (d < max_range).astype(np.float64)
    band = (d > full_range) & (d < max_range)
    if band.any():  # the cosine only where it is needed (most pairs are well inside)
        x = (d[band] - full_range) / (max_range - full_range)
        p[band] = 0.5 * (1.0 + np.cos(np.pi * x))
    return p.reshape(shape)


def bearing_sightings(
    dist: NDArray[np.float64],
    in_view: NDArray[np.bool_],
    u_mark: NDArray[np.float64],
    angle: NDArray[np.float64],
    seen: NDArray[np.bool_],
    dropout: float,
    max_range: float,
) -> NDArray[np.bool_]:
    """The pairs seen as a bearing only: in view and closer than ``max_range``, with at least
    one marker left after the dropout (the same draws ``u_mark`` (P, 3) and aspect ``angle``
    (P,) rad as the full estimate), but no full estimate (``seen`` false: one marker left, or
    the detection draw failed between full and maximum range, where the real system sees a
    single marker). A pair hidden by occlusion has its markers hidden too: the sensor leaves
    those out of what this gives. Draws nothing."""
    left = u_mark >= dropout
    lo, hi = THREE_MARKER_BAND
    rem = angle % (np.pi / 2)
    third = (rem > lo) & (rem < hi)
    any_left = left[:, 0] | left[:, 1] | (left[:, 2] & third)
    return in_view & (dist < max_range) & any_left & ~seen


@jit(inline="always")
def _heading_row(k, vx, vy, speed, value, cos, sin):
    """Row ``k`` of :func:`_headings_into` for the horizontal velocity ``(vx, vy)`` m/s."""
    if math.hypot(vx, vy) > speed:
        value[k] = math.atan2(vy, vx)
    h = value[k]
    cos[k] = math.cos(h)
    sin[k] = math.sin(h)


@jit
def _headings_into(velocities, speed, value, cos, sin):
    """Body headings in place: row k of ``value`` (N,) rad becomes the direction of
    ``velocities[k]``'s horizontal part (N, 3) m/s where its norm is above ``speed`` m/s and
    stays as it is elsewhere; ``cos`` and ``sin`` (N,) get its cosine and sine (the libm
    functions numpy's ``hypot``, ``arctan2``, ``cos`` and ``sin`` call, so the same bits)."""
    for k in range(value.size):
        _heading_row(k, velocities[k, 0], velocities[k, 1], speed, value, cos, sin)


@jit
def _moved_headings_into(positions, last, period, speed, value, cos, sin):
    """:func:`_headings_into` of the velocities ``(positions - last) / period`` (N, 3) m,
    (N, 3) m, s: numpy's subtraction and division of those arrays, element by element, without
    making them."""
    for k in range(value.size):
        vx = (positions[k, 0] - last[k, 0]) / period
        vy = (positions[k, 1] - last[k, 1]) / period
        _heading_row(k, vx, vy, speed, value, cos, sin)


class _Headings:
    """Body headings (rad) of a set of bodies: the horizontal velocity's direction above a
    speed, else the last one (0, the +x axis, at first), with their cosines and sines."""

    def __init__(self, speed: float) -> None:
        self.speed = float(speed)
        self.value = np.zeros(0)
        self._cos, self._sin = np.ones(0), np.zeros(0)

    def _sized(self, n: int) -> int:
        """``n``, the headings' arrays made (N,) for ``n`` agents where they are not (new
        headings zero)."""
        if len(self.value) != n:
            self.value = np.zeros(n)
        if len(self._cos) != n:
            self._cos, self._sin = np.empty(n), np.empty(n)
        return n

    def update(self, velocities: NDArray[np.float64]) -> NDArray[np.float64]:
        """The headings for ``velocities`` (N, 3) m/s, (N,) rad: :attr:`value`, updated in
        place, as are the arrays :meth:`trig` returns (until the next update)."""
        n = self._sized(len(velocities))
        if n:
            vel = np.ascontiguousarray(velocities, dtype=np.float64)
            _headings_into(vel, self.speed, self.value, self._cos, self._sin)
        return self.value

    def update_moved(
        self, positions: NDArray[np.float64], last: NDArray[np.float64], period: float
    ) -> NDArray[np.float64]:
        """:meth:`update` with the velocities ``(positions - last) / period``: ``positions``
        and ``last`` (N, 3) m C-contiguous float64, ``period`` s."""
        n = self._sized(len(positions))
        if n:
            _moved_headings_into(
                positions, last, float(period), self.speed, self.value, self._cos, self._sin
            )  # fmt: skip
        return self.value

    def trig(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Cosine and sine of the headings of the last :meth:`update`, (N,) each."""
        return self._cos, self._sin

    def __setstate__(self, state: dict) -> None:
        state.pop("_trig", None)  # a checkpoint of an older shoal: cosines made on demand
        self.__dict__.update(state)
        if "_cos" not in state:
            self._cos, self._sin = np.cos(self.value), np.sin(self.value)


class UvdarSensor:
    """The UVDAR model of one sensor: which pairs in range are reported, measured how.

    Parameters
    ----------
    config : UvdarConfig
        The model's settings.
    full_range, max_range : float
        Resolved ranges of the detection probability, m.
    control_period : float
        Time between calls, s (decode time and track timeout are counted in these steps).
    planar : bool
        Whether the scenario is 2-D.
    body_radius : float
        Radius of an agent's body sphere, m (occlusion).
    dropout : float
        The sensor's plain per-observation dropout probability [-].
    """

    def __init__(
        self,
        config: UvdarConfig,
        full_range: float,
        max_range: float,
        control_period: float,
        planar: bool,
        body_radius: float = 0.0,
        dropout: float = 0.0,
    ) -> None:
        self.config = config
        self.full_range, self.max_range = full_range, max_range
        self.planar = planar
        self.body_radius = body_radius
        self.dropout = dropout
        self.error = UvdarError(config.errors, planar)
        self.decode_steps = math.ceil(config.decode_time / control_period - _EPS)
        self.max_gap = math.floor(config.track_timeout / control_period + _EPS)
        self.observer_heading = _Headings(config.heading_speed)
        self.target_heading = _Headings(config.heading_speed)
        axes = []
        for cam in config.cameras:
            axes.append((cam.azimuth, cam.elevation, math.cos(cam.half_angle)))
        cams = np.array(axes, dtype=np.float64).reshape(-1, 3)
        az, el = cams[:, 0], cams[:, 1]
        #: camera axes in the body frame (3, C) and the cosines of their half-angles (C,)
        self._axes = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        self._cos_half = np.ascontiguousarray(cams[:, 2])
        self._step = -1
        self._keys = np.zeros(0, dtype=np.int64)
        # the tracks' steps are 32-bit as every merge returns them (one signature of the
        # kernels from the first step on)
        self._start = np.zeros(0, dtype=np.int32)
        self._last = np.zeros(0, dtype=np.int32)
        #: the buffers the tracks lie at the front of when merged in place, else None
        self._buffers: tuple[NDArray, ...] | None = None
        self._targets = -1
        self.three = np.zeros(0, dtype=bool)
        #: the last :meth:`sense`'s ``keep`` and its kept owner, target, measured, three
        self._kept: tuple[NDArray, ...] | None = None
        #: the pairs of the last step seen as a bearing only (``bearing_only``)
        self.bearing = np.zeros(0, dtype=bool)
        #: their measured relative positions (B, 3), held until :meth:`publish`
        self._bearing_measured = _NO_ROWS_3
        self.tracks = (
            None
            if config.filter is None
            else UvdarTracks(
                config.filter, config.filter.covariance or config.errors, control_period
            )
        )

    def publish(
        self,
        owner: NDArray[np.intp],
        target: NDArray[np.intp],
        measured: NDArray[np.float64],
        keep: NDArray[np.bool_],
        observer: NDArray[np.float64],
        n_targets: int,
    ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
        """What the sensor hands on after :meth:`sense`, from the pairs ``owner``, ``target``
        (P,) it sensed and what it returned (``measured`` (M, 3): the kept pairs' readings,
        ``keep`` (P,)): the kept raw readings (no filter), or the filter's published estimates
        (``observer`` (N, 3): the observers' odometry positions, m). With the ``keep`` array
        :meth:`sense` returned (not modified since), the kept rows are those that call
        compacted already."""
        last = getattr(self, "_kept", None)  # None: restored from an older checkpoint
        # the compacted arrays are handed on once: not held on until the next step's sense
        self._kept = None
        if last is not None and last[0] is keep:  # the arrays of sense, compacted there
            k_owner, k_target, k_measured, three = last[1:]
        else:
            k_owner = owner[keep].astype(np.int32)  # as sense compacts them: int32
            k_target, k_measured = target[keep].astype(np.int32), measured
            three = self.three[keep] if self.tracks is not None else None
        if self.tracks is None:
            return k_owner, k_target, k_measured
        out = self.tracks.step(k_owner, k_target, k_measured, three, observer, n_targets)
        if self.config.bearing_only:
            b, b_measured = self.bearing, getattr(self, "_bearing_measured", _NO_ROWS_3)
            self._bearing_measured = _NO_ROWS_3
            out = self.tracks.bearing_update(owner[b], target[b], b_measured, observer, *out)
        return out

    def sense(
        self,
        owner: NDArray[np.intp],
        target: NDArray[np.intp],
        relative: NDArray[np.float64] | None,
        observer_heading: NDArray[np.float64],
        target_heading: NDArray[np.float64],
        n_targets: int,
        rng: np.random.Generator,
        occluders: tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]] | None = None,
        same_kind: bool = True,
        observer_trig: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
        target_trig: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
        positions: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    ) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
        """One control step of the sensor, for the P pairs in range.

        Parameters
        ----------
        owner, target : ndarray of int, shape (P,)
            Observer and target of each pair, sorted by observer.
        relative : ndarray, shape (P, 3), or None
            True relative positions (target - observer), m; None: taken pair by pair from
            ``positions``.
        observer_heading : ndarray, shape (N,)
            Body heading of every agent, rad.
        target_heading : ndarray, shape (T,)
            Body heading of every target, rad.
        n_targets : int
            T, the number of targets (pairs are tracked as ``owner * T + target``).
        rng : numpy.random.Generator
            The sensing generator (draws: module docstring).
        occluders : (owner (K,), agent (K,), relative (K, 3) m) or None
            Every agent near each observer, sorted by observer (those closer than a target
            must be among them), when occlusion is on.
        same_kind : bool
            Whether targets are agents (an agent does not occlude itself).
        observer_trig, target_trig : (cos (N,), sin (N,)) and (cos (T,), sin (T,)), or None
            ``np.cos`` and ``np.sin`` of ``observer_heading`` and ``target_heading`` when the
            caller has them (:meth:`_Headings.trig`); None: computed here.
        positions : (observers (N, 3), targets (T, 3)) or None
            Where ``relative`` is None, the true positions, m: pair ``k``'s relative position
            is ``targets[target[k]] - observers[owner[k]]``, the same subtraction in float64
            (:func:`~shoal.world.neighbors.relative_vectors`), made where the kernels read it,
            so no (P, 3) array is held (made only for the occlusion test, where it is on).

        Returns
        -------
        keep : ndarray of bool, shape (P,)
            The pairs reported this step.
        measured : ndarray, shape (M, 3)
            Measured relative positions of the M kept pairs, in pair order, m.
        """
        cfg, err = self.config, self.error.config
        if relative is None and positions is None:
            raise ValueError("UVDAR sensor: neither the relative positions nor the positions")
        self._step += 1
        # a column of a pair table is strided: the kernels' one signature takes C arrays (no
        # copy when they are already)
        owner, target = np.ascontiguousarray(owner), np.ascontiguousarray(target)
        p = len(owner)
        if max(len(observer_heading), n_targets) > MAX_IDS:
            raise ValueError(
                f"UVDAR sensor: {len(observer_heading)} observers and {n_targets} targets; at "
                f"most {MAX_IDS} of each (the kept pairs' ids are 32-bit)"
            )
        # per-pair tracks: a pair is reported once seen for ``decode_steps`` steps since its
        # track began; a track ends after more than ``max_gap`` steps unseen
        if self._targets != n_targets:  # a new set of targets: no track carries over
            self._keys = np.zeros(0, dtype=np.int64)
            self._start = self._last = np.zeros(0, dtype=np.int32)
            self._buffers = None
            self._targets = n_targets
        if p == 0 and len(self._keys) == 0:  # no pair and no track to expire: what the
            return self._none_seen()  # kernels give, without calling them
        # the draws in the documented order (their number depends on P only): made inside the
        # kernel from a PCG64 generator's state, else drawn here first
        errors_on = err.enabled and p > 0
        state = pcg64.cursors(rng, 1)
        if state is not None:
            cur, inc = state
            u_det = u_drop = _NO_ROWS
            u_mark, n_r, lateral = _NO_ROWS_3, _NO_ROWS_1, _NO_ROWS_3
        else:
            cur, inc = _NO_STATE, _NO_INC
            u_det, u_mark = rng.random(p), rng.random((p, 3))
            if errors_on:
                n_r, lateral = rng.standard_normal((p, 1)), rng.standard_normal((p, 3))
            else:
                n_r, lateral = _NO_ROWS_1, _NO_ROWS_3
            u_drop = rng.random(p) if self.dropout > 0 else _NO_ROWS
        if relative is not None:
            rel = np.ascontiguousarray(relative, dtype=np.float64)
        else:
            assert positions is not None  # refused above
            rel = tuple(np.ascontiguousarray(x, dtype=np.float64) for x in positions)
        if observer_trig is None:
            observer_trig = np.cos(observer_heading), np.sin(observer_heading)
        cos_o, sin_o = observer_trig
        if target_heading is observer_heading:
            cos_t, sin_t = cos_o, sin_o
        elif target_trig is not None:
            cos_t, sin_t = target_trig
        else:
            cos_t, sin_t = np.cos(target_heading), np.sin(target_heading)
        # the flags of this call only (a byte a pair; the distances, 8 bytes, only for the
        # occlusion and the error), the edge cases' lists in buffers kept between calls
        # (almost always empty)
        occlusion = cfg.occlusion and occluders is not None and p > 0
        dist = np.empty(p if occlusion or errors_on else 0)
        flags = np.empty(p, dtype=np.uint8)
        lists = getattr(self, "_edges", None) or (_NO_IDS, _NO_ROWS, _NO_IDS, _NO_ROWS)
        geometry = (owner, target, rel, cos_o, sin_o, cos_t, sin_t, self._axes, self._cos_half)
        limits = (_EPS, self.full_range, self.max_range, _ASPECT_EDGES, _ASPECT_MARGIN)
        if (
            state is not None and not occlusion and not cfg.bearing_only
            and len(self._keys) <= IN_PLACE_TRACKS and self._start.dtype == np.int32
        ):  # fmt: skip
            # the geometry and the report in one call, where the geometry leaves nothing to
            # numpy (the usual case); else on from the geometry's outputs, as below
            b, u, *out = kernels.sense_plain(
                *geometry, *limits, dist, flags, *lists, cfg.marker_dropout, errors_on,
                err.range_fraction, err.range_fraction_two, err.bearing_std, self.planar,
                n_targets, self._step, self.decode_steps, self.max_gap, self._keys,
                self._start, self._last, self.dropout, cur, inc,
            )  # fmt: skip
            if b == 0 and u == 0:
                keep, self.three, self._keys, self._start, self._last, kept = out
                self._buffers = None
                pcg64.store(rng, cur, 0)
                self._kept = (keep, *kept)
                return keep, kept[2]
        else:
            b, u = kernels.geometry(*geometry, *limits, dist, flags, *lists)
        if b > len(lists[0]) or u > len(lists[2]):  # grown to fit, and the pass redone
            room = (max(b, len(lists[0])), max(u, len(lists[2])))
            lists = self._edges = tuple(
                np.empty(room[c // 2], dtype=np.int64 if c % 2 == 0 else np.float64)
                for c in range(4)
            )
            kernels.geometry(*geometry, *limits, dist, flags, *lists)
        band, band_arg, unsure, unsure_cos = lists[0][:b], lists[1][:b], lists[2][:u], lists[3][:u]
        if u:  # within 1e-9 of a band edge: numpy's arccos decides, as before
            rem = np.fmod(np.arccos(unsure_cos), np.pi / 2)
            three = (rem > THREE_MARKER_BAND[0]) & (rem < THREE_MARKER_BAND[1])
            flags[unsure] = (flags[unsure] & 5) | (three.astype(np.uint8) << 1)
        occluded = _NO_FLAGS
        if occlusion:
            if relative is None:
                relative = relative_vectors(rel[0], owner, rel[1], target)
            occluded = self._occluded(owner, target, relative, dist, occluders, same_kind)
        tracks, buffers = self._tracks_to_merge()
        args = (
            flags, self.max_range, band, np.cos(band_arg), occluded,
            cfg.marker_dropout, rel, dist, errors_on, err.range_fraction, err.range_fraction_two,
            err.bearing_std, self.planar, owner, target, n_targets, self._step,
            self.decode_steps, self.max_gap, *tracks, self.dropout, cfg.bearing_only, u_det,
            u_mark, n_r, lateral, u_drop, cur, inc, *buffers,
        )  # fmt: skip
        if cfg.bearing_only or len(buffers[0]):
            *out, bearing, b_measured, bufs = kernels.report(*args)
            self._buffers = bufs if len(bufs[0]) else None
            if cfg.bearing_only:
                self.bearing, self._bearing_measured = bearing, b_measured
        else:  # the buffers and the bearing-only pairs are empty: not handed back
            out = kernels.report_plain(*args)
            self._buffers = None
        keep, self.three, self._keys, self._start, self._last, kept = out
        if state is not None:
            pcg64.store(rng, cur, 0)
        self._kept = (keep, *kept)
        return keep, kept[2]

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state.pop("_edges", None)  # scratch of one call: rebuilt on the next
        state.pop("_buffers", None)  # the tracks are pickled, not their buffers' slack
        return state

    def _tracks_to_merge(self) -> tuple[tuple[NDArray, ...], tuple[NDArray, ...]]:
        """The identification tracks (keys, start, last) to merge this step, and the buffers
        to merge them in place in (empty: into new arrays): more than
        :data:`IN_PLACE_TRACKS` tracks are merged in place, moved first from the front of
        their buffers, where the last merge wrote them, to the back."""
        tracks = (self._keys, self._start, self._last)
        n = len(self._keys)
        if n <= IN_PLACE_TRACKS or self._start.dtype != np.int32:
            return tracks, _NO_BUFFERS
        buffers = getattr(self, "_buffers", None)
        if buffers is None:  # the tracks fill their arrays
            return tracks, tracks
        kernels.to_back(*buffers, n)
        cap = len(buffers[0])
        return tuple(b[cap - n :] for b in buffers), buffers

    def _none_seen(self) -> tuple[NDArray, NDArray]:
        """A step without pairs: nothing kept, nothing seen (draws nothing)."""
        keep = np.zeros(0, dtype=bool)
        self.three = keep
        self._kept = (keep, _NO_KEPT, _NO_KEPT, _NO_ROWS_3, keep)
        if self.config.bearing_only:
            self.bearing, self._bearing_measured = keep, _NO_ROWS_3
        return keep, _NO_ROWS_3

    def _occluded(self, owner, target, relative, dist, occluders, same_kind):
        c_owner, c_agent, c_rel = occluders
        p = len(owner)
        n = int(max(owner.max(), c_owner.max() if len(c_owner) else 0)) + 1
        starts = np.searchsorted(c_owner, np.arange(n + 1))
        first = starts[owner]
        cnt = starts[owner + 1] - first
        total = int(cnt.sum())
        if total == 0:
            return np.zeros(p, dtype=bool)
        rep = np.repeat(np.arange(p), cnt)
        offs = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        q = first[rep] + offs
        rk = c_rel[q]
        d = dist[rep]
        u = np.divide(relative[rep], d[:, None], out=np.zeros_like(rk), where=d[:, None] > 0)
        t = np.einsum("ij,ij->i", rk, u)
        perp2 = np.einsum("ij,ij->i", rk, rk) - t * t
        hit = (t > 0) & (t < d) & (perp2 < self.body_radius**2)
        if same_kind:
            hit &= c_agent[q] != target[rep]
        return np.bincount(rep[hit], minlength=p) > 0


class UvdarTracks:
    """UVDAR's filter stage: one Kalman filter per (observer, identity), fed by the identified
    readings; what it publishes replaces the raw readings (docs/uvdar.md, "Filtered estimates").

    Self-contained, arrays in and out: tracks are keyed ``owner * T + target``, so the R * N
    rows of R replicas (targets of other replicas never appear) need nothing else. It draws
    nothing.

    Parameters
    ----------
    config : UvdarFilterConfig
        The filter's settings.
    errors : UvdarErrorConfig
        The readings' error model: the measurement covariance of a reading at distance ``d``
        is ``(f d)^2`` along the line of sight and ``(bearing_std d)^2`` across it, as UVDAR's
        pose calculator reports it.
    control_period : float
        Time between steps, s.
    """

    #: smallest measurement variance, m^2 (keeps the innovation invertible at zero error)
    MIN_VARIANCE = 1e-6

    def __init__(
        self, config: UvdarFilterConfig, errors: UvdarErrorConfig, control_period: float
    ) -> None:
        self.config, self.errors, self.dt = config, errors, control_period
        dt = control_period
        sn2 = 0.5 * config.position_noise**2
        self.q_pos = np.array(
            [
                sn2 + config.lateral_speed**2 * dt * dt / 6.0,
                sn2 + config.lateral_speed**2 * dt * dt / 6.0,
                sn2 + config.vertical_speed**2 * dt * dt / 6.0,
            ]
        )
        self.gap = math.floor(config.timeout / dt + _EPS)
        self.gap_new = math.floor(config.tentative_timeout / dt + _EPS)
        self.step_index = -1
        self._targets = -1
        self._reset()

    def _reset(self) -> None:
        self.keys = np.zeros(0, dtype=np.int64)
        self.state = np.zeros((0, 6))
        self.covariance = np.zeros((0, 6, 6))
        self.count = np.zeros(0, dtype=np.int64)
        self.last = np.zeros(0, dtype=np.int64)

    def step(
        self,
        owner: NDArray[np.intp],
        target: NDArray[np.intp],
        measured: NDArray[np.float64],
        three: NDArray[np.bool_],
        observer: NDArray[np.float64],
        n_targets: int,
    ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
        """Predict every track one step, correct those with a reading now, start new ones,
        end the stale ones; return the published (owner, target, relative position m),
        sorted by owner then target."""
        self.step_index += 1
        if self._targets != n_targets:  # a new set of targets: no track carries over
            self._reset()
            self._targets = n_targets
        cfg, err = self.config, self.errors
        (
            self.keys, self.state, self.covariance, self.count, self.last,
            p_owner, p_target, p_rel,
        ) = kernels.track_step(
            self.keys, self.state, self.covariance, self.count, self.last,
            np.ascontiguousarray(owner, dtype=np.int64),
            np.ascontiguousarray(target, dtype=np.int64),
            np.ascontiguousarray(measured, dtype=np.float64), np.ascontiguousarray(three),
            np.ascontiguousarray(observer, dtype=np.float64), n_targets, self.step_index,
            self.dt, cfg.model == "constant_velocity", self.q_pos, cfg.acceleration_noise,
            cfg.initial_speed**2, err.range_fraction, err.range_fraction_two, err.bearing_std,
            self.MIN_VARIANCE, self.gap, self.gap_new, cfg.validation_updates,
            cfg.match_level,
        )  # fmt: skip
        return p_owner.astype(np.intp), p_target.astype(np.intp), p_rel

    def bearing_update(
        self,
        owner: NDArray[np.intp],
        target: NDArray[np.intp],
        measured: NDArray[np.float64],
        observer: NDArray[np.float64],
        p_owner: NDArray[np.intp],
        p_target: NDArray[np.intp],
        p_rel: NDArray[np.float64],
    ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
        """Correct the tracks of this step's bearing-only sightings (``measured`` (B, 3): only
        its direction is used) and return the published rows ``p_*`` of :meth:`step` with
        those tracks' new estimates.

        A sighting of an identity without a track is dropped, as is one more than 90 degrees
        off the track's estimate. The measurement is the point along the measured bearing at
        the track's own estimated distance ``d``, with variance
        ``(bearing_std d)^2`` across the estimate's line of sight and ``max(d, 1 m)^2 * 1e6``
        along it (no distance information; the linearisation of a bearing measurement at the
        estimate, as an extended Kalman filter makes it), so the estimate turns towards the
        bearing and keeps its distance to first order; the track is kept
        alive (seen now) but its correction count, which validates it, does not grow.
        """
        width = max(self._targets, 1)
        keys = np.asarray(owner, dtype=np.int64) * width + np.asarray(target, dtype=np.int64)
        at = np.searchsorted(self.keys, keys)
        known = at < len(self.keys)
        known[known] = self.keys[at[known]] == keys[known]
        cv = self.config.model == "constant_velocity"
        dims = 6 if cv else 3
        h = np.eye(3, dims)
        b_std = self.errors.bearing_std
        for q in np.flatnonzero(known):
            k, ob = at[q], owner[q]
            norm = float(np.linalg.norm(measured[q]))
            if norm == 0.0:
                continue
            u = measured[q] / norm
            rel = self.state[k, :3] - observer[ob]
            d = float(np.linalg.norm(rel))
            if float(u @ rel) <= 0.0:  # the estimate lies behind the bearing: not usable
                continue
            v_b = max((b_std * d) ** 2, self.MIN_VARIANCE)
            v_r = max(d, 1.0) ** 2 * 1e6
            los = rel / d  # linearised at the estimate, as an extended Kalman filter does
            r_cov = (v_r - v_b) * np.outer(los, los) + v_b * np.eye(3)
            z = observer[ob] + u * d
            p = self.covariance[k, :dims, :dims]
            s_inv = np.linalg.inv(h @ p @ h.T + r_cov)
            gain = p @ h.T @ s_inv
            self.state[k, :dims] = self.state[k, :dims] + gain @ (z - self.state[k, :3])
            self.covariance[k, :dims, :dims] = (np.eye(dims) - gain @ h) @ p
            self.last[k] = self.step_index
        pub = np.asarray(p_owner, dtype=np.int64) * width + np.asarray(p_target, dtype=np.int64)
        rows = np.searchsorted(self.keys, pub)
        p_rel = self.state[rows, :3] - observer[p_owner]
        return p_owner, p_target, p_rel
