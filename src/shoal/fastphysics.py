"""Compiled physics substeps for the two shipped vehicle models, checked against them.

At N = 100,000 one control period of :class:`~shoal.vehicles.tracker.TrackerVehicle` (ten
physics steps of about 45 numpy operations on (N, 3) arrays) costs about 0.3 s on the benchmark
machine: more than the real-time budget of the whole control step. :func:`physics_for` returns
an object that runs all the substeps of one control period in one compiled loop, row by row,
with the arithmetic of the vehicle's own :meth:`step` in the same order (including the
summation order numpy uses for ``einsum`` and ``linalg.norm`` on this machine), so it gives the
same bits.

The vehicle models stay the specification. These kernels read the model's own state (the
reference set by its :meth:`set_reference`, which still runs) and update it as its
:meth:`step` would. Because a model may change (its owners calibrate it), :func:`physics_for`
first runs both on a small random set of states that drives every branch (speed, acceleration
and jerk limits, the end of a period, planar clamping) and uses the kernel only if the results
are identical; otherwise it warns once and returns the model's own stepping. Any other vehicle
class always gets its own stepping.

What this module is not: a vehicle model. New models go to :mod:`shoal.vehicles`; they do not
need a kernel here to be correct, only to be fast.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shoal._jit import jit, prange
from shoal.vehicles import IdealVehicle, TrackerVehicle, Vehicle, VehicleConfig, VehicleState

__all__ = ["Physics", "physics_for"]

Array = NDArray[np.float64]


@jit(inline="always")
def _dot3(x0, x1, x2, y0, y1, y2):
    """Row dot product in the order numpy's einsum sums three columns (SIMD lanes)."""
    return (x0 * y0 + x2 * y2) + x1 * y1


@jit(inline="always")
def _clamp3(x0, x1, x2, limit):
    """clamp_norm of one row. Well inside the ball the scale is exactly 1 (limit / |x| > 1),
    so the square root and division are skipped there without changing a bit."""
    q = x0 * x0 + x1 * x1 + x2 * x2
    if q < 0.98 * (limit * limit):
        return x0, x1, x2
    s = min(1.0, limit / max(np.sqrt(q), 1e-300))
    return x0 * s, x1 * s, x2 * s


@jit(inline="always")
def _longer(x0, x1, x2, limit):
    """``|x| > limit`` as np.linalg.norm(x) > limit decides it."""
    q = x0 * x0 + x1 * x1 + x2 * x2
    if q < 0.98 * (limit * limit):
        return False
    return np.sqrt(q) > limit


@jit(inline="always")
def _clip(x, lo, hi):
    return min(max(x, lo), hi)


@jit(inline="always")
def _target_axis(p0, v0, ak, p, v, tau, tau2, moving, kp, kv):
    """One axis of ``a_ff + K_p (p_t - p) + K_v (v_t - v)`` (TrackerVehicle.target)."""
    pt = p0 + v0 * tau + 0.5 * ak * tau2
    if moving:
        return ak + kp * (pt - p) + kv * ((v0 + ak * tau) - v)
    return 0.0 + kp * (pt - p) + kv * (0.0 - v)


