"""The alarm protocol of every agent in one compiled step.

Mirrors :class:`shoal.onboard.protocol.AlarmProtocol` (one per agent on the reference path), rule by
rule; the rules are numbered as in that module's docstring, and the same ``rule N`` comment
stands at the matching branch on both sides:

=====================================  =================================================
reference (:mod:`shoal.onboard.protocol`)      here
=====================================  =================================================
``AlarmProtocol.step``                 :meth:`BatchProtocol.step`, :func:`protocol_step`
``AlarmProtocol._receive``             :func:`_receive` (rules 2, 4, 5), :func:`_receive_own`
                                       (rule 6)
``AlarmProtocol._believable``          :func:`_believable`
``AlarmProtocol._evict``               :func:`_evict`
``AlarmProtocol._send_alarm``          :func:`_send_alarm`
``AlarmProtocol._expire``              :func:`_expire` (rule 8, tombstones)
the heartbeat in ``step``              :func:`_heartbeat` (rule 7)
``AlarmProtocol.mode``                 :func:`_mode`
``AlarmProtocol.records``              :class:`~shoal.onboard.batch.tables.OriginTables`
``AlarmProtocol.tombstones``           :class:`~shoal.onboard.batch.tables.Tombstones`
=====================================  =================================================

The rule set (``ProtocolParams.rules``) enters :func:`protocol_step` as its argument
``robust`` (False: ``paper``), read where the reference reads ``params.rules``: in rule 2
(:func:`_receive`), around rules 7 and 8, and for the age limit.

The per-agent state is :class:`AgentState`, the records an
:class:`~shoal.onboard.batch.tables.OriginTables`, the tombstones a
:class:`~shoal.onboard.batch.tables.Tombstones`. Eviction takes the same entry as the reference's
(the minimum of the same key, by a scan of the row), so both engines decide alike also when
an agent's records and tombstones reach ``max_origins``.
Each agent writes its messages and events into slots of its own (at most one message per inbox
row plus two, at most one event per inbox row and record plus two), compacted at the end.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from shoal.boundary import Inbox, MessageBatch, Mode, ProtocolEvents
from shoal.jit import jit, load_cached, load_twin, parallel_for, prange
from shoal.onboard.batch.tables import (
    DELETED,
    EMPTY,
    EXPIRY_SCALE,
    MAX_LOAD,
    OriginTables,
    Tombstones,
    expiring,
    free_slot,
    lookup,
    room_settled,
)
from shoal.onboard.equations import norm3
from shoal.onboard.params import ProtocolParams
from shoal.onboard.protocol import ORIGIN_ID_LIMIT

__all__ = ["AgentState", "BatchProtocol", "protocol_step"]

_NORMAL, _ACTIVE, _PASSIVE = int(Mode.NORMAL), int(Mode.ACTIVE), int(Mode.PASSIVE)
# event codes: indices into shoal.boundary.EVENT_KINDS
_STORED, _REFRESHED, _CLEARED, _DISCARDED, _EXPIRED, _RESENT = range(6)
#: Tolerance of the heartbeat comparison, s (the reference uses the same).
_HEARTBEAT_EPS = 1e-9


class AgentState(NamedTuple):
    """The protocol state of N agents (the scalar fields of AlarmProtocol), arrays (N,)."""

    active: NDArray[np.bool_]  #: in Active mode
    last_sent: NDArray[np.float64]  #: time of the last message sent, s
    last_alarm: NDArray[np.float64]  #: time of the last own alarm sent, s
    answered: NDArray[np.float64]  #: timestamp of the newest own alarm answered (rule 6), s
    n_present: NDArray[np.int64]  #: records holding an alarm
    rejected: NDArray[np.int64]  #: messages dropped by the protections (AlarmProtocol.rejected)
    evicted: NDArray[np.int64]  #: records and tombstones evicted (AlarmProtocol.evicted)

    @classmethod
    def zeros(cls, n: int) -> AgentState:
        return cls(
            np.zeros(n, dtype=bool), np.full(n, -np.inf), np.full(n, -np.inf),
            np.full(n, -np.inf), np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64),
            np.zeros(n, dtype=np.int64),
        )  # fmt: skip


# The kernels take every array as an argument of its own: numba's parallel loops lose writes
# to arrays reached through a tuple, so no tuple of arrays enters a prange body. Names:
# ``active .. evicted`` are the AgentState fields, ``keys .. min_recv`` the
# OriginTables.arrays of the records, ``tkeys, tts, tused`` the agent's row of the
# tombstones' keys, ts and used (a view of one row, (1, C) and (1,), or of none, (0, C) and
# (0,), where the agent has no row: index 0), ``tlive, tmin`` the tombstones' live and
# min_recv (N,), ``oo, ot, op`` the message slots (origin, timestamp, present) and
# ``ek, eo, et`` the event slots (kind, origin, timestamp).


@jit(inline="always")
def _put(oo, ot, op, w, origin, timestamp, present):
    """Message ``(origin, timestamp, present)`` into slot ``w``; returns the next slot."""
    oo[w], ot[w], op[w] = origin, timestamp, present
    return w + 1


@jit(inline="always")
def _log(ek, eo, et, e, want, kind, origin, timestamp):
    """Event into slot ``e`` when events are wanted; returns the next slot."""
    if want:
        ek[e], eo[e], et[e] = kind, origin, timestamp
        return e + 1
    return e


@jit(inline="always")
def _by_origin(ek, eo, et, first, end):
    """Event slots ``first`` to ``end - 1`` sorted by origin (an insertion sort: one step's
    expiries of one agent are few), so that their order is the origins', not the order of
    the hash table's slots, which depends on the table's capacity and its ids."""
    for x in range(first + 1, end):
        k, o, t = ek[x], eo[x], et[x]
        y = x - 1
        while y >= first and eo[y] > o:
            ek[y + 1], eo[y + 1], et[y + 1] = ek[y], eo[y], et[y]
            y -= 1
        ek[y + 1], eo[y + 1], et[y + 1] = k, o, t


@jit(inline="always")
def _believable(a, time, o, t, horizon, oldest):
    """Whether agent ``a`` may take message ``(origin o, timestamp t)`` at ``time``
    (AlarmProtocol._believable): a finite timestamp, an origin id in range and, for another
    origin, a timestamp at most ``horizon`` s ahead of ``time`` and not older than ``oldest``
    s (now minus ``tombstone``)."""
    if not np.isfinite(t) or o < 0 or o >= ORIGIN_ID_LIMIT:
        return False
    if o == a:
        return True
    return not (t > time + horizon or t < oldest)


@jit(inline="always")
def _receive_own(a, time, t, pr, budget, active, last_alarm, answered, rejected,
                 oo, ot, op, w, ek, eo, et, e, want):  # fmt: skip
    """Agent ``a`` receives a message naming itself as origin (AlarmProtocol._receive, rule
    6); returns the next message and event slots and the acceptances left this step."""
    if not pr:
        return w, e, budget  # our own clear: nothing to do
    if t > last_alarm[a]:
        rejected[a] += 1  # we sent no alarm that late: not ours
        return w, e, budget
    # rule 6: our own alarm still circulating while we no longer alarm
    if not active[a] and t > answered[a]:
        if budget <= 0:
            rejected[a] += 1
            return w, e, budget
        answered[a] = t
        w = _put(oo, ot, op, w, a, time, False)
        e = _log(ek, eo, et, e, want, _RESENT, a, time)
        budget -= 1
    return w, e, budget


@jit(inline="always")
def _receive(
    a, time, o, t, pr, most, budget, n_present, rejected, evicted,
    keys, ts, pres, recv, used, live, min_recv, tkeys, tts, tlive,
    oo, ot, op, w, ek, eo, et, e, want, robust,
):  # fmt: skip
    """Agent ``a`` receives message ``(origin o, timestamp t, present pr)`` of another origin
    at ``time`` (AlarmProtocol._receive); ``most`` is the ``max_origins`` bound, ``budget``
    the acceptances left this step, ``robust`` the rule set (False: ``paper``). Returns the
    next message and event slots and the budget.
    (At most 30 arguments: a longer call compiles to a ``*args`` call numba cannot inline.)"""
    mask = keys.shape[1] - 1
    s = lookup(keys, a, o, mask)
    if s >= 0 and t <= ts[a, s]:
        # rule 5: per origin the greater timestamp wins; a duplicate or older one is discarded
        return w, _log(ek, eo, et, e, want, _DISCARDED, o, t), budget
    g = -1  # the origin's tombstone slot
    if s < 0 and tkeys.shape[0] > 0:
        g = lookup(tkeys, np.int64(0), o, tkeys.shape[1] - 1)  # row 0 as int64: one signature
        if g >= 0 and t <= tts[0, g]:
            # rule 5, against the tombstone of a forgotten record
            return w, _log(ek, eo, et, e, want, _DISCARDED, o, t), budget
    if budget <= 0:
        rejected[a] += 1
        return w, e, budget
    budget -= 1
    if s < 0:
        if g >= 0:
            tkeys[0, g] = DELETED
            tlive[a] -= 1
        elif live[a] + tlive[a] >= most:
            _evict(a, keys, ts, pres, recv, live, n_present, tkeys, tts, tlive, evicted)
        s = free_slot(keys, a, o, mask)
        if keys[a, s] == EMPTY:
            used[a] += 1
        keys[a, s] = o
        live[a] += 1
        was_present = False
        known = False
    else:
        was_present = pres[a, s]
        known = True
    ts[a, s] = t
    pres[a, s] = pr
    recv[a, s] = time
    min_recv[a] = min(min_recv[a], time)
    if pr:
        refresh = known and was_present
        if refresh and not robust:
            # rule 2 (paper): the stored name is known: newer timestamp kept, not forwarded
            return w, _log(ek, eo, et, e, want, _REFRESHED, o, t), budget
        # rule 2: a new or refreshed alarm is stored and forwarded once
        if not was_present:
            n_present[a] += 1
        w = _put(oo, ot, op, w, o, t, True)
        e = _log(ek, eo, et, e, want, _REFRESHED if refresh else _STORED, o, t)
    elif was_present:
        # rule 4: a newer clear erases the stored alarm and is forwarded once
        n_present[a] -= 1
        w = _put(oo, ot, op, w, o, t, False)
        e = _log(ek, eo, et, e, want, _CLEARED, o, t)
    return w, e, budget


@jit
def _evict(a, keys, ts, pres, recv, live, n_present, tkeys, tts, tlive, evicted):
    """Make room for one origin in agent ``a``'s rows (AlarmProtocol._evict): drop the
    tombstone with the oldest timestamp, else the record least recently received, records
    without alarm first (ties: the smaller origin id). ``tkeys``, ``tts``: the agent's
    tombstone row (index 0), which it has where ``tlive[a] > 0``."""
    evicted[a] += 1
    best = -1
    if tlive[a] > 0:
        for g in range(tkeys.shape[1]):
            k = tkeys[0, g]
            if k < 0:
                continue
            if (
                best < 0
                or tts[0, g] < tts[0, best]
                or (tts[0, g] == tts[0, best] and k < tkeys[0, best])
            ):
                best = g
        tkeys[0, best] = DELETED
        tlive[a] -= 1
        return
    for s in range(keys.shape[1]):
        k = keys[a, s]
        if k < 0:
            continue
        if best < 0:
            best = s
            continue
        pb, ps = pres[a, best], pres[a, s]
        if ps != pb:
            if pb:  # a record without alarm goes first
                best = s
        elif recv[a, s] < recv[a, best] or (recv[a, s] == recv[a, best] and k < keys[a, best]):
            best = s
    if pres[a, best]:
        n_present[a] -= 1
    keys[a, best] = DELETED
    live[a] -= 1


@jit(inline="always")
def _send_alarm(a, time, last_alarm, oo, ot, op, w):
    """Own alarm into slot ``w`` (AlarmProtocol._send_alarm); returns the next slot."""
    last_alarm[a] = time
    return _put(oo, ot, op, w, a, time, True)


@jit(inline="always")
def _drop_resent_clear(a, w0, w, e0, e, oo, ot, op, ek, eo, et, want):
    """Remove this step's resent own clear (rule 6) from the agent's slots: a new alarm
    supersedes it (it would carry the alarm's timestamp and make receivers discard the alarm
    as a duplicate). Returns the next message and event slots."""
    w2 = w0
    for x in range(w0, w):
        if oo[x] != a:
            w2 = _put(oo, ot, op, w2, oo[x], ot[x], op[x])
    e2 = e0
    if want:
        for x in range(e0, e):
            if ek[x] != _RESENT:
                e2 = _log(ek, eo, et, e2, want, ek[x], eo[x], et[x])
    return w2, e2


@jit(inline="always")
def _expire(a, time, expiry, oldest, n_present, keys, ts, pres, recv, live, min_recv,
            tkeys, tts, tused, tlive, tmin, ek, eo, et, e, want):  # fmt: skip
    """Rule 8 (robust only): agent ``a``'s records not refreshed for ``expiry`` s
    (AlarmProtocol._expire);
    a record that leaves becomes a tombstone unless its timestamp is older than ``oldest`` s,
    and such tombstones are dropped. ``tkeys``, ``tts``, ``tused``: the agent's tombstone row
    (index 0), which it has where a record may expire (:meth:`Tombstones.ensure_room
    <shoal.onboard.batch.tables.Tombstones.ensure_room>`) or it holds tombstones. Returns the
    next event slot."""
    limit = time - expiry
    if min_recv[a] <= limit:  # some record may be old enough
        low = np.inf
        tmask = tkeys.shape[1] - 1
        e_first = e
        for s in range(keys.shape[1]):
            if keys[a, s] < 0:
                continue
            if recv[a, s] > limit:
                low = min(low, recv[a, s])
                continue
            if pres[a, s]:
                # the alarm stays one more period as a record without alarm
                pres[a, s] = False
                recv[a, s] = time
                n_present[a] -= 1
                low = min(low, time)
                e = _log(ek, eo, et, e, want, _EXPIRED, keys[a, s], ts[a, s])
            else:
                o = keys[a, s]
                keys[a, s] = DELETED
                live[a] -= 1
                # its timestamp stays as a tombstone, so late copies are not re-accepted
                if not ts[a, s] < oldest:
                    # row 0 and the key as int64, as every other call: one signature
                    g = free_slot(tkeys, np.int64(0), np.int64(o), tmask)
                    if tkeys[0, g] == EMPTY:
                        tused[0] += 1
                    tkeys[0, g] = o
                    tts[0, g] = ts[a, s]
                    tlive[a] += 1
                    tmin[a] = min(tmin[a], ts[a, s])
        min_recv[a] = low
        _by_origin(ek, eo, et, e_first, e)
    if tmin[a] < oldest:
        # tombstones older than any delivery: messages that old are dropped anyway
        low = np.inf
        for g in range(tkeys.shape[1]):
            if tkeys[0, g] < 0:
                continue
            if tts[0, g] < oldest:
                tkeys[0, g] = DELETED
                tlive[a] -= 1
            else:
                low = min(low, tts[0, g])
        tmin[a] = low
    return e


@jit(inline="always")
def _heartbeat(a, time, period, robust, active, last_sent, last_alarm, oo, ot, op, w0, w):
    """Rule 7 (robust only, ``robust`` False: ``paper``): at least one message per
    ``period``: an Active agent refreshes its alarm, an agent that sent nothing for a period
    sends its own clear. Notes the time of the agent's last message; returns the next slot."""
    # rule 7: heartbeat (robust only)
    if not robust:
        pass
    elif active[a] and time - last_alarm[a] >= period - _HEARTBEAT_EPS:
        w = _send_alarm(a, time, last_alarm, oo, ot, op, w)
    elif w == w0 and time - last_sent[a] >= period - _HEARTBEAT_EPS:
        w = _put(oo, ot, op, w, a, time, False)
    if w > w0:
        last_sent[a] = time
    return w


