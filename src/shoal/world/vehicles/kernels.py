"""Compiled physics steps of the shipped vehicle models, and the row helpers they share.

:meth:`TrackerVehicle.step <shoal.world.vehicles.tracker.TrackerVehicle.step>` and
:meth:`IdealVehicle.step <shoal.world.vehicles.ideal.IdealVehicle.step>` (and their multi-step
:meth:`advance`, which the simulator calls once per control period) run these kernels; the
equations they implement are documented in :mod:`shoal.world.vehicles.tracker` and
:mod:`shoal.world.vehicles.ideal`. One call runs any number of physics steps over all agents, row by
row (the tracker: blocks of rows, vectorized), so a control period of 100,000 agents is one
compiled loop instead of ten steps of about 45 numpy operations on (N, 3) arrays.

The kernels update ``p``, ``v``, ``a`` (N, 3) in place (the callers hand in copies) and return
the model's clock after the steps. ``planar`` pins z to ``altitude`` (N,) m after every step
(2-D scenarios). Results do not depend on the number of threads or on the other rows: each
row is its own chain.

Public for other compiled code (a new vehicle model, the interferers): the row helpers
:func:`dot3` and :func:`clamp3` (inlined into the caller, same bits as the numpy forms they
replace), :func:`own_rows` and :func:`kernel_inputs` (a kernel's writable inputs) and the
constants :data:`NO_ALTITUDE` and :data:`TIME_EPS`.

What this module is not: the vehicle interface (:mod:`shoal.world.vehicles.base`) or a place for
models that have no compiled step; those implement :meth:`Vehicle.step` themselves.
"""

from __future__ import annotations

import numpy as np

from shoal.jit import jit, prange

__all__ = [
    "NO_ALTITUDE",
    "TIME_EPS",
    "clamp3",
    "dot3",
    "ideal_steps",
    "kernel_inputs",
    "own_rows",
    "tracker_arc",
    "tracker_arc_into",
    "tracker_follow",
    "tracker_steps",
    "tracker_target",
]

_F64 = np.dtype(np.float64)

#: The ``altitude`` argument of a kernel when ``planar`` is False.
NO_ALTITUDE = np.zeros(0)


#: Below this (s), what is left of a control period is rounding from summing physics steps.
TIME_EPS = 1e-12


def own_rows(x: np.ndarray) -> np.ndarray:
    """A C-contiguous float64 copy of ``x`` for a kernel to write into.

    Parameters
    ----------
    x : array_like, shape (N, 3) or (3 N,)
        Rows of any unit.

    Returns
    -------
    ndarray, shape (N, 3)
        A fresh copy (never a view of ``x``), same unit.
    """
    if type(x) is np.ndarray and x.dtype == _F64 and x.ndim == 2 and x.shape[1] == 3:
        return x.copy()  # (a C-contiguous copy whatever the layout of x)
    return np.array(x, dtype=np.float64, order="C", copy=True).reshape(-1, 3)


def kernel_inputs(state, altitude):
    """Fresh rows of ``state`` for a stepping kernel, and its altitude arguments.

    Parameters
    ----------
    state : VehicleState
        Positions m, velocities m/s, accelerations m/s^2, each (N, 3); not modified.
    altitude : array_like, shape (N,), or None
        The z each agent is pinned to, m (2-D scenarios), or None.

    Returns
    -------
    p, v, a : ndarray, shape (N, 3)
        Copies of position m, velocity m/s and acceleration m/s^2 (see :func:`own_rows`).
    planar : bool
        Whether ``altitude`` was given.
    alt : ndarray, shape (N,) or (0,)
        The altitudes m, or :data:`NO_ALTITUDE`.
    """
    p, v, a = own_rows(state.position), own_rows(state.velocity), own_rows(state.acceleration)
    planar = altitude is not None
    alt = np.ascontiguousarray(altitude, dtype=float) if planar else NO_ALTITUDE
    return p, v, a, planar, alt


