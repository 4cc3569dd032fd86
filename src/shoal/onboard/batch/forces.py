"""The forces of every agent in one compiled step: the batch form of ``mode_forces``.

Mirrors :func:`shoal.onboard.controller.mode_forces` plus the sum and the desired position of
:meth:`shoal.onboard.controller.SwarmController.step`. Which forces act in which mode is written
once, in :func:`_total`:

* Normal: ``F_T = C + A + S``
* Active: ``F_T = C + A + S + E``
* Passive: ``F_T = C' + A + S' + F`` (the Passive cohesion and separation sets)

where ``S`` and ``E`` are the (negative) means of the separation and escape terms. With the
interferer-as-obstacle baseline the perceived interferers join the separation mean with the
obstacle set (the mode's own set unless ``obstacle_separation`` is given), counting in its n.

Every magnitude is computed by the scalar functions of :mod:`shoal.onboard.equations` (or their
pieces), in the same order of operations as the reference, so the result is the reference's
bit for bit (``tests/naive.py`` holds a plain, unblocked twin that the tests compare with).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from shoal.boundary import Mode
from shoal.jit import jit, prange
from shoal.onboard.controller import ControllerConfig, anticipation_args
from shoal.onboard.equations import (
    barrier_bound,
    barrier_project,
    clamped_gap_scalar,
    cohesion_far,
    cohesion_log,
    cohesion_log_arg,
    cohesion_near,
    desired_axis,
    escape_level,
    escape_sigma,
    following_zeta,
    norm3,
    onto_ball,
    radial_scaled,
    radial_term,
    rejoin_aside,
    rsqrt,
    separation_inner,
    separation_kappa,
    separation_outer,
    separation_pow,
    slide_row,
    ttc_row,
)
from shoal.onboard.forces import (
    braking_distance,
    closing,
    escape_is_larger,
    nearest_row,
    rally_sums,
    rejoin_sums,
    rejoin_within,
    separation_first,
    tether_sums,
)
from shoal.onboard.params import CohesionParams, SeparationParams, SwarmParams

__all__ = [
    "CohesionSet",
    "ForceParams",
    "ForceSets",
    "SeparationSet",
    "barrier_forces",
    "force_params",
    "mode_forces",
    "rally_forces",
    "rejoin_forces",
    "static_obstacle_forces",
    "tether_forces",
]

_NORMAL, _ACTIVE, _PASSIVE = int(Mode.NORMAL), int(Mode.ACTIVE), int(Mode.PASSIVE)


class CohesionSet(NamedTuple):
    """One cohesion parameter set (paper symbols): distances m, gains dimensionless."""

    d_min: float
    d_c: float
    k1: float
    k2: float
    k3: float
    delta: float

    @classmethod
    def of(cls, c: CohesionParams) -> CohesionSet:
        return cls(c.d_min, c.d_c, c.k1, c.k2, c.k3, c.delta)


class SeparationSet(NamedTuple):
    """One separation parameter set (paper symbols): distances m, gains dimensionless."""

    d_max: float
    d_s: float
    k1: float
    k2: float
    delta: float

    @classmethod
    def of(cls, s: SeparationParams) -> SeparationSet:
        return cls(s.d_max, s.d_s, s.k1, s.k2, s.delta)


class ForceParams(NamedTuple):
    """The scalars the force kernel reads of :class:`~shoal.onboard.params.SwarmParams`, by name."""

    safety: float  #: l, safety distance, m
    min_gap: float  #: l_min, m
    neighbor_radius: float  #: r_B, m
    k_alignment: float  #: k_A
    escape_d_e2: float  #: d_E2, m
    escape_k: float  #: k_E
    following_k: float  #: k_F
    following_k_v: float  #: k_V, s/m
    following_d: float  #: d_F


class ForceSets(NamedTuple):
    """The parameter sets of the force kernel, in the order it takes them."""

    cohesion: CohesionSet  #: Normal and Active agents
    passive_cohesion: CohesionSet
    separation: SeparationSet  #: Normal and Active agents
    passive_separation: SeparationSet
    obstacle: SeparationSet  #: the interferer as an obstacle, Normal and Active agents
    passive_obstacle: SeparationSet  #: ... Passive agents


def force_params(params: SwarmParams, config: ControllerConfig) -> tuple[ForceParams, ForceSets]:
    """The kernel's parameters. The obstacle sets are ``config.obstacle_separation`` or, as
    in :func:`~shoal.onboard.controller.mode_forces`, the mode's own separation set."""
    sep, psep = SeparationSet.of(params.separation), SeparationSet.of(params.passive_separation)
    obstacle = config.obstacle_separation
    f = params.following
    scalars = ForceParams(
        params.safety_distance, params.min_gap, params.neighbor_radius, params.alignment.k,
        params.escape.d_e2, params.escape.k, f.k, f.k_v, f.d,
    )  # fmt: skip
    sets = ForceSets(
        CohesionSet.of(params.cohesion), CohesionSet.of(params.passive_cohesion), sep, psep,
        SeparationSet.of(obstacle) if obstacle else sep,
        SeparationSet.of(obstacle) if obstacle else psep,
    )  # fmt: skip
    return scalars, sets


def plain_sets(prm: ForceParams, sets: ForceSets) -> tuple[tuple[float, ...], ...]:
    """The arguments ``prm_t`` to ``pobst_t`` of :func:`mode_forces`: the values of ``prm``
    and of each set of ``sets`` as plain tuples (what every caller passes: one signature)."""
    return (tuple(prm), *map(tuple, sets))


def force_options(cfg: ControllerConfig, k_pa: float) -> tuple[float | bool, ...]:
    """The arguments of :func:`mode_forces` after ``parts``: the controller's force options,
    in the types every caller passes (built once: the configuration is frozen).

    ``k_pa`` is the run's k_pa (the budget is ``controller.separation_priority / k_pa``)."""
    return (
        cfg.separation_aggregation == "sum",
        0.0 if cfg.separation_priority is None else cfg.separation_priority / k_pa,
        float(cfg.separation_braking or 0.0), float(cfg.separation_braking_deadband),
        cfg.priority_first == "escape", float(cfg.separation_braking_reaction),
        cfg.priority_first == "larger",
        cfg.separation_braking_deadband_kind == "quadrature",
        *(anticipation_args(cfg) or (0.0, 1.0, 1.0, 0.1, 0.0)),
        float(cfg.priority_guard or 0.0), cfg.escape_floor is not None,
        0.0 if cfg.escape_floor is None else float(cfg.escape_floor),
        float(cfg.escape_aside or 0.0),
    )  # fmt: skip


