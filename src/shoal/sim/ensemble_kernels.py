"""Compiled kernels of the ensemble engine (:mod:`shoal.sim.ensemble`): geometry over R replicas.

The agents of R replicas of one scenario shape are one array of R * N rows (replica r owns
rows ``r * N`` to ``r * N + N - 1``), their interferers one array of R * M rows. These
kernels answer, for all replicas at once, the questions the single run asks of
:mod:`shoal.world.neighbors` and :mod:`shoal.onboard.equations`, with the same inclusion tests and
the same arithmetic bit for bit, and never across replicas: a pair, a detection or a minimum only
ever involves rows of one replica. They are brute force within a replica (O(R N^2)), meant for
N <= 64 agents per replica.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from shoal.jit import jit
from shoal.onboard.equations import norm3
from shoal.world.pcg64 import normal_rest, uniform, word, ziggurat

__all__ = [
    "replica_counts",
    "replica_cross_pairs",
    "replica_draw",
    "replica_filter",
    "replica_min_norm",
    "replica_pairs",
]


@jit
def replica_pairs(positions, n, radius):
    """Every replica's ordered pairs within ``radius`` and their relative vectors.

    Parameters
    ----------
    positions : ndarray, shape (R * N, 3)
        True positions of every replica's agents, m.
    n : int
        N, agents per replica.
    radius : float
        Search radius, m.

    Returns
    -------
    i, j : ndarray of intp, shape (P,)
        Global rows of each pair, sorted by ``i`` then ``j``; both of one replica.
        A pair is in when ``dx*dx + dy*dy + dz*dz <= radius*radius`` with
        ``d = positions[j] - positions[i]``: the test of
        :class:`~shoal.world.neighbors.CellListSearch` (whose flat-swarm shortcut gives the same
        bits: dz is then +0.0).
    rel : ndarray, shape (P, 3)
        ``positions[j] - positions[i]``, m (:func:`~shoal.world.neighbors.relative_vectors`).
    """
    total = positions.shape[0]
    reps = total // n if n > 0 else 0
    r2 = radius * radius
    count = 0
    for r in range(reps):
        base = r * n
        for a in range(base, base + n):
            for b in range(base, base + n):
                if b == a:
                    continue
                dx, dy, dz = _delta(positions, a, b)
                count += dx * dx + dy * dy + dz * dz <= r2
    oi = np.empty(count, dtype=np.intp)
    oj = np.empty(count, dtype=np.intp)
    rel = np.empty((count, 3))
    w = 0
    for r in range(reps):
        base = r * n
        for a in range(base, base + n):
            for b in range(base, base + n):
                if b == a:
                    continue
                dx, dy, dz = _delta(positions, a, b)
                if dx * dx + dy * dy + dz * dz <= r2:
                    oi[w] = a
                    oj[w] = b
                    rel[w, 0], rel[w, 1], rel[w, 2] = dx, dy, dz
                    w += 1
    return oi, oj, rel


@jit
def replica_filter(positions, wi, wj, radius):
    """The pairs ``(wi, wj)`` (sorted by ``wi`` then ``wj``) still within ``radius``, with
    :func:`replica_pairs`' test, order and relative vectors (a Verlet list's query).

    Parameters
    ----------
    positions : ndarray, shape (R * N, 3)
        True positions, m.
    wi, wj : ndarray of intp, shape (W,)
        The pairs of a search at a larger radius.
    radius : float
        Search radius, m.

    Returns
    -------
    i, j : ndarray of intp, shape (P,)
    rel : ndarray, shape (P, 3)
        ``positions[j] - positions[i]``, m.
    """
    r2 = radius * radius
    oi = np.empty(wi.shape[0], dtype=np.intp)
    oj = np.empty(wi.shape[0], dtype=np.intp)
    rel = np.empty((wi.shape[0], 3))
    w = 0
    for k in range(wi.shape[0]):  # branch-free: each pair written, kept where it is in
        a, b = wi[k], wj[k]
        dx, dy, dz = _delta(positions, a, b)
        oi[w], oj[w] = a, b
        rel[w, 0], rel[w, 1], rel[w, 2] = dx, dy, dz
        w += dx * dx + dy * dy + dz * dz <= r2
    return oi[:w], oj[:w], rel[:w]


@jit(inline="always")
def _delta(positions, a, b):
    """``positions[b] - positions[a]`` as three scalars, m."""
    return (
        positions[b, 0] - positions[a, 0],
        positions[b, 1] - positions[a, 1],
        positions[b, 2] - positions[a, 2],
    )


@jit
def replica_cross_pairs(agents, n, targets, m, radius):
    """Agent-interferer pairs within ``radius``, replica by replica
    (:func:`~shoal.world.neighbors.cross_pairs` for M <= 64).

    Parameters
    ----------
    agents : ndarray, shape (R * N, 3)
        Agent positions, m.
    n : int
        N, agents per replica.
    targets : ndarray, shape (R * M, 3)
        Interferer positions, m.
    m : int
        M, interferers per replica.
    radius : float
        Detection range, m.

    Returns
    -------
    i, r : ndarray of intp, shape (Q,)
        Global agent row and global interferer row of each pair, sorted by (i, r); the
        test is ``|targets[r] - agents[i]|^2 <= radius^2`` as in the single run.
    """
    r2 = radius * radius
    total = agents.shape[0]
    count = 0
    for a in range(total):
        q0 = (a // n) * m
        for q in range(q0, q0 + m):
            dx = targets[q, 0] - agents[a, 0]
            dy = targets[q, 1] - agents[a, 1]
            dz = targets[q, 2] - agents[a, 2]
            count += dx * dx + dy * dy + dz * dz <= r2
    oi = np.empty(count, dtype=np.intp)
    orr = np.empty(count, dtype=np.intp)
    w = 0
    for a in range(total):
        q0 = (a // n) * m
        for q in range(q0, q0 + m):
            dx = targets[q, 0] - agents[a, 0]
            dy = targets[q, 1] - agents[a, 1]
            dz = targets[q, 2] - agents[a, 2]
            if dx * dx + dy * dy + dz * dz <= r2:
                oi[w] = a
                orr[w] = q
                w += 1
    return oi, orr


@jit
def replica_min_norm(rel, owner, n, reps):
    """Per replica, the smallest row norm of ``rel`` (P, 3) over the rows whose ``owner``
    (P,) global agent row belongs to it (:func:`~shoal.onboard.equations.min_row_norm`); inf where
    a replica has no row. Returns (R,)."""
    out = np.full(reps, np.inf)
    for k in range(rel.shape[0]):
        r = owner[k] // n
        out[r] = min(out[r], norm3(rel[k, 0], rel[k, 1], rel[k, 2]))
    return out


@jit
def replica_counts(rows, n, reps):
    """How many entries of ``rows`` (global agent rows, sorted) belong to each of the
    ``reps`` replicas of ``n`` agents, (R,) int64; raises if they are not sorted (the random
    draws of a step are split replica by replica in that order)."""
    out = np.zeros(reps, dtype=np.int64)
    r, lo, hi = 0, 0, n  # the replica of the last row and its rows lo..hi - 1
    for k in range(rows.shape[0]):
        x = rows[k]
        if x < lo:
            raise ValueError("rows are not sorted by replica")
        while x >= hi:
            r, lo, hi = r + 1, hi, hi + n
        if r >= reps:
            raise ValueError("rows beyond the last replica")
        out[r] += 1
    return out


# -- random draws of R replicas from their own streams ---------------------------------------

# numpy's PCG64 and its draws, inline (shoal.world.pcg64): each replica's 128-bit state is read
# from its bit generator's memory, stepped here and written back


@intrinsic
def _load_word(typingctx, address):
    """The uint64 at ``address`` (an integer)."""
    if not isinstance(address, types.Integer):
        return None

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        ptr = builder.inttoptr(args[0], ir.IntType(64).as_pointer())
        return builder.load(ptr)

    return types.uint64(address), codegen


@intrinsic
def _store_word(typingctx, address, value):
    """Write the uint64 ``value`` at ``address`` (an integer)."""
    if not (isinstance(address, types.Integer) and isinstance(value, types.Integer)):
        return None

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        ptr = builder.inttoptr(args[0], ir.IntType(64).as_pointer())
        builder.store(args[1], ptr)
        return context.get_dummy_value()

    return types.none(address, value), codegen


@jit
def replica_draw(words, counts, normal, out):
    """Replica after replica, ``counts[r]`` draws of replica r into ``out`` (in order):
    uniforms as ``Generator.random`` makes them (``normal`` False) or normals as
    ``Generator.standard_normal`` does, bit for bit, each from its own PCG64 stream, whose
    state is the four uint64 at the addresses ``words[r]`` (state high, low, increment high,
    low: :func:`shoal.world.pcg64.cursors`' words in the generator's memory); each state is
    left where numpy's draw would leave it."""
    at = 0
    for r in range(counts.size):
        hi, lo = _load_word(words[r, 0]), _load_word(words[r, 1])
        inc = (_load_word(words[r, 2]), _load_word(words[r, 3]))
        if normal:
            for k in range(counts[r]):
                w, hi, lo = word(hi, lo, inc)
                x, done, idx, rabs = ziggurat(w)
                if not done:
                    x, hi, lo = normal_rest(hi, lo, inc, idx, rabs, x)
                out[at + k] = x
        else:
            for k in range(counts[r]):
                out[at + k], hi, lo = uniform(hi, lo, inc)
        _store_word(words[r, 0], hi)
        _store_word(words[r, 1], lo)
        at += counts[r]
