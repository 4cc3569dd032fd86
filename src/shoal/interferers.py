"""The interferers: the objects that chase the swarm (paper section 2, "a flying interferer
that is actively pursuing the swarming UAVs").

Each interferer is part of the simulated world, not onboard software: its strategy may read the
true positions of the swarm. The paper assumes it flies at most 90 % of the swarm's maximum
speed with the same or tighter dynamic constraints; :class:`Interferers` enforces that (an
interferer is never faster than ``swarm_max_speed`` nor more agile than
``swarm_max_acceleration``, whatever its config says).

Strategies (configs, a discriminated union on ``strategy``, see :data:`InterfererConfig`):

* ``waypoints`` (:class:`WaypointsInterferer`): holds at ``start`` until ``start_time``, then
  flies to each waypoint in turn at ``speed``, slowing so that it stops on each
  (``v_cmd = direction * min(speed, sqrt(2 a_max d))``, ``d`` the distance left, in its
  discrete-time form that does not overshoot), waits the waypoint's pause once within
  :data:`ARRIVAL_TOLERANCE`, and goes on; after the last waypoint it holds there. This is the
  paper's Gazebo interferer, which approaches the swarm and then stops.
* ``pursue_nearest`` / ``pursue_centroid`` (:class:`PursuitInterferer`): from ``start_time``,
  flies horizontally towards the nearest agent / the swarm centroid at
  ``speed_ratio * swarm_max_speed``; from ``stop_time`` it brakes and holds. Pursuit keeps the
  interferer's altitude (the z of ``start``): the swarms of the scenarios fly level and a
  change of height would only blur the horizontal chase.

``frame: swarm`` makes ``start`` and the waypoints offsets from the swarm centroid at t = 0.

Physics: each interferer is an acceleration-limited point mass steered towards its velocity
command, ``a = clamp_norm((v_cmd - v) / dt, a_max)``, ``v <- clamp_norm(v + a dt, v_max)``,
the position integrating the straight-line velocity of the step. :meth:`Interferers.command`
(once per control step) updates the strategies that read the swarm; the waypoint speed
profile and arrival at a waypoint are evaluated at the physics rate in
:meth:`Interferers.step`, so that the interferer stops on its waypoints.

Not modelled: evasion by the interferer, obstacles, detection of the interferer (that is the
sensing module's job).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Self

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    FiniteFloat,
    NonNegativeFloat,
    TypeAdapter,
    model_validator,
)

from shoal._jit import jit
from shoal.vehicles.base import VehicleState
from shoal.vehicles.kernels import clamp3 as _clamp3
from shoal.vehicles.kernels import dot3 as _dot3
from shoal.vehicles.kernels import own_rows

__all__ = [
    "ARRIVAL_TOLERANCE",
    "DEFAULT_SPEED_RATIO",
    "InterfererConfig",
    "Interferers",
    "PursuitInterferer",
    "WaypointsInterferer",
]

Array = NDArray[np.float64]

#: The paper's interferer: at most 90 % of the swarm's maximum speed.
DEFAULT_SPEED_RATIO = 0.9
#: Distance to a waypoint (m) at which the interferer counts as arrived and its pause starts.
ARRIVAL_TOLERANCE = 0.01

Vec3 = tuple[FiniteFloat, FiniteFloat, FiniteFloat]


def _braking_speed(distance: Array, speed: Array, a_max: Array, dt: float) -> Array:
    """Speed (m/s) to command now so that braking at ``a_max`` still stops on the goal.

    Continuous time this is ``sqrt(2 a d)``. Here the velocity changes once per step of ``dt``
    s and the position integrates it by the trapezoid rule, so the stopping distance from
    ``v`` is ``v^2 / (2 a) + v dt / 2``; the commanded ``v1`` is the largest whose stopping
    distance fits in what is left after this step, ``d - (v + v1) dt / 2`` (``v`` the current
    speed towards the goal). Without that look-ahead the mass overshoots by up to ``v dt / 2``.

    ``distance`` (K,) m, ``speed`` (K,) m/s, ``a_max`` (K,) m/s^2.
    """
    left = np.maximum(distance - 0.5 * np.maximum(speed, 0.0) * dt, 0.0)
    return a_max * (np.sqrt(dt**2 + 2.0 * left / a_max) - dt)


@jit
def _point_mass_steps(p, v, a, v_cmd, a_max, v_max, dt, steps):
    """``steps`` physics steps of the point masses, in place (module docstring, "Physics").

    ``p``, ``v``, ``a`` (M, 3) m, m/s, m/s^2; ``v_cmd`` (M, 3) m/s held over the steps;
    ``a_max`` (M,) m/s^2, ``v_max`` (M,) m/s.
    """
    for _ in range(steps):
        for i in range(p.shape[0]):
            c0, c1, c2 = _clamp3(
                (v_cmd[i, 0] - v[i, 0]) / dt,
                (v_cmd[i, 1] - v[i, 1]) / dt,
                (v_cmd[i, 2] - v[i, 2]) / dt,
                a_max[i],
            )
            w0, w1, w2 = _clamp3(v[i, 0] + c0 * dt, v[i, 1] + c1 * dt, v[i, 2] + c2 * dt, v_max[i])
            p[i, 0] += 0.5 * (v[i, 0] + w0) * dt
            p[i, 1] += 0.5 * (v[i, 1] + w1) * dt
            p[i, 2] += 0.5 * (v[i, 2] + w2) * dt
            a[i, 0], a[i, 1], a[i, 2] = (
                (w0 - v[i, 0]) / dt,
                (w1 - v[i, 1]) / dt,
                (w2 - v[i, 2]) / dt,
            )
            v[i, 0], v[i, 1], v[i, 2] = w0, w1, w2


@jit
def _nearest_row(points, x, y, z):
    """Index of the row of ``points`` (N >= 1, 3) nearest to (x, y, z); the first on ties."""
    best, at = np.inf, 0
    for k in range(points.shape[0]):
        dx, dy, dz = points[k, 0] - x, points[k, 1] - y, points[k, 2] - z
        q = _dot3(dx, dy, dz, dx, dy, dz)
        if q < best:
            best, at = q, k
    return at


@jit
def _level_pursuit(dx, dy, speed):
    """Velocity command (3,) towards a target ``(dx, dy)`` m away horizontally at ``speed``:
    level pursuit keeps the interferer's altitude; zero on the target."""
    dist = np.hypot(dx, dy)
    out = np.zeros(3)
    if dist > 0.0:
        out[0], out[1] = dx / dist * speed, dy / dist * speed
    return out