@jit(inline="always")
def _total(mode, c, a, s, e, f):
    """F_T on one axis from the means of the terms (``s`` and ``e`` unsigned), in the order
    the reference sums mode_forces' terms: which forces act in which mode."""
    t = (c + a) + -s  # C + A + S: every mode (Passive with its own C' and S')
    if mode == _ACTIVE:
        return t + -e  # + E
    if mode == _PASSIVE:
        return t + f  # + F
    return t


#: Agents per block of the force kernel.
BLOCK = 64
# scratch rows of the force kernel, one column a neighbour row: norm, cohesion magnitude, log
# argument, clamped gap, cohesion term (3); then the separation terms (3) of the rows that have
# one, compacted in row order; the alignment term (3, the row's velocity, zero beyond r_B)
_FD, _FCM, _FLA, _FQ, _FTC, _FTS, _FTA = 0, 1, 2, 3, 4, 7, 11
_FB = 10  # the braking distance of the separation_braking option
_FROWS = 14


@jit(inline="always")
def _block_runs(o_start, n, parts):
    """How a kernel in blocks of :data:`BLOCK` agents shares ``n`` agents out: ``(blocks,
    most, parts, per)``, the blocks, the most rows of ``o_start`` (the offsets) a block
    holds (the scratch's size), the runs of blocks (``parts`` at most, one a thread) and the
    blocks a run."""
    blocks = (n + BLOCK - 1) // BLOCK
    most = 0
    for blk in range(blocks):
        most = max(most, o_start[min(n, blk * BLOCK + BLOCK)] - o_start[blk * BLOCK])
    parts = max(1, min(parts, blocks))
    return blocks, most, parts, (blocks + parts - 1) // parts


@jit(parallel=True, size_arg=3)
def mode_forces(
    pos, vel, modes, o_start, rel, nvel, relative, i_start, irel, prm_t,
    coh_t, pcoh_t, sep_t, psep_t, obst_t, pobst_t, obstacles, dt, c, dt2, parts,
    sep_sum, budget, brake, deadband, escape_first, reaction, larger_first, quadrature,
    ttc_gain, ttc_horizon, ttc_radius, ttc_min, ttc_deadband, guard, floor_on, floor, aside,
):  # fmt: skip
    """Total force F_T of every agent and its desired position (eq. desiredPosition).

    Every argument is required, :func:`plain_sets` makes the parameter sets and
    :func:`force_options` the options after ``parts``: numba compiles one machine code per
    signature, and an argument left to its default (a constant type of its own) or passed as
    a ``NamedTuple`` would compile the largest kernel again (tens of seconds, the parallel
    variant several times more).

    Parameters
    ----------
    pos, vel : float64 (N, 3)
        Own odometry: position m, velocity m/s.
    modes : int8 (N,)
        Each agent's Mode this step.
    o_start : int64 (N + 1,)
        Offsets of each agent's neighbour rows.
    rel : float64 (P, 3)
        Perceived relative positions of neighbours p_ji, m (any range: rows beyond r_B are
        left out, as the reference's ``inside`` mask does).
    nvel : float64 (P, 3)
        Neighbour velocities, m/s: relative (estimated) if ``relative``, else absolute.
    relative : bool
        ``nvel`` is relative: the absolute velocity is ``vel + nvel``.
    i_start : int64 (N + 1,)
        Offsets of each agent's interferer rows.
    irel : float64 (Q, 3)
        Perceived relative positions of interferers, m.
    prm_t, coh_t, pcoh_t, sep_t, psep_t, obst_t, pobst_t : tuples of floats
        The values of the :class:`ForceParams` and of each of the :class:`ForceSets`, each
        an argument of its own (numba's parallel loops read tuples only when they are
        arguments), as :func:`plain_sets` makes them: numba types a plain tuple of floats at
        a call in a fraction of the time a ``NamedTuple`` takes (about 2 us each); the kernel
        makes the named ones again inside its parallel loop.
    obstacles : bool
        The interferer-as-obstacle baseline: interferers join the separation mean.
    dt, c, dt2 : float
        :func:`shoal.onboard.forces.desired_coefficients` (s, m s^-2, s^2).
    parts : int
        Runs of blocks to share out (one a thread: pass the thread count).
    sep_sum : bool
        ``controller.separation_aggregation: sum``: the separation terms summed, not averaged.
    budget : float
        ``controller.separation_priority / k_pa`` (force units), 0: no budget; otherwise
        :func:`shoal.onboard.forces.separation_first` limits F_T, separation first.
    brake : float
        ``controller.separation_braking`` (m/s^2), 0: off; otherwise each neighbour row's
        distance in separation is shortened by :func:`shoal.onboard.forces.braking_distance`.
    deadband : float
        ``controller.separation_braking_deadband``, m/s.
    escape_first : bool
        ``controller.priority_first: escape``: the budget keeps escape whole before
        separation.
    reaction : float
        ``controller.separation_braking_reaction``, s.
    larger_first : bool
        ``controller.priority_first: larger``: the budget keeps the longer of escape and
        separation whole first (:func:`shoal.onboard.forces.escape_is_larger`).
    quadrature : bool
        ``controller.separation_braking_deadband_kind: quadrature``: the soft deadband of
        :func:`shoal.onboard.forces.braking_distance`.
    ttc_gain, ttc_horizon, ttc_radius, ttc_min, ttc_deadband : float
        ``controller.anticipation`` (0: off) and its horizon s, contact radius m, tau clamp
        s and deadband m/s: :func:`_ttc_sum`, each agent's time-to-collision term, is
        subtracted from F_T after the budget.
    guard : float
        ``controller.priority_guard`` (m), 0: off; otherwise with ``escape_first`` an agent
        whose nearest neighbour row inside r_B is nearer keeps separation whole first.
    floor_on, floor : bool, float
        ``controller.escape_floor`` (on, its altitude m): an Active agent at or below it
        has its escape turned level where it points down
        (:func:`shoal.onboard.equations.escape_level`).
    aside : float
        ``controller.escape_aside`` (m), 0: off; otherwise an Active agent whose nearest
        neighbour row inside r_B is nearer, and closing in on it
        (:func:`shoal.onboard.forces.closing`), has its escape lose its part towards that
        row (:func:`shoal.onboard.equations.rejoin_aside`), after ``floor``, before the
        budget.

    Returns
    -------
    total : float64 (N, 3)
        F_T, dimensionless.
    desired : float64 (N, 3)
        The desired positions, m.

    Notes
    -----
    Agents go in blocks of :data:`BLOCK`, the blocks in ``parts`` runs of consecutive blocks,
    each run with a scratch sized by the largest block, so that the scratch stays in cache at
    any N; a block's neighbour rows are contiguous. Per block: with ``separation_braking``,
    a loop per agent of each row's braked distance (branch-free, vectorized, one loop for
    each kind of ``nvel``); one branch-free loop over its rows (vectorized: the norm, and
    the pieces of ``cohesion_eps`` / ``separation_kappa`` before their libm calls, each
    row's parameter set selected by its owner's mode); index lists of the rows taking
    cohesion's log branch and of those with a separation term; a tight loop of the log
    calls; a loop over the separation rows; a vectorized loop of the cohesion terms; a loop
    per agent of the alignment terms (each row's absolute velocity, zero beyond r_B); then
    each agent's sums in row order (cohesion and alignment in one branch-free loop; the
    nearest row only for the options that read it) and :func:`_total`. Packed IEEE
    operations round as scalar ones do, with nothing reordered or fused, so the bits are those
    of the row-by-row form. A term of magnitude zero, or of an excluded row (beyond r_B, set
    to zero), adds nothing to the sums' bits (adding +-0 to a sum that started at +0 changes
    nothing), so such terms are added or skipped as is cheaper.
    """
    n = modes.size
    total = np.zeros((n, 3))
    desired = np.empty((n, 3))
    sep_r, psep_r = rsqrt(SeparationSet(*sep_t).d_max), rsqrt(SeparationSet(*psep_t).d_max)
    relf = rel.reshape(-1)
    blocks, most, parts, per = _block_runs(o_start, n, parts)
    scratch_w = np.empty((parts, _FROWS, most))
    scratch_fl = np.empty((parts, 4, most), dtype=np.bool_)  # passive, included, log, sep.
    scratch_ix = np.empty((parts, 2, most), dtype=np.uint64)  # the log rows, the sep. rows
    nvelf = nvel.reshape(-1)
    # one call a run: numba compiles the body once, in _force_part (the run's index as int64,
    # as the serial loop's: the parallel loop's index is unsigned, another signature)
    for part in prange(parts):
        _force_part(
            np.int64(part), per, blocks, pos, vel, modes, o_start, relf, nvel, nvelf, relative,
            i_start, irel, prm_t, coh_t, pcoh_t, sep_t, psep_t, obst_t, pobst_t, sep_r, psep_r,
            obstacles, dt, c, dt2, sep_sum, budget, brake, deadband, escape_first, reaction,
            larger_first, quadrature, ttc_gain, ttc_horizon, ttc_radius, ttc_min, ttc_deadband,
            guard, floor_on, floor, aside, scratch_w, scratch_fl, scratch_ix, total, desired,
        )  # fmt: skip
    return total, desired


