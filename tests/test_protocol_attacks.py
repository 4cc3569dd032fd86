"""The alarm protocol under slow delivery and hostile messages (the protections of
:mod:`shoal.onboard.protocol`).

Each attack is one test, run on both engines: the reference :class:`AlarmProtocol` and the
batch kernel through its one-agent adapter (``tests/kernel_protocol.py``). A last test drives
both engines side by side with random honest and hostile message streams and requires the same
decisions step by step.
"""

from __future__ import annotations

import collections
import copy
import math
import pickle
from collections import defaultdict

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import shoal.jit as shoal_jit
from kernel_protocol import KernelProtocol
from shoal.boundary import Inbox, MessageBatch
from shoal.onboard.batch.protocol import BatchProtocol
from shoal.onboard.batch.tables import OriginTables, Tombstones
from shoal.onboard.params import ProtocolParams
from shoal.onboard.protocol import AlarmProtocol, Message, Mode

D_E1, D_E2 = 8.0, 10.0
DT = 0.1
EXPIRY = ProtocolParams().origin_expiry
ENGINES = {"reference": AlarmProtocol, "batch": KernelProtocol}


@pytest.fixture(params=list(ENGINES))
def make(request):
    """The protocol class of one engine: ``make(agent_id, params)``."""
    return ENGINES[request.param]


def step(agent, t, dist=(), inbox=()):
    return agent.step(t, list(dist), list(inbox), D_E1, D_E2)


def alarm(sender, origin, ts):
    return Message(sender, origin, ts, True)


def clear(sender, origin, ts):
    return Message(sender, origin, ts, False)


def kinds(events):
    return [e.kind for e in events]


def remembered(agent):
    """Records and tombstones of an agent: what ``max_origins`` bounds."""
    return len(agent.records) + len(agent.tombstones)


# --------------------------------------------------------------------------------------------
# a chain of agents with a slow radio


class Chain:
    """``k`` agents in a line; a message sent at step s reaches the neighbours at s + delay.

    ``dead`` agents neither step nor receive (a crashed detector). ``accepted[i]`` lists
    (time, origin, timestamp) of each alarm agent i stored or refreshed, ``passive[i]`` the
    times it was Passive.
    """

    def __init__(self, make, k, delay_s, params=None):
        self.agents = [make(i, params or ProtocolParams()) for i in range(k)]
        self.k = k
        self.delay = round(delay_s / DT)
        self.pending = defaultdict(lambda: defaultdict(list))
        self.steps = 0
        self.dead: set[int] = set()
        self.accepted = defaultdict(list)
        self.passive = defaultdict(list)

    def inject(self, agent, msg):
        """Deliver ``msg`` to ``agent`` at the next step."""
        self.pending[self.steps][agent].append(msg)

    def step(self, detections=None):
        t = round(self.steps * DT, 10)
        inboxes = self.pending.pop(self.steps, {})
        for i, agent in enumerate(self.agents):
            if i in self.dead:
                continue
            inbox = inboxes.get(i, [])
            mode, out, events = step(agent, t, (detections or {}).get(i, []), inbox)
            self.accepted[i] += [
                (t, e.origin, e.timestamp) for e in events if e.kind in ("stored", "refreshed")
            ]
            if mode == Mode.PASSIVE:
                self.passive[i].append(t)
            for m in out:
                for j in (i - 1, i + 1):
                    if 0 <= j < self.k and j not in self.dead:
                        self.pending[self.steps + self.delay][j].append(m)
        self.steps += 1

    def run(self, seconds, detections=None):
        for _ in range(round(seconds / DT)):
            self.step(detections)

    def modes(self):
        return [a.mode for i, a in enumerate(self.agents) if i not in self.dead]

    def assert_passive_only_after_an_alarm(self):
        """No alarm is accepted twice (a late copy is not new), and every Passive step lies
        within the expiry of an alarm the agent accepted: none is Passive longer than the
        expiry after the last alarm it got."""
        for i, got in self.accepted.items():
            assert len({(o, ts) for _, o, ts in got}) == len(got), (i, got)
        for i, times in self.passive.items():
            for t in times:
                assert any(0 <= t - s <= EXPIRY + 1e-9 for s, _, _ in self.accepted[i]), (i, t)


