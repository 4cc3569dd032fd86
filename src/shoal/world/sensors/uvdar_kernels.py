"""Compiled kernels of the UVDAR sensor (:mod:`shoal.world.sensors.uvdar`), one pass per step.

Each kernel does per pair what the numpy expressions it replaced did, with the same floating
operations in the same order, so the sensor's outputs are bit for bit those of the numpy code:
distances as ``sqrt((x x + y y) + z z)`` (``np.linalg.norm`` over three components), dot
products as ``np.einsum`` sums three terms, ``(x0 + x2) + x1``. The camera cone test
sums its dot product left to right where numpy's matrix product calls BLAS; the two can differ
in the last bit, which changes a result only within about 1e-16 m of a cone's edge (the test
has a 1e-9 slack). The transcendental functions stay numpy's where their value matters: the
cosines and sines of the headings per body and the detection fall-off in its band are taken on
the caller's side (numba's ``cos`` and ``acos`` are not numpy's on every machine). The target's
aspect (the angle between its heading and the line of sight, whose ``arccos`` decides whether
three markers are in view) is decided on its cosine against the cosines of the band's edges;
the few pairs within 1e-9 of an edge are left to the caller, which decides them with numpy's
``arccos`` as before.

The random draws are numpy's, in the sensor's documented order: drawn by the sensor and handed
in, or, for a numpy Generator on PCG64, made here from the generator's state
(:mod:`shoal.world.pcg64`: numpy's own arithmetic, the generator left where numpy's calls leave
it). Drawn here, a value that cannot change the result is not computed: the detection draw of
a pair with detection probability 0 or 1 is skipped (its stream position jumped over).
"""

from __future__ import annotations

import math

import numpy as np
from numba.core import types
from numba.extending import overload

from shoal.jit import jit
from shoal.world import pcg64

__all__ = [
    "geometry",
    "identify",
    "marker_error",
    "report",
    "report_plain",
    "sense_plain",
    "to_back",
    "track_step",
]


#: the cameras a pair's cone tests are spelled out for, one after the other (more: a loop)
_FEW_CAMERAS = 4


def _from_positions(relative, owner, target, k):  # type: ignore[no-untyped-def]
    observers, targets = relative
    o, t = owner[k], target[k]
    return (
        targets[t, 0] - observers[o, 0],
        targets[t, 1] - observers[o, 1],
        targets[t, 2] - observers[o, 2],
    )


def _from_rows(relative, owner, target, k):  # type: ignore[no-untyped-def]
    return relative[k, 0], relative[k, 1], relative[k, 2]


def relative_row(relative, owner, target, k):  # type: ignore[no-untyped-def]
    """Pair ``k``'s relative position (target minus observer), m, as ``(x, y, z)``:
    ``relative[k]`` where ``relative`` is the pairs' (P, 3) array, or, where it is the
    positions ``(observers (N, 3), targets (T, 3))``, ``targets[target[k]] -
    observers[owner[k]]`` component by component (the bits of
    :func:`~shoal.world.neighbors.relative_vectors`), so no (P, 3) array is made."""
    return (_from_positions if isinstance(relative, tuple) else _from_rows)(
        relative, owner, target, k
    )


@overload(relative_row, inline="always")
def _relative_row(relative, owner, target, k):  # type: ignore[no-untyped-def]
    """In a kernel: the same two forms, chosen by the argument's type when it compiles."""
    return _from_positions if isinstance(relative, types.BaseTuple) else _from_rows


@jit(inline="always")
def _cone(b0, b1, z, d, a0, a1, a2, cos_half, eps):
    """Whether the target at ``(b0, b1, z)`` in the body frame, at distance ``d``, is in the
    cone of the camera with axis ``(a0, a1, a2)`` and half-angle cosine ``cos_half`` (``eps``
    the slack)."""
    return b0 * a0 + b1 * a1 + z * a2 >= cos_half * d - eps


