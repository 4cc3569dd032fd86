"""The physics steps of the shipped vehicle models, compiled: the one implementation.

:meth:`TrackerVehicle.step <shoal.vehicles.tracker.TrackerVehicle.step>` and
:meth:`IdealVehicle.step <shoal.vehicles.ideal.IdealVehicle.step>` (and their multi-step
:meth:`advance`, which the simulator calls once per control period) run these kernels; the
equations they implement are documented in :mod:`shoal.vehicles.tracker` and
:mod:`shoal.vehicles.ideal`. One call runs any number of physics steps over all agents, row by
row, so a control period of 100,000 agents is one compiled loop instead of ten steps of about
45 numpy operations on (N, 3) arrays.

The kernels update ``p``, ``v``, ``a`` (N, 3) in place (the callers hand in copies) and return
the model's clock after the steps. ``planar`` pins z to ``altitude`` (N,) m after every step
(2-D scenarios). Results do not depend on the number of threads: each row is its own chain.

What this module is not: the vehicle interface (:mod:`shoal.vehicles.base`) or a place for
models that have no compiled step; those implement :meth:`Vehicle.step` themselves.
"""

from __future__ import annotations

import numpy as np

from shoal._jit import jit, prange

__all__ = [
    "NO_ALTITUDE",
    "ideal_steps",
    "own_rows",
    "tracker_arc",
    "tracker_steps",
    "tracker_target",
]

#: The ``altitude`` argument of a kernel when ``planar`` is False.
NO_ALTITUDE = np.zeros(0)


#: Below this (s), what is left of a control period is rounding from summing physics steps.
TIME_EPS = 1e-12


def own_rows(x: np.ndarray) -> np.ndarray:
    """A C-contiguous float64 copy of ``x`` (N, 3) for a kernel to write into."""
    return np.array(x, dtype=np.float64, order="C", copy=True).reshape(-1, 3)


def kernel_inputs(state, altitude):
    """Fresh (p, v, a) rows of ``state`` for a stepping kernel, and its altitude arguments."""
    p, v, a = own_rows(state.position), own_rows(state.velocity), own_rows(state.acceleration)
    planar = altitude is not None
    alt = np.ascontiguousarray(altitude, dtype=float) if planar else NO_ALTITUDE
    return p, v, a, planar, alt


@jit(inline="always")
def _dot3(x0, x1, x2, y0, y1, y2):
    """Row dot product (summed in the order numpy's einsum used, kept for the same bits)."""
    return (x0 * y0 + x2 * y2) + x1 * y1


@jit(inline="always")
def _clamp3(x0, x1, x2, limit):
    """``clamp_norm`` of one row. Well inside the ball the scale is exactly 1 (limit / |x| > 1),
    so the square root and division are skipped there without changing a bit."""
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
    t2 = period**2
    for i in range(n):
        for c in range(3):
            p0[i, c], v0[i, c] = p[i, c], v[i, c]
            ak[i, c] = 2.0 * (ref[i, c] - p[i, c] - v[i, c] * period) / t2 - damping * v[i, c]
    return p0, v0, ak


@jit(inline="always")
def _law_axis(p0, v0, ak, p, v, tau, tau2, moving, has_ref, kp, kv):
    """One axis of ``a_ff + K_p (p_t - p) + K_v (v_t - v)``; no reference yet: hold ``p``."""
    if has_ref:
        pt, vt, af = _arc(p0, v0, ak, tau, tau2, moving)
    else:
        pt, vt, af = p, 0.0, 0.0
    return af + kp * (pt - p) + kv * (vt - v)


