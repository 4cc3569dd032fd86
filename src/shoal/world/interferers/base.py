"""What every interferer shares: point-mass physics, the strategy interface, the container.

An interferer is part of the simulated world, not onboard software: its strategy may read the
true positions and velocities of the swarm. This module holds

* the physics: each interferer is an acceleration-limited point mass steered towards a
  velocity command, ``a = clamp_norm((v_cmd - v) / dt, a_max)``,
  ``v <- clamp_norm(v + a dt, v_max)``, the position integrating the straight-line velocity
  of the step (:func:`point_mass_steps`). A strategy steers either by a velocity command
  (:class:`VelocityCommand`, held until the next control step) or by a goal point
  (:class:`GoalCommand`), which the container flies with a braking profile evaluated at the
  physics rate, ``v_cmd = direction * min(v_max, sqrt(2 a_max d))`` in its discrete-time form
  that does not overshoot (:func:`_braking_speed`), so that the interferer stops on it;
* the interface of a strategy (:class:`Strategy`, its config base :class:`StrategyConfig`,
  what it reads, :class:`OwnState` and :class:`SwarmView`): one class per strategy, each
  owning its config and its speed and acceleration bounds. ``strategy_template.py`` is the
  documented starting point of a new one;
* :class:`Interferers`, the M interferers of a run: it builds one strategy per config, asks
  each for its steering once per control step (:meth:`Interferers.command`) and steps the
  point masses at the physics rate (:meth:`Interferers.step`, :meth:`Interferers.advance`).
  Whatever a strategy asks for, an interferer is never faster than the swarm's maximum speed
  nor more agile than its maximum acceleration (the paper's assumption: at most as fast, with
  the same or tighter dynamic constraints).

Which strategies exist, and the validated union of their configs, is the registry's business
(:mod:`shoal.world.interferers`), not this module's. Not modelled: evasion by the interferer,
obstacles, detection of the interferer (that is the sensing module's job).
"""

from __future__ import annotations

import functools
import operator
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Annotated, Any, ClassVar, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Field, TypeAdapter

from shoal.config import ConfigModel, Coordinate
from shoal.jit import jit
from shoal.world.vehicles.base import VehicleState
from shoal.world.vehicles.kernels import clamp3, own_rows

__all__ = [
    "DEFAULT_SPEED_RATIO",
    "FleetSteering",
    "GoalCommand",
    "Interferers",
    "OwnState",
    "Steering",
    "Strategy",
    "StrategyConfig",
    "SwarmView",
    "Vec3",
    "VelocityCommand",
    "acceleration_bound",
    "braking_command",
    "command_steps",
    "config_union",
    "fresh_state",
    "goal_step",
    "point_mass_steps",
    "start_outside",
]

Array = NDArray[np.float64]

#: The paper's interferer: at most 90 % of the swarm's maximum speed.
DEFAULT_SPEED_RATIO = 0.9
#: Distance from an obstacle's closest point within which an interferer with
#: ``avoid_obstacles`` deflects its command, m (:meth:`Interferers.avoid`).
AVOID_DISTANCE = 3.0

#: A point or offset in a config, m.
Vec3 = tuple[Coordinate, Coordinate, Coordinate]


# -- physics ------------------------------------------------------------------------------------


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
def point_mass_steps(p, v, a, v_cmd, a_max, v_max, dt, steps):
    """``steps`` physics steps of the point masses, in place (module docstring, physics).

    ``p``, ``v``, ``a`` (M, 3) m, m/s, m/s^2; ``v_cmd`` (M, 3) m/s held over the steps;
    ``a_max`` (M,) m/s^2, ``v_max`` (M,) m/s.
    """
    for _ in range(steps):
        for i in range(p.shape[0]):
            c0, c1, c2 = clamp3(
                (v_cmd[i, 0] - v[i, 0]) / dt,
                (v_cmd[i, 1] - v[i, 1]) / dt,
                (v_cmd[i, 2] - v[i, 2]) / dt,
                a_max[i],
            )
            w0, w1, w2 = clamp3(v[i, 0] + c0 * dt, v[i, 1] + c1 * dt, v[i, 2] + c2 * dt, v_max[i])
            p[i, 0] += 0.5 * (v[i, 0] + w0) * dt
            p[i, 1] += 0.5 * (v[i, 1] + w1) * dt
            p[i, 2] += 0.5 * (v[i, 2] + w2) * dt
            a[i, 0], a[i, 1], a[i, 2] = (
                (w0 - v[i, 0]) / dt,
                (w1 - v[i, 1]) / dt,
                (w2 - v[i, 2]) / dt,
            )
            v[i, 0], v[i, 1], v[i, 2] = w0, w1, w2


