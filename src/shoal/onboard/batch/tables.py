"""The origin tables: every agent's stored origin records, as one small hash table a row.

The batch form of :attr:`shoal.onboard.protocol.AlarmProtocol.records` (a dict origin ->
:class:`~shoal.onboard.protocol.OriginRecord` per agent). Agent ``a``'s records live in row ``a`` of
four (N, C) arrays, an open-addressing hash table with linear probing:

* ``keys`` int32: the origin id of a slot, :data:`EMPTY` or :data:`DELETED`;
* ``ts`` float64: the origin's timestamp of the newest accepted message, s;
* ``pres`` bool: alarm (True) or clear / expired tombstone (False);
* ``recv`` float64: the receiver's time when it was accepted, s (for expiry);

with per row ``used`` (slots not EMPTY), ``live`` (records) and ``min_recv`` (the oldest
``recv`` of the row, s, so that expiry scans a row only when some record may be old enough).
C is a power of two; :meth:`OriginTables.ensure_capacity` grows the tables (or rebuilds rows
full of deletion markers) before a step whose inserts might not fit.

:class:`Tombstones` holds the tombstones of
:attr:`AlarmProtocol.tombstones <shoal.onboard.protocol.AlarmProtocol.tombstones>` (origin ->
timestamp of a record that left the records): the same hash tables, an origin and a timestamp a
slot (12 bytes, where a record takes 21), in rows only for the agents that hold tombstones or
may bury one this step (a record of theirs may expire), taken from a pool of rows and given
back when the agent's last tombstone goes; :meth:`Tombstones.ensure_room` makes room for a
known number of inserts.

This module is storage only: which record to write, and which to evict when an agent's
records and tombstones reach ``max_origins``, is the protocol kernel's business
(:mod:`shoal.onboard.batch.protocol`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from shoal.boundary import Inbox
from shoal.jit import jit, load_cached, parallel_for, prange
from shoal.onboard.protocol import ORIGIN_ID_LIMIT

__all__ = [
    "DELETED", "EMPTY", "EXPIRY_SCALE", "MAX_LOAD", "OriginTables", "Tombstones", "expiring",
    "free_slot", "lookup", "room_settled",
]  # fmt: skip

#: Slot markers of ``keys``: never used, and used by a deleted record.
EMPTY, DELETED = -1, -2
#: A row is rebuilt, or the tables grown, before its fill could pass this fraction.
MAX_LOAD = 0.75


@jit
def _slot_hash(origin, mask):
    return (origin * 2654435761) & mask


@jit
def lookup(keys, a, origin, mask):
    """The slot of ``origin`` in row ``a`` of ``keys`` (capacity ``mask + 1``), or -1."""
    h = _slot_hash(origin, mask)
    while True:
        k = keys[a, h]
        if k == origin:
            return h
        if k == EMPTY:
            return -1
        h = (h + 1) & mask


@jit
def free_slot(keys, a, origin, mask):
    """The slot where ``origin`` (not stored) goes in row ``a``: the first EMPTY or DELETED."""
    h = _slot_hash(origin, mask)
    while keys[a, h] >= 0:
        h = (h + 1) & mask
    return h


@jit(inline="always")
def _relay(keys, ts, pres, recv, a, k2, t2, p2, r2, b):
    """The records of row ``a`` inserted, in slot order, into the empty row ``b`` of the
    ``*2`` tables (any capacity), without deletion markers; returns their number. Tables
    without ``pres`` and ``recv`` columns (width 0: tombstones) copy keys and timestamps."""
    mask = k2.shape[1] - 1
    full = pres.shape[1] > 0  # records; tombstones have no pres, recv columns
    m = 0
    for s in range(keys.shape[1]):
        o = keys[a, s]
        if o >= 0:
            h = free_slot(k2, b, np.int64(o), mask)  # the key as the protocol's: int64
            k2[b, h], t2[b, h] = o, ts[a, s]
            if full:
                p2[b, h], r2[b, h] = pres[a, s], recv[a, s]
            m += 1
    return m


@jit(parallel=True, size_arg=0)
def _rehash(keys, ts, pres, recv, new_cap):
    """The tables re-laid out with capacity ``new_cap``, without deletion markers; returns the
    four new arrays and the new ``used`` (N,)."""
    n = keys.shape[0]
    wide = new_cap if pres.shape[1] > 0 else 0
    k2 = np.full((n, new_cap), EMPTY, dtype=np.int32)
    t2 = np.zeros((n, new_cap))
    p2 = np.zeros((n, wide), dtype=np.bool_)
    r2 = np.zeros((n, wide))
    used = np.zeros(n, dtype=np.int64)
    for a in prange(n):  # the row to write as int64 (the parallel loop's index is unsigned)
        used[a] = _relay(keys, ts, pres, recv, a, k2, t2, p2, r2, np.int64(a))
    return k2, t2, p2, r2, used


@jit
def _rehash_rows(keys, ts, pres, recv, used, rows):
    """The listed rows re-laid out in place (same capacity), without deletion markers: what
    :func:`_rehash` does for every row, for a few rows (each copied aside, cleared, and its
    records relayed back)."""
    cap, wide = keys.shape[1], pres.shape[1]
    k1 = np.empty((1, cap), dtype=keys.dtype)
    t1, p1, r1 = np.empty((1, cap)), np.empty((1, wide), dtype=np.bool_), np.empty((1, wide))
    for a in rows:
        k1[0], t1[0], p1[0], r1[0] = keys[a], ts[a], pres[a], recv[a]
        keys[a] = EMPTY
        used[a] = _relay(k1, t1, p1, r1, 0, keys, ts, pres, recv, a)


@jit
def _capacity_bound(used, start, origin, limit, most):
    """A cheap bound on each agent's new records this step, and the rows it says may
    overflow: min(messages received, distinct origins in all inboxes, ``most``).

    ``used`` (N,) slots in use; ``start`` (N + 1,), ``origin`` (M,) the inbox (any integers:
    ids outside ``[0, N)`` count as distinct each); ``limit`` the most slots a row may use;
    ``most`` the most messages an agent accepts in one step. Returns the bound (N,) and the
    rows.
    """
    n = used.size
    seen = np.zeros(n, dtype=np.bool_)
    distinct = 0
    for k in range(origin.size):
        o = origin[k]
        if o < 0 or o >= n:
            distinct += 1
        elif not seen[o]:
            seen[o] = True
            distinct += 1
    bound = np.zeros(n, dtype=np.int64)
    over = 0
    for a in range(n):
        bound[a] = min(start[a + 1] - start[a], distinct, most)
        if used[a] + bound[a] > limit:
            over += 1
    rows = np.empty(over, dtype=np.int64)
    w = 0
    for a in range(n):
        if used[a] + bound[a] > limit:
            rows[w] = a
            w += 1
    return bound, rows


@jit(parallel=True, size_arg=4)
def _new_origins(keys, mask, start, origin, rows, most):
    """How many distinct origins not yet stored each listed row receives, counted up to
    ``most`` (the most an agent accepts in a step): its own id aside (an agent keeps no record
    of itself), and ids outside ``[0, ORIGIN_ID_LIMIT)`` (dropped unread). Linear in the
    inbox: the origins counted so far are kept in a small hash set."""
    out = np.zeros(rows.size, dtype=np.int64)
    for x in prange(rows.size):
        a = rows[x]
        room = min(start[a + 1] - start[a], most)
        size = 4
        while size < 2 * room + 2:
            size *= 2
        counted = np.full(size, -1, dtype=np.int64)
        c = 0
        for k in range(start[a], start[a + 1]):
            if c >= room:
                break
            o = origin[k]
            if o == a or o < 0 or o >= ORIGIN_ID_LIMIT or lookup(keys, a, o, mask) >= 0:
                continue
            h = _slot_hash(o, size - 1)
            while counted[h] != -1 and counted[h] != o:
                h = (h + 1) & (size - 1)
            if counted[h] == -1:
                counted[h] = o
                c += 1
        out[x] = c
    return out


#: :func:`expiring` runs on all cores from this many times PARALLEL_MIN agents (20,000 by
#: default, as the Verlet filter and the filter bank): a row whose oldest record is too young
#: is skipped unread, and below that size a step's few microseconds of such rows cost less
#: than sharing them out (at N = 1,000 about 3 us serial against 16 us parallel, on two
#: cores). Small swarms check it with the tables' other checks in one call
#: (:func:`room_settled`).
EXPIRY_SCALE = 40


@jit(parallel=True, size_arg=0, scale=EXPIRY_SCALE)
def expiring(keys, pres, recv, min_recv, limit):
    """How many records without alarm of each row were received at ``limit`` s or earlier
    (N,): the most that can leave the records as tombstones in a step whose expiry removes
    what was received at ``limit`` or before (rule 8; an alarm first stays a record without
    alarm, and a record refreshed in the step stays). Rows whose oldest ``recv`` (``min_recv``)
    is after ``limit`` are not scanned."""
    n = keys.shape[0]
    out = np.zeros(n, dtype=np.int64)
    for a in prange(n):
        if min_recv[a] > limit:
            continue
        c = 0
        for s in range(keys.shape[1]):
            if keys[a, s] >= 0 and not pres[a, s] and recv[a, s] <= limit:
                c += 1
        out[a] = c
    return out


@jit
def _tombstones_settled(agent, row, live, bound, used, limit):
    """Whether :meth:`Tombstones.ensure_room` has nothing to do for ``bound`` (N,): no row
    to take back (every held row's agent has tombstones or may bury one), no agent that may
    bury one without a row, no pool to compact (at most 64 rows, or at least a quarter held)
    and no row whose ``used`` slots plus its agent's bound (0 for a free row) pass
    ``limit``. One pass over the arrays instead of the method's numpy operations, in the
    steps that change nothing."""
    held = 0
    for r in range(agent.size):
        a = agent[r]
        if a < 0:
            if used[r] > limit:
                return False
            continue
        held += 1
        if (live[a] == 0 and bound[a] == 0) or used[r] + bound[a] > limit:
            return False
    for a in range(bound.size):
        if bound[a] > 0 and row[a] < 0:
            return False
    return not (agent.size > 64 and 4 * held < agent.size)


_expiring_serial = expiring.serial


@jit
def room_settled(used, start, origin, limit, most, keys, pres, recv, min_recv, expiry_limit,
                 agent, row, tlive, tused, tlimit):  # fmt: skip
    """Whether a step of the robust rules needs no room made: the inbox ``start``, ``origin``
    fits every row of the origin tables (``used``, at most ``limit`` slots a row, ``most``
    acceptances an agent: :meth:`OriginTables.ensure_capacity` returns at its first check)
    and the tombstones (``agent``, ``row``, ``tlive``, ``tused``, at most ``tlimit`` slots a
    row) have room for every record of ``keys``, ``pres``, ``recv``, ``min_recv`` that may
    expire at ``expiry_limit`` s (:func:`expiring`; :meth:`Tombstones.ensure_room` changes
    nothing). Returns that and the tombstones' bound (:func:`expiring`, (N,)). Reads only:
    the three checks of a step in one call, serial (small swarms: :data:`EXPIRY_SCALE`)."""
    if origin.size > 0:
        over = _capacity_bound(used, start, origin, limit, most)[1]
        if over.size > 0:
            return False, np.zeros(0, dtype=np.int64)
    bound = _expiring_serial(keys, pres, recv, min_recv, expiry_limit)
    return _tombstones_settled(agent, row, tlive, bound, tused, tlimit), bound


class OriginTables:
    """The origin records of N agents (see the module docstring)."""

    def __init__(self, n_agents: int, capacity: int = 8) -> None:
        n = self.n = n_agents
        self.keys = np.full((n, capacity), EMPTY, dtype=np.int32)
        self.ts = np.zeros((n, capacity))
        self.pres = np.zeros((n, capacity), dtype=bool)
        self.recv = np.zeros((n, capacity))
        self.used = np.zeros(n, dtype=np.int64)
        self.live = np.zeros(n, dtype=np.int64)
        self.min_recv = np.full(n, np.inf)

    @property
    def capacity(self) -> int:
        """Slots per agent (grows with the alarm traffic)."""
        return self.keys.shape[1]

    @property
    def arrays(self) -> tuple[NDArray, ...]:
        """``(keys, ts, pres, recv, used, live, min_recv)``, as the protocol kernel takes them."""
        return self.keys, self.ts, self.pres, self.recv, self.used, self.live, self.min_recv

    def records(self, agent: int) -> dict[int, tuple[float, bool, float]]:
        """Agent ``agent``'s records: origin -> (timestamp s, present, received at s)."""
        row = self.keys[agent]
        return {
            int(row[s]): (float(self.ts[agent, s]), bool(self.pres[agent, s]),
                          float(self.recv[agent, s]))
            for s in np.flatnonzero(row >= 0)
        }  # fmt: skip

    def load_kernels(self) -> None:
        """Load now the kernels a run first needs mid-run (when the first alarms arrive, when
        a row fills): loading a cached kernel takes milliseconds, a stall a real-time loop
        should take at start-up. Only what an earlier run compiled is loaded (for the types of
        the tables' own arrays, as the run calls them): a first run compiles a kernel at its
        first call, and not at all when it never needs it (``shoal.jit.load_cached``)."""
        none = np.zeros(0, dtype=np.int64)
        start = np.zeros(self.n + 1, dtype=np.int64)
        tables = (self.keys, self.ts, self.pres, self.recv)
        # both variants where a run of this size may call either
        variants = ("serial", "parallel") if parallel_for(self.n) else ("serial",)
        load_cached(_capacity_bound, self.used, start, none, 1.0, 1)
        load_cached(_rehash_rows, *tables, self.used, none)
        for v in variants:
            load_cached(getattr(_new_origins, v), self.keys, 7, start, none, none, 1)
            load_cached(getattr(_rehash, v), *(t[:0] for t in tables), 8)

    def ensure_capacity(self, inbox: Inbox, most: int) -> None:
        """Grow the tables, or rebuild rows, so that this step's inserts fit every row.

        ``most``: the most messages one agent accepts in a step (a bound on its inserts).
        """
        start = inbox.start
        origin = inbox.messages.origin
        if len(origin) == 0:
            return
        while True:
            cap = self.capacity
            bound, over = _capacity_bound(self.used, start, origin, MAX_LOAD * cap, most)
            if over.size == 0:
                return
            exact = _new_origins(self.keys, cap - 1, start, origin, over, most)
            bound[over] = exact
            over = over[self.used[over] + exact > MAX_LOAD * cap]
            if over.size == 0:
                return
            self._make_room(bound, over)

    def ensure_room(self, bound: NDArray[np.int64]) -> None:
        """Grow the tables, or rebuild rows, so that ``bound[a]`` (N,) more inserts fit every
        row ``a``."""
        while True:
            over = np.flatnonzero(self.used + bound > MAX_LOAD * self.capacity)
            if over.size == 0:
                return
            self._make_room(bound, over)

    def _make_room(self, bound: NDArray[np.int64], over: NDArray[np.int64]) -> None:
        """One growth or rebuild for the rows ``over`` that ``bound`` inserts would overfill."""
        cap = self.capacity
        # rows full of deletion markers are rebuilt; if live records fill a row, grow
        if bool(np.any(self.live[over] + bound[over] > 0.5 * cap)):
            self.keys, self.ts, self.pres, self.recv, self.used = _rehash(
                self.keys, self.ts, self.pres, self.recv, cap * 2
            )
        else:
            _rehash_rows(self.keys, self.ts, self.pres, self.recv, self.used, over)


class Tombstones:
    """The tombstones of N agents (see the module docstring): hash-table rows of ``keys``
    (int32 origins, :data:`EMPTY` or :data:`DELETED`) and ``ts`` (float64 timestamps, s), (R, C)
    each, for the agents that hold a row.

    ``row`` (N,) int32 is each agent's row, -1 where it has none; ``agent`` (R,) each row's
    agent, -1 for a free row; ``used`` (R,) the slots of a row not EMPTY. ``live`` (N,) counts
    each agent's tombstones and ``min_recv`` (N,) holds the oldest tombstone timestamp of
    each, s (inf without one). The protocol kernel reaches an agent's tombstones through its
    row: an agent without a row has no tombstone (``live`` 0, ``min_recv`` inf) and buries
    none before :meth:`ensure_room` has given it one.
    """

    def __init__(self, n_agents: int, capacity: int = 8) -> None:
        self.n = n_agents
        self.row = np.full(n_agents, -1, dtype=np.int32)
        self.agent = np.zeros(0, dtype=np.int32)
        self.keys = np.full((0, capacity), EMPTY, dtype=np.int32)
        self.ts = np.zeros((0, capacity))
        self.used = np.zeros(0, dtype=np.int64)
        self.live = np.zeros(n_agents, dtype=np.int64)
        self.min_recv = np.full(n_agents, np.inf)

    @classmethod
    def of_rows(cls, keys: NDArray, ts: NDArray, live: NDArray, min_recv: NDArray) -> Tombstones:
        """The tombstones of tables with a row ``keys``, ``ts`` (N, C) for every agent and
        their ``live`` and ``min_recv`` (N,): rows kept for the agents that hold tombstones."""
        n, cap = keys.shape
        out = cls(n, cap)
        held = np.flatnonzero(live > 0)
        out.keys, out.ts = keys[held].copy(), ts[held].copy()
        out.agent = held.astype(np.int32)
        out.row[held] = np.arange(held.size, dtype=np.int32)
        out.used = np.count_nonzero(out.keys != EMPTY, axis=1).astype(np.int64)
        out.live, out.min_recv = live.astype(np.int64), min_recv.astype(np.float64)
        return out

    @property
    def capacity(self) -> int:
        """Slots per row (grows with the widest row's tombstones)."""
        return self.keys.shape[1]

    @property
    def rows_held(self) -> int:
        """Rows in use (agents with a row)."""
        return int(np.count_nonzero(self.agent >= 0))

    def timestamps(self, agent: int) -> dict[int, float]:
        """Agent ``agent``'s tombstones as origin -> timestamp, s."""
        r = int(self.row[agent])
        if r < 0:
            return {}
        row = self.keys[r]
        return {int(row[s]): float(self.ts[r, s]) for s in np.flatnonzero(row >= 0)}

    def load_kernels(self) -> None:
        """Load now the room check the first records that may expire need (mid-run; cached
        only, as :meth:`OriginTables.load_kernels`)."""
        bound = np.zeros(len(self.row), dtype=np.int64)
        load_cached(_tombstones_settled, self.agent, self.row, self.live, bound, self.used, 1.0)

    def ensure_room(self, bound: NDArray[np.int64]) -> None:
        """Give a row to every agent that may bury tombstones (``bound[a] > 0``, (N,): at most
        that many this step) and has none, after taking back the rows of the other agents
        whose tombstones are all gone; then grow the rows, or rebuild them, so that
        ``bound[a]`` more inserts fit every agent's row."""
        limit = MAX_LOAD * self.capacity
        if not _tombstones_settled(self.agent, self.row, self.live, bound, self.used, limit):
            self.make_rows(bound)

    def make_rows(self, bound: NDArray[np.int64]) -> None:
        """:meth:`ensure_room` without its one-pass check (where that, or
        :func:`room_settled`, found something to do)."""
        held = np.flatnonzero(self.agent >= 0)
        owner = self.agent[held]
        gone = held[(self.live[owner] == 0) & (bound[owner] == 0)]
        if gone.size:  # an agent without a row holds no tombstone: live 0, min_recv inf
            self.row[self.agent[gone]] = -1
            self.min_recv[self.agent[gone]] = np.inf
            self.agent[gone] = -1
            self.keys[gone] = EMPTY
            self.used[gone] = 0
        new = np.flatnonzero((bound > 0) & (self.row < 0))
        in_use = held.size - gone.size
        size = len(self.agent)
        if in_use + new.size > size:  # grown: room for as many again
            self._resize(max(2 * size, in_use + new.size))
        elif size > 64 and 4 * (in_use + new.size) < size:  # mostly free: compacted
            self._resize(2 * (in_use + new.size))
        if new.size:
            take = np.flatnonzero(self.agent < 0)[: new.size]
            self.agent[take] = new
            self.row[new] = take
        while True:
            agent = self.agent
            rb = np.where(agent >= 0, bound[np.maximum(agent, 0)], 0)
            over = np.flatnonzero(self.used + rb > MAX_LOAD * self.capacity)
            if over.size == 0:
                return
            cap = self.capacity
            none = np.zeros((len(agent), 0), dtype=bool), np.zeros((len(agent), 0))
            if bool(np.any(self.live[agent[over]] + rb[over] > 0.5 * cap)):
                self.keys, self.ts, _, _, self.used = _rehash(self.keys, self.ts, *none, cap * 2)
            else:
                _rehash_rows(self.keys, self.ts, *none, self.used, over)

    def _resize(self, rows: int) -> None:
        """The pool with room for ``rows`` rows at least: the rows in use kept (first, in
        their order), the rest free."""
        held = np.flatnonzero(self.agent >= 0)
        size = max(rows, held.size)
        cap = self.capacity
        keys = np.full((size, cap), EMPTY, dtype=np.int32)
        ts = np.zeros((size, cap))
        agent = np.full(size, -1, dtype=np.int32)
        used = np.zeros(size, dtype=np.int64)
        keys[: held.size], ts[: held.size] = self.keys[held], self.ts[held]
        agent[: held.size], used[: held.size] = self.agent[held], self.used[held]
        self.row[agent[: held.size]] = np.arange(held.size, dtype=np.int32)
        self.keys, self.ts, self.agent, self.used = keys, ts, agent, used
