"""Faults in the world: lost agents, radio blackouts, blind sensors, bad links, wrong clocks.

A scenario's ``faults`` list describes what goes wrong during a run; :class:`Faults` applies
it once, in the world, by filtering and transforming the arrays the simulator's phases already
produce (:mod:`shoal.sim.simulate`): the :class:`~shoal.boundary.Observations` rows, the
:class:`~shoal.boundary.Inbox`, the :class:`~shoal.boundary.Decision`'s references, modes and
messages. No radio, sensor or controller class knows about faults, and both engines receive
the same filtered inputs, so they stay bit-identical to each other. Each entry is a config
tagged by ``kind``, with the agents it hits (``agents`` ids, a ``count`` or a ``fraction``
drawn from the run's fault stream; none: every agent) and its window ``start`` <= t < ``stop``
[s]:

* ``agent_loss``: from ``start`` on (for good) the agents sense nothing, receive and send
  nothing and decide nothing: they hold the position they had at ``start`` (their reference
  is that position), are recorded Normal and display no alarm signal. ``mode: remove``: no
  one senses them any more; ``mode: obstacle``: they stay in the others' perception as static
  bodies. Either way the interferers no longer pursue them (:attr:`Faults.lost`; the
  simulator leaves them out of the interferers' view of the swarm).
* ``radio_blackout``: no message is delivered to or sent by the chosen agents (or the agents
  inside ``region``, by their true position at that step) during the window.
* ``sensor_failure``: the chosen agents' neighbour localisation (``what: neighbors``), their
  interferer detection (``interferers``) or both are blind (no rows) during the window, or,
  with ``effect: noisy``, measure with an extra isotropic Gaussian error of std ``sigma`` m
  (horizontal in 2-D runs) beyond the sensor's own model.
* ``message_faults``: every copy delivered to a chosen agent during the window is duplicated
  with probability ``duplicate`` (the copy follows it), then each row of a receiver's inbox is
  moved to the end of that inbox with probability ``reorder``.
* ``clock``: the chosen agents' clocks read ``t + offset + drift * t`` during the window: the
  timestamps of the messages they issue as origin carry that reading.

Every random draw (the drawn agents, the noisy sensors' errors, duplication and reordering,
in that order within a step) comes from the generator
passed in (the simulator's sixth stream of the scenario seed). Faults are part of the world:
they read its ground truth (positions for regions); nothing here runs onboard.
"""

from __future__ import annotations

import dataclasses
from typing import Annotated, Literal, Self

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator

from shoal.boundary import Decision, Inbox, MessageBatch, Mode, Observations
from shoal.config import ConfigModel, Position

__all__ = [
    "AgentLoss",
    "ClockFault",
    "FaultConfig",
    "Faults",
    "MessageFaults",
    "RadioBlackout",
    "Region",
    "SensorFailure",
]

_MAX_ID = 10**7
_ACTIVE, _PASSIVE = int(Mode.ACTIVE), int(Mode.PASSIVE)  # plain ints: faster against arrays


class _Fault(ConfigModel):
    agents: list[Annotated[int, Field(ge=0, le=_MAX_ID)]] | None = Field(
        None, max_length=100_000, description="the ids of the agents it hits [-]"
    )
    count: int | None = Field(
        None, ge=0, le=_MAX_ID, description="how many agents it hits, drawn at random [-]"
    )
    fraction: float | None = Field(
        None, ge=0, le=1, description="which fraction of the agents it hits, drawn at random [-]"
    )
    start: float = Field(0.0, ge=0, le=1e6, description="when the fault begins [s]")
    stop: float | None = Field(
        None, ge=0, le=1e6, description="when it ends (excluded); None: never [s]"
    )

    @model_validator(mode="after")
    def _one_selection(self) -> Self:
        given = [k for k in ("agents", "count", "fraction") if getattr(self, k) is not None]
        if len(given) > 1:
            raise ValueError(f"give at most one of agents, count, fraction (got {given})")
        if self.stop is not None and self.stop <= self.start:
            raise ValueError(f"stop = {self.stop} s must be after start = {self.start} s")
        return self

    def active(self, time: float) -> bool:
        """Whether the fault acts at ``time`` s."""
        return time >= self.start and (self.stop is None or time < self.stop)


class AgentLoss(_Fault):
    """Agents that stop for good: sensing, radio and control."""

    kind: Literal["agent_loss"] = Field(description="fault kind [-]")
    mode: Literal["remove", "obstacle"] = Field(
        "remove",
        description="'remove': no one senses them; 'obstacle': static bodies still sensed [-]",
    )

    @model_validator(mode="after")
    def _no_stop(self) -> Self:
        if self.stop is not None:
            raise ValueError("stop: a lost agent stays lost (agent_loss takes no stop)")
        return self


