"""The filter bank: every agent's neighbour velocity filters, merged with each step's sightings.

Mirrors :class:`shoal.onboard.estimation.NeighborVelocityEstimator` (one per agent on the reference
path): :meth:`FilterBank.update` is its ``update`` for all agents at once. The tracks of all
agents are one array sorted by (observer, neighbour id); each step's observations (sorted the
same way) are merged into it:

* seen and tracked, not stale -> predict + update (:func:`shoal.onboard.estimation.kf_track`, the
  one implementation of the filter, as its two halves), the estimate is the new relative velocity;
* seen and not tracked (or stale) -> a new track at the prior (relative velocity 0);
* tracked, not seen -> kept unchanged unless unseen for more than ``track_timeout``;
* seen and tracked, and dropped by the outlier gate (``gate``, ``min_dt``; off by default) ->
  kept unchanged, the observation marked (:attr:`FilterBank.passed`).

This module knows nothing of forces or of the protocol.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from shoal.boundary import id_array
from shoal.jit import jit, parallel_for, prange
from shoal.onboard.estimation import EstimatorParams, gate_bounds, kf_gain, kf_passes, kf_state

__all__ = [
    "GROWTH",
    "MERGE_BLOCKS",
    "MERGE_BLOCK_AGENTS",
    "MERGE_SCALE",
    "SPARE_BYTES",
    "FilterBank",
]

# A track's row in the bank, a flat float64 array of WIDTH values a row: relative position
# (3, m), relative velocity (3, m/s), covariance (P_rr, P_rv, P_vv, shared by the axes), time
# last seen (s). Ids are a separate int32 array (agent ids are below 2**31). The merge loops
# index the flat arrays (the bank, the observations and the estimates, 3 a row) with unsigned
# integers, so numba drops its negative-index handling on every access (uint64 plus an int
# literal is float64 in numba: hence the uint64 constants).
_COLS, _SEEN_COL = 10, 9  # int: for int64 row numbers
_POS, _VEL, _COV, _SEEN, _WIDTH = (np.uint64(c) for c in (0, 3, 6, _SEEN_COL, _COLS))
_U0, _U1, _U2, _U3 = np.uint64(0), np.uint64(1), np.uint64(2), np.uint64(3)

#: The bank takes its two-pass parallel merge from this many times PARALLEL_MIN agents; below,
#: the one-pass serial merge is as fast as the sizing pass plus the merge on two cores.
MERGE_SCALE = 40


@jit(parallel=True, size_arg=3, scale=MERGE_SCALE)
def _bank_sizes(time, timeout, o_start, o_id, t_start, t_id, t_s):
    """Row offsets of every agent's bank after this step's observations.

    Parameters
    ----------
    time : float
        Now, s.
    timeout : float
        ``track_timeout``, s.
    o_start : int64 (N + 1,)
        Offsets of each agent's observations in ``o_id``.
    o_id : int64 (P,)
        Observed neighbour ids, sorted within each agent.
    t_start : int64 (N + 1,)
        Offsets of each agent's tracks in ``t_id``.
    t_id : int32 (T,)
        Tracked neighbour ids, sorted within each agent.
    t_s : float64 (T * WIDTH,)
        The tracks' rows.

    Returns
    -------
    int64 (N + 1,)
        Offsets of each agent's rows in the new bank.
    """
    n = o_start.size - 1
    count = np.zeros(n + 1, dtype=np.int64)
    for a in prange(n):  # exact size of each agent's new bank: observed + kept unobserved
        c = 0
        t, t_end = t_start[a], t_start[a + 1]
        for k in range(o_start[a], o_start[a + 1]):
            i = o_id[k]
            while t < t_end and t_id[t] < i:
                if time - t_s[t * _COLS + _SEEN_COL] <= timeout:
                    c += 1
                t += 1
            c += 1
            if t < t_end and t_id[t] == i:
                t += 1
        while t < t_end:
            if time - t_s[t * _COLS + _SEEN_COL] <= timeout:
                c += 1
            t += 1
        count[a + 1] = c
    for a in range(n):
        count[a + 1] += count[a]
    return count


@jit(inline="always")
def _keep(w, t, t_id, t_s, n_id, n_s):
    """Track ``t`` carried over unchanged to row ``w``."""
    n_id[w] = t_id[t]
    tb, wb = t * _WIDTH, w * _WIDTH
    for c in range(_COLS):
        n_s[wb + np.uint64(c)] = t_s[tb + np.uint64(c)]


@jit(inline="always")
def _merge_row(
    a, w, time, timeout, q, r, cov0, gate, min_dt, o_start, o_id, z, t_start, t_id, t_s, n_id,
    n_s, est, passed,
):  # fmt: skip
    """Agent ``a``'s tracks merged with its observations, written from row ``w`` (uint64) of
    ``n_id``, ``n_s``, each estimate into ``est`` (zero for a new track and for an observation
    the outlier gate drops: ``passed`` False, its track kept as it was); returns the row after
    its last. Arguments as :func:`merge_tracks`."""
    gating = gate < np.inf or min_dt > 0.0
    t, t_end = np.uint64(t_start[a]), np.uint64(t_start[a + 1])
    # kf_gain of the last updated track, kept for the next: its inputs (none yet: nan equals
    # nothing) and its result. Equal inputs give the same bits (the covariance and the age are
    # never -0, the one float equal to another of other bits)
    g_prr = g_prv = g_pvv = g_age = np.nan
    k_r = k_v = c_rr = c_rv = c_vv = 0.0
    for k in range(np.uint64(o_start[a]), np.uint64(o_start[a + 1])):
        i = o_id[k]
        while t < t_end and t_id[t] < i:  # tracked, not seen now: kept unless stale
            if time - t_s[t * _WIDTH + _SEEN] <= timeout:
                _keep(w, t, t_id, t_s, n_id, n_s)
                w += _U1
            t += _U1
        wb, kb = w * _WIDTH, k * _U3
        fresh = gated = False
        if t < t_end and t_id[t] == i:
            tb = t * _WIDTH
            fresh = time - t_s[tb + _SEEN] <= timeout
            p, v, c = tb + _POS, tb + _VEL, tb + _COV
            age = time - t_s[tb + _SEEN]
            prr, prv, pvv = t_s[c], t_s[c + _U1], t_s[c + _U2]
            if fresh and gating:
                gated = not kf_passes(
                    t_s[p], t_s[p + _U1], t_s[p + _U2], t_s[v], t_s[v + _U1], t_s[v + _U2],
                    prr, prv, pvv, age, z[kb], z[kb + _U1], z[kb + _U2], q, r, gate, min_dt,
                )  # fmt: skip
            if gated:  # dropped: the track as it was
                _keep(w, t, t_id, t_s, n_id, n_s)
                est[kb], est[kb + _U1], est[kb + _U2] = 0.0, 0.0, 0.0
                passed[k] = False
            elif fresh:  # predict + update
                if not (prr == g_prr and prv == g_prv and pvv == g_pvv and age == g_age):
                    # the gains of another covariance or age than the last track's
                    g_prr, g_prv, g_pvv, g_age = prr, prv, pvv, age
                    k_r, k_v, c_rr, c_rv, c_vv = kf_gain(prr, prv, pvv, age, q, r)
                px, py, pz, vx, vy, vz = kf_state(
                    t_s[p], t_s[p + _U1], t_s[p + _U2], t_s[v], t_s[v + _U1], t_s[v + _U2],
                    age, z[kb], z[kb + _U1], z[kb + _U2], k_r, k_v,
                )  # fmt: skip
                n_s[wb], n_s[wb + _U1], n_s[wb + _U2] = px, py, pz
                n_s[wb + _VEL], n_s[wb + _VEL + _U1], n_s[wb + _VEL + _U2] = vx, vy, vz
                n_s[wb + _COV], n_s[wb + _COV + _U1], n_s[wb + _COV + _U2] = c_rr, c_rv, c_vv
                est[kb], est[kb + _U1], est[kb + _U2] = vx, vy, vz
            t += _U1
        if not fresh:  # a new track (or a stale one, dropped and started again)
            for d in range(3):
                u = np.uint64(d)
                n_s[wb + _POS + u] = z[kb + u]
                n_s[wb + _VEL + u] = 0.0
                n_s[wb + _COV + u] = cov0[d]
                est[kb + u] = 0.0
        if not gated:
            n_s[wb + _SEEN] = time
            n_id[w] = i
        w += _U1
    while t < t_end:
        if time - t_s[t * _WIDTH + _SEEN] <= timeout:
            _keep(w, t, t_id, t_s, n_id, n_s)
            w += _U1
        t += _U1
    return w


@jit(parallel=True, size_arg=7, scale=MERGE_SCALE)
def merge_tracks(
    time, timeout, q, r, cov0, gate, min_dt, o_start, o_id, z, t_start, t_id, t_s, count, n_id,
    n_s, est, passed,
):  # fmt: skip
    """One step of the filters of agents ``0 .. len(o_start) - 2``, written to rows
    ``count[a]:count[a + 1]``.

    ``o_start``, ``t_start`` and ``count`` may be slices (a block of agents) of the whole
    swarm's offsets: the offsets they hold index the whole arrays.

    Parameters
    ----------
    time : float
        Now, s.
    timeout : float
        ``track_timeout``, s.
    q : float
        Process noise (white-acceleration spectral density), m^2 s^-3.
    r : float
        Measurement noise standard deviation, m.
    cov0 : float64 (3,)
        A new track's covariance (P_rr m^2, P_rv m^2/s, P_vv m^2/s^2).
    gate, min_dt : float
        The outlier gate (:func:`shoal.onboard.estimation.kf_passes`): the chi-square
        threshold (inf: none) and the shortest time between a track's updates, s (0: none).
    o_start, o_id : int64 (B + 1,), (P,)
        This step's observations by observer (ids sorted within each).
    z : float64 (P * 3,)
        The observed relative positions, m, flat.
    t_start, t_id, t_s : int64 (B + 1,), int32 (T,), float64 (T * WIDTH,)
        Last step's bank.
    count : int64 (B + 1,)
        The new bank's row offsets (:func:`_bank_sizes`).
    n_id, n_s : int32 (>= count[-1],), float64 (>= count[-1] * WIDTH,)
        Written: the new bank. They may be other parts of the buffers that hold last step's
        bank, as long as no agent's new rows overlap any of the agents' old rows.
    est : float64 (P * 3,)
        Written: the estimated relative velocity of each of these agents' observations, m/s.
    passed : bool (P,)
        Written False where the outlier gate drops an observation (left as it is elsewhere).
    """
    for a in prange(o_start.size - 1):
        _merge_row(
            a, np.uint64(count[a]), time, timeout, q, r, cov0, gate, min_dt, o_start, o_id, z,
            t_start, t_id, t_s, n_id, n_s, est, passed,
        )  # fmt: skip


@jit
def merge_tracks_serial(
    time, timeout, q, r, cov0, gate, min_dt, o_start, o_id, z, t_start, t_id, t_s, n_id, n_s,
    passed,
):  # fmt: skip
    """:func:`merge_tracks` in one pass, agent after agent, into ``n_id``, ``n_s`` of at
    least ``t_start[-1] + len(o_id)`` rows; returns the estimates (P, 3) m/s and the new row
    offsets (N + 1,)."""
    n = o_start.size - 1
    est = np.empty(o_id.size * 3)
    count = np.empty(n + 1, dtype=np.int64)
    w = _U0
    for a in range(n):
        count[a] = w
        w = _merge_row(
            a, w, time, timeout, q, r, cov0, gate, min_dt, o_start, o_id, z, t_start, t_id,
            t_s, n_id, n_s, est, passed,
        )  # fmt: skip
    count[n] = w
    return est.reshape((o_id.size, 3)), count


#: A bank whose rows take at most this many bytes keeps last step's buffers for the next
#: step's merge; a larger one is merged in place (:class:`FilterBank`), so that one bank and a
#: few blocks' slack are held, not two banks.
SPARE_BYTES = 32 * 2**20

#: A large bank is merged in at most this many blocks of agents, one after the other ...
MERGE_BLOCKS = 64
#: ... each of at least this many agents. A block's merge runs in parallel where the whole
#: swarm's would.
MERGE_BLOCK_AGENTS = 256
#: The slack a large bank's buffers are allocated with when they grow, a fraction of the bank.
GROWTH = 0.125


_NO_GATE = (np.inf, 0.0)  # the outlier gate's (gate, min_dt) when it is off
_NO_PASSED = np.ones(0, dtype=np.bool_)  # the merge's ``passed`` then: never written


class FilterBank:
    """The neighbour velocity filters of N agents (see the module docstring).

    This step's bank is written while last step's is read. A small bank (at most
    :data:`SPARE_BYTES`) uses two sets of buffers in turn, so that neither is allocated (and
    page-faulted in) anew each step.

    A larger bank is merged in place: it lies at one end of buffers a little larger than
    itself, and the merge writes this step's bank from the other end, block of agents after
    block (:data:`MERGE_BLOCKS`): from the last block down when last step's bank is at the
    front, from the first up when it is at the back, so that no block's new rows overwrite a
    row not yet read. Where the buffers' slack is too small for that (the bank grew), the new
    bank is written into new buffers, :data:`GROWTH` larger than it, and the old ones are
    dropped. Every row's values are those of a merge into separate buffers.
    """

    def __init__(self, n_agents: int, params: EstimatorParams) -> None:
        self.n = n_agents
        self.params = params
        self._cov0 = np.array([params.measurement_noise**2, 0.0, params.initial_velocity_std**2])
        bounds = gate_bounds(params)
        self._gate = _NO_GATE if bounds is None else bounds  # (gate, min_dt)
        #: which of the last update's observations passed the outlier gate (None: no gate)
        self.passed: NDArray[np.bool_] | None = None
        self.gated = 0  #: observations the outlier gate dropped so far
        self.start = np.zeros(n_agents + 1, dtype=np.int64)  # rows of each agent's tracks
        self.ids = np.zeros(0, dtype=np.int32)
        self.rows = np.zeros(0)  # WIDTH values a track
        self._spare: tuple[NDArray[np.int32], NDArray[np.float64]] | None = None
        # a large bank's buffers (ids, rows) and the bank's first row in them
        self._buf: tuple[NDArray[np.int32], NDArray[np.float64]] | None = None
        self._base = 0

    def __getstate__(self) -> dict:
        # a checkpoint or a copy holds the bank, not the slack of its buffers
        state = self.__dict__.copy()
        state["_buf"], state["_base"] = None, 0
        return state

    def tracked_ids(self, agent: int) -> NDArray[np.int64]:
        """The neighbour ids agent ``agent`` tracks, sorted."""
        return self.ids[self.start[agent] : self.start[agent + 1]].astype(np.int64)

    def update(
        self, time: float, o_start: NDArray[np.int64], ids: NDArray, rel: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Feed one step's observations; return relative velocities (P, 3) m/s.

        ``o_start`` (N + 1,) offsets of each agent's rows; ``ids`` (P,) observed neighbour
        ids, sorted within each agent; ``rel`` (P, 3) measured relative positions, m.
        """
        p = self.params
        ids = id_array(ids)  # int32 or int64, not copied
        old = (self.start, self.ids, self.rows)
        filt = (p.track_timeout, p.process_noise, p.measurement_noise, self._cov0, *self._gate)
        z = np.ascontiguousarray(rel, dtype=np.float64).reshape(-1)  # flat, as the bank
        parallel = parallel_for(self.n, MERGE_SCALE)
        gating = self._gate != _NO_GATE
        passed = np.ones(len(ids), dtype=np.bool_) if gating else _NO_PASSED  # none written
        self.passed = passed if gating else None
        if self.rows.nbytes > SPARE_BYTES:
            nvel = self._update_in_place(time, o_start, ids, z, filt, parallel, passed)
            self._count_gated(passed)
            return nvel
        self._base = 0
        if parallel:  # exact sizes first, so that each agent's rows are known to its thread
            count = _bank_sizes(time, p.track_timeout, o_start, ids, *old)
            size = int(count[-1])
        else:  # one pass into rows enough for every track kept and every observation new
            size = int(self.start[-1]) + len(ids)
        spare = self._spare
        if spare is None or len(spare[0]) < size:
            # room to grow for buffers kept for reuse; a large bank's, the slack of the
            # buffers it will be merged in place in from the next step on
            large = size * _COLS * 8 > SPARE_BYTES
            cap = size + int(size * GROWTH) + 16 if large else max(size + size // 4, 16)
            spare = (np.empty(cap, dtype=np.int32), np.empty(cap * _COLS))
        if parallel:
            est = np.empty(len(ids) * 3)
            merge_tracks(time, *filt, o_start, ids, z, *old, count, *spare, est, passed)
            nvel = est.reshape((len(ids), 3))
        else:
            nvel, count = merge_tracks_serial(time, *filt, o_start, ids, z, *old, *spare, passed)
        self._count_gated(passed)
        # last step's buffers for the next step; this step's bank at the front of its own
        self._spare = (self.ids, self.rows) if self._buf is None else self._buf
        self._buf = spare
        self.start = count
        self.ids, self.rows = (spare[0][: int(count[-1])], spare[1][: int(count[-1]) * _COLS])
        return nvel

    def _count_gated(self, passed: NDArray[np.bool_]) -> None:
        if self.passed is not None:
            self.gated += int(len(passed) - np.count_nonzero(passed))

    def _update_in_place(
        self, time, o_start, ids, z, filt, parallel, passed
    ) -> NDArray[np.float64]:
        """:meth:`update` of a large bank, merged in place (see the class docstring)."""
        self._spare = None
        t_start = self.start
        count = _bank_sizes(time, filt[0], o_start, ids, t_start, self.ids, self.rows)
        size = int(count[-1])
        buf, base = self._buf, self._base
        if buf is None:  # the bank fills its buffers
            buf, base = (self.ids, self.rows), 0
        cap = len(buf[0])
        block = max(-(-self.n // MERGE_BLOCKS), MERGE_BLOCK_AGENTS, 1)
        edges = np.append(np.arange(0, self.n, block), self.n)
        lo, hi = edges[:-1], edges[1:]
        if base == 0:  # last step's bank at the front: this step's at the back, last block first
            new = cap - size
            fits = bool(np.all(new + count[lo] >= t_start[hi]))
            order = range(len(lo) - 1, -1, -1)
        else:  # at the back: this step's at the front, first block first
            new = 0
            fits = bool(np.all(count[hi] <= base + t_start[lo]))
            order = range(len(lo))
        if not fits:  # new buffers with room to grow; the old ones dropped after the merge
            cap = size + int(size * GROWTH) + 16
            nbuf = (np.empty(cap, dtype=np.int32), np.empty(cap * _COLS))
            new, order = 0, range(len(lo))
        else:
            nbuf = buf
        src = (buf[0][base:], buf[1][base * _COLS :])
        dst = (nbuf[0][new:], nbuf[1][new * _COLS :])
        est = np.empty(len(ids) * 3)
        merge = merge_tracks.parallel if parallel else merge_tracks.serial  # whatever the block
        for b in order:
            a0, a1 = int(lo[b]), int(hi[b]) + 1
            merge(
                time, *filt, o_start[a0:a1], ids, z, t_start[a0:a1], *src, count[a0:a1], *dst,
                est, passed,
            )  # fmt: skip
        self._buf, self._base = nbuf, new
        self.start = count
        self.ids = nbuf[0][new : new + size]
        self.rows = nbuf[1][new * _COLS : (new + size) * _COLS]
        return est.reshape((len(ids), 3))
