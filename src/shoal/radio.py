"""Message passing between agents: range-limited, delayed, lossy, optionally bandwidth-limited.

A message broadcast by agent ``s`` at control step ``k`` reaches every agent within ``range``
of ``s`` (true positions at sending time) at step ``k + L``, where ``L = ceil(latency /
control_period)`` and at least 1: each hop costs at least one delivery, as in the paper's "one
message per simulation step". Each copy is dropped independently with ``drop_probability``.

``bandwidth_bps`` models the paper's implicit optical channel (open point 8: changing the
UVDAR blink frequency, 0.5 bps): each sender transmits one message at a time, a message of
``B`` bits occupies its channel for ``B / bandwidth`` seconds, later messages queue behind it,
and a message is delivered at the first control step at which its transmission has ended,
and never before the latency. ``B`` is :meth:`RadioConfig.bits_per_message`: the origin id
and, unless the channel identifies senders itself (``sender_implicit``, true of UVDAR,
whose blink code is the id), the sender id, each ``ceil(log2 N)`` bits; the timestamp,
``timestamp_bits`` (default 16: a counter of control steps modulo 2^16); and one bit for
*present*.

Delivery order within a step is deterministic: by sending step, sender, then send order.

:class:`Radio` (the reference engine's) keeps one heap entry per copy in flight;
:class:`ArrayRadio` (the batch engine's) implements the same channel over arrays
and gives the same deliveries, order and random draws. Both take the messages to send as a
:class:`~shoal.boundary.MessageBatch` and deliver an :class:`~shoal.boundary.Inbox`.
"""

from __future__ import annotations

import heapq
import math
from abc import ABC, abstractmethod
from collections import defaultdict
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from shoal.boundary import Inbox, Message, MessageBatch, row_starts
from shoal.config import MAX_DISTANCE, MAX_LATENCY, ConfigModel
from shoal.jit import jit
from shoal.neighbors import KDTreeSearch, NeighborSearch

__all__ = ["ArrayRadio", "Radio", "RadioConfig"]


class RadioConfig(ConfigModel):
    """The channel's settings (module docstring); non-finite numbers and booleans for numbers
    are rejected."""

    range: float | None = Field(
        None,
        gt=0,
        le=MAX_DISTANCE,
        description="communication range [m]; None: the neighbour radius r_B; at most 1000 m",
    )
    latency: float = Field(
        0.1,
        ge=0,
        le=MAX_LATENCY,
        description="delivery delay [s], rounded up to >= 1 control step; at most 60 s (an "
        "older message is a lost one: use drop_probability)",
    )
    drop_probability: float = Field(0.0, ge=0, lt=1, description="loss per delivered copy")
    bandwidth_bps: float | None = Field(
        None,
        ge=1e-3,
        le=1e12,
        description="per-sender channel bandwidth [bit/s]; None: unlimited; 1e-3 (one bit "
        "per 17 min) to 1e12 (beyond it the channel is unlimited)",
    )
    timestamp_bits: int = Field(16, ge=1, le=64, description="bits of the timestamp field")
    sender_implicit: bool = Field(
        True, description="the channel identifies the sender (UVDAR blink code): no sender id"
    )

    def bits_per_message(self, n_agents: int) -> int:
        """Encoded size of one message in bits (see the module docstring)."""
        id_bits = max(1, math.ceil(math.log2(max(n_agents, 2))))
        return id_bits * (1 if self.sender_implicit else 2) + self.timestamp_bits + 1


class _Channel(ABC):
    """What both radio implementations share: the channel's settings and counters."""

    def __init__(
        self,
        config: RadioConfig,
        n_agents: int,
        neighbor_radius: float,
        control_period: float,
        rng: np.random.Generator,
        search: NeighborSearch | None = None,
    ) -> None:
        self.config = config
        self.n_agents = n_agents
        self.range = config.range or neighbor_radius
        self.control_period = control_period
        self.delay = max(1, math.ceil(config.latency / control_period - 1e-9))
        self.rng = rng
        self.search = search or KDTreeSearch()
        self.bits = config.bits_per_message(n_agents)
        self._busy_until = np.zeros(n_agents)
        self.sent = 0
        self.delivered = 0
        self.dropped = 0
        self._init_queue()

    @abstractmethod
    def _init_queue(self) -> None:
        """Create the structure that holds the copies in flight (each implementation its own)."""