@jit()
def _force_part(
    part, per, blocks, pos, vel, modes, o_start, relf, nvel, nvelf, relative, i_start, irel,
    prm_t, coh_t, pcoh_t, sep_t, psep_t, obst_t, pobst_t, sep_r, psep_r, obstacles, dt, c, dt2,
    sep_sum, budget, brake, deadband, escape_first, reaction, larger_first, quadrature,
    ttc_gain, ttc_horizon, ttc_radius, ttc_min, ttc_deadband, guard, floor_on, floor, aside,
    scratch_w, scratch_fl, scratch_ix, total, desired,
):  # fmt: skip
    """One run of :func:`mode_forces`' blocks (run ``part``, ``per`` blocks a run, of
    ``blocks``): its agents' rows of ``total`` and ``desired``, written in place, with the
    run's scratch. A function of its own, so that the kernel's parallel loop holds one call
    and numba compiles this body once for both variants (its parallel lowering of the whole
    body took several times the serial compilation)."""
    n = modes.size
    top = ForceParams(*prm_t)
    safety, lmin, r_b, k_a = top.safety, top.min_gap, top.neighbor_radius, top.k_alignment
    # unsigned indices: no negative-index handling, so the row loops vectorize
    one, two, three = np.uint64(1), np.uint64(2), np.uint64(3)
    brk = brake > 0.0
    nearest = guard > 0.0 or aside > 0.0  # the options that read the nearest row
    prm, coh, pcoh = ForceParams(*prm_t), CohesionSet(*coh_t), CohesionSet(*pcoh_t)
    sep, psep = SeparationSet(*sep_t), SeparationSet(*psep_t)
    obst, pobst = SeparationSet(*obst_t), SeparationSet(*pobst_t)
    w, fl, ix = scratch_w[part], scratch_fl[part], scratch_ix[part]
    for blk in range(part * per, min(blocks, (part + 1) * per)):
        a0 = blk * BLOCK
        a1 = min(n, a0 + BLOCK)
        u0, u1 = np.uint64(o_start[a0]), np.uint64(o_start[a1])
        # the scratch: one column a row of the block (row k at column k - u0)
        wd, wcm, wla, wq = w[_FD], w[_FCM], w[_FLA], w[_FQ]
        tc0, tc1, tc2 = w[_FTC], w[_FTC + 1], w[_FTC + 2]
        ts0, ts1, ts2 = w[_FTS], w[_FTS + 1], w[_FTS + 2]
        ta0, ta1, ta2 = w[_FTA], w[_FTA + 1], w[_FTA + 2]
        fpas, finc, flog, fsep = fl[0], fl[1], fl[2], fl[3]
        ilog, isep = ix[0], ix[1]
        wb = w[_FB]
        for a in range(a0, a1):
            ps = modes[a] == _PASSIVE
            for k in range(np.uint64(o_start[a]), np.uint64(o_start[a + 1])):
                fpas[k - u0] = ps
        if brk:  # the closing speeds need each row's owner's velocity
            for a in range(a0, a1):
                _braked_rows(
                    relf, nvelf, wb, np.uint64(o_start[a]), np.uint64(o_start[a + 1]), u0,
                    vel[a, 0], vel[a, 1], vel[a, 2], relative, brake, deadband, reaction,
                    quadrature,
                )  # fmt: skip
        for k in range(u0, u1):  # the branch-free pieces of every row
            rx, ry, rz = relf[three * k], relf[three * k + one], relf[three * k + two]
            d = norm3(rx, ry, rz)
            ps = fpas[k - u0]
            p = d - safety
            dmin, dc = (pcoh.d_min, pcoh.d_c) if ps else (coh.d_min, coh.d_c)
            q = clamped_gap_scalar(wb[k - u0] if brk else d, safety, lmin)
            inc = d <= r_b
            wd[k - u0] = d
            wcm[k - u0] = cohesion_near(p, dmin, pcoh.k1 if ps else coh.k1)
            wla[k - u0] = cohesion_log_arg(p, dc, pcoh.k3 if ps else coh.k3)
            wq[k - u0] = q
            finc[k - u0] = inc
            flog[k - u0] = inc & cohesion_far(p, dmin, dc)
            # not kappa's zero branch
            fsep[k - u0] = inc & (not q >= (psep.d_max if ps else sep.d_max))
        nl = ns = u0
        for k in range(u0, u1):
            ilog[nl - u0] = k
            nl += np.uint64(flog[k - u0])
            isep[ns - u0] = k
            ns += np.uint64(fsep[k - u0])
        for t in range(u0, nl):  # cohesion's log branch
            k = ilog[t - u0]
            cs = pcoh if fpas[k - u0] else coh
            wcm[k - u0] = cohesion_log(wla[k - u0], cs.k2, cs.delta)
        for t in range(u0, ns):  # the separation terms
            k = isep[t - u0]
            q = wq[k - u0]
            ss, sr = (psep, psep_r) if fpas[k - u0] else (sep, sep_r)
            if separation_inner(q, ss.d_max, ss.d_s):
                mag = separation_pow(q, sr, ss.k2, ss.delta)
            else:
                mag = separation_outer(q, ss.d_max, ss.k1)
            rx, ry, rz = relf[three * k], relf[three * k + one], relf[three * k + two]
            ts0[t - u0], ts1[t - u0], ts2[t - u0] = radial_scaled(rx, ry, rz, wd[k - u0], mag)
        for k in range(u0, u1):  # the cohesion terms
            rx, ry, rz = relf[three * k], relf[three * k + one], relf[three * k + two]
            inc = finc[k - u0]
            tx, ty, tz = radial_scaled(rx, ry, rz, wd[k - u0], wcm[k - u0])
            tc0[k - u0] = tx if inc else 0.0
            tc1[k - u0] = ty if inc else 0.0
            tc2[k - u0] = tz if inc else 0.0
        for a in range(a0, a1):  # the alignment terms: each row's absolute velocity
            bx, by, bz = vel[a, 0], vel[a, 1], vel[a, 2]
            for k in range(np.uint64(o_start[a]), np.uint64(o_start[a + 1])):
                vx, vy, vz = nvelf[three * k], nvelf[three * k + one], nvelf[three * k + two]
                if relative:  # estimated relative velocity + own odometry velocity
                    vx, vy, vz = bx + vx, by + vy, bz + vz
                inc = finc[k - u0]
                ta0[k - u0] = vx if inc else 0.0
                ta1[k - u0] = vy if inc else 0.0
                ta2[k - u0] = vz if inc else 0.0
        sp = u0  # next separation row
        for a in range(a0, a1):  # each agent's sums
            passive = modes[a] == _PASSIVE
            cx = cy = cz = 0.0  # cohesion
            sx = sy = sz = 0.0  # separation
            ax = ay = az = 0.0  # alignment
            ex = ey = ez = 0.0  # escape
            fx = fy = fz = 0.0  # following
            nb = 0
            bx, by, bz = vel[a, 0], vel[a, 1], vel[a, 2]
            e0, e1 = np.uint64(o_start[a]), np.uint64(o_start[a + 1])
            for k in range(e0 - u0, e1 - u0):  # cohesion and alignment, in row order
                cx, cy, cz = cx + tc0[k], cy + tc1[k], cz + tc2[k]
                ax, ay, az = ax + ta0[k], ay + ta1[k], az + ta2[k]
            for k in range(e0 - u0, e1 - u0):
                nb += finc[k]
            near = np.inf  # the nearest row inside r_B (priority_guard, escape_aside)
            kq = e0
            if nearest:
                for k in range(e0, e1):
                    if finc[k - u0] and wd[k - u0] < near:
                        near, kq = wd[k - u0], k
            while sp < ns and isep[sp - u0] < e1:
                sx, sy, sz = sx + ts0[sp - u0], sy + ts1[sp - u0], sz + ts2[sp - u0]
                sp += one
            if passive:  # F_F acts only then
                for k in range(e0, e1):
                    if finc[k - u0]:
                        vx, vy, vz = ta0[k - u0], ta1[k - u0], ta2[k - u0]
                        speed = norm3(vx, vy, vz)
                        mag = following_zeta(
                            speed, prm.following_k, prm.following_k_v, prm.following_d
                        )
                        tx, ty, tz = radial_scaled(vx, vy, vz, speed, mag)
                        fx, fy, fz = fx + tx, fy + ty, fz + tz
            ns_a = nb
            m = i_start[a + 1] - i_start[a]
            if obstacles and m > 0:  # the interferer as an obstacle (baseline)
                so = pobst if passive else obst
                sx, sy, sz = _kappa_sum(
                    irel, i_start[a], i_start[a + 1], sx, sy, sz, safety, lmin, so
                )
                ns_a += m
            if modes[a] == _ACTIVE:  # E acts only then
                for k in range(i_start[a], i_start[a + 1]):
                    rx, ry, rz = irel[k, 0], irel[k, 1], irel[k, 2]
                    mag = escape_sigma(
                        norm3(rx, ry, rz), safety, lmin, prm.escape_d_e2, prm.escape_k
                    )
                    ux, uy, uz = radial_term(rx, ry, rz, mag)
                    ex, ey, ez = ex + ux, ey + uy, ez + uz
                if m > 0:
                    ex, ey, ez = ex / m, ey / m, ez / m
                if floor_on and pos[a, 2] <= floor:  # the escape_floor option
                    ux, uy, uz = escape_level(-ex, -ey, -ez)
                    ex, ey, ez = -ux, -uy, -uz
                if aside > 0.0 and near < aside:  # the escape_aside option
                    qx, qy = relf[three * kq], relf[three * kq + one]
                    qz = relf[three * kq + two]
                    wx, wy, wz = _relative_velocity(nvel, kq, relative, bx, by, bz)
                    if closing(qx, qy, qz, wx, wy, wz):
                        ux, uy, uz = rejoin_aside(-ex, -ey, -ez, qx, qy, qz)
                        ex, ey, ez = -ux, -uy, -uz
            if nb > 0:
                cx, cy, cz = cx / nb, cy / nb, cz / nb
                ax, ay, az = k_a * (ax / nb), k_a * (ay / nb), k_a * (az / nb)
                if passive:
                    fx, fy, fz = fx / nb, fy / nb, fz / nb
            if ns_a > 0 and not sep_sum:
                sx, sy, sz = sx / ns_a, sy / ns_a, sz / ns_a
            md = modes[a]
            tx = _total(md, cx, ax, sx, ex, fx)
            ty = _total(md, cy, ay, sy, ey, fy)
            tz = _total(md, cz, az, sz, ez, fz)
            if budget > 0.0:  # the separation_priority option
                act = md == _ACTIVE  # the escape term, zero (+0) where not Active
                ux, uy, uz = (-ex, -ey, -ez) if act else (0.0, 0.0, 0.0)
                guarded = guard > 0.0 and near < guard
                if (escape_first and not guarded) or (
                    larger_first and escape_is_larger(-sx, -sy, -sz, ux, uy, uz)
                ):
                    tx, ty, tz = separation_first(tx, ty, tz, ux, uy, uz, -sx, -sy, -sz, budget)
                else:
                    tx, ty, tz = separation_first(tx, ty, tz, -sx, -sy, -sz, ux, uy, uz, budget)
            if ttc_gain > 0.0 and nb > 0:  # the anticipation option, after the budget
                gx, gy, gz = _ttc_sum(
                    relf, nvel, relative, finc, u0, e0, e1, bx, by, bz, ttc_radius,
                    ttc_gain, ttc_horizon, ttc_min, ttc_deadband,
                )  # fmt: skip
                tx, ty, tz = tx + -gx, ty + -gy, tz + -gz
            total[a, 0], total[a, 1], total[a, 2] = tx, ty, tz
            desired[a, 0] = desired_axis(pos[a, 0], vel[a, 0], tx, dt, c, dt2)
            desired[a, 1] = desired_axis(pos[a, 1], vel[a, 1], ty, dt, c, dt2)
            desired[a, 2] = desired_axis(pos[a, 2], vel[a, 2], tz, dt, c, dt2)


