"""The batch controller: every agent's onboard controller, stepped together.

Mirrors :class:`shoal.onboard.controller.SwarmController` (one per agent on the reference path):
:meth:`BatchController.step` takes the same inputs for all agents (odometry as (N, 3)
arrays, :class:`~shoal.boundary.Observations`, an :class:`~shoal.boundary.Inbox`) and returns
the same outputs (a :class:`~shoal.boundary.Decision`), in the same order of work:

1. neighbour velocities from the filter bank (:mod:`shoal.onboard.batch.estimation`), unless the
   perception carries them;
2. the protocol (:mod:`shoal.onboard.batch.protocol`): modes, messages, events; and/or the implicit
   rules (:mod:`shoal.onboard.batch.implicit`), as ``controller.channel`` says;
3. the forces of each agent's mode and its desired position (:mod:`shoal.onboard.batch.forces`).

Each agent still only uses its own rows of its own inputs: the boundary between the world and
the onboard software is the same as on the reference path, only the loop is compiled.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from shoal.boundary import (
    Decision,
    Inbox,
    MessageBatch,
    Mode,
    Observations,
    ProtocolEvents,
    row_starts,
    row_starts_into,
)
from shoal.jit import threads
from shoal.onboard import forces
from shoal.onboard.batch.estimation import FilterBank
from shoal.onboard.batch.forces import (
    ForceParams,
    ForceSets,
    SeparationSet,
    barrier_forces,
    force_options,
    force_params,
    mode_forces,
    plain_sets,
    rally_forces,
    rejoin_forces,
    static_obstacle_forces,
    tether_forces,
)
from shoal.onboard.batch.implicit import BatchImplicit
from shoal.onboard.batch.protocol import BatchProtocol
from shoal.onboard.contract import check_observations, clean_observations, observations_valid
from shoal.onboard.controller import (
    ControllerConfig,
    barrier_args,
    rejoin_args,
)
from shoal.onboard.params import SwarmParams
from shoal.onboard.sharing import share_batch

__all__ = ["BatchController", "force_rows", "shared_params"]


class BatchController:
    """The onboard controllers of N agents, stepped together (see the module docstring).

    ``events``: whether :meth:`step` reports protocol events (for the event log); without
    them the protocol decides the same and reports nothing.

    ``rows``: per-agent parameter rows of the force computation, as runs of agents
    ``(start, stop, params)`` that cover ``0..N-1`` in order (replicas of a gain sweep or an
    optimiser's population in one controller); each run's force constants are built from its
    ``params`` (:func:`force_rows`: whatever :func:`force_params` reads), everything else
    from ``params``, which they must match in :func:`shared_params`. None: ``params`` for all.
    """

    def __init__(
        self,
        n_agents: int,
        params: SwarmParams | None = None,
        config: ControllerConfig | None = None,
        events: bool = True,
        rows: Sequence[tuple[int, int, SwarmParams]] | None = None,
    ) -> None:
        self.n = n = int(n_agents)
        self.params = params or SwarmParams()
        self.config = config or ControllerConfig()
        self.events = events
        self.dropped = 0  #: readings the input contract dropped so far (shoal.onboard.contract)
        self._rows = force_rows(n, self.params, self.config, rows)
        self._force_args = [force_options(self.config, k_pa) for *_, k_pa in self._rows]
        self._force_sets = [plain_sets(prm, sets) for _, _, prm, sets, _, _ in self._rows]
        self._rejoin = [rejoin_args(self.config, k_pa) for *_, k_pa in self._rows]
        self._barrier = [
            barrier_args(self.config, prm.safety, k_pa) for _, _, prm, _, _, k_pa in self._rows
        ]
        static = self.config.static_obstacles
        self._static_set = None if static is None else SeparationSet.of(static)
        self.estimator = FilterBank(n, self.config.estimator)
        #: the rejoin option's, per agent (no rows where the option is off: never read)
        self.rejoin_memory = np.full((n if self.config.rejoin is not None else 0, 4), np.nan)
        # the row offsets of a step's perceptions, rewritten each step (no step keeps them)
        self._o_start = np.empty(n + 1, dtype=np.int64)
        self._i_start = np.empty(n + 1, dtype=np.int64)
        self.protocol = BatchProtocol(n, self.params.protocol, events)
        #: passive_timeout: the agents whose newest stored alarm was too old at the last step
        self._stale = np.zeros(n, dtype=bool)
        # the implicit rules' parent slots (max_parents an agent) only where they decide
        self.implicit = (
            None
            if self.config.channel == "radio"
            else BatchImplicit(n, self.config.implicit, self.config.control_period, events)
        )
        if self.config.evasion and self.config.channel != "implicit":
            self.protocol.load_kernels()

    @property
    def modes(self) -> NDArray[np.int8]:
        """Every agent's Mode, (N,) int8 (all Normal without evasion)."""
        if not self.config.evasion:
            return np.zeros(self.n, dtype=np.int8)
        if self.config.channel == "radio":
            modes = self.protocol.modes
            return np.where(self._stale, np.int8(Mode.NORMAL), modes).astype(np.int8)
        assert self.implicit is not None  # channel implicit or both
        return self.implicit.state.mode.copy()

    def step(
        self,
        positions: NDArray[np.float64],
        velocities: NDArray[np.float64],
        obs: Observations,
        inbox: Inbox,
    ) -> Decision:
        """Every agent's ``SwarmController.step``: odometry (``positions``, ``velocities``,
        (N, 3) m and m/s, one row per agent), perceptions ``obs``, ``inbox``; under the input
        contract of :mod:`shoal.onboard.contract` (a wrong argument raises one ``ValueError``
        naming it, bad readings are dropped and counted in :attr:`dropped`)."""
        if not observations_valid(positions, velocities, obs):  # else: all of it passes
            check_observations(positions, velocities, obs)
            obs, dropped = clean_observations(obs)
            self.dropped += dropped
        n = self.n
        cfg = self.config
        p = self.params
        time = float(obs.time)
        o_start, i_start = self._o_start, self._i_start
        row_starts_into(obs.neighbor_owner, o_start)
        row_starts_into(obs.interferer_owner, i_start)
        rel = np.ascontiguousarray(obs.neighbor_rel, dtype=np.float64).reshape(-1, 3)
        irel = np.ascontiguousarray(obs.interferer_rel, dtype=np.float64).reshape(-1, 3)
        vel = np.ascontiguousarray(velocities, dtype=np.float64)

        if obs.neighbor_vel is None:  # relative velocities from the filters
            nvel = self.estimator.update(time, o_start, obs.neighbor_id, rel)
            relative = True
            passed = self.estimator.passed
            if passed is not None and not passed.all():  # the gate's drops leave the step
                self.dropped += int(len(passed) - np.count_nonzero(passed))
                sig = obs.neighbor_signal
                obs = replace(
                    obs, neighbor_owner=obs.neighbor_owner[passed],
                    neighbor_id=obs.neighbor_id[passed], neighbor_rel=obs.neighbor_rel[passed],
                    neighbor_signal=None if sig is None else sig[passed],
                )  # fmt: skip
                rel, nvel = rel[passed], nvel[passed]
                row_starts_into(obs.neighbor_owner, o_start)
        else:
            nvel = np.ascontiguousarray(obs.neighbor_vel, dtype=np.float64).reshape(-1, 3)
            relative = False

        if cfg.evasion and cfg.channel != "implicit":
            modes, messages, events = self.protocol.step(
                time, i_start, irel, inbox, p.escape.d_e1, p.escape.d_e2
            )
            if cfg.passive_timeout is not None:  # as the reference, before the implicit rules
                self._stale = self.protocol.stale(modes, time, cfg.passive_timeout)
                modes = np.where(self._stale, np.int8(Mode.NORMAL), modes).astype(np.int8)
            if obs.gnss is not None:
                messages = share_batch(messages, obs.gnss, i_start, irel, inbox)
        else:
            modes = np.zeros(n, dtype=np.int8)
            messages, events = MessageBatch.empty(), ProtocolEvents.empty()
        if cfg.evasion and self.implicit is not None:  # channel implicit or both
            modes, signalled = self.implicit.step(
                time, o_start, obs.neighbor_id, obs.neighbor_signal, i_start, irel,
                p.escape.d_e1, p.escape.d_e2, modes == Mode.PASSIVE,
            )  # fmt: skip
            events = _merge_events(events, signalled)
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        static = self._static_set is not None and obs.obstacle_rel is not None
        if static and len(obs.obstacle_rel):  # type: ignore[arg-type]
            assert obs.obstacle_owner is not None
            s_start = row_starts(obs.obstacle_owner, n)
            srel = np.ascontiguousarray(obs.obstacle_rel, dtype=np.float64).reshape(-1, 3)
        else:
            static = False
        parts = []
        for (a, b, prm, _, desired_k, _), plain, options, rejoin, barrier in zip(
            self._rows, self._force_sets, self._force_args, self._rejoin, self._barrier,
            strict=True,
        ):  # fmt: skip
            whole = a == 0 and b == n
            if whole:  # the offsets start at 0 and end at the rows' count: no copy, no slice
                o, i, oo, ii = o_start, i_start, o_start, i_start
                ro = ri = slice(None)
            else:
                o, i = o_start[a : b + 1], i_start[a : b + 1]
                oo, ii = o - o[0], i - i[0]
                ro, ri = slice(int(o[0]), int(o[-1])), slice(int(i[0]), int(i[-1]))
            total, desired = mode_forces(
                pos[a:b], vel[a:b], modes[a:b], oo, rel[ro], nvel[ro], relative,
                ii, irel[ri], *plain, cfg.interferer_as_obstacle, *desired_k,
                threads(), *options,
            )  # fmt: skip
            if rejoin is not None:  # after the budget and anticipation, as the reference
                gain, n_min, speed, escape, within, normal = rejoin
                rejoin_forces(
                    pos[a:b], vel[a:b], modes[a:b], oo, rel[ro], total, desired,
                    self.rejoin_memory[a:b], time, prm.neighbor_radius, n_min, gain, speed,
                    *desired_k, escape, ii, irel[ri], within, normal,
                )  # fmt: skip
            if cfg.tether is not None:  # after rejoin, as the reference
                tether_forces(
                    pos[a:b], vel[a:b], modes[a:b], oo, rel[ro], nvel[ro], relative,
                    total, desired, prm.neighbor_radius, cfg.tether_neighbors, cfg.tether,
                    *desired_k,
                )  # fmt: skip
            if cfg.rally is not None:  # after the tether, before the poles, as the reference
                rally_forces(
                    pos[a:b], vel[a:b], modes[a:b], total, desired, cfg.rally_passive,
                    cfg.rally_escape, ii, irel[ri], *cfg.rally_point, cfg.rally_radius,
                    cfg.rally, cfg.rally_speed, *desired_k,
                )  # fmt: skip
            if static:
                s = s_start if whole else s_start[a : b + 1]
                static_obstacle_forces(
                    pos[a:b], vel[a:b], total, desired, s - s[0],
                    srel[int(s[0]) : int(s[-1])], prm, self._static_set, *desired_k,
                    cfg.static_obstacles_mode == "slide", cfg.static_obstacles_braking or 0.0,
                )  # fmt: skip
            if barrier is not None:  # the last stage, as the reference
                barrier_forces(
                    pos[a:b], vel[a:b], oo, rel[ro], nvel[ro], relative, total, desired,
                    prm.neighbor_radius, *barrier, *desired_k, threads(),
                )  # fmt: skip
            parts.append((total, desired))
        if len(parts) > 1:
            total = np.concatenate([t for t, _ in parts])
            desired = np.concatenate([d for _, d in parts])
        return Decision(desired, modes, messages, events, total)


def shared_params(params: SwarmParams) -> str:
    """What the replicas deciding in one :class:`BatchController` share, as JSON: every value
    but those of the force computation's per-agent rows (:func:`force_rows`). The alarm
    protocol's rules and the escape distances (read by the protocol and the implicit rules)
    are shared."""
    return json.dumps({
        "protocol": params.protocol.model_dump(mode="json"),
        "d_e1": params.escape.d_e1, "d_e2": params.escape.d_e2,
    }, sort_keys=True)  # fmt: skip


def force_rows(
    n: int,
    params: SwarmParams,
    config: ControllerConfig,
    rows: Sequence[tuple[int, int, SwarmParams]] | None = None,
) -> list[tuple[int, int, ForceParams, ForceSets, tuple[float, float, float], float]]:
    """The force computation's parameter rows: ``(start, stop, ForceParams, ForceSets,
    desired_coefficients, k_pa)`` per run of agents (one run of all N without ``rows``)."""
    runs = [(0, n, params)] if rows is None else list(rows)
    stops = [0, *(b for _, b, _ in runs)]
    if (
        [a for a, _, _ in runs] != stops[:-1]
        or stops[-1] != n
        or any(b <= a for a, b, _ in runs if n)
    ):
        raise ValueError(f"rows: runs of agents that cover 0..{n - 1} in order, got {runs!r}")
    key = shared_params(params)
    out = []
    for a, b, p in runs:
        if shared_params(p) != key:
            raise ValueError(
                f"rows: agents {a}..{b - 1} differ from params in the protocol or the escape "
                "distances (those are shared: shared_params)"
            )
        prm, sets = force_params(p, config)
        out.append((a, b, prm, sets, forces.desired_coefficients(config.control_period, p),
                    p.k_pa))  # fmt: skip
    return out


def _merge_events(first: ProtocolEvents, then: ProtocolEvents) -> ProtocolEvents:
    """Both sets agent by agent, each agent's ``first`` before its ``then`` (the order of
    ``SwarmController.step``: the protocol's events, then the implicit rules')."""
    if len(first) == 0:
        return then
    if len(then) == 0:
        return first
    agent = np.concatenate([first.agent, then.agent])
    order = np.argsort(agent, kind="stable")
    return ProtocolEvents(
        agent[order],
        np.concatenate([first.kind, then.kind])[order],
        np.concatenate([first.origin, then.origin])[order],
        np.concatenate([first.timestamp, then.timestamp])[order],
    )
