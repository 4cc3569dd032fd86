"""The interferer as the learner: a Gymnasium ``Env`` and its vectorised form.

One learner interferer (``learner``, an index into the scenario's ``interferers``; the others
fly their strategies). Its strategy is replaced by :class:`Commanded`, which flies the
velocity the action asks for; the container's bounds hold (never faster than its speed
bound, at most the swarm's). The learner keeps its configured start and speed bound; a
``waypoints`` learner becomes a ``pursue_nearest`` entry with the same start and speed
bound, so that the replicas' interferers are per-replica containers that can be steered.

Observation (float32, ``7 K + 3``): for the K agents nearest to the learner, sorted by
distance, their positions relative to it (m), their velocities relative to its own (m/s) and
a 1 (a 0 row pads a swarm of fewer than K), then the learner's own velocity (m/s). Action:
``(D,)`` in [-1, 1] (D = 2 in a planar scenario, else 3), times the speed bound, capped at
it: the velocity command (m/s). Reward: the decrease of the learner's closest approach to any
agent over the episode so far (its running minimum), m; an episode's return is the closest
approach at the start minus the smallest one, so maximising it minimises the adversary
robustness of ``requirement: approach``.

:class:`Replicas` is the seam between the environments and the engine that steps the
simulations: :class:`LoopReplicas` (R :class:`shoal.sim.simulate.Simulation` s, any scenario,
each replica reset on its own) and :class:`EnsembleReplicas` (one
:class:`~shoal.sim.simulate.Simulation` of R replicas stepped as one array, any scenario; all
replicas reset together).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from numbers import Integral
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from shoal.onboard.params import ParamsError
from shoal.sim.scenario import Scenario, load_scenario
from shoal.world.interferers import Interferers, OwnState, Strategy, SwarmView, VelocityCommand

__all__ = [
    "Commanded",
    "EnsembleReplicas",
    "InterfererEnv",
    "InterfererVectorEnv",
    "LoopReplicas",
    "Replicas",
    "as_scenario",
    "learner_scenario",
    "nearest_view",
]

Array = NDArray[np.float64]
#: Episode seeds are drawn from [0, EPISODE_SEEDS).
EPISODE_SEEDS = 2**31 - 1
#: The largest scenario seed (``Scenario.seed``).
MAX_SCENARIO_SEED = 2**63 - 1


#: The most rows one observation may hold (``k_nearest``, ``inbox_size``) and the most
#: replicas of a vector environment.
MAX_ROWS = 65_536


def finite_action(name: str, value: Any, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """``value`` as an array of ``shape``'s size of finite floats (as given: the caller
    reshapes it); a ``ValueError`` naming ``name`` otherwise, before anything moves."""
    try:
        act = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: {type(value).__name__}, not an array of numbers") from None
    if act.size != math.prod(shape):
        raise ValueError(f"{name}: shape {act.shape}, not {shape}")
    if not np.isfinite(act).all():
        raise ValueError(f"{name}: {act.tolist()} is not finite")
    return act


def count(name: str, value: Any, limit: int = MAX_ROWS) -> int:
    """The argument ``name`` as a count from 1 to ``limit``; a ``ParamsError`` otherwise
    (``1.5`` or ``True`` is no count)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, Integral) or not (
        1 <= value <= limit
    ):
        raise ParamsError(f"{name} = {value!r}: must be an integer from 1 to {limit:,}")
    return int(value)