@jit
def _cameras(axes, cos_half):
    """The cameras as the 16 numbers ``(a0, a1, a2, cos_half)`` of four (:func:`_pair`): the
    first ``C`` (at most four) the cameras', the rest cones that hold nothing (axis 0,
    ``cos_half`` infinite: ``0 >= inf d - eps`` is false, and nan at ``d = 0``)."""
    cam = np.zeros(4 * _FEW_CAMERAS)
    for c in range(_FEW_CAMERAS):
        if c < cos_half.size:
            cam[4 * c], cam[4 * c + 1], cam[4 * c + 2] = axes[0, c], axes[1, c], axes[2, c]
            cam[4 * c + 3] = cos_half[c]
        else:
            cam[4 * c + 3] = np.inf
    return (
        cam[0], cam[1], cam[2], cam[3], cam[4], cam[5], cam[6], cam[7], cam[8], cam[9], cam[10],
        cam[11], cam[12], cam[13], cam[14], cam[15],
    )  # fmt: skip


@jit(inline="always")
def _pair(k, owner, target, relative, cos_o, sin_o, cos_t, sin_t, axes, cos_half, cams, eps):
    """Pair ``k``'s distance, whether it is in some camera's cone (or at distance 0), and the
    cosine of the target's aspect (clipped to [-1, 1], 1 at distance 0)
    (:func:`geometry`). With at most four cameras their tests are spelled out on ``cams``
    (:func:`_cameras`: constants the compiler keeps out of the pairs' loop), else (``cams``
    None) looped: a loop in the pairs' loop costs it about an eighth of its time."""
    x, y, z = relative_row(relative, owner, target, k)
    d = math.sqrt(x * x + y * y + z * z)
    o = owner[k]
    ch, sh = cos_o[o], sin_o[o]
    b0 = x * ch + y * sh
    b1 = y * ch - x * sh
    inside = d == 0
    # every camera, without a branch: its outcome is random
    if cams is not None:
        inside |= _cone(b0, b1, z, d, cams[0], cams[1], cams[2], cams[3], eps)
        inside |= _cone(b0, b1, z, d, cams[4], cams[5], cams[6], cams[7], eps)
        inside |= _cone(b0, b1, z, d, cams[8], cams[9], cams[10], cams[11], eps)
        inside |= _cone(b0, b1, z, d, cams[12], cams[13], cams[14], cams[15], eps)
    else:
        for c in range(cos_half.size):
            inside |= _cone(b0, b1, z, d, axes[0, c], axes[1, c], axes[2, c], cos_half[c], eps)
    t = target[k]
    ca = (x * cos_t[t] + y * sin_t[t]) / d if d > 0 else 1.0
    return d, inside, min(max(ca, -1.0), 1.0)


@jit(inline="always")
def _in_band(ca, e0, e1, e2, e3):
    """Whether the aspect with cosine ``ca`` is in the three-marker band (:func:`geometry`)."""
    return ((e1 < ca) & (ca < e0)) | ((e3 < ca) & (ca < e2))


@jit(inline="always")
def _near_edge(ca, e0, e1, e2, e3, margin):
    """Whether the aspect's cosine ``ca`` is within ``margin`` of an edge of the band."""
    return min(min(abs(ca - e0), abs(ca - e1)), min(abs(ca - e2), abs(ca - e3))) <= margin


