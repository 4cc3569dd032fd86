"""Plain, slow twins of the batch engine's kernels, for the tests to compare with.

Each twin computes what its kernel computes in the most direct way: a Python loop over the
agents and their rows, the magnitudes from the scalar equations of :mod:`shoal.onboard.equations`,
sums in row order, the forces of each mode as :func:`shoal.onboard.controller.mode_forces` lists
them. No blocks, no scratch, no index lists. The tuned kernels must equal these bit for bit.
"""

from __future__ import annotations

import numpy as np

from shoal.onboard.batch.forces import ForceParams, ForceSets
from shoal.onboard.equations import (
    cohesion_eps,
    desired_axis,
    escape_sigma,
    following_zeta,
    norm3,
    radial_term,
    separation_kappa,
    ttc_row,
)

NORMAL, ACTIVE, PASSIVE = 0, 1, 2


def mode_forces(
    pos, vel, modes, o_start, rel, nvel, relative, i_start, irel,
    prm: ForceParams, sets: ForceSets, obstacles: bool, dt: float, c: float, dt2: float,
    ttc=None,
):  # fmt: skip
    """The twin of :func:`shoal.onboard.batch.forces.mode_forces`: ``(total, desired)``, (N, 3)
    each.

    ``ttc``: the anticipation option's ``(gain, horizon, radius, min_time, deadband)`` (its
    term subtracted from F_T last), or None."""
    n = len(modes)
    total = np.zeros((n, 3))
    desired = np.empty((n, 3))
    for a in range(n):
        mode = int(modes[a])
        passive = mode == PASSIVE
        coh = sets.passive_cohesion if passive else sets.cohesion
        sep = sets.passive_separation if passive else sets.separation
        obst = sets.passive_obstacle if passive else sets.obstacle
        rows = []  # the neighbours inside r_B: (relative position, absolute velocity)
        for k in range(o_start[a], o_start[a + 1]):
            r = rel[k]
            if norm3(r[0], r[1], r[2]) <= prm.neighbor_radius:
                v = vel[a] + nvel[k] if relative else nvel[k]
                rows.append((r, v))
        inter = [irel[k] for k in range(i_start[a], i_start[a + 1])]

        def radial_sum(vectors, magnitude, acc=(0.0, 0.0, 0.0)):
            acc = list(acc)
            for x in vectors:
                t = radial_term(x[0], x[1], x[2], magnitude(x))
                acc = [acc[0] + t[0], acc[1] + t[1], acc[2] + t[2]]
            return acc

        def dist(x):
            return norm3(x[0], x[1], x[2])

        cohesion = radial_sum(
            [r for r, _ in rows],
            lambda x, s=coh: cohesion_eps(
                dist(x), prm.safety, s.d_min, s.d_c, s.k1, s.k2, s.k3, s.delta
            ),
        )
        separation = radial_sum(
            [r for r, _ in rows],
            lambda x, s=sep: separation_kappa(
                dist(x), prm.safety, prm.min_gap, s.d_max, s.d_s, s.k1, s.k2, s.delta
            ),
        )
        n_sep = len(rows)
        if obstacles and inter:  # the interferer as an obstacle joins the separation sum
            separation = radial_sum(
                inter,
                lambda x, s=obst: separation_kappa(
                    dist(x), prm.safety, prm.min_gap, s.d_max, s.d_s, s.k1, s.k2, s.delta
                ),
                separation,
            )
            n_sep += len(inter)
        alignment = [0.0, 0.0, 0.0]
        for _, v in rows:
            alignment = [alignment[d] + v[d] for d in range(3)]
        following = [0.0, 0.0, 0.0]
        if passive:
            following = radial_sum(
                [v for _, v in rows],
                lambda x: following_zeta(
                    dist(x), prm.following_k, prm.following_k_v, prm.following_d
                ),
            )
        escape = [0.0, 0.0, 0.0]
        if mode == ACTIVE and inter:
            escape = radial_sum(
                inter,
                lambda x: escape_sigma(
                    dist(x), prm.safety, prm.min_gap, prm.escape_d_e2, prm.escape_k
                ),
            )
            escape = [x / len(inter) for x in escape]
        nb = len(rows)
        if nb:
            cohesion = [x / nb for x in cohesion]
            alignment = [prm.k_alignment * (x / nb) for x in alignment]
            following = [x / nb for x in following]
        if n_sep:
            separation = [x / n_sep for x in separation]
        g = (0.0, 0.0, 0.0)  # anticipation: the rows' sum, subtracted from F_T last
        if ttc is not None:
            for r, v in rows:
                w = [v[d] - vel[a, d] for d in range(3)]
                g = ttc_row(*g, r[0], r[1], r[2], w[0], w[1], w[2], ttc[2], ttc[0], ttc[1],
                            ttc[3], ttc[4])  # fmt: skip
        for d in range(3):
            t = (cohesion[d] + alignment[d]) + -separation[d]  # Normal: C + A + S
            if mode == ACTIVE:
                t = t + -escape[d]  # Active: + E
            elif mode == PASSIVE:
                t = t + following[d]  # Passive (C', S'): + F
            if ttc is not None and rows:
                t = t + -g[d]
            total[a, d] = t
            desired[a, d] = desired_axis(pos[a, d], vel[a, d], t, dt, c, dt2)
    return total, desired


def barrier_row(rx, ry, rz, wx, wy, wz, distance, braking, gamma, bound, deadband, gate):
    """One row's barrier constraint ``(nx, ny, nz, c)``, branch by branch as the
    published barrier reads (:func:`shoal.onboard.equations.barrier_row`)."""
    d = np.sqrt(rx * rx + ry * ry + rz * rz)
    if d == 0.0:
        return 0.0, 0.0, 0.0, np.inf
    nx, ny, nz = rx / d, ry / d, rz / d
    gap = d - distance
    if not gap > 0.0:
        return nx, ny, nz, -bound
    ww = wx * wx + wy * wy + wz * wz
    if ww > gate * gate:
        return nx, ny, nz, np.inf
    v = (rx * wx + ry * wy + rz * wz) / d
    u = v
    if v < 0.0:
        u = v + deadband if v < -deadband else 0.0
    s = np.sqrt(4.0 * braking * gap)
    h = s + u
    c = braking * u / s + (ww - v * v) / (2.0 * d)
    c = c + 0.5 * gamma * (h * h * h)
    return nx, ny, nz, max(c, -bound)


def barrier_constraints(ax, ay, az, rel, w, r_b, distance, braking, gamma, bound, deadband, gate):
    """The rows of ``rel`` (K, 3) within ``r_b`` whose :func:`barrier_row` can bind (``c <
    bound``), (k, 4) in row order, and whether the command ``a`` taken onto the ball of
    radius ``bound`` breaks one of them (the scan of
    :func:`shoal.onboard.equations.barrier_filter`)."""
    n = np.sqrt(ax * ax + ay * ay + az * az)
    sx, sy, sz = ax, ay, az
    if n > bound:
        sx, sy, sz = ax * (bound / n), ay * (bound / n), az * (bound / n)
    rows, broken = [], False
    for j in range(len(rel)):
        if not norm3(*rel[j]) <= r_b:
            continue
        nx, ny, nz, c = barrier_row(
            *rel[j], *w[j], distance, braking, gamma, bound, deadband, gate
        )  # fmt: skip
        if c < bound:
            rows.append((nx, ny, nz, c))
            broken |= nx * sx + ny * sy + nz * sz > c
    return np.array(rows, dtype=float).reshape(-1, 4), broken