def scenario_seed(value: Any) -> int:
    """``options["scenario_seed"]`` of a reset as the scenario seed it names; a
    ``ParamsError`` unless it is an integer in ``[0, MAX_SCENARIO_SEED]`` (a scenario's
    seeds: ``1.5`` or ``True`` is no seed)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, Integral):
        raise ParamsError(f"options['scenario_seed'] = {value!r}: not an integer seed")
    if not 0 <= value <= MAX_SCENARIO_SEED:
        raise ParamsError(
            f"options['scenario_seed'] = {value}: a scenario seed is in [0, 2**63 - 1]"
        )
    return int(value)


class Commanded(Strategy):
    """Flies the velocity (3,) m/s in :attr:`velocity` (set by the environment each step),
    with the start and bounds of the strategy it replaces."""

    def __init__(self, replaced: Strategy) -> None:
        self.config = replaced.config
        self.origin, self.start = replaced.origin, replaced.start
        self.max_speed, self.max_acceleration = replaced.max_speed, replaced.max_acceleration
        self.velocity = np.zeros(3)

    def limits(self, swarm_max_speed: float, swarm_max_acceleration: float) -> tuple[float, float]:
        return self.max_speed, self.max_acceleration

    def command(self, time: float, own_state: OwnState, swarm_view: SwarmView) -> VelocityCommand:
        return VelocityCommand(self.velocity.copy())


def learner_scenario(scenario: Scenario, learner: int) -> Scenario:
    """``scenario`` with its interferer ``learner`` made steerable (module docstring)."""
    if not 0 <= learner < len(scenario.interferers):
        raise ParamsError(
            f"learner {learner}: the scenario has {len(scenario.interferers)} interferer(s); "
            "give one in `interferers` (e.g. --set 'interferers.0={...}')"
        )
    entry = scenario.interferers[learner]
    if entry.strategy != "waypoints":
        return scenario
    vmax = scenario.swarm.vehicle.max_speed
    ratio = min(1.0, (entry.max_speed or 0.9 * vmax) / vmax)
    doc = scenario.model_dump(mode="json")
    doc["interferers"][learner] = {"strategy": "pursue_nearest", "frame": entry.frame,
                                   "start": list(entry.start), "speed_ratio": ratio}  # fmt: skip
    return Scenario.from_dict(doc, source=f"{scenario.name} (learner)")


def _steer(container: Interferers, learner: int) -> Commanded:
    """Replace the container's strategy ``learner`` by a :class:`Commanded` one."""
    strategies = list(container.strategies)
    cmd = Commanded(strategies[learner])
    strategies[learner] = cmd
    container.strategies = tuple(strategies)
    return cmd


def nearest_view(
    positions: Array, velocities: Array, own_position: Array, own_velocity: Array, k: int
) -> NDArray[np.float32]:
    """The observation of each replica's learner (module docstring).

    ``positions``, ``velocities`` (R, N, 3) m, m/s: the agents; ``own_position``,
    ``own_velocity`` (R, 3): the learner's. Returns (R, 7 k + 3) float32.
    """
    r, n = positions.shape[:2]
    rel = positions - own_position[:, None, :]
    vel = velocities - own_velocity[:, None, :]
    order = np.argsort(np.einsum("rnk,rnk->rn", rel, rel), axis=1, kind="stable")[:, :k]
    take = min(k, n)
    rows = np.zeros((r, k, 7))
    rows[:, :take, 0:3] = np.take_along_axis(rel, order[:, :, None], axis=1)
    rows[:, :take, 3:6] = np.take_along_axis(vel, order[:, :, None], axis=1)
    rows[:, :take, 6] = 1.0
    return np.concatenate([rows.reshape(r, 7 * k), own_velocity], axis=1).astype(np.float32)


class Replicas(ABC):
    """R replicas of one scenario shape, stepped together: the seam of the environments.

    After :meth:`reset`, the arrays :attr:`positions` and :attr:`velocities` (R, N, 3),
    :attr:`interferer_positions` and :attr:`interferer_velocities` (R, M, 3) and
    :attr:`time` (R,) s describe the replicas; :attr:`max_speed` (R,) is the learner's speed
    bound, m/s. :meth:`command` sets the learners' velocity commands (R, 3) m/s for the next
    :meth:`step`.
    """

    scenario: Scenario
    replicas: int
    learner: int
    positions: Array
    velocities: Array
    interferer_positions: Array
    interferer_velocities: Array
    max_speed: Array
    time: Array
    resets_each: bool = False  #: whether :meth:`reset` can reset a subset

    @abstractmethod
    def reset(self, seeds: Sequence[int], which: NDArray[np.bool_] | None = None) -> None:
        """Start replicas ``which`` (None: all) afresh, replica r with seed ``seeds[r]``."""

    @abstractmethod
    def command(self, velocities: Array) -> None:
        """The learners' velocity commands (R, 3) m/s, flown from the next step on."""

    @abstractmethod
    def step(self) -> None:
        """One control step of every replica."""


