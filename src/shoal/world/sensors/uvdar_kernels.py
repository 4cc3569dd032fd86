"""Compiled kernels of the UVDAR sensor (:mod:`shoal.world.sensors.uvdar`), one pass per step.

Each kernel does per pair what the numpy expressions it replaced did, with the same floating
operations in the same order, so the sensor's outputs are bit for bit those of the numpy code:
distances as ``sqrt((x x + y y) + z z)`` (``np.linalg.norm`` over three components), dot
products as ``np.einsum`` sums three terms, ``(x0 + x2) + x1``. The camera cone test
sums its dot product left to right where numpy's matrix product calls BLAS; the two can differ
in the last bit, which changes a result only within about 1e-16 m of a cone's edge (the test
has a 1e-9 slack). The transcendental functions stay in numpy, on the caller's
side (the cosines and sines of the headings per body, ``arccos`` per pair, the detection
fall-off in its band): numba's ``acos`` is not numpy's on every machine.

The random draws are not made here: the sensor draws them (in its documented order) and hands
them in, so the number and order of draws are unchanged.
"""

from __future__ import annotations

import math

import numpy as np

from shoal.jit import jit

__all__ = ["geometry", "identify", "marker_error", "report", "track_step", "visibility"]


@jit
def geometry(
    owner, target, relative, cos_o, sin_o, cos_t, sin_t, axes, cos_half, eps, full_range, max_range
):
    """Distance, field of view and the target's aspect of every pair, and the pairs in the
    fall-off band of the detection probability.

    Parameters
    ----------
    owner, target : int arrays (P,)
        Observer and target of each pair.
    relative : float array (P, 3)
        Target minus observer, m.
    cos_o, sin_o : float arrays (N,)
        Cosine and sine of every observer's heading.
    cos_t, sin_t : float arrays (T,)
        Cosine and sine of every target's heading.
    axes : float array (3, C)
        Camera axes in the body frame.
    cos_half : float array (C,)
        Cosines of the cameras' half-angles.
    eps : float
        Slack of the cone test.
    full_range, max_range : float
        The detection probability's band, m
        (:func:`~shoal.world.sensors.uvdar.detection_probability`).

    Returns
    -------
    dist : (P,) m; in_view : bool (P,) (inside some camera cone, or at distance 0);
    cosang : (P,) the cosine of the angle between the target's heading and the line of sight
    (1 at distance 0), clipped to [-1, 1]; band : int (B,) the pairs with
    ``full_range < dist < max_range``, in order; band_arg : (B,) their
    ``pi (dist - full_range) / (max_range - full_range)`` (the caller takes the cosine).
    """
    p = owner.size
    n_cam = cos_half.size
    dist = np.empty(p)
    in_view = np.empty(p, dtype=np.bool_)
    cosang = np.empty(p)
    band = np.empty(p, dtype=np.int64)
    band_arg = np.empty(p)
    width = max_range - full_range
    b = 0
    for k in range(p):
        x, y, z = relative[k, 0], relative[k, 1], relative[k, 2]
        d = math.sqrt(x * x + y * y + z * z)
        dist[k] = d
        if d > full_range and d < max_range:
            band[b] = k
            band_arg[b] = np.pi * ((d - full_range) / width)
            b += 1
        o = owner[k]
        ch, sh = cos_o[o], sin_o[o]
        b0 = x * ch + y * sh
        b1 = y * ch - x * sh
        inside = d == 0
        for c in range(n_cam):
            if b0 * axes[0, c] + b1 * axes[1, c] + z * axes[2, c] >= cos_half[c] * d - eps:
                inside = True
                break
        in_view[k] = inside
        t = target[k]
        ca = (x * cos_t[t] + y * sin_t[t]) / d if d > 0 else 1.0
        cosang[k] = min(max(ca, -1.0), 1.0)
    return dist, in_view, cosang, band[:b].copy(), band_arg[:b].copy()