class Region(ConfigModel):
    """A ball (a disc in 2-D runs: the z of the agents is theirs) of the world."""

    center: Position = Field(description="its centre [m]")
    radius: float = Field(gt=0, le=1e6, description="its radius [m]")


class RadioBlackout(_Fault):
    """No delivery to or from the chosen agents (or those inside a region)."""

    kind: Literal["radio_blackout"] = Field(description="fault kind [-]")
    region: Region | None = Field(
        None, description="the agents inside it instead of chosen ones; None: the chosen ones"
    )

    @model_validator(mode="after")
    def _region_alone(self) -> Self:
        if self.region is not None and (
            self.agents is not None or self.count is not None or self.fraction is not None
        ):
            raise ValueError("region: give either a region or agents / count / fraction")
        return self


class SensorFailure(_Fault):
    """Blind (or noisy) neighbour localisation and / or interferer detection."""

    kind: Literal["sensor_failure"] = Field(description="fault kind [-]")
    what: Literal["neighbors", "interferers", "both"] = Field(
        "both", description="which sensing fails [-]"
    )
    effect: Literal["blind", "noisy"] = Field(
        "blind",
        description="'blind': no rows; 'noisy': every row gets an extra isotropic Gaussian "
        "error of std `sigma`, beyond the sensor's own model [-]",
    )
    sigma: float = Field(
        0.0, ge=0, le=1000.0, description="std of the extra error of effect 'noisy' [m]"
    )

    @model_validator(mode="after")
    def _noise(self) -> Self:
        if self.effect == "noisy" and self.sigma <= 0:
            raise ValueError("effect: noisy needs sigma > 0 (the extra error's std, m)")
        if self.effect == "blind" and self.sigma > 0:
            raise ValueError("sigma: only with effect: noisy (a blind sensor has no rows)")
        return self


class MessageFaults(_Fault):
    """Duplicated and reordered deliveries."""

    kind: Literal["message_faults"] = Field(description="fault kind [-]")
    duplicate: float = Field(
        0.0, ge=0, le=1, description="probability that a delivered copy is duplicated [-]"
    )
    reorder: float = Field(
        0.0, ge=0, le=1, description="probability that a delivered copy is moved last [-]"
    )


class ClockFault(_Fault):
    """A clock offset and drift: the clock reads ``t + offset + drift * t``."""

    kind: Literal["clock"] = Field(description="fault kind [-]")
    offset: float = Field(0.0, ge=-1e6, le=1e6, description="clock offset [s]")
    drift: float = Field(0.0, ge=-1, le=1, description="clock drift [s/s]")


#: One fault's configuration; ``kind`` selects the class.
FaultConfig = Annotated[
    AgentLoss | RadioBlackout | SensorFailure | MessageFaults | ClockFault,
    Field(discriminator="kind"),
]

Mask = NDArray[np.bool_]


def _select(cfg: _Fault, n: int, rng: np.random.Generator) -> Mask:
    """The agents ``cfg`` hits, (N,) bool; ``count`` / ``fraction`` draw from ``rng``."""
    mask = np.zeros(n, dtype=bool)
    if cfg.agents is not None:
        mask[np.asarray(cfg.agents, dtype=np.int64)] = True
    elif cfg.count is not None or cfg.fraction is not None:
        k = cfg.count if cfg.count is not None else round(cfg.fraction * n)  # type: ignore[operator]
        mask[rng.choice(n, size=min(k, n), replace=False)] = True
    else:
        mask[:] = True
    return mask


def _inbox_rows(inbox: Inbox, keep: NDArray[np.int64]) -> Inbox:
    """The inbox of rows ``keep`` (indices, grouped by receiver, in the new order)."""
    receivers = inbox.receivers()[keep]
    counts = np.bincount(receivers, minlength=len(inbox.start) - 1)
    start = np.zeros(len(inbox.start), dtype=np.int64)
    np.cumsum(counts, out=start[1:])
    return Inbox(start, inbox.messages.take(keep))


