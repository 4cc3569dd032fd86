"""The batch engine: every agent's onboard controller in one compiled step over arrays.

:class:`BatchController` does for all N agents at once what N
:class:`~shoal.controller.SwarmController` s do one by one (the reference path, which stays the
specification): the same inputs (odometry, perceptions as flat arrays sorted by observer, the
inbox as arrays) and the same outputs (desired positions, modes, messages, protocol events).
Each agent still only uses its own rows of its own inputs: the boundary between the world and
the onboard software is the same as on the reference path, only the loop is compiled.

What is shared with the reference, not rewritten:

* the force equations: the scalar magnitude functions of :mod:`shoal.forces`
  (``_cohesion_eps``, ``_separation_kappa``, ``_escape_sigma``, ``_following_zeta``,
  ``_radial_term``) and :func:`shoal.forces.desired_position`;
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
    _cohesion_eps,
    _desired,
    _escape_sigma,
    _following_zeta,
    _norm3,
    _radial_scaled,
    _radial_term,
    _separation_kappa,
)
from shoal.params import SwarmParams
from shoal.protocol import Mode
from shoal.radio import Inbox, MessageBatch, row_starts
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


@jit(parallel=True, size_arg=3)
def _bank_sizes(time, timeout, o_start, o_id, t_start, t_id, t_seen):
    """Row offsets of every agent's filter bank after this step's observations."""
    n = o_start.size - 1
    count = np.zeros(n + 1, dtype=np.int64)
    for a in prange(n):  # exact size of each agent's new bank: observed + kept unobserved
        c = 0
        t, t_end = t_start[a], t_start[a + 1]
        for k in range(o_start[a], o_start[a + 1]):
            i = o_id[k]
            while t < t_end and t_id[t] < i:
                if time - t_seen[t] <= timeout:
                    c += 1
                t += 1
            c += 1
            if t < t_end and t_id[t] == i:
                t += 1
        while t < t_end:
            if time - t_seen[t] <= timeout:
                c += 1
            t += 1
        count[a + 1] = c
    for a in range(n):
        count[a + 1] += count[a]
    return count


@jit(inline="always")
def _keep(w, t, t_id, t_pos, t_vel, t_cov, t_seen, n_id, n_pos, n_vel, n_cov, n_seen):
    """Track ``t`` carried over unchanged to row ``w`` (element by element: no row views)."""
    n_id[w] = t_id[t]
    for c in range(3):
        n_pos[w, c] = t_pos[t, c]
        n_vel[w, c] = t_vel[t, c]
        n_cov[w, c] = t_cov[t, c]
    n_seen[w] = t_seen[t]


@jit(inline="always")
def _merge_row(
    a, w, time, timeout, q, r, cov0, o_start, o_id, z, t_start, t_id, t_pos, t_vel, t_cov,
    t_seen, n_id, n_pos, n_vel, n_cov, n_seen, est,
):  # fmt: skip
    """Agent ``a``'s filter bank merged with its observations, written from row ``w`` of the
    n_* arrays (the estimates into ``est``); returns the row after its last."""
    t, t_end = t_start[a], t_start[a + 1]
    for k in range(o_start[a], o_start[a + 1]):
        i = o_id[k]
        while t < t_end and t_id[t] < i:  # tracked, not seen now: kept unless stale
            if time - t_seen[t] <= timeout:
                _keep(w, t, t_id, t_pos, t_vel, t_cov, t_seen, n_id, n_pos, n_vel, n_cov, n_seen)
                w += 1
            t += 1
        n_id[w] = i
        n_seen[w] = time
        if t < t_end and t_id[t] == i and time - t_seen[t] <= timeout:
            (
                n_pos[w, 0], n_pos[w, 1], n_pos[w, 2],
                n_vel[w, 0], n_vel[w, 1], n_vel[w, 2],
                n_cov[w, 0], n_cov[w, 1], n_cov[w, 2],
            ) = _kf_track(
                t_pos[t, 0], t_pos[t, 1], t_pos[t, 2],
                t_vel[t, 0], t_vel[t, 1], t_vel[t, 2],
                t_cov[t, 0], t_cov[t, 1], t_cov[t, 2],
                time - t_seen[t], z[k, 0], z[k, 1], z[k, 2], q, r,
            )  # fmt: skip
            est[k, 0], est[k, 1], est[k, 2] = n_vel[w, 0], n_vel[w, 1], n_vel[w, 2]
        else:  # a new track (or a stale one, dropped and started again)
            for c in range(3):
                n_pos[w, c] = z[k, c]
                n_vel[w, c] = 0.0
                n_cov[w, c] = cov0[c]
        if t < t_end and t_id[t] == i:
            t += 1
        w += 1
    while t < t_end:
        if time - t_seen[t] <= timeout:
            _keep(w, t, t_id, t_pos, t_vel, t_cov, t_seen, n_id, n_pos, n_vel, n_cov, n_seen)
            w += 1
        t += 1
    return w


@jit(parallel=True, size_arg=6)
def _merge_tracks(
    time, timeout, q, r, cov0, o_start, o_id, z, t_start, t_id, t_pos, t_vel, t_cov, t_seen,
    count, n_id, n_pos, n_vel, n_cov, n_seen,
):  # fmt: skip
    """One step of every agent's filter bank (see NeighborVelocityEstimator.update), written
    to the rows ``count[a]:count[a + 1]`` of the n_* arrays (from :func:`_bank_sizes`);
    returns the estimates."""
    n = o_start.size - 1
    est = np.zeros((o_id.size, 3))
    for a in prange(n):
        _merge_row(
            a, count[a], time, timeout, q, r, cov0, o_start, o_id, z, t_start, t_id, t_pos,
            t_vel, t_cov, t_seen, n_id, n_pos, n_vel, n_cov, n_seen, est,
        )  # fmt: skip
    return est


@jit
def _merge_tracks_serial(
    time, timeout, q, r, cov0, o_start, o_id, z, t_start, t_id, t_pos, t_vel, t_cov, t_seen,
    n_id, n_pos, n_vel, n_cov, n_seen,
):  # fmt: skip
    """:func:`_merge_tracks` in one pass, agent after agent, into n_* arrays of at least
    ``len(t_id) + len(o_id)`` rows; returns the estimates and the new row offsets."""
    n = o_start.size - 1
    est = np.zeros((o_id.size, 3))
    count = np.empty(n + 1, dtype=np.int64)
    w = 0
    for a in range(n):
        count[a] = w
        w = _merge_row(
            a, w, time, timeout, q, r, cov0, o_start, o_id, z, t_start, t_id, t_pos, t_vel,
            t_cov, t_seen, n_id, n_pos, n_vel, n_cov, n_seen, est,
        )  # fmt: skip
    count[n] = w
    return est, count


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


@jit(parallel=True, size_arg=0)
def _rehash(keys, ts, pres, recv, new_cap):
    """The tables re-laid out with capacity new_cap, without deletion markers."""
    n = keys.shape[0]
    mask = new_cap - 1
    k2 = np.full((n, new_cap), _EMPTY, dtype=np.int32)
    t2 = np.zeros((n, new_cap))
    p2 = np.zeros((n, new_cap), dtype=np.bool_)
    r2 = np.zeros((n, new_cap))
    used = np.zeros(n, dtype=np.int64)
    for a in prange(n):
        for s in range(keys.shape[1]):
            o = keys[a, s]
            if o >= 0:
                h = _free_slot(k2, a, o, mask)
                k2[a, h] = o
                t2[a, h] = ts[a, s]
                p2[a, h] = pres[a, s]
                r2[a, h] = recv[a, s]
                used[a] += 1
    return k2, t2, p2, r2, used


@jit
def _rehash_rows(keys, ts, pres, recv, used, rows):
    """The listed agents' tables re-laid out in place (same capacity), without deletion
    markers: what :func:`_rehash` does for every row, for a few rows."""
    cap = keys.shape[1]
    mask = cap - 1
    k1 = np.empty(cap, dtype=keys.dtype)
    t1, p1, r1 = np.empty(cap), np.empty(cap, dtype=np.bool_), np.empty(cap)
    for a in rows:
        m = 0
        for s in range(cap):
            if keys[a, s] >= 0:
                k1[m], t1[m], p1[m], r1[m] = keys[a, s], ts[a, s], pres[a, s], recv[a, s]
                m += 1
            keys[a, s] = _EMPTY
        for x in range(m):
            h = _free_slot(keys, a, k1[x], mask)
            keys[a, h], ts[a, h], pres[a, h], recv[a, h] = k1[x], t1[x], p1[x], r1[x]
        used[a] = m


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


@jit(parallel=True, size_arg=3)
def _forces(
    pos, vel, modes, o_start, rel, nvel, relative, i_start, irel, prm, obstacles, dt, c, dt2
):  # fmt: skip
    """Total force F_T of every agent, as mode_forces + the sum in SwarmController.step, and
    the desired position of eq. desiredPosition (forces._desired): ``(total, desired)``.

    Each row's norm is computed once and reused for its radial terms (``_radial_scaled`` of
    the same norm is ``_radial_term``); a term of zero magnitude is skipped, which leaves the
    sums' bits unchanged (adding +-0 to a finite sum that started at +0 changes nothing).
    """
    n = modes.size
    total = np.zeros((n, 3))
    desired = np.empty((n, 3))
    safety, lmin, r_b, k_a = prm[_L], prm[_LMIN], prm[_RB], prm[_KA]
    for a in prange(n):
        passive = modes[a] == _PASSIVE
        c0 = _COH_P if passive else _COH
        s = _SEP_P if passive else _SEP
        coh = (prm[c0], prm[c0 + 1], prm[c0 + 2], prm[c0 + 3], prm[c0 + 4], prm[c0 + 5])
        sep = (prm[s], prm[s + 1], prm[s + 2], prm[s + 3], prm[s + 4])
        cx = cy = cz = 0.0
        sx = sy = sz = 0.0
        ax = ay = az = 0.0
        fx = fy = fz = 0.0
        nb = 0
        for k in range(o_start[a], o_start[a + 1]):
            rx, ry, rz = rel[k, 0], rel[k, 1], rel[k, 2]
            d = _norm3(rx, ry, rz)
            if not d <= r_b:
                continue
            nb += 1
            if relative:  # estimated relative velocity + own odometry velocity
                vx, vy, vz = vel[a, 0] + nvel[k, 0], vel[a, 1] + nvel[k, 1], vel[a, 2] + nvel[k, 2]
            else:
                vx, vy, vz = nvel[k, 0], nvel[k, 1], nvel[k, 2]
            mag = _cohesion_eps(d, safety, coh[0], coh[1], coh[2], coh[3], coh[4], coh[5])
            if mag != 0.0:
                tx, ty, tz = _radial_scaled(rx, ry, rz, d, mag)
                cx, cy, cz = cx + tx, cy + ty, cz + tz
            mag = _separation_kappa(d, safety, lmin, sep[0], sep[1], sep[2], sep[3], sep[4])
            if mag != 0.0:
                tx, ty, tz = _radial_scaled(rx, ry, rz, d, mag)
                sx, sy, sz = sx + tx, sy + ty, sz + tz
            ax, ay, az = ax + vx, ay + vy, az + vz
            if passive:
                mag = _following_zeta(_norm3(vx, vy, vz), prm[_FOL], prm[_FOL + 1], prm[_FOL + 2])
                tx, ty, tz = _radial_term(vx, vy, vz, mag)
                fx, fy, fz = fx + tx, fy + ty, fz + tz
        ns = nb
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
            ns += m
        if nb > 0:
            cx, cy, cz = cx / nb, cy / nb, cz / nb
            ax, ay, az = k_a * (ax / nb), k_a * (ay / nb), k_a * (az / nb)
            fx, fy, fz = fx / nb, fy / nb, fz / nb
        if ns > 0:
            sx, sy, sz = sx / ns, sy / ns, sz / ns
        tx, ty, tz = (cx + ax) + -sx, (cy + ay) + -sy, (cz + az) + -sz
        if modes[a] == _ACTIVE:
            ex = ey = ez = 0.0
            for k in range(i_start[a], i_start[a + 1]):
                rx, ry, rz = irel[k, 0], irel[k, 1], irel[k, 2]
                mag = _escape_sigma(_norm3(rx, ry, rz), safety, lmin, prm[_ESC], prm[_ESC + 1])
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
        self._t_start = np.zeros(n + 1, dtype=np.int64)
        self._t_id = np.zeros(0, dtype=np.int64)
        self._t_pos = np.zeros((0, 3))
        self._t_vel = np.zeros((0, 3))
        self._t_cov = np.zeros((0, 3))
        self._t_seen = np.zeros(0)
        self._bank: tuple | None = None  # the buffers the bank's arrays are views of
        self._spare: tuple | None = None  # the other set, written next step
        # protocol state
        self.active = np.zeros(n, dtype=bool)
        self.last_sent = np.full(n, -np.inf)
        self.last_alarm = np.full(n, -np.inf)
        self.answered = np.full(n, -np.inf)
        self.n_present = np.zeros(n, dtype=np.int64)
        self.has_alarmed = np.zeros(n, dtype=bool)
        self._alloc_tables(8)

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
        )  # fmt: skip
        return BatchOutput(desired, modes, messages, events, total)

    def _estimate(self, time, o_start, ids, rel) -> NDArray[np.float64]:
        est = self.config.estimator
        ids = np.ascontiguousarray(ids, dtype=np.int64)
        old = (self._t_start, self._t_id, self._t_pos, self._t_vel, self._t_cov, self._t_seen)
        parallel = self.n >= _jit.PARALLEL_MIN
        if parallel:  # exact sizes first, so that each agent's rows are known to its thread
            count = _bank_sizes(
                time, est.track_timeout, o_start, ids, self._t_start, self._t_id, self._t_seen
            )
            size = int(count[-1])
        else:  # one pass into rows enough for every track kept and every observation new
            size = len(self._t_id) + len(ids)
        # Two banks of buffers in turn: this step's is written while last step's is read, and
        # neither is allocated (and page-faulted in) anew each step.
        spare = self._spare
        if spare is None or len(spare[0]) < size:
            cap = max(size + size // 4, 16)
            spare = (
                np.empty(cap, dtype=np.int64), np.empty((cap, 3)), np.empty((cap, 3)),
                np.empty((cap, 3)), np.empty(cap),
            )  # fmt: skip
        filt = (est.track_timeout, est.process_noise, est.measurement_noise, self._cov0)
        if parallel:
            views = tuple(b[:size] for b in spare)
            nvel = _merge_tracks(time, *filt, o_start, ids, rel, *old, count, *views)
        else:
            nvel, count = _merge_tracks_serial(time, *filt, o_start, ids, rel, *old, *spare)
            size = int(count[-1])
            views = tuple(b[:size] for b in spare)
        self._spare = self._bank
        self._bank = spare
        self._t_start = count
        self._t_id, self._t_pos, self._t_vel, self._t_cov, self._t_seen = views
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
