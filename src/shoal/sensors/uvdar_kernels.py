"""Compiled kernels of the UVDAR sensor (:mod:`shoal.sensors.uvdar`), one pass per step.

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

__all__ = ["geometry", "identify", "marker_error", "visibility"]


@jit
def geometry(owner, target, relative, cos_o, sin_o, cos_t, sin_t, axes, cos_half, eps):
    """Distance, field of view and the target's aspect of every pair.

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

    Returns
    -------
    dist : (P,) m; in_view : bool (P,) (inside some camera cone, or at distance 0);
    cosang : (P,) the cosine of the angle between the target's heading and the line of sight
    (1 at distance 0), clipped to [-1, 1].
    """
    p = owner.size
    n_cam = cos_half.size
    dist = np.empty(p)
    in_view = np.empty(p, dtype=np.bool_)
    cosang = np.empty(p)
    for k in range(p):
        x, y, z = relative[k, 0], relative[k, 1], relative[k, 2]
        d = math.sqrt(x * x + y * y + z * z)
        dist[k] = d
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
    return dist, in_view, cosang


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
    """``relative`` plus the UVDAR error (:meth:`~shoal.sensors.uvdar.UvdarError.apply_markers`),
    from the standard normal draws ``n_r`` (P, 1) and ``lateral`` (P, 3); ``lateral`` is used as
    scratch."""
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
    m = 0
    for k in range(p):
        if seen[k]:
            m += 1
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
