"""Onboard estimation of neighbour velocities from the sequence of observed relative positions.

UVDAR gives relative positions only; the paper obtains neighbour velocities "by velocity
estimation from time sequences of the observed positions", and the UVDAR stack does it with a
linear Kalman filter per tracked neighbour. :class:`NeighborVelocityEstimator` is that filter:
one constant-velocity Kalman filter per neighbour id, the same on each axis,

    state x = (r, r_dot) per axis      (relative position m, relative velocity m/s)
    predict:  x <- F x,  F = [[1, dt], [0, 1]],  P <- F P F' + q [[dt^3/3, dt^2/2], [dt^2/2, dt]]
    update:   z = measured r,  K = P H' / (H P H' + sigma^2),  H = [1, 0]

A neighbour's absolute velocity, which alignment and following use (open point 3), is the
agent's own odometry velocity plus the estimated relative velocity. A track unseen for longer
than ``track_timeout`` (UVDAR: about 3 s) is dropped.

The outlier gate (``gate``, ``min_dt``; off by default) drops a reading of a tracked neighbour
whose normalised innovation squared ``|z - H x_pred|^2 / (P_rr,pred + sigma^2)`` (chi-square
with 3 degrees of freedom) exceeds ``gate``, or that comes less than ``min_dt`` s after the
track's last update; the track is left as it was. The batch engine's filter bank applies the
same test (:func:`kf_passes`) to the same numbers.

Relative positions are taken in a world-aligned frame (the paper's UAVs fly at one altitude and
share a heading reference), so the relative velocity is ``v_i - v_j``.

The filter arithmetic is written once, for one track (:func:`kf_track`, compiled, in two halves:
the covariance's :func:`kf_gain` and the state's :func:`kf_state`);
:func:`kf_predict_update` maps it over K tracks, and the batch engine (:mod:`shoal.onboard.batch`)
calls the same halves from its own loop over every agent's tracks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from shoal.config import MAX_DURATION, MAX_SPEED, ConfigModel
from shoal.jit import jit

__all__ = [
    "EstimatorParams",
    "NeighborVelocityEstimator",
    "gate_bounds",
    "kf_gain",
    "kf_passes",
    "kf_predict_update",
    "kf_predicted",
    "kf_state",
    "kf_track",
]


class EstimatorParams(ConfigModel):
    """Tuning of the neighbour velocity filter (non-finite numbers and booleans for numbers
    are rejected)."""

    process_noise: float = Field(
        4.0,
        gt=0,
        le=1e6,
        description="white-acceleration spectral density q [m^2 s^-3]; at most 1e6 (an "
        "acceleration noise of 1000 m/s^2 over 1 s, beyond any UAV)",
    )
    measurement_noise: float = Field(
        0.05,
        gt=0,
        le=1000.0,
        description="standard deviation of one relative position measurement [m]; at most "
        "1000 m (the largest sensing range)",
    )
    initial_velocity_std: float = Field(
        2.0,
        gt=0,
        le=2 * MAX_SPEED,
        description="prior standard deviation of a new track's relative velocity [m/s]; at "
        "most 200 m/s (two UAVs at the speed bound, head on)",
    )
    track_timeout: float = Field(
        3.0,
        gt=0,
        le=MAX_DURATION,
        description="a track unseen this long is dropped [s] (UVDAR: about 3 s); at most 24 h",
    )
    gate: float | None = Field(
        None,
        gt=0,
        le=1e6,
        description="the outlier gate: a reading of a tracked neighbour whose normalised "
        "innovation squared |z - r_pred|^2 / (P_rr,pred + sigma^2) exceeds this chi-square "
        "threshold (3 degrees of freedom: 16.27 is the 99.9 % quantile) is dropped and "
        "counted, its track left as it was (it times out after track_timeout when every "
        "reading is gated, and the next one starts a new track); None: off [-]. Both engines "
        "and the ROS node, the same readings",
    )
    min_dt: float = Field(
        0.0,
        ge=0,
        le=MAX_DURATION,
        description="the shortest time between two updates of one track [s]: a reading of a "
        "tracked neighbour less than this after the track's last update is dropped and "
        "counted, the track left as it was; 0: off",
    )


def gate_bounds(params: EstimatorParams) -> tuple[float, float] | None:
    """``(gate, min_dt)`` of the outlier gate (``gate`` inf for None), None when it is off."""
    if params.gate is None and params.min_dt == 0:
        return None
    return (np.inf if params.gate is None else params.gate), params.min_dt


@jit(inline="always")
def kf_predicted(prr, prv, pvv, d, q):
    """The covariance ``(P_rr, P_rv, P_vv)`` predicted over ``d`` s (the module docstring)."""
    prr_p = prr + 2 * d * prv + d * d * pvv + q * d**3 / 3
    prv_p = prv + d * pvv + q * d**2 / 2
    pvv_p = pvv + q * d
    return prr_p, prv_p, pvv_p


@jit(inline="always")
def kf_gain(prr, prv, pvv, d, q, r):
    """The covariance half of :func:`kf_track`: predict over ``d`` s and update; returns the
    gains and the new covariance ``(k_r, k_v, prr, prv, pvv)``. It depends on the covariance,
    ``d``, ``q`` and ``r`` only, so tracks that share them share its result."""
    prr_p, prv_p, pvv_p = kf_predicted(prr, prv, pvv, d, q)
    # update with H = [1, 0]
    s = prr_p + r * r
    k_r, k_v = prr_p / s, prv_p / s
    return k_r, k_v, (1 - k_r) * prr_p, (1 - k_r) * prv_p, pvv_p - k_v * prv_p


@jit(inline="always")
def kf_state(px, py, pz, vx, vy, vz, d, zx, zy, zz, k_r, k_v):
    """The state half of :func:`kf_track`, given the gains of :func:`kf_gain`; returns
    ``(px, py, pz, vx, vy, vz)``."""
    ppx, ppy, ppz = px + vx * d, py + vy * d, pz + vz * d
    ix, iy, iz = zx - ppx, zy - ppy, zz - ppz
    return (
        ppx + k_r * ix, ppy + k_r * iy, ppz + k_r * iz,
        vx + k_v * ix, vy + k_v * iy, vz + k_v * iz,
    )  # fmt: skip


@jit
def kf_track(px, py, pz, vx, vy, vz, prr, prv, pvv, d, zx, zy, zz, q, r):
    """Predict + update of one track over ``d`` s with measurement z; returns the new state.

    Returns ``(px, py, pz, vx, vy, vz, prr, prv, pvv)``; see the module docstring.
    """
    k_r, k_v, prr_n, prv_n, pvv_n = kf_gain(prr, prv, pvv, d, q, r)
    px, py, pz, vx, vy, vz = kf_state(px, py, pz, vx, vy, vz, d, zx, zy, zz, k_r, k_v)
    return px, py, pz, vx, vy, vz, prr_n, prv_n, pvv_n


@jit
def _kf_many(pos, vel, cov, dt, z, q, r):
    k_n = pos.shape[0]
    pos_n, vel_n, cov_n = np.empty((k_n, 3)), np.empty((k_n, 3)), np.empty((k_n, 3))
    for k in range(k_n):
        (
            pos_n[k, 0], pos_n[k, 1], pos_n[k, 2],
            vel_n[k, 0], vel_n[k, 1], vel_n[k, 2],
            cov_n[k, 0], cov_n[k, 1], cov_n[k, 2],
        ) = kf_track(
            pos[k, 0], pos[k, 1], pos[k, 2], vel[k, 0], vel[k, 1], vel[k, 2],
            cov[k, 0], cov[k, 1], cov[k, 2], dt[k], z[k, 0], z[k, 1], z[k, 2], q, r,
        )  # fmt: skip
    return pos_n, vel_n, cov_n


@jit(inline="always")
def kf_passes(px, py, pz, vx, vy, vz, prr, prv, pvv, d, zx, zy, zz, q, r, gate, min_dt):
    """Whether one track's update over ``d`` s with measurement z passes the outlier gate:
    ``d >= min_dt`` and the normalised innovation squared at most ``gate`` (inf: no gate).
    Arguments as :func:`kf_track`."""
    if not d >= min_dt:
        return False
    prr_p = kf_predicted(prr, prv, pvv, d, q)[0]
    ix, iy, iz = zx - (px + vx * d), zy - (py + vy * d), zz - (pz + vz * d)
    return (ix * ix + iy * iy + iz * iz) / (prr_p + r * r) <= gate


@jit
def _gate_many(pos, vel, cov, dt, z, q, r, gate, min_dt):
    """Which of K track updates pass the outlier gate (:func:`kf_passes`). Arguments as
    :func:`kf_predict_update`."""
    k_n = pos.shape[0]
    ok = np.empty(k_n, np.bool_)
    for k in range(k_n):
        ok[k] = kf_passes(
            pos[k, 0], pos[k, 1], pos[k, 2], vel[k, 0], vel[k, 1], vel[k, 2],
            cov[k, 0], cov[k, 1], cov[k, 2], dt[k], z[k, 0], z[k, 1], z[k, 2], q, r, gate,
            min_dt,
        )  # fmt: skip
    return ok


def kf_predict_update(
    pos: NDArray[np.float64],
    vel: NDArray[np.float64],
    cov: NDArray[np.float64],
    dt: NDArray[np.float64],
    z: NDArray[np.float64],
    q: float,
    r: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """One predict + update of K independent constant-velocity filters.

    ``pos``, ``vel``, ``z``: (K, 3); ``cov``: (K, 3) holding the per-axis covariance entries
    (P_rr, P_rv, P_vv), shared by the three axes; ``dt``: (K,) s since each track's last update.
    Returns the new (pos, vel, cov).
    """

    def c(a: NDArray[np.float64], shape: tuple[int, ...]) -> NDArray[np.float64]:
        return np.ascontiguousarray(np.asarray(a, dtype=np.float64).reshape(shape))

    k = len(pos)
    return _kf_many(
        c(pos, (k, 3)), c(vel, (k, 3)), c(cov, (k, 3)), c(dt, (k,)), c(z, (k, 3)),
        float(q), float(r),
    )  # fmt: skip


@dataclass
class NeighborVelocityEstimator:
    """Per-agent bank of neighbour filters, keyed by neighbour id."""

    params: EstimatorParams = field(default_factory=EstimatorParams)
    _ids: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    _pos: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    _vel: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    _cov: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    _seen: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    gated: int = 0  #: readings the outlier gate (``gate``, ``min_dt``) dropped so far

    @property
    def tracked_ids(self) -> NDArray[np.int64]:
        return self._ids.copy()

    def update(
        self, time: float, ids: NDArray[np.int64], rel_positions: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Feed the observations of one step; return relative velocities (m/s), (n, 3).

        ``ids`` (n,) of the observed neighbours, ``rel_positions`` (n, 3) in m. A neighbour seen
        for the first time gets relative velocity 0 (the prior mean). A reading the outlier
        gate drops (:meth:`filter`) gets 0 too.
        """
        return self.filter(time, ids, rel_positions)[0]

    def filter(
        self, time: float, ids: NDArray[np.int64], rel_positions: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """:meth:`update`, and which readings passed the outlier gate ((n,) bool: all of them
        without ``gate`` and ``min_dt``); a dropped one leaves its track as it was and is
        counted in :attr:`gated`."""
        p = self.params
        ids = np.asarray(ids, dtype=np.int64)
        z = np.asarray(rel_positions, dtype=float).reshape(-1, 3)
        # drop stale tracks
        keep = time - self._seen <= p.track_timeout
        self._ids, self._pos, self._vel = self._ids[keep], self._pos[keep], self._vel[keep]
        self._cov, self._seen = self._cov[keep], self._seen[keep]

        index = {int(i): k for k, i in enumerate(self._ids)}
        rows = np.fromiter((index.get(int(i), -1) for i in ids), dtype=np.intp, count=len(ids))
        known = rows >= 0
        new = ~known
        passed = np.ones(len(ids), dtype=bool)
        bounds = gate_bounds(p)
        if bounds is not None and known.any():
            track = rows[known]
            ok = _gate_many(
                self._pos[track], self._vel[track], self._cov[track],
                np.ascontiguousarray(time - self._seen[track]), np.ascontiguousarray(z[known]),
                p.process_noise, p.measurement_noise, *bounds,
            )  # fmt: skip
            if not ok.all():
                passed[np.flatnonzero(known)[~ok]] = False
                self.gated += int(len(ok) - ok.sum())
                known = known & passed
        track = rows[known]

        out = np.zeros((len(ids), 3))
        if known.any():
            pos, vel, cov = kf_predict_update(
                self._pos[track],
                self._vel[track],
                self._cov[track],
                time - self._seen[track],
                z[known],
                p.process_noise,
                p.measurement_noise,
            )
            self._pos[track], self._vel[track], self._cov[track] = pos, vel, cov
            self._seen[track] = time
            out[known] = vel
        if new.any():
            n_new = int(new.sum())
            cov0 = np.tile([p.measurement_noise**2, 0.0, p.initial_velocity_std**2], (n_new, 1))
            self._ids = np.concatenate([self._ids, ids[new]])
            self._pos = np.vstack([self._pos, z[new]])
            self._vel = np.vstack([self._vel, np.zeros((n_new, 3))])
            self._cov = np.vstack([self._cov, cov0])
            self._seen = np.concatenate([self._seen, np.full(n_new, time)])
        return out, passed