@jit(inline="always")
def dot3(x0, x1, x2, y0, y1, y2):
    """Dot product of two 3-vectors given by components, for compiled code.

    Summed as ``(x0 y0 + x2 y2) + x1 y1``: the order numpy's ``einsum`` used, so callers
    that replaced it keep the same bits. The unit is the product of the inputs' units.
    """
    return (x0 * y0 + x2 * y2) + x1 * y1


@jit(inline="always")
def clamp3(x0, x1, x2, limit):
    """:func:`~shoal.world.vehicles.base.clamp_norm` of one 3-vector, for compiled code.

    ``x0, x1, x2`` are its components and ``limit`` the largest norm, same unit (>= 0);
    returns the three components of ``x * min(1, limit / |x|)``. Well inside the ball the
    scale is exactly 1 (limit / |x| > 1), so the square root and division are skipped there
    without changing a bit.
    """
    q = x0 * x0 + x1 * x1 + x2 * x2
    if q < 0.98 * (limit * limit):
        return x0, x1, x2
    s = min(1.0, limit / max(np.sqrt(q), 1e-300))
    return x0 * s, x1 * s, x2 * s


@jit(inline="always")
def _longer(x0, x1, x2, limit):
    """``|x| > limit`` for one row."""
    q = x0 * x0 + x1 * x1 + x2 * x2
    if q < 0.98 * (limit * limit):
        return False
    return np.sqrt(q) > limit


@jit(inline="always")
def _clip(x, lo, hi):
    return min(max(x, lo), hi)


@jit(inline="always")
def _arc(p0, v0, ak, tau, tau2, moving):
    """One axis of the target arc: ``p_t``, ``v_t``, ``a_ff`` (zero velocity past its end)."""
    pt = p0 + v0 * tau + 0.5 * ak * tau2
    if moving:
        return pt, v0 + ak * tau, ak
    return pt, 0.0, 0.0


@jit
def tracker_target(p, p0, v0, ak, elapsed, period, eps):
    """Target position (N, 3) m, velocity m/s and feed-forward acceleration m/s^2 now."""
    n = p.shape[0]
    pt, vt, af = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    tau = min(elapsed, period)
    tau2 = tau**2
    moving = elapsed < period - eps
    for i in range(n):
        for c in range(3):
            pt[i, c], vt[i, c], af[i, c] = _arc(p0[i, c], v0[i, c], ak[i, c], tau, tau2, moving)
    return pt, vt, af


@jit
def tracker_arc(p, v, ref, period, damping):
    """The arc of a new reference: ``p_k``, ``v_k`` (copies) and
    ``a_k = 2 (p_ref - p_k - v_k T) / T^2 - c v_k`` (N, 3) m/s^2."""
    n = p.shape[0]
    p0, v0, ak = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    tracker_arc_into(p, v, ref, period, damping, p0, v0, ak)
    return p0, v0, ak


@jit
def tracker_arc_into(p, v, ref, period, damping, p0, v0, ak):
    """:func:`tracker_arc` into ``p0``, ``v0``, ``ak`` (N, 3), buffers kept from one
    control step to the next (none of them ``p``, ``v`` or ``ref``)."""
    n = p.shape[0]
    t2 = period**2
    for i in range(n):
        for c in range(3):
            p0[i, c], v0[i, c] = p[i, c], v[i, c]
            ak[i, c] = 2.0 * (ref[i, c] - p[i, c] - v[i, c] * period) / t2 - damping * v[i, c]


#: Agents per block of :func:`tracker_steps`: one block's state, axis by axis, stays in L1.
_BLOCK = 64

# rows of a block's scratch (structure of arrays, one agent a column): state, arc (``_HAK``:
# ``0.5 * ak``, the first product of ``0.5 * ak * tau2``), altitude, and the step being
# taken (``_D``: a_des, then a + da, then da; ``_VF``: the velocity before the speed limit)
_P, _V, _A, _P0, _V0, _AK, _HAK, _ALT, _D, _VF = 0, 3, 6, 9, 12, 15, 18, 21, 22, 25
_ROWS = 28