class Faults:
    """The faults of one run (see the module docstring).

    ``configs`` the scenario's ``faults``; ``n_agents`` N; ``rng`` the fault stream (the
    agents drawn for ``count`` / ``fraction`` are drawn here, entry by entry).
    """

    def __init__(
        self, configs: list, n_agents: int, rng: np.random.Generator, planar: bool = False
    ) -> None:
        self.configs = list(configs)
        self.planar = planar
        self.n = n_agents
        self.rng = rng
        for k, cfg in enumerate(self.configs):
            if cfg.agents is not None and max(cfg.agents, default=-1) >= n_agents:
                raise ValueError(
                    f"faults[{k}].agents: id {max(cfg.agents)} is not an agent (the swarm has "
                    f"{n_agents}, ids 0..{n_agents - 1})"
                )
        self.masks = [_select(cfg, n_agents, rng) for cfg in self.configs]
        self.lost = np.zeros(n_agents, dtype=bool)
        self.removed = np.zeros(n_agents, dtype=bool)
        self.hold = np.zeros((n_agents, 3))  # where each lost agent stays, m
        #: per agent, the time it has been Passive since the last step some agent that is
        #: not lost was Active (s): the stuck alarm
        self.passive_since_active = np.zeros(n_agents)
        #: copies the blackouts kept from their receivers, plus messages of dark senders
        #: never sent; copies the message faults duplicated
        self.blacked_out = 0
        self.duplicated = 0

    def _of(self, kind: type, time: float) -> list[tuple[_Fault, Mask]]:
        return [
            (c, m) for c, m in zip(self.configs, self.masks, strict=True)
            if isinstance(c, kind) and c.active(time)
        ]  # fmt: skip

    # -- the phases -------------------------------------------------------------------------
    def update(self, time: float, positions: NDArray[np.float64]) -> None:
        """Start the losses due at ``time`` s; ``positions`` (N, 3) m the true ones now."""
        for cfg, mask in self._of(AgentLoss, time):
            new = mask & ~self.lost
            self.hold[new] = positions[new]
            self.lost |= new
            if cfg.mode == "remove":  # type: ignore[attr-defined]
                self.removed |= new

    def observe(self, obs: Observations) -> Observations:
        """``obs`` without what the lost, blind or removed cannot see or be seen as."""
        t = obs.time
        blind_nb = self.lost.copy()
        blind_int = self.lost.copy()
        noisy = []
        for cfg, mask in self._of(SensorFailure, t):
            if cfg.effect == "noisy":  # type: ignore[attr-defined]
                noisy.append((cfg, mask))
                continue
            if cfg.what in ("neighbors", "both"):  # type: ignore[attr-defined]
                blind_nb |= mask
            if cfg.what in ("interferers", "both"):  # type: ignore[attr-defined]
                blind_int |= mask
        keep_nb = ~blind_nb[obs.neighbor_owner] & ~self.removed[obs.neighbor_id]
        keep_int = ~blind_int[obs.interferer_owner]
        if not (keep_nb.all() and keep_int.all()):
            obs = self._kept(obs, keep_nb, keep_int)
        for cfg, mask in noisy:
            obs = self._noisy(obs, cfg, mask)
        return obs

    def _noisy(self, obs: Observations, cfg: SensorFailure, mask: Mask) -> Observations:
        """``obs`` with the extra error of a noisy sensor failure on the rows of the agents in
        ``mask`` (neighbour rows first, then interferer rows, in row order)."""
        nb, it = obs.neighbor_rel, obs.interferer_rel
        if cfg.what in ("neighbors", "both"):
            nb = self._jitter(nb, mask[obs.neighbor_owner], cfg.sigma)
        if cfg.what in ("interferers", "both"):
            it = self._jitter(it, mask[obs.interferer_owner], cfg.sigma)
        return dataclasses.replace(obs, neighbor_rel=nb, interferer_rel=it)

    def _jitter(self, rel: NDArray[np.float64], rows: Mask, sigma: float) -> NDArray[np.float64]:
        k = int(np.count_nonzero(rows))
        if k == 0:
            return rel
        err = sigma * self.rng.standard_normal((k, 3))
        if self.planar:
            err[:, 2] = 0.0
        out = np.array(rel, dtype=float, copy=True)
        out[rows] += err
        return out

    @staticmethod
    def _kept(obs: Observations, keep_nb: Mask, keep_int: Mask) -> Observations:
        return Observations(
            time=obs.time,
            n_agents=obs.n_agents,
            neighbor_owner=obs.neighbor_owner[keep_nb],
            neighbor_id=obs.neighbor_id[keep_nb],
            neighbor_rel=obs.neighbor_rel[keep_nb],
            interferer_owner=obs.interferer_owner[keep_int],
            interferer_id=obs.interferer_id[keep_int],
            interferer_rel=obs.interferer_rel[keep_int],
            neighbor_vel=None if obs.neighbor_vel is None else obs.neighbor_vel[keep_nb],
            neighbor_signal=None if obs.neighbor_signal is None else obs.neighbor_signal[keep_nb],
            gnss=obs.gnss,
            obstacle_owner=obs.obstacle_owner,
            obstacle_rel=obs.obstacle_rel,
        )

    def _dark(self, time: float, positions: NDArray[np.float64]) -> Mask:
        """The agents whose radio is off at ``time`` s: lost or blacked out, (N,) bool."""
        dark = self.lost.copy()
        for cfg, mask in self._of(RadioBlackout, time):
            region = cfg.region  # type: ignore[attr-defined]
            if region is None:
                dark |= mask
            else:
                d = np.linalg.norm(positions - np.asarray(region.center), axis=1)
                dark |= d < region.radius
        return dark

    def deliver(self, time: float, positions: NDArray[np.float64], inbox: Inbox) -> Inbox:
        """``inbox`` without the deliveries to dark agents, with the duplicated and reordered
        copies of the message faults (drawn in row order, fault by fault)."""
        dark = self._dark(time, positions)
        rows = np.flatnonzero(~dark[inbox.receivers()]) if len(inbox) else np.zeros(0, np.int64)
        changed = len(rows) != len(inbox)
        self.blacked_out += len(inbox) - len(rows)
        for cfg, mask in self._of(MessageFaults, time):
            if len(rows) == 0:
                break
            recv = inbox.receivers()[rows]
            hit = mask[recv]
            if cfg.duplicate > 0:  # type: ignore[attr-defined]
                dup = hit & (self.rng.random(len(rows)) < cfg.duplicate)  # type: ignore[attr-defined]
                self.duplicated += int(np.count_nonzero(dup))
                rows = np.repeat(rows, 1 + dup.astype(np.int64))
                recv = inbox.receivers()[rows]
                hit = mask[recv]
                changed = True
            if cfg.reorder > 0:  # type: ignore[attr-defined]
                last = hit & (self.rng.random(len(rows)) < cfg.reorder)  # type: ignore[attr-defined]
                # stable sort by (receiver, moved last): a moved row goes behind the others
                order = np.lexsort((last, recv))
                rows = rows[order]
                changed = True
        return _inbox_rows(inbox, rows) if changed else inbox

    def decide(self, time: float, positions: NDArray[np.float64], decision: Decision) -> Decision:
        """``decision`` with the lost agents holding still, Normal, silent; without the
        messages of dark senders; with the clock faults' timestamps."""
        dark = self._dark(time, positions)
        msgs = decision.messages
        if len(msgs) and dark.any():
            msgs = msgs.take(np.flatnonzero(~dark[msgs.sender]))
            self.blacked_out += len(decision.messages) - len(msgs)
        clocks = self._of(ClockFault, time)
        if clocks and len(msgs):
            ts = msgs.timestamp.copy()
            own = msgs.sender == msgs.origin
            for cfg, mask in clocks:
                rows = own & mask[msgs.sender]
                ts[rows] = ts[rows] + cfg.offset + cfg.drift * ts[rows]  # type: ignore[attr-defined]
            msgs = MessageBatch(msgs.sender, msgs.origin, ts, msgs.present, msgs.info)
        if not self.lost.any() and msgs is decision.messages:
            return decision
        refs, modes, signals = decision.desired_positions, decision.modes, decision.signals
        if self.lost.any():
            refs = refs.copy()
            refs[self.lost] = self.hold[self.lost]
            modes = np.array(modes, dtype=np.int8)
            modes[self.lost] = Mode.NORMAL
            signals = decision.displayed_signals().copy()
            signals[self.lost] = 0
        return Decision(refs, modes, msgs, decision.events, decision.forces, signals)

    # -- metrics ----------------------------------------------------------------------------
    def record(self, modes: NDArray[np.int8], dt: float) -> None:
        """Count the stuck alarm after a step's ``modes`` (N,) held for ``dt`` s."""
        if np.any((modes == _ACTIVE) & ~self.lost):
            self.passive_since_active[:] = 0.0
        else:
            self.passive_since_active += np.where(modes == _PASSIVE, dt, 0.0)

    def summary(self) -> dict[str, float | int]:
        """``agents_lost``; ``stuck_alarm_s``: the longest time an agent stayed Passive
        after the last agent that was not lost left Active (s), at the run's end;
        ``messages_blacked_out``: copies a blackout (or a loss) kept from their receivers plus
        messages of dark senders never sent; ``messages_duplicated``: the extra copies the
        message faults delivered."""
        return {
            "agents_lost": int(self.lost.sum()),
            "stuck_alarm_s": float(self.passive_since_active.max(initial=0.0)),
            "messages_blacked_out": self.blacked_out,
            "messages_duplicated": self.duplicated,
        }