@jit(parallel=True, size_arg=0)
def tracker_steps(
    p, v, a, p0, v0, ak, has_ref, elapsed, period, dt, steps, eps,
    kp, kv, ka, amax, jmax, vmax, planar, altitude,
):  # fmt: skip
    """``steps`` physics steps of the tracker (equations: :mod:`shoal.vehicles.tracker`).

    ``p0``, ``v0``, ``ak`` (N, 3): the arc of the current reference (ignored unless
    ``has_ref``); ``elapsed`` s since the reference, ``period`` T s. Returns the new elapsed.
    """
    n = p.shape[0]
    r2 = amax**2
    tol = 1e-9 * r2  # a start on the acceleration sphere up to rounding counts as inside
    hdt, hdt2, dt2_6 = 0.5 * dt, 0.5 * dt**2, dt**2 / 6.0  # j dt^3 / 6 = da dt^2 / 6
    lo, hi = -jmax * dt, jmax * dt
    taus = np.empty(steps)
    tau2s = np.empty(steps)
    movings = np.empty(steps, dtype=np.bool_)
    for k in range(steps):  # the model's clock, one physics step at a time
        taus[k] = min(elapsed, period)
        tau2s[k] = taus[k] ** 2
        movings[k] = elapsed < period - eps
        elapsed += dt
    # blocks of agents: the steps of one agent form a long dependency chain, so a block's
    # agents are interleaved to keep the core busy, and blocks go to the cores
    for blk in prange((n + 63) // 64):
        i0, i1 = blk * 64, min(n, blk * 64 + 64)
        for k in range(steps):
            tau, tau2, moving = taus[k], tau2s[k], movings[k]
            for i in range(i0, i1):
                x0 = _law_axis(
                    p0[i, 0], v0[i, 0], ak[i, 0], p[i, 0], v[i, 0], tau, tau2, moving, has_ref,
                    kp, kv,
                )  # fmt: skip
                x1 = _law_axis(
                    p0[i, 1], v0[i, 1], ak[i, 1], p[i, 1], v[i, 1], tau, tau2, moving, has_ref,
                    kp, kv,
                )  # fmt: skip
                x2 = _law_axis(
                    p0[i, 2], v0[i, 2], ak[i, 2], p[i, 2], v[i, 2], tau, tau2, moving, has_ref,
                    kp, kv,
                )  # fmt: skip
                # a_des on the acceleration ball, jerk in its per-axis box
                d0, d1, d2 = _clamp3(x0, x1, x2, amax)
                a0, a1, a2 = a[i, 0], a[i, 1], a[i, 2]
                d0 = _clip(ka * (d0 - a0), -jmax, jmax) * dt
                d1 = _clip(ka * (d1 - a1), -jmax, jmax) * dt
                d2 = _clip(ka * (d2 - a2), -jmax, jmax) * dt
                # keep |a1| <= amax with the jerk still in its box: slide along the ball
                # (projection), re-clip the change per axis, shorten it if that left the ball
                c0, c1, c2 = _clamp3(a0 + d0, a1 + d1, a2 + d2, amax)
                d0, d1, d2 = _clip(c0 - a0, lo, hi), _clip(c1 - a1, lo, hi), _clip(c2 - a2, lo, hi)
                # largest s in [0, 1] with |a + s da| <= amax (a start outside keeps all of
                # da); 1 without the root when a + da is well inside the ball (convexity)
                qc = _dot3(a0, a1, a2, a0, a1, a2) - r2
                e0, e1, e2 = a0 + d0, a1 + d1, a2 + d2
                if qc > tol or e0 * e0 + e1 * e1 + e2 * e2 < 0.98 * r2:
                    s = 1.0
                else:
                    qa = _dot3(d0, d1, d2, d0, d1, d2)
                    qb = _dot3(a0, a1, a2, d0, d1, d2)
                    qc = min(qc, 0.0)
                    disc = max(qb * qb - qa * qc, 0.0)
                    s = _clip((-qb + np.sqrt(disc)) / qa, 0.0, 1.0) if qa > 0.0 else 1.0
                    d0, d1, d2 = d0 * s, d1 * s, d2 * s
                # constant-jerk integration (jerk da / dt); past the speed ball, the
                # straight-line velocity
                vf0 = v[i, 0] + a0 * dt + d0 * hdt
                vf1 = v[i, 1] + a1 * dt + d1 * hdt
                vf2 = v[i, 2] + a2 * dt + d2 * hdt
                w0, w1, w2 = _clamp3(vf0, vf1, vf2, vmax)
                if _longer(vf0, vf1, vf2, vmax):
                    q0 = p[i, 0] + 0.5 * (v[i, 0] + w0) * dt
                    q1 = p[i, 1] + 0.5 * (v[i, 1] + w1) * dt
                    q2 = p[i, 2] + 0.5 * (v[i, 2] + w2) * dt
                else:
                    q0 = p[i, 0] + v[i, 0] * dt + a0 * hdt2 + d0 * dt2_6
                    q1 = p[i, 1] + v[i, 1] * dt + a1 * hdt2 + d1 * dt2_6
                    q2 = p[i, 2] + v[i, 2] * dt + a2 * hdt2 + d2 * dt2_6
                p[i, 0], p[i, 1], p[i, 2] = q0, q1, q2
                v[i, 0], v[i, 1], v[i, 2] = w0, w1, w2
                a[i, 0], a[i, 1], a[i, 2] = a0 + d0, a1 + d1, a2 + d2
                if planar:
                    p[i, 2] = altitude[i]
                    v[i, 2] = 0.0
                    a[i, 2] = 0.0
    return elapsed


@jit
def ideal_steps(p, v, a, accel, remaining, dt, steps, eps, vmax, planar, altitude):
    """``steps`` physics steps of the ideal model (equations: :mod:`shoal.vehicles.ideal`).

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
            w0, w1, w2 = _clamp3(vf0, vf1, vf2, vmax)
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