@jit(parallel=True, size_arg=0)
def _tracker_substeps(
    p, v, a, p0, v0, ak, elapsed, period, dt, substeps, eps,
    kp, kv, ka, amax, jmax, vmax, planar, altitude,
):  # fmt: skip
    """TrackerVehicle.step, ``substeps`` times; returns the final elapsed time."""
    n = p.shape[0]
    r2 = amax**2
    tol = 1e-9 * r2
    dt2, dt3 = dt**2, dt**3
    lo, hi = -jmax * dt, jmax * dt
    taus = np.empty(substeps)
    tau2s = np.empty(substeps)
    movings = np.empty(substeps, dtype=np.bool_)
    for k in range(substeps):  # the model's clock, advanced as its step() advances it
        taus[k] = min(elapsed, period)
        tau2s[k] = taus[k] ** 2
        movings[k] = elapsed < period - eps
        elapsed += dt
    # blocks of agents: the substeps of one agent form a long dependency chain, so a block's
    # agents are interleaved to keep the core busy, and blocks go to the cores
    for blk in prange((n + 63) // 64):
        i0, i1 = blk * 64, min(n, blk * 64 + 64)
        for k in range(substeps):
            tau, tau2, moving = taus[k], tau2s[k], movings[k]
            for i in range(i0, i1):
                x0 = _target_axis(
                    p0[i, 0], v0[i, 0], ak[i, 0], p[i, 0], v[i, 0], tau, tau2, moving, kp, kv
                )
                x1 = _target_axis(
                    p0[i, 1], v0[i, 1], ak[i, 1], p[i, 1], v[i, 1], tau, tau2, moving, kp, kv
                )
                x2 = _target_axis(
                    p0[i, 2], v0[i, 2], ak[i, 2], p[i, 2], v[i, 2], tau, tau2, moving, kp, kv
                )
                d0, d1, d2 = _clamp3(x0, x1, x2, amax)
                a0, a1, a2 = a[i, 0], a[i, 1], a[i, 2]
                d0 = _clip(ka * (d0 - a0), -jmax, jmax) * dt
                d1 = _clip(ka * (d1 - a1), -jmax, jmax) * dt
                d2 = _clip(ka * (d2 - a2), -jmax, jmax) * dt
                c0, c1, c2 = _clamp3(a0 + d0, a1 + d1, a2 + d2, amax)
                d0, d1, d2 = _clip(c0 - a0, lo, hi), _clip(c1 - a1, lo, hi), _clip(c2 - a2, lo, hi)
                # _segment_in_ball(a, da, amax)
                qa = _dot3(d0, d1, d2, d0, d1, d2)
                qb = _dot3(a0, a1, a2, d0, d1, d2)
                qc = _dot3(a0, a1, a2, a0, a1, a2) - r2
                outside = qc > tol
                qc = min(qc, 0.0)
                disc = max(qb * qb - qa * qc, 0.0)
                s = (-qb + np.sqrt(disc)) / qa if qa > 0.0 else 1.0
                s = 1.0 if outside else _clip(s, 0.0, 1.0)
                d0, d1, d2 = d0 * s, d1 * s, d2 * s
                j0, j1, j2 = d0 / dt, d1 / dt, d2 / dt
                vf0 = v[i, 0] + a0 * dt + 0.5 * d0 * dt
                vf1 = v[i, 1] + a1 * dt + 0.5 * d1 * dt
                vf2 = v[i, 2] + a2 * dt + 0.5 * d2 * dt
                w0, w1, w2 = _clamp3(vf0, vf1, vf2, vmax)
                over = _longer(vf0, vf1, vf2, vmax)
                if over:
                    q0 = p[i, 0] + 0.5 * (v[i, 0] + w0) * dt
                    q1 = p[i, 1] + 0.5 * (v[i, 1] + w1) * dt
                    q2 = p[i, 2] + 0.5 * (v[i, 2] + w2) * dt
                else:
                    q0 = p[i, 0] + v[i, 0] * dt + 0.5 * a0 * dt2 + j0 * dt3 / 6.0
                    q1 = p[i, 1] + v[i, 1] * dt + 0.5 * a1 * dt2 + j1 * dt3 / 6.0
                    q2 = p[i, 2] + v[i, 2] * dt + 0.5 * a2 * dt2 + j2 * dt3 / 6.0
                p[i, 0], p[i, 1], p[i, 2] = q0, q1, q2
                v[i, 0], v[i, 1], v[i, 2] = w0, w1, w2
                a[i, 0], a[i, 1], a[i, 2] = a0 + d0, a1 + d1, a2 + d2
                if planar:
                    p[i, 2] = altitude[i]
                    v[i, 2] = 0.0
                    a[i, 2] = 0.0
    return elapsed


@jit
def _ideal_substeps(p, v, a, accel, remaining, dt, substeps, eps, vmax, planar, altitude):
    """IdealVehicle.step, ``substeps`` times; returns the final remaining time."""
    n = p.shape[0]
    for _ in range(substeps):
        t1 = min(dt, remaining) if remaining > eps else 0.0
        remaining = max(0.0, remaining - dt)
        frac = t1 / dt
        for i in range(n):
            vf0 = v[i, 0] + accel[i, 0] * t1
            vf1 = v[i, 1] + accel[i, 1] * t1
            vf2 = v[i, 2] + accel[i, 2] * t1
            w0, w1, w2 = _clamp3(vf0, vf1, vf2, vmax)
            clamped = _longer(vf0, vf1, vf2, vmax)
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


class Physics:
    """Advance a vehicle model over the physics substeps of one control period.

    ``advance(state, substeps, dt, altitude)``: ``altitude`` (N,) m pins z after every
    substep (2-D scenarios) or is None. Returns the new state; the model's own state moves on
    exactly as with ``substeps`` calls of its :meth:`step`.
    """

    compiled = False

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle

    def advance(
        self, state: VehicleState, substeps: int, dt: float, altitude: Array | None
    ) -> VehicleState:
        for _ in range(substeps):
            state = self.vehicle.step(state, dt)
            if altitude is not None:
                state.position[:, 2] = altitude
                state.velocity[:, 2] = 0.0
                state.acceleration[:, 2] = 0.0
        return state


class _TrackerPhysics(Physics):
    compiled = True

    def advance(self, state, substeps, dt, altitude):
        veh: Any = self.vehicle
        if veh._p0 is None:
            return super().advance(state, substeps, dt, altitude)
        cfg = veh.config
        p, v, a = state.position.copy(), state.velocity.copy(), state.acceleration.copy()
        planar = altitude is not None
        alt = altitude if planar else np.zeros(0)
        veh._elapsed = _tracker_substeps(
            p, v, a, veh._p0, veh._v0, veh._a, veh._elapsed, veh._period, dt, substeps,
            _tracker_eps(), cfg.position_gain, cfg.velocity_gain, cfg.acceleration_gain,
            cfg.max_acceleration, cfg.max_jerk, cfg.max_speed, planar, alt,
        )  # fmt: skip
        return VehicleState(p, v, a)


class _IdealPhysics(Physics):
    compiled = True

    def advance(self, state, substeps, dt, altitude):
        veh: Any = self.vehicle
        p, v, a = state.position.copy(), state.velocity.copy(), state.acceleration.copy()
        planar = altitude is not None
        alt = altitude if planar else np.zeros(0)
        veh._remaining = _ideal_substeps(
            p, v, a, veh._accel, veh._remaining, dt, substeps, _ideal_eps(),
            veh.config.max_speed, planar, alt,
        )  # fmt: skip
        return VehicleState(p, v, a)


def _tracker_eps() -> float:
    from shoal.vehicles import tracker

    return float(tracker._TIME_EPS)


def _ideal_eps() -> float:
    from shoal.vehicles import ideal

    return float(ideal._TIME_EPS)


_KERNELS: dict[type, type[Physics]] = {TrackerVehicle: _TrackerPhysics, IdealVehicle: _IdealPhysics}
_VERIFIED: dict[tuple[type, str], bool] = {}


def _agrees(cls: type[Vehicle], config: VehicleConfig) -> bool:
    """Run model and kernel side by side on states that reach every branch."""
    rng = np.random.default_rng(12345)
    n = 96
    vmax, amax = config.max_speed, config.max_acceleration
    pos = rng.uniform(-5, 5, (n, 3))
    vel = rng.normal(0, vmax, (n, 3)) * rng.uniform(0.1, 1.5, (n, 1))
    acc = rng.normal(0, amax, (n, 3)) * rng.uniform(0.1, 1.2, (n, 1))
    acc[:8] = 0.0
    vel[8:16] = 0.0
    for planar in (False, True):
        alt = pos[:, 2].copy() if planar else None
        mine, ref = cls(config, n), cls(config, n)
        s_ref = VehicleState(pos.copy(), vel.copy(), acc.copy())
        s_mine = s_ref.copy()
        fast, slow = _KERNELS[cls](mine), Physics(ref)
        period = 0.1
        for k in range(12):
            scale = [0.01, 0.3, 3.0][k % 3]
            target = s_ref.position + rng.normal(0, scale, (n, 3))
            ref.set_reference(s_ref, target, period)
            mine.set_reference(s_mine, target, period)
            steps = 13 if k == 5 else 10  # one period overrun: the end-of-arc branch
            s_ref = slow.advance(s_ref, steps, 0.01, alt)
            s_mine = fast.advance(s_mine, steps, 0.01, alt)
            for x, y in zip(
                (s_ref.position, s_ref.velocity, s_ref.acceleration),
                (s_mine.position, s_mine.velocity, s_mine.acceleration),
                strict=True,
            ):
                if not np.array_equal(x, y):
                    return False
    return True


def physics_for(vehicle: Vehicle) -> Physics:
    """The fastest stepping of ``vehicle`` that gives its own results (module docstring)."""
    cls = type(vehicle)
    kernel = _KERNELS.get(cls)
    if kernel is None:
        return Physics(vehicle)
    key = (cls, vehicle.config.model_dump_json())
    if key not in _VERIFIED:
        try:
            ok = _agrees(cls, vehicle.config)
        except Exception:  # a changed model whose state the kernel no longer understands
            ok = False
        _VERIFIED[key] = ok
        if not ok:
            warnings.warn(
                f"shoal.fastphysics: the compiled {cls.__name__} substeps no longer match "
                f"{cls.__name__}.step; using the model's own (slower) stepping. Update "
                "shoal/fastphysics.py to the model.",
                RuntimeWarning,
                stacklevel=2,
            )
    return kernel(vehicle) if _VERIFIED[key] else Physics(vehicle)