@jit(inline="always")
def _add_pull(a, pos, vel, total, desired, gx, gy, gz, dt, c, dt2):
    """Add the pull ``g`` to agent ``a``'s F_T in ``total`` and redo its ``desired``
    position (:func:`shoal.onboard.equations.desired_axis`), in place: the post-budget
    options' last step (rejoin, tether)."""
    tx, ty, tz = total[a, 0] + gx, total[a, 1] + gy, total[a, 2] + gz
    total[a, 0], total[a, 1], total[a, 2] = tx, ty, tz
    desired[a, 0] = desired_axis(pos[a, 0], vel[a, 0], tx, dt, c, dt2)
    desired[a, 1] = desired_axis(pos[a, 1], vel[a, 1], ty, dt, c, dt2)
    desired[a, 2] = desired_axis(pos[a, 2], vel[a, 2], tz, dt, c, dt2)


@jit(parallel=True, size_arg=0)
def rejoin_forces(
    pos, vel, modes, o_start, rel, total, desired, memory, time, r_b, n_min, gain, speed, dt,
    c, dt2, escape, i_start, irel, within, normal=False,
):  # fmt: skip
    """The rejoin option (``controller.rejoin``): each agent's
    :func:`shoal.onboard.forces.rejoin_sums` over its neighbour rows inside r_B, in row
    order; a lost agent's pull is added to F_T and its desired position redone. In place.

    ``pos, vel`` (N, 3) own odometry (m, m/s); ``modes`` (N,) int8; ``o_start``, ``rel``
    the neighbour rows as :func:`mode_forces` takes them; ``total, desired`` (N, 3) its
    output, updated; ``memory`` (N, 4) each agent's
    :func:`shoal.onboard.forces.rejoin_memory`, updated; ``time`` s; ``r_b`` m; ``n_min``,
    ``gain`` m/s^2, ``speed`` m/s the option's values; ``dt, c, dt2``
    :func:`shoal.onboard.forces.desired_coefficients`; ``escape`` the option
    ``rejoin_escape`` (Active agents rejoin too, the pull less its part towards the nearest
    interferer row of ``i_start``, ``irel``, as :func:`mode_forces` takes them:
    :func:`shoal.onboard.equations.rejoin_aside`); ``within`` the force budget of
    ``rejoin_budget`` (:func:`shoal.onboard.forces.rejoin_within`), 0: none; ``normal`` the
    option ``rejoin_normal`` (only Normal agents rejoin).
    """
    n = pos.shape[0]
    for a in prange(n):
        cnt = 0
        sx = sy = sz = 0.0
        for k in range(o_start[a], o_start[a + 1]):
            rx, ry, rz = rel[k, 0], rel[k, 1], rel[k, 2]
            if norm3(rx, ry, rz) <= r_b:
                cnt += 1
                sx, sy, sz = sx + rx, sy + ry, sz + rz
        acted, gx, gy, gz = rejoin_sums(
            cnt, sx, sy, sz, vel[a, 0], vel[a, 1], vel[a, 2],
            modes[a] == _NORMAL if normal else escape or modes[a] != _ACTIVE,
            n_min, memory[a], time, gain, speed,
        )  # fmt: skip
        if acted and escape:
            qx, qy, qz = nearest_row(irel, i_start[a], i_start[a + 1])
            gx, gy, gz = rejoin_aside(gx, gy, gz, qx, qy, qz)
        if acted and within > 0.0:
            gx, gy, gz = rejoin_within(total[a, 0], total[a, 1], total[a, 2], gx, gy, gz, within)
        if acted:
            _add_pull(a, pos, vel, total, desired, gx, gy, gz, dt, c, dt2)