@jit(inline="always")
def _mode(a, active, n_present):
    """AlarmProtocol.mode of agent ``a``."""
    if active[a]:
        return _ACTIVE
    if n_present[a] > 0:
        return _PASSIVE
    return _NORMAL


@jit
def _compact(start, count, c1, c2, c3):
    """Rows ``start[a] : start[a] + count[a]`` of three columns, concatenated, and the owner
    ``a`` of each row."""
    n = count.size
    total = 0
    for a in range(n):
        total += count[a]
    owner = np.empty(total, dtype=np.int64)
    o1 = np.empty(total, dtype=c1.dtype)
    o2 = np.empty(total, dtype=c2.dtype)
    o3 = np.empty(total, dtype=c3.dtype)
    w = 0
    for a in range(n):
        for k in range(start[a], start[a] + count[a]):
            owner[w], o1[w], o2[w], o3[w] = a, c1[k], c2[k], c3[k]
            w += 1
    return owner, o1, o2, o3


@jit(parallel=True, size_arg=10)
def protocol_step(
    time, d_e1, d_e2, heartbeat, expiry, keep, horizon, most, most_accepted, robust,
    i_start, irel, in_start, in_origin, in_ts, in_present,
    active, last_sent, last_alarm, answered, n_present, rejected, evicted,
    keys, ts, pres, recv, used, live, min_recv, trow, tkeys, tts, tused, tlive, tmin,
    want_events,
):  # fmt: skip
    """One :meth:`AlarmProtocol.step <shoal.onboard.protocol.AlarmProtocol.step>` of every agent.

    Parameters
    ----------
    time : float
        Now, s (every agent's clock).
    d_e1, d_e2 : float
        Escape thresholds d_E1 < d_E2, m (raw distances).
    heartbeat, expiry : float
        ``heartbeat_period`` and ``origin_expiry``, s.
    keep, horizon : float
        ``tombstone`` and ``timestamp_horizon``, s (inf where the parameter is None).
    most, most_accepted : int
        ``max_origins`` and ``max_accepted`` as bounds
        (:meth:`~shoal.onboard.params.ProtocolParams.origin_bound`, ``accept_bound``).
    robust : bool
        The rule set: True ``robust``, False ``paper`` (``ProtocolParams.rules``): no
        forwarded refresh, no heartbeat (``heartbeat`` unused), no expiry (``expiry`` unused)
        and no age limit (``keep`` unused).
    i_start : int64 (N + 1,)
        Offsets of each agent's interferer rows in ``irel``.
    irel : float64 (Q, 3)
        Perceived relative positions of interferers, m.
    in_start : int64 (N + 1,)
        Offsets of each agent's inbox rows.
    in_origin, in_ts, in_present : int64 (M,), float64 (M,) s, bool (M,)
        The inbox, in delivery order within each agent.
    active, last_sent, last_alarm, answered, n_present, rejected, evicted : (N,) arrays
        The :class:`AgentState` fields, updated in place.
    keys, ts, pres, recv, used, live, min_recv
        :attr:`OriginTables.arrays <shoal.onboard.batch.tables.OriginTables.arrays>` of the records,
        updated in place; every row must have room for this step's inserts
        (:meth:`~shoal.onboard.batch.tables.OriginTables.ensure_capacity`).
    trow, tkeys, tts, tused, tlive, tmin
        ``row, keys, ts, used, live, min_recv`` of the
        :class:`~shoal.onboard.batch.tables.Tombstones`, updated in place; every agent with a
        record that may expire must have a row with room for a tombstone per such record
        (:meth:`~shoal.onboard.batch.tables.Tombstones.ensure_room`).
    want_events : bool
        Whether to report events (the decisions are the same without).

    Returns
    -------
    modes : int8 (N,)
    messages : (sender, origin, timestamp, present), (S,) each
        Agent by agent, each agent's in its send order.
    events : (agent, kind, origin, timestamp), (E,) each
        Agent by agent, each agent's in the order it decided them (expiries in slot order).
    """
    n = i_start.size - 1
    out_start = np.empty(n + 1, dtype=np.int64)
    ev_start = np.empty(n + 1, dtype=np.int64)
    out_start[0] = ev_start[0] = 0
    for a in range(n):
        got = in_start[a + 1] - in_start[a]
        out_start[a + 1] = out_start[a] + got + 2
        ev_start[a + 1] = ev_start[a] + (got + live[a] + 2 if want_events else 0)
    oo = np.empty(out_start[n], dtype=np.int64)
    ot = np.empty(out_start[n])
    op = np.empty(out_start[n], dtype=np.bool_)
    ek = np.empty(ev_start[n], dtype=np.int8)
    eo = np.empty(ev_start[n], dtype=np.int64)
    et = np.empty(ev_start[n])
    out_count = np.zeros(n, dtype=np.int64)
    ev_count = np.zeros(n, dtype=np.int64)
    modes = np.empty(n, dtype=np.int8)
    # older timestamps are dropped (protections); under paper no age limit, as no expiry
    oldest = time - keep if robust else -np.inf
    chunks = (n + _AGENTS - 1) // _AGENTS
    for c in prange(chunks):  # one call a chunk of agents: see _agents_step
        a0, a1 = c * _AGENTS, min(n, c * _AGENTS + _AGENTS)
        _agents_step(
            a0, a1, time, d_e1, d_e2, heartbeat, expiry, horizon, oldest, most,
            most_accepted, robust, i_start, irel, in_start, in_origin, in_ts,
            in_present, active, last_sent, last_alarm, answered, n_present, rejected,
            evicted, keys, ts, pres, recv, used, live, min_recv, trow, tkeys, tts,
            tused, tlive, tmin, want_events, out_start, ev_start, oo, ot, op, ek, eo,
            et, out_count, ev_count, modes,
        )  # fmt: skip
    sender, origin, sent_ts, present = _compact(out_start, out_count, oo, ot, op)
    ev_agent, kind, ev_o, ev_t = _compact(ev_start, ev_count, ek, eo, et)
    return modes, (sender, origin, sent_ts, present), (ev_agent, kind, ev_o, ev_t)


