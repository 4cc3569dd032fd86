"""Neighbour search: which agents are within a radius of which, without O(N^2) work.

The simulator asks one question many times per control step (localisation range, radio range,
metrics): *all ordered pairs (i, j), i != j, with ||p_j - p_i|| <= radius*. This module
answers it, swappable like jax-md's ``partition``:

* :class:`CellListSearch` (the default): a uniform grid of cells one radius wide, agents
  counting-sorted by cell, each agent compared with the agents of the cells of its 3 x 3 x 3
  block that its sphere reaches (per slab of cells, only the run of cells along y, or z,
  within reach); compiled (numba), one pass over the candidates, then one transposing pass
  that leaves every row sorted: output in (i, j) order with no sort. O(N + P) for N agents
  and P pairs. With a skin (default 3 m) it is a Verlet list: it searches that much wider
  and, until some agent has moved half the skin, answers by filtering the wider list with the
  same exact test (same pairs, same order; on all cores from
  :data:`~shoal.jit.PARALLEL_MIN` agents). It also keeps the last answer: asked again for
  the same positions (compared by value) and the same or a smaller radius, it returns or
  filters that answer instead of searching again, so sensing, radio and metrics share one
  search per control step.
* :class:`KDTreeSearch`: scipy's cKDTree (O(N log N) build, output-sensitive query), also the
  cell list's fallback when the agents are so spread out that the grid would have far more
  cells than agents.
* :class:`BruteForceSearch`: the O(N^2) reference the tests compare them with.

Why the cell list is the default, with measurements: ``docs/performance.md``
(``benchmarks/neighbors.py``).

A pair is in when ``dx*dx + dy*dy + dz*dz <= radius*radius`` (cell list) or when cKDTree says
``distance <= radius``: the two may disagree on a pair within rounding of the radius, nothing
else. Pairs come back sorted by ``i`` then ``j`` so that everything built on them is
deterministic.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np
from numpy.typing import NDArray

from shoal.boundary import row_starts
from shoal.jit import jit, load_cached, parallel_for, prange

__all__ = [
    "BruteForceSearch",
    "CellListSearch",
    "KDTreeSearch",
    "NeighborSearch",
    "cross_pairs",
    "cross_pairs_relative",
    "filter_pairs",
    "pair_distances",
    "relative_vectors",
]

Pairs = tuple[NDArray[np.intp], NDArray[np.intp]]

#: The cell list falls back to the k-d tree when its grid would need more cells than this
#: many per agent (a swarm scattered over a large volume).
_MAX_CELLS_PER_AGENT = 8

#: The cell list keeps a last answer of more pairs than this as rows, int64 offsets (8 B an
#: agent) and int32 j (4 B a pair), not as its pairs (int32 i and j, 8 B a pair), from its
#: first repeated query on (which gets the pairs themselves, while the sensing that asked
#: first has let them go; the next get new arrays of the rows). Below, the conversions' calls
#: would cost more time than the memory is worth.
ROWS_PAIRS = 2**18
#: Most agents the cell list searches: its pairs' indices are int32.
MAX_AGENTS = 2**31 - 1

#: The Verlet filter runs on all cores from this many times PARALLEL_MIN agents (20,000 by
#: default): below, its few tens of microseconds are less than sharing them out costs.
FILTER_SCALE = 40


class NeighborSearch(ABC):
    """Interface: ordered pairs within ``radius`` (m) among ``positions`` (N, 3)."""

    @abstractmethod
    def pairs(self, positions: NDArray[np.float64], radius: float) -> Pairs: ...

    def pairs_relative(
        self, positions: NDArray[np.float64], radius: float
    ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
        """:meth:`pairs` and the relative vectors ``positions[j] - positions[i]`` (P, 3) m."""
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        i, j = self.pairs(pos, radius)
        return i, j, relative_vectors(pos, i, pos, j)


def _empty() -> Pairs:
    e = np.zeros(0, dtype=np.intp)
    return e, e


def _ordered(i: NDArray[np.intp], j: NDArray[np.intp]) -> Pairs:
    a = np.concatenate([i, j])
    b = np.concatenate([j, i])
    order = np.lexsort((b, a))
    return a[order].astype(np.intp), b[order].astype(np.intp)


class KDTreeSearch(NeighborSearch):
    """cKDTree-based search."""

    def pairs(self, positions: NDArray[np.float64], radius: float) -> Pairs:
        if len(positions) < 2:
            return _empty()
        from scipy.spatial import cKDTree  # at the first search (a slow import)

        tree = cKDTree(positions)
        found = tree.query_pairs(radius, output_type="ndarray")
        return _ordered(found[:, 0], found[:, 1])


class BruteForceSearch(NeighborSearch):
    """All-pairs reference implementation, O(N^2): for tests and tiny swarms."""

    def pairs(self, positions: NDArray[np.float64], radius: float) -> Pairs:
        d = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=2)
        i, j = np.nonzero((d <= radius) & ~np.eye(len(positions), dtype=bool))
        return i.astype(np.intp), j.astype(np.intp)


@jit
def _grid(positions, cell):
    """Cell of each agent, agents counting-sorted by cell, the grid's shape and its corner."""
    n = positions.shape[0]
    lo = positions[0].copy()
    hi = positions[0].copy()
    for k in range(n):
        for ax in range(3):
            lo[ax] = min(lo[ax], positions[k, ax])
            hi[ax] = max(hi[ax], positions[k, ax])
    shape = np.empty(3, dtype=np.int64)
    for ax in range(3):
        shape[ax] = int((hi[ax] - lo[ax]) / cell) + 1
    ix = np.empty((n, 3), dtype=np.int64)
    cid = np.empty(n, dtype=np.int64)
    for k in range(n):
        for ax in range(3):
            ix[k, ax] = min(int((positions[k, ax] - lo[ax]) / cell), shape[ax] - 1)
        cid[k] = (ix[k, 0] * shape[1] + ix[k, 1]) * shape[2] + ix[k, 2]
    ncell = shape[0] * shape[1] * shape[2]
    start = np.zeros(ncell + 1, dtype=np.int64)
    for k in range(n):
        start[cid[k] + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for k in range(n):
        order[fill[cid[k]]] = k
        fill[cid[k]] += 1
    sorted_pos = np.empty((n, 3))
    for k in range(n):
        sorted_pos[k] = positions[order[k]]
    return ix, start, order, sorted_pos, shape, lo


#: Agents whose runs of candidates are found together before they are compared with them.
_BLOCK = 256


@jit(inline="always")
def _gap(p, a, own, lo, cell, margin):
    """Distance (m) from coordinate ``p`` (in slab ``own``) to slab ``a``, less ``margin``."""
    if a < own:
        return max(p - (lo + (a + 1) * cell) - margin, 0.0)
    if a > own:
        return max(lo + a * cell - p - margin, 0.0)
    return 0.0


@jit(inline="always")
def _runs(i, positions, reach, margin, lo, cell, ix, start, shape, runs, row):
    """The runs of the cell sort that can hold agents within ``reach`` of agent ``i``.

    For each slab of cells along x that the sphere of radius ``reach`` reaches, the cells
    along y it reaches (and for each such column, along z): only those, not the whole
    3 x 3 x 3 block. Cells along the last axis of the sort (z, or y when the grid has one
    layer) are one run of ``sorted_pos``. Bounds are widened by ``margin`` against the
    rounding of cell bounds, so no agent within ``reach - margin`` is left out. Writes the
    runs' [start, end) to ``runs[row]``, returns how many.
    """
    px, py, pz = positions[i, 0], positions[i, 1], positions[i, 2]
    reach2 = reach * reach
    flat = shape[2] == 1
    nr = 0
    a0 = max(int((px - reach - lo[0]) / cell), 0)
    a1 = min(int((px + reach - lo[0]) / cell), shape[0] - 1)
    for a in range(a0, a1 + 1):
        gx = _gap(px, a, ix[i, 0], lo[0], cell, margin)
        rest = reach2 - gx * gx
        if rest < 0.0:
            continue
        ry = np.sqrt(rest) + margin
        b0 = max(int((py - ry - lo[1]) / cell), 0)
        b1 = min(int((py + ry - lo[1]) / cell), shape[1] - 1)
        if flat:
            if b0 <= b1:
                runs[row, nr, 0] = start[a * shape[1] + b0]
                runs[row, nr, 1] = start[a * shape[1] + b1 + 1]
                nr += 1
            continue
        for b in range(b0, b1 + 1):
            gy = _gap(py, b, ix[i, 1], lo[1], cell, margin)
            rest2 = rest - gy * gy
            if rest2 < 0.0:
                continue
            rz = np.sqrt(rest2) + margin
            z0 = max(int((pz - rz - lo[2]) / cell), 0)
            z1 = min(int((pz + rz - lo[2]) / cell), shape[2] - 1)
            if z0 <= z1:
                base = (a * shape[1] + b) * shape[2]
                runs[row, nr, 0] = start[base + z0]
                runs[row, nr, 1] = start[base + z1 + 1]
                nr += 1
    return nr


@jit(inline="always")
def _run_buffers(radius, margin, cell, shape, block):
    """Room for the runs of ``block`` agents (see :func:`_runs`), and their counts."""
    m = int(2.0 * (radius + margin) / cell) + 3  # slabs a sphere can reach, with room
    most = m if shape[2] == 1 else m * m
    return np.empty((block, most, 2), dtype=np.int64), np.empty(block, dtype=np.int64)


@jit
def _cell_pairs(positions, radius, margin, lo, cell, ix, start, order, sorted_pos, shape):
    """All pairs within radius as rows: ``offsets`` (N + 1) and ``j`` (int32), row i sorted.

    One search, one transposition, on one core (at N = 100,000 on two cores it beats
    counting, writing and sorting each row in parallel). Agents are taken a block at a time:
    first the runs of candidates of each agent of the block (independent of one another, so
    they overlap on the core), then the exact test on each candidate, branch-free, the
    neighbours written in cell order. Then agent ``x`` is written into the row of each of its
    neighbours, for x in increasing order, so every row comes out sorted (the test is
    symmetric: ``fl(a - b) = -fl(b - a)``). Indices are cast to unsigned where the compiler
    cannot see they are not negative: that drops numpy's wrap-around from the inner loops.
    """
    n = positions.shape[0]
    r2 = radius * radius
    runs, nruns = _run_buffers(radius, margin, cell, shape, _BLOCK)
    cap = 16 * n + 1024
    tmp = np.empty(cap, dtype=np.int32)  # agents' neighbours, in cell order (n < 2**31)
    offsets = np.zeros(n + 1, dtype=np.int64)
    w = 0
    for i0 in range(0, n, _BLOCK):
        i1 = min(i0 + _BLOCK, n)
        for i in range(i0, i1):
            nruns[i - i0] = _runs(
                i, positions, radius + margin, margin, lo, cell, ix, start, shape, runs, i - i0
            )
        for i in range(i0, i1):
            row = i - i0
            need = 0
            for r in range(nruns[row]):
                need += runs[row, r, 1] - runs[row, r, 0]
            if w + need > cap:
                cap = max(2 * cap, w + need)
                grown = np.empty(cap, dtype=np.int32)
                grown[:w] = tmp[:w]
                tmp = grown
            px, py, pz = positions[i, 0], positions[i, 1], positions[i, 2]
            c = w
            for r in range(nruns[row]):
                for k in range(np.uint64(runs[row, r, 0]), np.uint64(runs[row, r, 1])):
                    dx = sorted_pos[k, 0] - px
                    dy = sorted_pos[k, 1] - py
                    dz = sorted_pos[k, 2] - pz
                    j = order[k]
                    tmp[np.uint64(c)] = j  # kept only if c moves on
                    c += (dx * dx + dy * dy + dz * dz <= r2) & (j != i)
            offsets[i + 1] = c
            w = c
    out = np.empty(w, dtype=np.int32)
    fill = offsets[:n].copy()
    end = offsets[1:]
    bad = False
    for x in range(n):
        for q in range(np.uint64(offsets[x]), np.uint64(offsets[x + 1])):
            y = np.uint64(tmp[q])
            at = fill[y]
            if at < end[y]:
                out[np.uint64(at)] = x
                fill[y] = at + 1
            else:
                bad = True
    if bad:
        raise RuntimeError("cell list: asymmetric neighbour rows")
    return offsets, out


@jit
def _owners(offsets):
    """The row of each entry of rows given by ``offsets``: the i of (i, j) pairs."""
    n = offsets.shape[0] - 1
    owner = np.empty(offsets[n], dtype=np.int32)
    for i in range(n):
        for q in range(np.uint64(offsets[i]), np.uint64(offsets[i + 1])):
            owner[q] = i
    return owner


@jit
def _flat(positions):
    """Whether every agent has the same finite z, its sign bit included: then dz = +0.0
    exactly (as :func:`relative_vectors` gives it; with +0.0 and -0.0 mixed it would give
    -0.0 for some pairs), and ``dx*dx + dy*dy + dz*dz == dx*dx + dy*dy`` bit for bit."""
    if positions.shape[0] == 0 or not np.isfinite(positions[0, 2]):
        return False
    z = positions[0, 2]
    negative = np.signbit(z)
    for k in range(positions.shape[0]):
        if positions[k, 2] != z or np.signbit(positions[k, 2]) != negative:
            return False
    return True


def filter_pairs(positions: NDArray[np.float64], i: NDArray[np.intp], j: NDArray[np.intp],
                 radius: float) -> Pairs:  # fmt: skip
    """The pairs (``i`` sorted, ``j`` sorted within each ``i``) among ``positions`` (N, 3) m
    within ``radius`` m, in their order: the exact test every search applies."""
    offsets = row_starts(i, len(positions))
    # j as the searches' rows hold it (int32, indices of fewer than 2**31 agents): one
    # signature of the kernel, not a second for 64-bit j
    rows = np.asarray(j, dtype=np.int32)
    return _filtered_rows(
        positions, offsets, rows, radius, parallel_for(len(positions), FILTER_SCALE), False
    )[:2]


@jit(inline="always")
def _put(oi, oj, orel, w, a, b, dx, dy, dz):
    u = np.uint64(w)
    oi[u] = a
    oj[u] = b
    if orel.shape[0] > 0:  # the relative vectors wanted (the same for every pair)
        orel[u, 0], orel[u, 1], orel[u, 2] = dx, dy, dz


@jit(inline="always")
def _filter_rows(positions, offsets, j, r2, flat, a0, a1, w, oi, oj, orel, mode):
    """Rows ``a0..a1`` of (``offsets``, ``j``) filtered with the exact test, the pairs in
    written from place ``w`` on; returns the place after the last pair in.

    Row by row (agent i's position read once per row); z is skipped when all agents share it
    (same sums, see ``_flat``). ``mode`` 0 only counts; 1 writes branch-free, each candidate
    at the next free place, which moves on only when the pair is in (the arrays must be as
    long as the rows); 2 writes only the pairs in (the arrays may end where they do, or be
    shared with other chunks). The same test on the same values in every mode, so a
    counting pass and a writing pass agree pair for pair.
    """
    for a in range(a0, a1):
        px, py, pz = positions[a, 0], positions[a, 1], positions[a, 2]
        for k in range(np.uint64(offsets[a]), np.uint64(offsets[a + 1])):
            b = j[k]
            dx = positions[b, 0] - px
            dy = positions[b, 1] - py
            dz = 0.0 if flat else positions[b, 2] - pz
            d2 = dx * dx + dy * dy if flat else dx * dx + dy * dy + dz * dz
            if mode == 1:
                _put(oi, oj, orel, w, a, b, dx, dy, dz)
            elif mode == 2 and d2 <= r2:
                _put(oi, oj, orel, w, a, b, dx, dy, dz)
            w += d2 <= r2
    return w


@jit(parallel=True, size_arg=0, scale=FILTER_SCALE)
def _filtered_rows(positions, offsets, j, radius, chunked, relative):
    """The pairs of rows (``offsets``, ``j``) within radius, as (i, j) in their order, and,
    with ``relative``, their relative vectors ``positions[j] - positions[i]`` (P, 3), the
    bits of :func:`relative_vectors` (z: ``z_j - z_i`` is exactly +0.0 when all agents share
    it); without, an empty (0, 3) array in their place.

    Alone (one core), one branch-free pass (:func:`_filter_rows`, mode 1) into arrays as long
    as the rows, the answer their start (only its pages are touched). With ``chunked`` (the caller's
    :func:`~shoal.jit.parallel_for` of the number of agents, not pairs: tens of thousands of
    pairs take tens of microseconds, less than waking the threads), in 64 chunks of rows on
    all cores, twice: the first pass counts each chunk's pairs, the second writes them (mode
    2) where the counts place them, into arrays of the answer's length (so a step of a large swarm
    holds no arrays as long as the wider rows, nor a second copy of the answer).
    """
    r2 = radius * radius
    n = offsets.shape[0] - 1
    flat = _flat(positions)
    if not chunked:
        p = j.shape[0]
        oi = np.empty(p, dtype=np.int32)
        oj = np.empty(p, dtype=np.int32)
        orel = np.empty((p if relative else 0, 3))
        w = _filter_rows(positions, offsets, j, r2, flat, 0, n, 0, oi, oj, orel, 1)
        return oi[:w], oj[:w], orel[: w if relative else 0]
    chunks = 64
    size = (n + chunks - 1) // chunks
    count = np.zeros(chunks + 1, dtype=np.int64)
    none_i = np.empty(0, dtype=np.int32)
    none_rel = np.empty((0, 3))
    for c in prange(chunks):
        a0, a1 = min(n, c * size), min(n, (c + 1) * size)
        count[c + 1] = _filter_rows(
            positions, offsets, j, r2, flat, a0, a1, 0, none_i, none_i, none_rel, 0
        )
    for c in range(chunks):
        count[c + 1] += count[c]
    ri = np.empty(count[chunks], dtype=np.int32)
    rj = np.empty(count[chunks], dtype=np.int32)
    rrel = np.empty((count[chunks] if relative else 0, 3))
    for c in prange(chunks):
        a0, a1 = min(n, c * size), min(n, (c + 1) * size)
        _filter_rows(positions, offsets, j, r2, flat, a0, a1, count[c], ri, rj, rrel, 2)
    return ri, rj, rrel


@jit(parallel=True, size_arg=1)
def relative_vectors(pos_a, a, pos_b, b):
    """``pos_b[b] - pos_a[a]`` row by row, (P, 3) m: the relative position of each pair."""
    out = np.empty((a.size, 3))
    for k in prange(a.size):
        for c in range(3):
            out[k, c] = pos_b[b[k], c] - pos_a[a[k], c]
    return out


@jit(parallel=True, size_arg=1)
def _distances(positions, i, j):
    p = i.shape[0]
    out = np.empty(p)
    for k in prange(p):
        a, b = i[k], j[k]
        dx = positions[b, 0] - positions[a, 0]
        dy = positions[b, 1] - positions[a, 1]
        dz = positions[b, 2] - positions[a, 2]
        out[k] = np.sqrt(dx * dx + dy * dy + dz * dz)
    return out


@jit
def _nearest_listed(positions, rows, lo, hi, j):
    """For each listed agent, the distance to the nearest of its listed pairs (inf if none)."""
    out = np.full(rows.size, np.inf)
    for x in range(rows.size):
        i = rows[x]
        for k in range(lo[x], hi[x]):
            b = j[k]
            dx = positions[b, 0] - positions[i, 0]
            dy = positions[b, 1] - positions[i, 1]
            dz = positions[b, 2] - positions[i, 2]
            out[x] = min(out[x], np.sqrt(dx * dx + dy * dy + dz * dz))
    return out


@jit
def _nearest_on_grid(positions, rows, cell, slack, ix, start, order, sorted_pos, shape):
    """Distance from each listed agent to its nearest other agent, searching outward.

    The grid may be from earlier positions that no agent has left by more than slack / 2:
    cells come from the grid, distances from ``positions``, and the search stops once the
    best distance cannot be beaten from outside the searched block (r cells, less slack).
    """
    out = np.full(rows.size, np.inf)
    for x in range(rows.size):
        i = rows[x]
        px, py, pz = positions[i, 0], positions[i, 1], positions[i, 2]
        best = np.inf
        r = 1
        while True:
            for a in range(max(ix[i, 0] - r, 0), min(ix[i, 0] + r + 1, shape[0])):
                for b in range(max(ix[i, 1] - r, 0), min(ix[i, 1] + r + 1, shape[1])):
                    base = (a * shape[1] + b) * shape[2]
                    z0 = max(ix[i, 2] - r, 0)
                    z1 = min(ix[i, 2] + r + 1, shape[2])
                    for k in range(start[base + z0], start[base + z1]):
                        if order[k] == i:
                            continue
                        q = order[k]
                        dx = positions[q, 0] - px
                        dy = positions[q, 1] - py
                        dz = positions[q, 2] - pz
                        best = min(best, np.sqrt(dx * dx + dy * dy + dz * dz))
            # anything outside the searched block is farther than r cells
            covers = (
                ix[i, 0] - r <= 0 and ix[i, 0] + r >= shape[0] - 1
                and ix[i, 1] - r <= 0 and ix[i, 1] + r >= shape[1] - 1
                and ix[i, 2] - r <= 0 and ix[i, 2] + r >= shape[2] - 1
            )  # fmt: skip
            if best <= r * cell - slack or covers:
                break
            r += 1
        out[x] = best
    return out


def pair_distances(
    positions: NDArray[np.float64], i: NDArray[np.intp], j: NDArray[np.intp]
) -> NDArray[np.float64]:
    """``||p_j - p_i||`` (m) for each pair, shape (P,)."""
    return _distances(np.ascontiguousarray(positions, dtype=np.float64), i, j)


@jit
def _bounds(positions):
    """Lowest and highest coordinates along each axis, and whether all are finite."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    finite = True
    for k in range(positions.shape[0]):
        for ax in range(3):
            v = positions[k, ax]
            finite &= np.isfinite(v)
            lo[ax] = min(lo[ax], v)
            hi[ax] = max(hi[ax], v)
    return lo, hi, finite


@jit
def _same(a, b):
    """Whether two arrays of one shape hold the same values (``==``, so NaN never does).

    Compared 512 values at a time without a branch, which the compiler vectorises; stops
    after the first block with a difference.
    """
    x, y = a.ravel(), b.ravel()
    n = x.size
    s = 0
    while s < n:
        m = min(512, n - s)
        xs, ys = x[s : s + m], y[s : s + m]
        differ = 0
        for k in range(m):
            differ |= np.int64(xs[k] != ys[k])
        if differ != 0:
            return False
        s += m
    return True


@jit
def _max_shift(a, b):
    """Largest distance (m) a row moved between two position arrays."""
    worst = 0.0
    for k in range(a.shape[0]):
        dx, dy, dz = a[k, 0] - b[k, 0], a[k, 1] - b[k, 1], a[k, 2] - b[k, 2]
        worst = max(worst, dx * dx + dy * dy + dz * dz)
    return np.sqrt(worst)


class CellListSearch(NeighborSearch):
    """Uniform-grid cell list (the default; see the module docstring), with a one-entry cache.

    ``skin`` (m) makes it a Verlet list: the grid search runs at ``radius + skin`` and its
    pairs are kept; while no agent has moved ``skin / 2`` since, a query filters those pairs
    with the same exact test instead of searching again (agents move at most a few tenths of
    a metre per control step). The answer is the same pairs in the same order either way.
    The skin only trades searches against filter work: in open-flock at N = 1,000 (0.2 m per
    step at most) 3 m beat 1, 1.5, 2 and 2.5 m; 4 m was within a few per cent of it.

    Its pairs are int32 (8 B a pair where ``np.intp`` took 16): it refuses more than
    :data:`MAX_AGENTS` agents with a ``ValueError``.
    """

    def __init__(self, skin: float = 3.0) -> None:
        self.skin = float(skin)
        self._fallback = KDTreeSearch()
        self._cached_pos: NDArray[np.float64] | None = None
        self._cached_radius = -1.0
        # the last answer: its pairs (i, j), or, of more than ROWS_PAIRS pairs once a repeated
        # query has had them, its rows: offsets (N + 1) and the sorted j, 32-bit (12 B a pair,
        # not 16)
        self._cached: tuple[NDArray, NDArray] = _empty()
        self._cached_as_rows = False
        # the last grid search: positions, radius asked, and its pairs at radius + skin as
        # rows: offsets (N + 1) into the sorted j
        self._verlet: tuple[NDArray[np.float64], float, NDArray, NDArray] | None = None
        self._grid: tuple | None = None  # the grid of the last grid search...
        self._grid_pos: NDArray[np.float64] | None = None  # ...its positions
        self._grid_cell = 0.0  # ...and its cell size, m
        self._loaded = False  # whether the outward search's kernel has been loaded

    def pairs(self, positions: NDArray[np.float64], radius: float) -> Pairs:
        i, j, _ = self._answer(positions, radius, relative=False)
        return i, j

    def pairs_relative(
        self, positions: NDArray[np.float64], radius: float
    ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
        """:meth:`pairs` and the relative vectors; those of a fresh filter come from it (the
        same subtraction, done once)."""
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        i, j, rel = self._answer(pos, radius)
        if rel is None:
            rel = relative_vectors(pos, i, pos, j)
        return i, j, rel

    def _answer(
        self, positions: NDArray[np.float64], radius: float, relative: bool = True
    ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64] | None]:
        """The pairs, and, with ``relative``, their relative vectors where a fresh filter
        made them (else None; without ``relative`` the filter makes none).

        The last answer's pairs are kept (for the same positions and the same or a smaller
        radius), a large one as rows from its first repeated query on (:data:`ROWS_PAIRS`),
        not its relative vectors: those go to the caller, the only one to hold them (a large
        swarm's are the largest of the answer's arrays); a repeated query computes them anew,
        the same bits. The last answer is let go before a new one is made, so the two are
        never held at once."""
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        if len(pos) > MAX_AGENTS:
            raise ValueError(
                f"CellListSearch: {len(pos)} agents, more than {MAX_AGENTS} (its pairs are int32)"
            )
        radius = float(radius)
        cached = self._cached_pos
        if (
            cached is not None
            and radius <= self._cached_radius
            and cached.shape == pos.shape
            and _same(cached, pos)
        ):
            if not self._cached_as_rows:
                i, j = self._cached
                if len(i) > ROWS_PAIRS:  # a large answer's first repeated query: kept as rows
                    self._cached = (row_starts(i, len(pos)), np.asarray(j, dtype=np.int32))
                    self._cached_as_rows = True
                if radius == self._cached_radius:
                    return i, j, None  # the answer itself, handed out again
                if not self._cached_as_rows:
                    return (*filter_pairs(pos, i, j, radius), None)
            offsets, rows = self._cached
            if radius == self._cached_radius:
                return _owners(offsets), rows.copy(), None
            chunked = parallel_for(len(pos), FILTER_SCALE)
            return (*_filtered_rows(pos, offsets, rows, radius, chunked, False)[:2], None)
        self._cached_pos, self._cached, self._cached_as_rows = None, _empty(), False
        i, j, rel = self._fresh(pos, radius, relative)
        self._cached_pos = pos.copy()
        self._cached_radius = radius
        self._cached = (i, j)
        return i, j, rel

    def __setstate__(self, state: dict) -> None:
        state.setdefault("_cached_as_rows", False)  # an older checkpoint's: its pairs
        self.__dict__.update(state)

    def nearest_distance(
        self, positions: NDArray[np.float64], rows: NDArray[np.intp]
    ) -> NDArray[np.float64]:
        """Distance (m) from each agent in ``rows`` to its nearest other agent (inf if alone).

        For agents with no neighbour within the searched radius (metrics' nearest-neighbour
        distance): a search outward over the grid of the last query, no k-d tree of everyone.
        """
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        rows = np.asarray(rows, dtype=np.int64)
        if len(pos) < 2 or rows.size == 0:
            return np.full(rows.size, np.inf)
        v = self._verlet
        if (
            v is not None
            and v[0].shape == pos.shape
            and np.isfinite(shift := _max_shift(pos, v[0]))
        ):
            # every agent now within reach of a listed one was within the wide radius then
            reach = 0.999 * (v[1] + self.skin - 2.0 * shift)
            best = _nearest_listed(pos, rows, v[2][rows], v[2][rows + 1], v[3])
            far = best > reach
            if far.any():
                best[far] = self._grid_nearest(pos, rows[far], (v[0], shift))
            return best
        return self._grid_nearest(pos, rows)

    def _grid_nearest(
        self,
        pos: NDArray[np.float64],
        rows: NDArray[np.int64],
        known: tuple[NDArray[np.float64], float] | None = None,
    ) -> NDArray[np.float64]:
        """``known``: positions and ``pos``'s shift from them, if already measured."""
        radius = self._grid_cell if self._grid_cell > 0 else max(self._cached_radius, 1.0)
        g = self._grid_pos
        if self._grid is not None and g is not None and g.shape == pos.shape:
            shift = known[1] if known is not None and known[0] is g else _max_shift(pos, g)
            slack = 2.0 * shift
            if np.isfinite(slack) and slack < radius:
                return _nearest_on_grid(pos, rows, radius, 1.001 * slack, *self._grid)
        extent = pos.max(axis=0) - pos.min(axis=0)
        if np.prod(np.floor(extent / radius) + 1) > _MAX_CELLS_PER_AGENT * len(pos) + 1024:
            from scipy.spatial import cKDTree

            far, _ = cKDTree(pos).query(pos[rows], k=2)
            return far[:, 1]
        grid = _grid(pos, radius)[:5]
        self._grid, self._grid_pos, self._grid_cell = grid, pos.copy(), radius
        return _nearest_on_grid(pos, rows, radius, 0.0, *grid)

    def _fresh(self, pos: NDArray[np.float64], radius: float, relative: bool) -> tuple:
        """(i, j, relative vectors or None) of a query the cache cannot answer (None also
        without ``relative``: the filter makes them only where asked)."""
        v = self._verlet
        if (
            self.skin > 0
            and v is not None
            and v[0].shape == pos.shape
            and radius <= v[1]
            and np.isfinite(shift := _max_shift(pos, v[0]))
            and 2.0 * shift < 0.999 * self.skin
        ):
            return self._filter(pos, v[2], v[3], radius, relative)
        if self.skin <= 0:
            offsets, j = self._search(pos, radius)
            return _owners(offsets), j, None
        before = self._grid_pos
        offsets, wide_j = self._search(pos, radius + self.skin)
        # the grid's copy of the positions if this search made one (they are never written)
        kept = self._grid_pos if self._grid_pos is not before else pos.copy()
        self._verlet = (kept, radius, offsets, wide_j)
        return self._filter(pos, offsets, wide_j, radius, relative)

    @staticmethod
    def _filter(pos, offsets, rows, radius, relative):  # type: ignore[no-untyped-def]
        """The Verlet list's rows filtered at ``radius``: (i, j, relative vectors or None)."""
        chunked = parallel_for(len(pos), FILTER_SCALE)
        i, j, rel = _filtered_rows(pos, offsets, rows, radius, chunked, relative)
        return i, j, rel if relative else None

    def _search(self, pos: NDArray[np.float64], radius: float) -> tuple[NDArray, NDArray]:
        """Pairs within ``radius`` as rows: ``offsets`` (N + 1) and the sorted ``j`` (int32:
        the Verlet list it keeps is half as large as with 64-bit indices)."""
        n = len(pos)
        if n < 2 or radius <= 0:
            return np.zeros(n + 1, dtype=np.int64), np.zeros(0, dtype=np.int32)
        low, high, finite = _bounds(pos)
        cells = math.inf
        if finite:
            cells = 1.0
            for ax in range(3):
                cells *= math.floor((high[ax] - low[ax]) / radius) + 1
        if cells > _MAX_CELLS_PER_AGENT * n + 1024:
            i, j = self._fallback.pairs(pos, radius)
            return row_starts(i, n), j.astype(np.int32)
        *grid, lo = _grid(pos, radius)
        self._grid, self._grid_pos, self._grid_cell = tuple(grid), pos.copy(), radius
        if not self._loaded:  # load nearest_distance's kernel now, not at its first use
            none = np.zeros(0, dtype=np.int64)
            _nearest_on_grid(pos, none, radius, 0.0, *self._grid)
            # and, where cached, the kernels of later queries: the Verlet filter's shift,
            # nearest_distance's listed pairs, a repeated query's relative vectors
            load_cached(_max_shift, pos, pos)
            load_cached(_nearest_listed, pos, none, none, none, np.zeros(0, dtype=np.int32))
            # (its parallel variant where the pairs of n agents can reach the parallel size)
            n = len(pos)
            for v in ("serial", "parallel") if parallel_for(n * (n - 1)) else ("serial",):
                load_cached(getattr(relative_vectors, v), pos, none, pos, none)
            self._loaded = True
        # bounds of cells and spheres are widened by this much against rounding
        margin = 1e-9 * (radius + max(abs(float(v)) for v in (*low, *high)))
        return _cell_pairs(pos, radius, margin, lo, radius, *grid)


