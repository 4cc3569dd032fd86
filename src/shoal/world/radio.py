"""Message passing between agents: range-limited, delayed, lossy, optionally bandwidth-limited.

A message broadcast by agent ``s`` at control step ``k`` reaches every agent within ``range``
of ``s`` (true positions at sending time) at step ``k + L``, where ``L = ceil(latency /
control_period)`` and at least 1: each hop costs at least one delivery, as in the paper's "one
message per simulation step". Each copy is dropped independently with ``drop_probability``.

``bandwidth_bps`` makes the channel a serial data link of that rate (the paper's implicit
optical channel is not this: it signals modes, :mod:`shoal.onboard.implicit`; a serial link at 0.5
bps is what the same bandwidth gives when messages are serialised): each sender transmits one
message at a time, a message of
``B`` bits occupies its channel for ``B / bandwidth`` seconds, later messages queue behind it,
and a message is delivered at the first control step at which its transmission has ended,
and never before the latency. ``B`` is :meth:`RadioConfig.bits_per_message`: the origin id
and, unless the channel identifies senders itself (``sender_implicit``, true of UVDAR,
whose blink code is the id), the sender id, each ``ceil(log2 N)`` bits; the timestamp,
``timestamp_bits`` (default 16: a counter of control steps modulo 2^16); one bit for
*present*; and ``position_bits`` (48) when the message shares an interferer position
(:mod:`shoal.onboard.sharing`). Copies carry that position (``Message.info``) unchanged; link
signatures do not cover it.

Delivery order within a step is deterministic: by sending step, sender, then send order.

The receiving side drops and counts (``malformed``) every copy whose sender or origin is not an
agent id (0 <= id < N), whose timestamp is not finite, or that claims to come from its receiver
(a radio does not hear itself). With ``signing_key`` set, links are
authenticated in the way MAVLink 2 signs its messages: each sender stamps its messages with a
link time (its clock in 10 us ticks, kept increasing) and a 48-bit signature, the first 6
bytes of SHA-256(key + message + link time); a receiver accepts a copy only if the signature
verifies, its link time is newer than the last it accepted from that sender and not older than
``signing_window`` by the receiver's clock, so forged messages (no key) and replayed ones (an
old link time) are dropped and counted (``rejected``). The stamp
and signature add 96 bits to each message on a bandwidth-limited channel.

:meth:`Radio.inject` broadcasts from a point that is not an agent (a hostile transmitter of
:mod:`shoal.world.hostile`): the copies reach the agents within ``range`` of it and travel as any.

:class:`Radio` (the reference engine's) keeps one heap entry per copy in flight;
:class:`ArrayRadio` (the batch engine's) implements the same channel over arrays
and gives the same deliveries, order and random draws. Both take the messages to send as a
:class:`~shoal.boundary.MessageBatch` and deliver an :class:`~shoal.boundary.Inbox`.
"""

from __future__ import annotations

import hashlib
import heapq
import math
import struct
from abc import ABC, abstractmethod
from collections import defaultdict
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from shoal.boundary import Inbox, Message, MessageBatch, row_starts
from shoal.config import MAX_DISTANCE, MAX_LATENCY, ConfigModel
from shoal.jit import jit
from shoal.world.neighbors import KDTreeSearch, NeighborSearch, cross_pairs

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
    signing_key: str | None = Field(
        None,
        min_length=8,
        max_length=256,
        description="shared secret that authenticates every link (MAVLink 2 style signing); "
        "None: messages are not signed [-]",
    )
    position_bits: int = Field(
        48,
        ge=1,
        le=1024,
        description="bits a shared interferer position adds to a message (3 x 16 bits: cm "
        "over +-327 m) on a bandwidth-limited channel [-]",
    )
    signing_window: float = Field(
        2.0,
        gt=0,
        le=3600,
        description="signed frames older than this are rejected as replays; must exceed the "
        "channel's longest delivery delay [s]",
    )

    def bits_per_message(self, n_agents: int, with_position: bool = False) -> int:
        """Encoded size of one message in bits (see the module docstring); a message that
        shares an interferer position carries ``position_bits`` more."""
        id_bits = max(1, math.ceil(math.log2(max(n_agents, 2))))
        bits = id_bits * (1 if self.sender_implicit else 2) + self.timestamp_bits + 1
        bits += self.position_bits if with_position else 0
        return bits + (SIGNATURE_BITS + LINK_TIME_BITS if self.signing_key else 0)