# (tombstone, hop delay): slower than the old expiry + one-period tombstone (6 s), slower than
# expiry + tombstone (messages that old are dropped), and slower than anything with tombstones
# kept until evicted
SLOW = [(60.0, 7.0), (5.0, 10.0), (None, 70.0)]


@pytest.mark.parametrize(("tombstone", "delay"), SLOW)
def test_forged_alarm_does_not_circulate_with_slow_delivery(make, tombstone, delay):
    net = Chain(make, 4, delay, ProtocolParams(tombstone=tombstone))
    net.inject(0, alarm(99, 99, 0.0))  # one forged alarm, never refreshed nor cleared
    net.run(10 * delay + 20)
    assert net.modes() == [Mode.NORMAL] * 4
    net.assert_passive_only_after_an_alarm()


@pytest.mark.parametrize(("tombstone", "delay"), SLOW)
def test_alarm_of_crashed_detector_does_not_circulate(make, tombstone, delay):
    net = Chain(make, 5, delay, ProtocolParams(tombstone=tombstone))
    net.run(2.5, {0: [5.0]})  # alarm at 0 s, refreshed at 1 s and 2 s
    net.dead.add(0)  # crashes without a clear
    net.run(10 * delay + 20)
    assert net.modes() == [Mode.NORMAL] * 4
    net.assert_passive_only_after_an_alarm()


@pytest.mark.parametrize(("tombstone", "delay"), SLOW)
def test_chain_with_hop_delay_beyond_expiry_and_tombstone_returns_to_normal(make, tombstone, delay):
    net = Chain(make, 5, delay, ProtocolParams(tombstone=tombstone))
    net.run(0.5)
    net.run(4.0, {0: [5.0]})  # detects, refreshes, then loses the interferer (a clear)
    net.run(10 * delay + 20)
    assert net.modes() == [Mode.NORMAL] * 5
    net.assert_passive_only_after_an_alarm()
    if tombstone is None or delay < tombstone:  # within the age limit the alarm did spread
        assert all(net.passive[i] for i in range(1, 5))


# --------------------------------------------------------------------------------------------
# timestamps from the far future


@pytest.mark.parametrize("ts", [1e9, math.inf, math.nan, -math.inf])
def test_genuine_alarm_accepted_after_a_forged_far_future_one(make, ts):
    a = make(1, ProtocolParams())
    step(a, 0.0)
    mode, out, _ = step(a, 0.1, inbox=[alarm(7, 5, ts)])
    assert mode == Mode.NORMAL
    assert out == []
    assert a.rejected == 1
    assert a.records == {}
    mode, out, events = step(a, 0.3, inbox=[alarm(5, 5, 0.2)])
    assert mode == Mode.PASSIVE
    assert out == [alarm(1, 5, 0.2)]
    assert kinds(events) == ["stored"]


def test_timestamp_beyond_the_horizon_rejected_within_accepted(make):
    a = make(1, ProtocolParams(timestamp_horizon=2.0))
    step(a, 0.0)
    assert step(a, 1.0, inbox=[alarm(7, 5, 3.5)])[0] == Mode.NORMAL  # 2.5 s ahead
    assert a.rejected == 1
    assert step(a, 1.1, inbox=[alarm(7, 5, 3.0)])[0] == Mode.PASSIVE  # 1.9 s ahead: a clock
    assert a.rejected == 1


