"""The decide phase: how the simulator runs the onboard software of all N agents.

Two engines, one interface (:class:`Onboard`): ``decide(positions, velocities, observations,
inbox) -> Decision``, the types of :mod:`shoal.boundary`:

* :class:`BatchOnboard` (``engine: batch``, the default):
:class:`shoal.onboard.batch.BatchController`,
  every agent's controller in one compiled step;
* :class:`PerAgentOnboard` (``engine: reference``): one controller object per agent, stepped
  one after the other. By default these are :class:`shoal.onboard.controller.SwarmController` s (the
  specification); any object with the same ``step`` is accepted (a user controller: see
  :mod:`shoal.onboard.controller_template`).

An engine only hands each controller its own odometry, perception and inbox: the world's
ground truth stays on the simulator's side. This module is glue, not a controller.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from shoal.boundary import (
    EVENT_KINDS,
    Decision,
    Inbox,
    Message,
    MessageBatch,
    Mode,
    Observations,
    Odometry,
    Perception,
    ProtocolEvent,
    ProtocolEvents,
    Signal,
)
from shoal.inputs import flat
from shoal.onboard.batch import BatchController
from shoal.onboard.controller import ControllerConfig, SwarmController
from shoal.onboard.params import ParamsError, SwarmParams

__all__ = ["AgentController", "BatchOnboard", "ControllerFactory", "Onboard", "PerAgentOnboard"]

Array = NDArray[np.float64]


class AgentController(Protocol):
    """What :class:`PerAgentOnboard` needs of one agent's controller: the ``step`` of
    :class:`shoal.onboard.controller.SwarmController`. Its output needs ``desired_position`` (3,) m,
    ``mode`` (a :class:`~shoal.boundary.Mode`) and ``messages`` (a sequence of
    :class:`~shoal.boundary.Message`); ``events`` (``(kind, origin, timestamp)``
    :class:`~shoal.boundary.ProtocolEvent` s), ``force`` (3,) and ``signal`` (the
    :class:`~shoal.boundary.Signal` it displays on the implicit channel; default: alarm
    when its mode is Active or Passive) are optional."""

    def step(self, odometry: Odometry, perception: Perception, inbox: list[Message]) -> Any: ...


#: Builds agent ``agent_id``'s controller: ``factory(agent_id, params, config)``.
ControllerFactory = Callable[[int, SwarmParams, ControllerConfig], AgentController]


class Onboard(ABC):
    """The onboard software of N agents, as the simulator's decide phase calls it."""

    n: int

    def protocol_counts(self, rows: slice | None = None) -> dict[str, int]:
        """Messages the agents' protocols dropped as implausible (``rejected``) and records
        they evicted to stay bounded (``evicted``), summed over the agents (of ``rows``)."""
        return {"rejected": 0, "evicted": 0}

    @abstractmethod
    def decide(
        self, positions: Array, velocities: Array, obs: Observations, inbox: Inbox
    ) -> Decision:
        """Every agent's step: odometry (``positions`` m, ``velocities`` m/s, (N, 3), the
        agents' own), what each senses (``obs``) and received (``inbox``)."""


class BatchOnboard(Onboard):
    """All agents in one :class:`~shoal.onboard.batch.BatchController`."""

    def __init__(
        self,
        n: int,
        params: SwarmParams,
        config: ControllerConfig,
        events: bool = True,
        rows: Sequence[tuple[int, int, SwarmParams]] | None = None,
    ) -> None:
        self.n = n
        self.controller = BatchController(n, params, config, events=events, rows=rows)

    def decide(
        self, positions: Array, velocities: Array, obs: Observations, inbox: Inbox
    ) -> Decision:
        return self.controller.step(positions, velocities, obs, inbox)

    def protocol_counts(self, rows: slice | None = None) -> dict[str, int]:
        st = self.controller.protocol.state
        rows = slice(None) if rows is None else rows
        return {"rejected": int(st.rejected[rows].sum()), "evicted": int(st.evicted[rows].sum())}