@jit(inline="always")
def _max(a, b):
    """``numpy.maximum`` of two floats (NaN wins)."""
    return a if a >= b or a != a else b


@jit(inline="always")
def braking_command(p, v, goal, a_max, v_max, dt, dt2, q, cmd):
    """The goal branch of :meth:`Interferers.step` for row ``q``: the velocity command
    towards ``goal[q]`` with the braking profile (:func:`_braking_speed`, ``dt2`` its
    ``dt**2``), written into ``cmd[q]``; the same arithmetic as the numpy code."""
    d0, d1, d2 = goal[q, 0] - p[q, 0], goal[q, 1] - p[q, 1], goal[q, 2] - p[q, 2]
    dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    if dist > 0.0:
        d0, d1, d2 = d0 / dist, d1 / dist, d2 / dist
    else:
        d0 = d1 = d2 = 0.0
    towards = v[q, 0] * d0 + v[q, 1] * d1 + v[q, 2] * d2
    left = _max(dist - 0.5 * _max(towards, 0.0) * dt, 0.0)
    brake = a_max[q] * (np.sqrt(dt2 + 2.0 * left / a_max[q]) - dt)
    speed = v_max[q] if v_max[q] <= brake or v_max[q] != v_max[q] else brake
    cmd[q, 0], cmd[q, 1], cmd[q, 2] = d0 * speed, d1 * speed, d2 * speed


@jit
def command_steps(p, v, a, use_goal, goal, v_cmd, a_max, v_max, dt, dt2, steps):
    """``steps`` calls of :meth:`Interferers.step` without hooks, in place: each step the
    rows ``use_goal`` steer to ``goal`` (:func:`braking_command`), the others by ``v_cmd``
    (not modified), then :func:`point_mass_steps`."""
    cmd = v_cmd.copy()
    for _ in range(steps):
        for q in range(p.shape[0]):
            if use_goal[q]:
                braking_command(p, v, goal, a_max, v_max, dt, dt2, q, cmd)
        point_mass_steps(p, v, a, cmd, a_max, v_max, dt, 1)