def _own_state(state: VehicleState) -> VehicleState:
    """Fresh C-contiguous float64 arrays for :func:`_point_mass_steps` to write into."""
    return VehicleState(
        *(own_rows(x) for x in (state.position, state.velocity, state.acceleration))
    )


class _Config(BaseModel):
    # Unknown keys are typos in a scenario file: reject them instead of ignoring them.
    model_config = ConfigDict(extra="forbid", frozen=True)


class WaypointsInterferer(_Config):
    """An interferer flying a list of waypoints, stopping on each, then holding at the last."""

    strategy: Literal["waypoints"] = Field(description="strategy tag [-]")
    start: Vec3 = Field(description="initial position (frame: see `frame`) [m]")
    waypoints: list[Vec3] = Field(
        min_length=1, description="positions visited in order (frame: see `frame`) [m]"
    )
    speed: float = Field(gt=0, description="cruise speed between waypoints [m/s]")
    pauses: list[NonNegativeFloat] | None = Field(
        None, description="wait at each waypoint, one per waypoint; None: no waits [s]"
    )
    start_time: float = Field(0.0, ge=0, description="hold at `start` until this time [s]")
    frame: Literal["world", "swarm"] = Field(
        "world",
        description="'world': absolute positions; 'swarm': offsets from the swarm centroid "
        "at t = 0 [-]",
    )
    max_speed: float | None = Field(
        None,
        gt=0,
        description="speed bound; None: 0.9 x the swarm's max speed; never above the swarm's [m/s]",
    )
    max_acceleration: float | None = Field(
        None,
        gt=0,
        description="acceleration bound; None: the swarm's; never above the swarm's [m/s^2]",
    )

    @model_validator(mode="after")
    def _pauses_match(self) -> Self:
        if self.pauses is not None and len(self.pauses) != len(self.waypoints):
            raise ValueError(
                f"pauses={list(self.pauses)!r} has {len(self.pauses)} entries: it must give "
                f"one pause per waypoint ({len(self.waypoints)}), or be omitted"
            )
        return self