#: Agents per call of :func:`_agents_step` in :func:`protocol_step`.
_AGENTS = 64


@jit(simplify=True)  # its helpers' array arguments without reference counting: shoal.jit
def _agents_step(
    a0, a1, time, d_e1, d_e2, heartbeat, expiry, horizon, oldest, most, most_accepted, robust,
    i_start, irel, in_start, in_origin, in_ts, in_present, active, last_sent, last_alarm,
    answered, n_present, rejected, evicted, keys, ts, pres, recv, used, live, min_recv, trow,
    tkeys, tts, tused, tlive, tmin, want_events, out_start, ev_start, oo, ot, op, ek, eo, et,
    out_count, ev_count, modes,
):  # fmt: skip
    """Agents ``a0`` to ``a1`` (excluded) of :func:`protocol_step`, whose arguments these are
    (``oldest`` the oldest timestamp believed; ``out_start`` to ``modes`` its outputs, written
    in place). A function of its own, so that the kernel's parallel loop holds one call and
    numba compiles this body once for both variants; compiled with ``simplify`` (see
    :func:`shoal.jit.jit`), without which the reference counts of the arrays handed to the
    inlined rule helpers took most of its time (about 300 ns a message and 250 ns an agent
    at N = 100)."""
    for a in range(a0, a1):
        w0 = w = out_start[a]
        e0 = e = ev_start[a]
        budget = most_accepted
        ta = trow[a]  # the agent's tombstone row, or none
        lo, hi = (ta, ta + 1) if ta >= 0 else (0, 0)
        tk, tt, tu = tkeys[lo:hi], tts[lo:hi], tused[lo:hi]
        for k in range(in_start[a], in_start[a + 1]):
            o, t, pr = in_origin[k], in_ts[k], in_present[k]
            if not _believable(a, time, o, t, horizon, oldest):
                rejected[a] += 1  # the protections: a message no honest agent sends
            elif o == a:
                w, e, budget = _receive_own(
                    a, time, t, pr, budget, active, last_alarm, answered, rejected,
                    oo, ot, op, w, ek, eo, et, e, want_events,
                )  # fmt: skip
            else:
                w, e, budget = _receive(
                    a, time, o, t, pr, most, budget, n_present, rejected, evicted,
                    keys, ts, pres, recv, used, live, min_recv, tk, tt, tlive,
                    oo, ot, op, w, ek, eo, et, e, want_events, robust,
                )  # fmt: skip

        closest = np.inf  # the closest perceived interferer, m
        for k in range(i_start[a], i_start[a + 1]):
            closest = min(closest, norm3(irel[k, 0], irel[k, 1], irel[k, 2]))
        if not active[a] and closest < d_e1:
            # rule 1: Normal/Passive -> Active, with an alarm broadcast
            active[a] = True
            w, e = _drop_resent_clear(a, w0, w, e0, e, oo, ot, op, ek, eo, et, want_events)
            w = _send_alarm(a, time, last_alarm, oo, ot, op, w)
        elif active[a] and closest > d_e2:
            # rule 3: Active ends with a clear broadcast
            active[a] = False
            w = _put(oo, ot, op, w, a, time, False)

        # rule 8: expiry, then rule 7: heartbeat (robust only; paper has neither)
        if robust:
            e = _expire(a, time, expiry, oldest, n_present, keys, ts, pres, recv, live,
                        min_recv, tk, tt, tu, tlive, tmin, ek, eo, et, e,
                        want_events)  # fmt: skip
        w = _heartbeat(a, time, heartbeat, robust, active, last_sent, last_alarm, oo, ot, op,
                       w0, w)  # fmt: skip
        out_count[a] = w - w0
        ev_count[a] = e - e0
        modes[a] = _mode(a, active, n_present)