class Radio(_Channel):
    """All agents' transceivers. ``send`` at a step, ``deliver`` at each later step."""

    def _init_queue(self) -> None:
        # heap of (delivery_step, seq, receiver, message)
        self._queue: list[tuple[int, int, int, Message]] = []
        self._seq = 0

    def send(
        self, step: int, positions: np.ndarray, messages: MessageBatch | Sequence[Message]
    ) -> None:
        """Broadcast ``messages`` (each from its ``sender``) at control step ``step``."""
        if not len(messages):
            return
        if isinstance(messages, MessageBatch):
            messages = messages.to_messages()
        i, j = self.search.pairs(positions, self.range)
        starts = np.searchsorted(i, np.arange(self.n_agents + 1))
        now = step * self.control_period
        for msg in messages:
            self.sent += 1
            arrive = step + self.delay
            if self.config.bandwidth_bps is not None:
                s = msg.sender
                begin = max(now, self._busy_until[s])
                end = begin + self.bits / self.config.bandwidth_bps
                self._busy_until[s] = end
                arrive = max(arrive, math.ceil(end / self.control_period - 1e-9))
            receivers = j[starts[msg.sender] : starts[msg.sender + 1]]
            if self.config.drop_probability > 0 and len(receivers):
                lost = self.rng.random(len(receivers)) < self.config.drop_probability
                self.dropped += int(lost.sum())
                receivers = receivers[~lost]
            for r in receivers:
                heapq.heappush(self._queue, (arrive, self._seq, int(r), msg))
                self._seq += 1

    def deliver(self, step: int) -> Inbox:
        """Messages arriving at ``step``, grouped by receiver, in deterministic order."""
        inbox: dict[int, list[Message]] = defaultdict(list)
        while self._queue and self._queue[0][0] <= step:
            _, _, r, msg = heapq.heappop(self._queue)
            inbox[r].append(msg)
            self.delivered += 1
        return Inbox.from_dict(self.n_agents, inbox)

    @property
    def in_flight(self) -> int:
        return len(self._queue)


# -- the batch engine's radio: the same channel, messages as arrays -------------------------------


@jit
def _bandwidth_arrivals(busy, sender, now, duration, period, earliest):
    out = np.empty(sender.size, dtype=np.int64)
    for k in range(sender.size):
        s = sender[k]
        begin = max(now, busy[s])
        end = begin + duration
        busy[s] = end
        out[k] = max(earliest, math.ceil(end / period - 1e-9))
    return out


@jit
def _copies(sender, i, j, n_agents):
    """One copy per (message, neighbour of its sender): receiver and message index of each,
    from the pairs (i, j) sorted by i."""
    starts = row_starts(i, n_agents)
    m = sender.size
    offs = np.zeros(m + 1, dtype=np.int64)
    for k in range(m):
        s = sender[k]
        offs[k + 1] = offs[k] + starts[s + 1] - starts[s]
    recv = np.empty(offs[m], dtype=np.int64)
    msg = np.empty(offs[m], dtype=np.int64)
    for k in range(m):
        s = sender[k]
        w = offs[k]
        for e in range(starts[s], starts[s + 1]):
            recv[w] = j[e]
            msg[w] = k
            w += 1
    return recv, msg


@jit
def _group_by_receiver(recv, n_agents, idx, sender, origin, timestamp, present):
    """Stable counting sort of copies by receiver: start (N+1) and the sorted fields of each
    copy's message (copy k carries message ``idx[k]`` of the field arrays)."""
    start = np.zeros(n_agents + 1, dtype=np.int64)
    for k in range(recv.size):
        start[recv[k] + 1] += 1
    for r in range(n_agents):
        start[r + 1] += start[r]
    fill = start[:-1].copy()
    order = np.empty(recv.size, dtype=np.int64)
    for k in range(recv.size):
        order[fill[recv[k]]] = k
        fill[recv[k]] += 1
    s2 = np.empty(recv.size, dtype=np.int64)
    o2 = np.empty(recv.size, dtype=np.int64)
    t2 = np.empty(recv.size)
    p2 = np.empty(recv.size, dtype=np.bool_)
    for k in range(recv.size):
        q = idx[order[k]]
        s2[k], o2[k], t2[k], p2[k] = sender[q], origin[q], timestamp[q], present[q]
    return start, (s2, o2, t2, p2)


