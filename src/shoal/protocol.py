"""The alarm protocol of fast collective evasion (paper section 4, "Transition between modes").

One :class:`AlarmProtocol` per agent decides, from what the agent's own sensing says about
interferers and from the messages it received, which mode the agent is in and which messages
it sends. It is the whole of the paper's shock propagation:

1. Normal -> Active when a detected interferer is closer than ``d_E1`` (raw distance); the agent
   broadcasts an alarm ``(sender=self, origin=self, timestamp=now, present=True)``.
2. A received alarm whose origin is not stored (or stored with an older timestamp, i.e. a
   refresh) is stored and forwarded once; a duplicate or older one is discarded. Storing an
   origin makes a non-Active agent Passive.
3. Active ends when no interferer is detected or all are farther than ``d_E2``: the agent
   broadcasts a clear ``(origin=self, present=False)`` and becomes Passive if it still stores an
   origin, else Normal.
4. A received clear newer than the stored alarm of its origin erases it and is forwarded once,
   so clears spread like alarms (open point 6); with no origin left the agent is Normal.
5. Per origin, the message with the greater timestamp wins; the other is discarded.
6. A non-Active agent that receives an alarm naming itself as origin sends its clear once more
   (the paper states it for Normal mode; a Passive agent's own alarm is just as stale, so shoal
   answers there too).
7. Heartbeat (problem statement): every agent sends at least one message per
   ``heartbeat_period``. An Active agent refreshes its alarm (a new timestamp, which spreads as
   in rule 2); any other agent that sent nothing for a period sends its own clear, which
   receivers store without forwarding when they hold no alarm of that origin.
8. Expiry (a shoal addition, open point 7): an alarm neither refreshed nor cleared for
   ``origin_expiry`` seconds of the receiver's own clock is dropped.

Timestamps are the origin's clock; they are only ever compared between messages of the same
origin, so agents' clocks need not be synchronised. Expiry uses the receiver's clock.

This module is pure logic over small Python objects; it knows nothing of forces or radio.
The open points it settles (6, 7, 10) are described in ``docs/open-points.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from shoal.boundary import Message, Mode, ProtocolEvent
from shoal.params import ProtocolParams

__all__ = ["AlarmProtocol", "Message", "Mode", "OriginRecord", "ProtocolEvent"]


@dataclass(slots=True)
class OriginRecord:
    """The newest message an agent accepted from one origin."""

    timestamp: float  #: origin's timestamp of that message, s
    present: bool  #: alarm (True) or clear/expired (False)
    received_at: float  #: receiver's time when accepted, s (for expiry)


@dataclass
class AlarmProtocol:
    """Protocol state of one agent; call :meth:`step` once per control step."""

    agent_id: int
    params: ProtocolParams = field(default_factory=ProtocolParams)
    active: bool = False
    records: dict[int, OriginRecord] = field(default_factory=dict)
    last_sent: float = float("-inf")
    last_alarm: float = float("-inf")
    _answered_alarm: float = float("-inf")

    @property
    def alarmed_origins(self) -> list[int]:
        """Origins (other than this agent) whose alarm is stored, sorted."""
        return sorted(o for o, r in self.records.items() if r.present)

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

        ``interferer_distances``: raw distances (m) of the interferers this agent's sensing
        reports now (empty when none is detected); ``inbox``: messages delivered since the last
        step, in delivery order. Returns the new mode, the messages to broadcast now and what
        happened.
        """
        out: list[Message] = []
        events: list[ProtocolEvent] = []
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

        self._expire(time, events)

        # rule 7: heartbeat
        if self.active and time - self.last_alarm >= self.params.heartbeat_period - 1e-9:
            self._send_alarm(time, out)
        elif not out and time - self.last_sent >= self.params.heartbeat_period - 1e-9:
            out.append(Message(self.agent_id, self.agent_id, time, False))
        if out:
            self.last_sent = time
        return self.mode, out, events

    def _send_alarm(self, time: float, out: list[Message]) -> None:
        out.append(Message(self.agent_id, self.agent_id, time, True))
        self.last_alarm = time

    def _receive(
        self, time: float, msg: Message, out: list[Message], events: list[ProtocolEvent]
    ) -> None:
        me = self.agent_id
        if msg.origin == me:
            # rule 6: our own alarm still circulating while we no longer alarm.
            if msg.present and not self.active and msg.timestamp > self._answered_alarm:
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
        if msg.present:
            # rule 2: a new or refreshed alarm is stored and forwarded once
            kind = "refreshed" if rec is not None and rec.present else "stored"
            self.records[msg.origin] = OriginRecord(msg.timestamp, True, time)
            out.append(forward)
            events.append(ProtocolEvent(kind, msg.origin, msg.timestamp))
            return
        self.records[msg.origin] = OriginRecord(msg.timestamp, False, time)
        if rec is not None and rec.present:
            # rule 4: a newer clear erases the stored alarm and is forwarded once
            out.append(forward)
            events.append(ProtocolEvent("cleared", msg.origin, msg.timestamp))

    def _expire(self, time: float, events: list[ProtocolEvent]) -> None:
        # rule 8: expiry of records not refreshed for origin_expiry seconds
        limit = time - self.params.origin_expiry
        for origin, rec in list(self.records.items()):
            if rec.received_at > limit:
                continue
            if rec.present:
                # keep a tombstone one more period so late copies of it are not re-accepted.
                self.records[origin] = OriginRecord(rec.timestamp, False, time)
                events.append(ProtocolEvent("expired", origin, rec.timestamp))
            else:
                del self.records[origin]