def test_forged_far_future_clear_does_not_cancel_a_genuine_alarm(make):
    a = make(1, ProtocolParams())
    step(a, 0.0)
    step(a, 0.2, inbox=[alarm(5, 5, 0.1)])
    step(a, 1.2, inbox=[alarm(5, 5, 1.1)])  # refreshed
    mode, out, _ = step(a, 1.3, inbox=[clear(9, 5, 1e9), clear(9, 5, math.inf)])
    assert mode == Mode.PASSIVE
    assert out == []  # not forwarded
    assert a.rejected == 2
    assert a.records[5].present and a.records[5].timestamp == 1.1
    mode, out, _ = step(a, 2.2, inbox=[clear(5, 5, 2.1)])  # the genuine clear still works
    assert mode == Mode.NORMAL
    assert out == [clear(1, 5, 2.1)]


def _was_active(make):
    """Agent 0: alarmed at 0.1 s, cleared at 0.5 s."""
    a = make(0, ProtocolParams())
    step(a, 0.0)
    step(a, 0.1, dist=[5.0])
    assert step(a, 0.5)[1] == [clear(0, 0, 0.5)]
    return a


@pytest.mark.parametrize("ts", [1e9, math.inf, 0.55])
def test_rule_6_still_answers_after_a_forged_own_alarm(make, ts):
    a = _was_active(make)
    mode, out, events = step(a, 0.6, inbox=[alarm(2, 0, ts)])  # later than any own alarm
    assert (mode, out, events) == (Mode.NORMAL, [], [])
    assert a.rejected == 1
    mode, out, events = step(a, 0.7, inbox=[alarm(2, 0, 0.1)])  # the genuine stale alarm
    assert out == [clear(0, 0, 0.7)]
    assert kinds(events) == ["resent_clear"]


def test_forged_rising_timestamps_do_not_hold_an_agent_passive(make):
    a = make(1, ProtocolParams())
    step(a, 0.0)
    for k in range(1, 100):  # 10 s of forged alarms, each "newer" than the last
        t = round(k * DT, 10)
        mode, out, _ = step(a, t, inbox=[alarm(9, 5, 1e9 + k), alarm(9, 6, t * 1e3 + 10.0)])
        assert mode == Mode.NORMAL
        assert all(m.origin == 1 for m in out)  # only its own heartbeats
    assert a.rejected == 2 * 99


def test_forged_alarms_within_the_horizon_stop_holding_once_they_stop(make):
    # A forger that stays within the horizon looks like a detector; once it stops, the agent
    # is Normal after the expiry, and the origin's genuine messages win within the horizon.
    horizon = ProtocolParams().timestamp_horizon
    a = make(1, ProtocolParams())
    step(a, 0.0)
    for k in range(1, 50):
        t = round(k * DT, 10)
        inbox = [alarm(9, 5, t + horizon)]
        if k % 10 == 0:
            inbox.append(clear(5, 5, t))  # the origin's genuine heartbeat: older, discarded
        assert step(a, t, inbox=inbox)[0] == Mode.PASSIVE
    stop = 4.9
    t = stop
    while a.mode == Mode.PASSIVE:
        t = round(t + DT, 10)
        step(a, t)
    assert t <= stop + EXPIRY + 1e-9
    late = round(stop + horizon + DT, 10)
    mode, out, _ = step(a, late, inbox=[alarm(5, 5, late)])  # newer than every forgery
    assert mode == Mode.PASSIVE
    assert out == [alarm(1, 5, late)]


# --------------------------------------------------------------------------------------------
# floods of fake origins


def test_memory_bounded_under_a_flood_of_fake_origins(make):
    a = make(1, ProtocolParams())
    bound = ProtocolParams().origin_bound()
    step(a, 0.0)
    n = 10**5
    for k, t in enumerate((0.1, 0.2)):
        flood = [alarm(2, 1000 + k * n + i, t - 0.05) for i in range(n)]
        mode, out, _ = step(a, t, inbox=flood)
        assert mode == Mode.PASSIVE
        assert remembered(a) <= bound
        assert len(out) <= bound  # forwards bounded by max_accepted
    assert a.evicted == bound  # the second flood's accepted origins evicted the first's
    assert a.rejected == 2 * (n - bound)