@jit(inline="always")
def _scale(x0, x1, x2, limit, inside, full):
    """The scale of :func:`clamp3` (``inside``: ``0.98 * (limit * limit)``), its square root
    and division computed for every agent (branch-free) when ``full``, else 1 (a block with
    every agent well inside); ``x * 1.0`` is ``x``, so the bits are :func:`clamp3`'s."""
    if not full:
        return 1.0
    q = x0 * x0 + x1 * x1 + x2 * x2
    s = min(1.0, limit / max(np.sqrt(q), 1e-300))
    return 1.0 if q < inside else s


@jit(inline="always")
def _outside(x0, x1, x2, inside):
    """1 unless ``|x|^2 < inside`` (nan: 1), as an integer to count."""
    return 0 if x0 * x0 + x1 * x1 + x2 * x2 < inside else 1


@jit(inline="always")
def _law_axis(p0, v0, ak, hak, p, v, tau, tau2, has_ref, arc_moving, kp, kv):
    """One axis of ``a_ff + K_p (p_t - p) + K_v (v_t - v)``; no reference yet: hold ``p``.
    Branch-free: ``arc_moving`` is has_ref and the arc not over, ``hak`` is ``0.5 * ak`` (the
    first product of ``0.5 * ak * tau2``)."""
    pa = p0 + v0 * tau + hak * tau2
    va = v0 + ak * tau
    pt = pa if has_ref else p
    vt = va if arc_moving else 0.0
    af = ak if arc_moving else 0.0
    return af + kp * (pt - p) + kv * (vt - v)


@jit(inline="always")
def _jerk(a0, a1, a2, x0, x1, x2, amax, ain, ka, jmax, dt, full):
    """a_des ``x`` on the acceleration ball, jerk in its per-axis box: ``a + da``."""
    f = _scale(x0, x1, x2, amax, ain, full)
    c0 = a0 + _clip(ka * (x0 * f - a0), -jmax, jmax) * dt
    c1 = a1 + _clip(ka * (x1 * f - a1), -jmax, jmax) * dt
    c2 = a2 + _clip(ka * (x2 * f - a2), -jmax, jmax) * dt
    return c0, c1, c2


@jit(inline="always")
def _slide(a0, a1, a2, c0, c1, c2, amax, ain, lo, hi, full):
    """``a + da`` projected on the ball, the change re-clipped per axis: ``da``."""
    f = _scale(c0, c1, c2, amax, ain, full)
    return _clip(c0 * f - a0, lo, hi), _clip(c1 * f - a1, lo, hi), _clip(c2 * f - a2, lo, hi)


@jit(inline="always")
def _keep(a0, a1, a2, d0, d1, d2, r2, tol, rin):
    """Whether ``da`` is kept whole: a start outside the ball (up to rounding), or ``a + da``
    well inside it (convexity); else :func:`_shorten` (``qc``: ``|a|^2 - amax^2``)."""
    qc = dot3(a0, a1, a2, a0, a1, a2) - r2
    e0, e1, e2 = a0 + d0, a1 + d1, a2 + d2
    return (qc > tol) | (e0 * e0 + e1 * e1 + e2 * e2 < rin), qc


@jit(inline="always")
def _shorten(a0, a1, a2, d0, d1, d2, r2, tol, rin):
    """The largest s in [0, 1] with ``|a + s da| <= amax`` (1 where :func:`_keep`)."""
    keep, qc = _keep(a0, a1, a2, d0, d1, d2, r2, tol, rin)
    qa = dot3(d0, d1, d2, d0, d1, d2)
    qb = dot3(a0, a1, a2, d0, d1, d2)
    disc = max(qb * qb - qa * min(qc, 0.0), 0.0)
    root = _clip((-qb + np.sqrt(disc)) / qa, 0.0, 1.0)
    return 1.0 if keep or not qa > 0.0 else root


