"""The batch engine: every agent's onboard controller in one compiled step over arrays.

:class:`BatchController` does for all N agents at once what N
:class:`~shoal.controller.SwarmController` s do one by one (the reference path, which stays the
specification): the same inputs (odometry, perceptions as flat arrays sorted by observer, the
inbox as arrays) and the same outputs (desired positions, modes, messages, protocol events).
Each agent still only uses its own rows of its own inputs: the boundary between the world and
the onboard software is the same as on the reference path, only the loop is compiled.

What is shared with the reference, not rewritten:

* the force equations: the pieces of the magnitude functions of :mod:`shoal.forces` (the
  branches and parts before and after the ``log`` / ``pow`` of ``_cohesion_eps`` and
  ``_separation_kappa``, which are built from the same pieces), ``_escape_sigma``,
  ``_following_zeta``, ``_radial_scaled`` / ``_radial_term`` and ``forces._desired`` (eq.
  desiredPosition, as :func:`shoal.forces.desired_position`);
* the neighbour velocity filter: ``shoal.estimation._kf_track``, the one-track form of
  :func:`shoal.estimation.kf_predict_update`.

What is re-expressed over arrays, and shown equal to the reference by ``tests/test_batch.py``:

* the filter bank: tracks are one array sorted by (observer, neighbour id), merged with each
  step's observations (match -> predict + update; new -> prior; unseen past ``track_timeout`` ->
  dropped), as :class:`~shoal.estimation.NeighborVelocityEstimator` does per agent;
* the alarm protocol, rule by rule as in :class:`~shoal.protocol.AlarmProtocol` (its docstring
  has the rules). Each agent's origin records live in its own small open-addressing hash
  table (one row of an (N, C) array; C, a power of two, grows when a row fills). A record of a
  clear from an origin that has never sent an alarm is not kept: such a record only matters
  against later messages of that origin, and every later alarm of it carries a newer
  timestamp (an agent never sends an alarm and a clear with the same timestamp, and its clears
  are only stored, never forwarded, by agents holding no alarm of it). So only origins that
  have alarmed get records, and the tables stay as small as the alarm traffic.

Messages are :class:`~shoal.radio.MessageBatch` columns, never Python objects per message.

This module is not the simulator: sensing, radio and physics stay in
:mod:`shoal.sensors`, :mod:`shoal.radio` and :mod:`shoal.vehicles`; see :mod:`shoal.simulate`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from shoal import _jit, forces
from shoal._jit import jit, prange
from shoal.controller import ControllerConfig
from shoal.estimation import _kf_track
from shoal.forces import (
    _desired,
    _escape_sigma,
    _following_zeta,
    _norm3,
    _radial_scaled,
    _radial_term,
    _separation_kappa,
)
from shoal.neighbors import row_starts
from shoal.params import SwarmParams
from shoal.protocol import Mode
from shoal.radio import Inbox, MessageBatch
from shoal.sensors import Observations

__all__ = ["EVENT_KINDS", "BatchController", "BatchOutput", "ProtocolEvents"]

#: Protocol event kinds by code, as in :class:`shoal.protocol.ProtocolEvent`.
EVENT_KINDS = ("stored", "refreshed", "cleared", "discarded", "expired", "resent_clear")
_STORED, _REFRESHED, _CLEARED, _DISCARDED, _EXPIRED, _RESENT = range(6)

_EMPTY, _DELETED = -1, -2
_NORMAL, _ACTIVE, _PASSIVE = int(Mode.NORMAL), int(Mode.ACTIVE), int(Mode.PASSIVE)
_MAX_LOAD = 0.75  # a table row is rebuilt or the table grown beyond this fill

# Layout of the packed parameter vector the force kernel reads.
_L, _LMIN, _RB, _KA = 0, 1, 2, 3
_COH, _COH_P = 4, 10  # d_min, d_c, k1, k2, k3, delta
_SEP, _SEP_P, _SEP_O = 16, 21, 26  # d_max, d_s, k1, k2, delta
_ESC = 31  # d_e2, k
_FOL = 33  # k, k_v, d
_N_PARAMS = 36


def _pack_params(params: SwarmParams, config: ControllerConfig) -> NDArray[np.float64]:
    v = np.zeros(_N_PARAMS)
    v[_L], v[_LMIN], v[_RB] = params.safety_distance, params.min_gap, params.neighbor_radius
    v[_KA] = params.alignment.k
    for at, c in ((_COH, params.cohesion), (_COH_P, params.passive_cohesion)):
        v[at : at + 6] = (c.d_min, c.d_c, c.k1, c.k2, c.k3, c.delta)
    obstacle = config.obstacle_separation
    for at, s in (
        (_SEP, params.separation),
        (_SEP_P, params.passive_separation),
        (_SEP_O, obstacle or params.separation),
    ):
        v[at : at + 5] = (s.d_max, s.d_s, s.k1, s.k2, s.delta)
    v[_ESC : _ESC + 2] = (params.escape.d_e2, params.escape.k)
    f = params.following
    v[_FOL : _FOL + 3] = (f.k, f.k_v, f.d)
    return v


# -- neighbour velocity filters ------------------------------------------------------------------


# Layout of a track's row in the filter bank, a flat float64 array of ``_TW`` values a row:
# relative position, relative velocity, covariance (prr, prv, pvv), time last seen. Ids are a
# separate int64 array. The merge loops index the flat arrays (the bank, the observations and
# the estimates, 3 a row) with unsigned integers: numba then drops its negative-index handling
# on every access (uint64 plus an int literal is float64 in numba: hence the uint64 constants).
_TS, _TW = 9, 10  # the column of the time last seen; values a row
_U0, _U1, _U2, _U3 = np.uint64(0), np.uint64(1), np.uint64(2), np.uint64(3)
_UV, _UC, _US, _UW = np.uint64(3), np.uint64(6), np.uint64(_TS), np.uint64(_TW)


#: The filter bank takes its two-pass parallel merge from this many times PARALLEL_MIN agents
#: (20,000 by default); below, the one-pass serial merge is as fast as the sizing pass plus the
#: merge on 2 cores (N = 1,000: 0.135 vs 0.049 + 0.080 ms).
_MERGE_SCALE = 40


@jit(parallel=True, size_arg=3, scale=_MERGE_SCALE)
def _bank_sizes(time, timeout, o_start, o_id, t_start, t_id, t_s):
    """Row offsets of every agent's filter bank after this step's observations."""
    n = o_start.size - 1
    count = np.zeros(n + 1, dtype=np.int64)
    for a in prange(n):  # exact size of each agent's new bank: observed + kept unobserved
        c = 0
        t, t_end = t_start[a], t_start[a + 1]
        for k in range(o_start[a], o_start[a + 1]):
            i = o_id[k]
            while t < t_end and t_id[t] < i:
                if time - t_s[t * _TW + _TS] <= timeout:
                    c += 1
                t += 1
            c += 1
            if t < t_end and t_id[t] == i:
                t += 1
        while t < t_end:
            if time - t_s[t * _TW + _TS] <= timeout:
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
    tb, wb = t * _UW, w * _UW
    for c in range(_TW):
        n_s[wb + np.uint64(c)] = t_s[tb + np.uint64(c)]


@jit(inline="always")
def _merge_row(
    a, w, time, timeout, q, r, cov0, o_start, o_id, z, t_start, t_id, t_s, n_id, n_s, est
):
    """Agent ``a``'s filter bank merged with its observations, written from row ``w``
    (uint64) of ``n_id``, ``n_s`` (every estimate into ``est``: zero for a new track);
    returns the row after its last."""
    t, t_end = np.uint64(t_start[a]), np.uint64(t_start[a + 1])
    for k in range(np.uint64(o_start[a]), np.uint64(o_start[a + 1])):
        i = o_id[k]
        while t < t_end and t_id[t] < i:  # tracked, not seen now: kept unless stale
            if time - t_s[t * _UW + _US] <= timeout:
                _keep(w, t, t_id, t_s, n_id, n_s)
                w += _U1
            t += _U1
        wb, kb = w * _UW, k * _U3
        fresh = False
        if t < t_end and t_id[t] == i:
            tb = t * _UW
            fresh = time - t_s[tb + _US] <= timeout
            if fresh:
                p, v, c = tb, tb + _UV, tb + _UC
                (
                    n_s[wb], n_s[wb + _U1], n_s[wb + _U2],
                    n_s[wb + _UV], n_s[wb + _UV + _U1], n_s[wb + _UV + _U2],
                    n_s[wb + _UC], n_s[wb + _UC + _U1], n_s[wb + _UC + _U2],
                ) = _kf_track(
                    t_s[p], t_s[p + _U1], t_s[p + _U2],
                    t_s[v], t_s[v + _U1], t_s[v + _U2],
                    t_s[c], t_s[c + _U1], t_s[c + _U2],
                    time - t_s[tb + _US], z[kb], z[kb + _U1], z[kb + _U2], q, r,
                )  # fmt: skip
                for d in range(3):
                    est[kb + np.uint64(d)] = n_s[wb + _UV + np.uint64(d)]
            t += _U1
        if not fresh:  # a new track (or a stale one, dropped and started again)
            for d in range(3):
                u = np.uint64(d)
                n_s[wb + u] = z[kb + u]
                n_s[wb + _UV + u] = 0.0
                n_s[wb + _UC + u] = cov0[d]
                est[kb + u] = 0.0
        n_s[wb + _US] = time
        n_id[w] = i
        w += _U1
    while t < t_end:
        if time - t_s[t * _UW + _US] <= timeout:
            _keep(w, t, t_id, t_s, n_id, n_s)
            w += _U1
        t += _U1
    return w


@jit(parallel=True, size_arg=6, scale=_MERGE_SCALE)
def _merge_tracks(
    time, timeout, q, r, cov0, o_start, o_id, z, t_start, t_id, t_s, count, n_id, n_s
):
    """One step of every agent's filter bank (see NeighborVelocityEstimator.update), written
    to the rows ``count[a]:count[a + 1]`` of ``n_id``, ``n_s`` (from :func:`_bank_sizes`);
    ``z`` the observations (3 values a row); returns the estimates, (len(o_id), 3)."""
    n = o_start.size - 1
    est = np.empty(o_id.size * 3)
    for a in prange(n):
        _merge_row(
            a, np.uint64(count[a]), time, timeout, q, r, cov0, o_start, o_id, z, t_start,
            t_id, t_s, n_id, n_s, est,
        )  # fmt: skip
    return est.reshape((o_id.size, 3))


@jit
def _merge_tracks_serial(
    time, timeout, q, r, cov0, o_start, o_id, z, t_start, t_id, t_s, n_id, n_s
):  # fmt: skip
    """:func:`_merge_tracks` in one pass, agent after agent, into ``n_id``, ``n_s`` of at
    least ``t_start[-1] + len(o_id)`` rows; returns the estimates and the new row offsets."""
    n = o_start.size - 1
    est = np.empty(o_id.size * 3)
    count = np.empty(n + 1, dtype=np.int64)
    w = _U0
    for a in range(n):
        count[a] = w
        w = _merge_row(
            a, w, time, timeout, q, r, cov0, o_start, o_id, z, t_start, t_id, t_s, n_id, n_s,
            est,
        )  # fmt: skip
    count[n] = w
    return est.reshape((o_id.size, 3)), count


# -- alarm protocol ------------------------------------------------------------------------------


@jit
def _slot_hash(origin, mask):
    return (origin * 2654435761) & mask


@jit
def _lookup(keys, a, origin, mask):
    h = _slot_hash(origin, mask)
    while True:
        k = keys[a, h]
        if k == origin:
            return h
        if k == _EMPTY:
            return -1
        h = (h + 1) & mask


@jit
def _free_slot(keys, a, origin, mask):
    h = _slot_hash(origin, mask)
    while keys[a, h] >= 0:
        h = (h + 1) & mask
    return h


@jit(inline="always")
def _relay(keys, ts, pres, recv, a, k2, t2, p2, r2, b):
    """The records of row ``a`` inserted, in slot order, into the empty row ``b`` of the
    ``*2`` tables (any capacity), without deletion markers; returns their number."""
    mask = k2.shape[1] - 1
    m = 0
    for s in range(keys.shape[1]):
        o = keys[a, s]
        if o >= 0:
            h = _free_slot(k2, b, o, mask)
            k2[b, h], t2[b, h], p2[b, h], r2[b, h] = o, ts[a, s], pres[a, s], recv[a, s]
            m += 1
    return m


@jit(parallel=True, size_arg=0)
def _rehash(keys, ts, pres, recv, new_cap):
    """The tables re-laid out with capacity new_cap, without deletion markers."""
    n = keys.shape[0]
    k2 = np.full((n, new_cap), _EMPTY, dtype=np.int32)
    t2 = np.zeros((n, new_cap))
    p2 = np.zeros((n, new_cap), dtype=np.bool_)
    r2 = np.zeros((n, new_cap))
    used = np.zeros(n, dtype=np.int64)
    for a in prange(n):
        used[a] = _relay(keys, ts, pres, recv, a, k2, t2, p2, r2, a)
    return k2, t2, p2, r2, used


@jit
def _rehash_rows(keys, ts, pres, recv, used, rows):
    """The listed agents' tables re-laid out in place (same capacity), without deletion
    markers: what :func:`_rehash` does for every row, for a few rows (each copied aside,
    cleared, and its records relayed back)."""
    cap = keys.shape[1]
    k1 = np.empty((1, cap), dtype=keys.dtype)
    t1, p1, r1 = np.empty((1, cap)), np.empty((1, cap), dtype=np.bool_), np.empty((1, cap))
    for a in rows:
        k1[0], t1[0], p1[0], r1[0] = keys[a], ts[a], pres[a], recv[a]
        keys[a] = _EMPTY
        used[a] = _relay(k1, t1, p1, r1, 0, keys, ts, pres, recv, a)


@jit
def _capacity_bound(used, start, origin, has_alarmed, limit):
    """A cheap bound on each agent's new records this step, and the agents it says may
    overflow: min(alarmed messages received, distinct alarmed origins in all inboxes)."""
    n = used.size
    seen = np.zeros(has_alarmed.size, dtype=np.bool_)
    distinct = 0
    for k in range(origin.size):
        o = origin[k]
        if has_alarmed[o] and not seen[o]:
            seen[o] = True
            distinct += 1
    bound = np.zeros(n, dtype=np.int64)
    over = 0
    for a in range(n):
        c = 0
        for k in range(start[a], start[a + 1]):
            if has_alarmed[origin[k]]:
                c += 1
        bound[a] = min(c, distinct)
        if used[a] + bound[a] > limit:
            over += 1
    rows = np.empty(over, dtype=np.int64)
    w = 0
    for a in range(n):
        if used[a] + bound[a] > limit:
            rows[w] = a
            w += 1
    return bound, rows


@jit(parallel=True, size_arg=5)
def _new_origins(keys, mask, has_alarmed, start, origin, rows):
    """Exactly how many distinct alarmed origins not yet stored each listed agent receives."""
    out = np.zeros(rows.size, dtype=np.int64)
    for x in prange(rows.size):
        a = rows[x]
        c = 0
        for k in range(start[a], start[a + 1]):
            o = origin[k]
            if o == a or not has_alarmed[o] or _lookup(keys, a, o, mask) >= 0:
                continue
            dup = False
            for k2 in range(start[a], k):
                if origin[k2] == o:
                    dup = True
                    break
            if not dup:
                c += 1
        out[x] = c
    return out


@jit(parallel=True, size_arg=5)
def _protocol_step(
    time, d_e1, d_e2, heartbeat, expiry, i_start, irel,
    in_start, in_origin, in_ts, in_present,
    active, last_sent, last_alarm, answered, n_present, has_alarmed,
    keys, ts, pres, recv, used, live, min_recv, want_events,
):  # fmt: skip
    """One AlarmProtocol.step for every agent (rules: shoal.protocol's docstring).

    Returns the modes (N,), the messages sent (sender, origin, timestamp, present; agent by
    agent, each agent's in its send order) and the events (agent, kind, origin, timestamp).
    Each agent writes into its own slots (at most one message per inbox row plus two, at most
    one event per inbox row and record plus two), compacted at the end; then the origins that
    sent an alarm are marked in ``has_alarmed`` (after the loop: the step reads the old marks).
    """
    n = i_start.size - 1
    mask = keys.shape[1] - 1
    limit = time - expiry
    out_start = np.empty(n + 1, dtype=np.int64)
    ev_start = np.empty(n + 1, dtype=np.int64)
    out_start[0] = ev_start[0] = 0
    for a in range(n):
        got = in_start[a + 1] - in_start[a]
        out_start[a + 1] = out_start[a] + got + 2
        ev_start[a + 1] = ev_start[a] + (got + live[a] + 2 if want_events else 0)
    out_origin = np.empty(out_start[n], dtype=np.int64)
    out_ts = np.empty(out_start[n])
    out_present = np.empty(out_start[n], dtype=np.bool_)
    out_count = np.zeros(n, dtype=np.int64)
    ev_kind = np.empty(ev_start[n], dtype=np.int8)
    ev_origin = np.empty(ev_start[n], dtype=np.int64)
    ev_ts = np.empty(ev_start[n])
    ev_count = np.zeros(n, dtype=np.int64)
    modes = np.empty(n, dtype=np.int8)
    for a in prange(n):
        w0 = out_start[a]
        w = w0
        e0 = ev_start[a]
        e = e0
        for k in range(in_start[a], in_start[a + 1]):
            o, t, pr = in_origin[k], in_ts[k], in_present[k]
            if o == a:  # rule 6: our own alarm still circulating
                if pr and not active[a] and t > answered[a]:
                    answered[a] = t
                    out_origin[w], out_ts[w], out_present[w] = a, time, False
                    w += 1
                    if want_events:
                        ev_kind[e], ev_origin[e], ev_ts[e] = _RESENT, a, time
                        e += 1
                continue
            if not has_alarmed[o]:
                continue  # a clear of an origin that never alarmed: no record needed
            s = _lookup(keys, a, o, mask)
            if s >= 0 and t <= ts[a, s]:
                if want_events:
                    ev_kind[e], ev_origin[e], ev_ts[e] = _DISCARDED, o, t
                    e += 1
                continue
            if s < 0:
                s = _free_slot(keys, a, o, mask)
                if keys[a, s] == _EMPTY:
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
                if not was_present:
                    n_present[a] += 1
                out_origin[w], out_ts[w], out_present[w] = o, t, True
                w += 1
                if want_events:
                    ev_kind[e] = _REFRESHED if known and was_present else _STORED
                    ev_origin[e], ev_ts[e] = o, t
                    e += 1
            elif was_present:
                n_present[a] -= 1
                out_origin[w], out_ts[w], out_present[w] = o, t, False
                w += 1
                if want_events:
                    ev_kind[e], ev_origin[e], ev_ts[e] = _CLEARED, o, t
                    e += 1

        c = np.inf  # the closest perceived interferer
        for k in range(i_start[a], i_start[a + 1]):
            c = min(c, _norm3(irel[k, 0], irel[k, 1], irel[k, 2]))
        if not active[a] and c < d_e1:
            active[a] = True
            # the new alarm supersedes a clear resent this step (same timestamp)
            w2 = w0
            for x in range(w0, w):
                if out_origin[x] != a:
                    out_origin[w2], out_ts[w2], out_present[w2] = (
                        out_origin[x],
                        out_ts[x],
                        out_present[x],
                    )
                    w2 += 1
            w = w2
            if want_events:
                e2 = e0
                for x in range(e0, e):
                    if ev_kind[x] != _RESENT:
                        ev_kind[e2], ev_origin[e2], ev_ts[e2] = ev_kind[x], ev_origin[x], ev_ts[x]
                        e2 += 1
                e = e2
            out_origin[w], out_ts[w], out_present[w] = a, time, True
            w += 1
            last_alarm[a] = time
        elif active[a] and c > d_e2:
            active[a] = False
            out_origin[w], out_ts[w], out_present[w] = a, time, False
            w += 1

        if min_recv[a] <= limit:  # expiry (some record may be old enough)
            low = np.inf
            for s in range(keys.shape[1]):
                if keys[a, s] < 0:
                    continue
                if recv[a, s] > limit:
                    low = min(low, recv[a, s])
                    continue
                if pres[a, s]:
                    # keep a tombstone one more period so late copies are not re-accepted
                    pres[a, s] = False
                    recv[a, s] = time
                    n_present[a] -= 1
                    low = min(low, time)
                    if want_events:
                        ev_kind[e], ev_origin[e], ev_ts[e] = _EXPIRED, keys[a, s], ts[a, s]
                        e += 1
                else:
                    keys[a, s] = _DELETED
                    live[a] -= 1
            min_recv[a] = low

        if active[a] and time - last_alarm[a] >= heartbeat - 1e-9:
            out_origin[w], out_ts[w], out_present[w] = a, time, True
            w += 1
            last_alarm[a] = time
        elif w == w0 and time - last_sent[a] >= heartbeat - 1e-9:
            out_origin[w], out_ts[w], out_present[w] = a, time, False
            w += 1
        if w > w0:
            last_sent[a] = time
        out_count[a] = w - w0
        ev_count[a] = e - e0
        if active[a]:
            modes[a] = _ACTIVE
        elif n_present[a] > 0:
            modes[a] = _PASSIVE
        else:
            modes[a] = _NORMAL
    sender, origin, sent_ts, present = _compact(
        out_start, out_count, out_origin, out_ts, out_present
    )
    for k in range(sender.size):
        if present[k] and origin[k] == sender[k]:
            has_alarmed[sender[k]] = True
    ev_agent, kind, ev_o, ev_t = _compact(ev_start, ev_count, ev_kind, ev_origin, ev_ts)
    return modes, (sender, origin, sent_ts, present), (ev_agent, kind, ev_o, ev_t)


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


# -- forces ---------------------------------------------------------------------------------------


_FBLOCK = 64  # agents per block of the force kernel
# scratch rows of the force kernel, one column a neighbour row: norm, cohesion magnitude, log
# argument, clamped gap, cohesion term (3); then the separation terms (3) of the rows that have
# one, compacted in row order
_FD, _FCM, _FLA, _FQ, _FTC, _FTS = 0, 1, 2, 3, 4, 7
_FROWS = 10


@jit(parallel=True, size_arg=3)
def _forces(
    pos, vel, modes, o_start, rel, nvel, relative, i_start, irel, prm, obstacles, dt, c, dt2,
    parts,
):  # fmt: skip
    """Total force F_T of every agent, as mode_forces + the sum in SwarmController.step, and
    the desired position of eq. desiredPosition (forces._desired): ``(total, desired)``.

    Agents go in blocks of :data:`_FBLOCK`, the blocks in ``parts`` runs of consecutive
    blocks (one run a thread: pass the thread count), each run with a scratch sized by the
    largest block, so the scratch stays in cache at any N (a scratch over all rows made
    N = 100,000 three times slower); a block's neighbour rows are contiguous. Per block: one
    branch-free loop over its rows (vectorized: norm, and the pieces of
    ``forces._cohesion_eps`` / ``_separation_kappa`` before their libm calls, with each
    row's parameter set selected by its owner's mode); index lists of the rows taking
    cohesion's log branch and of those with a separation term; a tight loop of
    the log calls; a loop over the separation rows (its rare ``p^-1/2`` branch and radial
    term); a vectorized loop of the cohesion terms ``_radial_scaled``; then each agent's
    sums in row order. The pieces are the ones ``forces`` composes into the scalar
    functions, and packed IEEE operations round as scalar ones do, with nothing reordered
    or fused, so the bits are those of the row-by-row form. Each row's norm is computed once
    and reused for its radial terms (``_radial_scaled`` of the same norm is
    ``_radial_term``). A term of magnitude zero, or of an excluded row (beyond ``r_b``, set
    to zero), adds nothing to the sums' bits (adding +-0 to a sum that started at +0
    changes nothing), so such terms are added or skipped as is cheaper.
    """
    n = modes.size
    total = np.zeros((n, 3))
    desired = np.empty((n, 3))
    safety, lmin, r_b, k_a = prm[_L], prm[_LMIN], prm[_RB], prm[_KA]
    # cohesion (d_min, d_c, k1, k2, k3, delta) and separation (d_max, d_s, k1, k2, delta)
    # parameters of Normal/Active (0) and Passive (1) agents
    cn0, cc0, ca0, cb0, ck0, cl0 = prm[_COH : _COH + 6]
    cn1, cc1, ca1, cb1, ck1, cl1 = prm[_COH_P : _COH_P + 6]
    sm0, sd0, sa0, sb0, sl0 = prm[_SEP : _SEP + 5]
    sm1, sd1, sa1, sb1, sl1 = prm[_SEP_P : _SEP_P + 5]
    sr0, sr1 = forces._rsqrt(sm0), forces._rsqrt(sm1)
    relf = rel.reshape(-1)
    # scratch for one block per thread, sized by the largest block: it stays in cache at any N
    blocks = (n + _FBLOCK - 1) // _FBLOCK
    most = 0
    for blk in range(blocks):
        most = max(most, o_start[min(n, blk * _FBLOCK + _FBLOCK)] - o_start[blk * _FBLOCK])
    # ``parts`` runs of consecutive blocks (one a thread), each with its own scratch
    parts = max(1, min(parts, blocks))
    per = (blocks + parts - 1) // parts
    scratch_w = np.empty((parts, _FROWS, most))
    scratch_fl = np.empty((parts, 4, most), dtype=np.bool_)  # passive, included, log, sep.
    scratch_ix = np.empty((parts, 2, most), dtype=np.uint64)  # the log rows, the sep. rows
    # unsigned indices: no negative-index handling, so the row loops vectorize
    one, two, three = np.uint64(1), np.uint64(2), np.uint64(3)
    for part in prange(parts):
        w, fl, ix = scratch_w[part], scratch_fl[part], scratch_ix[part]
        for blk in range(part * per, min(blocks, (part + 1) * per)):
            a0 = blk * _FBLOCK
            a1 = min(n, a0 + _FBLOCK)
            u0, u1 = np.uint64(o_start[a0]), np.uint64(o_start[a1])
            # the scratch: one column a row of the block (row k at column k - u0)
            wd, wcm, wla, wq = w[_FD], w[_FCM], w[_FLA], w[_FQ]
            tc0, tc1, tc2 = w[_FTC], w[_FTC + 1], w[_FTC + 2]
            ts0, ts1, ts2 = w[_FTS], w[_FTS + 1], w[_FTS + 2]
            fpas, finc, flog, fsep = fl[0], fl[1], fl[2], fl[3]
            ilog, isep = ix[0], ix[1]
            for a in range(a0, a1):
                ps = modes[a] == _PASSIVE
                for k in range(np.uint64(o_start[a]), np.uint64(o_start[a + 1])):
                    fpas[k - u0] = ps
            for k in range(u0, u1):
                rx, ry, rz = relf[three * k], relf[three * k + one], relf[three * k + two]
                d = _norm3(rx, ry, rz)
                ps = fpas[k - u0]
                p = d - safety
                dmin, dc = (cn1, cc1) if ps else (cn0, cc0)
                q = forces._clamped_gap(d, safety, lmin)
                inc = d <= r_b
                wd[k - u0] = d
                wcm[k - u0] = forces._cohesion_near(p, dmin, ca1 if ps else ca0)
                wla[k - u0] = forces._cohesion_log_arg(p, dc, ck1 if ps else ck0)
                wq[k - u0] = q
                finc[k - u0] = inc
                flog[k - u0] = inc & forces._cohesion_far(p, dmin, dc)
                fsep[k - u0] = inc & (not q >= (sm1 if ps else sm0))  # not kappa's zero branch
            nl = ns = u0
            for k in range(u0, u1):
                ilog[nl - u0] = k
                nl += np.uint64(flog[k - u0])
                isep[ns - u0] = k
                ns += np.uint64(fsep[k - u0])
            for t in range(u0, nl):
                k = ilog[t - u0]
                ps = fpas[k - u0]
                cb, cl = (cb1, cl1) if ps else (cb0, cl0)
                wcm[k - u0] = forces._cohesion_log(wla[k - u0], cb, cl)
            for t in range(u0, ns):
                k = isep[t - u0]
                q = wq[k - u0]
                if fpas[k - u0]:
                    dm, ds, s1, s2, sl, sr = sm1, sd1, sa1, sb1, sl1, sr1
                else:
                    dm, ds, s1, s2, sl, sr = sm0, sd0, sa0, sb0, sl0, sr0
                if forces._separation_inner(q, dm, ds):
                    mag = forces._separation_pow(q, sr, s2, sl)
                else:
                    mag = forces._separation_outer(q, dm, s1)
                rx, ry, rz = relf[three * k], relf[three * k + one], relf[three * k + two]
                ts0[t - u0], ts1[t - u0], ts2[t - u0] = _radial_scaled(rx, ry, rz, wd[k - u0], mag)
            for k in range(u0, u1):
                rx, ry, rz = relf[three * k], relf[three * k + one], relf[three * k + two]
                inc = finc[k - u0]
                tx, ty, tz = _radial_scaled(rx, ry, rz, wd[k - u0], wcm[k - u0])
                tc0[k - u0] = tx if inc else 0.0
                tc1[k - u0] = ty if inc else 0.0
                tc2[k - u0] = tz if inc else 0.0
            sp = u0  # next separation row
            for a in range(a0, a1):
                passive = modes[a] == _PASSIVE
                cx = cy = cz = 0.0
                sx = sy = sz = 0.0
                ax = ay = az = 0.0
                fx = fy = fz = 0.0
                nb = 0
                bx, by, bz = vel[a, 0], vel[a, 1], vel[a, 2]
                e0, e1 = np.uint64(o_start[a]), np.uint64(o_start[a + 1])
                for k in range(e0, e1):
                    cx, cy, cz = cx + tc0[k - u0], cy + tc1[k - u0], cz + tc2[k - u0]
                    inc = finc[k - u0]
                    nb += inc
                    if relative:  # estimated relative velocity + own odometry velocity
                        vx, vy, vz = bx + nvel[k, 0], by + nvel[k, 1], bz + nvel[k, 2]
                    else:
                        vx, vy, vz = nvel[k, 0], nvel[k, 1], nvel[k, 2]
                    vx, vy, vz = (vx, vy, vz) if inc else (0.0, 0.0, 0.0)
                    ax, ay, az = ax + vx, ay + vy, az + vz
                while sp < ns and isep[sp - u0] < e1:
                    sx, sy, sz = sx + ts0[sp - u0], sy + ts1[sp - u0], sz + ts2[sp - u0]
                    sp += one
                if passive:
                    for k in range(e0, e1):
                        if finc[k - u0]:
                            if relative:
                                vx, vy, vz = bx + nvel[k, 0], by + nvel[k, 1], bz + nvel[k, 2]
                            else:
                                vx, vy, vz = nvel[k, 0], nvel[k, 1], nvel[k, 2]
                            speed = _norm3(vx, vy, vz)
                            mag = _following_zeta(speed, prm[_FOL], prm[_FOL + 1], prm[_FOL + 2])
                            tx, ty, tz = _radial_scaled(vx, vy, vz, speed, mag)
                            fx, fy, fz = fx + tx, fy + ty, fz + tz
                ns_a = nb
                m = i_start[a + 1] - i_start[a]
                if obstacles and m > 0:
                    so = _SEP_O
                    for k in range(i_start[a], i_start[a + 1]):
                        rx, ry, rz = irel[k, 0], irel[k, 1], irel[k, 2]
                        mag = _separation_kappa(
                            _norm3(rx, ry, rz), safety, lmin,
                            prm[so], prm[so + 1], prm[so + 2], prm[so + 3], prm[so + 4],
                        )  # fmt: skip
                        tx, ty, tz = _radial_term(rx, ry, rz, mag)
                        sx, sy, sz = sx + tx, sy + ty, sz + tz
                    ns_a += m
                if nb > 0:
                    cx, cy, cz = cx / nb, cy / nb, cz / nb
                    ax, ay, az = k_a * (ax / nb), k_a * (ay / nb), k_a * (az / nb)
                    if passive:  # F_F is used only then
                        fx, fy, fz = fx / nb, fy / nb, fz / nb
                if ns_a > 0:
                    sx, sy, sz = sx / ns_a, sy / ns_a, sz / ns_a
                tx, ty, tz = (cx + ax) + -sx, (cy + ay) + -sy, (cz + az) + -sz
                if modes[a] == _ACTIVE:
                    ex = ey = ez = 0.0
                    for k in range(i_start[a], i_start[a + 1]):
                        rx, ry, rz = irel[k, 0], irel[k, 1], irel[k, 2]
                        mag = _escape_sigma(
                            _norm3(rx, ry, rz), safety, lmin, prm[_ESC], prm[_ESC + 1]
                        )
                        ux, uy, uz = _radial_term(rx, ry, rz, mag)
                        ex, ey, ez = ex + ux, ey + uy, ez + uz
                    if m > 0:
                        ex, ey, ez = ex / m, ey / m, ez / m
                    tx, ty, tz = tx + -ex, ty + -ey, tz + -ez
                elif passive:
                    tx, ty, tz = tx + fx, ty + fy, tz + fz
                total[a, 0], total[a, 1], total[a, 2] = tx, ty, tz
                desired[a, 0] = _desired(pos[a, 0], vel[a, 0], tx, dt, c, dt2)
                desired[a, 1] = _desired(pos[a, 1], vel[a, 1], ty, dt, c, dt2)
                desired[a, 2] = _desired(pos[a, 2], vel[a, 2], tz, dt, c, dt2)
    return total, desired


# -- the controller -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ProtocolEvents:
    """Protocol events of one step as columns: ``agent`` (the deciding agent), ``kind`` (code
    into :data:`EVENT_KINDS`), ``origin``, ``timestamp`` (s); agent by agent, each agent's in
    the order it decided them (expiries in table order)."""

    agent: NDArray[np.int64]
    kind: NDArray[np.int8]
    origin: NDArray[np.int64]
    timestamp: NDArray[np.float64]

    @classmethod
    def empty(cls) -> ProtocolEvents:
        i = np.zeros(0, dtype=np.int64)
        return cls(i, np.zeros(0, dtype=np.int8), i, np.zeros(0))

    def __len__(self) -> int:
        return len(self.agent)


@dataclass(frozen=True)
class BatchOutput:
    """What every agent decided at one step (the batch form of ControllerOutput)."""

    desired_positions: NDArray[np.float64]  #: (N, 3) m
    modes: NDArray[np.int8]  #: (N,)
    messages: MessageBatch  #: agent by agent, each agent's in its send order
    events: ProtocolEvents
    forces: NDArray[np.float64]  #: (N, 3) total force F_T


class BatchController:
    """The onboard controllers of N agents, stepped together (see the module docstring).

    ``events``: whether :meth:`step` reports protocol events (for the event log); without
    them the protocol does the same and reports nothing.
    """

    def __init__(
        self,
        n_agents: int,
        params: SwarmParams | None = None,
        config: ControllerConfig | None = None,
        events: bool = True,
    ) -> None:
        self.n = n = int(n_agents)
        self.params = params or SwarmParams()
        self.config = config or ControllerConfig()
        self.events = events
        self._prm = _pack_params(self.params, self.config)
        self._desired_k = forces.desired_coefficients(self.config.control_period, self.params)
        est = self.config.estimator
        self._cov0 = np.array([est.measurement_noise**2, 0.0, est.initial_velocity_std**2])
        # filter bank, sorted by (observer, neighbour id)
        # (rows 0:_t_start[-1] of _t_id and _t_s; see _TW for a row's layout)
        self._t_start = np.zeros(n + 1, dtype=np.int64)
        self._t_id = np.zeros(0, dtype=np.int64)
        self._t_s = np.zeros(0)
        self._spare: tuple | None = None  # the other set of buffers, written next step
        # protocol state
        self.active = np.zeros(n, dtype=bool)
        self.last_sent = np.full(n, -np.inf)
        self.last_alarm = np.full(n, -np.inf)
        self.answered = np.full(n, -np.inf)
        self.n_present = np.zeros(n, dtype=np.int64)
        self.has_alarmed = np.zeros(n, dtype=bool)
        self._alloc_tables(8)
        if self.config.evasion:
            self._load_kernels()

    def _load_kernels(self) -> None:
        """Load now the protocol kernels a run first needs mid-run (when the first alarms
        arrive, when a table fills): a cached kernel takes a few milliseconds to load, a stall
        a real-time loop should take at start-up, not at the first alarm. Zero-row calls on
        the state's own arrays (the types the run will call them with) change nothing."""
        none = np.zeros(0, dtype=np.int64)
        start = np.zeros(self.n + 1, dtype=np.int64)
        tables = (self._keys, self._ts, self._pres, self._recv)
        # both variants where a run of this size may call either (as _Dual decides)
        variants = ("serial", "parallel") if _jit.parallel_for(self.n) else ("serial",)
        _capacity_bound(self._used, start, none, self.has_alarmed, 1.0)
        _rehash_rows(*tables, self._used, none)
        for v in variants:
            getattr(_new_origins, v)(self._keys, 7, self.has_alarmed, start, none, none)
            getattr(_rehash, v)(*(t[:0] for t in tables), 8)

    def _alloc_tables(self, cap: int) -> None:
        n = self.n
        self._keys = np.full((n, cap), _EMPTY, dtype=np.int32)
        self._ts = np.zeros((n, cap))
        self._pres = np.zeros((n, cap), dtype=bool)
        self._recv = np.zeros((n, cap))
        self._used = np.zeros(n, dtype=np.int64)
        self._live = np.zeros(n, dtype=np.int64)
        self._min_recv = np.full(n, np.inf)

    @property
    def table_capacity(self) -> int:
        """Slots per agent in the origin tables (grows with the alarm traffic)."""
        return self._keys.shape[1]

    @property
    def modes(self) -> NDArray[np.int8]:
        if not self.config.evasion:
            return np.zeros(self.n, dtype=np.int8)
        m = np.where(self.n_present > 0, _PASSIVE, _NORMAL).astype(np.int8)
        m[self.active] = _ACTIVE
        return m

    # -- one step ---------------------------------------------------------------------------------
    def step(
        self,
        positions: NDArray[np.float64],
        velocities: NDArray[np.float64],
        obs: Observations,
        inbox: Inbox,
    ) -> BatchOutput:
        """Every agent's ``SwarmController.step``: odometry (``positions``, ``velocities``,
        (N, 3) m and m/s, one row per agent), perceptions ``obs``, ``inbox``."""
        n = self.n
        cfg = self.config
        time = float(obs.time)
        o_start = row_starts(obs.neighbor_owner, n)
        i_start = row_starts(obs.interferer_owner, n)
        rel = np.ascontiguousarray(obs.neighbor_rel, dtype=np.float64).reshape(-1, 3)
        irel = np.ascontiguousarray(obs.interferer_rel, dtype=np.float64).reshape(-1, 3)
        vel = np.ascontiguousarray(velocities, dtype=np.float64)

        if obs.neighbor_vel is None:
            nvel = self._estimate(time, o_start, obs.neighbor_id, rel)
            relative = True
        else:
            nvel = np.ascontiguousarray(obs.neighbor_vel, dtype=np.float64).reshape(-1, 3)
            relative = False

        if cfg.evasion:
            modes, messages, events = self._protocol(time, i_start, irel, inbox)
        else:
            modes = np.zeros(n, dtype=np.int8)
            messages, events = MessageBatch.empty(), ProtocolEvents.empty()
        total, desired = _forces(
            np.ascontiguousarray(positions, dtype=np.float64), vel, modes, o_start, rel, nvel,
            relative, i_start, irel, self._prm, cfg.interferer_as_obstacle, *self._desired_k,
            _jit.threads(),
        )  # fmt: skip
        return BatchOutput(desired, modes, messages, events, total)

    def _estimate(self, time, o_start, ids, rel) -> NDArray[np.float64]:
        est = self.config.estimator
        ids = np.ascontiguousarray(ids, dtype=np.int64)
        old = (self._t_start, self._t_id, self._t_s)
        parallel = _jit.parallel_for(self.n, _MERGE_SCALE)
        if parallel:  # exact sizes first, so that each agent's rows are known to its thread
            count = _bank_sizes(time, est.track_timeout, o_start, ids, *old)
            size = int(count[-1])
        else:  # one pass into rows enough for every track kept and every observation new
            size = int(self._t_start[-1]) + len(ids)
        # Two sets of buffers in turn: this step's is written while last step's is read, and
        # neither is allocated (and page-faulted in) anew each step.
        spare = self._spare
        if spare is None or len(spare[0]) < size:
            cap = max(size + size // 4, 16)
            spare = (np.empty(cap, dtype=np.int64), np.empty(cap * _TW))
        filt = (est.track_timeout, est.process_noise, est.measurement_noise, self._cov0)
        rel = rel.reshape(-1)  # flat, as the bank
        if parallel:
            nvel = _merge_tracks(time, *filt, o_start, ids, rel, *old, count, *spare)
        else:
            nvel, count = _merge_tracks_serial(time, *filt, o_start, ids, rel, *old, *spare)
        self._spare = (self._t_id, self._t_s)
        self._t_start = count
        self._t_id, self._t_s = spare
        return nvel

    def _ensure_capacity(self, inbox: Inbox) -> None:
        """Grow or rebuild the origin tables so that this step's inserts fit every row."""
        start = inbox.start
        origin = inbox.messages.origin
        if len(origin) == 0:
            return
        while True:
            cap = self.table_capacity
            bound, over = _capacity_bound(
                self._used, start, origin, self.has_alarmed, _MAX_LOAD * cap
            )
            if over.size == 0:
                return
            exact = _new_origins(
                self._keys, cap - 1, self.has_alarmed, start, origin, over.astype(np.int64)
            )
            bound[over] = exact
            over = over[self._used[over] + exact > _MAX_LOAD * cap]
            if over.size == 0:
                return
            # rows full of deletion markers are rebuilt; if live records fill a row, grow
            grow = bool(np.any(self._live[over] + bound[over] > 0.5 * cap))
            if grow:
                k, t, pr, r, used = _rehash(self._keys, self._ts, self._pres, self._recv, cap * 2)
                self._keys, self._ts, self._pres, self._recv, self._used = k, t, pr, r, used
            else:
                _rehash_rows(self._keys, self._ts, self._pres, self._recv, self._used, over)

    def _protocol(self, time, i_start, irel, inbox: Inbox):
        pp = self.params.protocol
        esc = self.params.escape
        self._ensure_capacity(inbox)
        msgs = inbox.messages
        modes, sent, ev = _protocol_step(
            time, esc.d_e1, esc.d_e2, pp.heartbeat_period, pp.origin_expiry, i_start, irel,
            inbox.start, np.ascontiguousarray(msgs.origin, dtype=np.int64),
            np.ascontiguousarray(msgs.timestamp, dtype=np.float64),
            np.ascontiguousarray(msgs.present, dtype=np.bool_),
            self.active, self.last_sent, self.last_alarm, self.answered, self.n_present,
            self.has_alarmed,
            self._keys, self._ts, self._pres, self._recv, self._used, self._live,
            self._min_recv, self.events,
        )  # fmt: skip
        return modes, MessageBatch(*sent), ProtocolEvents(*ev)