@pytest.mark.parametrize("present", [True, False])
def test_per_step_work_of_a_flood_is_bounded(make, present):
    params = ProtocolParams(max_origins=256, max_accepted=128)
    a = make(1, params)
    step(a, 0.0)
    step(a, 0.1, inbox=[alarm(5, 5, 0.05)])  # a genuine alarm, refreshed every second
    evicted = rejected = 0
    for k in range(2, 60):
        t = round(k * DT, 10)
        flood = [Message(2, 100 + 1000 * k + i, t - 0.05, present) for i in range(1000)]
        if k % 10 == 0:
            flood.insert(0, alarm(5, 5, t - 0.05))
        mode, out, _ = step(a, t, inbox=flood)
        assert remembered(a) <= 256  # the records (and the scans over them) stay bounded
        assert len(out) <= 128 + 1  # accepted messages and the agent's own
        assert a.evicted - evicted <= 128  # evictions per step bounded by the acceptances
        assert a.rejected - rejected >= 1000 - 128
        evicted, rejected = a.evicted, a.rejected
        assert mode == Mode.PASSIVE
    assert a.evicted > 0
    if not present:  # fake clears evict records without alarm first: the alarm stays
        assert a.alarmed_origins == [5]


def test_eviction_takes_tombstones_then_clears_then_the_oldest_alarm(make):
    a = make(1, ProtocolParams(max_origins=3))
    step(a, 0.0)
    step(a, 0.1, inbox=[alarm(5, 5, 0.1), clear(6, 6, 0.1)])
    step(a, 0.2, inbox=[alarm(7, 7, 0.2)])
    step(a, 0.3, inbox=[alarm(8, 8, 0.3)])  # full: the clear of 6 goes
    assert sorted(a.records) == [5, 7, 8] and a.evicted == 1
    step(a, 0.4, inbox=[alarm(9, 9, 0.4)])  # only alarms: the one received first (5) goes
    assert sorted(a.records) == [7, 8, 9] and a.evicted == 2
    step(a, 0.5, inbox=[alarm(10, 10, 0.5), alarm(11, 11, 0.5)])  # ties on time: smaller id
    assert sorted(a.records) == [9, 10, 11] and a.evicted == 4


def test_negative_and_huge_origin_ids_rejected(make):
    a = make(1, ProtocolParams())
    step(a, 0.0)
    mode, out, _ = step(a, 0.1, inbox=[alarm(2, -1, 0.05), alarm(2, -2, 0.05),
                                       alarm(2, 2**31, 0.05), alarm(2, 2**40, 0.05)])  # fmt: skip
    assert (mode, out, a.records, a.rejected) == (Mode.NORMAL, [], {}, 4)


def _flood_swarm(n, per, steps, params):
    """A BatchProtocol of ``n`` agents, each flooded with ``per`` messages of random fake
    origins a step; yields the protocol and each step's modes, messages and events."""
    batch = BatchProtocol(n, params)
    rng = np.random.default_rng(3)
    none = np.zeros(n + 1, dtype=np.int64)
    start = np.arange(n + 1, dtype=np.int64) * per
    for k in range(steps):
        t = round(k * DT, 10)
        m = n * per
        msgs = MessageBatch(
            np.zeros(m, dtype=np.int64), rng.integers(n, 10**6, size=m),
            t - rng.random(m), rng.random(m) < 0.5,
        )  # fmt: skip
        yield batch, batch.step(t, none, np.zeros((0, 3)), Inbox(start, msgs), D_E1, D_E2)


def test_batch_tables_bounded_under_a_flood_of_every_agent():
    # The batch tables of a whole swarm, each agent flooded with its own fake origins: every
    # row stays within the bound, and the table width with it.
    params = ProtocolParams(max_origins=64, max_accepted=32)
    for batch, (_, sent, _) in _flood_swarm(40, 3000, 30, params):
        assert (batch.tables.live + batch.tombstones.live).max() <= 64
        assert np.bincount(sent.sender, minlength=40).max() <= 32 + 1
    assert batch.tables.capacity <= 256 and batch.tombstones.capacity <= 256
    assert batch.state.evicted.min() > 0 and batch.state.rejected.min() > 0


