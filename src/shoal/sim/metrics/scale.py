"""``scale``: what a user wants to know of a large swarm's run, in O(N log N) per step.

Turned on with ``record.metrics: [scale]``. Computed from the world's true positions (the
step record), never seen by the onboard controller. Each step builds one
:class:`scipy.spatial.cKDTree` of the agents and asks it for the pairs closer than the
safety distance, each agent's nearest other agent and the pairs closer than the group radius
(``MetricsConfig.group_radius``, the neighbourhood range r_B, as the built-in ``groups``).

"Closer than r" is strict, as in :mod:`shoal.sim.metrics.core`.

Per-step series
---------------
near_pairs : int
    Agent pairs closer than the safety distance l (:attr:`Scale.safety_distance`, 1 m, the
    paper's l) at this step.
near_onsets : int
    Of those, the pairs that were not closer than l at the previous update (every pair at the
    first update): a "contact at l" counts once each time a pair comes inside l.
main_group : int
    Size of the largest group (connected component of the graph linking agents closer than
    the group radius).
separated : int
    Agents outside the largest group: ``N - main_group``.

Summary
-------
near_contacts : int
    Sum of ``near_onsets``: contacts at the safety distance l (the built-in ``collisions``
    counts the same at the body diameter).
max_near_pairs : int
    Most pairs closer than l at one step.
closest_p01, closest_p05, closest_p50, closest_min : float or None, m
    Percentiles (1 %, 5 %, median) and minimum over agents of each agent's closest approach to
    any other agent over the run (the per-agent table is :attr:`Scale.closest_agent`).
interferer_p01, interferer_p50, interferer_min : float or None, m
    The same over each agent's closest approach to any interferer (None without interferers;
    per agent: :attr:`Scale.closest_interferer`).
separated_final, separated_max : int or None
    ``separated`` at the last update, and its maximum.
t_chase_end : float or None, s
    Start of the last stretch of updates, running to the end of the run, in which every
    interferer is at rest (speed below 0.01 m/s): a chase with ``stop_time`` brakes to rest and
    holds. None: no interferer, or one still moving at the end.
t_regrouped : float or None, s
    First update from which ``separated`` stays 0 to the end (None: not one group at the end).
regroup_time : float or None, s
    ``t_regrouped - t_chase_end``, 0 if the swarm was already one group when the chase ended;
    None when either is undefined.
captures : int
    Agent-interferer pairs that came closer than ``MetricsConfig.capture_radius`` (onsets; the
    built-in ``captures``, repeated here so that one metric answers the questions of a study).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from shoal.sim.metrics.base import Metric

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

    from shoal.sim.metrics.base import StepRecord
    from shoal.sim.metrics.core import MetricsConfig

__all__ = ["Scale", "largest_group", "near_pairs"]

_STRICT = 1.0 - 1e-12
#: Interferer speed below which it counts as at rest, m/s.
REST_SPEED = 0.01


def near_pairs(tree: cKDTree, radius: float) -> NDArray[np.int64]:
    """Keys ``i * N + j`` (i < j), sorted, of the pairs closer than ``radius`` (m)."""
    pairs = tree.query_pairs(radius * _STRICT, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros(0, dtype=np.int64)
    i, j = np.minimum(pairs[:, 0], pairs[:, 1]), np.maximum(pairs[:, 0], pairs[:, 1])
    return np.sort(i.astype(np.int64) * tree.n + j)


def largest_group(tree: cKDTree, radius: float) -> int:
    """Size of the largest connected component of the graph of pairs closer than ``radius``."""
    n = tree.n
    if n == 0:
        return 0
    pairs = tree.query_pairs(radius * _STRICT, output_type="ndarray")
    if len(pairs) == 0:
        return 1
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return int(np.bincount(labels).max())


class Scale(Metric):
    """Contacts at l, closest approach per agent, agents away from the main group, regroup
    time, captures (see the module docstring)."""

    name: ClassVar[str] = "scale"
    series: ClassVar[dict[str, Any]] = {
        "near_pairs": np.int64,
        "near_onsets": np.int64,
        "main_group": np.int64,
        "separated": np.int64,
    }
    #: The safety distance l of the contact count, m (the paper's l = 1 m).
    safety_distance: ClassVar[float] = 1.0

    def __init__(self, n_agents: int, config: MetricsConfig) -> None:
        super().__init__(n_agents, config)
        #: Each agent's closest approach to another agent so far, (N,) m.
        self.closest_agent = np.full(n_agents, np.inf)
        #: Each agent's closest approach to an interferer so far, (N,) m.
        self.closest_interferer = np.full(n_agents, np.inf)
        self._near = np.zeros(0, dtype=np.int64)
        self._captured = np.zeros(0, dtype=np.int64)
        self._captures = 0
        self._moving_time: float | None = None  # last update with an interferer moving
        self._has_interferer = False
        self._times: list[float] = []

    def update(self, record: StepRecord) -> tuple[int, int, int, int]:
        pos = np.asarray(record.positions, dtype=float)
        n = len(pos)
        self._times.append(float(record.time))
        if n == 0:
            return 0, 0, 0, 0
        from scipy.spatial import cKDTree  # here, not at import (a slow import)

        tree = cKDTree(pos)
        near = near_pairs(tree, self.safety_distance)
        onsets = int(np.count_nonzero(~np.isin(near, self._near, assume_unique=True)))
        self._near = near
        if n > 1:
            d, _ = tree.query(pos, k=2)
            np.minimum(self.closest_agent, d[:, 1], out=self.closest_agent)
        intr = np.asarray(record.interferer_positions, dtype=float).reshape(-1, 3)
        if len(intr):
            self._has_interferer = True
            di, _ = cKDTree(intr).query(pos, k=1)
            np.minimum(self.closest_interferer, di, out=self.closest_interferer)
            self._count_captures(tree, intr)
            speed = np.linalg.norm(np.asarray(record.interferer_velocities).reshape(-1, 3), axis=1)
            if np.any(speed >= REST_SPEED):
                self._moving_time = float(record.time)
        main = largest_group(tree, self.config.group_radius)
        return len(near), onsets, main, n - main

    def _count_captures(self, tree: cKDTree, intr: NDArray[np.float64]) -> None:
        r = self.config.capture_radius
        if r <= 0:
            return
        hits = tree.query_ball_point(intr, r * _STRICT)
        keys = np.sort(
            np.array([a * len(intr) + q for q, row in enumerate(hits) for a in row], np.int64)
        )
        self._captures += int(np.count_nonzero(~np.isin(keys, self._captured)))
        self._captured = keys

    def summary(self, series: dict[str, NDArray[Any]]) -> dict[str, float | int | None]:
        sep = series["separated"]
        times = series["time"]
        out: dict[str, float | int | None] = {
            "near_contacts": int(series["near_onsets"].sum()),
            "max_near_pairs": int(series["near_pairs"].max()) if sep.size else None,
            "captures": self._captures,
            "separated_final": int(sep[-1]) if sep.size else None,
            "separated_max": int(sep.max()) if sep.size else None,
        }
        finite = self.closest_agent[np.isfinite(self.closest_agent)]
        for key, q in (("closest_p01", 1), ("closest_p05", 5), ("closest_p50", 50)):
            out[key] = float(np.percentile(finite, q)) if finite.size else None
        out["closest_min"] = float(finite.min()) if finite.size else None
        ci = self.closest_interferer
        for key, q in (("interferer_p01", 1), ("interferer_p50", 50)):
            out[key] = float(np.percentile(ci, q)) if self._has_interferer else None
        out["interferer_min"] = float(ci.min()) if self._has_interferer else None
        out.update(_regroup(times, sep, self._has_interferer, self._moving_time))
        return out


def _regroup(
    times: NDArray[np.float64], separated: NDArray[np.int64], any_interferer: bool,
    moving_time: float | None,
) -> dict[str, float | None]:  # fmt: skip
    """``t_chase_end``, ``t_regrouped`` and ``regroup_time`` (see the module docstring)."""
    t_end: float | None = None
    if any_interferer and times.size:
        if moving_time is None:
            t_end = float(times[0])
        elif moving_time < times[-1]:
            t_end = float(times[np.searchsorted(times, moving_time, side="right")])
    t_reg: float | None = None
    if separated.size and separated[-1] == 0:
        apart = np.flatnonzero(separated != 0)
        t_reg = float(times[apart[-1] + 1]) if apart.size else float(times[0])
    regroup = None if t_end is None or t_reg is None else max(0.0, t_reg - t_end)
    return {"t_chase_end": t_end, "t_regrouped": t_reg, "regroup_time": regroup}