@jit(inline="always")
def _speed(vf0, vf1, vf2, vmax, vin, full):
    """:func:`clamp3` of the velocity and :func:`_longer` (branch-free when ``full``)."""
    if not full:
        return vf0, vf1, vf2, False
    qv = vf0 * vf0 + vf1 * vf1 + vf2 * vf2
    rv = np.sqrt(qv)
    inside = qv < vin
    f = 1.0 if inside else min(1.0, vmax / max(rv, 1e-300))
    return vf0 * f, vf1 * f, vf2 * f, not inside and rv > vmax


@jit(parallel=True, size_arg=0)
def tracker_follow(
    p, v, a, ref, damping, p0, v0, ak, period, dt, steps, eps, kp, kv, ka, amax, jmax, vmax,
    planar, altitude,
):  # fmt: skip
    """A new reference ``ref`` (N, 3) m and the ``steps`` physics steps after it in one call:
    :func:`tracker_arc_into` (``damping`` 1/s) into ``p0``, ``v0``, ``ak``, then
    :func:`tracker_steps` from the start of the arc (the same arithmetic, so the same bits).
    Returns the elapsed time after the steps, s."""
    tracker_arc_into(p, v, ref, period, damping, p0, v0, ak)
    return _steps(
        p, v, a, p0, v0, ak, True, 0.0, period, dt, steps, eps, kp, kv, ka, amax, jmax, vmax,
        planar, altitude,
    )  # fmt: skip


@jit(parallel=True, size_arg=0)
def tracker_steps(
    p, v, a, p0, v0, ak, has_ref, elapsed, period, dt, steps, eps,
    kp, kv, ka, amax, jmax, vmax, planar, altitude,
):  # fmt: skip
    """``steps`` physics steps of the tracker (equations: :mod:`shoal.world.vehicles.tracker`).

    ``p0``, ``v0``, ``ak`` (N, 3): the arc of the current reference (ignored unless
    ``has_ref``); ``elapsed`` s since the reference, ``period`` T s. Returns the new elapsed.

    Agents go in blocks of :data:`_BLOCK`, copied axis by axis into a scratch array (one row
    an axis of a quantity, one column an agent; the last block padded with zeros) for all the
    steps. A step is a few loops over the block's agents, each branch-free straight-line code
    that the compiler vectorizes, with dependency chains short enough for the core to overlap
    many agents. Each limit's square root and division are computed for every agent of the
    block and selected (the shortcuts of :func:`clamp3` and :func:`_longer` as selects),
    or skipped when no agent of the block needs them (scale exactly 1). That gives the same
    bits as the row-by-row form: packed IEEE operations round as the scalar ones do, and
    nothing is reordered or fused.
    """
    return _steps(
        p, v, a, p0, v0, ak, has_ref, elapsed, period, dt, steps, eps, kp, kv, ka, amax, jmax,
        vmax, planar, altitude,
    )  # fmt: skip


