"""Every UAV is an agent: a PettingZoo ``ParallelEnv``, and learned policies as controllers.

Agent ``uav_k`` is agent k of the scenario. Each step, its observation is exactly what its
onboard controller receives at that step (the simulator's sense and communicate phases,
:meth:`shoal.sim.simulate.Simulation.begin_step`): its odometry, its :class:`~shoal.boundary.
Perception` and its inbox, as the padded arrays of :func:`perception_arrays`. Its action is

* ``action="correction"`` (default): an additive correction (D,) m to the desired position
  the paper's controller (:class:`~shoal.onboard.controller.SwarmController`) computes from the same
  inputs, within ``limit`` m per axis;
* ``action="desired"``: the desired position itself, as an offset (D,) m from the agent's own
  position, within ``limit`` m per axis (the paper's controller still runs its modes and
  protocol, so the alarms and the metrics stay meaningful).

D = 2 in a planar scenario, else 3. The controllers run on the per-agent path
(:class:`shoal.sim.engines.PerAgentOnboard`) as :class:`CorrectedController` s, a user-controller
plug-in. Reward of agent k at a step: -1 if an interferer came within the capture radius of
it, -1 if another agent came closer than twice the body radius, else 0. The episode ends for
every agent on a capture or a collision (terminated) or at the scenario's duration
(truncated).

A learned policy (any callable from that observation dict to the action) becomes an onboard
controller factory with :func:`policy_controller`; it reads only the controller's own inputs,
so it runs in ``shoal run --controller MODULE:NAME`` as any user controller does.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from numbers import Real
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

from shoal.boundary import Message, Odometry, Perception
from shoal.onboard.controller import ControllerConfig, SwarmController
from shoal.onboard.params import ParamsError, SwarmParams
from shoal.sim.scenario import Scenario
from shoal.studies.envs.interferer import EPISODE_SEEDS, as_scenario, count, finite_action

__all__ = [
    "CorrectedController",
    "LinearPolicy",
    "SwarmParallelEnv",
    "observation_space",
    "perception_arrays",
    "policy_controller",
]

#: Columns of an inbox row: sender, origin, timestamp (s), present (0/1), info x, y, z (m;
#: 0 without), has info (0/1).
INBOX_COLUMNS = ("sender", "origin", "timestamp", "present", "info_x", "info_y", "info_z",
                 "has_info")  # fmt: skip


def observation_space(neighbors: int, interferers: int, inbox: int, n_agents: int) -> spaces.Dict:
    """The space of :func:`perception_arrays` with these pads."""
    f = np.float32
    inf = np.inf
    return spaces.Dict({
        "odometry": spaces.Box(-inf, inf, (6,), f),
        "time": spaces.Box(0.0, inf, (1,), f),
        "neighbor_ids": spaces.Box(-1, n_agents, (neighbors,), np.int64),
        "neighbor_positions": spaces.Box(-inf, inf, (neighbors, 3), f),
        "neighbor_velocities": spaces.Box(-inf, inf, (neighbors, 3), f),
        "neighbor_mask": spaces.MultiBinary(neighbors),
        "interferer_positions": spaces.Box(-inf, inf, (interferers, 3), f),
        "interferer_mask": spaces.MultiBinary(interferers),
        "inbox": spaces.Box(-inf, inf, (inbox, len(INBOX_COLUMNS)), f),
        "inbox_mask": spaces.MultiBinary(inbox),
    })  # fmt: skip


def perception_arrays(
    odometry: Odometry,
    perception: Perception,
    inbox: Sequence[Message],
    neighbors: int,
    interferers: int,
    inbox_size: int,
) -> dict[str, NDArray[Any]]:
    """A controller's inputs as padded arrays (the observation of :class:`SwarmParallelEnv`).

    Neighbour rows (at most ``neighbors``, in the perception's order): id (-1 pads), relative
    position (m), velocity (m/s; zeros when the sensor gives none), mask; interferer rows (at
    most ``interferers``): relative position (m), mask; inbox rows (the first ``inbox_size``
    messages): :data:`INBOX_COLUMNS`, mask; ``odometry``: own position and velocity; ``time``
    (s). Rows beyond a pad are left out.
    """
    f = np.float32
    ids = np.full(neighbors, -1, dtype=np.int64)
    npos = np.zeros((neighbors, 3), f)
    nvel = np.zeros((neighbors, 3), f)
    nmask = np.zeros(neighbors, np.int8)
    k = min(neighbors, len(perception.neighbor_ids))
    ids[:k] = perception.neighbor_ids[:k]
    npos[:k] = perception.neighbor_positions[:k]
    if perception.neighbor_velocities is not None:
        nvel[:k] = perception.neighbor_velocities[:k]
    nmask[:k] = 1
    ipos = np.zeros((interferers, 3), f)
    imask = np.zeros(interferers, np.int8)
    m = min(interferers, len(perception.interferer_positions))
    ipos[:m] = perception.interferer_positions[:m]
    imask[:m] = 1
    box = np.zeros((inbox_size, len(INBOX_COLUMNS)), f)
    bmask = np.zeros(inbox_size, np.int8)
    for q, msg in enumerate(list(inbox)[:inbox_size]):
        info = msg.info if msg.info is not None else (0.0, 0.0, 0.0)
        box[q] = (msg.sender, msg.origin, msg.timestamp, float(msg.present), *info,
                  float(msg.info is not None))  # fmt: skip
        bmask[q] = 1
    odo = np.concatenate([odometry.position, odometry.velocity]).astype(f)
    return {
        "odometry": odo, "time": np.array([perception.time], f), "neighbor_ids": ids,
        "neighbor_positions": npos, "neighbor_velocities": nvel, "neighbor_mask": nmask,
        "interferer_positions": ipos, "interferer_mask": imask, "inbox": box,
        "inbox_mask": bmask,
    }  # fmt: skip


def action_limit(value: Any) -> float:
    """``limit``, the action's bound per axis in m: a finite number > 0, else a
    ``ParamsError``."""
    if isinstance(value, bool | np.bool_) or not (isinstance(value, Real) and 0 < value < math.inf):
        raise ParamsError(f"limit = {value!r}: must be a finite number > 0 m")
    return float(value)


class CorrectedController:
    """The paper's controller plus an action (module docstring): ``correction`` (3,) m is
    added to its desired position (``action="correction"``), or replaces it as an offset
    from the own position (``action="desired"``)."""

    def __init__(
        self,
        agent_id: int,
        params: SwarmParams,
        config: ControllerConfig,
        action: str = "correction",
        n_agents: int | None = None,
    ) -> None:
        if action not in ("correction", "desired"):
            raise ParamsError(f"action {action!r}: expected 'correction' or 'desired'")
        self.agent_id = int(agent_id)
        self.action = action
        self.inner = SwarmController(agent_id, params, config, n_agents=n_agents)
        self.protocol = self.inner.protocol
        self.correction = np.zeros(3)

    def step(self, odometry: Odometry, perception: Perception, inbox: list[Message]) -> Any:
        out = self.inner.step(odometry, perception, inbox)
        c = np.asarray(self.correction, dtype=float)
        base = out.desired_position if self.action == "correction" else odometry.position
        return dataclasses.replace(out, desired_position=np.asarray(base, dtype=float) + c)


class SwarmParallelEnv(ParallelEnv):
    """Every UAV of ``scenario`` an agent (module docstring).

    ``inbox_size``: inbox rows observed (messages beyond are left out of the observation,
    not of the controller's inbox); ``limit``: the action's bound per axis, m.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "shoal_swarm_v0",
        "render_modes": [],
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: Scenario | str = "evasion",
        overrides: Sequence[str] = (),
        action: str = "correction",
        limit: float = 2.0,
        inbox_size: int = 16,
    ) -> None:
        self.scenario = sc = as_scenario(scenario, overrides)
        inbox_size = count("inbox_size", inbox_size)
        self.action = action
        self.limit = action_limit(limit)
        self.n = sc.swarm.count
        self.m = max(1, len(sc.interferers))
        self.k = max(1, self.n - 1)  # neighbour rows (a lone agent's: one, masked)
        self.inbox_size = int(inbox_size)
        self.dims = 2 if sc.dimensions == 2 else 3
        self.possible_agents = [f"uav_{k}" for k in range(self.n)]
        self.agents: list[str] = []
        self.capture = (sc.params.safety_distance if sc.record.capture_radius is None
                        else sc.record.capture_radius)  # fmt: skip
        self.contact = 2.0 * sc.swarm.body_radius
        self._obs_space = observation_space(self.k, self.m, self.inbox_size, self.n)
        self._act_space = spaces.Box(-self.limit, self.limit, (self.dims,), np.float32)
        self._rng = np.random.default_rng()
        CorrectedController(0, sc.params, sc.controller, action)  # a bad action fails here

    def observation_space(self, agent: str) -> spaces.Dict:
        return self._obs_space  # one space object for every agent

    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space

    def _factory(self, agent_id: int, params: SwarmParams, config: ControllerConfig) -> Any:
        return CorrectedController(agent_id, params, config, self.action, n_agents=self.n)

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        from shoal.sim.simulate import Simulation

        if seed is not None:
            self._rng = np.random.default_rng(seed)
        run_seed = int(self._rng.integers(0, EPISODE_SEEDS))
        self.sim = Simulation(self.scenario.model_copy(update={"seed": run_seed}),
                              events=False, controller=self._factory)  # fmt: skip
        self.agents = list(self.possible_agents)
        obs = self._begin()
        return obs, {a: {"seed": run_seed} for a in self.agents}

    def _actions(self, actions: dict[str, Any]) -> dict[str, NDArray[np.float64]]:
        """``actions`` as (D,) float arrays; a ``ValueError`` naming the agent for a key that
        is no live agent, or an action that is not D finite numbers."""
        if not isinstance(actions, dict):
            raise ValueError(f"actions: a {type(actions).__name__}, not a dict of agent: action")
        out = {}
        for a, value in actions.items():
            if a not in self.agents:
                raise ValueError(f"actions: {a!r} is not one of the agents ({self.agents[0]}, ...)")
            out[a] = finite_action(f"actions[{a!r}]", value, (self.dims,)).reshape(self.dims)
        return out

    def _begin(self) -> dict[str, dict[str, NDArray[Any]]]:
        sim = self.sim
        self._pending = sim.begin_step()
        obs, _, inbox = self._pending
        boxes = inbox.as_dict()
        pos, vel = sim.state.position, sim.state.velocity
        return {
            a: perception_arrays(Odometry(pos[j], vel[j]), p, boxes.get(j, []), self.k,
                                 self.m, self.inbox_size)
            for j, (a, p) in enumerate(zip(self.possible_agents, obs.perceptions(), strict=True))
        }  # fmt: skip

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("SwarmParallelEnv.step: the episode has ended; call reset()")
        sim = self.sim
        acts = self._actions(actions)  # every action checked before any is applied
        for j, a in enumerate(self.possible_agents):
            c = np.zeros(3)
            if a in acts:
                c[: self.dims] = np.clip(acts[a], -self.limit, self.limit)
            sim.onboard.controllers[j].correction = c
        sim.finish_step(*self._pending)
        pos = sim.state.position
        ipos = sim.interferers.state.position
        caught = np.zeros(self.n, dtype=bool)
        if len(ipos):
            d = np.linalg.norm(pos[:, None, :] - ipos[None, :, :], axis=2)
            caught = d.min(axis=1) < self.capture
        pair = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
        np.fill_diagonal(pair, np.inf)
        hit = pair.min(axis=1) < self.contact if self.n > 1 else np.zeros(1, dtype=bool)
        ended = bool(caught.any() or hit.any())
        timeout = sim.time >= self.scenario.duration - 1e-9 and not ended
        obs = self._begin()
        agents = self.agents
        rewards = {a: -float(caught[j]) - float(hit[j]) for j, a in enumerate(agents)}
        term = {a: ended for a in agents}
        trunc = {a: timeout for a in agents}
        infos = {a: {"captured": bool(caught[j]), "collided": bool(hit[j])}
                 for j, a in enumerate(agents)}  # fmt: skip
        if ended or timeout:
            self.agents = []
        return {a: obs[a] for a in agents}, rewards, term, trunc, infos


# -- learned policies as onboard controllers ---------------------------------------------------


class LinearPolicy:
    """``action = clip(W f + b, -limit, limit)`` with ``f`` the concatenation of the
    observation's ``keys`` arrays (flattened, in order): a small policy to learn and to store
    (:meth:`save`, :meth:`load`, an ``.npz`` file)."""

    def __init__(self, weights: Any, bias: Any, keys: Sequence[str], limit: float) -> None:
        self.weights = np.asarray(weights, dtype=float)
        self.bias = np.asarray(bias, dtype=float).reshape(-1)
        self.keys = tuple(keys)
        self.limit = float(limit)
        if self.weights.ndim != 2 or self.weights.shape[0] != self.bias.size:
            raise ParamsError(
                f"LinearPolicy: weights {self.weights.shape} and bias {self.bias.shape} do not "
                "fit (weights: (actions, features))"
            )

    def features(self, obs: dict[str, Any]) -> NDArray[np.float64]:
        return np.concatenate([np.asarray(obs[k], dtype=float).ravel() for k in self.keys])

    def __call__(self, obs: dict[str, Any]) -> NDArray[np.float64]:
        f = self.features(obs)
        if f.size != self.weights.shape[1]:
            raise ParamsError(
                f"LinearPolicy: {f.size} features from {self.keys}, the weights take "
                f"{self.weights.shape[1]}"
            )
        return np.clip(self.weights @ f + self.bias, -self.limit, self.limit)

    def save(self, path: str | Path) -> None:
        np.savez(path, weights=self.weights, bias=self.bias, keys=np.array(self.keys),
                 limit=self.limit)  # fmt: skip

    @classmethod
    def load(cls, path: str | Path) -> LinearPolicy:
        try:
            with np.load(path, allow_pickle=False) as doc:
                return cls(doc["weights"], doc["bias"], [str(k) for k in doc["keys"]],
                           float(doc["limit"]))  # fmt: skip
        except (OSError, KeyError, ValueError) as err:
            raise ParamsError(f"{path}: not a LinearPolicy file ({err})") from None


def policy_controller(
    policy: Callable[[dict[str, Any]], Any],
    action: str = "correction",
    neighbors: int = 2,
    interferers: int = 1,
    inbox_size: int = 16,
    limit: float = 2.0,
) -> Callable[[int, SwarmParams, ControllerConfig], Any]:
    """An onboard controller factory (``factory(agent_id, params, config)``) whose controller
    is the paper's plus ``policy(observation)`` as its action (:class:`CorrectedController`),
    the observation built from the controller's own inputs with these pads and the action
    bounded by ``limit`` m per axis (those of the :class:`SwarmParallelEnv` it was trained in:
    ``neighbors = N - 1``). An action that is not 2 or 3 finite numbers is refused: that step
    the correction is zero (the paper's reference; under ``action="desired"`` the own
    position), and the controller's ``refused`` counts such steps."""
    limit = action_limit(limit)

    class PolicyController(CorrectedController):
        refused = 0  #: steps whose action was refused

        def step(self, odometry: Odometry, perception: Perception, inbox: list[Message]) -> Any:
            obs = perception_arrays(odometry, perception, inbox, neighbors, interferers,
                                    inbox_size)  # fmt: skip
            value = policy(obs)
            try:
                act = np.asarray(value, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                act = np.zeros(0)
            self.correction = np.zeros(3)
            if act.size in (2, 3) and np.isfinite(act).all():
                self.correction[: act.size] = np.clip(act, -limit, limit)
            else:
                self.refused += 1
            return super().step(odometry, perception, inbox)

    def factory(agent_id: int, params: SwarmParams, config: ControllerConfig) -> Any:
        return PolicyController(agent_id, params, config, action)

    factory.__qualname__ = f"policy_controller({type(policy).__name__})"
    return factory