@jit
def geometry(
    owner, target, relative, cos_o, sin_o, cos_t, sin_t, axes, cos_half, eps, full_range,
    max_range, edges, margin, dist, flags, band, band_arg, unsure, unsure_cos,
):  # fmt: skip
    """Distance, field of view and the target's aspect of every pair, and the pairs in the
    fall-off band of the detection probability, written into the caller's arrays.

    Parameters
    ----------
    owner, target : int arrays (P,)
        Observer and target of each pair.
    relative : float array (P, 3), or (observers (N, 3), targets (T, 3)) float arrays
        Target minus observer, m, of each pair, or the positions it is taken from
        (:func:`relative_row`).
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
    edges : float array (4,)
        The cosines of the three-marker band's edges ``(lo, hi, lo + pi/2, hi + pi/2)`` of the
        aspect angle in [0, pi]: the aspect is in the band where its cosine ``c`` has
        ``edges[1] < c < edges[0]`` or ``edges[3] < c < edges[2]``.
    margin : float
        A cosine within this of an edge is not decided here.
    dist : float array (P,) or empty, flags : uint8 array (P,)
        Written: the distance, m (where ``dist`` is not empty); bit 0 of ``flags`` the pair
        inside some camera's cone (or at distance 0), bit 1 the aspect in the three-marker
        band (where decided here), bit 2 the distance below ``max_range``.
    band, band_arg, unsure, unsure_cos : int64, float, int64, float arrays
        Written as far as they reach (the caller keeps them between calls: they are almost
        always empty, and numba boxes each array a kernel returns, about 1.5 us each): the
        pairs with ``full_range < dist < max_range`` in order, their ``pi (dist - full_range)
        / (max_range - full_range)`` (the caller takes the cosine); the pairs whose aspect is
        left to the caller, in order, and their cosines (clipped to [-1, 1], 1 at distance 0).

    Returns
    -------
    B, U : the numbers of band and unsure pairs (where one exceeds its arrays, call again with
    larger ones).
    """
    args = (
        owner, target, relative, cos_o, sin_o, cos_t, sin_t, axes, cos_half, eps, full_range,
        max_range, edges, margin, dist, flags, band, band_arg, unsure, unsure_cos,
    )  # fmt: skip
    if cos_half.size <= _FEW_CAMERAS:  # compiled for each: the cameras' tests spelled out
        return _geometry(*args, _cameras(axes, cos_half))
    return _geometry(*args, None)


@jit
def _geometry(
    owner, target, relative, cos_o, sin_o, cos_t, sin_t, axes, cos_half, eps, full_range,
    max_range, edges, margin, dist, flags, band, band_arg, unsure, unsure_cos, cams,
):  # fmt: skip
    """:func:`geometry` with the cameras ``cams`` (:func:`_cameras`) or None (:func:`_pair`)."""
    p = owner.size
    e0, e1, e2, e3 = edges[0], edges[1], edges[2], edges[3]
    width = max_range - full_range
    b = u = 0
    write_dist = dist.size > 0
    for k in range(p):
        d, inside, ca = _pair(k, owner, target, relative, cos_o, sin_o, cos_t, sin_t, axes,
                              cos_half, cams, eps)  # fmt: skip
        if write_dist:
            dist[k] = d
        flags[k] = (
            np.uint8(inside)
            | (np.uint8(_in_band(ca, e0, e1, e2, e3)) << np.uint8(1))
            | (np.uint8(d < max_range) << np.uint8(2))
        )
        if d > full_range and d < max_range:
            if b < band.size:
                band[b] = k
                band_arg[b] = np.pi * ((d - full_range) / width)
            b += 1
        if _near_edge(ca, e0, e1, e2, e3, margin):
            if u < unsure.size:
                unsure[u] = k
                unsure_cos[u] = ca
            u += 1
    return b, u


@jit(inline="always")
def _marker_row(out, k, x, y, z, d, frac, n_r, l0, l1, l2, bearing_std, planar):
    """``out[k]`` = the relative position ``(x, y, z)`` at distance ``d`` plus the UVDAR error
    of distance fraction ``frac``, from the standard normal draws ``n_r`` and ``(l0, l1, l2)``."""
    if d > 0:
        # planar: u2 enters only as 0 u2, which is 0 z (u2 = z / d has z's sign and is
        # finite): the division is not made
        u0, u1, u2 = x / d, y / d, z if planar else z / d
    else:
        u0 = u1 = u2 = 0.0
    s = (frac * d) * n_r
    if planar:
        l2 = 0.0
    # numpy.einsum's order for three terms: (x0 + x2) + x1
    dot = (l0 * u0 + l2 * u2) + l1 * u1
    b = bearing_std * d
    out[k, 0] = x + (u0 * s + (l0 - u0 * dot) * b)
    out[k, 1] = y + (u1 * s + (l1 - u1 * dot) * b)
    out[k, 2] = z + (0.0 if planar else u2 * s + (l2 - u2 * dot) * b)