@jit(inline="always")
def _steps(
    p, v, a, p0, v0, ak, has_ref, elapsed, period, dt, steps, eps,
    kp, kv, ka, amax, jmax, vmax, planar, altitude,
):  # fmt: skip
    """The body of :func:`tracker_steps` and :func:`tracker_follow`, inlined into each (its
    loop over the blocks is theirs: parallel in their parallel variants)."""
    n = p.shape[0]
    r2 = amax**2
    tol = 1e-9 * r2  # a start on the acceleration sphere up to rounding counts as inside
    hdt, hdt2, dt2_6 = 0.5 * dt, 0.5 * dt**2, dt**2 / 6.0  # j dt^3 / 6 = da dt^2 / 6
    lo, hi = -jmax * dt, jmax * dt
    # well inside these (|x|^2 below) a clamp's scale is exactly 1 (limit / |x| > 1)
    ain, vin, rin = 0.98 * (amax * amax), 0.98 * (vmax * vmax), 0.98 * r2
    taus = np.empty(steps)
    tau2s = np.empty(steps)
    movings = np.empty(steps, dtype=np.bool_)
    for k in range(steps):  # the model's clock, one physics step at a time
        taus[k] = min(elapsed, period)
        tau2s[k] = taus[k] ** 2
        movings[k] = elapsed < period - eps
        elapsed += dt
    # blocks of agents: the steps of one agent form a long dependency chain, so a block's
    # agents are interleaved (and vectorized) to keep the core busy; blocks go to the cores
    # one call a block: see _tracker_block (the block's index as int64, as the serial loop's:
    # the parallel loop's index is unsigned, another signature of the body)
    for blk in prange((n + _BLOCK - 1) // _BLOCK):
        _tracker_block(
            np.int64(blk), n, p, v, a, p0, v0, ak, has_ref, steps, taus, tau2s, movings, dt, kp,
            kv, ka, amax, jmax, vmax, planar, altitude, r2, tol, hdt, hdt2, dt2_6, lo,
            hi, ain, vin, rin,
        )  # fmt: skip
    return elapsed


@jit()
def _tracker_block(
    blk, n, p, v, a, p0, v0, ak, has_ref, steps, taus, tau2s, movings, dt, kp, kv, ka, amax,
    jmax, vmax, planar, altitude, r2, tol, hdt, hdt2, dt2_6, lo, hi, ain, vin, rin,
):  # fmt: skip
    """Block ``blk`` of :func:`tracker_steps`: its agents' ``steps`` physics steps, ``p``,
    ``v``, ``a`` updated in place (the other arguments are the kernel's, and the constants
    it derives from them). A function of its own, so that the kernel's parallel loop holds
    one call and numba compiles this body once for both variants."""
    i0 = blk * _BLOCK
    m = min(n, i0 + _BLOCK) - i0
    s = np.empty((_ROWS, _BLOCK))
    for j in range(m):
        r = i0 + j
        s[_P, j], s[_P + 1, j], s[_P + 2, j] = p[r, 0], p[r, 1], p[r, 2]
        s[_V, j], s[_V + 1, j], s[_V + 2, j] = v[r, 0], v[r, 1], v[r, 2]
        s[_A, j], s[_A + 1, j], s[_A + 2, j] = a[r, 0], a[r, 1], a[r, 2]
        s[_P0, j], s[_P0 + 1, j], s[_P0 + 2, j] = p0[r, 0], p0[r, 1], p0[r, 2]
        s[_V0, j], s[_V0 + 1, j], s[_V0 + 2, j] = v0[r, 0], v0[r, 1], v0[r, 2]
        s[_AK, j], s[_AK + 1, j], s[_AK + 2, j] = ak[r, 0], ak[r, 1], ak[r, 2]
        s[_ALT, j] = altitude[r] if planar else 0.0
    for c in range(_D):  # the last block's padding: zeros, harmless in every formula
        for j in range(m, _BLOCK):
            s[c, j] = 0.0
    for c in range(3):
        for j in range(_BLOCK):
            s[_HAK + c, j] = 0.5 * s[_AK + c, j]
    for k in range(steps):
        tau, tau2 = taus[k], tau2s[k]
        arc_moving = has_ref and movings[k]
        out = 0  # agents of the block outside the inner ball of the next limit
        for j in range(_BLOCK):
            x0 = _law_axis(
                s[_P0, j], s[_V0, j], s[_AK, j], s[_HAK, j], s[_P, j], s[_V, j], tau, tau2,
                has_ref, arc_moving, kp, kv,
            )  # fmt: skip
            x1 = _law_axis(
                s[_P0 + 1, j], s[_V0 + 1, j], s[_AK + 1, j], s[_HAK + 1, j], s[_P + 1, j],
                s[_V + 1, j], tau, tau2, has_ref, arc_moving, kp, kv,
            )  # fmt: skip
            x2 = _law_axis(
                s[_P0 + 2, j], s[_V0 + 2, j], s[_AK + 2, j], s[_HAK + 2, j], s[_P + 2, j],
                s[_V + 2, j], tau, tau2, has_ref, arc_moving, kp, kv,
            )  # fmt: skip
            s[_D, j], s[_D + 1, j], s[_D + 2, j] = x0, x1, x2
            out += _outside(x0, x1, x2, ain)
        # a_des on the acceleration ball, jerk in its per-axis box: a + da
        full, out = out > 0, 0
        for j in range(_BLOCK if full else 0):
            a0, a1, a2 = s[_A, j], s[_A + 1, j], s[_A + 2, j]
            x0, x1, x2 = s[_D, j], s[_D + 1, j], s[_D + 2, j]
            c0, c1, c2 = _jerk(a0, a1, a2, x0, x1, x2, amax, ain, ka, jmax, dt, True)
            s[_D, j], s[_D + 1, j], s[_D + 2, j] = c0, c1, c2
            out += _outside(c0, c1, c2, ain)
        for j in range(0 if full else _BLOCK):
            a0, a1, a2 = s[_A, j], s[_A + 1, j], s[_A + 2, j]
            x0, x1, x2 = s[_D, j], s[_D + 1, j], s[_D + 2, j]
            c0, c1, c2 = _jerk(a0, a1, a2, x0, x1, x2, amax, ain, ka, jmax, dt, False)
            s[_D, j], s[_D + 1, j], s[_D + 2, j] = c0, c1, c2
            out += _outside(c0, c1, c2, ain)
        # keep |a1| <= amax with the jerk still in its box: slide along the ball
        # (projection), re-clip the change per axis, shorten it if that left the ball
        full, out = out > 0, 0
        for j in range(_BLOCK if full else 0):
            a0, a1, a2 = s[_A, j], s[_A + 1, j], s[_A + 2, j]
            c0, c1, c2 = s[_D, j], s[_D + 1, j], s[_D + 2, j]
            d0, d1, d2 = _slide(a0, a1, a2, c0, c1, c2, amax, ain, lo, hi, True)
            s[_D, j], s[_D + 1, j], s[_D + 2, j] = d0, d1, d2
            keep, _ = _keep(a0, a1, a2, d0, d1, d2, r2, tol, rin)
            out += 0 if keep | (not dot3(d0, d1, d2, d0, d1, d2) > 0.0) else 1
        for j in range(0 if full else _BLOCK):
            a0, a1, a2 = s[_A, j], s[_A + 1, j], s[_A + 2, j]
            c0, c1, c2 = s[_D, j], s[_D + 1, j], s[_D + 2, j]
            d0, d1, d2 = _slide(a0, a1, a2, c0, c1, c2, amax, ain, lo, hi, False)
            s[_D, j], s[_D + 1, j], s[_D + 2, j] = d0, d1, d2
            keep, _ = _keep(a0, a1, a2, d0, d1, d2, r2, tol, rin)
            out += 0 if keep | (not dot3(d0, d1, d2, d0, d1, d2) > 0.0) else 1
        for j in range(_BLOCK if out > 0 else 0):
            a0, a1, a2 = s[_A, j], s[_A + 1, j], s[_A + 2, j]
            d0, d1, d2 = s[_D, j], s[_D + 1, j], s[_D + 2, j]
            f = _shorten(a0, a1, a2, d0, d1, d2, r2, tol, rin)
            s[_D, j], s[_D + 1, j], s[_D + 2, j] = d0 * f, d1 * f, d2 * f
        # constant-jerk integration (jerk da / dt); past the speed ball, the
        # straight-line velocity
        out = 0
        for j in range(_BLOCK):
            vf0 = s[_V, j] + s[_A, j] * dt + s[_D, j] * hdt
            vf1 = s[_V + 1, j] + s[_A + 1, j] * dt + s[_D + 1, j] * hdt
            vf2 = s[_V + 2, j] + s[_A + 2, j] * dt + s[_D + 2, j] * hdt
            s[_VF, j], s[_VF + 1, j], s[_VF + 2, j] = vf0, vf1, vf2
            out += _outside(vf0, vf1, vf2, vin)
        full = out > 0
        for j in range(_BLOCK):
            pa0, pa1, pa2 = s[_P, j], s[_P + 1, j], s[_P + 2, j]
            va0, va1, va2 = s[_V, j], s[_V + 1, j], s[_V + 2, j]
            a0, a1, a2 = s[_A, j], s[_A + 1, j], s[_A + 2, j]
            d0, d1, d2 = s[_D, j], s[_D + 1, j], s[_D + 2, j]
            vf0, vf1, vf2 = s[_VF, j], s[_VF + 1, j], s[_VF + 2, j]
            if full:
                w0, w1, w2, longer = _speed(vf0, vf1, vf2, vmax, vin, True)
            else:
                w0, w1, w2, longer = _speed(vf0, vf1, vf2, vmax, vin, False)
            if longer:
                q0 = pa0 + 0.5 * (va0 + w0) * dt
                q1 = pa1 + 0.5 * (va1 + w1) * dt
                q2 = pa2 + 0.5 * (va2 + w2) * dt
            else:
                q0 = pa0 + va0 * dt + a0 * hdt2 + d0 * dt2_6
                q1 = pa1 + va1 * dt + a1 * hdt2 + d1 * dt2_6
                q2 = pa2 + va2 * dt + a2 * hdt2 + d2 * dt2_6
            s[_P, j], s[_P + 1, j] = q0, q1
            s[_V, j], s[_V + 1, j] = w0, w1
            s[_A, j], s[_A + 1, j] = a0 + d0, a1 + d1
            s[_P + 2, j] = s[_ALT, j] if planar else q2
            s[_V + 2, j] = 0.0 if planar else w2
            s[_A + 2, j] = 0.0 if planar else a2 + d2
    for j in range(m):
        r = i0 + j
        p[r, 0], p[r, 1], p[r, 2] = s[_P, j], s[_P + 1, j], s[_P + 2, j]
        v[r, 0], v[r, 1], v[r, 2] = s[_V, j], s[_V + 1, j], s[_V + 2, j]
        a[r, 0], a[r, 1], a[r, 2] = s[_A, j], s[_A + 1, j], s[_A + 2, j]


@jit
def ideal_steps(p, v, a, accel, remaining, dt, steps, eps, vmax, planar, altitude):
    """``steps`` physics steps of the ideal model (equations: :mod:`shoal.world.vehicles.ideal`).

    ``accel`` (N, 3) m/s^2: the commanded acceleration; ``remaining`` s of the control
    period. Returns the new remaining time.
    """
    n = p.shape[0]
    for _ in range(steps):
        # part of the step still inside the control period (constant a), the rest coasts
        t1 = min(dt, remaining) if remaining > eps else 0.0
        remaining = max(0.0, remaining - dt)
        frac = t1 / dt
        for i in range(n):
            vf0 = v[i, 0] + accel[i, 0] * t1
            vf1 = v[i, 1] + accel[i, 1] * t1
            vf2 = v[i, 2] + accel[i, 2] * t1
            w0, w1, w2 = clamp3(vf0, vf1, vf2, vmax)
            clamped = _longer(vf0, vf1, vf2, vmax)
            # trapezoid: exact for the constant (possibly reduced) acceleration of the segment
            q0 = p[i, 0] + 0.5 * (v[i, 0] + w0) * t1 + w0 * (dt - t1)
            q1 = p[i, 1] + 0.5 * (v[i, 1] + w1) * t1 + w1 * (dt - t1)
            q2 = p[i, 2] + 0.5 * (v[i, 2] + w2) * t1 + w2 * (dt - t1)
            if t1 > 0.0:
                if clamped:
                    s0, s1, s2 = (w0 - v[i, 0]) / t1, (w1 - v[i, 1]) / t1, (w2 - v[i, 2]) / t1
                else:
                    s0, s1, s2 = accel[i, 0], accel[i, 1], accel[i, 2]
            else:
                s0 = s1 = s2 = 0.0
            p[i, 0], p[i, 1], p[i, 2] = q0, q1, q2
            v[i, 0], v[i, 1], v[i, 2] = w0, w1, w2
            a[i, 0], a[i, 1], a[i, 2] = s0 * frac, s1 * frac, s2 * frac
            if planar:
                p[i, 2] = altitude[i]
                v[i, 2] = 0.0
                a[i, 2] = 0.0
    return remaining