def test_tombstone_rows_held_only_where_records_expire():
    # 300 agents; agents 0..9 hear one clear of origin 290 + a at t = 0, the others nothing.
    # Their records expire after origin_expiry and leave tombstones: only those ten agents
    # hold tombstone rows, and give them back once the tombstones are older than
    # ``tombstone``; the other agents never hold one.
    n = 300
    params = ProtocolParams(origin_expiry=2.0, tombstone=5.0)
    batch = BatchProtocol(n, params)
    none = np.zeros(n + 1, dtype=np.int64)
    heard = np.zeros(n + 1, dtype=np.int64)
    heard[1:11] = np.arange(1, 11)
    heard[11:] = 10
    first = MessageBatch(np.zeros(10, dtype=np.int64), 290 + np.arange(10),
                         np.zeros(10), np.zeros(10, dtype=bool))  # fmt: skip
    silent = MessageBatch(*(np.zeros(0, dtype=d) for d in (np.int64, np.int64, float, bool)))
    held = {}
    restored = None
    for k in range(80):
        t = round(k * DT, 10)
        inbox = Inbox(heard, first) if k == 0 else Inbox(none, silent)
        out = batch.step(t, none, np.zeros((0, 3)), inbox, D_E1, D_E2)
        held[k] = (batch.tombstones.rows_held, [batch.tombstones.timestamps(a) for a in range(n)])
        if restored is not None:  # the checkpoint of older tables goes on deciding alike
            again = restored.step(t, none, np.zeros((0, 3)), inbox, D_E1, D_E2)
            assert [restored.tombstones.timestamps(a) for a in range(n)] == held[k][1]
            assert again[0].tolist() == out[0].tolist()
            assert [[c.tolist() for c in vars(x).values() if c is not None] for x in again[1:]] == [
                [c.tolist() for c in vars(x).values() if c is not None] for x in out[1:]
            ]
        if k == 40:  # a checkpoint whose tombstones are tables of a row an agent
            tb = batch.tombstones
            old = OriginTables(n, tb.capacity)
            old.keys[tb.agent], old.ts[tb.agent] = tb.keys, tb.ts
            old.live, old.min_recv = tb.live, tb.min_recv
            checkpoint = copy.copy(batch)
            checkpoint.tombstones = old
            restored = pickle.loads(pickle.dumps(checkpoint))
            assert isinstance(restored.tombstones, Tombstones)
    assert batch.tables.records(3) == {} and held[10][0] == 0
    rows, tombs = held[40]  # expired at 2 s (3 s: its expiry step after the one as a clear)
    assert rows == 10 and len(batch.tombstones.agent) < n
    assert tombs[:10] == [{290 + a: 0.0} for a in range(10)] and not any(tombs[10:])
    assert held[79] == (0, [{}] * n)  # older than 5 s: dropped, and the rows given back
    assert (batch.tombstones.row == -1).all()