class PerAgentOnboard(Onboard):
    """One controller per agent, stepped in agent order; ``factory`` builds them (default:
    :class:`~shoal.onboard.controller.SwarmController`). ``where`` (``"replica 2 (seed 7)"``)
    opens the error a bad output raises, naming the simulation the agents belong to."""

    def __init__(
        self,
        n: int,
        params: SwarmParams,
        config: ControllerConfig,
        factory: ControllerFactory | None = None,
        where: str = "",
    ) -> None:
        self.n = n
        self.factory = factory
        self.where = f"{where}: " if where else ""
        if factory is None:  # the specification, told the swarm size as the batch engine is
            self.controllers: list[AgentController] = [
                SwarmController(k, params, config, n_agents=n) for k in range(n)
            ]
        else:
            self.controllers = [factory(k, params, config) for k in range(n)]

    def protocol_counts(self, rows: slice | None = None) -> dict[str, int]:
        protocols = [getattr(c, "protocol", None) for c in self.controllers[rows or slice(None)]]
        return {
            key: sum(int(getattr(p, key, 0)) for p in protocols if p is not None)
            for key in ("rejected", "evicted")
        }

    def decide(
        self, positions: Array, velocities: Array, obs: Observations, inbox: Inbox
    ) -> Decision:
        n = self.n
        refs = np.empty((n, 3))
        modes = np.empty(n, dtype=np.int8)
        total = np.full((n, 3), np.nan)
        outgoing: list[Message] = []
        events: list = []
        signals: list[Any] = []
        boxes = inbox.as_dict()
        for j, (ctrl, perception) in enumerate(
            zip(self.controllers, obs.perceptions(), strict=True)
        ):
            out = ctrl.step(Odometry(positions[j], velocities[j]), perception, boxes.get(j, []))
            refs[j] = _desired(out, j, self.where)
            modes[j] = _mode(out, j, self.where)
            force = getattr(out, "force", None)
            if force is not None:
                total[j] = _force(force, j, self.where)
            messages = getattr(out, "messages", None)  # required
            outgoing.extend(_items(messages, "messages", _MESSAGES, j, self.where))
            found = getattr(out, "events", ())  # optional
            events.extend((j, e) for e in _items(found, "events", _EVENTS, j, self.where))
            signals.append(getattr(out, "signal", None))
        shown = None
        if any(s is not None for s in signals):  # a controller that signals its own way
            shown = (modes != Mode.NORMAL).astype(np.int8)
            for j, s in enumerate(signals):
                if s is not None:
                    shown[j] = _signal(s, j, self.where)
        return Decision(
            refs, modes, MessageBatch.from_messages(outgoing), ProtocolEvents.from_events(events),
            total, shown,
        )  # fmt: skip


def _bad(where: str, agent: int, what: str) -> ParamsError:
    """The error of a controller output that the simulator cannot use, naming the agent."""
    return ParamsError(f"{where}the controller of agent {agent} returned {what}")


def _floats(value: Any) -> Array | None:
    """``value`` as a float array, or None where it is not numbers."""
    try:
        return np.asarray(value, dtype=float)
    except (ValueError, TypeError):
        return None


def _desired(out: Any, agent: int, where: str = "") -> Array:
    if not hasattr(out, "desired_position"):
        raise _bad(
            where, agent, f"{flat(repr(out), 80)}: expected an output with desired_position, "
            "mode and messages",
        )  # fmt: skip
    value = out.desired_position
    ref = _floats(value)
    if ref is None or ref.shape != (3,) or not np.all(np.isfinite(ref)):
        shown = repr(ref) if ref is not None else flat(repr(value), 80)
        raise _bad(where, agent, f"desired_position {shown}: expected 3 finite numbers (m)")
    return ref


def _force(value: Any, agent: int, where: str) -> Array:
    force = _floats(value)
    if force is None or force.shape != (3,):
        raise _bad(where, agent, f"force {flat(repr(value), 80)}: expected 3 numbers (m/s^2)")
    return force


#: What each item of a controller output's ``messages`` and ``events`` must be: the test and
#: the name the refusal gives.
_MESSAGES: tuple[Callable[[Any], bool], str] = (lambda x: isinstance(x, Message), "Message")
_EVENTS: tuple[Callable[[Any], bool], str] = (
    lambda x: isinstance(x, ProtocolEvent) and x.kind in EVENT_KINDS,
    "ProtocolEvent",
)


def _items(
    value: Any, name: str, expected: tuple[Callable[[Any], bool], str], agent: int, where: str
) -> list:
    """A controller output's ``messages`` or ``events`` (``value``) as a list, each item
    passing the test of ``expected`` (a ``Message``; a ``ProtocolEvent`` of a known kind)."""
    ok, kind = expected
    try:
        items = list(value)
    except TypeError:
        items = None
    if items is None or not all(ok(x) for x in items):
        raise _bad(where, agent, f"{name} {flat(repr(value), 80)}: expected a sequence of {kind}")
    return items


def _signal(value: Any, agent: int, where: str = "") -> int:
    try:
        return int(Signal(int(value)))
    except (ValueError, TypeError):
        what = f"signal {flat(repr(value), 80)}: expected a Signal (0 normal, 1 alarm)"
        raise _bad(where, agent, what) from None


def _mode(out: Any, agent: int, where: str = "") -> int:
    mode = getattr(out, "mode", None)
    try:
        return int(Mode(mode))
    except (ValueError, TypeError):
        what = f"mode {flat(repr(mode), 80)}: expected a Mode (0 Normal, 1 Active, 2 Passive)"
        raise _bad(where, agent, what) from None