@jit(parallel=True, size_arg=0)
def tether_forces(
    pos, vel, modes, o_start, rel, nvel, relative, total, desired, r_b, n_max, gain, dt, c,
    dt2,
):  # fmt: skip
    """The tether option (``controller.tether``): each agent's
    :func:`shoal.onboard.forces.tether_sums` over its neighbour rows inside r_B, in row
    order, each row's velocity relative to the agent's own formed as the reference forms it
    (absolute, then less the own velocity); a Passive agent's pull is added to F_T and its
    desired position redone. In place.

    ``pos, vel`` (N, 3) own odometry (m, m/s); ``modes`` (N,) int8; ``o_start``, ``rel``,
    ``nvel``, ``relative`` the neighbour rows as :func:`mode_forces` takes them; ``total,
    desired`` (N, 3) its output, updated; ``r_b`` m; ``n_max``, ``gain`` m/s^2 the option's
    values; ``dt, c, dt2`` :func:`shoal.onboard.forces.desired_coefficients`.
    """
    n = pos.shape[0]
    for a in prange(n):
        if modes[a] != _PASSIVE:
            continue
        bx, by, bz = vel[a, 0], vel[a, 1], vel[a, 2]
        cnt = 0
        sx = sy = sz = 0.0
        wx = wy = wz = 0.0
        for k in range(o_start[a], o_start[a + 1]):
            rx, ry, rz = rel[k, 0], rel[k, 1], rel[k, 2]
            if norm3(rx, ry, rz) <= r_b:
                cnt += 1
                sx, sy, sz = sx + rx, sy + ry, sz + rz
                ux, uy, uz = _relative_velocity(nvel, k, relative, bx, by, bz)
                wx, wy, wz = wx + ux, wy + uy, wz + uz
        acted, gx, gy, gz = tether_sums(cnt, sx, sy, sz, wx, wy, wz, True, n_max, gain)
        if acted:
            _add_pull(a, pos, vel, total, desired, gx, gy, gz, dt, c, dt2)