@jit
def visibility(p_det, in_view, u_det, u_mark, angle, dropout, band_lo, band_hi):
    """Which pairs give a full estimate (two markers or more), and with three markers.

    ``angle`` (P,) is ``arccos(cosang)``; the target shows three markers when it is, modulo
    90 degrees, inside ``(band_lo, band_hi)``. Returns ``seen`` and ``three`` (bool (P,)):
    detected, in view and at least two markers left; three of them left.
    """
    p = p_det.size
    seen = np.empty(p, dtype=np.bool_)
    three = np.empty(p, dtype=np.bool_)
    quarter = np.pi / 2
    for k in range(p):
        a0 = u_mark[k, 0] >= dropout
        a1 = u_mark[k, 1] >= dropout
        a2 = u_mark[k, 2] >= dropout
        rem = angle[k] % quarter  # angle >= 0: the same as numpy.fmod
        third = a2 and rem > band_lo and rem < band_hi
        pair = a0 and a1
        seen[k] = (u_det[k] < p_det[k]) and in_view[k] and (pair or ((a0 or a1) and third))
        three[k] = pair and third
    return seen, three


@jit
def marker_error(relative, three, n_r, lateral, frac3, frac2, bearing_std, planar):
    """``relative`` plus the UVDAR error
    (:meth:`~shoal.world.sensors.uvdar.UvdarError.apply_markers`), from the standard normal draws
    ``n_r`` (P, 1) and ``lateral`` (P, 3); ``lateral`` is used as scratch."""
    p = relative.shape[0]
    out = np.empty_like(relative)
    los = np.zeros(3)
    err = np.empty(3)
    for k in range(p):
        x, y, z = relative[k, 0], relative[k, 1], relative[k, 2]
        d = math.sqrt(x * x + y * y + z * z)
        if d > 0:
            los[0], los[1], los[2] = x / d, y / d, z / d
        else:
            los[0] = los[1] = los[2] = 0.0
        s = ((frac3 if three[k] else frac2) * d) * n_r[k, 0]
        if planar:
            lateral[k, 2] = 0.0
        # numpy.einsum's order for three terms: (x0 + x2) + x1
        dot = (lateral[k, 0] * los[0] + lateral[k, 2] * los[2]) + lateral[k, 1] * los[1]
        b = bearing_std * d
        for c in range(3):
            err[c] = los[c] * s + (lateral[k, c] - los[c] * dot) * b
        if planar:
            err[2] = 0.0
        out[k, 0] = x + err[0]
        out[k, 1] = y + err[1]
        out[k, 2] = z + err[2]
    return out


@jit
def _count(flags):
    """How many of ``flags`` are true."""
    m = 0
    for k in range(flags.size):
        if flags[k]:
            m += 1
    return m


@jit
def _sorted_order(keys, owner, rows):
    """The order that sorts ``keys`` (unique): where the owners of ``rows`` do not decrease
    (pairs sorted by observer), an insertion sort within each owner's run; else a full sort."""
    m = keys.size
    for q in range(1, m):
        if owner[rows[q]] < owner[rows[q - 1]]:
            return np.argsort(keys, kind="mergesort")
    order = np.arange(m)
    for q in range(1, m):
        kq = keys[q]
        r = q - 1
        while r >= 0 and keys[order[r]] > kq:
            order[r + 1] = order[r]
            r -= 1
        order[r + 1] = q
    return order


@jit
def identify(owner, target, seen, n_targets, step, decode_steps, max_gap, keys, start, last):
    """One step of the per-pair identification tracks.

    ``keys`` (sorted, unique ``owner * T + target``), ``start`` and ``last`` (the step each
    track began and was last seen) are the tracks before the step. A seen pair continues its
    track when it was seen at most ``max_gap`` steps ago, else starts one now; it is reported
    once its track is ``decode_steps`` old. Returns ``keep`` (P,) and the new tracks (the
    seen ones and the old ones not yet expired), sorted by key.
    """
    p = owner.size
    width = max(n_targets, 1)
    m = _count(seen)
    new_keys = np.empty(m, dtype=np.int64)
    rows = np.empty(m, dtype=np.int64)
    m = 0
    for k in range(p):
        if seen[k]:
            new_keys[m] = np.int64(owner[k]) * width + target[k]
            rows[m] = k
            m += 1
    order = _sorted_order(new_keys, owner, rows)
    n_old = keys.size
    out_keys = np.empty(n_old + m, dtype=np.int64)
    out_start = np.empty(n_old + m, dtype=np.int64)
    out_last = np.empty(n_old + m, dtype=np.int64)
    keep = np.zeros(p, dtype=np.bool_)
    i = 0
    w = 0
    for q in range(m):
        kk = new_keys[order[q]]
        while i < n_old and keys[i] < kk:  # old tracks not seen now: kept while alive
            if step - last[i] <= max_gap:
                out_keys[w], out_start[w], out_last[w] = keys[i], start[i], last[i]
                w += 1
            i += 1
        s = step
        if i < n_old and keys[i] == kk:
            if step - last[i] <= max_gap:
                s = start[i]
            i += 1
        out_keys[w], out_start[w], out_last[w] = kk, s, step
        w += 1
        keep[rows[order[q]]] = step - s >= decode_steps
    while i < n_old:
        if step - last[i] <= max_gap:
            out_keys[w], out_start[w], out_last[w] = keys[i], start[i], last[i]
            w += 1
        i += 1
    return keep, out_keys[:w].copy(), out_start[:w].copy(), out_last[:w].copy()