class PursuitInterferer(_Config):
    """An interferer chasing the nearest agent or the swarm centroid (horizontally)."""

    strategy: Literal["pursue_nearest", "pursue_centroid"] = Field(
        description="chase the nearest agent or the swarm centroid [-]"
    )
    start: Vec3 = Field(description="initial position (frame: see `frame`) [m]")
    speed_ratio: float = Field(
        DEFAULT_SPEED_RATIO,
        gt=0,
        le=1,
        description="pursuit speed as a fraction of the swarm's max speed (paper: 0.9) [-]",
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


#: One interferer's configuration; ``strategy`` selects the class.
InterfererConfig = Annotated[
    WaypointsInterferer | PursuitInterferer, Field(discriminator="strategy")
]

_ADAPTER: TypeAdapter[Any] = TypeAdapter(InterfererConfig)


class Interferers:
    """The M interferers of a run: their state and their strategies.

    Parameters
    ----------
    configs : list of InterfererConfig or dict
        One config per interferer (dicts are validated); may be empty (M = 0).
    swarm_max_speed : float
        The swarm agents' speed bound, m/s. Pursuit flies at ``speed_ratio`` of it; no
        interferer exceeds it.
    swarm_max_acceleration : float
        The swarm agents' acceleration bound, m/s^2; the default and the upper bound of an
        interferer's.
    swarm_centroid : array_like, shape (3,)
        Swarm centroid at t = 0, m: the origin of ``frame: swarm`` configs.

    Attributes
    ----------
    configs : tuple of InterfererConfig
    state : VehicleState
        Positions (M, 3) m, velocities (M, 3) m/s, accelerations (M, 3) m/s^2.
    max_speed : ndarray, shape (M,)
        Speed bound of each interferer, m/s (for waypoints, also its cruise speed).
    max_acceleration : ndarray, shape (M,)
        Acceleration bound of each interferer, m/s^2.
    time : float
        Time of the state, s (set by :meth:`command`, advanced by :meth:`step`).
    """

    def __init__(
        self,
        configs: list[Any],
        swarm_max_speed: float,
        swarm_max_acceleration: float,
        swarm_centroid: ArrayLike,
    ) -> None:
        for name, value in (
            ("swarm_max_speed", swarm_max_speed),
            ("swarm_max_acceleration", swarm_max_acceleration),
        ):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r}: must be a finite number > 0")
        self.configs: tuple[WaypointsInterferer | PursuitInterferer, ...] = tuple(
            c
            if isinstance(c, WaypointsInterferer | PursuitInterferer)
            else _ADAPTER.validate_python(c)
            for c in configs
        )
        centroid = np.asarray(swarm_centroid, dtype=float).reshape(3)
        m = len(self.configs)
        vmax, amax = np.empty(m), np.empty(m)
        start = np.zeros((m, 3))
        self._waypoints: list[Array | None] = []
        self._pauses: list[Array | None] = []
        for i, c in enumerate(self.configs):
            origin = centroid if c.frame == "swarm" else np.zeros(3)
            start[i] = np.asarray(c.start, dtype=float) + origin
            amax[i] = min(c.max_acceleration or swarm_max_acceleration, swarm_max_acceleration)
            if isinstance(c, WaypointsInterferer):
                default = DEFAULT_SPEED_RATIO * swarm_max_speed
                limit = c.max_speed if c.max_speed is not None else default
                vmax[i] = min(c.speed, limit, swarm_max_speed)
                self._waypoints.append(np.asarray(c.waypoints, dtype=float) + origin)
                self._pauses.append(
                    np.asarray(c.pauses, dtype=float)
                    if c.pauses is not None
                    else np.zeros(len(c.waypoints))
                )
            else:
                vmax[i] = c.speed_ratio * swarm_max_speed
                self._waypoints.append(None)
                self._pauses.append(None)
        self.max_speed = vmax
        self.max_acceleration = amax
        self.state = VehicleState.at_rest(start)
        self.time = 0.0
        # Steering of each interferer: towards a goal point (braking profile, physics rate) or
        # a constant velocity command (pursuit, set at the control rate).
        self._goal = start.copy()
        self._use_goal = np.ones(m, dtype=bool)
        self._v_cmd = np.zeros((m, 3))
        self._wp_index = [0] * m  # next waypoint of each waypoints interferer
        self._arrived_at: list[float | None] = [None] * m  # time it reached that waypoint

    @property
    def m(self) -> int:
        """Number of interferers M."""
        return len(self.configs)

    def command(self, time: float, swarm_positions: ArrayLike) -> None:
        """Update the velocity commands at a control step.

        Parameters
        ----------
        time : float
            Current time, s.
        swarm_positions : array_like, shape (N, 3)
            True positions of the swarm agents, m (N may be 0: pursuers then hold).
        """
        self.time = float(time)
        swarm = np.ascontiguousarray(swarm_positions, dtype=float).reshape(-1, 3)
        p = self.state.position
        for i, c in enumerate(self.configs):
            if isinstance(c, WaypointsInterferer):
                continue  # steered at the physics rate in step()
            if self.time < c.start_time:
                self._use_goal[i] = True  # hold at start
                continue
            self._use_goal[i] = False
            if (c.stop_time is not None and self.time >= c.stop_time) or len(swarm) == 0:
                self._v_cmd[i] = 0.0  # brake; a zero velocity command then holds
                continue
            if c.strategy == "pursue_nearest":
                target = swarm[_nearest_row(swarm, p[i, 0], p[i, 1], p[i, 2])]  # O(N)
            else:
                target = swarm.mean(axis=0)
            self._v_cmd[i] = _level_pursuit(
                target[0] - p[i, 0], target[1] - p[i, 1], float(self.max_speed[i])
            )

    def _waypoint_goals(self) -> None:
        """Advance each waypoints interferer through arrival and pause; set its goal point."""
        for i, c in enumerate(self.configs):
            wps = self._waypoints[i]
            if wps is None:
                continue
            if self.time < c.start_time:
                continue  # the goal is still the start point
            k = self._wp_index[i]
            arrived = self._arrived_at[i]
            pause = self._pauses[i]
            assert pause is not None
            if arrived is not None and k < len(wps) - 1 and self.time >= arrived + pause[k]:
                k += 1
                self._wp_index[i] = k
                self._arrived_at[i] = None
            self._goal[i] = wps[k]

    def _mark_arrivals(self) -> None:
        for i, wps in enumerate(self._waypoints):
            if wps is None or self._arrived_at[i] is not None:
                continue
            if self.time < self.configs[i].start_time:
                continue
            k = self._wp_index[i]
            if np.linalg.norm(self.state.position[i] - wps[k]) <= ARRIVAL_TOLERANCE:
                self._arrived_at[i] = self.time

    def advance(self, dt: float, steps: int) -> None:
        """``steps`` calls of :meth:`step` (updates :attr:`state`; the same results).

        While every interferer flies a constant velocity command (pursuers after their start
        time), the steps run in one compiled call; otherwise one :meth:`step` at a time.
        """
        if any(w is not None for w in self._waypoints) or self._use_goal.any():
            for _ in range(steps):
                self.step(dt)
            return
        self.state = _own_state(self.state)
        _point_mass_steps(
            self.state.position, self.state.velocity, self.state.acceleration, self._v_cmd,
            self.max_acceleration, self.max_speed, float(dt), int(steps),
        )  # fmt: skip
        for _ in range(steps):
            self.time += dt  # summed step by step, as step() does

    def step(self, dt: float) -> None:
        """Advance the interferers by one physics step of ``dt`` s (updates :attr:`state`)."""
        self._waypoint_goals()
        p, v = self.state.position, self.state.velocity
        v_cmd = self._v_cmd.copy()
        if self._use_goal.any():
            g = self._use_goal
            d = self._goal[g] - p[g]
            dist = np.linalg.norm(d, axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                u = np.where(dist[:, None] > 0.0, d / dist[:, None], 0.0)
            towards = np.einsum("ij,ij->i", v[g], u)
            speed = np.minimum(
                self.max_speed[g], _braking_speed(dist, towards, self.max_acceleration[g], dt)
            )
            v_cmd[g] = u * speed[:, None]
        self.state = _own_state(self.state)
        _point_mass_steps(
            self.state.position, self.state.velocity, self.state.acceleration, v_cmd,
            self.max_acceleration, self.max_speed, float(dt), 1,
        )  # fmt: skip
        self.time += dt
        self._mark_arrivals()