@jit(parallel=True, size_arg=0)
def rally_forces(
    pos, vel, modes, total, desired, passive, escape, i_start, irel, cx, cy, cz, radius, gain,
    speed, dt, c, dt2,
):  # fmt: skip
    """The rally option (``controller.rally``): each agent's
    :func:`shoal.onboard.forces.rally_sums` of its own odometry and the rally point ``c``
    (m); a Normal agent's (``passive``: or a Passive one's; ``escape``: or an Active one's,
    and the pull less its part towards the nearest interferer row of ``i_start``, ``irel``,
    as :func:`mode_forces` takes them: :func:`shoal.onboard.equations.rejoin_aside`) pull is
    added to F_T and its desired position redone. In place.

    ``pos, vel`` (N, 3) own odometry (m, m/s); ``modes`` (N,) int8; ``total, desired`` (N, 3)
    the forces' output, updated; ``radius`` m, ``gain`` m/s^2, ``speed`` m/s the option's
    values; ``dt, c, dt2`` :func:`shoal.onboard.forces.desired_coefficients`.
    """
    n = pos.shape[0]
    for a in prange(n):
        m = modes[a]
        ok = m == _NORMAL or (passive and m == _PASSIVE) or (escape and m == _ACTIVE)
        acted, gx, gy, gz = rally_sums(
            pos[a, 0], pos[a, 1], pos[a, 2], vel[a, 0], vel[a, 1], vel[a, 2], ok, cx, cy, cz,
            radius, gain, speed,
        )  # fmt: skip
        if acted and escape:
            qx, qy, qz = nearest_row(irel, i_start[a], i_start[a + 1])
            gx, gy, gz = rejoin_aside(gx, gy, gz, qx, qy, qz)
        if acted:
            _add_pull(a, pos, vel, total, desired, gx, gy, gz, dt, c, dt2)


@jit(parallel=True, size_arg=0)
def barrier_forces(
    pos, vel, o_start, rel, nvel, relative, total, desired, r_b, k_pa, distance, braking,
    gamma, bound, sweeps, deadband, gate, relax, dt, c, dt2, parts,
):  # fmt: skip
    """The barrier filter (``controller.barrier``), the last stage of every agent's command:
    :func:`shoal.onboard.equations.barrier_filter` of its F_T over its neighbour rows inside
    r_B, each row's velocity relative to the agent's own formed as the reference forms it
    (absolute, then less the own velocity); where it changes F_T, the new F_T and its
    desired position are written. In place.

    Agents in blocks of :data:`BLOCK`, as :func:`mode_forces` takes them (``parts`` runs of
    blocks, one a thread, each with its scratch): for a block's rows one branch-free,
    vectorized pass of each row's distance and bound (``barrier_bound``: every piece
    computed and the answer then selected); an index list of the rows that can bind (within
    r_B, with a direction, ``c < bound``: about 1 % of them in a flock); then each agent with
    such rows, its unit vectors divided out and tested against the command taken onto the
    ball, and only where one is broken the projection
    (:func:`shoal.onboard.equations.barrier_project`). Agents without a row that can bind are
    left as they are (the filter returns their F_T as it is). Packed IEEE operations round as
    scalar ones do, so the bits are those of ``barrier_filter`` row by row.

    ``pos, vel`` (N, 3) own odometry (m, m/s); ``o_start``, ``rel``, ``nvel``, ``relative``
    the neighbour rows as :func:`mode_forces` takes them; ``total, desired`` (N, 3) the
    command so far, updated; ``r_b`` m; ``k_pa, distance, braking, gamma, bound, sweeps, deadband,
    gate, relax`` :func:`shoal.onboard.controller.barrier_args`; ``dt, c, dt2``
    :func:`shoal.onboard.forces.desired_coefficients`; ``parts`` the runs of blocks (the
    threads).
    """
    n = pos.shape[0]
    blocks, most, parts, per = _block_runs(o_start, n, parts)
    scratch_w = np.empty((parts, 5, most))  # the rows' relative velocity, distance, bound
    scratch_ix = np.empty((parts, most), dtype=np.uint64)  # the rows that can bind
    relf, nvelf = rel.reshape(-1), nvel.reshape(-1)
    opts = (r_b, k_pa, distance, braking, gamma, bound, sweeps, deadband, gate, relax)
    for part in prange(parts):  # one call a run, as mode_forces' _force_part
        _barrier_part(
            np.int64(part), per, blocks, pos, vel, o_start, relf, nvelf, relative, total,
            desired, opts, dt, c, dt2, scratch_w, scratch_ix,
        )  # fmt: skip


