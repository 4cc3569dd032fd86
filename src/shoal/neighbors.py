"""Neighbour search: which agents are within a radius of which, without O(N^2) work.

The simulator asks one question many times per control step (localisation range, radio range,
metrics): *all ordered pairs (i, j), i != j, with ||p_j - p_i|| <= radius*. This module
answers it, swappable like jax-md's ``partition``:

* :class:`CellListSearch` (the default): a uniform grid of cells one radius wide, agents
  counting-sorted by cell, each agent compared with the agents of its 3 x 3 x 3 block of cells;
  compiled (numba), both cores, output written straight in (i, j) order. O(N + P) for N agents
  and P pairs. With a skin (default 2 m) it is a Verlet list: it searches that much wider
  and, until some agent has moved half the skin, answers by filtering the wider list with the
  same exact test (same pairs, same order). It also keeps the last answer: asked again for
  the same positions (compared by value) and the same or a smaller radius, it returns or
  filters that answer instead of searching again, so sensing, radio and metrics share one
  search per control step.
* :class:`KDTreeSearch`: scipy's cKDTree (O(N log N) build, output-sensitive query), also the
  cell list's fallback when the agents are so spread out that the grid would have far more
  cells than agents.
* :class:`BruteForceSearch`: the O(N^2) reference the tests compare them with.

Measured on the 2-core benchmark machine (``docs/performance.md``, ``benchmarks/neighbors.py``):
at N = 100,000 the cell list's search takes about 37 ms where cKDTree plus the sort into (i, j)
order takes 136 ms (about 5 neighbours each) to 247 ms (about 20).

A pair is in when ``dx*dx + dy*dy + dz*dz <= radius*radius`` (cell list) or when cKDTree says
``distance <= radius``: the two may disagree on a pair within rounding of the radius, nothing
else. Pairs come back sorted by ``i`` then ``j`` so that everything built on them is
deterministic.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from shoal._jit import jit, prange

__all__ = [
    "BruteForceSearch",
    "CellListSearch",
    "KDTreeSearch",
    "NeighborSearch",
    "cross_pairs",
    "pair_distances",
]

Pairs = tuple[NDArray[np.intp], NDArray[np.intp]]

#: The cell list falls back to the k-d tree when its grid would need more cells than this
#: many per agent (a swarm scattered over a large volume).
_MAX_CELLS_PER_AGENT = 8


class NeighborSearch(ABC):
    """Interface: ordered pairs within ``radius`` (m) among ``positions`` (N, 3)."""

    @abstractmethod
    def pairs(self, positions: NDArray[np.float64], radius: float) -> Pairs: ...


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
    """Cell of each agent, agents counting-sorted by cell, and the grid's shape."""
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
    return ix, start, order, sorted_pos, shape


@jit(inline="always")
def _scan(i, positions, r2, ix, start, order, sorted_pos, shape, out, w):
    """Neighbours of agent ``i``: count them, and write them to ``out[w:]`` if ``w >= 0``."""
    px, py, pz = positions[i, 0], positions[i, 1], positions[i, 2]
    c = 0
    z0 = max(ix[i, 2] - 1, 0)
    z1 = min(ix[i, 2] + 2, shape[2])
    b0 = max(ix[i, 1] - 1, 0)
    b1 = min(ix[i, 1] + 2, shape[1])
    flat = shape[2] == 1  # one layer: the three cells along y are one run of the sort
    for a in range(max(ix[i, 0] - 1, 0), min(ix[i, 0] + 2, shape[0])):
        for b in range(b0, b0 + 1 if flat else b1):
            base = (a * shape[1] + b) * shape[2]
            k0 = start[base + z0]
            k1 = start[a * shape[1] + b1] if flat else start[base + z1]
            for k in range(k0, k1):
                dx = sorted_pos[k, 0] - px
                dy = sorted_pos[k, 1] - py
                dz = sorted_pos[k, 2] - pz
                if dx * dx + dy * dy + dz * dz <= r2:
                    j = order[k]
                    if j != i:
                        if w >= 0:
                            out[w + c] = j
                        c += 1
    return c