@jit
def marker_error(relative, three, n_r, lateral, frac3, frac2, bearing_std, planar):
    """``relative`` plus the UVDAR error
    (:meth:`~shoal.world.sensors.uvdar.UvdarError.apply_markers`), from the standard normal draws
    ``n_r`` (P, 1) and ``lateral`` (P, 3)."""
    p = relative.shape[0]
    out = np.empty_like(relative)
    for k in range(p):
        x, y, z = relative[k, 0], relative[k, 1], relative[k, 2]
        d = math.sqrt(x * x + y * y + z * z)
        _marker_row(
            out, k, x, y, z, d, frac3 if three[k] else frac2, n_r[k, 0], lateral[k, 0],
            lateral[k, 1], lateral[k, 2], bearing_std, planar,
        )  # fmt: skip
    return out


@jit
def _count(flags):
    """How many of ``flags`` are true."""
    m = 0
    for k in range(flags.size):
        m += flags[k]  # no branch: flags are random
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
def _merge(
    keys, start, last, owner, target, seen, width, ordered, pair_keys, pair_rows, step,
    decode_steps, max_gap, out_keys, out_start, out_last, keep,
):  # fmt: skip
    """The tracks after the step, merged from the old ones and the seen pairs' keys (in pair
    order when ``ordered``, else ``pair_keys`` sorted with their rows ``pair_rows``), and
    ``keep`` of the seen pairs: the first ``out_keys.size`` tracks written to ``out_*`` (the
    rest only counted). Returns their number, or -1 when ``ordered`` and the seen pairs'
    keys do not increase, and the lead: the least number of rows the old tracks may lie
    after the first row of ``out_*``, in the same arrays, without a write overtaking an old
    track not yet read (the writes and reads go up together; a new track is written before
    the next old one is read, every other track after its old row is read)."""
    room = out_keys.size
    n_old = keys.size
    m = owner.size if ordered else pair_keys.size
    i = 0
    w = 0
    lead = 0
    prev = np.int64(-1)
    for q in range(m):
        if ordered:
            if not seen[q]:
                continue
            kk, row = np.int64(owner[q]) * width + target[q], q
            if kk <= prev:
                return -1, lead
            prev = kk
        else:
            kk, row = pair_keys[q], pair_rows[q]
        while i < n_old and keys[i] < kk:  # old tracks not seen now: kept while alive
            if step - last[i] <= max_gap:
                lead = max(lead, w - i)
                if w < room:
                    out_keys[w], out_start[w], out_last[w] = keys[i], start[i], last[i]
                w += 1
            i += 1
        s = step
        if i < n_old and keys[i] == kk:
            if step - last[i] <= max_gap:
                s = start[i]
            lead = max(lead, w - i)
            i += 1
        else:
            lead = max(lead, w - i + 1)
        if w < room:
            out_keys[w], out_start[w], out_last[w] = kk, s, step
        keep[row] = step - s >= decode_steps
        w += 1
    while i < n_old:
        if step - last[i] <= max_gap:
            lead = max(lead, w - i)
            if w < room:
                out_keys[w], out_start[w], out_last[w] = keys[i], start[i], last[i]
            w += 1
        i += 1
    return w, lead


@jit
def to_back(buf_keys, buf_start, buf_last, n):
    """The first ``n`` rows of the three buffers moved to their last ``n`` rows (last row
    first: no row is overwritten before it is moved)."""
    off = buf_keys.size - n
    for r in range(n - 1, -1, -1):
        buf_keys[off + r], buf_start[off + r], buf_last[off + r] = (
            buf_keys[r], buf_start[r], buf_last[r]
        )  # fmt: skip