class LoopReplicas(Replicas):
    """R single simulations (any scenario), one after the other; each resets on its own."""

    resets_each = True

    def __init__(self, scenario: Scenario, replicas: int, learner: int = 0) -> None:
        self.scenario = learner_scenario(scenario, learner)
        self.replicas, self.learner = int(replicas), int(learner)
        self.sims: list[Any] = [None] * self.replicas
        self.steer: list[Commanded | None] = [None] * self.replicas

    def reset(self, seeds: Sequence[int], which: NDArray[np.bool_] | None = None) -> None:
        from shoal.sim.simulate import Simulation

        for r in range(self.replicas):
            if which is None or which[r]:
                sim = Simulation(self.scenario.model_copy(update={"seed": int(seeds[r])}),
                                 events=False)  # fmt: skip
                self.sims[r] = sim
                self.steer[r] = _steer(sim.interferers, self.learner)
        self._gather()

    def command(self, velocities: Array) -> None:
        for r, cmd in enumerate(self.steer):
            assert cmd is not None
            cmd.velocity = np.asarray(velocities[r], dtype=float).copy()

    def step(self) -> None:
        for sim in self.sims:
            sim.step()
        self._gather()

    def _gather(self) -> None:
        sims = self.sims
        self.positions = np.stack([s.state.position for s in sims])
        self.velocities = np.stack([s.state.velocity for s in sims])
        self.interferer_positions = np.stack([s.interferers.state.position for s in sims])
        self.interferer_velocities = np.stack([s.interferers.state.velocity for s in sims])
        self.max_speed = np.array([s.interferers.max_speed[self.learner] for s in sims])
        self.time = np.array([s.time for s in sims])


class EnsembleReplicas(Replicas):
    """R replicas as one :class:`shoal.sim.simulate.Simulation` of R replicas (one array of
    R x N agents, one batch controller, the replicas' interferers in one pooled container),
    stepped by hand, each replica's learner commanded between steps: every replica's run is
    that of its single simulation, bit for bit, at a fraction of the cost per replica. All
    replicas reset together."""

    def __init__(self, scenario: Scenario, replicas: int, learner: int = 0) -> None:
        self.scenario = learner_scenario(scenario, learner)
        self.replicas, self.learner = int(replicas), int(learner)

    def reset(self, seeds: Sequence[int], which: NDArray[np.bool_] | None = None) -> None:
        from shoal.sim.simulate import Simulation

        if which is not None and not np.all(which):
            raise ParamsError("EnsembleReplicas: the replicas reset together (reset_mask all "
                              "true); LoopReplicas resets each on its own")  # fmt: skip
        scenarios = [self.scenario.model_copy(update={"seed": int(s)}) for s in seeds]
        self.sim = sim = Simulation(scenarios, events=False)
        m = len(self.scenario.interferers)
        self.steer, containers = _steer_replicas(sim.interferers, self.learner, m)
        self.max_speed = np.array([c.max_speed[self.learner] for c in containers])
        self._gather()

    def command(self, velocities: Array) -> None:
        for r, cmd in enumerate(self.steer):
            cmd.velocity = np.asarray(velocities[r], dtype=float).copy()

    def step(self) -> None:
        self.sim.step()
        self._gather()

    def _gather(self) -> None:
        sim, r = self.sim, self.replicas
        self.positions = sim.state.position.reshape(r, -1, 3)
        self.velocities = sim.state.velocity.reshape(r, -1, 3)
        istate = sim.interferers.state
        self.interferer_positions = istate.position.reshape(r, -1, 3)
        self.interferer_velocities = istate.velocity.reshape(r, -1, 3)
        self.time = np.full(r, float(sim.time))


def _steer_replicas(
    interferers: Any, learner: int, m: int
) -> tuple[list[Commanded], list[Interferers]]:
    """Each replica's interferer ``learner`` made :class:`Commanded`, in a simulation's
    interferers: one container (R = 1), or a :class:`~shoal.sim.replicas.ReplicaInterferers`
    (its replicas' containers, and its pooled container where it flies them as one, rows
    ``r * m + learner``). Returns the commanded strategies and the replicas' containers."""
    if isinstance(interferers, Interferers):
        return [_steer(interferers, learner)], [interferers]
    containers = list(interferers.containers)
    cmds = [_steer(c, learner) for c in containers]
    if interferers.pool is not None:
        strategies = list(interferers.pool.strategies)
        for r, cmd in enumerate(cmds):
            strategies[r * m + learner] = cmd
        interferers.pool.strategies = tuple(strategies)
    return cmds, containers