@jit()
def _barrier_part(
    part, per, blocks, pos, vel, o_start, relf, nvelf, relative, total, desired, opts, dt, c,
    dt2, scratch_w, scratch_ix,
):  # fmt: skip
    """One run of :func:`barrier_forces`' blocks (run ``part``, ``per`` blocks a run, of
    ``blocks``) with the run's scratch; ``opts`` its arguments ``r_b .. relax``."""
    r_b, k_pa, distance, braking, gamma, bound, sweeps, deadband, gate, relax = opts
    n = pos.shape[0]
    one, two, three = np.uint64(1), np.uint64(2), np.uint64(3)
    w0, w1, w2, wd, wc = (
        scratch_w[part, 0], scratch_w[part, 1], scratch_w[part, 2], scratch_w[part, 3],
        scratch_w[part, 4],
    )  # fmt: skip
    ix = scratch_ix[part]
    for blk in range(part * per, min(blocks, (part + 1) * per)):
        a0 = blk * BLOCK
        a1 = min(n, a0 + BLOCK)
        u0, u1 = np.uint64(o_start[a0]), np.uint64(o_start[a1])
        for a in range(a0, a1):  # each row's velocity relative to its owner's
            bx, by, bz = vel[a, 0], vel[a, 1], vel[a, 2]
            e0, e1 = np.uint64(o_start[a]), np.uint64(o_start[a + 1])
            if relative:
                for k in range(e0, e1):
                    w0[k - u0] = (bx + nvelf[three * k]) - bx
                    w1[k - u0] = (by + nvelf[three * k + one]) - by
                    w2[k - u0] = (bz + nvelf[three * k + two]) - bz
            else:
                for k in range(e0, e1):
                    w0[k - u0] = nvelf[three * k] - bx
                    w1[k - u0] = nvelf[three * k + one] - by
                    w2[k - u0] = nvelf[three * k + two] - bz
        for k in range(u0, u1):  # the branch-free pieces of every row
            rx, ry, rz = relf[three * k], relf[three * k + one], relf[three * k + two]
            d = norm3(rx, ry, rz)  # barrier_row's distance
            wd[k - u0] = d
            wc[k - u0] = barrier_bound(
                rx, ry, rz, d, w0[k - u0], w1[k - u0], w2[k - u0], distance, braking, gamma,
                bound, deadband, gate,
            )  # fmt: skip
        nb = u0
        for k in range(u0, u1):  # within r_b, with a direction (a zero row's c is inf), binding
            ix[nb - u0] = k
            d = wd[k - u0]
            nb += np.uint64((d <= r_b) & (d != 0.0) & (wc[k - u0] < bound))
        t = u0
        for a in range(a0, a1):
            e1 = np.uint64(o_start[a + 1])
            t0 = t
            while t < nb and ix[t - u0] < e1:
                t += one
            if t == t0:
                continue  # no row can bind: the filter returns F_T as it is
            fx, fy, fz = total[a, 0], total[a, 1], total[a, 2]
            ax, ay, az = k_pa * fx, k_pa * fy, k_pa * fz
            sx, sy, sz = onto_ball(ax, ay, az, bound)
            broken = False
            for s in range(t0, t):
                k = ix[s - u0]
                nx, ny, nz = _unit(relf, k, wd[k - u0])
                if nx * sx + ny * sy + nz * sz > wc[k - u0]:
                    broken = True
                    break
            if not broken:
                continue
            m = int(t - t0)
            cons = np.empty((m, 4))
            for s in range(t0, t):
                k = ix[s - u0]
                i = s - t0
                cons[i, 0], cons[i, 1], cons[i, 2] = _unit(relf, k, wd[k - u0])
                cons[i, 3] = wc[k - u0]
            xx, xy, xz = barrier_project(ax, ay, az, cons, np.int64(m), bound, sweeps, relax)
            gx, gy, gz = xx / k_pa, xy / k_pa, xz / k_pa
            if gx != fx or gy != fy or gz != fz:
                total[a, 0], total[a, 1], total[a, 2] = gx, gy, gz
                desired[a, 0] = desired_axis(pos[a, 0], vel[a, 0], gx, dt, c, dt2)
                desired[a, 1] = desired_axis(pos[a, 1], vel[a, 1], gy, dt, c, dt2)
                desired[a, 2] = desired_axis(pos[a, 2], vel[a, 2], gz, dt, c, dt2)


@jit(inline="always")
def _unit(relf, k, d):
    """Row ``k`` of the flat rows ``relf`` divided by its distance ``d``: its unit vector
    as :func:`shoal.onboard.equations.barrier_row` forms it, 3 floats."""
    one, two, three = np.uint64(1), np.uint64(2), np.uint64(3)
    return relf[three * k] / d, relf[three * k + one] / d, relf[three * k + two] / d


@jit(parallel=True, size_arg=2)
def static_obstacle_forces(
    pos, vel, total, desired, s_start, srel, prm, sobst, dt, c, dt2, slide=False, braking=0.0
):  # fmt: skip
    """Add the static obstacles' separation mean to F_T and redo the desired positions.

    The batch form of ``mode_forces``' ``static_obstacles`` term: for each agent with
    obstacle rows, ``F_T += -(sum_o kappa_o p_o / ||p_o||)`` (a sum, not a mean; the term
    comes last in the reference's sum), and its desired position from the new F_T; agents
    without rows keep theirs. In place.

    Parameters
    ----------
    pos, vel : float64 (N, 3)
        Own odometry: position m, velocity m/s.
    total, desired : float64 (N, 3)
        F_T (dimensionless) and the desired positions m of :func:`mode_forces`, updated.
    s_start : int64 (N + 1,)
        Offsets of each agent's obstacle rows.
    srel : float64 (K, 3)
        Perceived closest points of static obstacles relative to the agent, m.
    prm : ForceParams
    sobst : SeparationSet
        The static obstacles' separation set (every mode).
    dt, c, dt2 : float
        :func:`shoal.onboard.forces.desired_coefficients` (s, m s^-2, s^2).
    slide : bool
        The ``slide`` mode of the term (default: ``repel``).
    braking : float
        ``static_obstacles_braking``, m s^-2, for the slide mode; 0: None (no braking
        distance).
    """
    n = total.shape[0]
    safety, lmin = prm.safety, prm.min_gap
    for a in prange(n):
        m = s_start[a + 1] - s_start[a]
        if m == 0:
            continue
        if slide:
            ox, oy, oz = _slide_sum(
                srel, s_start[a], s_start[a + 1], total[a, 0], total[a, 1], total[a, 2],
                vel[a, 0], vel[a, 1], vel[a, 2], safety, lmin, sobst.d_max, sobst.d_s,
                sobst.k1, sobst.k2, sobst.delta, braking,
            )  # fmt: skip
            tx, ty, tz = total[a, 0] + ox, total[a, 1] + oy, total[a, 2] + oz
            total[a, 0], total[a, 1], total[a, 2] = tx, ty, tz
            desired[a, 0] = desired_axis(pos[a, 0], vel[a, 0], tx, dt, c, dt2)
            desired[a, 1] = desired_axis(pos[a, 1], vel[a, 1], ty, dt, c, dt2)
            desired[a, 2] = desired_axis(pos[a, 2], vel[a, 2], tz, dt, c, dt2)
            continue
        sx, sy, sz = _kappa_sum(
            srel, s_start[a], s_start[a + 1], 0.0, 0.0, 0.0, safety, lmin, sobst
        )
        tx, ty, tz = total[a, 0] + -sx, total[a, 1] + -sy, total[a, 2] + -sz
        total[a, 0], total[a, 1], total[a, 2] = tx, ty, tz
        desired[a, 0] = desired_axis(pos[a, 0], vel[a, 0], tx, dt, c, dt2)
        desired[a, 1] = desired_axis(pos[a, 1], vel[a, 1], ty, dt, c, dt2)
        desired[a, 2] = desired_axis(pos[a, 2], vel[a, 2], tz, dt, c, dt2)