#: Bits of a message's signature and of its link time (as in MAVLink 2's signing).
SIGNATURE_BITS = LINK_TIME_BITS = 48
#: Link time unit: 10 microseconds, as MAVLink 2's signing timestamp.
LINK_TICKS_PER_S = 100_000


def signature(
    key: bytes, sender: int, link_time: int, origin: int, ts: float, present: bool
) -> int:
    """The 48-bit signature of one message: the first 6 bytes of SHA-256(key + message +
    link time), as MAVLink 2 signs a frame."""
    body = struct.pack("<qqqd?", sender, link_time, origin, ts, present)
    return int.from_bytes(hashlib.sha256(key + body).digest()[:6], "little")


def _stamps(key: bytes | None, claimed_key: bytes | None, counter, msgs: MessageBatch, now: int,
            links=None, sigs=None) -> NDArray[np.int64]:  # fmt: skip
    """Each message's link time if its signature verifies under ``key``, else -1 (never newer
    than anything accepted). Messages are signed with ``claimed_key`` and stamped with the
    sender's clock ``now`` (link ticks), kept increasing per sender by ``counter``, unless
    their ``links`` and ``sigs`` are given (a replay of captured frames)."""
    m = len(msgs)
    out = np.full(m, -1, dtype=np.int64)
    if key is None:
        return out
    for k in range(m):
        s, o = int(msgs.sender[k]), int(msgs.origin[k])
        t, p = float(msgs.timestamp[k]), bool(msgs.present[k])
        if links is None:
            counter[s] = link = max(counter.get(s, 0) + 1, now)
            sig = signature(claimed_key, s, link, o, t, p) if claimed_key else -1
        else:
            link, sig = int(links[k]), int(sigs[k])
        if sig == signature(key, s, link, o, t, p):
            out[k] = link
    return out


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
        self.bits_with_position = config.bits_per_message(n_agents, with_position=True)
        self._busy_until = np.zeros(n_agents)
        self.key = config.signing_key.encode() if config.signing_key else None
        self._link_counter: dict[int, int] = {}  # each sender's last link time
        self._accepted: dict[tuple[int, int], int] = {}  # (receiver, sender) -> last link time
        self.sent = 0
        self.delivered = 0
        self.dropped = 0
        self.injected = 0  #: messages broadcast by non-agents (:meth:`Radio.inject`)
        self.malformed = 0  #: copies dropped at reception: ids out of range, bad timestamps
        self.rejected = 0  #: copies dropped by link authentication: forged or replayed
        #: the genuine frames of the last send: messages, link times, signatures (-1 unsigned)
        self.last_frames: tuple[MessageBatch, NDArray[np.int64], NDArray[np.int64]] | None = None
        self.last_frames_step = -1
        self._forger_counter: dict[int, int] = {}
        self._init_queue()

    def inject(
        self,
        step: int,
        position: NDArray[np.float64],
        positions: np.ndarray,
        messages: MessageBatch,
        key: bytes | None = None,
        frames: tuple[NDArray[np.int64], NDArray[np.int64]] | None = None,
    ) -> None:
        """Broadcast ``messages`` from the point ``position`` (3,) m, not an agent (agents at
        ``positions`` (N, 3) m within range receive them): signed with ``key`` (None:
        unsigned), or carrying captured ``frames`` (link times, signatures)."""
        if not len(messages):
            return
        links, sigs = frames if frames is not None else (None, None)
        stamps = _stamps(
            self.key, key, self._forger_counter, messages, self._ticks(step), links, sigs
        )
        self.injected += len(messages)
        self._enqueue_injected(step, messages, stamps, self._receivers_of(position, positions))

    @abstractmethod
    def _enqueue_injected(self, step: int, messages: MessageBatch, stamps, receivers) -> None:
        """Queue injected messages for ``receivers`` (the same for all of them)."""

    def _ticks(self, step: int) -> int:
        return round(step * self.control_period * LINK_TICKS_PER_S)

    def _sign(self, step: int, messages: MessageBatch) -> NDArray[np.int64]:
        """Stamp this step's genuine messages; keep their frames for whoever overhears them."""
        stamps = _stamps(self.key, self.key, self._link_counter, messages, self._ticks(step))
        sigs = np.full(len(messages), -1, dtype=np.int64)
        if self.key is not None:
            sigs = np.array([
                signature(self.key, int(messages.sender[k]), int(stamps[k]),
                          int(messages.origin[k]), float(messages.timestamp[k]),
                          bool(messages.present[k]))
                for k in range(len(messages))
            ], dtype=np.int64)  # fmt: skip
        self.last_frames = (messages, stamps, sigs)
        return stamps

    def _receivers_of(self, position: NDArray[np.float64], positions: np.ndarray) -> NDArray:
        """The agents within range of a point (3,) m, in id order."""
        agents, _ = cross_pairs(
            np.ascontiguousarray(positions, dtype=np.float64),
            np.asarray(position, dtype=np.float64).reshape(1, 3), self.range,
        )  # fmt: skip
        return agents.astype(np.int64)

    def _accept(self, step: int, receiver: NDArray, msgs: MessageBatch, stamps: NDArray) -> NDArray:
        """Which delivered copies (in delivery order) the receivers keep: well-formed, and,
        with signing, authentic, not older than ``signing_window`` and newer than the last
        from their sender; counts the rest."""
        n = self.n_agents
        ok = (
            (msgs.sender >= 0) & (msgs.sender < n) & (msgs.origin >= 0) & (msgs.origin < n)
            & np.isfinite(msgs.timestamp) & (msgs.sender != receiver)
        )  # fmt: skip
        self.malformed += int(np.count_nonzero(~ok))
        if self.key is None:
            return ok
        last = self._accepted
        oldest = self._ticks(step) - round(self.config.signing_window * LINK_TICKS_PER_S)
        for k in np.flatnonzero(ok):
            link = (int(receiver[k]), int(msgs.sender[k]))
            if stamps[k] > last.get(link, 0) and stamps[k] >= oldest:
                last[link] = int(stamps[k])
            else:
                ok[k] = False
                self.rejected += 1
        return ok

    @abstractmethod
    def _init_queue(self) -> None:
        """Create the structure that holds the copies in flight (each implementation its own)."""