@jit
def identify(
    owner, target, seen, n_targets, step, decode_steps, max_gap, keys, start, last,
    buf_keys, buf_start, buf_last,
):  # fmt: skip
    """One step of the per-pair identification tracks.

    ``keys`` (sorted, unique ``owner * T + target``), ``start`` and ``last`` (the step each
    track began and was last seen) are the tracks before the step. A seen pair continues its
    track when it was seen at most ``max_gap`` steps ago, else starts one now; it is reported
    once its track is ``decode_steps`` old. Returns ``keep`` (P,), the new tracks (the seen
    ones and the old ones not yet expired), sorted by key, and the buffers that hold them.

    Without buffers (``buf_*`` empty) the new tracks are merged in one pass into arrays with
    room for the old ones and a sixteenth more (the tracks change little from step to step)
    and handed back as views of their first rows: held at most an eighth (and 64 tracks)
    beyond their number, else copied to their size; where they outgrow that room, the merge
    goes on counting and is done again into arrays of their size. The buffers returned are
    then empty.

    With buffers (the tracks held in place: ``keys``, ``start``, ``last`` are their last
    rows), the merge counts first and then writes the new tracks from the buffers' first row,
    where they fit and no write overtakes an old track not yet read, else into new buffers
    a sixteenth (and 64 tracks) larger than the new tracks; buffers more than an eighth (and
    64 tracks) larger than the tracks are replaced by such new ones.
    """
    p = owner.size
    width = max(n_targets, 1)
    none = np.empty(0, dtype=np.int64)
    keep = np.zeros(p, dtype=np.bool_)
    pair_keys = pair_rows = none
    in_place = buf_keys.size > 0
    if in_place:
        room = 0  # counted first
        out_keys, out_start, out_last = buf_keys[:0], buf_start[:0], buf_last[:0]
    else:
        room = keys.size + keys.size // 16 + 64
        out_keys, out_start, out_last = _track_arrays(room)
    # merged on the pairs in their order (sorted by observer: the seen pairs' keys increase),
    # else on the seen pairs sorted by key
    # ordered as np.bool_, never a literal True or False: each literal is a signature of _merge
    ordered = np.bool_(True)
    w, lead = _merge(
        keys, start, last, owner, target, seen, width, ordered, none, none, step, decode_steps,
        max_gap, out_keys, out_start, out_last, keep,
    )  # fmt: skip
    if w < 0:
        ordered = np.bool_(False)
        m = _count(seen)
        pair_keys = np.empty(m, dtype=np.int64)
        rows = np.empty(m, dtype=np.int64)
        m = 0
        for k in range(p):
            if seen[k]:
                pair_keys[m] = np.int64(owner[k]) * width + target[k]
                rows[m] = k
                m += 1
        order = _sorted_order(pair_keys, owner, rows)
        pair_keys = pair_keys[order]
        pair_rows = rows[order]
        w, lead = _merge(
            keys, start, last, owner, target, seen, width, ordered, pair_keys, pair_rows, step,
            decode_steps, max_gap, out_keys, out_start, out_last, keep,
        )  # fmt: skip
    if in_place:  # counted: written where they fit, else into new buffers with room
        cap = buf_keys.size
        if w <= cap and lead <= cap - keys.size and cap - w <= w // 8 + 64:
            out_keys, out_start, out_last = buf_keys, buf_start, buf_last
        else:
            out_keys, out_start, out_last = _track_arrays(w + w // 16 + 64)
        buf_keys, buf_start, buf_last = out_keys, out_start, out_last
    elif w > room:  # outgrew the room: written again into arrays of their size
        out_keys, out_start, out_last = _track_arrays(w)
    elif room - w > w // 8 + 64:  # the tracks shrank: not held in arrays of the old room
        out_keys, out_start, out_last = (
            out_keys[:w].copy(), out_start[:w].copy(), out_last[:w].copy()
        )  # fmt: skip
    if in_place or w > room:
        _merge(
            keys, start, last, owner, target, seen, width, ordered, pair_keys, pair_rows, step,
            decode_steps, max_gap, out_keys, out_start, out_last, keep,
        )  # fmt: skip
    return keep, out_keys[:w], out_start[:w], out_last[:w], buf_keys, buf_start, buf_last


@jit
def _track_arrays(size):
    """Arrays for ``size`` identification tracks: keys (int64), start and last (int32: 2^31
    control steps are years of flight)."""
    return (
        np.empty(size, dtype=np.int64), np.empty(size, dtype=np.int32),
        np.empty(size, dtype=np.int32),
    )  # fmt: skip


@jit
def report(
    flags, max_range, band, band_cos, occluded, marker_dropout,
    relative, dist, errors, frac3, frac2, bearing_std, planar,
    owner, target, n_targets, step, decode_steps, max_gap, keys, start, last, dropout,
    bearing_only, u_det, u_mark, n_r, lateral, u_drop, cur, inc, buf_keys, buf_start, buf_last,
):  # fmt: skip
    """The rest of a sensor step after :func:`geometry` (``flags``: bit 0 in view, bit 1 the
    aspect in the three-marker band, bit 2 closer than ``max_range``), in one call: the detection
    probability (1 before ``max_range``, ``(1 + band_cos) / 2`` in the band), the markers left
    after the dropout (two or more: a full estimate; three where the aspect allows), the
    occlusion (``occluded`` (P,) bool, or empty: none), the UVDAR error (with ``errors``; of
    ``relative`` (as :func:`geometry` takes it) at the distances ``dist`` (P,) of
    :func:`geometry`, empty without), the identification tracks (:func:`identify`), the plain
    dropout (``dropout > 0``), and with ``bearing_only`` the bearing-only sightings
    (:func:`~shoal.world.sensors.uvdar.bearing_sightings`).

    The draws, in the sensor's documented order (``u_det`` (P,), ``u_mark`` (P, 3), with
    ``errors`` ``n_r`` (P, 1) and ``lateral`` (P, 3), with ``dropout`` ``u_drop`` (P,)): handed
    in as those arrays when ``cur`` is empty; else made here from the PCG64 state ``cur[0]``
    (:mod:`shoal.world.pcg64`; the arrays are then empty), which is left at the stream's
    position after them.

    ``buf_keys``, ``buf_start``, ``buf_last``: the buffers that hold the tracks, or empty
    (:func:`identify`).

    Returns ``keep`` (P,), ``three`` (P,), the new tracks ``keys, start, last``, the kept
    pairs' ``owner``, ``target``, measured relative position (``relative`` without
    ``errors``) and ``three``, the bearing-only pairs (bool (P,); empty without
    ``bearing_only``), their measured relative positions (B, 3) and the tracks' buffers. The
    errors are computed only for the pairs seen or seen as a bearing only (their draws are made
    for every pair), so no (P, 3) array is made.
    """
    p = flags.size
    drawn = cur.shape[0] == 0
    # the stream's positions: the detection draws (word 0), the markers' (word P), the normals
    # and then the plain dropout's (word 4 P)
    a_hi = a_lo = b_hi = b_lo = c_hi = c_lo = np.uint64(0)
    a_at = 0
    if not drawn:
        a_hi, a_lo = cur[0, 0], cur[0, 1]
        b_hi, b_lo = pcg64.skip(a_hi, a_lo, inc, p)
        c_hi, c_lo = pcg64.skip(a_hi, a_lo, inc, 4 * p)
    # first what is seen (the detection and marker draws), then the errors only for the pairs
    # whose measurement is handed on (seen: kept ones among them; bearing-only sightings):
    # no per-pair float array beyond the caller's
    seen = np.empty(p, dtype=np.bool_)
    three = np.empty(p, dtype=np.bool_)
    bearing = np.zeros(p if bearing_only else 0, dtype=np.bool_)
    has_occ = occluded.size > 0
    q = 0
    s = 0  # pairs seen or seen as a bearing only
    for k in range(p):
        inside = (flags[k] & np.uint8(1)) != 0
        in_band = (flags[k] & np.uint8(2)) != 0
        in_range = (flags[k] & np.uint8(4)) != 0
        p_det = 1.0 if in_range else 0.0
        if q < band.size and band[q] == k:
            p_det = 0.5 * (1.0 + band_cos[q])
            q += 1
        if drawn:
            detected = u_det[k] < p_det
            m0, m1, m2 = u_mark[k, 0], u_mark[k, 1], u_mark[k, 2]
        else:
            if p_det == 1.0 or p_det == 0.0:  # u in [0, 1): the draw cannot change it
                detected = p_det == 1.0
            else:
                # the draws of the pairs since the last one drawn jumped over (a call: a loop
                # of words here, in the pairs' loop, made the whole loop slower)
                a_hi, a_lo = pcg64.skip(a_hi, a_lo, inc, k - a_at)
                u, a_hi, a_lo = pcg64.uniform(a_hi, a_lo, inc)
                a_at = k + 1
                detected = u < p_det
            m0, b_hi, b_lo = pcg64.uniform(b_hi, b_lo, inc)
            m1, b_hi, b_lo = pcg64.uniform(b_hi, b_lo, inc)
            m2, b_hi, b_lo = pcg64.uniform(b_hi, b_lo, inc)
        # bitwise, not short-circuit: the outcomes are random, branches would mispredict
        left0, left1 = m0 >= marker_dropout, m1 >= marker_dropout
        third = (m2 >= marker_dropout) & in_band
        pair = left0 & left1
        shown = not (has_occ and occluded[k])
        sn = detected & inside & (pair | ((left0 | left1) & third)) & shown
        seen[k] = sn
        three[k] = pair & third
        s += sn
        if bearing_only:  # in view and range, not occluded, a marker left, no full estimate
            bn = (not sn) & inside & in_range & shown & (left0 | left1 | third)
            bearing[k] = bn
            s += bn
    # the measurements of those s pairs, in pair order (the error's normals drawn for every
    # pair, in the documented order: the distance errors' before all the lateral ones)
    wanted = np.empty((s, 3))
    if errors:
        # each measured pair's distance error's normal held in its row's first column until
        # the row is written (read as the row's argument, before the write): no array of them
        r = 0
        for k in range(p):
            if drawn:
                x = n_r[k, 0]
            else:  # each normal spelled out (pcg64.ziggurat: faster than a call)
                w, c_hi, c_lo = pcg64.word(c_hi, c_lo, inc)
                x, done, idx, rabs = pcg64.ziggurat(w)
                if not done:
                    x, c_hi, c_lo = pcg64.normal_rest(c_hi, c_lo, inc, idx, rabs, x)
            if seen[k] or (bearing_only and bearing[k]):
                wanted[r, 0] = x
                r += 1
        lat = np.empty(3)
        r = 0
        for k in range(p):
            if drawn:
                for c in range(3):
                    lat[c] = lateral[k, c]
            else:
                for c in range(3):
                    w, c_hi, c_lo = pcg64.word(c_hi, c_lo, inc)
                    x, done, idx, rabs = pcg64.ziggurat(w)
                    if not done:
                        x, c_hi, c_lo = pcg64.normal_rest(c_hi, c_lo, inc, idx, rabs, x)
                    lat[c] = x
            if seen[k] or (bearing_only and bearing[k]):
                x, y, z = relative_row(relative, owner, target, k)
                _marker_row(
                    wanted, r, x, y, z, dist[k], frac3 if three[k] else frac2, wanted[r, 0],
                    lat[0], lat[1], lat[2], bearing_std, planar,
                )  # fmt: skip
                r += 1
    else:
        r = 0
        for k in range(p):
            if seen[k] or (bearing_only and bearing[k]):
                wanted[r, 0], wanted[r, 1], wanted[r, 2] = relative_row(relative, owner, target, k)
                r += 1
    keep, keys, start, last, buf_keys, buf_start, buf_last = identify(
        owner, target, seen, n_targets, step, decode_steps, max_gap, keys, start, last,
        buf_keys, buf_start, buf_last,
    )  # fmt: skip
    if dropout > 0:
        for k in range(p):
            if drawn:
                u = u_drop[k]
            else:
                u, c_hi, c_lo = pcg64.uniform(c_hi, c_lo, inc)
            keep[k] = keep[k] and u >= dropout
    if not drawn:
        cur[0, 0], cur[0, 1] = c_hi, c_lo
    m = _count(keep)
    b_measured = np.empty((_count(bearing), 3))
    # the kept pairs compacted without a branch on keep (which pairs are kept is random):
    # every pair written at the next free row, which advances only past the kept ones (one
    # spare row for the last write); their readings within ``wanted``, where a measured
    # pair's row ``v`` is at or after the row ``r`` it moves to (the bearing-only sightings'
    # rows, none of them kept, copied out as they are passed)
    k_owner = np.empty(m + 1, dtype=np.int32)  # agents and targets: fewer than 2^31
    k_target = np.empty(m + 1, dtype=np.int32)
    k_three = np.empty(m + 1, dtype=np.bool_)
    r = v = w = 0
    for k in range(p):
        k_owner[r], k_target[r], k_three[r] = owner[k], target[k], three[k]
        if seen[k] or (bearing_only and bearing[k]):
            if bearing_only and bearing[k]:
                for c in range(3):
                    b_measured[w, c] = wanted[v, c]
                w += 1
            elif r < v:
                for c in range(3):
                    wanted[r, c] = wanted[v, c]
            v += 1
        r += keep[k]
    # held until the sensor's output is handed on: not the rows of pairs seen but not kept
    k_measured = wanted[:m] if s - m <= s // 8 + 64 else wanted[:m].copy()
    kept = (k_owner[:m], k_target[:m], k_measured, k_three[:m])
    bufs = (buf_keys, buf_start, buf_last)
    return keep, three, keys, start, last, kept, bearing, b_measured, bufs


@jit
def report_plain(*args):  # pragma: no cover - compiled
    """:func:`report` for a sensor without ``bearing_only`` whose tracks are not merged in
    place (the buffers empty): its first six results, without the bearing-only pairs and the
    buffers (all empty then), which are then not handed to Python (numba boxes every array a
    kernel returns, about 1.5 us each)."""
    keep, three, keys, start, last, kept, _, _, _ = report(*args)
    return keep, three, keys, start, last, kept


@jit
def sense_plain(
    owner, target, relative, cos_o, sin_o, cos_t, sin_t, axes, cos_half, eps, full_range,
    max_range, edges, margin, dist, flags, band, band_arg, unsure, unsure_cos, marker_dropout,
    errors, frac3, frac2, bearing_std, planar, n_targets, step, decode_steps, max_gap, keys,
    start, last, dropout, cur, inc,
):  # fmt: skip
    """A sensor step without occlusion, ``bearing_only`` and tracks merged in place, its draws
    from the PCG64 state ``cur``, in one call: :func:`geometry` (the first 20 arguments) and,
    where it leaves nothing to the caller (no pair in the detection probability's fall-off
    band, no aspect near a band edge: ``B = U = 0``), :func:`report` on its flags (the other
    arguments are :func:`report`'s of the same names), one dispatch where the two took two.

    Returns ``B, U`` and :func:`report_plain`'s results; where ``B`` or ``U`` is not 0 those
    are empty and nothing is drawn: the caller goes on from :func:`geometry`'s outputs.
    """
    b, u = geometry(
        owner, target, relative, cos_o, sin_o, cos_t, sin_t, axes, cos_half, eps, full_range,
        max_range, edges, margin, dist, flags, band, band_arg, unsure, unsure_cos,
    )  # fmt: skip
    no_ids = np.empty(0, dtype=np.int64)
    no_steps = np.empty(0, dtype=np.int32)
    no_flags = np.empty(0, dtype=np.bool_)
    no_rows = np.empty(0)
    if b == 0 and u == 0:
        no_rows_3 = np.empty((0, 3))
        keep, three, keys, start, last, kept, _, _, _ = report(
            flags, max_range, no_ids, no_rows, no_flags, marker_dropout, relative, dist, errors,
            frac3, frac2, bearing_std, planar, owner, target, n_targets, step, decode_steps,
            max_gap, keys, start, last, dropout, no_flags.size > 0, no_rows, no_rows_3,
            np.empty((0, 1)), no_rows_3, no_rows, cur, inc, no_ids, no_steps, no_steps,
        )  # fmt: skip
        return b, u, keep, three, keys, start, last, kept
    kept = (no_steps, no_steps, np.empty((0, 3)), no_flags)  # the kept ids: int32
    return b, u, no_flags, no_flags, no_ids, no_steps, no_steps, kept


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
