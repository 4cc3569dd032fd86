"""Neighbour search: which agents are within a radius of which, without O(N^2) work.

The simulator asks one question many times per control step (localisation range, radio range,
detection range): *all ordered pairs (i, j), i != j, with ||p_j - p_i|| <= radius*. This module
answers it, swappable like jax-md's ``partition``: :class:`KDTreeSearch` (scipy's cKDTree,
O(N log N) build, output-sensitive query) is the default; :class:`BruteForceSearch` is the
O(N^2) reference the tests compare it with.

Pairs come back sorted by ``i`` then ``j`` so that everything built on them is deterministic.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

__all__ = ["BruteForceSearch", "KDTreeSearch", "NeighborSearch", "cross_pairs"]

Pairs = tuple[NDArray[np.intp], NDArray[np.intp]]


class NeighborSearch(ABC):
    """Interface: ordered pairs within ``radius`` (m) among ``positions`` (N, 3)."""

    @abstractmethod
    def pairs(self, positions: NDArray[np.float64], radius: float) -> Pairs: ...


def _ordered(i: NDArray[np.intp], j: NDArray[np.intp]) -> Pairs:
    a = np.concatenate([i, j])
    b = np.concatenate([j, i])
    order = np.lexsort((b, a))
    return a[order].astype(np.intp), b[order].astype(np.intp)


class KDTreeSearch(NeighborSearch):
    """cKDTree-based search (the default)."""

    def pairs(self, positions: NDArray[np.float64], radius: float) -> Pairs:
        if len(positions) < 2:
            empty = np.zeros(0, dtype=np.intp)
            return empty, empty
        tree = cKDTree(positions)
        found = tree.query_pairs(radius, output_type="ndarray")
        return _ordered(found[:, 0], found[:, 1])


class BruteForceSearch(NeighborSearch):
    """All-pairs reference implementation, O(N^2): for tests and tiny swarms."""

    def pairs(self, positions: NDArray[np.float64], radius: float) -> Pairs:
        d = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=2)
        i, j = np.nonzero((d <= radius) & ~np.eye(len(positions), dtype=bool))
        return i.astype(np.intp), j.astype(np.intp)


def cross_pairs(a: NDArray[np.float64], b: NDArray[np.float64], radius: float) -> Pairs:
    """Pairs (i, r) with ``||b_r - a_i|| <= radius`` between two sets, sorted by (i, r).

    Used for agent-interferer detection (M is small, so the tree is built over ``b``).
    """
    if len(a) == 0 or len(b) == 0:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty
    tree = cKDTree(b)
    hits = tree.query_ball_point(a, radius)
    counts = np.fromiter((len(h) for h in hits), dtype=np.intp, count=len(a))
    i = np.repeat(np.arange(len(a), dtype=np.intp), counts)
    r = np.fromiter((x for h in hits for x in sorted(h)), dtype=np.intp, count=int(counts.sum()))
    return i, r
