"""The alarm protocol of fast collective evasion (paper section 4, "Transition between modes").

One :class:`AlarmProtocol` per agent decides, from what the agent's own sensing says about
interferers and from the messages it received, which mode the agent is in and which messages
it sends. It is the whole of the paper's shock propagation:

1. Normal -> Active when a detected interferer is closer than ``d_E1`` (raw distance); the agent
   broadcasts an alarm ``(sender=self, origin=self, timestamp=now, present=True)``.
2. A received alarm whose origin is not stored (or stored with an older timestamp, i.e. a
   refresh) is stored and forwarded once (under ``paper`` a refresh is stored, not forwarded);
   a duplicate or older one is discarded. Storing an origin makes a non-Active agent Passive.
3. Active ends when no interferer is detected or all are farther than ``d_E2``: the agent
   broadcasts a clear ``(origin=self, present=False)`` and becomes Passive if it still stores an
   origin, else Normal.
4. A received clear newer than the stored alarm of its origin erases it and is forwarded once,
   so clears spread like alarms (open point 6); with no origin left the agent is Normal.
5. Per origin, the message with the greater timestamp wins; the other is discarded.
6. A non-Active agent that receives an alarm naming itself as origin sends its clear once more
   (the paper states it for Normal mode; a Passive agent's own alarm is just as stale, so shoal
   answers there too).
7. Heartbeat (problem statement; ``robust`` only): every agent sends at least one message per
   ``heartbeat_period``. An Active agent refreshes its alarm (a new timestamp, which spreads as
   in rule 2); any other agent that sent nothing for a period sends its own clear, which
   receivers store without forwarding when they hold no alarm of that origin.
8. Expiry (a shoal addition, open point 7; ``robust`` only): an alarm neither refreshed nor
   cleared for ``origin_expiry`` seconds of the receiver's own clock is dropped. It stays a
   record without alarm, and a record without alarm not written for ``origin_expiry`` seconds
   leaves the records; its timestamp stays behind as a *tombstone* (see the protections) that
   rule 5 compares against as against a record.

Timestamps are the origin's clock; rule 5 only ever compares them between messages of the same
origin. Expiry uses the receiver's clock.

Rule sets (``ProtocolParams.rules``; ``docs/protocol.md``, "Rule sets"). The rules above are
``robust``, the default. ``paper`` is the paper's rules exactly: in rule 2 a newer alarm of an
origin whose alarm is stored updates the stored timestamp but is not forwarded (only an alarm
of an origin not stored, or stored without alarm, is forwarded); rule 7 (heartbeat) and rule 8
(expiry) do not exist, so records never leave for age and there are no tombstones, and the age
limit of the protections (``tombstone``) is off with them. Rules 1, 3, 4, 5 and 6, the horizon
and the bounds are the same under both.

Protections (shoal additions; ``docs/protocol.md``, "Protections"). Before the rules see a
message, it is dropped and counted in :attr:`AlarmProtocol.rejected` when

* its timestamp is not finite, or its origin is not an integer in ``[0, ORIGIN_ID_LIMIT)``;
* another origin's timestamp is more than ``timestamp_horizon`` ahead of the receiver's clock,
  or more than ``tombstone`` behind it (older than the longest plausible delivery: a stale
  copy whose tombstone is gone, or an alarm too old to matter);
* an own-id alarm carries a timestamp later than the agent's newest own alarm (rule 6 answers
  only alarms the agent can have sent);
* the agent already accepted ``max_accepted`` messages this control step (accepting: storing
  a record, or answering under rule 6).

Tombstones are dropped when their timestamp is older than ``tombstone``, so a late copy is
stopped by its tombstone or by its age however late it comes. Records and tombstones together
never exceed ``max_origins``: a new origin beyond it evicts the stalest entry (counted in
:attr:`AlarmProtocol.evicted`): the tombstone with the oldest timestamp, else the record
without alarm, else the alarm, received longest ago (ties: the smaller origin id). Honest
traffic of a swarm of up to ``max_origins`` agents, with clocks that agree within the horizon
and deliveries faster than ``tombstone``, meets none of these: the rules above decide alone.

This module is pure logic over small Python objects; it knows nothing of forces or radio.
The open points it settles (6, 7, 10) are described in ``docs/open-points.md``.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

from shoal.boundary import Message, Mode, ProtocolEvent
from shoal.onboard.params import ProtocolParams

__all__ = ["ORIGIN_ID_LIMIT", "AlarmProtocol", "Message", "Mode", "OriginRecord", "ProtocolEvent",
           "stale_alarm"]

#: Origin ids are integers in ``[0, ORIGIN_ID_LIMIT)``; a message naming another is dropped.
ORIGIN_ID_LIMIT = 2**31


def stale_alarm(passive: bool, time: float, newest: float, timeout: float) -> bool:
    """``controller.passive_timeout``: whether a ``passive`` agent flies as Normal at ``time``
    (s, its clock), its newest stored alarm accepted at ``newest`` (s,
    :meth:`AlarmProtocol.newest_alarm`) more than ``timeout`` s before. The batch engine
    applies the same comparison to every agent at once
    (:meth:`shoal.onboard.batch.protocol.BatchProtocol.stale`)."""
    return passive and time - newest > timeout


@dataclass(slots=True)
class OriginRecord:
    """The newest message an agent accepted from one origin."""

    timestamp: float  #: origin's timestamp of that message, s
    present: bool  #: alarm (True) or clear/expired (False)
    received_at: float  #: receiver's time when accepted (or when expired), s


@dataclass
class AlarmProtocol:
    """Protocol state of one agent; call :meth:`step` once per control step.

    ``n_agents``: the swarm size when the caller knows it (it sets the ``max_origins`` bound
    when that parameter is None, see :meth:`ProtocolParams.origin_bound`).
    """

    agent_id: int
    params: ProtocolParams = field(default_factory=ProtocolParams)
    n_agents: int | None = None
    active: bool = False
    records: dict[int, OriginRecord] = field(default_factory=dict)
    #: origin -> timestamp (s) of a record that left ``records`` (rule 8)
    tombstones: dict[int, float] = field(default_factory=dict)
    last_sent: float = float("-inf")
    last_alarm: float = float("-inf")
    #: messages dropped by the protections (see the module docstring)
    rejected: int = 0
    #: records and tombstones evicted to stay within ``max_origins``
    evicted: int = 0
    _answered_alarm: float = float("-inf")
    _budget: int = 0  # messages this agent may still accept in this step
    _room: int = 0  # the max_origins bound
    # eviction candidates, min-heaps: (present, received_at, origin) and (timestamp, origin);
    # an entry counts only while it matches the record / tombstone (stale ones are skipped)
    _record_heap: list[tuple[bool, float, int]] = field(default_factory=list, repr=False)
    _tomb_heap: list[tuple[float, int]] = field(default_factory=list, repr=False)

    @property
    def alarmed_origins(self) -> list[int]:
        """Origins (other than this agent) whose alarm is stored, sorted."""
        return sorted(o for o, r in self.records.items() if r.present)

    def newest_alarm(self) -> float:
        """The receiver's time (s) at which the newest of its stored alarms was accepted
        (stored or refreshed), -inf when it stores none."""
        return max((r.received_at for r in self.records.values() if r.present),
                   default=-math.inf)  # fmt: skip

    @property
    def mode(self) -> Mode:
        if self.active:
            return Mode.ACTIVE
        return Mode.PASSIVE if any(r.present for r in self.records.values()) else Mode.NORMAL

    def step(
        self,
        time: float,
        interferer_distances: list[float] | tuple[float, ...],
        inbox: list[Message] | tuple[Message, ...],
        d_e1: float,
        d_e2: float,
    ) -> tuple[Mode, list[Message], list[ProtocolEvent]]:
        """Advance one control step.

        Parameters
        ----------
        time : float
            Now, s (this agent's clock).
        interferer_distances : sequence of float
            Raw distances (m) of the interferers this agent's sensing reports now (empty when
            none is detected).
        inbox : sequence of Message
            Messages delivered since the last step, in delivery order.
        d_e1, d_e2 : float
            Escape thresholds d_E1 < d_E2, m.

        Returns
        -------
        mode : Mode
            The new mode.
        messages : list of Message
            The messages to broadcast now, in send order.
        events : list of ProtocolEvent
            What happened, in the order it was decided.
        """
        out: list[Message] = []
        events: list[ProtocolEvent] = []
        self._budget = self.params.accept_bound(self.n_agents)
        self._room = self.params.origin_bound(self.n_agents)
        for msg in inbox:
            self._receive(time, msg, out, events)

        closest = min(interferer_distances, default=float("inf"))
        if not self.active and closest < d_e1:
            # rule 1: Normal/Passive -> Active, with an alarm broadcast
            self.active = True
            # A clear resent this step (rule 6) would carry the same timestamp as the new alarm
            # and make receivers discard the alarm as a duplicate: the alarm supersedes it.
            out = [m for m in out if m.origin != self.agent_id]
            events = [e for e in events if e.kind != "resent_clear"]
            self._send_alarm(time, out)
        elif self.active and closest > d_e2:
            # rule 3: Active ends with a clear broadcast
            self.active = False
            out.append(Message(self.agent_id, self.agent_id, time, False))

        if self.params.rules == "robust":
            # rule 8: expiry, then rule 7: heartbeat (robust only; paper has neither)
            self._expire(time, events)
            self._heartbeat(time, out)
        if out:
            self.last_sent = time
        return self.mode, out, events

    def _heartbeat(self, time: float, out: list[Message]) -> None:
        # rule 7: heartbeat (robust only)
        period = self.params.heartbeat_period
        if self.active and time - self.last_alarm >= period - 1e-9:
            self._send_alarm(time, out)
        elif not out and time - self.last_sent >= period - 1e-9:
            out.append(Message(self.agent_id, self.agent_id, time, False))

    def _send_alarm(self, time: float, out: list[Message]) -> None:
        out.append(Message(self.agent_id, self.agent_id, time, True))
        self.last_alarm = time

    def _believable(self, time: float, msg: Message) -> bool:
        """Whether ``msg`` passes the protections' checks on its origin and timestamp (an own
        message: only its origin and that its timestamp is finite)."""
        t, o = msg.timestamp, msg.origin
        if not math.isfinite(t) or not 0 <= o < ORIGIN_ID_LIMIT:
            return False
        if o == self.agent_id:
            return True
        p = self.params
        if p.timestamp_horizon is not None and t > time + p.timestamp_horizon:
            return False  # further ahead of our clock than any clock we believe
        if p.rules == "paper" or p.tombstone is None:
            return True  # no age limit: without expiry a stale copy meets its record (rule 5)
        return not t < time - p.tombstone  # older than any delivery

    def _receive(
        self, time: float, msg: Message, out: list[Message], events: list[ProtocolEvent]
    ) -> None:
        me = self.agent_id
        if not self._believable(time, msg):
            self.rejected += 1
            return
        if msg.origin == me:
            if not msg.present:
                return  # our own clear: nothing to do
            if msg.timestamp > self.last_alarm:
                self.rejected += 1  # we sent no alarm that late: not ours
                return
            # rule 6: our own alarm still circulating while we no longer alarm.
            if not self.active and msg.timestamp > self._answered_alarm:
                if not self._spend():
                    return
                self._answered_alarm = msg.timestamp
                out.append(Message(me, me, time, False))
                events.append(ProtocolEvent("resent_clear", me, time))
            return
        rec = self.records.get(msg.origin)
        forward = Message(me, msg.origin, msg.timestamp, msg.present)
        if rec is not None and msg.timestamp <= rec.timestamp:
            # rule 5: per origin the greater timestamp wins; a duplicate or older one is discarded
            events.append(ProtocolEvent("discarded", msg.origin, msg.timestamp))
            return
        if rec is None:
            buried = self.tombstones.get(msg.origin)
            if buried is not None and msg.timestamp <= buried:
                # rule 5, against the tombstone of a forgotten record
                events.append(ProtocolEvent("discarded", msg.origin, msg.timestamp))
                return
        if not self._spend():
            return
        if rec is None:
            if msg.origin in self.tombstones:
                del self.tombstones[msg.origin]
            elif len(self.records) + len(self.tombstones) >= self._room:
                self._evict()
        if msg.present:
            refresh = rec is not None and rec.present
            self._write(msg.origin, OriginRecord(msg.timestamp, True, time))
            if refresh and self.params.rules == "paper":
                # rule 2 (paper): the stored name is known: newer timestamp kept, not forwarded
                events.append(ProtocolEvent("refreshed", msg.origin, msg.timestamp))
                return
            # rule 2: a new or refreshed alarm is stored and forwarded once
            out.append(forward)
            events.append(ProtocolEvent("refreshed" if refresh else "stored", msg.origin,
                                        msg.timestamp))  # fmt: skip
            return
        self._write(msg.origin, OriginRecord(msg.timestamp, False, time))
        if rec is not None and rec.present:
            # rule 4: a newer clear erases the stored alarm and is forwarded once
            out.append(forward)
            events.append(ProtocolEvent("cleared", msg.origin, msg.timestamp))

    def _spend(self) -> bool:
        """Take one of this step's ``max_accepted`` acceptances; False (and the message
        counted as rejected) when none is left."""
        if self._budget <= 0:
            self.rejected += 1
            return False
        self._budget -= 1
        return True

    def _write(self, origin: int, rec: OriginRecord) -> None:
        """Store ``rec`` as ``origin``'s record (in place when it has one) and list it as an
        eviction candidate."""
        self.records[origin] = rec
        heap = self._record_heap
        heapq.heappush(heap, (rec.present, rec.received_at, origin))
        if len(heap) > 2 * len(self.records) + 64:  # drop the stale entries
            heap[:] = [(r.present, r.received_at, o) for o, r in self.records.items()]
            heapq.heapify(heap)

    def _bury(self, origin: int, timestamp: float) -> None:
        """Keep ``timestamp`` as ``origin``'s tombstone."""
        self.tombstones[origin] = timestamp
        heap = self._tomb_heap
        heapq.heappush(heap, (timestamp, origin))
        if len(heap) > 2 * len(self.tombstones) + 64:
            heap[:] = [(t, o) for o, t in self.tombstones.items()]
            heapq.heapify(heap)

    def _evict(self) -> None:
        """Make room for one origin: drop the tombstone with the oldest timestamp, else the
        record least recently received, records without alarm first (ties: the smaller
        origin id)."""
        self.evicted += 1
        if self.tombstones:
            heap = self._tomb_heap
            while True:
                t, o = heapq.heappop(heap)
                if self.tombstones.get(o) == t:
                    del self.tombstones[o]
                    return
        heap = self._record_heap
        while True:
            present, received_at, o = heapq.heappop(heap)
            rec = self.records.get(o)
            if rec is not None and rec.present == present and rec.received_at == received_at:
                del self.records[o]
                return

    def _expire(self, time: float, events: list[ProtocolEvent]) -> None:
        # rule 8: expiry of records not refreshed for origin_expiry seconds (robust only)
        limit = time - self.params.origin_expiry
        keep = self.params.tombstone
        old = -math.inf if keep is None else time - keep
        expired = []
        for origin, rec in list(self.records.items()):
            if rec.received_at > limit:
                continue
            if rec.present:
                # the alarm stays one more period as a record without alarm
                self._write(origin, OriginRecord(rec.timestamp, False, time))
                expired.append(ProtocolEvent("expired", origin, rec.timestamp))
            else:
                del self.records[origin]
                # its timestamp stays as a tombstone, so late copies are not re-accepted
                if not rec.timestamp < old:
                    self._bury(origin, rec.timestamp)
        # one step's expiries in the order of their origins
        events.extend(sorted(expired, key=lambda ev: ev.origin))
        # tombstones older than any delivery: messages that old are dropped anyway
        heap = self._tomb_heap
        while heap and heap[0][0] < old:
            t, o = heapq.heappop(heap)
            if self.tombstones.get(o) == t:
                del self.tombstones[o]