def _tombstone_arrays(tb: Tombstones) -> list:
    return [a.copy() for a in (tb.row, tb.agent, tb.keys, tb.ts, tb.used, tb.live, tb.min_recv)]


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_tombstone_room_check_skips_exactly_the_steps_that_change_nothing(seed):
    # Tombstones.ensure_room skips its numpy passes where its one-pass check says they
    # change nothing: on random pools (rows held or free, live or not, nearly full, more
    # than 64 rows mostly free) the full passes leave every array as it was exactly where
    # the check says so, and change something (a row given or taken back, a pool resized,
    # a row rebuilt or the table grown) everywhere else.
    from shoal.onboard.batch.tables import MAX_LOAD, _tombstones_settled

    rng = np.random.default_rng(seed)
    n, cap = int(rng.integers(1, 120)), 8
    rows = int(rng.integers(0, 2 * n + 2))
    tb = Tombstones(n, cap)
    if rows:
        tb._resize(rows)
    holders = rng.permutation(n)[: int(rng.integers(0, min(n, rows) + 1))]
    for r, a in enumerate(holders):
        tb.agent[r], tb.row[a] = a, r
        tb.used[r] = int(rng.integers(1, cap))
        tb.live[a] = int(rng.integers(1, tb.used[r] + 1)) if rng.random() < 0.97 else 0
    # bounds only where a row is held, or also elsewhere (a row to give)
    where = (tb.row >= 0) | (rng.random(n) < 0.02 * int(rng.integers(0, 2)))
    bound = np.where(where & (rng.random(n) < 0.5), rng.integers(0, 4, n), 0).astype(np.int64)
    before = _tombstone_arrays(tb)
    settled = _tombstones_settled(tb.agent, tb.row, tb.live, bound, tb.used, MAX_LOAD * cap)
    full = copy.deepcopy(tb)
    full.make_rows(bound)
    after = _tombstone_arrays(full)
    same = all(
        x.shape == y.shape and np.array_equal(x, y) for x, y in zip(before, after, strict=True)
    )
    assert settled == same
    tb.ensure_room(bound)
    assert all(np.array_equal(x, y) for x, y in zip(_tombstone_arrays(tb), after, strict=True))