class Radio(_Channel):
    """All agents' transceivers. ``send`` at a step, ``deliver`` at each later step."""

    def _init_queue(self) -> None:
        # heap of (delivery_step, seq, receiver, message, link stamp)
        self._queue: list[tuple[int, int, int, Message, int]] = []
        self._seq = 0

    def send(
        self, step: int, positions: np.ndarray, messages: MessageBatch | Sequence[Message]
    ) -> None:
        """Broadcast ``messages`` (each from its ``sender``) at control step ``step``."""
        if not len(messages):
            return
        batch = (
            messages
            if isinstance(messages, MessageBatch)
            else MessageBatch.from_messages(list(messages))
        )
        stamps = self._sign(step, batch)
        self.last_frames_step = step
        i, j = self.search.pairs(positions, self.range)
        starts = np.searchsorted(i, np.arange(self.n_agents + 1))
        self.sent += len(batch)
        self._enqueue(step, batch, stamps, lambda s: j[starts[s] : starts[s + 1]], True)

    def _enqueue_injected(self, step, messages, stamps, receivers) -> None:
        self._enqueue(step, messages, stamps, lambda s: receivers, False)

    def _enqueue(self, step, batch: MessageBatch, stamps, receivers_of, queued: bool) -> None:
        now = step * self.control_period
        for k, msg in enumerate(batch.to_messages()):
            arrive = step + self.delay
            if queued and self.config.bandwidth_bps is not None:
                s = msg.sender
                begin = max(now, self._busy_until[s])
                bits = self.bits if msg.info is None else self.bits_with_position
                end = begin + bits / self.config.bandwidth_bps
                self._busy_until[s] = end
                arrive = max(arrive, math.ceil(end / self.control_period - 1e-9))
            receivers = receivers_of(msg.sender)
            if self.config.drop_probability > 0 and len(receivers):
                lost = self.rng.random(len(receivers)) < self.config.drop_probability
                self.dropped += int(lost.sum())
                receivers = receivers[~lost]
            for r in receivers:
                heapq.heappush(self._queue, (arrive, self._seq, int(r), msg, int(stamps[k])))
                self._seq += 1

    def deliver(self, step: int) -> Inbox:
        """Messages arriving at ``step``, grouped by receiver, in deterministic order."""
        got: list[tuple[int, Message, int]] = []
        while self._queue and self._queue[0][0] <= step:
            _, _, r, msg, stamp = heapq.heappop(self._queue)
            got.append((r, msg, stamp))
        if not got:
            return Inbox.empty(self.n_agents)
        receivers = np.array([r for r, _, _ in got], dtype=np.int64)
        batch = MessageBatch.from_messages([m for _, m, _ in got])
        stamps = np.array([t for _, _, t in got], dtype=np.int64)
        keep = self._accept(step, receivers, batch, stamps)
        inbox: dict[int, list[Message]] = defaultdict(list)
        for (r, msg, _), ok in zip(got, keep, strict=True):
            if ok:
                inbox[r].append(msg)
                self.delivered += 1
        return Inbox.from_dict(self.n_agents, inbox)

    @property
    def in_flight(self) -> int:
        return len(self._queue)