@jit(parallel=True, size_arg=0)
def _cell_pairs(positions, radius, ix, start, order, sorted_pos, shape):
    n = positions.shape[0]
    r2 = radius * radius
    counts = np.zeros(n + 1, dtype=np.int64)
    dummy = np.empty(0, dtype=np.intp)
    for i in prange(n):
        counts[i + 1] = _scan(i, positions, r2, ix, start, order, sorted_pos, shape, dummy, -1)
    for k in range(n):
        counts[k + 1] += counts[k]
    out = np.empty(counts[n], dtype=np.intp)
    owner = np.empty(counts[n], dtype=np.intp)
    for i in prange(n):
        w = counts[i]
        c = _scan(i, positions, r2, ix, start, order, sorted_pos, shape, out, w)
        # insertion sort of the row: cells are visited in grid order, not index order
        for p in range(w + 1, w + c):
            v = out[p]
            q = p - 1
            while q >= w and out[q] > v:
                out[q + 1] = out[q]
                q -= 1
            out[q + 1] = v
        for p in range(w, w + c):
            owner[p] = i
    return owner, out


@jit(parallel=True, size_arg=1)
def _filtered(positions, i, j, radius):
    """The pairs of (i, j) within radius, in their order (a filter in chunks on all cores)."""
    r2 = radius * radius
    p = i.shape[0]
    chunks = 64
    size = (p + chunks - 1) // chunks
    keep = np.empty(p, dtype=np.bool_)
    count = np.zeros(chunks + 1, dtype=np.int64)
    for c in prange(chunks):
        m = 0
        for k in range(c * size, min(p, (c + 1) * size)):
            a, b = i[k], j[k]
            dx = positions[b, 0] - positions[a, 0]
            dy = positions[b, 1] - positions[a, 1]
            dz = positions[b, 2] - positions[a, 2]
            ok = dx * dx + dy * dy + dz * dz <= r2
            keep[k] = ok
            m += ok
        count[c + 1] = m
    for c in range(chunks):
        count[c + 1] += count[c]
    oi = np.empty(count[chunks], dtype=i.dtype)
    oj = np.empty(count[chunks], dtype=j.dtype)
    for c in prange(chunks):
        w = count[c]
        for k in range(c * size, min(p, (c + 1) * size)):
            if keep[k]:
                oi[w] = i[k]
                oj[w] = j[k]
                w += 1
    return oi, oj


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
def _same(a, b):
    """Whether two arrays of one shape hold the same values (stops at the first difference)."""
    x, y = a.ravel(), b.ravel()
    for k in range(x.size):
        if x[k] != y[k]:
            return False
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
    """

    def __init__(self, skin: float = 2.0) -> None:
        self.skin = float(skin)
        self._fallback = KDTreeSearch()
        self._cached_pos: NDArray[np.float64] | None = None
        self._cached_radius = -1.0
        self._cached: Pairs = _empty()
        # the last grid search: positions, radius asked, pairs at radius + skin
        self._verlet: tuple[NDArray[np.float64], float, NDArray, NDArray] | None = None
        self._grid: tuple | None = None  # the grid of the last grid search...
        self._grid_pos: NDArray[np.float64] | None = None  # ...its positions
        self._grid_cell = 0.0  # ...and its cell size, m

    def pairs(self, positions: NDArray[np.float64], radius: float) -> Pairs:
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        radius = float(radius)
        cached = self._cached_pos
        if (
            cached is not None
            and radius <= self._cached_radius
            and cached.shape == pos.shape
            and _same(cached, pos)
        ):
            i, j = self._cached
            if radius == self._cached_radius:
                return i, j
            return _filtered(pos, i, j, radius)
        result = self._fresh(pos, radius)
        self._cached_pos = pos.copy()
        self._cached_radius = radius
        self._cached = result
        return result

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
            lo = np.searchsorted(v[2], rows)
            hi = np.searchsorted(v[2], rows, side="right")
            best = _nearest_listed(pos, rows, lo, hi, v[3])
            far = best > reach
            if far.any():
                best[far] = self._grid_nearest(pos, rows[far])
            return best
        return self._grid_nearest(pos, rows)

    def _grid_nearest(
        self, pos: NDArray[np.float64], rows: NDArray[np.int64]
    ) -> NDArray[np.float64]:
        radius = self._grid_cell if self._grid_cell > 0 else max(self._cached_radius, 1.0)
        g = self._grid_pos
        if self._grid is not None and g is not None and g.shape == pos.shape:
            slack = 2.0 * _max_shift(pos, g)
            if np.isfinite(slack) and slack < radius:
                return _nearest_on_grid(pos, rows, radius, 1.001 * slack, *self._grid)
        extent = pos.max(axis=0) - pos.min(axis=0)
        if np.prod(np.floor(extent / radius) + 1) > _MAX_CELLS_PER_AGENT * len(pos) + 1024:
            far, _ = cKDTree(pos).query(pos[rows], k=2)
            return far[:, 1]
        grid = _grid(pos, radius)
        self._grid, self._grid_pos, self._grid_cell = grid, pos.copy(), radius
        return _nearest_on_grid(pos, rows, radius, 0.0, *grid)

    def _fresh(self, pos: NDArray[np.float64], radius: float) -> Pairs:
        v = self._verlet
        if (
            self.skin > 0
            and v is not None
            and v[0].shape == pos.shape
            and radius <= v[1]
            and np.isfinite(shift := _max_shift(pos, v[0]))
            and 2.0 * shift < 0.999 * self.skin
        ):
            return _filtered(pos, v[2], v[3], radius)
        if self.skin <= 0:
            return self._search(pos, radius)
        wide_i, wide_j = self._search(pos, radius + self.skin)
        self._verlet = (pos.copy(), radius, wide_i, wide_j)
        return _filtered(pos, wide_i, wide_j, radius)

    def _search(self, pos: NDArray[np.float64], radius: float) -> Pairs:
        n = len(pos)
        if n < 2 or radius <= 0:
            return _empty()
        if not np.all(np.isfinite(pos)):
            return self._fallback.pairs(pos, radius)
        extent = pos.max(axis=0) - pos.min(axis=0)
        cells = np.prod(np.floor(extent / radius) + 1)
        if cells > _MAX_CELLS_PER_AGENT * n + 1024:
            return self._fallback.pairs(pos, radius)
        self._grid = _grid(pos, radius)
        self._grid_pos, self._grid_cell = pos.copy(), radius
        return _cell_pairs(pos, radius, *self._grid)


@jit
def _cross_brute(a, b, radius):
    r2 = radius * radius
    n, m = a.shape[0], b.shape[0]
    cnt = 0
    for k in range(n):
        for r in range(m):
            dx = b[r, 0] - a[k, 0]
            dy = b[r, 1] - a[k, 1]
            dz = b[r, 2] - a[k, 2]
            if dx * dx + dy * dy + dz * dz <= r2:
                cnt += 1
    oi = np.empty(cnt, dtype=np.intp)
    orr = np.empty(cnt, dtype=np.intp)
    w = 0
    for k in range(n):
        for r in range(m):
            dx = b[r, 0] - a[k, 0]
            dy = b[r, 1] - a[k, 1]
            dz = b[r, 2] - a[k, 2]
            if dx * dx + dy * dy + dz * dz <= r2:
                oi[w] = k
                orr[w] = r
                w += 1
    return oi, orr


def cross_pairs(a: NDArray[np.float64], b: NDArray[np.float64], radius: float) -> Pairs:
    """Pairs (i, r) with ``||b_r - a_i|| <= radius`` between two sets, sorted by (i, r).

    Used for agent-interferer detection. M = len(b) is small, so each agent is compared with
    every interferer (O(N M), compiled); for M > 64 a k-d tree over ``b`` is used instead.
    """
    if len(a) == 0 or len(b) == 0:
        return _empty()
    if len(b) <= 64:
        return _cross_brute(
            np.ascontiguousarray(a, dtype=np.float64),
            np.ascontiguousarray(b, dtype=np.float64),
            float(radius),
        )
    tree = cKDTree(b)
    hits = tree.query_ball_point(a, radius)
    counts = np.fromiter((len(h) for h in hits), dtype=np.intp, count=len(a))
    i = np.repeat(np.arange(len(a), dtype=np.intp), counts)
    r = np.fromiter((x for h in hits for x in sorted(h)), dtype=np.intp, count=int(counts.sum()))
    return i, r
