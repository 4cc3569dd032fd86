"""The alarm protocol (paper "Transition between modes", NOTES points 6-7).

One test per rule of the module docstring of :mod:`shoal.onboard.protocol`, on hand-built message
sequences fed to :class:`AlarmProtocol` directly, then a small network simulator (frozen chain
or ring of agents, one hop per step) for shock propagation.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kernel_protocol import KernelProtocol
from shoal.onboard.params import ProtocolParams
from shoal.onboard.protocol import AlarmProtocol, Message, Mode, OriginRecord


@pytest.fixture(autouse=True, params=["reference", "batch"])
def engine(request, monkeypatch):
    """Every test of this module runs on both engines: the reference AlarmProtocol, and the
    batch protocol kernel through its one-agent adapter (tests/kernel_protocol.py)."""
    if request.param == "batch":
        monkeypatch.setitem(globals(), "AlarmProtocol", KernelProtocol)
    return request.param


D_E1, D_E2 = 8.0, 10.0
DT = 0.1


def step(agent, t, dist=(), inbox=()):
    """One protocol step with the default thresholds; returns (mode, out, events)."""
    return agent.step(t, list(dist), list(inbox), D_E1, D_E2)


def alarm(sender, origin, ts):
    return Message(sender, origin, ts, True)


def clear(sender, origin, ts):
    return Message(sender, origin, ts, False)


def kinds(events):
    return [e.kind for e in events]


def idle(agent, t):
    """A first step with nothing going on, so the initial heartbeat is out of the way."""
    mode, out, _ = step(agent, t)
    assert mode == Mode.NORMAL
    assert out == [clear(agent.agent_id, agent.agent_id, t)]


# --------------------------------------------------------------------------------------------
# rule 1: Normal -> Active below d_E1, with an alarm broadcast


def test_normal_to_active_below_d_e1_broadcasts_alarm():
    a = AlarmProtocol(3)
    idle(a, 0.0)
    mode, out, _ = step(a, 0.4, dist=[7.9])
    assert mode == Mode.ACTIVE
    assert out == [Message(sender=3, origin=3, timestamp=0.4, present=True)]


def test_not_active_at_or_above_d_e1():
    a = AlarmProtocol(3)
    idle(a, 0.0)
    for t, d in ((0.1, 8.0), (0.2, 9.0), (0.3, 50.0)):
        mode, out, _ = step(a, t, dist=[d])
        assert mode == Mode.NORMAL
        assert out == []


def test_closest_of_several_interferers_counts():
    a = AlarmProtocol(0)
    idle(a, 0.0)
    mode, out, _ = step(a, 0.1, dist=[20.0, 7.0, 9.0])
    assert mode == Mode.ACTIVE
    assert out == [alarm(0, 0, 0.1)]


def test_passive_to_active_on_detection():
    a = AlarmProtocol(0)
    idle(a, 0.0)
    assert step(a, 0.1, inbox=[alarm(4, 4, 0.05)])[0] == Mode.PASSIVE
    mode, out, _ = step(a, 0.2, dist=[3.0])
    assert mode == Mode.ACTIVE
    assert out == [alarm(0, 0, 0.2)]


# --------------------------------------------------------------------------------------------
# hysteresis: Active between d_E1 and d_E2


def test_active_kept_between_d_e1_and_d_e2():
    a = AlarmProtocol(0)
    idle(a, 0.0)
    step(a, 0.1, dist=[5.0])
    for t, d in ((0.2, 8.5), (0.3, 9.9), (0.4, 10.0), (0.5, 7.0)):
        mode, out, _ = step(a, t, dist=[d])
        assert mode == Mode.ACTIVE
        assert out == []  # no second alarm, no clear


# --------------------------------------------------------------------------------------------
# rule 3: leaving Active with a clear broadcast


def test_leave_active_above_d_e2_to_normal():
    a = AlarmProtocol(0)
    idle(a, 0.0)
    step(a, 0.1, dist=[5.0])
    mode, out, _ = step(a, 0.2, dist=[10.01])
    assert mode == Mode.NORMAL
    assert out == [Message(sender=0, origin=0, timestamp=0.2, present=False)]


def test_leave_active_when_nothing_detected():
    a = AlarmProtocol(0)
    idle(a, 0.0)
    step(a, 0.1, dist=[5.0])
    mode, out, _ = step(a, 0.2, dist=[])
    assert mode == Mode.NORMAL
    assert out == [clear(0, 0, 0.2)]


def test_leave_active_to_passive_when_an_origin_is_stored():
    a = AlarmProtocol(0)
    idle(a, 0.0)
    step(a, 0.1, inbox=[alarm(7, 7, 0.05)])
    assert step(a, 0.2, dist=[5.0])[0] == Mode.ACTIVE
    mode, out, _ = step(a, 0.3, dist=[])
    assert mode == Mode.PASSIVE
    assert out == [clear(0, 0, 0.3)]
    assert a.alarmed_origins == [7]


# --------------------------------------------------------------------------------------------
# rule 2: received alarm stored, Passive, forwarded once


def test_received_alarm_stored_passive_forwarded():
    a = AlarmProtocol(1)
    idle(a, 0.0)
    mode, out, events = step(a, 0.3, inbox=[alarm(sender=2, origin=5, ts=-17.25)])
    assert mode == Mode.PASSIVE
    # forwarded copy: sender is this agent, origin and the origin's timestamp preserved
    assert out == [Message(sender=1, origin=5, timestamp=-17.25, present=True)]
    assert kinds(events) == ["stored"]
    assert a.alarmed_origins == [5]
    assert a.records[5] == OriginRecord(timestamp=-17.25, present=True, received_at=0.3)


def test_duplicate_alarm_not_forwarded():
    a = AlarmProtocol(1)
    idle(a, 0.0)
    _, out, _ = step(a, 0.1, inbox=[alarm(2, 5, 3.0), alarm(4, 5, 3.0)])
    assert out == [alarm(1, 5, 3.0)]  # one forward for two copies in the same inbox
    mode, out, events = step(a, 0.2, inbox=[alarm(6, 5, 3.0)])
    assert mode == Mode.PASSIVE
    assert out == []
    assert kinds(events) == ["discarded"]


def test_older_alarm_discarded():
    a = AlarmProtocol(1)
    idle(a, 0.0)
    step(a, 0.1, inbox=[alarm(2, 5, 3.0)])
    _, out, events = step(a, 0.2, inbox=[alarm(2, 5, 2.0)])
    assert out == []
    assert kinds(events) == ["discarded"]
    assert a.records[5].timestamp == 3.0


def test_newer_alarm_is_refresh_forwarded_once():
    a = AlarmProtocol(1)
    idle(a, 0.0)
    step(a, 0.1, inbox=[alarm(2, 5, 3.0)])
    _, out, events = step(a, 0.2, inbox=[alarm(2, 5, 4.0)])
    assert out == [alarm(1, 5, 4.0)]
    assert kinds(events) == ["refreshed"]
    assert a.records[5] == OriginRecord(4.0, True, 0.2)
    _, out, events = step(a, 0.3, inbox=[alarm(3, 5, 4.0)])
    assert out == []
    assert kinds(events) == ["discarded"]


def test_alarms_of_different_origins_stored_separately():
    a = AlarmProtocol(1)
    idle(a, 0.0)
    _, out, _ = step(a, 0.1, inbox=[alarm(2, 5, 3.0), alarm(2, 6, 3.0)])
    assert out == [alarm(1, 5, 3.0), alarm(1, 6, 3.0)]
    assert a.alarmed_origins == [5, 6]


# --------------------------------------------------------------------------------------------
# rule 4: clears erase and are forwarded


def test_clear_erases_forwarded_and_back_to_normal():
    a = AlarmProtocol(1)
    idle(a, 0.0)
    step(a, 0.1, inbox=[alarm(2, 5, 3.0)])
    mode, out, events = step(a, 0.2, inbox=[clear(2, 5, 3.5)])
    assert mode == Mode.NORMAL
    assert out == [Message(sender=1, origin=5, timestamp=3.5, present=False)]
    assert kinds(events) == ["cleared"]
    assert a.alarmed_origins == []
    # a second copy of that clear is not forwarded again
    _, out, events = step(a, 0.3, inbox=[clear(4, 5, 3.5)])
    assert out == []
    assert kinds(events) == ["discarded"]


def test_clear_of_one_origin_keeps_passive_for_other():
    a = AlarmProtocol(1)
    idle(a, 0.0)
    step(a, 0.1, inbox=[alarm(2, 5, 3.0), alarm(2, 6, 1.0)])
    mode, out, _ = step(a, 0.2, inbox=[clear(2, 5, 3.5)])
    assert mode == Mode.PASSIVE
    assert out == [clear(1, 5, 3.5)]
    assert a.alarmed_origins == [6]


def test_older_clear_discarded():
    a = AlarmProtocol(1)
    idle(a, 0.0)
    step(a, 0.1, inbox=[alarm(2, 5, 3.0)])
    mode, out, events = step(a, 0.2, inbox=[clear(2, 5, 2.5)])
    assert mode == Mode.PASSIVE
    assert out == []
    assert kinds(events) == ["discarded"]


def test_clear_with_equal_timestamp_discarded():
    a = AlarmProtocol(1)
    idle(a, 0.0)
    step(a, 0.1, inbox=[alarm(2, 5, 3.0)])
    mode, out, _ = step(a, 0.2, inbox=[clear(2, 5, 3.0)])
    assert mode == Mode.PASSIVE
    assert out == []


def test_clear_without_stored_alarm_stored_not_forwarded():
    # rule 7: a heartbeat clear from an idle neighbour is stored without forwarding
    a = AlarmProtocol(1)
    idle(a, 0.0)
    mode, out, events = step(a, 0.1, inbox=[clear(5, 5, 0.05)])
    assert mode == Mode.NORMAL
    assert out == []
    assert events == []
    assert a.records[5] == OriginRecord(0.05, False, 0.1)
    # a later alarm of that origin is accepted as usual
    mode, out, _ = step(a, 0.2, inbox=[alarm(5, 5, 0.15)])
    assert mode == Mode.PASSIVE
    assert out == [alarm(1, 5, 0.15)]


# --------------------------------------------------------------------------------------------
# rule 5: out-of-order delivery, greater timestamp wins


def test_newer_clear_before_older_alarm_discards_the_alarm():
    a = AlarmProtocol(1)
    idle(a, 0.0)
    step(a, 0.1, inbox=[clear(2, 5, 2.0)])
    mode, out, events = step(a, 0.2, inbox=[alarm(3, 5, 1.0)])
    assert mode == Mode.NORMAL
    assert out == []
    assert kinds(events) == ["discarded"]
    assert a.alarmed_origins == []


def test_out_of_order_in_one_inbox():
    a = AlarmProtocol(1)
    idle(a, 0.0)
    mode, out, _ = step(a, 0.1, inbox=[clear(2, 5, 2.0), alarm(3, 5, 1.0)])
    assert mode == Mode.NORMAL
    assert out == []
    # the in-order sequence ends in the same state, having relayed both
    b = AlarmProtocol(1)
    idle(b, 0.0)
    mode, out, _ = step(b, 0.1, inbox=[alarm(3, 5, 1.0), clear(2, 5, 2.0)])
    assert mode == Mode.NORMAL
    assert out == [alarm(1, 5, 1.0), clear(1, 5, 2.0)]
    assert a.records[5].timestamp == b.records[5].timestamp == 2.0


def test_newer_alarm_after_clear_wins():
    a = AlarmProtocol(1)
    idle(a, 0.0)
    step(a, 0.1, inbox=[alarm(2, 5, 1.0), clear(2, 5, 2.0)])
    mode, out, events = step(a, 0.2, inbox=[alarm(2, 5, 3.0)])
    assert mode == Mode.PASSIVE
    assert out == [alarm(1, 5, 3.0)]
    assert kinds(events) == ["stored"]


# --------------------------------------------------------------------------------------------
# rule 6: own stale alarm answered with a clear


def _was_active(agent_id=0):
    """An agent that alarmed at t=0.1 and cleared at t=0.5."""
    a = AlarmProtocol(agent_id)
    idle(a, 0.0)
    step(a, 0.1, dist=[5.0])
    mode, out, _ = step(a, 0.5, dist=[])
    assert mode == Mode.NORMAL
    assert out == [clear(agent_id, agent_id, 0.5)]
    return a


def test_normal_agent_resends_clear_for_own_alarm():
    a = _was_active()
    mode, out, events = step(a, 0.6, inbox=[alarm(2, 0, 0.1)])
    assert mode == Mode.NORMAL
    assert out == [clear(0, 0, 0.6)]
    assert kinds(events) == ["resent_clear"]
    assert a.records == {}  # its own alarm is never stored


def test_own_stale_alarm_answered_once():
    a = _was_active()
    step(a, 0.6, inbox=[alarm(2, 0, 0.1)])
    mode, out, events = step(a, 0.7, inbox=[alarm(3, 0, 0.1), alarm(2, 0, 0.1)])
    assert mode == Mode.NORMAL
    assert out == []
    assert events == []


def test_each_stale_alarm_answered_once():
    a = AlarmProtocol(0)
    idle(a, 0.0)
    step(a, 0.1, dist=[5.0])
    _, out, _ = step(a, 1.1, dist=[5.0])  # heartbeat refresh
    assert out == [alarm(0, 0, 1.1)]
    step(a, 1.2, dist=[])
    _, out, _ = step(a, 1.3, inbox=[alarm(2, 0, 0.1)])
    assert out == [clear(0, 0, 1.3)]
    _, out, _ = step(a, 1.4, inbox=[alarm(2, 0, 1.1)])  # a different (newer) stale alarm
    assert out == [clear(0, 0, 1.4)]
    _, out, _ = step(a, 1.5, inbox=[alarm(3, 0, 1.1)])
    assert out == []


def test_active_agent_ignores_own_alarm():
    a = AlarmProtocol(0)
    idle(a, 0.0)
    step(a, 0.1, dist=[5.0])
    mode, out, events = step(a, 0.2, dist=[5.0], inbox=[alarm(1, 0, 0.1)])
    assert mode == Mode.ACTIVE
    assert out == []
    assert events == []


def test_passive_agent_also_answers_own_stale_alarm():
    a = _was_active()
    step(a, 0.6, inbox=[alarm(4, 4, 0.55)])
    mode, out, _ = step(a, 0.7, inbox=[alarm(2, 0, 0.1)])
    assert mode == Mode.PASSIVE
    assert out == [clear(0, 0, 0.7)]


def test_own_clear_ignored():
    a = _was_active()
    mode, out, events = step(a, 0.6, inbox=[clear(2, 0, 0.5)])
    assert mode == Mode.NORMAL
    assert out == []
    assert events == []


def test_resent_clear_and_new_alarm_in_one_step_still_alarm_receivers():
    """Own stale alarm arrives in the step the agent detects again: receivers must alarm.

    The resent clear and the new alarm would share the timestamp ``now``; with the clear
    delivered first, the alarm would look like a duplicate and be discarded (regression).
    """
    a = _was_active()
    mode, out, events = step(a, 0.6, dist=[5.0], inbox=[alarm(2, 0, 0.1)])
    assert mode == Mode.ACTIVE
    assert out == [alarm(0, 0, 0.6)]  # the new alarm supersedes the clear
    assert "resent_clear" not in kinds(events)
    b = AlarmProtocol(2)
    idle(b, 0.0)
    mode, fwd, _ = step(b, 0.7, inbox=out)
    assert mode == Mode.PASSIVE
    assert fwd == [alarm(2, 0, 0.6)]


# --------------------------------------------------------------------------------------------
# rule 7: heartbeat


def times(n, start=0.0):
    return [round(start + k * DT, 10) for k in range(n)]


def test_idle_agent_sends_one_message_per_heartbeat_period():
    a = AlarmProtocol(2)
    sent = []
    for t in times(35):  # 0.0 .. 3.4 s
        _, out, _ = step(a, t)
        sent += out
    assert sent == [clear(2, 2, 0.0), clear(2, 2, 1.0), clear(2, 2, 2.0), clear(2, 2, 3.0)]


def test_heartbeat_period_configurable():
    a = AlarmProtocol(2, ProtocolParams(heartbeat_period=0.5, origin_expiry=2.0))
    sent = [m for t in times(15) for m in step(a, t)[1]]
    assert [m.timestamp for m in sent] == [0.0, 0.5, 1.0]


def test_forwarding_counts_as_heartbeat():
    a = AlarmProtocol(1)
    idle(a, 0.0)
    _, out, _ = step(a, 0.9, inbox=[alarm(3, 3, 0.8)])
    assert out == [alarm(1, 3, 0.8)]
    assert step(a, 1.0)[1] == []  # something was sent 0.1 s ago
    assert step(a, 1.8)[1] == []
    assert step(a, 1.9)[1] == [clear(1, 1, 1.9)]


def test_active_agent_refreshes_alarm_every_period():
    a = AlarmProtocol(0)
    sent = []
    for t in times(31, start=0.2):  # 0.2 .. 3.2 s
        mode, out, _ = step(a, t, dist=[5.0])
        assert mode == Mode.ACTIVE
        sent += out
    assert sent == [alarm(0, 0, ts) for ts in (0.2, 1.2, 2.2, 3.2)]


def test_active_refresh_not_delayed_by_forwarding():
    a = AlarmProtocol(0)
    idle(a, 0.0)
    step(a, 0.1, dist=[5.0])
    _, out, _ = step(a, 1.1, dist=[5.0], inbox=[alarm(4, 4, 1.05)])
    assert out == [alarm(0, 4, 1.05), alarm(0, 0, 1.1)]


# --------------------------------------------------------------------------------------------
# rule 8: expiry (shoal addition)


def test_unrefreshed_origin_expires():
    a = AlarmProtocol(1)  # origin_expiry 3 s
    idle(a, 0.0)
    step(a, 0.5, inbox=[alarm(2, 5, -40.0)])  # origin clock need not match ours
    for t in times(29, start=0.6):  # .. 3.4 s
        mode, _, events = step(a, t)
        assert mode == Mode.PASSIVE
        assert "expired" not in kinds(events)
    mode, _, events = step(a, 3.5)
    assert mode == Mode.NORMAL
    assert [(e.kind, e.origin, e.timestamp) for e in events] == [("expired", 5, -40.0)]
    assert a.alarmed_origins == []


def test_expired_alarm_late_copy_not_reaccepted():
    a = AlarmProtocol(1)
    idle(a, 0.0)
    step(a, 0.5, inbox=[alarm(2, 5, -40.0)])
    assert step(a, 3.5)[0] == Mode.NORMAL
    mode, out, _ = step(a, 3.6, inbox=[alarm(3, 5, -40.0)])
    assert mode == Mode.NORMAL
    assert out == []


def test_refreshed_origin_does_not_expire():
    a = AlarmProtocol(1)
    idle(a, 0.0)
    for k, t in enumerate(times(100, start=0.1)):  # 10 s, refresh every 1 s
        inbox = [alarm(2, 5, t - 50.0)] if k % 10 == 0 else []
        mode, _, events = step(a, t, inbox=inbox)
        assert mode == Mode.PASSIVE
        assert "expired" not in kinds(events)


def test_duplicates_do_not_postpone_expiry():
    a = AlarmProtocol(1)
    idle(a, 0.0)
    step(a, 0.5, inbox=[alarm(2, 5, 1.0)])
    for t in (1.5, 2.5, 3.4):
        step(a, t, inbox=[alarm(3, 5, 1.0)])  # same timestamp: not a refresh
    assert step(a, 3.5)[0] == Mode.NORMAL


def test_expiry_configurable():
    a = AlarmProtocol(1, ProtocolParams(heartbeat_period=1.0, origin_expiry=10.0))
    idle(a, 0.0)
    step(a, 0.5, inbox=[alarm(2, 5, 1.0)])
    assert step(a, 10.4)[0] == Mode.PASSIVE
    assert step(a, 10.5)[0] == Mode.NORMAL


# --------------------------------------------------------------------------------------------
# multi-agent simulation: frozen graph, one hop per step


@dataclass
class Network:
    """k protocol agents on a fixed graph; what is sent at step s arrives at step s + 1.

    ``duplicate``: every delivered message is delivered twice; ``rng``: inboxes are shuffled
    and each copy may be held back one extra step (so messages can overtake each other).
    """

    k: int
    edges: list[tuple[int, int]]
    params: ProtocolParams = field(default_factory=ProtocolParams)
    duplicate: bool = False
    rng: random.Random | None = None

    def __post_init__(self):
        self.agents = [AlarmProtocol(i, self.params) for i in range(self.k)]
        self.neighbours = {i: [] for i in range(self.k)}
        for i, j in self.edges:
            self.neighbours[i].append(j)
            self.neighbours[j].append(i)
        self.pending: dict[int, list[list[Message]]] = {}
        self.steps = 0
        self.sent: list[Message] = []
        self.history: list[list[Mode]] = []

    def step(self, detections: dict[int, list[float]] | None = None) -> list[Mode]:
        s = self.steps
        t = round(s * DT, 10)
        inboxes = self.pending.pop(s, [[] for _ in range(self.k)])
        modes = []
        for i, agent in enumerate(self.agents):
            inbox = list(inboxes[i])
            if self.rng is not None:
                self.rng.shuffle(inbox)
            mode, out, _ = agent.step(t, (detections or {}).get(i, []), inbox, D_E1, D_E2)
            modes.append(mode)
            self.sent += out
            for m in out:
                for j in self.neighbours[i]:
                    copies = 2 if self.duplicate else 1
                    for _ in range(copies):
                        delay = 1 + (self.rng.random() < 0.3 if self.rng else 0)
                        slot = self.pending.setdefault(s + delay, [[] for _ in range(self.k)])
                        slot[j].append(m)
        self.steps += 1
        self.history.append(modes)
        return modes

    def run(self, n, detections=None):
        for _ in range(n):
            self.step(detections)
        return self.history[-1]

    def state(self):
        return [(a.mode, tuple(a.alarmed_origins)) for a in self.agents]


def chain(k, **kw):
    return Network(k, [(i, i + 1) for i in range(k - 1)], **kw)


def ring(k, **kw):
    return Network(k, [(i, (i + 1) % k) for i in range(k)], **kw)


def test_chain_alarm_reaches_agent_k_after_k_deliveries_and_clears_in_same_steps():
    k = 6
    net = chain(k + 1)  # agents 0..k, agent 0 detects
    start, active_steps = 3, 15  # long enough for one heartbeat refresh of the alarm
    net.run(start)
    for _ in range(active_steps):
        net.step({0: [5.0]})
    stop = net.steps
    net.run(k + 3)
    for s, modes in enumerate(net.history):
        assert modes[0] == (Mode.ACTIVE if start <= s < stop else Mode.NORMAL)
        for i in range(1, k + 1):
            expected = Mode.PASSIVE if start + i <= s < stop + i else Mode.NORMAL
            assert modes[i] == expected, (s, i)
    assert net.state() == [(Mode.NORMAL, ())] * (k + 1)


def test_chain_passive_agents_survive_long_alarm_by_refresh():
    net = chain(5)
    net.run(80, {0: [5.0]})  # 8 s, beyond origin_expiry: the refreshes keep it alive
    assert net.history[-1] == [Mode.ACTIVE] + [Mode.PASSIVE] * 4
    assert all(m == Mode.PASSIVE for modes in net.history[10:] for m in modes[1:])


def test_chain_origin_crash_expires():
    net = chain(4)
    net.run(5, {0: [5.0]})
    # agent 0 vanishes: no clear, no refresh ever again
    net.neighbours[0] = []
    net.neighbours[1].remove(0)
    net.run(25)  # t = 2.9 s: stored at 0.1-0.3 s, not expired yet
    assert net.history[-1][1:] == [Mode.PASSIVE] * 3
    net.run(5)  # t = 3.4 s > 0.3 s + origin_expiry
    assert net.history[-1][1:] == [Mode.NORMAL] * 3


def test_ring_forwards_each_alarm_once_per_agent():
    k = 8
    # heartbeat far away: only the alarm and its forwards are sent after the first step
    params = ProtocolParams(heartbeat_period=100.0, origin_expiry=200.0)
    net = ring(k, params=params)
    net.run(1)  # initial heartbeats
    first = len(net.sent)
    assert first == k
    net.run(2 * k, {0: [5.0]})
    alarms = [m for m in net.sent[first:] if m.present]
    assert len(alarms) == k  # the origin's alarm plus one forward per other agent
    assert sorted(m.sender for m in alarms) == list(range(k))
    assert all(m.origin == 0 and m.timestamp == pytest.approx(0.1) for m in alarms)
    assert len(net.sent) == first + k  # nothing else: the circulating copies die out
    assert net.history[-1] == [Mode.ACTIVE] + [Mode.PASSIVE] * (k - 1)
    # the farthest agent on the ring is k / 2 hops away
    reached = [
        next(s for s, modes in enumerate(net.history) if modes[i] != Mode.NORMAL) for i in range(k)
    ]
    assert reached == [1 + min(i, k - i) for i in range(k)]


def test_ring_message_count_bounded_with_duplicates_and_heartbeat():
    k = 8
    net = ring(k, duplicate=True)
    net.run(60, {0: [5.0]})  # 6 s with refreshes every second
    net.run(40)  # cleared, then idle
    n_steps = net.steps
    # per agent: at most one forward per distinct alarm / clear timestamp of the origin, plus
    # one heartbeat per period, plus a few own messages of the origin
    distinct = {(m.origin, m.timestamp, m.present) for m in net.sent}
    bound = k * (len(distinct) + n_steps * DT / net.params.heartbeat_period + 2)
    assert len(net.sent) <= bound
    # and steady state is quiet: the last second carries heartbeats only
    tail = [m for m in net.sent if m.timestamp > (n_steps - 10) * DT - 1e-9]
    assert all(m.origin == m.sender and not m.present for m in tail)
    assert len(tail) <= k
    assert net.state() == [(Mode.NORMAL, ())] * k


def _scenario(net):
    """Agent 0 detects for 2.5 s then loses the interferer; return states mid-way and at end."""
    net.run(5)
    net.run(25, {0: [5.0]})
    mid = net.state()
    net.run(net.k + 10)
    return mid, net.state()


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1), duplicate=st.booleans(), topology=st.sampled_from([chain, ring])
)
def test_duplicated_and_shuffled_delivery_same_end_state(seed, duplicate, topology):
    k = 6
    mid_ref, end_ref = _scenario(topology(k))
    assert mid_ref == [(Mode.ACTIVE, ())] + [(Mode.PASSIVE, (0,))] * (k - 1)
    assert end_ref == [(Mode.NORMAL, ())] * k
    mid, end = _scenario(topology(k, duplicate=duplicate, rng=random.Random(seed)))
    assert mid == mid_ref
    assert end == end_ref


def test_two_origins_in_chain():
    net = chain(5)
    net.run(2)
    net.run(10, {0: [5.0], 4: [6.0]})
    assert net.state() == [(Mode.ACTIVE, (4,))] + [(Mode.PASSIVE, (0, 4))] * 3 + [
        (Mode.ACTIVE, (0,))
    ]
    # origin 4 stops detecting: everybody but 0 ... still hears origin 0
    net.run(10, {0: [5.0]})
    assert net.state() == [(Mode.ACTIVE, ())] + [(Mode.PASSIVE, (0,))] * 4
    net.run(10)
    assert net.state() == [(Mode.NORMAL, ())] * 5