_protocol_serial, _protocol_parallel = protocol_step.serial, protocol_step.parallel


@jit
def _quiet_serial(*args):  # pragma: no cover - compiled
    """:func:`protocol_step` without its events (``want_events`` false: four empty arrays),
    which are then not handed to Python (numba boxes every array a kernel returns, about
    1.5 us each)."""
    modes, sent, _ = _protocol_serial(*args)
    return modes, sent


@jit
def _quiet_parallel(*args):  # pragma: no cover - compiled
    """:func:`_quiet_serial` of the parallel variant."""
    modes, sent, _ = _protocol_parallel(*args)
    return modes, sent


#: The events of a step without events (the protocol reports none without ``events``)
_NO_EVENTS = ProtocolEvents.empty()


class BatchProtocol:
    """The alarm protocol of N agents (the batch form of N AlarmProtocol s).

    ``events``: whether :meth:`step` reports protocol events; without them it decides the same.
    """

    def __init__(self, n_agents: int, params: ProtocolParams, events: bool = True) -> None:
        self.n = n_agents
        self.params = params
        self.events = events
        self.state = AgentState.zeros(n_agents)
        self.tables = OriginTables(n_agents)
        self.tombstones = Tombstones(n_agents)
        self._twin = False  # whether _quiet_serial is loaded beside _quiet_parallel

    def __setstate__(self, state: dict) -> None:
        old = state.get("tombstones")
        if isinstance(old, OriginTables):  # a checkpoint's tombstones as a row for every agent
            state["tombstones"] = Tombstones.of_rows(old.keys, old.ts, old.live, old.min_recv)
        state.setdefault("_twin", False)
        self.__dict__.update(state)

    def load_kernels(self) -> None:
        """Load the kernels a run first needs mid-run now (see OriginTables.load_kernels):
        the tables', and under the robust rules (the only ones with expiry) the tombstones'
        and the expiry bound of the room checks."""
        t = self.tables
        t.load_kernels()
        if self.params.rules != "robust":
            return
        self.tombstones.load_kernels()
        for v in ("serial", "parallel") if parallel_for(self.n, EXPIRY_SCALE) else ("serial",):
            load_cached(getattr(expiring, v), t.keys, t.pres, t.recv, t.min_recv, 0.0)

    def stale(self, modes: NDArray[np.int8], time: float, timeout: float) -> NDArray[np.bool_]:
        """``controller.passive_timeout``: which agents (N,) are Passive in ``modes`` with
        their newest stored alarm accepted more than ``timeout`` s before ``time`` (s), the
        comparison of :func:`shoal.onboard.protocol.stale_alarm` on every agent."""
        t = self.tables
        newest = np.where((t.keys >= 0) & t.pres, t.recv, -np.inf).max(axis=1, initial=-np.inf)
        return (modes == _PASSIVE) & (time - newest > timeout)

    @property
    def modes(self) -> NDArray[np.int8]:
        """Every agent's Mode, (N,) int8."""
        st = self.state
        m = np.where(st.n_present > 0, _PASSIVE, _NORMAL).astype(np.int8)
        m[st.active] = _ACTIVE
        return m

    def step(
        self,
        time: float,
        i_start: NDArray[np.int64],
        irel: NDArray[np.float64],
        inbox: Inbox,
        d_e1: float,
        d_e2: float,
    ) -> tuple[NDArray[np.int8], MessageBatch, ProtocolEvents]:
        """Every agent's AlarmProtocol.step: ``i_start`` (N + 1,) and ``irel`` (Q, 3) m the
        perceived interferers by agent, ``inbox`` the messages delivered since the last step.
        Returns the modes (N,), the messages to broadcast and what happened."""
        pp = self.params
        most_accepted = pp.accept_bound(self.n)
        tb, st, t = self.tombstones, self.state, self.tables
        robust = pp.rules == "robust"
        expiry_limit = time - pp.origin_expiry
        settled, bound = False, None
        if robust and not parallel_for(self.n, EXPIRY_SCALE):  # a small swarm's checks at once
            settled, bound = room_settled(
                t.used, inbox.start, inbox.messages.origin, MAX_LOAD * t.capacity,
                most_accepted, t.keys, t.pres, t.recv, t.min_recv, expiry_limit, tb.agent,
                tb.row, tb.live, tb.used, MAX_LOAD * tb.capacity,
            )  # fmt: skip
        if settled:  # the origin tables fit the inbox, the tombstones have their rows
            pass
        elif bound is not None and len(bound) == self.n:  # the origin tables fit the inbox,
            tb.make_rows(bound)  # the tombstones need rows (room_settled's bound: (N,))
        else:
            t.ensure_capacity(inbox, most_accepted)
            if robust:  # a tombstone per record that may expire (paper: none)
                tb.ensure_room(expiring(t.keys, t.pres, t.recv, t.min_recv, expiry_limit))
        msgs = inbox.messages
        inf = float("inf")
        args = (
            time, d_e1, d_e2, pp.heartbeat_period, pp.origin_expiry,
            inf if pp.tombstone is None else pp.tombstone,
            inf if pp.timestamp_horizon is None else pp.timestamp_horizon,
            pp.origin_bound(self.n), most_accepted, robust, i_start, irel,
            inbox.start, np.ascontiguousarray(msgs.origin, dtype=np.int64),
            np.ascontiguousarray(msgs.timestamp, dtype=np.float64),
            np.ascontiguousarray(msgs.present, dtype=np.bool_),
            *st, *self.tables.arrays, tb.row, tb.keys, tb.ts, tb.used, tb.live, tb.min_recv,
            self.events,
        )  # fmt: skip
        if self.events:
            modes, sent, ev = protocol_step(*args)
            return modes, MessageBatch(*sent), ProtocolEvents(*ev)
        if parallel_for(len(i_start)):  # as _Dual, and its serial twin loaded as _Dual's
            if not self._twin:  # (ThreadTuner's probe steps call the serial one mid-run)
                self._twin = True
                load_twin(_quiet_serial, *args)
            modes, sent = _quiet_parallel(*args)
        else:
            modes, sent = _quiet_serial(*args)
        return modes, MessageBatch(*sent), _NO_EVENTS