@jit
def report(
    dist, max_range, band, band_cos, in_view, u_det, u_mark, angle, occluded, marker_dropout,
    band_lo, band_hi, relative, n_r, lateral, frac3, frac2, bearing_std, planar,
    owner, target, n_targets, step, decode_steps, max_gap, keys, start, last, u_drop, dropout,
    bearing_only,
):  # fmt: skip
    """The rest of a sensor step after :func:`geometry`, in one call: the detection
    probability (1 before ``max_range``, ``(1 + band_cos) / 2`` in the band), :func:`visibility`,
    the occlusion (``occluded`` (P,) bool, or empty: none), :func:`marker_error` (when ``n_r``
    has rows), :func:`identify`, the plain dropout (``u_drop >= dropout`` when ``dropout > 0``),
    and with ``bearing_only`` the bearing-only sightings
    (:func:`~shoal.world.sensors.uvdar.bearing_sightings`).

    Returns ``keep`` (P,), the measured relative positions (P, 3) (empty without ``n_r``: the
    caller keeps ``relative``), ``three`` (P,), the new tracks ``keys, start, last``, the
    kept pairs' ``owner``, ``target``, measured relative position and ``three``, and the
    bearing-only pairs (bool (P,); empty without ``bearing_only``).
    """
    p = dist.size
    p_det = np.empty(p)
    for k in range(p):
        p_det[k] = 1.0 if dist[k] < max_range else 0.0
    for q in range(band.size):
        p_det[band[q]] = 0.5 * (1.0 + band_cos[q])
    seen, three = visibility(p_det, in_view, u_det, u_mark, angle, marker_dropout, band_lo, band_hi)
    if occluded.size:
        for k in range(p):
            seen[k] = seen[k] and not occluded[k]
    bearing = np.zeros(p if bearing_only else 0, dtype=np.bool_)
    if bearing_only:  # in view and range, not occluded, a marker left, no full estimate
        quarter = np.pi / 2
        for k in range(p):
            if seen[k] or not in_view[k] or not dist[k] < max_range:
                continue
            if occluded.size and occluded[k]:  # its markers are hidden too
                continue
            rem = angle[k] % quarter
            third = u_mark[k, 2] >= marker_dropout and rem > band_lo and rem < band_hi
            bearing[k] = u_mark[k, 0] >= marker_dropout or u_mark[k, 1] >= marker_dropout or third
    if n_r.shape[0]:
        measured = marker_error(relative, three, n_r, lateral, frac3, frac2, bearing_std, planar)
    else:
        measured = np.empty((0, 3))
    keep, keys, start, last = identify(
        owner, target, seen, n_targets, step, decode_steps, max_gap, keys, start, last
    )
    if dropout > 0:
        for k in range(p):
            keep[k] = keep[k] and u_drop[k] >= dropout
    source = measured if n_r.shape[0] else relative
    m = _count(keep)
    k_owner = np.empty(m, dtype=np.int64)
    k_target = np.empty(m, dtype=np.int64)
    k_measured = np.empty((m, 3))
    k_three = np.empty(m, dtype=np.bool_)
    m = 0
    for k in range(p):
        if keep[k]:
            k_owner[m], k_target[m], k_three[m] = owner[k], target[k], three[k]
            for c in range(3):
                k_measured[m, c] = source[k, c]
            m += 1
    kept = (k_owner, k_target, k_measured, k_three)
    return keep, measured, three, keys, start, last, kept, bearing


