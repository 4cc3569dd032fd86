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

The same class holds the tombstones of
:attr:`AlarmProtocol.tombstones <shoal.onboard.protocol.AlarmProtocol.tombstones>` (origin ->
timestamp of a record that left the records), built with ``records=False``: an origin and a
timestamp a slot (12 bytes, where a record takes 21), ``pres`` and ``recv`` of width 0, and
``min_recv`` the oldest tombstone timestamp of the row, s; :meth:`OriginTables.ensure_room`
makes room for a known number of inserts.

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

__all__ = ["DELETED", "EMPTY", "MAX_LOAD", "OriginTables", "free_slot", "lookup"]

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
            h = free_slot(k2, b, o, mask)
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
    for a in prange(n):
        used[a] = _relay(keys, ts, pres, recv, a, k2, t2, p2, r2, a)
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


class OriginTables:
    """The origin records (or, ``records=False``, the tombstones) of N agents (see the module
    docstring). Tombstones keep only ``keys`` and ``ts``: their ``pres`` and ``recv`` are
    (N, 0)."""

    def __init__(self, n_agents: int, capacity: int = 8, records: bool = True) -> None:
        n = self.n = n_agents
        wide = capacity if records else 0
        self.keys = np.full((n, capacity), EMPTY, dtype=np.int32)
        self.ts = np.zeros((n, capacity))
        self.pres = np.zeros((n, wide), dtype=bool)
        self.recv = np.zeros((n, wide))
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
        if self.pres.shape[1] != self.capacity:
            raise ValueError("tombstone tables hold origins and timestamps only: use timestamps()")
        row = self.keys[agent]
        return {
            int(row[s]): (float(self.ts[agent, s]), bool(self.pres[agent, s]),
                          float(self.recv[agent, s]))
            for s in np.flatnonzero(row >= 0)
        }  # fmt: skip

    def timestamps(self, agent: int) -> dict[int, float]:
        """Agent ``agent``'s entries as origin -> timestamp, s (the view of tombstones)."""
        row = self.keys[agent]
        return {int(row[s]): float(self.ts[agent, s]) for s in np.flatnonzero(row >= 0)}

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