@jit(inline="always")
def _braked_row(relf, wb, k, u0, wx, wy, wz, brake, deadband, reaction, quadrature):
    """Row ``k``'s distance less its :func:`shoal.onboard.forces.braking_distance`, into
    ``wb[k - u0]``, given its velocity relative to its owner's ``(wx, wy, wz)``."""
    one, two, three = np.uint64(1), np.uint64(2), np.uint64(3)
    rx, ry, rz = relf[three * k], relf[three * k + one], relf[three * k + two]
    d = norm3(rx, ry, rz)
    wb[k - u0] = d - braking_distance(
        rx, ry, rz, d, wx, wy, wz, brake, deadband, reaction, quadrature
    )


@jit(inline="always")
def _braked_rows(
    relf, nvelf, wb, e0, e1, u0, bx, by, bz, relative, brake, deadband, reaction, quadrature
):  # fmt: skip
    """:func:`_braked_row` of one agent's rows ``e0 .. e1 - 1`` (its velocity ``(bx, by,
    bz)``), each row's velocity relative to the agent's formed as the reference forms it
    (absolute, then less the own velocity); one loop for each kind of ``nvelf`` (flat rows
    of 3), so that neither branches on it."""
    one, two, three = np.uint64(1), np.uint64(2), np.uint64(3)
    if relative:
        for k in range(e0, e1):
            wx = (bx + nvelf[three * k]) - bx
            wy = (by + nvelf[three * k + one]) - by
            wz = (bz + nvelf[three * k + two]) - bz
            _braked_row(relf, wb, k, u0, wx, wy, wz, brake, deadband, reaction, quadrature)
    else:
        for k in range(e0, e1):
            wx = nvelf[three * k] - bx
            wy = nvelf[three * k + one] - by
            wz = nvelf[three * k + two] - bz
            _braked_row(relf, wb, k, u0, wx, wy, wz, brake, deadband, reaction, quadrature)


@jit(inline="always")
def _relative_velocity(nvel, k, relative, bx, by, bz):
    """Row ``k``'s velocity relative to its owner's own ``(bx, by, bz)`` (m/s), formed as
    the reference forms it: with ``relative`` rows the absolute velocity first, then less
    the own velocity; 3 floats."""
    if relative:
        return (bx + nvel[k, 0]) - bx, (by + nvel[k, 1]) - by, (bz + nvel[k, 2]) - bz
    return nvel[k, 0] - bx, nvel[k, 1] - by, nvel[k, 2] - bz


@jit(inline="always")
def _ttc_sum(
    relf, nvel, relative, finc, u0, e0, e1, bx, by, bz, radius, gain, horizon, min_time,
    deadband,
):  # fmt: skip
    """The anticipation term of one agent's neighbour rows ``e0 .. e1 - 1`` inside r_B
    (``finc``; the block's scratch starts at row ``u0``): the sum of
    :func:`shoal.onboard.equations.ttc_row` in row order, with each row's velocity relative to the
    agent's own ``(bx, by, bz)`` formed as the reference forms it (absolute, then less the
    own velocity): :func:`shoal.onboard.forces.anticipation_sum`, operation for operation."""
    three, one, two = np.uint64(3), np.uint64(1), np.uint64(2)
    gx = gy = gz = 0.0
    for k in range(e0, e1):
        if finc[k - u0]:
            wx, wy, wz = _relative_velocity(nvel, k, relative, bx, by, bz)
            gx, gy, gz = ttc_row(
                gx, gy, gz, relf[three * k], relf[three * k + one], relf[three * k + two],
                wx, wy, wz, radius, gain, horizon, min_time, deadband,
            )  # fmt: skip
    return gx, gy, gz


@jit(inline="always")
def _kappa_sum(rel, k0, k1, sx, sy, sz, safety, lmin, so):
    """Add the separation rows ``k0 .. k1 - 1`` of ``rel`` (K, 3) m, each ``kappa(||r||) r /
    ||r||`` with the set ``so`` (a :class:`SeparationSet`), to the running sum ``(sx, sy, sz)``
    in row order; returns the sum (the interferer-as-obstacle rows of the mode's separation,
    the static obstacles' repel term)."""
    for k in range(k0, k1):
        rx, ry, rz = rel[k, 0], rel[k, 1], rel[k, 2]
        mag = separation_kappa(
            norm3(rx, ry, rz), safety, lmin, so.d_max, so.d_s, so.k1, so.k2, so.delta
        )
        tx, ty, tz = radial_term(rx, ry, rz, mag)
        sx, sy, sz = sx + tx, sy + ty, sz + tz
    return sx, sy, sz


@jit(inline="always")
def _slide_sum(
    srel, k0, k1, fx, fy, fz, vx, vy, vz, safety, lmin, d_max, d_s, g1, g2, delta, braking
):  # fmt: skip
    """The ``slide`` term of one agent's obstacle rows ``k0 .. k1 - 1`` of ``srel`` (K, 3) m,
    from its intended motion F (``fx, fy, fz``, F_T without the term), velocity (m/s) and
    braking deceleration (m s^-2; 0: none):
    :func:`shoal.onboard.controller.static_slide_term`, operation for operation."""
    speed = np.sqrt(vx * vx + vy * vy + vz * vz)
    ox = oy = oz = 0.0
    for k in range(k0, k1):
        ox, oy, oz = slide_row(
            ox, oy, oz, srel[k, 0], srel[k, 1], srel[k, 2], fx, fy, fz, vx, vy, vz, speed,
            safety, lmin, d_max, d_s, g1, g2, delta, braking,
        )  # fmt: skip
    return ox, oy, oz