def goal_step(
    state: VehicleState, goal: Array, max_speed: Array, max_acceleration: Array, dt: float
) -> VehicleState:
    """One physics step of K point masses that all steer to goal points: the goal branch of
    :meth:`Interferers.step` (braking profile, then :func:`point_mass_steps`), the same
    arithmetic row by row, for any K (the ensemble engine steps the interferers of many
    replicas with it).

    Parameters
    ----------
    state : VehicleState
        Positions (K, 3) m, velocities (K, 3) m/s, accelerations (K, 3) m/s^2 (not modified).
    goal : ndarray, shape (K, 3)
        Goal point of each mass, m.
    max_speed, max_acceleration : ndarray, shape (K,)
        Bounds, m/s and m/s^2.
    dt : float
        Physics step, s.

    Returns
    -------
    VehicleState
        The state after the step (new arrays).
    """
    p, v = state.position, state.velocity
    d = goal - p
    dist = np.linalg.norm(d, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(dist[:, None] > 0.0, d / dist[:, None], 0.0)
    towards = np.einsum("ij,ij->i", v, u)
    speed = np.minimum(max_speed, _braking_speed(dist, towards, max_acceleration, dt))
    out = fresh_state(state)
    point_mass_steps(
        out.position, out.velocity, out.acceleration, u * speed[:, None],
        max_acceleration, max_speed, float(dt), 1,
    )  # fmt: skip
    return out


def fresh_state(state: VehicleState) -> VehicleState:
    """Fresh C-contiguous float64 arrays for :func:`point_mass_steps` to write into."""
    return VehicleState(
        own_rows(state.position), own_rows(state.velocity), own_rows(state.acceleration)
    )


# -- what a strategy reads and returns ----------------------------------------------------------


class OwnState(NamedTuple):
    """One interferer's own state, world frame (a copy: writing to it changes nothing).

    Attributes
    ----------
    position : ndarray, shape (3,)
        Position, m.
    velocity : ndarray, shape (3,)
        Velocity, m/s.
    """

    position: Array
    velocity: Array


class SwarmView(NamedTuple):
    """The swarm as the world knows it: true states, world frame (read only).

    Attributes
    ----------
    positions : ndarray, shape (N, 3)
        Positions of the N agents, m (N may be 0).
    velocities : ndarray, shape (N, 3)
        Velocities of the N agents, m/s (zeros when the caller gave none).
    """

    positions: Array
    velocities: Array


class VelocityCommand(NamedTuple):
    """Steer by a velocity, held until the next control step.

    Attributes
    ----------
    velocity : ndarray, shape (3,)
        Commanded velocity, m/s, world frame. The point mass tracks it within its bounds
        (zero: brake at the acceleration bound, then hold).
    """

    velocity: Array


class GoalCommand(NamedTuple):
    """Steer to a point, flown with the braking profile at the physics rate.

    Attributes
    ----------
    goal : ndarray, shape (3,)
        Point to fly to and stop on, m, world frame, at up to the interferer's speed bound.
    """

    goal: Array


#: What :meth:`Strategy.command` returns.
Steering = VelocityCommand | GoalCommand


class FleetSteering(NamedTuple):
    """The steering of K interferers at once (what a strategy's ``fleet_command`` may return
    instead of K :data:`Steering` objects): interferer k steers to ``goal[k]`` where
    ``use_goal[k]`` (a :class:`GoalCommand`), else by ``velocity[k]`` (a
    :class:`VelocityCommand`).

    Attributes
    ----------
    use_goal : ndarray of bool, shape (K,)
    goal : ndarray, shape (K, 3)
        Goal points, m (read where ``use_goal``).
    velocity : ndarray, shape (K, 3)
        Velocities, m/s (read elsewhere).
    """

    use_goal: NDArray[np.bool_]
    goal: Array
    velocity: Array


# -- the strategy interface ---------------------------------------------------------------------


class StrategyConfig(ConfigModel):
    """Base of every strategy's config (a scenario's ``interferers`` entry).

    A subclass declares ``strategy: Literal[...]`` (its tag or tags in scenario files) first,
    then ``start: Vec3`` (initial position, m) and ``frame: Literal["world", "swarm"]``, which
    :class:`Strategy` reads, then its own fields, each with its unit in its description. A
    config that declares ``outside: float | None`` (m) gets a start relative to the swarm's
    extent from :meth:`Strategy.place`: ``outside`` metres beyond the farthest agent along
    the direction from the swarm centroid to ``start`` (:func:`start_outside`).
    """

    # Unknown keys are typos in a scenario file, NaN and inf are no positions, and true is no
    # number: ConfigModel rejects them.


class Strategy(ABC):
    """How one interferer chooses where to go; subclass it once per strategy.

    The container calls, for each interferer,

    * :meth:`command` once per control step, with the time and the swarm's true state;
    * :meth:`before_step` and :meth:`after_step` around every physics step (optional hooks,
      for strategies that must react faster than the control rate, as the waypoint strategy
      does to stop on its waypoints and time its pauses).

    Parameters
    ----------
    config : StrategyConfig
        This strategy's config, an instance of :attr:`config_type`.
    swarm_centroid : ndarray, shape (3,)
        Swarm centroid at t = 0, m: the origin of ``frame: swarm`` configs.
    swarm_max_speed : float
        The swarm agents' speed bound, m/s.
    swarm_max_acceleration : float
        The swarm agents' acceleration bound, m/s^2.

    Attributes
    ----------
    config_type : type of StrategyConfig
        Class attribute: the config this strategy is built from (the registry builds the
        scenario's union of configs from it).
    config : StrategyConfig
    origin : ndarray, shape (3,)
        Origin of the config's points, m: the swarm centroid at t = 0 for ``frame: swarm``,
        else zero.
    start : ndarray, shape (3,)
        Initial position, m, world frame.
    max_speed : float
        Speed bound, m/s, from :meth:`limits`; the container caps it at ``swarm_max_speed``
        and writes the capped value back.
    max_acceleration : float
        Acceleration bound, m/s^2, from :meth:`limits`; capped at ``swarm_max_acceleration``
        the same way.
    """

    config_type: ClassVar[type[StrategyConfig]]

    def __init__(
        self,
        config: Any,
        swarm_centroid: Array,
        swarm_max_speed: float,
        swarm_max_acceleration: float,
    ) -> None:
        self.config = config
        self.origin = swarm_centroid if config.frame == "swarm" else np.zeros(3)
        self.start = np.asarray(config.start, dtype=float) + self.origin
        self.max_speed, self.max_acceleration = self.limits(swarm_max_speed, swarm_max_acceleration)

    @abstractmethod
    def limits(self, swarm_max_speed: float, swarm_max_acceleration: float) -> tuple[float, float]:
        """This interferer's (speed bound m/s, acceleration bound m/s^2), from its config.

        Called once, from ``__init__``. Bounds above the swarm's are capped by the container.

        Parameters
        ----------
        swarm_max_speed : float
            The swarm agents' speed bound, m/s.
        swarm_max_acceleration : float
            The swarm agents' acceleration bound, m/s^2.
        """

    @abstractmethod
    def command(self, time: float, own_state: OwnState, swarm_view: SwarmView) -> Steering:
        """How to steer from this control step on.

        Parameters
        ----------
        time : float
            Time of the control step, s.
        own_state : OwnState
            This interferer's position (3,) m and velocity (3,) m/s.
        swarm_view : SwarmView
            The swarm's true positions (N, 3) m and velocities (N, 3) m/s; N may be 0.

        Returns
        -------
        VelocityCommand or GoalCommand
            A velocity (3,) m/s held until the next control step, or a goal point (3,) m flown
            with the braking profile.
        """

    def place(self, swarm_positions: Array | None, swarm_centroid: Array) -> None:
        """Resolve a start relative to the swarm's extent, once, before the first step.

        The container calls it right after ``__init__`` with the swarm's true positions at
        t = 0. If the config has ``outside`` set (m), :attr:`start` moves to ``outside``
        metres beyond the farthest agent along the direction from the centroid to the
        configured start (:func:`start_outside`); otherwise nothing changes. Override it to
        place an interferer another way.

        Parameters
        ----------
        swarm_positions : ndarray, shape (N, 3), or None
            The agents' true positions at t = 0, m; None when the caller gave none.
        swarm_centroid : ndarray, shape (3,)
            Swarm centroid at t = 0, m.

        Raises
        ------
        ValueError
            If ``outside`` is set and no swarm positions were given, or the configured start
            is the centroid itself (no direction).
        """
        outside = getattr(self.config, "outside", None)
        if outside is None:
            return
        if swarm_positions is None:
            raise ValueError(
                f"{type(self.config).__name__}.outside={outside}: needs the swarm's positions "
                "(pass swarm_positions to Interferers)"
            )
        self.start = start_outside(self.start - swarm_centroid, swarm_positions, outside)

    def before_step(self, time: float, own_state: OwnState) -> Array | None:
        """Before each physics step: a new goal point (3,) m, or None to keep the steering.

        ``time`` is the time at the start of the step, s; ``own_state`` the state then. A
        point switches the interferer to goal steering for this step. The default keeps
        the steering of the last :meth:`command`.
        """
        return None

    def after_step(self, time: float, own_state: OwnState) -> None:  # noqa: B027
        """After each physics step, ``time`` (s) and ``own_state`` already advanced by it.

        The default does nothing; override it to record events of the flight (an arrival).
        """


def acceleration_bound(requested: float | None, swarm_max_acceleration: float) -> float:
    """The acceleration bound (m/s^2) a config's ``max_acceleration`` asks for: None means the
    swarm's, and never more than the swarm's."""
    return min(requested or swarm_max_acceleration, swarm_max_acceleration)


def start_outside(direction: ArrayLike, swarm_positions: ArrayLike, outside: float) -> Array:
    """A point ``outside`` m beyond the farthest agent along ``direction`` from the centroid.

    With ``c`` the centroid of ``swarm_positions`` and ``u`` the unit vector of
    ``direction``, the point is ``c + u (max_k (p_k - c) . u + outside)``: its distance to
    every agent is at least ``outside``, whatever the swarm's size and shape.

    Parameters
    ----------
    direction : array_like, shape (3,)
        Direction from the centroid, any length > 0 (m or unitless).
    swarm_positions : array_like, shape (N, 3)
        The agents' positions, m; N >= 1.
    outside : float
        Distance beyond the farthest agent's projection, m, >= 0.

    Returns
    -------
    ndarray, shape (3,)
        The point, m, world frame.

    Raises
    ------
    ValueError
        If ``direction`` has zero length or there are no agents.
    """
    u = np.asarray(direction, dtype=float).reshape(3)
    length = float(np.linalg.norm(u))
    if not length > 0.0:
        raise ValueError(
            "outside: the start must differ from the swarm centroid, its direction from the "
            "centroid gives the side the interferer starts on"
        )
    u = u / length
    pos = np.asarray(swarm_positions, dtype=float).reshape(-1, 3)
    if len(pos) == 0:
        raise ValueError("outside: there are no agents to start outside of")
    c = pos.mean(axis=0)
    return c + u * (float(((pos - c) @ u).max()) + float(outside))


def _overrides(strategy: type[Strategy], name: str) -> bool:
    return getattr(strategy, name) is not getattr(Strategy, name)


def config_union(strategies: Sequence[type[Strategy]]) -> Any:
    """The pydantic discriminated union (on ``strategy``) of the strategies' configs.

    Validating with it (a field annotated with it, or a :class:`~pydantic.TypeAdapter`) picks
    the config class by its ``strategy`` tag; an unknown tag is reported with the tags allowed.
    """
    configs = [s.config_type for s in strategies]
    if not configs:
        raise ValueError("config_union needs at least one strategy")
    if len(configs) == 1:
        return configs[0]
    return Annotated[functools.reduce(operator.or_, configs), Field(discriminator="strategy")]


@functools.cache
def _validator(strategies: tuple[type[Strategy], ...]) -> TypeAdapter[Any]:
    return TypeAdapter(config_union(strategies))


# -- the container ------------------------------------------------------------------------------


class Interferers:
    """The M interferers of a run: their state and their strategies.

    Parameters
    ----------
    configs : list of StrategyConfig or dict
        One config per interferer (dicts are validated); may be empty (M = 0).
    swarm_max_speed : float
        The swarm agents' speed bound, m/s. No interferer exceeds it.
    swarm_max_acceleration : float
        The swarm agents' acceleration bound, m/s^2; the default and the upper bound of an
        interferer's.
    swarm_centroid : array_like, shape (3,)
        Swarm centroid at t = 0, m: the origin of ``frame: swarm`` configs.
    strategies : sequence of Strategy subclasses, optional
        The strategies the configs may use; default: the registry
        (:data:`shoal.world.interferers.STRATEGIES`). Pass more to fly a strategy that is not
        registered.
    swarm_positions : array_like, shape (N, 3), optional
        The agents' true positions at t = 0, m, for starts relative to the swarm's extent
        (:meth:`Strategy.place`, the configs' ``outside``).
    avoid_obstacles : bool
        Steer around the static obstacles of :attr:`obstacles` (:meth:`avoid`); False (the
        default): fly through them (over them, say).

    Attributes
    ----------
    configs : tuple of StrategyConfig
    strategies : tuple of Strategy
        One per interferer, in the order of ``configs``.
    state : VehicleState
        Positions (M, 3) m, velocities (M, 3) m/s, accelerations (M, 3) m/s^2.
    max_speed : ndarray, shape (M,)
        Speed bound of each interferer, m/s (for waypoints, also its cruise speed).
    max_acceleration : ndarray, shape (M,)
        Acceleration bound of each interferer, m/s^2.
    time : float
        Time of the state, s (set by :meth:`command`, advanced by :meth:`step`).
    """

    #: How errors name each interferer in a pool of replicas' containers (:meth:`pooled`);
    #: None: ``interferer i``.
    _names: list[str] | None = None

    def __init__(
        self,
        configs: list[Any],
        swarm_max_speed: float,
        swarm_max_acceleration: float,
        swarm_centroid: ArrayLike,
        strategies: Sequence[type[Strategy]] | None = None,
        swarm_positions: ArrayLike | None = None,
        avoid_obstacles: bool = False,
    ) -> None:
        for name, value in (
            ("swarm_max_speed", swarm_max_speed),
            ("swarm_max_acceleration", swarm_max_acceleration),
        ):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r}: must be a finite number > 0")
        if strategies is None:
            # Imported here: the registry imports the strategy modules, which import this one.
            from shoal.world.interferers import STRATEGIES

            strategies = STRATEGIES
        known = tuple(strategies)
        by_config = {s.config_type: s for s in known}
        self.configs: tuple[StrategyConfig, ...] = tuple(
            c if isinstance(c, StrategyConfig) else _validator(known).validate_python(c)
            for c in configs
        )
        for c in self.configs:
            if type(c) not in by_config:
                raise TypeError(
                    f"{type(c).__name__} is the config of no strategy given: register its "
                    "strategy in shoal.world.interferers.STRATEGIES or pass it in `strategies`"
                )
        centroid = np.asarray(swarm_centroid, dtype=float).reshape(3)
        self.strategies: tuple[Strategy, ...] = tuple(
            by_config[type(c)](c, centroid, swarm_max_speed, swarm_max_acceleration)
            for c in self.configs
        )
        swarm = (
            None
            if swarm_positions is None
            else np.ascontiguousarray(swarm_positions, dtype=float).reshape(-1, 3)
        )
        for s in self.strategies:
            s.place(swarm, centroid)
        m = len(self.configs)
        vmax, amax = np.empty(m), np.empty(m)
        start = np.zeros((m, 3))
        for i, s in enumerate(self.strategies):
            start[i] = s.start
            vmax[i] = min(s.max_speed, swarm_max_speed)
            amax[i] = min(s.max_acceleration, swarm_max_acceleration)
            # The strategy steers by the bounds it will actually fly with.
            s.max_speed, s.max_acceleration = float(vmax[i]), float(amax[i])
        self.max_speed = vmax
        self.max_acceleration = amax
        self.state = VehicleState.at_rest(start)
        self.time = 0.0
        # Steering of each interferer: towards a goal point (braking profile, physics rate) or
        # a velocity command (set at the control rate). Until the first command: hold at start.
        self._goal = start.copy()
        self._use_goal = np.ones(m, dtype=bool)
        self._v_cmd = np.zeros((m, 3))
        self._hooked = [
            i
            for i, s in enumerate(self.strategies)
            if _overrides(type(s), "before_step") or _overrides(type(s), "after_step")
        ]
        #: the static obstacles the interferers steer around when :attr:`avoid_obstacles` (an
        #: :class:`shoal.world.obstacles.ObstacleWorld`, set by the world), or None
        self.obstacles: Any = None
        self.avoid_obstacles = bool(avoid_obstacles)

    @property
    def m(self) -> int:
        """Number of interferers M."""
        return len(self.configs)

    def _own(self, i: int) -> OwnState:
        return OwnState(self.state.position[i].copy(), self.state.velocity[i].copy())

    def command(
        self,
        time: float,
        swarm_positions: ArrayLike,
        swarm_velocities: ArrayLike | None = None,
    ) -> None:
        """Ask every strategy for its steering at a control step.

        Parameters
        ----------
        time : float
            Current time, s.
        swarm_positions : array_like, shape (N, 3)
            True positions of the swarm agents, m (N may be 0: pursuers then hold).
        swarm_velocities : array_like, shape (N, 3), optional
            True velocities of the swarm agents, m/s; None: zeros.
        """
        self.time = float(time)
        swarm = np.ascontiguousarray(swarm_positions, dtype=float).reshape(-1, 3)
        if swarm_velocities is None:
            vel = np.zeros_like(swarm)
        else:
            vel = np.ascontiguousarray(swarm_velocities, dtype=float).reshape(-1, 3)
            if vel.shape != swarm.shape:
                raise ValueError(
                    f"swarm_velocities has shape {vel.shape}: it must match swarm_positions "
                    f"{swarm.shape}"
                )
        view = SwarmView(swarm, vel)
        for i, s in enumerate(self.strategies):
            self._steer(i, s.command(self.time, self._own(i), view))
        if self.obstacles is not None and self.avoid_obstacles and self.m:
            self.avoid()

    def _name(self, i: int) -> str:
        """How an error names interferer ``i``: ``interferer 1`` (``replica 2's interferer
        1`` in a pool of the replicas' containers, :meth:`pooled`)."""
        return self._names[i] if self._names is not None else f"interferer {i}"

    def _steer(self, i: int, steer: Steering) -> None:
        if not isinstance(steer, GoalCommand | VelocityCommand):
            raise TypeError(
                f"{self._name(i)}: {type(self.strategies[i]).__name__}.command returned "
                f"{steer!r}: it must return a VelocityCommand or a GoalCommand"
            )
        value = steer[0]
        if type(value) is not np.ndarray:
            value = np.asarray(value)
        if value.shape != (3,) or value.dtype.kind not in "fiu" or not np.isfinite(value).all():
            # a NaN command would make the interferer's state NaN, silently
            raise ValueError(
                f"{self._name(i)}: {type(self.strategies[i]).__name__}.command returned "
                f"{steer!r}: its {type(steer)._fields[0]} must be 3 finite numbers (m/s or m)"
            )
        if isinstance(steer, GoalCommand):
            self._use_goal[i] = True
            self._goal[i] = steer.goal
        else:
            self._use_goal[i] = False
            self._v_cmd[i] = steer.velocity

    @classmethod
    def pooled(cls, containers: Sequence[Interferers], obstacles: Any = None) -> Interferers:
        """One container of the interferers of several (the replicas of a simulation, rows
        in order) that flies each one as its own container would, row by row the same
        arithmetic; command it with :meth:`command_views`. Containers that steer around
        their obstacles (all or none of them) need ``obstacles``: every container's obstacles
        answering for the pool's rows, each row seeing only its own container's
        (:class:`shoal.world.obstacles.ReplicaObstacles` with a group of each container's
        interferers)."""
        avoid = [c.avoid_obstacles and c.obstacles is not None for c in containers]
        if any(avoid) and (obstacles is None or not all(avoid)):
            raise ValueError(
                "Interferers.pooled: containers that steer around obstacles need `obstacles` "
                "and must all steer around them"
            )
        pool = cls.__new__(cls)
        pool.configs = tuple(c for x in containers for c in x.configs)
        pool.strategies = tuple(s for x in containers for s in x.strategies)
        pool._names = [
            f"replica {r}'s interferer {k}" for r, x in enumerate(containers) for k in range(x.m)
        ]
        for name in ("max_speed", "max_acceleration", "_goal", "_use_goal", "_v_cmd"):
            setattr(pool, name, np.concatenate([getattr(x, name) for x in containers]))
        pool.state = VehicleState(*(
            np.concatenate([getattr(x.state, f) for x in containers])
            for f in ("position", "velocity", "acceleration")
        ))  # fmt: skip
        offsets = np.cumsum([0] + [x.m for x in containers])
        pool._hooked = [int(i + o) for x, o in zip(containers, offsets, strict=False)
                        for i in x._hooked]  # fmt: skip
        pool.time = containers[0].time
        pool.obstacles, pool.avoid_obstacles = (obstacles, True) if any(avoid) else (None, False)
        return pool

    def command_views(
        self, time: float, swarm: Array, velocities: Array, lo: NDArray, hi: NDArray
    ) -> None:
        """:meth:`command`, interferer k seeing the swarm rows ``lo[k]`` to ``hi[k] - 1`` of
        ``swarm`` / ``velocities`` (m, m/s); the interferers of a strategy class with a
        ``fleet_command`` are commanded together (the same steering); then :meth:`avoid`, as
        :meth:`command`."""
        self.time = float(time)
        fleets = getattr(self, "_fleets", None)
        if fleets is None:  # the strategies by class, once
            classes: dict[type, list[int]] = {}
            for i, s in enumerate(self.strategies):
                classes.setdefault(type(s), []).append(i)
            fleets = self._fleets = [
                (kind, idx, np.asarray(idx, dtype=np.int64), [self.strategies[i] for i in idx])
                for kind, idx in classes.items()
            ]
        for kind, idx, rows, strategies in fleets:
            fleet = getattr(kind, "fleet_command", None)
            steers = None if fleet is None else fleet(
                strategies, self.time, self.state.position[rows], swarm, velocities, lo[rows],
                hi[rows],
            )  # fmt: skip
            if isinstance(steers, FleetSteering):
                g = steers.use_goal
                self._use_goal[rows] = g
                self._goal[rows[g]] = steers.goal[g]
                self._v_cmd[rows[~g]] = steers.velocity[~g]
                continue
            if steers is None:
                steers = [
                    self.strategies[i].command(
                        self.time, self._own(i),
                        SwarmView(swarm[lo[i] : hi[i]], velocities[lo[i] : hi[i]]),
                    )
                    for i in idx
                ]  # fmt: skip
            for i, steer in zip(idx, steers, strict=True):
                self._steer(i, steer)
        if self.obstacles is not None and self.avoid_obstacles and self.m:
            self.avoid()

    def avoid(self) -> None:
        """Deflect every interferer's command around the obstacles (:attr:`obstacles`).

        For an interferer with obstacle points within :data:`AVOID_DISTANCE` (``d`` m away, in
        the unit direction ``u``), its commanded velocity ``v`` (a goal is first turned into
        ``max_speed`` towards it) turns its component towards each point, ``max(v.u, 0)``,
        sideways (along the rest of ``v`` across ``u``; to the left for a head-on approach),
        so that it slides around the obstacle, and gains a push away, ``- (1 - d /
        AVOID_DISTANCE) max_speed u``; the result is capped at ``max_speed`` and flown as a
        velocity command for this control step.
        """
        p = self.state.position
        owner, _, rel = self.obstacles.closest(p, AVOID_DISTANCE)
        for k in np.unique(owner):
            i = int(k)
            vmax = float(self.max_speed[i])
            if self._use_goal[i]:
                d = self._goal[i] - p[k]
                dist = float(np.linalg.norm(d))
                v = d * (vmax / dist) if dist > 0 else np.zeros(3)
            else:
                v = self._v_cmd[i].copy()
            for r in rel[owner == k]:
                dist = float(np.linalg.norm(r))
                if dist == 0.0:
                    continue
                u = r / dist
                toward = max(float(v @ u), 0.0)
                v -= toward * u
                side = v - float(v @ u) * u
                if float(side @ side) < 1e-18:  # head-on: turn left (about z)
                    side = np.array([-u[1], u[0], 0.0])
                norm = float(np.linalg.norm(side))
                if norm > 0.0:
                    v += toward * side / norm  # the blocked speed slides along the obstacle
                v -= (1.0 - dist / AVOID_DISTANCE) * vmax * u
            speed = float(np.linalg.norm(v))
            if speed > vmax:
                v *= vmax / speed
            self._use_goal[i] = False
            self._v_cmd[i] = v

    def advance(self, dt: float, steps: int) -> None:
        """``steps`` calls of :meth:`step` (updates :attr:`state`; the same results).

        Without physics-rate hooks the steps run in one compiled call
        (:func:`command_steps`); otherwise one :meth:`step` at a time.
        """
        if self._hooked:
            for _ in range(steps):
                self.step(dt)
            return
        self.state = state = fresh_state(self.state)
        dt = float(dt)
        command_steps(
            state.position, state.velocity, state.acceleration, self._use_goal, self._goal,
            self._v_cmd, self.max_acceleration, self.max_speed, dt, dt**2, int(steps),
        )  # fmt: skip
        t = self.time
        for _ in range(steps):
            t += dt  # summed step by step, as step() does
        self.time = t

    def step(self, dt: float) -> None:
        """Advance the interferers by one physics step of ``dt`` s (updates :attr:`state`)."""
        for i in self._hooked:
            goal = self.strategies[i].before_step(self.time, self._own(i))
            if goal is not None:
                self._use_goal[i] = True
                self._goal[i] = goal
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
        self.state = fresh_state(self.state)
        point_mass_steps(
            self.state.position, self.state.velocity, self.state.acceleration, v_cmd,
            self.max_acceleration, self.max_speed, float(dt), 1,
        )  # fmt: skip
        self.time += dt
        for i in self._hooked:
            self.strategies[i].after_step(self.time, self._own(i))