@jit
def _cross_brute_relative(a, b, radius):
    """The pairs (i, r) with ``||b_r - a_i|| <= radius`` in (i, r) order, every agent against
    every target, and their relative vectors ``b[r] - a[i]`` (P, 3), the bits of
    :func:`relative_vectors` (the same subtractions, made once)."""
    r2 = radius * radius
    n, m = a.shape[0], b.shape[0]
    cnt = 0
    for k in range(n):
        for r in range(m):
            dx = b[r, 0] - a[k, 0]
            dy = b[r, 1] - a[k, 1]
            dz = b[r, 2] - a[k, 2]
            cnt += dx * dx + dy * dy + dz * dz <= r2
    oi = np.empty(cnt, dtype=np.intp)
    orr = np.empty(cnt, dtype=np.intp)
    rel = np.empty((cnt, 3))
    w = 0
    for k in range(n):
        for r in range(m):
            dx = b[r, 0] - a[k, 0]
            dy = b[r, 1] - a[k, 1]
            dz = b[r, 2] - a[k, 2]
            if dx * dx + dy * dy + dz * dz <= r2:
                oi[w], orr[w] = k, r
                rel[w, 0], rel[w, 1], rel[w, 2] = dx, dy, dz
                w += 1
    return oi, orr, rel


def cross_pairs_relative(
    a: NDArray[np.float64], b: NDArray[np.float64], radius: float
) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
    """:func:`cross_pairs` and the relative vectors ``b[r] - a[i]`` (P, 3) m of its pairs
    (``a`` and ``b`` C-contiguous float64 (N, 3) and (M, 3)); for M <= 64 in one compiled
    pass."""
    if len(a) and 0 < len(b) <= 64:
        return _cross_brute_relative(a, b, float(radius))
    i, r = cross_pairs(a, b, radius)
    return i, r, relative_vectors(a, i, b, r)


def cross_pairs(a: NDArray[np.float64], b: NDArray[np.float64], radius: float) -> Pairs:
    """Pairs (i, r) with ``||b_r - a_i|| <= radius`` between two sets, sorted by (i, r).

    Used for agent-interferer detection. M = len(b) is small, so each agent is compared with
    every interferer (O(N M), compiled); for M > 64 a k-d tree over ``b`` is used instead.
    """
    if len(a) == 0 or len(b) == 0:
        return _empty()
    if len(b) <= 64:
        i, r, _ = _cross_brute_relative(
            np.ascontiguousarray(a, dtype=np.float64),
            np.ascontiguousarray(b, dtype=np.float64),
            float(radius),
        )
        return i, r
    from scipy.spatial import cKDTree

    tree = cKDTree(b)
    hits = tree.query_ball_point(a, radius)
    counts = np.fromiter((len(h) for h in hits), dtype=np.intp, count=len(a))
    i = np.repeat(np.arange(len(a), dtype=np.intp), counts)
    r = np.fromiter((x for h in hits for x in sorted(h)), dtype=np.intp, count=int(counts.sum()))
    return i, r