class _Episodes:
    """Observation, reward and the episode's end for every replica (one code for the single
    and the vectorised environment)."""

    def __init__(self, replicas: Replicas, k: int) -> None:
        sc = replicas.scenario
        self.rep = replicas
        self.k = int(k)
        self.dims = 2 if sc.dimensions == 2 else 3
        self.capture = (sc.params.safety_distance if sc.record.capture_radius is None
                        else sc.record.capture_radius)  # fmt: skip
        self.contact = 2.0 * sc.swarm.body_radius
        self.duration = sc.duration
        self.observation_space = spaces.Box(-np.inf, np.inf, (7 * self.k + 3,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (self.dims,), np.float32)

    def observe(self) -> NDArray[np.float32]:
        rep, i = self.rep, self.rep.learner
        return nearest_view(rep.positions, rep.velocities, rep.interferer_positions[:, i],
                            rep.interferer_velocities[:, i], self.k)  # fmt: skip

    def closest(self) -> Array:
        rep = self.rep
        d = rep.positions - rep.interferer_positions[:, rep.learner][:, None, :]
        return np.sqrt(np.einsum("rnk,rnk->rn", d, d).min(axis=1))

    def collided(self) -> NDArray[np.bool_]:
        p = self.rep.positions
        n = p.shape[1]
        if n < 2:
            return np.zeros(len(p), dtype=bool)
        a, b = np.triu_indices(n, 1)
        d = p[:, a] - p[:, b]
        return np.einsum("rpk,rpk->rp", d, d).min(axis=1) < self.contact**2

    def velocities(self, actions: Any) -> Array:
        r, d = self.rep.replicas, self.dims
        act = finite_action("action", actions, (d,) if r == 1 else (r, d))
        act = np.clip(act.reshape(r, d), -1.0, 1.0)
        v = np.zeros((self.rep.replicas, 3))
        v[:, : self.dims] = act * self.rep.max_speed[:, None]
        speed = np.linalg.norm(v, axis=1)
        over = speed > self.rep.max_speed
        v[over] *= (self.rep.max_speed[over] / speed[over])[:, None]
        return v

    def start(self) -> None:
        self.best = self.closest()
        self.start_closest = self.best.copy()

    def advance(self, actions: Any) -> tuple[Array, NDArray[np.bool_], NDArray[np.bool_], Array]:
        """Step with ``actions``; (reward, terminated, truncated, closest) per replica."""
        self.rep.command(self.velocities(actions))
        self.rep.step()
        closest = self.closest()
        best = np.minimum(self.best, closest)
        reward = self.best - best
        self.best = best
        terminated = (closest < self.capture) | self.collided()
        truncated = self.rep.time >= self.duration - 1e-9
        return reward, terminated, truncated & ~terminated, closest


def as_scenario(scenario: Scenario | str, overrides: Sequence[str]) -> Scenario:
    """``scenario`` itself, or the built-in scenario or file of that name with ``overrides``."""
    if isinstance(scenario, Scenario):
        return scenario
    return load_scenario(scenario, list(overrides))


class InterfererEnv(gym.Env):
    """The learner is the interferer (module docstring): one simulation of ``scenario`` (a
    :class:`~shoal.sim.scenario.Scenario`, or a built-in name or file with ``overrides``, the
    ``--set`` strings), the K = ``k_nearest`` nearest agents observed. ``reset(options=
    {"scenario_seed": s})`` runs the episode of scenario seed ``s`` (else one drawn from the
    environment's generator)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(
        self,
        scenario: Scenario | str = "evasion",
        overrides: Sequence[str] = (),
        k_nearest: int = 4,
        learner: int = 0,
    ) -> None:
        k_nearest = count("k_nearest", k_nearest)
        self._episodes = _Episodes(LoopReplicas(as_scenario(scenario, overrides), 1, learner),
                                   k_nearest)  # fmt: skip
        self.observation_space = self._episodes.observation_space
        self.action_space = self._episodes.action_space
        self._done = True

    @property
    def scenario(self) -> Scenario:
        return self._episodes.rep.scenario

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        run_seed = int(self.np_random.integers(0, EPISODE_SEEDS))
        if options and options.get("scenario_seed") is not None:  # replay a given episode
            run_seed = scenario_seed(options["scenario_seed"])
        self._episodes.rep.reset([run_seed])
        self._episodes.start()
        self._done = False
        closest = float(self._episodes.best[0])
        return self._episodes.observe()[0], {"seed": run_seed, "closest": closest}

    def step(self, action: Any):
        if self._done:
            raise RuntimeError("InterfererEnv.step: the episode has ended; call reset()")
        reward, term, trunc, closest = self._episodes.advance(action)
        self._done = bool(term[0] or trunc[0])
        info = {"closest": float(closest[0]), "min_closest": float(self._episodes.best[0]),
                "time": float(self._episodes.rep.time[0])}  # fmt: skip
        return self._episodes.observe()[0], float(reward[0]), bool(term[0]), bool(trunc[0]), info


class InterfererVectorEnv(VectorEnv):
    """``num_envs`` :class:`InterfererEnv` s as replicas of one simulation.

    ``backend``: ``"ensemble"`` (:class:`EnsembleReplicas`; the replicas' episodes start
    together and :meth:`reset` resets them all) or ``"loop"`` (:class:`LoopReplicas`; a
    ``reset_mask`` resets a subset). No autoreset (``AutoresetMode.DISABLED``): a replica
    whose episode ended returns reward 0 and stays ended until a reset. Episode seeds come
    from the environment's generator, seeded by ``reset(seed=s)``.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": [],
        "autoreset_mode": AutoresetMode.DISABLED,
    }

    def __init__(
        self,
        num_envs: int,
        scenario: Scenario | str = "evasion",
        overrides: Sequence[str] = (),
        k_nearest: int = 4,
        learner: int = 0,
        backend: str = "ensemble",
    ) -> None:
        num_envs = count("num_envs", num_envs)
        k_nearest = count("k_nearest", k_nearest)
        kinds = {"ensemble": EnsembleReplicas, "loop": LoopReplicas}
        if backend not in kinds:
            raise ParamsError(f"backend {backend!r}: expected one of {', '.join(kinds)}")
        rep = kinds[backend](as_scenario(scenario, overrides), num_envs, learner)
        self._episodes = _Episodes(rep, k_nearest)
        self.num_envs = int(num_envs)
        self.single_observation_space = self._episodes.observation_space
        self.single_action_space = self._episodes.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._ended = np.ones(self.num_envs, dtype=bool)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._np_random, self._np_random_seed = gym.utils.seeding.np_random(seed)
        mask = None if not options or "reset_mask" not in options else self._mask(
            options["reset_mask"])  # fmt: skip
        seeds = self.np_random.integers(0, EPISODE_SEEDS, self.num_envs)
        ep = self._episodes
        if mask is None:
            ep.rep.reset(seeds)
            ep.start()
            self._ended[:] = False
        else:
            old_best, old_start = ep.best.copy(), ep.start_closest.copy()
            ep.rep.reset(seeds, mask)
            ep.start()
            ep.best = np.where(mask, ep.best, old_best)
            ep.start_closest = np.where(mask, ep.start_closest, old_start)
            self._ended &= ~mask
        return ep.observe(), {"seed": seeds, "closest": ep.best.copy()}

    def _mask(self, value: Any) -> NDArray[np.bool_]:
        """``options["reset_mask"]``: (num_envs,) booleans, else a ``ParamsError``."""
        mask = np.asarray(value)
        if mask.dtype != bool or mask.shape != (self.num_envs,):
            raise ParamsError(
                f"options['reset_mask']: {mask.dtype} of shape {mask.shape}, not "
                f"({self.num_envs},) booleans"
            )
        return mask

    def step(self, actions: Any):
        reward, term, trunc, closest = self._episodes.advance(actions)
        reward = np.where(self._ended, 0.0, reward)
        term = term | (self._ended & ~trunc)
        self._ended |= term | trunc
        info = {"closest": closest, "min_closest": self._episodes.best.copy()}
        return self._episodes.observe(), reward, term, trunc, info