class ArrayRadio(_Channel):
    """:class:`Radio`'s channel for the batch engine: same rules, same random draws, arrays.

    Sending, dropping, bandwidth queueing, delivery step and delivery order are those of
    :class:`Radio` (the module docstring); copies in flight are kept as integer arrays (one
    receiver and one message index per copy) in one chunk per sending step, never as Python
    objects per message. The drop draws are taken in one call per step over the copies in send
    order, which is the stream :class:`Radio` draws message by message.
    """

    def _init_queue(self) -> None:
        # chunks in send order: (arrive per message, messages, receiver per copy, msg per copy)
        self._chunks: list[tuple[NDArray[np.int64], MessageBatch, NDArray, NDArray]] = []
        # load the delivery kernel now, not at the first delivery mid-run (zero copies)
        none = np.zeros(0, dtype=np.int64)
        _group_by_receiver(none, self.n_agents, none, none, none, np.zeros(0), np.zeros(0, bool))

    def send(
        self, step: int, positions: np.ndarray, messages: MessageBatch | Sequence[Message]
    ) -> None:
        """Broadcast ``messages`` (each from its ``sender``) at control step ``step``."""
        m = len(messages)
        if m == 0:
            return
        if not isinstance(messages, MessageBatch):
            messages = MessageBatch.from_messages(messages)
        i, j = self.search.pairs(positions, self.range)
        self.sent += m
        sender = np.ascontiguousarray(messages.sender, dtype=np.int64)
        if self.config.bandwidth_bps is not None:
            arrive = _bandwidth_arrivals(
                self._busy_until,
                sender,
                step * self.control_period,
                self.bits / self.config.bandwidth_bps,
                self.control_period,
                step + self.delay,
            )
        else:
            arrive = np.full(m, step + self.delay, dtype=np.int64)
        recv, msg = _copies(sender, i, j, self.n_agents)
        if self.config.drop_probability > 0 and len(recv):
            lost = self.rng.random(len(recv)) < self.config.drop_probability
            self.dropped += int(lost.sum())
            recv, msg = recv[~lost], msg[~lost]
        if len(recv):
            self._chunks.append((arrive, messages, recv, msg))

    def deliver(self, step: int) -> Inbox:
        """Messages arriving at ``step``, grouped by receiver, in :class:`Radio`'s order."""
        parts: list[tuple[NDArray, NDArray, MessageBatch, NDArray]] = []
        kept = []
        for chunk in self._chunks:
            arrive, msgs, recv, msg = chunk
            if arrive.min() > step:  # nothing of this chunk yet
                kept.append(chunk)
            elif arrive.max() <= step:  # all of it
                parts.append((arrive, recv, msgs, msg))
            else:
                due = (arrive <= step)[msg]
                parts.append((arrive, recv[due], msgs, msg[due]))
                kept.append((arrive, msgs, recv[~due], msg[~due]))
        self._chunks = kept
        if not parts:
            return Inbox.empty(self.n_agents)
        names = ("sender", "origin", "timestamp", "present")
        if len(parts) == 1 and self.config.bandwidth_bps is None:
            # one sending step, one arrival time: the copies are already in the heap's order
            _, recv, msgs, idx = parts[0]
            fields = [getattr(msgs, name) for name in names]
        else:
            # the heap's (arrive, seq) order: seq is the order of the concatenation
            arrive = np.concatenate([p[0][p[3]] for p in parts])
            by_time = np.argsort(arrive, kind="stable")
            recv = np.concatenate([p[1] for p in parts])[by_time]
            fields = [
                np.concatenate([getattr(p[2], name)[p[3]] for p in parts])[by_time]
                for name in names
            ]
            idx = np.arange(len(recv))
        start, fields = _group_by_receiver(recv, self.n_agents, idx, *fields)
        self.delivered += len(recv)
        return Inbox(start, MessageBatch(*fields))

    @property
    def in_flight(self) -> int:
        return sum(len(c[2]) for c in self._chunks)