def _mixed_traffic(n, steps, params, events=True):
    """A BatchProtocol of ``n`` agents under traffic that needs every kind of room: a few
    agents flooded with fake origins (the origin tables grow), clears that expire into
    tombstones (rows given and taken back), quiet steps; yields each step's output."""
    batch = BatchProtocol(n, params, events)
    rng = np.random.default_rng(11)
    none = np.zeros(n + 1, dtype=np.int64)
    for k in range(steps):
        t = round(k * DT, 10)
        per = np.zeros(n, dtype=np.int64)
        if k % 7 < 3:  # some agents hear some messages
            heard = rng.choice(n, size=n // 4, replace=False)
            per[heard] = rng.integers(1, 6 if k < 20 else 60, size=heard.size)
        start = np.concatenate([[0], np.cumsum(per)])
        m = int(start[-1])
        msgs = MessageBatch(
            np.zeros(m, dtype=np.int64), rng.integers(n, n + 400, size=m),
            t - rng.random(m), rng.random(m) < 0.3,
        )  # fmt: skip
        yield batch, batch.step(t, none, np.zeros((0, 3)), Inbox(start, msgs), D_E1, D_E2)


def test_room_checks_in_one_call_decide_as_the_separate_ones(monkeypatch):
    # A small swarm checks the room of a step in one call (room_settled) and makes room only
    # where it finds it needed: every step's modes, messages and events, and the tables and
    # tombstones, are those of the separate checks (ensure_capacity, expiring, ensure_room);
    # the run takes each way: nothing to do, tombstone rows only, the full passes.
    import shoal.onboard.batch.protocol as protocol_module

    params = ProtocolParams(max_origins=48, max_accepted=24, origin_expiry=1.5, tombstone=4.0)

    def run():
        out = []
        for last, (modes, sent, ev) in _mixed_traffic(60, 120, params):
            out.append((modes.tolist(), [c.tolist() for c in vars(sent).values() if c is not None],
                        [c.tolist() for c in vars(ev).values()]))  # fmt: skip
            batch = last
        tables = [batch.tables.records(a) for a in range(60)]
        tombs = [batch.tombstones.timestamps(a) for a in range(60)]
        return out, tables, tombs, [c.tolist() for c in batch.state], batch.tables.capacity

    ways = collections.Counter()
    real_settled, real_rows = protocol_module.room_settled, Tombstones.make_rows
    real_capacity = OriginTables.ensure_capacity

    def settled(*args):
        ok, bound = real_settled(*args)
        ways["settled" if ok else "checked"] += 1
        return ok, bound

    def rows(self, bound):
        ways["rows"] += 1
        return real_rows(self, bound)

    def capacity(self, inbox, most):
        ways["full"] += 1
        return real_capacity(self, inbox, most)

    monkeypatch.setattr(protocol_module, "room_settled", settled)
    monkeypatch.setattr(Tombstones, "make_rows", rows)
    monkeypatch.setattr(OriginTables, "ensure_capacity", capacity)
    one_call = run()
    assert ways["settled"] > 0 and ways["full"] > 0 and ways["rows"] > ways["full"]
    monkeypatch.setattr(protocol_module, "parallel_for", lambda rows, scale=1: True)
    ways.clear()
    assert run() == one_call
    assert ways["settled"] == ways["checked"] == 0 and ways["full"] == 120
    assert one_call[4] > 8  # the origin tables grew


def _traffic_outputs(params, events=True, steps=80):
    """Every step's modes and messages of :func:`_mixed_traffic` (60 agents), then the origin
    tables, tombstones and agent state after it, and the number of events reported."""
    out, logged = [], 0
    for last, (modes, sent, ev) in _mixed_traffic(60, steps, params, events):
        out.append((modes.tolist(), [c.tolist() for c in vars(sent).values() if c is not None]))
        logged += len(ev)
        batch = last
        tb = batch.tombstones
        rowless = tb.row < 0  # an agent without a tombstone row holds none
        assert not tb.live[rowless].any() and np.isinf(tb.min_recv[rowless]).all()
    tables = [batch.tables.records(a) for a in range(60)]
    tombs = [batch.tombstones.timestamps(a) for a in range(60)]
    return out, tables, tombs, [c.tolist() for c in batch.state], logged


@pytest.mark.parametrize("parallel", [False, True])
def test_without_events_the_protocol_decides_as_with_them(monkeypatch, parallel):
    # Without events the protocol's kernel hands back only the modes and the messages (its
    # serial or its parallel variant): every step's modes, messages, tables and state are
    # those of the same protocol with events, and its events are empty.
    if parallel:
        monkeypatch.setattr(shoal_jit, "PARALLEL_MIN", 1)
    params = ProtocolParams(max_origins=48, max_accepted=24, origin_expiry=1.5, tombstone=4.0)
    *with_events, logged = _traffic_outputs(params, True)
    *without, none = _traffic_outputs(params, False)
    assert without == with_events
    assert logged > 0 and none == 0


def test_the_protocol_kernels_parallel_variant_decides_as_the_serial_one(monkeypatch):
    # The same traffic through the protocol's parallel variant: the same outputs, tables and
    # tombstones. An agent whose tombstone row is taken back keeps no oldest tombstone (its
    # expiry would scan the pool's first row, another agent's, through its empty row).
    params = ProtocolParams(max_origins=48, max_accepted=24, origin_expiry=1.5, tombstone=4.0)
    serial = _traffic_outputs(params, steps=120)
    monkeypatch.setattr(shoal_jit, "PARALLEL_MIN", 1)
    assert _traffic_outputs(params, steps=120) == serial


def test_expiring_parallel_variant_counts_as_the_serial_one():
    # expiring runs parallel only from EXPIRY_SCALE * PARALLEL_MIN rows (no flood test here
    # reaches it): both variants count the same on rows skipped, scanned and mixed.
    from shoal.onboard.batch.tables import EXPIRY_SCALE, expiring

    assert EXPIRY_SCALE * shoal_jit.PARALLEL_MIN >= 10_000
    rng = np.random.default_rng(7)
    n, cap = 3000, 16
    keys = np.where(rng.random((n, cap)) < 0.6, rng.integers(0, n, (n, cap)), -1).astype(np.int32)
    pres = rng.random((n, cap)) < 0.2
    recv = rng.random((n, cap)) * 10.0
    min_recv = np.where(rng.random(n) < 0.5, recv.min(axis=1), np.inf)
    serial = expiring.serial(keys, pres, recv, min_recv, 5.0)
    assert serial.sum() > 0 and (serial == 0).sum() > n // 2
    assert np.array_equal(expiring.parallel(keys, pres, recv, min_recv, 5.0), serial)
    assert np.array_equal(expiring(keys, pres, recv, min_recv, 5.0), serial)


def test_flooded_swarm_parallel_kernel_gives_the_serial_one(monkeypatch):
    import shoal.jit

    params = ProtocolParams(max_origins=16, max_accepted=8, origin_expiry=1.2)

    def run():
        out = []
        for last, (modes, sent, ev) in _flood_swarm(24, 200, 40, params):
            out.append((modes.tolist(), [c.tolist() for c in vars(sent).values() if c is not None],
                        [c.tolist() for c in vars(ev).values()]))  # fmt: skip
            batch = last
        tables = [batch.tables.records(a) for a in range(24)]
        tombs = [batch.tombstones.timestamps(a) for a in range(24)]
        return out, tables, tombs, [c.tolist() for c in batch.state]

    serial = run()
    monkeypatch.setattr(shoal.jit, "PARALLEL_MIN", 1)
    assert run() == serial


def test_protection_parameters_validated():
    for bad in ({"tombstone": 0.0}, {"timestamp_horizon": -1.0}, {"max_origins": 0},
                {"max_accepted": 0}):  # fmt: skip
        with pytest.raises(ValueError):
            ProtocolParams(**bad)
    p = ProtocolParams(tombstone=None, timestamp_horizon=None, max_origins=10)
    assert (p.origin_bound(5000), p.accept_bound(), ProtocolParams().origin_bound(5000)) == (
        10, 10, 5000,
    )  # fmt: skip


# --------------------------------------------------------------------------------------------
# both engines decide alike on hostile streams

AGENT = 3
_TS = st.one_of(
    st.sampled_from([math.inf, -math.inf, math.nan, 1e9, -1e9]),
    st.floats(-8.0, 8.0, allow_nan=False),  # relative to now (see _stream)
)
_MSG = st.tuples(
    st.sampled_from([AGENT, 1, 2, 4, 5, 6, -1, 2**31]),  # own id, others, out of range
    _TS,
    st.booleans(),
    st.booleans(),  # timestamp absolute (True) or relative to now
)
_STEP = st.tuples(
    st.sampled_from([1, 1, 1, 5, 30, 700]),  # control periods since the last step
    st.sampled_from([(), (), (5.0,), (9.0,)]),  # interferer distances
    st.lists(_MSG, max_size=8),
)
_PARAMS = st.builds(
    dict,
    tombstone=st.sampled_from([None, 0.5, 2.0, 60.0]),
    timestamp_horizon=st.sampled_from([None, 0.0, 0.5, 5.0]),
    max_origins=st.sampled_from([None, 1, 2, 4]),
    max_accepted=st.sampled_from([None, 1, 3]),
    origin_expiry=st.sampled_from([3.0, 1.2]),
)


def _expired_last(events):
    """Events in decision order, with the expiries (an unordered set) sorted."""
    rest = [e for e in events if e.kind != "expired"]
    return rest, sorted((e.origin, e.timestamp) for e in events if e.kind == "expired")


@settings(max_examples=150, deadline=None)
@given(params=_PARAMS, steps=st.lists(_STEP, min_size=1, max_size=25))
def test_both_engines_decide_alike_on_hostile_streams(params, steps):
    p = ProtocolParams(heartbeat_period=1.0, **params)
    ref, bat = AlarmProtocol(AGENT, p), KernelProtocol(AGENT, p)
    k = 0
    for periods, dist, raw in steps:
        k += periods
        t = round(k * DT, 10)
        inbox = [
            Message(2, o, ts if absolute else round(t + ts, 10), pr) for o, ts, pr, absolute in raw
        ]
        r, b = step(ref, t, dist, inbox), step(bat, t, dist, inbox)
        assert r[0] == b[0]  # mode
        assert r[1] == b[1]  # messages, in send order
        assert _expired_last(r[2]) == _expired_last(b[2])
        assert ref.records == bat.records
        assert ref.tombstones == bat.tombstones
        assert (ref.rejected, ref.evicted) == (bat.rejected, bat.evicted)