@jit
def _predict(x, P, cv, dt, q_pos, q_acc):
    """One prediction of a track over ``dt``: constant position (``P += dt Q``, UVDAR's filter)
    or constant velocity (white acceleration of density ``q_acc``)."""
    if not cv:
        for a in range(3):
            P[a, a] += dt * q_pos[a]
        return
    for a in range(3):
        x[a] += dt * x[3 + a]
    # P <- F P F^T with F = [[I, dt I], [0, I]]
    for r in range(6):
        for c in range(3):
            P[r, c] += dt * P[r, 3 + c]
    for r in range(3):
        for c in range(6):
            P[r, c] += dt * P[3 + r, c]
    t2 = dt * dt
    for a in range(3):
        P[a, a] += q_acc * t2 * dt / 3.0
        P[a, 3 + a] += q_acc * t2 / 2.0
        P[3 + a, a] += q_acc * t2 / 2.0
        P[3 + a, 3 + a] += q_acc * dt


#: UVDAR's stand-in measurement variance when a reading's overlap with its track underflows
#: to zero (filter.cpp: a correction with a bad covariance is redone with 10^4 I), m^2
_NO_MATCH_VARIANCE = 10000.0


@jit
def _correct(x, P, z, R, cv, match_level):
    """The Kalman correction with a position measurement ``z`` (3,) of covariance ``R``.

    With ``match_level`` (UVDAR's ``correctWithMeasurement``) the reading's overlap with the
    predicted track, ``exp(-m^2 / 2)`` with ``m`` the Mahalanobis distance of the innovation
    under ``P + R`` (``gaussJointMaxVal``), divides ``R`` before the correction, and after it
    the track's position covariance is widened by its smallest eigenvalue times the overlap.
    """
    n = 6 if cv else 3
    S = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            S[r, c] = P[r, c] + R[r, c]
    Si = np.linalg.inv(S)
    match = 1.0
    if match_level:
        m2 = 0.0
        for r in range(3):
            for c in range(3):
                m2 += (z[r] - x[r]) * Si[r, c] * (z[c] - x[c])
        match = math.exp(-0.5 * m2)
        for r in range(3):
            for c in range(3):
                if match > 0.0:
                    S[r, c] = P[r, c] + R[r, c] / match
                else:
                    S[r, c] = P[r, c] + (_NO_MATCH_VARIANCE if r == c else 0.0)
        Si = np.linalg.inv(S)
    K = np.zeros((6, 3))
    for r in range(n):
        for c in range(3):
            acc = 0.0
            for m in range(3):
                acc += P[r, m] * Si[m, c]
            K[r, c] = acc
    innov = np.empty(3)
    for a in range(3):
        innov[a] = z[a] - x[a]
    for r in range(n):
        for c in range(3):
            x[r] += K[r, c] * innov[c]
    # P <- (I - K H) P, symmetrised
    top = np.empty((n, n))
    for r in range(n):
        for c in range(n):
            acc = 0.0
            for m in range(3):
                acc += K[r, m] * P[m, c]
            top[r, c] = P[r, c] - acc
    for r in range(n):
        for c in range(n):
            P[r, c] = 0.5 * (top[r, c] + top[c, r])
    if match_level:
        smallest = np.linalg.eigvalsh(P[:3, :3].copy())[0]
        for a in range(3):
            P[a, a] += smallest * match