# -- the batch engine's radio: the same channel, messages as arrays -------------------------------


@jit
def _bandwidth_arrivals(busy, sender, now, duration, period, earliest):
    """Arrival step of each message (``duration`` (M,) s on its sender's channel)."""
    out = np.empty(sender.size, dtype=np.int64)
    for k in range(sender.size):
        s = sender[k]
        begin = max(now, busy[s])
        end = begin + duration[k]
        busy[s] = end
        out[k] = max(earliest, math.ceil(end / period - 1e-9))
    return out


@jit
def _copies(sender, i, j, n_agents):
    """One copy per (message, neighbour of its sender): receiver and message index of each,
    from the pairs (i, j) sorted by i (int32: agents and a step's messages are fewer than
    2^31; 8 bytes a copy in flight, where int64 took 16). A sender that is not an agent id
    raises ``ValueError``."""
    starts = row_starts(i, n_agents)
    m = sender.size
    offs = np.zeros(m + 1, dtype=np.int64)
    for k in range(m):
        s = sender[k]
        if s < 0 or s >= n_agents:
            raise ValueError("ArrayRadio.send: a message's sender is not an agent id")
        offs[k + 1] = offs[k] + starts[s + 1] - starts[s]
    recv = np.empty(offs[m], dtype=np.int32)
    msg = np.empty(offs[m], dtype=np.int32)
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
    copy's message (copy k carries message ``idx[k]`` of the field arrays).

    Each copy goes straight to its place (its receiver's next free row) with its fields, in
    one pass over the copies. The indices are taken unsigned (no negative-index handling in
    the loops): ``recv`` holds agents ``0 .. n_agents - 1`` and ``idx`` rows of the field
    arrays, as the radio makes them."""
    one = np.uint64(1)
    m = recv.size
    start = np.zeros(n_agents + 1, dtype=np.int64)
    for k in range(m):
        start[np.uint64(recv[k]) + one] += 1
    for r in range(n_agents):
        start[r + 1] += start[r]
    fill = start[:-1].copy()
    s2 = np.empty(m, dtype=np.int64)
    o2 = np.empty(m, dtype=np.int64)
    t2 = np.empty(m)
    p2 = np.empty(m, dtype=np.bool_)
    for k in range(m):
        r = np.uint64(recv[k])
        w = np.uint64(fill[r])
        fill[r] = w + one
        q = np.uint64(idx[k])
        s2[w], o2[w], t2[w], p2[w] = sender[q], origin[q], timestamp[q], present[q]
    return start, (s2, o2, t2, p2)


@jit
def _well_formed(start, sender, origin, timestamp, n_agents):
    """Which delivered copies (grouped by receiver: receiver ``r`` has rows ``start[r]`` to
    ``start[r + 1]``) are well-formed (:meth:`_Channel._accept`'s test without signing), and
    how many are not: each row's test without a branch, in row order."""
    ok = np.empty(sender.size, dtype=np.bool_)
    bad = 0
    for r in range(n_agents):
        for k in range(np.uint64(start[r]), np.uint64(start[r + 1])):
            s, o = sender[k], origin[k]
            good = (
                (s >= 0) & (s < n_agents) & (o >= 0) & (o < n_agents)
                & np.isfinite(timestamp[k]) & (s != r)
            )  # fmt: skip
            ok[k] = good
            bad += not good
    return ok, bad


@jit
def _group_well_formed(recv, n_agents, idx, sender, origin, timestamp, present):
    """:func:`_group_by_receiver` and then :func:`_well_formed` of its copies, in one call."""
    start, fields = _group_by_receiver(recv, n_agents, idx, sender, origin, timestamp, present)
    ok, bad = _well_formed(start, fields[0], fields[1], fields[2], n_agents)
    return start, fields, ok, bad


#: the messages of an inbox without any (zero rows: nothing in them to change)
_NO_MESSAGES = MessageBatch.empty()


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
        self._chunks: list[tuple[NDArray[np.int64], MessageBatch, NDArray, NDArray, NDArray]] = []
        # load the delivery kernel now, not at the first delivery mid-run (zero copies; the
        # copies' receivers and message indices are int32)
        none, copies = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int32)
        if self.key is None:  # with the acceptance test, in one call
            _group_well_formed(copies, self.n_agents, copies, none, none, np.zeros(0),
                               np.zeros(0, bool))  # fmt: skip
            return
        _group_by_receiver(copies, self.n_agents, copies, none, none, np.zeros(0),
                           np.zeros(0, bool))  # fmt: skip

    def send(
        self, step: int, positions: np.ndarray, messages: MessageBatch | Sequence[Message]
    ) -> None:
        """Broadcast ``messages`` (each from its ``sender``) at control step ``step``."""
        m = len(messages)
        if m == 0:
            return
        if not isinstance(messages, MessageBatch):
            messages = MessageBatch.from_messages(list(messages))
        stamps = self._sign(step, messages)
        self.last_frames_step = step
        i, j = self.search.pairs(positions, self.range)
        self.sent += m
        sender = np.ascontiguousarray(messages.sender, dtype=np.int64)
        if self.config.bandwidth_bps is not None:
            bits = np.full(m, float(self.bits))
            if messages.info is not None:
                bits[~np.isnan(messages.info[:, 0])] = self.bits_with_position
            arrive = _bandwidth_arrivals(
                self._busy_until,
                sender,
                step * self.control_period,
                bits / self.config.bandwidth_bps,
                self.control_period,
                step + self.delay,
            )
        else:
            arrive = np.full(m, step + self.delay, dtype=np.int64)
        recv, msg = _copies(sender, i, j, self.n_agents)
        self._enqueue(arrive, messages, recv, msg, stamps)

    def _enqueue_injected(self, step, messages, stamps, receivers) -> None:
        m = len(messages)
        recv = np.tile(np.asarray(receivers, dtype=np.int32), m)
        msg = np.repeat(np.arange(m, dtype=np.int32), len(receivers))
        self._enqueue(np.full(m, step + self.delay, dtype=np.int64), messages, recv, msg, stamps)

    def _enqueue(self, arrive, messages, recv, msg, stamps) -> None:
        if self.config.drop_probability > 0 and len(recv):
            lost = self.rng.random(len(recv)) < self.config.drop_probability
            self.dropped += int(lost.sum())
            recv, msg = recv[~lost], msg[~lost]
        if len(recv):
            self._chunks.append((arrive, messages, recv, msg, stamps))

    def deliver(self, step: int) -> Inbox:
        """Messages arriving at ``step``, grouped by receiver, in :class:`Radio`'s order."""
        parts: list[tuple[NDArray, NDArray, MessageBatch, NDArray, NDArray]] = []
        kept = []
        for chunk in self._chunks:
            arrive, msgs, recv, msg, stamps = chunk
            if arrive.min() > step:  # nothing of this chunk yet
                kept.append(chunk)
            elif arrive.max() <= step:  # all of it
                parts.append((arrive, recv, msgs, msg, stamps))
            else:
                due = (arrive <= step)[msg]
                parts.append((arrive, recv[due], msgs, msg[due], stamps))
                kept.append((arrive, msgs, recv[~due], msg[~due], stamps))
        self._chunks = kept
        if not parts:
            return Inbox(np.zeros(self.n_agents + 1, dtype=np.int64), _NO_MESSAGES)
        names = ("sender", "origin", "timestamp", "present")
        shared = any(p[2].info is not None for p in parts)
        if len(parts) == 1 and self.config.bandwidth_bps is None:
            # one sending step, one arrival time: the copies are already in the heap's order
            _, recv, msgs, idx, stamps = parts[0]
            fields = [getattr(msgs, name) for name in names]
            copy_stamps = stamps[idx]
            info = msgs.info[idx] if shared else None
        else:
            # the heap's (arrive, seq) order: seq is the order of the concatenation
            arrive = np.concatenate([p[0][p[3]] for p in parts])
            by_time = np.argsort(arrive, kind="stable")
            recv = np.concatenate([p[1] for p in parts])[by_time]
            fields = [
                np.concatenate([getattr(p[2], name)[p[3]] for p in parts])[by_time]
                for name in names
            ]
            copy_stamps = np.concatenate([p[4][p[3]] for p in parts])[by_time]
            info = None
            if shared:
                info = np.concatenate([
                    p[2].info[p[3]] if p[2].info is not None else np.full((len(p[3]), 3), np.nan)
                    for p in parts
                ])[by_time]  # fmt: skip
            idx = np.arange(len(recv), dtype=np.int32)
        if self.key is None:  # the grouping and _accept's test, in one call
            start, fields, keep, bad = _group_well_formed(recv, self.n_agents, idx, *fields)
            self.malformed += bad
        else:
            start, fields = _group_by_receiver(recv, self.n_agents, idx, *fields)
        if info is not None:  # the grouping is a stable sort by receiver
            info = info[np.argsort(recv, kind="stable")]
        batch = MessageBatch(*fields, info)
        if self.key is not None:
            receivers = np.repeat(np.arange(self.n_agents), np.diff(start))
            # the grouping is a stable sort by receiver
            copy_stamps = copy_stamps[np.argsort(recv, kind="stable")]
            keep = self._accept(step, receivers, batch, copy_stamps)
            bad = int(np.count_nonzero(~keep))
        if bad:
            receivers = np.repeat(np.arange(self.n_agents), np.diff(start))
            batch = batch.take(keep)
            start = np.concatenate(
                [[0], np.cumsum(np.bincount(receivers[keep], minlength=self.n_agents))]
            ).astype(np.int64)
        self.delivered += len(batch)
        return Inbox(start, batch)  # int64: the grouping's, or the counts' after a drop

    @property
    def in_flight(self) -> int:
        return sum(len(c[2]) for c in self._chunks)
