"""The types that cross the boundary between the world and the onboard software.

Everything an onboard controller receives or produces is one of these, and nothing else:

=====================  ============================================================  =========
type                   what                                                          direction
=====================  ============================================================  =========
:class:`Odometry`      own position (3,) m and velocity (3,) m/s                     in
:class:`Perception`    one agent's sensing at one step (neighbours, interferers)     in
:class:`Observations`  every agent's perception at one step, flat arrays by observer in
:class:`Message`       one broadcast (sender, origin, timestamp, present)            in / out
:class:`MessageBatch`  messages as columns (the array form of a list of Message)     in / out
:class:`Inbox`         the messages delivered at one step, grouped by receiver       in
:class:`Mode`          Normal / Active / Passive                                     out
:class:`Signal`        what an agent displays on the implicit channel (normal, alarm) in / out
:class:`ProtocolEvent` something the protocol did (for the event log)                out
:class:`ProtocolEvents` the events of one step as columns                            out
:class:`Decision`      every agent's output at one step                              out
=====================  ============================================================  =========

The world side (:mod:`shoal.world.sensors`, :mod:`shoal.world.radio`, :mod:`shoal.world.vehicles`,
:mod:`shoal.world.interferers`, :mod:`shoal.sim.simulate`) builds the inputs from the true state and
consumes the outputs; the onboard side (:mod:`shoal.onboard.controller`,
:mod:`shoal.onboard.protocol`,
:mod:`shoal.onboard.estimation`, :mod:`shoal.onboard.forces`, :mod:`shoal.onboard.batch`) imports
only this module and its own, never a world module. Flat arrays "sorted by owner" (observations by
observer, inbox rows by receiver) are read through offsets: :func:`row_starts`.

This module holds data only: no physics, no protocol logic.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from shoal.jit import jit

__all__ = [
    "EVENT_KINDS",
    "ID_DTYPES",
    "Decision",
    "Inbox",
    "Message",
    "MessageBatch",
    "Mode",
    "Observations",
    "Odometry",
    "Perception",
    "ProtocolEvent",
    "ProtocolEvents",
    "Signal",
    "direct_init",
    "id_array",
    "row_starts",
    "row_starts_into",
]

Vec = NDArray[np.float64]
_C = TypeVar("_C", bound=type)


def direct_init(cls: _C) -> _C:
    """Give a frozen dataclass an ``__init__`` that writes its fields straight into the
    instance's ``__dict__``: the same signature, defaults and result as the generated one,
    without its ``object.__setattr__`` per field (about 0.5 us a field; the simulator builds
    several of these records every control step). For a class with no ``__slots__``, no
    ``__post_init__``, no ``default_factory`` and no init-only field; it stays frozen."""
    fields = dataclasses.fields(cls)
    if (
        "__slots__" in cls.__dict__ or hasattr(cls, "__post_init__")
        or any(f.default_factory is not dataclasses.MISSING or not f.init for f in fields)
        or len(fields) != len(getattr(cls, "__dataclass_fields__", ()))
    ):  # fmt: skip
        raise TypeError(f"direct_init: {cls.__name__} is not a plain frozen dataclass")
    names = [f.name for f in fields]
    defaults = {f"_d_{f.name}": f.default for f in fields if f.default is not dataclasses.MISSING}
    params = ", ".join(n if f"_d_{n}" not in defaults else f"{n}=_d_{n}" for n in names)
    body = "".join(f"    d[{n!r}] = {n}\n" for n in names)
    namespace: dict[str, Any] = dict(defaults)
    exec(f"def __init__(self, {params}):\n    d = self.__dict__\n{body}", namespace)
    init = namespace["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__module__ = cls.__module__
    init.__doc__ = cls.__init__.__doc__
    cls.__init__ = init  # type: ignore[misc]
    return cls


class Mode(IntEnum):
    """Evasive mode of one agent."""

    NORMAL = 0
    ACTIVE = 1
    PASSIVE = 2


# as plain ints for comparisons with arrays (numpy compares an IntEnum member several times
# slower than an int)
_NORMAL = int(Mode.NORMAL)


class Signal(IntEnum):
    """What an agent displays on the implicit channel (the UVDAR markers' blink frequency):
    ``ALARM`` while Active or Passive, ``NORMAL`` otherwise (for the paper's controller)."""

    NORMAL = 0
    ALARM = 1


#: Protocol event kinds; :class:`ProtocolEvents` stores the index into this tuple.
EVENT_KINDS = ("stored", "refreshed", "cleared", "discarded", "expired", "resent_clear")


@jit
def row_starts(owner, n):
    """Offsets ``(n + 1,)`` of each owner's rows in ``owner`` ((P,) ints in [0, n), sorted):
    owner ``a`` has rows ``starts[a]:starts[a + 1]``."""
    starts = np.empty(n + 1, dtype=np.int64)
    row_starts_into(owner, starts)
    return starts


@jit
def row_starts_into(owner, starts):
    """:func:`row_starts` into ``starts`` ``(n + 1,)`` int64 (a buffer kept from one step to
    the next)."""
    n = starts.size - 1
    starts[:] = 0
    # counted run by run (a run: consecutive rows of one owner, all of an owner's rows when
    # sorted), not row by row: one add a run, not a chain of adds to one counter
    last, run = -1, 0
    for k in range(owner.shape[0]):
        a = owner[k]
        if a == last:
            run += 1
        else:
            if run:
                starts[last + 1] += run
            last, run = a, 1
    if run:
        starts[last + 1] += run
    for a in range(n):
        starts[a + 1] += starts[a]


#: The integer types of the observations' ids the compiled kernels take as they are (int32
#: from the UVDAR sensor, int64 from the others).
ID_DTYPES = (np.dtype(np.int32), np.dtype(np.int64))


def id_array(ids: Any) -> NDArray[np.int32] | NDArray[np.int64]:
    """``ids`` (P,) as the compiled kernels take them: a C-contiguous int32 or int64 array as
    it is (no copy: the observations' ids of the UVDAR sensor are int32), anything else as
    int64."""
    if type(ids) is np.ndarray and ids.dtype in ID_DTYPES and ids.flags.c_contiguous:
        return ids
    return np.ascontiguousarray(ids, dtype=np.int64)


# -- sensing -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Odometry:
    """Own state from onboard odometry: position (3,) m, velocity (3,) m/s."""

    position: Vec
    velocity: Vec


@dataclass(frozen=True)
class Perception:
    """What one agent's sensors report at ``time`` (s).

    ``neighbor_ids`` (n,) ids of identified neighbours (UVDAR blink codes);
    ``neighbor_positions`` (n, 3) relative positions ``p_ji = p_i - p_j`` in m;
    ``interferer_positions`` (m, 3) relative positions of detected interferers in m;
    ``neighbor_velocities`` (n, 3) absolute neighbour velocities in m/s, or ``None`` (the
    default) for the controller to estimate them from the sequence of relative positions;
    ``neighbor_signals`` (n,) int8 the :class:`Signal` each neighbour is recognised to
    display (the implicit channel), or ``None`` (all normal); ``gnss_position`` (3,) m the
    agent's own GNSS-like fix in the common frame, or ``None`` (no fix: nothing is shared).
    ``obstacle_positions`` (k, 3) m the measured closest points of the static obstacles in
    range, relative to the agent (``point - own position``), or ``None`` (no obstacle sensor).
    """

    time: float
    neighbor_ids: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    neighbor_positions: Vec = field(default_factory=lambda: np.zeros((0, 3)))
    interferer_positions: Vec = field(default_factory=lambda: np.zeros((0, 3)))
    neighbor_velocities: Vec | None = None
    neighbor_signals: NDArray[np.int8] | None = None
    gnss_position: Vec | None = None
    obstacle_positions: Vec | None = None


def _empty_i() -> NDArray[np.intp]:
    return np.zeros(0, dtype=np.intp)


@direct_init
@dataclass(frozen=True)
class Observations:
    """What every agent senses at one control step, as flat arrays sorted by observer.

    Neighbour rows: ``neighbor_owner`` (P,) the observer, ``neighbor_id`` (P,) the observed
    agent (integers: int32 from the UVDAR sensor, int64 from the others), ``neighbor_rel``
    (P, 3) m the measured relative position, ``neighbor_vel`` (P, 3) m/s absolute
    velocities or None (estimated onboard), ``neighbor_signal`` (P,) int8 the
    :class:`Signal` the observer recognises the observed agent to display, or None (all
    normal). Interferer rows:
    ``interferer_owner`` (Q,), ``interferer_id`` (Q,), ``interferer_rel`` (Q, 3) m. Row ``k``
    of observer ``j`` is :class:`Perception` row ``k - starts[j]`` of agent ``j``.
    ``gnss`` (N, 3) m: each agent's GNSS-like fix, or None (no fix). Obstacle rows:
    ``obstacle_owner`` (K,) the observer, ``obstacle_rel`` (K, 3) m the measured closest
    point of a static obstacle relative to the observer, both None without an obstacle
    sensor.
    """

    time: float
    n_agents: int
    neighbor_owner: NDArray[np.intp]
    neighbor_id: NDArray[np.intp]
    neighbor_rel: NDArray[np.float64]
    interferer_owner: NDArray[np.intp]
    interferer_id: NDArray[np.intp]
    interferer_rel: NDArray[np.float64]
    neighbor_vel: NDArray[np.float64] | None = None
    neighbor_signal: NDArray[np.int8] | None = None
    gnss: NDArray[np.float64] | None = None
    obstacle_owner: NDArray[np.intp] | None = None
    obstacle_rel: NDArray[np.float64] | None = None

    @classmethod
    def empty(cls, time: float, n_agents: int) -> Observations:
        z = np.zeros((0, 3))
        return cls(time, n_agents, _empty_i(), _empty_i(), z, _empty_i(), _empty_i(), z)

    def perceptions(self) -> list[Perception]:
        """Split into one :class:`Perception` per agent."""
        nb = np.searchsorted(self.neighbor_owner, np.arange(self.n_agents + 1))
        it = np.searchsorted(self.interferer_owner, np.arange(self.n_agents + 1))
        ob = (
            None
            if self.obstacle_owner is None
            else np.searchsorted(self.obstacle_owner, np.arange(self.n_agents + 1))
        )
        out = []
        for j in range(self.n_agents):
            a, b = nb[j], nb[j + 1]
            c, d = it[j], it[j + 1]
            out.append(
                Perception(
                    time=self.time,
                    neighbor_ids=self.neighbor_id[a:b],
                    neighbor_positions=self.neighbor_rel[a:b],
                    interferer_positions=self.interferer_rel[c:d],
                    neighbor_velocities=None
                    if self.neighbor_vel is None
                    else self.neighbor_vel[a:b],
                    neighbor_signals=None
                    if self.neighbor_signal is None
                    else self.neighbor_signal[a:b],
                    gnss_position=None if self.gnss is None else self.gnss[j],
                    obstacle_positions=None
                    if ob is None or self.obstacle_rel is None
                    else self.obstacle_rel[ob[j] : ob[j + 1]],
                )
            )
        return out


# -- messages ------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Message:
    """What one agent broadcasts: the paper's name, timestamp and one bool, plus the origin.

    ``sender`` is the agent that transmits this copy, ``origin`` the agent that detected (or
    stopped detecting) the interferer, ``timestamp`` the origin's time in s when it issued the
    message, ``present`` whether the interferer is there (alarm) or not (clear). ``info``:
    the detected interferer's position (x, y, z) m in the common (GNSS) frame, as the origin
    measured it when it raised the alarm, or None (not shared; a clear never carries one).
    """

    sender: int
    origin: int
    timestamp: float
    present: bool
    info: tuple[float, float, float] | None = None


@direct_init
@dataclass(frozen=True)
class MessageBatch:
    """Messages as columns: the array form of a list of :class:`Message`.

    ``sender``, ``origin`` (M,) agent ids; ``timestamp`` (M,) s; ``present`` (M,) bool;
    ``info`` (M, 3) m the shared interferer positions (NaN rows: none), or None when no row
    carries one. Row order is the send order (the order a list of messages would have).
    """

    sender: NDArray[np.int64]
    origin: NDArray[np.int64]
    timestamp: NDArray[np.float64]
    present: NDArray[np.bool_]
    info: NDArray[np.float64] | None = None

    @classmethod
    def empty(cls) -> MessageBatch:
        i = np.zeros(0, dtype=np.int64)
        return cls(i, i, np.zeros(0), np.zeros(0, dtype=bool))

    @classmethod
    def from_messages(cls, messages: list[Message] | tuple[Message, ...]) -> MessageBatch:
        if not messages:
            return cls.empty()
        info = None
        if any(m.info is not None for m in messages):
            info = np.array(
                [m.info if m.info is not None else (np.nan,) * 3 for m in messages], dtype=float
            )
        return cls(
            np.array([m.sender for m in messages], dtype=np.int64),
            np.array([m.origin for m in messages], dtype=np.int64),
            np.array([m.timestamp for m in messages], dtype=float),
            np.array([m.present for m in messages], dtype=bool),
            info,
        )

    def take(self, rows: NDArray) -> MessageBatch:
        """The rows ``rows`` (indices or a mask), in that order."""
        return MessageBatch(
            self.sender[rows], self.origin[rows], self.timestamp[rows], self.present[rows],
            None if self.info is None else self.info[rows],
        )  # fmt: skip

    def info_of(self, k: int) -> tuple[float, float, float] | None:
        """Row ``k``'s shared position, or None."""
        if self.info is None or np.isnan(self.info[k, 0]):
            return None
        return (float(self.info[k, 0]), float(self.info[k, 1]), float(self.info[k, 2]))

    def __len__(self) -> int:
        return len(self.sender)

    def to_messages(self) -> list[Message]:
        return [
            Message(int(s), int(o), float(t), bool(p), self.info_of(k))
            for k, (s, o, t, p) in enumerate(
                zip(self.sender, self.origin, self.timestamp, self.present, strict=True)
            )
        ]


@direct_init
@dataclass(frozen=True)
class Inbox:
    """Messages delivered at one step, grouped by receiver: receiver ``r`` got rows
    ``start[r]:start[r + 1]`` of ``messages``, in delivery order."""

    start: NDArray[np.int64]
    messages: MessageBatch

    @classmethod
    def empty(cls, n_agents: int) -> Inbox:
        return cls(np.zeros(n_agents + 1, dtype=np.int64), MessageBatch.empty())

    @classmethod
    def from_dict(cls, n_agents: int, inbox: dict[int, list[Message]]) -> Inbox:
        """From receiver -> messages in delivery order (receivers may come in any order)."""
        counts = np.zeros(n_agents + 1, dtype=np.int64)
        for r, msgs in inbox.items():
            counts[r + 1] = len(msgs)
        flat = [m for r in sorted(inbox) for m in inbox[r]]
        return cls(np.cumsum(counts), MessageBatch.from_messages(flat))

    def __len__(self) -> int:
        return len(self.messages)

    def receivers(self) -> NDArray[np.int64]:
        """Receiver of each row, (M,)."""
        return np.repeat(np.arange(len(self.start) - 1), np.diff(self.start))

    def as_dict(self) -> dict[int, list[Message]]:
        """Receiver -> messages in delivery order (receivers with none left out)."""
        msgs = self.messages.to_messages()
        out: dict[int, list[Message]] = {}
        for r in np.flatnonzero(np.diff(self.start)):
            out[int(r)] = msgs[self.start[r] : self.start[r + 1]]
        return out

    def of(self, receiver: int) -> list[Message]:
        """The messages of one receiver, in delivery order."""
        lo, hi = self.start[receiver], self.start[receiver + 1]
        m = self.messages
        return [
            Message(
                int(m.sender[k]), int(m.origin[k]), float(m.timestamp[k]), bool(m.present[k]),
                m.info_of(k),
            )
            for k in range(lo, hi)
        ]  # fmt: skip


# -- decisions -----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ProtocolEvent:
    """Something the protocol did, for the event log: ``kind`` is one of
    :data:`EVENT_KINDS`, ``origin`` the origin it concerns, ``timestamp`` its time (s)."""

    kind: str
    origin: int
    timestamp: float


@direct_init
@dataclass(frozen=True)
class ProtocolEvents:
    """Protocol events of one step as columns: ``agent`` (the deciding agent), ``kind`` (index
    into :data:`EVENT_KINDS`), ``origin``, ``timestamp`` (s); agent by agent, each agent's in
    the order it decided them (expiries in table order)."""

    agent: NDArray[np.int64]
    kind: NDArray[np.int8]
    origin: NDArray[np.int64]
    timestamp: NDArray[np.float64]

    @classmethod
    def empty(cls) -> ProtocolEvents:
        i = np.zeros(0, dtype=np.int64)
        return cls(i, np.zeros(0, dtype=np.int8), i, np.zeros(0))

    @classmethod
    def from_events(cls, events: list[tuple[int, ProtocolEvent]]) -> ProtocolEvents:
        """From ``(agent, event)`` pairs, in that order."""
        if not events:
            return cls.empty()
        code = {k: c for c, k in enumerate(EVENT_KINDS)}
        return cls(
            np.array([a for a, _ in events], dtype=np.int64),
            np.array([code[e.kind] for _, e in events], dtype=np.int8),
            np.array([e.origin for _, e in events], dtype=np.int64),
            np.array([e.timestamp for _, e in events], dtype=float),
        )

    def __len__(self) -> int:
        return len(self.agent)

    def kinds(self) -> NDArray[np.object_]:
        """The kind names of the rows, (K,) str."""
        return np.asarray(EVENT_KINDS, dtype=object)[self.kind]


@direct_init
@dataclass(frozen=True)
class Decision:
    """What every agent's onboard controller decided at one step.

    ``desired_positions`` (N, 3) m, the references for the position trackers; ``modes`` (N,)
    int8 :class:`Mode` values; ``messages`` to broadcast, agent by agent, each agent's in its
    send order; ``events`` of the protocol; ``forces`` (N, 3) the total force F_T of each agent
    (dimensionless, m s^-2 per unit of ``k_pa``); ``signals`` (N,) int8 the :class:`Signal`
    each agent displays from now on, or None: alarm where the mode is Active or Passive (the
    paper's controller; a user's controller may signal otherwise, see
    :meth:`displayed_signals`).
    """

    desired_positions: NDArray[np.float64]
    modes: NDArray[np.int8]
    messages: MessageBatch
    events: ProtocolEvents
    forces: NDArray[np.float64]
    signals: NDArray[np.int8] | None = None

    def displayed_signals(self) -> NDArray[np.int8]:
        """The :class:`Signal` each agent displays, (N,) int8: ``signals``, or derived from
        the modes when None."""
        if self.signals is not None:
            return self.signals
        return (np.asarray(self.modes) != _NORMAL).astype(np.int8)