@jit
def track_step(
    keys, x, P, count, last, owner, target, rel, three, observer, n_targets, step, dt,
    cv, q_pos, q_acc, speed_var, frac3, frac2, bearing_std, min_var, gap, gap_new, validate,
    match_level,
):  # fmt: skip
    """One step of the per-identity filters (:class:`~shoal.world.sensors.uvdar.UvdarTracks`).

    Tracks (sorted, unique ``keys = owner * T + target``; states ``x`` (K, 6), target position
    and velocity in the observer's odometry frame; covariances ``P`` (K, 6, 6); ``count``
    updates; ``last`` step of the last update) are predicted over ``dt``, corrected with this
    step's identified measurements (``rel`` (M, 3) of the pairs ``owner``, ``target``, with
    ``three`` markers or two; ``observer`` (N, 3) the observers' odometry positions), started
    for new identities and dropped when unseen for more than ``gap`` steps (``gap_new`` while
    they have at most ``validate`` updates); ``match_level`` weighs each correction by the
    reading's overlap with the track, as UVDAR does (:func:`_correct`). Returns the new tracks
    and the published rows
    (``count >= validate``): owner, target, relative position now (target estimate minus the
    observer's position).
    """
    width = max(n_targets, 1)
    m = owner.size
    new_keys = np.empty(m, dtype=np.int64)
    rows = np.arange(m)
    for q in range(m):
        new_keys[q] = np.int64(owner[q]) * width + target[q]
    order = _sorted_order(new_keys, owner, rows)
    k_old = keys.size
    cap = k_old + m
    o_keys = np.empty(cap, dtype=np.int64)
    o_x = np.empty((cap, 6))
    o_P = np.empty((cap, 6, 6))
    o_count = np.empty(cap, dtype=np.int64)
    o_last = np.empty(cap, dtype=np.int64)
    R = np.empty((3, 3))
    z = np.empty(3)
    i = 0
    w = 0
    q = 0
    while i < k_old or q < m:
        kk_old = keys[i] if i < k_old else np.iinfo(np.int64).max
        kk_new = new_keys[order[q]] if q < m else np.iinfo(np.int64).max
        if kk_old < kk_new:  # a track without a measurement now: predicted, kept while alive
            limit = gap if count[i] > validate else gap_new
            if step - last[i] <= limit:
                o_keys[w], o_count[w], o_last[w] = keys[i], count[i], last[i]
                o_x[w] = x[i]
                o_P[w] = P[i]
                _predict(o_x[w], o_P[w], cv, dt, q_pos, q_acc)
                w += 1
            i += 1
            continue
        row = order[q]
        ob = owner[row]
        rx, ry, rz = rel[row, 0], rel[row, 1], rel[row, 2]
        d = math.sqrt(rx * rx + ry * ry + rz * rz)
        s_r = (frac3 if three[row] else frac2) * d
        s_b = bearing_std * d
        v_r = max(s_r * s_r, min_var)
        v_b = max(s_b * s_b, min_var)
        u0, u1, u2 = (rx / d, ry / d, rz / d) if d > 0 else (0.0, 0.0, 0.0)
        u = (u0, u1, u2)
        for r in range(3):
            for c in range(3):
                R[r, c] = (v_r - v_b) * u[r] * u[c] + (v_b if r == c else 0.0)
        z[0] = rx + observer[ob, 0]
        z[1] = ry + observer[ob, 1]
        z[2] = rz + observer[ob, 2]
        alive = False
        if kk_old == kk_new:
            limit = gap if count[i] > validate else gap_new
            alive = step - last[i] <= limit
        o_keys[w], o_last[w] = kk_new, step
        if alive:
            o_x[w] = x[i]
            o_P[w] = P[i]
            _predict(o_x[w], o_P[w], cv, dt, q_pos, q_acc)
            _correct(o_x[w], o_P[w], z, R, cv, match_level)
            o_count[w] = count[i] + 1
        else:  # a new identity (or one whose track ended): initialised from the measurement
            o_x[w] = 0.0
            o_P[w] = 0.0
            for a in range(3):
                o_x[w, a] = z[a]
                o_P[w, 3 + a, 3 + a] = speed_var
                for c in range(3):
                    o_P[w, a, c] = R[a, c]
            o_count[w] = 0
        if kk_old == kk_new:
            i += 1
        w += 1
        q += 1
    n_pub = 0
    for r in range(w):
        if o_count[r] >= validate:
            n_pub += 1
    p_owner = np.empty(n_pub, dtype=np.int64)
    p_target = np.empty(n_pub, dtype=np.int64)
    p_rel = np.empty((n_pub, 3))
    p = 0
    for r in range(w):
        if o_count[r] >= validate:
            ob = o_keys[r] // width
            p_owner[p] = ob
            p_target[p] = o_keys[r] - ob * width
            for a in range(3):
                p_rel[p, a] = o_x[r, a] - observer[ob, a]
            p += 1
    return (
        o_keys[:w].copy(), o_x[:w].copy(), o_P[:w].copy(), o_count[:w].copy(),
        o_last[:w].copy(), p_owner, p_target, p_rel,
    )  # fmt: skip
