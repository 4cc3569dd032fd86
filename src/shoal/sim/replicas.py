"""Replicas: R runs of one scenario shape stepped as one :class:`~shoal.sim.simulate.Simulation`.

A study runs many runs of one scenario that differ in their seed, their interferers' settings
or their parameter values. One run pays a fixed Python cost per control step whatever its
size; for a 3-UAV swarm that cost is nearly all of it. :class:`shoal.sim.simulate.Simulation`
therefore steps R replicas at once: the agents of all replicas are one array of R * N rows
(replica r owns rows ``r * N`` to ``r * N + N - 1``; its interferers rows ``r * M`` to
``r * M + M - 1``), each phase is called once per step for all replicas, and each replica's
results (metrics, and with a run folder every table) are bit for bit those of its single
run. A single run is R = 1. This module holds the replica-aware parts the simulation uses:

* random draws: each replica keeps the generators of its single run; a draw the single run
  takes over its P rows is taken, per replica, over that replica's rows, in the same order
  (:class:`ReplicaDraws`), and the results are concatenated;
* geometry: :class:`ReplicaSearch` returns the pairs within a radius of every replica at
  once, with the inclusion test and the order of :class:`~shoal.world.neighbors.CellListSearch`
  (brute force within a replica for N <= :data:`VECTOR_AGENTS`, else one cell list over
  the replicas each shifted apart); no pair links two replicas;
* sensing and radio: :class:`ReplicaSensing` and :class:`ReplicaRadio` are
  :class:`~shoal.world.sensors.Sensing` and :class:`~shoal.world.radio.ArrayRadio` over the R * N
  rows with that search and split draws;
* the parts a replica keeps to itself (:class:`Parts`): where a world part is not
  vectorised (other error models, a bandwidth-limited or signed radio,
  hostile transmitters, GNSS-like fixes, faults, the per-agent engine,
  the recorder of a run folder), each replica has its own object and the part splits the
  step's arrays by replica (:class:`Layout`) and joins the answers;
* static obstacles: each replica draws its own; :class:`ReplicaObstacleSensing`,
  :class:`ReplicaContacts` and the pooled interferers' steering answer for every replica at
  once (:class:`~shoal.world.obstacles.ReplicaObstacles`);
* decide: one :class:`~shoal.onboard.batch.BatchController` over the R * N agents, every agent
  with its replica's parameter values (per-agent parameter rows of the force computation);
  agent ids in messages are global (:meth:`Layout.to_global`), which the protocol only
  compares within a replica; the protocol's bounds that depend on the swarm size are N's;
* record: :class:`ReplicaMetrics` measures every replica's step in one compiled call when no
  replica writes a run folder or a plug-in metric; otherwise one
  :class:`~shoal.sim.recording.Recorder` per replica.

:class:`shoal.sim.ensemble.Ensemble` and :func:`shoal.sim.ensemble.run_ensemble` run lists of
scenarios this way (grouped by shape, :func:`group_shapes`).
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shoal.boundary import (
    Decision,
    Inbox,
    MessageBatch,
    Observations,
    ProtocolEvents,
)
from shoal.onboard.params import ParamsError
from shoal.sim.ensemble_kernels import (
    replica_counts,
    replica_cross_pairs,
    replica_draw,
    replica_filter,
    replica_pairs,
)
from shoal.sim.metrics import SERIES, MetricsAccumulator, MetricsConfig
from shoal.sim.metrics.core import ObstacleContacts, replica_measure
from shoal.sim.scenario import Scenario
from shoal.world import pcg64
from shoal.world.interferers import Interferers
from shoal.world.interferers.waypoints import Waypoints, WaypointsFleet
from shoal.world.neighbors import (
    CellListSearch,
    NeighborSearch,
    filter_pairs,
    relative_vectors,
)
from shoal.world.obstacles import ReplicaObstacles
from shoal.world.radio import ArrayRadio
from shoal.world.sensors import Sensing
from shoal.world.sensors.gaussian import GaussianError
from shoal.world.sensors.obstacles import ObstacleSensing
from shoal.world.vehicles import VehicleState

__all__ = [
    "VECTOR_AGENTS",
    "Layout",
    "Parts",
    "ReplicaContacts",
    "ReplicaDraws",
    "ReplicaInterferers",
    "ReplicaMetrics",
    "ReplicaObstacleSensing",
    "ReplicaRadio",
    "ReplicaSearch",
    "ReplicaSensing",
    "ReplicaView",
    "check_shapes",
    "group_shapes",
    "shape_key",
]

Array = NDArray[np.float64]

#: Largest swarm per replica whose pair search is brute force within a replica and whose
#: metrics are measured together (:class:`ReplicaMetrics`); larger swarms search in one cell
#: list keyed by replica (:class:`ReplicaSearch`) and keep one recorder per replica. Also
#: the most interferers per replica that are sensed together.
VECTOR_AGENTS = 64
#: Scenario fields that may differ between the replicas of one ensemble: the seed, the
#: interferers' settings (as long as every replica has as many: each builds its own) and the
#: onboard values of ``params`` (those the world reads, :func:`world_params`, are shared).
FREE_FIELDS = ("seed", "name", "description", "interferers", "params")
#: Metrics keys that are not results (they differ between any two runs).
VOLATILE = ("wall_time_s",)
_ERROR_MODELS = ("gaussian", "uvdar")


# -- shapes ---------------------------------------------------------------------------------


def world_params(scenario: Scenario) -> dict[str, Any]:
    """The values of ``params`` that the world reads (sensing and radio ranges, the metrics'
    radii, the reaction test): replicas of one shape share them; the others are onboard only
    and may differ between replicas."""
    p = scenario.params
    return {
        "neighbor_radius": p.neighbor_radius,
        "d_e1": p.escape.d_e1,
        "safety_distance": p.safety_distance,
        "separation": p.separation.model_dump(mode="json"),
    }


def _shape(scenario: Scenario) -> dict[str, Any]:
    doc = scenario.model_dump(mode="json")
    for name in FREE_FIELDS:
        doc.pop(name, None)
    doc["interferer_count"] = len(scenario.interferers)
    doc["params"] = world_params(scenario)
    return doc


def shape_key(scenario: Scenario) -> str:
    """What replicas of one ensemble share: the scenario without the :data:`FREE_FIELDS`
    (the number of interferers and the :func:`world_params` kept), as canonical JSON."""
    return json.dumps(_shape(scenario), sort_keys=True)


def _first_difference(a: Any, b: Any, path: str = "") -> str:
    """The dotted path of the first field where two dumped scenarios differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if a.get(key, ...) != b.get(key, ...):
                return _first_difference(a.get(key), b.get(key), f"{path}{key}.")
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            if x != y:
                return _first_difference(x, y, f"{path}{k}.")
    return path.rstrip(".") or "<root>"


def group_shapes(scenarios: Sequence[Scenario]) -> list[list[int]]:
    """Indices of ``scenarios`` grouped by shape (:func:`shape_key`): each group can run as
    one simulation. Groups are in order of their first member, members in order."""
    groups: dict[str, list[int]] = {}
    for k, sc in enumerate(scenarios):
        groups.setdefault(shape_key(sc), []).append(k)
    return list(groups.values())


def check_scenarios(scenarios: Iterable[Scenario]) -> list[Scenario]:
    """``scenarios`` as a list; raise :class:`~shoal.onboard.params.ParamsError` unless it
    is a non-empty list (or other iterable) of :class:`~shoal.sim.scenario.Scenario` s."""
    if isinstance(scenarios, Scenario):
        raise ParamsError("replicas: expected a list of scenarios, got one Scenario (use [it])")
    if isinstance(scenarios, str | bytes | dict) or not isinstance(scenarios, Iterable):
        raise ParamsError(
            f"replicas: expected a list of scenarios, got a {type(scenarios).__name__}"
        )
    scenarios = list(scenarios)
    if not scenarios:
        raise ParamsError("replicas: no scenarios given (expected at least one)")
    for k, sc in enumerate(scenarios):
        if not isinstance(sc, Scenario):
            raise ParamsError(
                f"replicas: scenario {k} is a {type(sc).__name__}, not a Scenario (build one "
                "with load_scenario or Scenario.from_dict)"
            )
    return scenarios


def check_shapes(scenarios: Sequence[Scenario]) -> None:
    """Raise :class:`~shoal.onboard.params.ParamsError` when ``scenarios`` is empty or two differ in
    shape (the message names the first field that differs)."""
    scenarios = check_scenarios(scenarios)
    first = scenarios[0]
    key = shape_key(first)
    for k, sc in enumerate(scenarios[1:], start=1):
        if shape_key(sc) != key:
            field = (
                "the number of interferers"
                if len(sc.interferers) != len(first.interferers)
                else _first_difference(_shape(first), _shape(sc))
            )
            raise ParamsError(
                f"replicas: scenario {k} differs from scenario 0 in {field}: the replicas of "
                "one simulation may differ only in seed, their interferers' settings and "
                "onboard params (group them with group_shapes)"
            )


def vector_sensing(sc: Scenario) -> bool:
    """Whether the replicas of ``sc``'s shape sense in one :class:`ReplicaSensing` (any swarm
    size: :class:`ReplicaSearch`; at most :data:`VECTOR_AGENTS` interferers per replica)."""
    if len(sc.interferers) > VECTOR_AGENTS:
        return False
    for name in ("neighbors", "interferers"):
        sensor = getattr(sc.sensing, name)
        if sensor.uvdar is None and getattr(sensor.noise, "model", "gaussian") not in _ERROR_MODELS:
            return False
    return True


def vector_radio(sc: Scenario, engine: str) -> bool:
    """Whether the replicas of ``sc``'s shape share one :class:`ReplicaRadio`."""
    return (
        engine == "batch"
        and sc.radio.bandwidth_bps is None
        and sc.radio.signing_key is None
        and not sc.hostile
    )


# -- the vectorised parts -------------------------------------------------------------------


class ReplicaDraws:
    """The random draws of R replicas, each from its own generator, as one generator.

    Before a draw over rows of several replicas (pairs sorted by replica), :meth:`split`
    sets how many rows each replica has; ``random(shape)`` and ``standard_normal(shape)``
    (shape ``P`` or ``(P, k)``) then take replica r's ``(P_r, k)`` draw from its own
    generator, replica after replica, and return them concatenated: each replica's stream
    sees exactly the calls of its single run (a replica with no rows draws nothing, as a
    draw of size 0 takes nothing from a generator).

    The draws are made in one compiled call for all replicas
    (:func:`~shoal.sim.ensemble_kernels.replica_draw`: numpy's own arithmetic on the words of
    each replica's PCG64 stream, the stream stepped inline on the generator's state in memory,
    :mod:`shoal.world.pcg64`), so each generator stays where its single run's would be.

    Parameters
    ----------
    generators : list of numpy.random.Generator
        One per replica (PCG64, as ``numpy.random.default_rng`` makes), in replica order.
    """

    def __init__(self, generators: list[np.random.Generator]) -> None:
        self.generators = list(generators)
        for g in self.generators:
            if type(g.bit_generator) is not np.random.PCG64:
                raise TypeError("ReplicaDraws: the replicas' generators must be PCG64")
        self.counts: NDArray[np.int64] | None = None
        self._streams: tuple[NDArray[np.intp], NDArray[np.intp]] | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_streams": None}  # addresses: this process's only

    def split(self, counts: NDArray[np.int64]) -> None:
        """Rows per replica of the next draws, (R,)."""
        self.counts = counts

    def _addresses(self) -> NDArray[np.intp] | None:
        """Each generator's state and increment words in memory, (R, 4)
        (:func:`shoal.world.pcg64.addresses`; they live as it does), or None where some
        generator's layout is not one known."""
        if self._streams is None:
            words = [pcg64.addresses(g) for g in self.generators]
            if any(w is None for w in words):
                return None
            self._streams = np.array(words, dtype=np.intp).reshape(-1, 4)
        return self._streams

    def _draw(self, method: str, shape: int | tuple[int, ...]) -> Array:
        """The draws of every replica, each as its own ``Generator.<method>`` makes them
        (:func:`~shoal.sim.ensemble_kernels.replica_draw`, or numpy's own calls)."""
        dims = (shape,) if isinstance(shape, int | np.integer) else tuple(shape)
        counts = self.counts
        if counts is None or int(counts.sum()) != dims[0]:
            raise RuntimeError(f"ReplicaDraws.{method}{dims}: rows per replica not set to match")
        rest = dims[1:]
        width = int(np.prod(rest)) if rest else 1
        values = np.ascontiguousarray(counts, dtype=np.int64) * width
        words = self._addresses()
        if words is None:
            return np.concatenate([
                getattr(g, method)(int(c)) for g, c in zip(self.generators, values, strict=True)
            ]).reshape(dims)  # fmt: skip
        out = np.empty(int(values.sum()))
        replica_draw(words, values, method == "standard_normal", out)
        return out.reshape(dims)

    def random(self, shape: int | tuple[int, ...]) -> Array:
        """Uniform [0, 1) draws, replica by replica (see the class docstring)."""
        return self._draw("random", shape)

    def standard_normal(self, shape: int | tuple[int, ...]) -> Array:
        """Standard normal draws, replica by replica (see the class docstring)."""
        return self._draw("standard_normal", shape)


class ReplicaSearch(NeighborSearch):
    """Pairs within a radius among the R * N agents, never across replicas
    (:func:`~shoal.sim.ensemble_kernels.replica_pairs`); keeps its last answer for the same
    positions and radius, as the single run's search does, so sensing, radio and metrics
    share one search per step.

    ``skin`` (m) makes it a Verlet list, as :class:`~shoal.world.neighbors.CellListSearch` is: the
    search runs at ``radius + skin`` and its pairs are kept per radius; while no agent has
    moved ``skin / 2`` since, a query filters them with the same exact test
    (:func:`~shoal.sim.ensemble_kernels.replica_filter`). The same pairs in the same order either
    way.

    Above :data:`VECTOR_AGENTS` agents per replica the search is one
    :class:`~shoal.world.neighbors.CellListSearch` (its own Verlet list) over every replica's
    agents, each replica moved along x by its own offset (``r`` times a span wider than the
    whole swarm's extent plus twice the radius, so no cell and no pair joins two replicas);
    its pairs at the radius plus :data:`SHIFT_MARGIN` are then filtered with the exact test on
    the true positions (:func:`~shoal.sim.ensemble_kernels.replica_filter`): the same pairs in
    the same order.

    Parameters
    ----------
    n : int
        N, agents per replica.
    skin : float
        Verlet skin, m (0: search at every query).
    """

    #: what the shifted coordinates' rounding may add to a distance, m (coordinates below 1e6 m)
    SHIFT_MARGIN = 1e-6

    def __init__(self, n: int, skin: float = 3.0) -> None:
        self.n = int(n)
        self.skin = float(skin)
        self._key: tuple[Array, float] | None = None
        self._value: tuple[NDArray[np.intp], NDArray[np.intp], Array] | None = None
        self._wide: dict[float, tuple[Array, NDArray[np.intp], NDArray[np.intp]]] = {}
        self._cells = CellListSearch(self.skin) if self.n > VECTOR_AGENTS else None
        self._span = 0.0  # the offset between two replicas' shifted positions, m

    def _cell_pairs(self, pos: Array, radius: float) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """The pairs of the replicas' shifted positions within ``radius + SHIFT_MARGIN``."""
        assert self._cells is not None
        x = pos[:, 0]
        extent = float(x.max() - x.min()) if len(x) else 0.0
        need = extent + 2.0 * (radius + self.skin) + 1.0
        if not need <= self._span:  # grows only (a fixed shift keeps the cell list's Verlet list)
            if not np.isfinite(need):
                raise ValueError("ReplicaSearch: agent positions are not finite")
            self._span = 2.0 * need
        shifted = pos.copy()
        shifted[:, 0] += np.repeat(np.arange(len(pos) // self.n) * self._span, self.n)
        return self._cells.pairs(shifted, radius + self.SHIFT_MARGIN)

    def pairs_relative(
        self, positions: Array, radius: float
    ) -> tuple[NDArray[np.intp], NDArray[np.intp], Array]:
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        radius = float(radius)
        key = self._key
        if key is not None and key[1] == radius and np.array_equal(key[0], pos):
            assert self._value is not None
            return self._value
        if self._cells is not None:
            wi, wj = self._cell_pairs(pos, radius)
            self._value = replica_filter(pos, wi, wj, radius)
        elif self.skin <= 0:
            self._value = replica_pairs(pos, self.n, radius)
        else:
            wide = self._wide.get(radius)
            fresh = wide is None or wide[0].shape != pos.shape
            if not fresh:
                d = pos - wide[0]  # type: ignore[index]
                moved = float(np.sqrt(np.max(np.einsum("ij,ij->i", d, d)))) if len(d) else 0.0
                fresh = not 2.0 * moved < 0.999 * self.skin  # NaN: search again
            if fresh:
                wi, wj, _ = replica_pairs(pos, self.n, radius + self.skin)
                wide = self._wide[radius] = (pos.copy(), wi, wj)
            self._value = replica_filter(pos, wide[1], wide[2], radius)  # type: ignore[index]
        self._key = (pos.copy(), radius)
        self._starts = None
        return self._value

    def pairs(self, positions: Array, radius: float) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        i, j, _ = self.pairs_relative(positions, radius)
        return i, j

    def replica_pairs(
        self, r: int, positions: Array, radius: float
    ) -> tuple[NDArray[np.intp], NDArray[np.intp]] | None:
        """Replica ``r``'s pairs within ``radius`` among its own ``positions`` (N, 3) m,
        numbered 0..N-1, from the last answer, if that was for these rows and a radius at
        least this one (filtered with the exact test where it is smaller); else None."""
        key, value, n = self._key, self._value, self.n
        a = r * n
        if key is None or value is None or not radius <= key[1] or len(key[0]) < a + n:
            return None
        if not np.array_equal(key[0][a : a + n], positions):
            return None
        i, j, _ = value
        if getattr(self, "_starts", None) is None:
            self._starts = np.searchsorted(i, np.arange(len(key[0]) // n + 1) * n)
        lo, hi = self._starts[r], self._starts[r + 1]
        # int32, as the replica's own cell list gives them
        ri, rj = (i[lo:hi] - a).astype(np.int32), (j[lo:hi] - a).astype(np.int32)
        if radius == key[1]:
            return ri, rj
        return filter_pairs(positions, ri, rj, radius)


class ReplicaView(NeighborSearch):
    """Replica ``r``'s neighbour search in an ensemble whose sensing searches every replica
    at once: its pairs from that :class:`ReplicaSearch`'s answer for the same positions
    (:meth:`ReplicaSearch.replica_pairs`), else from a
    :class:`~shoal.world.neighbors.CellListSearch` of its own; the same pairs in the same
    order either way, as the single run's search gives them. A replica's recorder searches
    with it."""

    def __init__(self, parent: ReplicaSearch, r: int) -> None:
        self.parent, self.r = parent, int(r)
        self.own = CellListSearch()

    def pairs(self, positions: Array, radius: float) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        got = self.parent.replica_pairs(self.r, pos, float(radius))
        return self.own.pairs(pos, radius) if got is None else got

    def nearest_distance(self, positions: Array, rows: NDArray[np.intp]) -> Array:
        """:meth:`~shoal.world.neighbors.CellListSearch.nearest_distance` (its own search)."""
        return self.own.nearest_distance(positions, rows)


class ReplicaSensing(Sensing):
    """:class:`~shoal.world.sensors.Sensing` of R replicas: the pair search is a
    :class:`ReplicaSearch`, interferers are detected replica by replica, ``rng`` is a
    :class:`ReplicaDraws` that is split before every draw (the draw order of
    :meth:`Sensing.observe` is kept).

    Parameters
    ----------
    n, m : int
        Agents and interferers per replica.
    *args
        Those of :class:`~shoal.world.sensors.Sensing`.
    """

    def __init__(self, n: int, m: int, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.n_per, self.m_per = n, m
        self.draws: ReplicaDraws = self.rng  # type: ignore[assignment]
        self.replicas = len(self.draws.generators)

    def _split(self, rows: NDArray[np.intp]) -> None:
        self.draws.split(replica_counts(rows, self.n_per, self.replicas))

    def observe(
        self, time: float, positions: Array, velocities: Array, interferer_positions: Array
    ) -> Observations:
        """:meth:`Sensing.observe` for every replica at once (same draws, same rows)."""
        cfg = self.config
        n = len(positions)
        positions = np.ascontiguousarray(positions, dtype=np.float64)
        i, j, true_rel = self.search.pairs_relative(positions, self.neighbor_range)
        self._split(i)
        if self._nb_uvdar is not None:
            uv = self._nb_uvdar
            heading = uv.observer_heading.update(velocities)
            keep, rel = uv.sense(
                i, j, true_rel, heading, heading, n, self.rng, occluders=(i, j, true_rel)
            )
            i, j, rel = uv.publish(i, j, rel, keep, positions, n)
        else:
            if cfg.neighbors.dropout > 0:
                keep = self._survivors(len(i), cfg.neighbors.dropout)
                i, j, true_rel = i[keep], j[keep], true_rel[keep]
                self._split(i)
            rel = self._nb_error.apply(true_rel, self.rng)
        vel = velocities[j] if cfg.neighbors.velocity == "ground_truth" else None
        self._nb_queue.append((i, j, rel, vel))
        ipos = np.ascontiguousarray(interferer_positions, dtype=np.float64).reshape(-1, 3)
        if len(ipos):  # none during a settle phase
            a, r = replica_cross_pairs(
                positions, self.n_per, ipos, len(ipos) // self.replicas,
                float(cfg.interferers.range),
            )  # fmt: skip
        else:
            a = r = np.zeros(0, dtype=np.intp)
        self._split(a)
        if self._it_uvdar is not None:
            true_rel = relative_vectors(positions, a, ipos, r)
            a, r, irel = self._uvdar_interferers(a, r, true_rel, positions, velocities, ipos)
        else:
            if cfg.interferers.dropout > 0:
                keep = self._survivors(len(a), cfg.interferers.dropout)
                a, r = a[keep], r[keep]
                self._split(a)
            irel = self._it_error.apply(relative_vectors(positions, a, ipos, r), self.rng)
        self._it_queue.append((a, r, irel))

        return self._deliver(time, n)


class ReplicaRadio(ArrayRadio):
    """:class:`~shoal.world.radio.ArrayRadio` over the R * N agents of R replicas: copies reach
    only agents of the sender's replica (the pairs of a :class:`ReplicaSearch`), the drop
    draws are split by replica (``rng`` a :class:`ReplicaDraws`) and ``sent_r``,
    ``delivered_r``, ``dropped_r`` (R,) count per replica.

    Parameters
    ----------
    n : int
        N, agents per replica.
    replicas : int
        R.
    *args
        Those of :class:`~shoal.world.radio.ArrayRadio` after ``n_agents``.
    """

    def __init__(self, n: int, replicas: int, *args: Any) -> None:
        self.n_per, self.replicas = n, replicas
        self.sent_r = np.zeros(replicas, dtype=np.int64)
        self.delivered_r = np.zeros(replicas, dtype=np.int64)
        self.dropped_r = np.zeros(replicas, dtype=np.int64)
        super().__init__(args[0], n * replicas, *args[1:])

    def send(self, step: int, positions: np.ndarray, messages: Any) -> None:
        if len(messages):
            sender = np.asarray(messages.sender, dtype=np.int64)
            self.sent_r += np.bincount(sender // self.n_per, minlength=self.replicas)
        super().send(step, positions, messages)

    def _enqueue(self, arrive, messages: MessageBatch, recv, msg, stamps) -> None:  # type: ignore[no-untyped-def]
        p = self.config.drop_probability
        if p > 0 and len(recv):
            owner = np.asarray(messages.sender, dtype=np.int64)[msg]
            draws: ReplicaDraws = self.rng  # type: ignore[assignment]
            draws.split(replica_counts(owner, self.n_per, self.replicas))
            lost = draws.random(len(recv)) < p
            self.dropped += int(lost.sum())
            self.dropped_r += np.bincount(owner[lost] // self.n_per, minlength=self.replicas)
            recv, msg = recv[~lost], msg[~lost]
        if len(recv):
            self._chunks.append((arrive, messages, recv, msg, stamps))

    def deliver(self, step: int) -> Inbox:
        inbox = super().deliver(step)
        got = np.diff(inbox.start).reshape(self.replicas, self.n_per).sum(axis=1)
        self.delivered_r += got
        return inbox

    def counts(self, r: int) -> dict[str, int]:
        """Replica ``r``'s message counts (no injection, signing or bandwidth here)."""
        return {
            "sent": int(self.sent_r[r]), "delivered": int(self.delivered_r[r]),
            "dropped": int(self.dropped_r[r]), "injected": 0, "malformed": 0, "rejected": 0,
        }  # fmt: skip


class ReplicaMetrics:
    """Every replica's :class:`~shoal.sim.metrics.MetricsAccumulator`, measured together
    (:func:`~shoal.sim.metrics.core.replica_measure`, N <= :data:`VECTOR_AGENTS`)."""

    def __init__(self, scenario: Scenario, n: int, m: int, replicas: int, steps: int) -> None:
        sc = scenario
        self.config = MetricsConfig(
            d_e1=sc.params.escape.d_e1,
            body_radius=sc.swarm.body_radius,
            group_radius=sc.params.neighbor_radius,
            control_period=sc.timing.control_dt,
            capture_radius=(
                sc.params.safety_distance
                if sc.record.capture_radius is None
                else sc.record.capture_radius
            ),
        )
        cfg = self.config
        self.n, self.replicas = n, replicas
        self.radius = max(cfg.group_radius, 2.0 * cfg.body_radius)
        strict = 1.0 - 1e-12  # shoal.sim.metrics.core's strictness factor
        self.group_r = cfg.group_radius * strict
        self.contact_r = 2.0 * cfg.body_radius * strict
        self.reach = cfg.capture_radius * strict
        self.prev_c = np.zeros((replicas, n * (n - 1) // 2 + 1), dtype=np.int64)
        self.prev_c_count = np.zeros(replicas, dtype=np.int64)
        self.prev_k = np.zeros((replicas, n * m + 1), dtype=np.int64)
        self.prev_k_count = np.zeros(replicas, dtype=np.int64)
        self.rows = np.zeros((steps, replicas, len(SERIES)))
        self.count = 0
        self._time, self._step = list(SERIES).index("time"), list(SERIES).index("step")
        self._react = list(SERIES).index("reacting")

    def update(self, step: int, time: float, pos, vel, modes, intr, reacting) -> None:  # type: ignore[no-untyped-def]
        out = self.rows[self.count]
        replica_measure(
            self.n, pos, vel, intr, modes, self.radius, self.group_r, self.contact_r,
            self.reach, 1e-6, self.prev_c, self.prev_c_count, self.prev_k, self.prev_k_count,
            out,
        )  # fmt: skip
        out[:, self._time] = float(time)
        out[:, self._step] = step
        out[:, self._react] = reacting
        self.count += 1

    def summary(self, r: int) -> dict[str, Any]:
        acc = MetricsAccumulator(self.config, self.n)
        acc.extend(self.rows[: self.count, r])
        return acc.summary()


# -- rows of R replicas ---------------------------------------------------------------------


def _replace(obj: Any, **fields: Any) -> Any:
    import dataclasses

    return dataclasses.replace(obj, **fields)


class Layout:
    """The rows of R replicas of N agents and M interferers, and the translation of the
    step's arrays between one replica (local agent ids ``0..N-1``) and all of them (global
    ids, replica r's agent k is ``r * N + k``).

    Ids that name no agent (a forged origin) keep naming none: a negative id stays, an id
    ``>= N`` of a replica becomes ``id + (R - 1) * N`` (``>= R * N``), so that within a
    replica the translation keeps every id's order and distinctness.
    """

    def __init__(self, n: int, m: int, replicas: int) -> None:
        self.n, self.m, self.replicas = int(n), int(m), int(replicas)

    def agents(self, r: int) -> slice:
        return slice(r * self.n, (r + 1) * self.n)

    def interferers(self, r: int) -> slice:
        return slice(r * self.m, (r + 1) * self.m)

    def to_global(self, ids: NDArray, r: int) -> NDArray:
        ids = np.asarray(ids, dtype=np.int64)
        if r == 0 or self.replicas == 1:
            return np.where(ids >= self.n, ids + (self.replicas - 1) * self.n, ids)
        out = ids + r * self.n
        out[ids < 0] = ids[ids < 0]
        far = ids >= self.n
        out[far] = ids[far] + (self.replicas - 1) * self.n
        return out

    def to_local(self, ids: NDArray, r: int) -> NDArray:
        ids = np.asarray(ids, dtype=np.int64)
        total = self.replicas * self.n
        out = ids - r * self.n
        out[ids < 0] = ids[ids < 0]
        far = ids >= total
        out[far] = ids[far] - (self.replicas - 1) * self.n
        return out

    def groups(self, agent: NDArray) -> list[Any]:
        """Rows of ``agent`` (global agent ids of honest agents) of each replica, in order:
        slices where ``agent`` is sorted by replica (observations, inboxes, messages are),
        else index arrays."""
        rep = np.asarray(agent, dtype=np.int64) // self.n
        if not rep.size or bool(np.all(rep[1:] >= rep[:-1])):
            cuts = [0, *np.searchsorted(rep, np.arange(1, self.replicas)).tolist(), rep.size]
            return [slice(a, b) for a, b in itertools.pairwise(cuts)]
        order = np.argsort(rep, kind="stable")
        cuts = np.searchsorted(rep[order], np.arange(1, self.replicas))
        return np.split(order, cuts)

    # -- messages
    def join_messages(self, parts: Sequence[MessageBatch]) -> MessageBatch:
        if not any(len(p) for p in parts):
            return MessageBatch.empty()
        info = None
        if any(p.info is not None and len(p) for p in parts):
            info = np.concatenate([
                p.info if p.info is not None else np.full((len(p), 3), np.nan) for p in parts
            ])  # fmt: skip
        return MessageBatch(
            np.concatenate([self.to_global(p.sender, r) for r, p in enumerate(parts)]),
            np.concatenate([self.to_global(p.origin, r) for r, p in enumerate(parts)]),
            np.concatenate([p.timestamp for p in parts]).astype(float),
            np.concatenate([p.present for p in parts]).astype(bool),
            info,
        )

    def local_messages(self, batch: MessageBatch, rows: NDArray, r: int) -> MessageBatch:
        part = batch.take(rows)
        if part.info is not None and not len(part):
            part = _replace(part, info=None)
        return _replace(
            part, sender=self.to_local(part.sender, r), origin=self.to_local(part.origin, r)
        )

    def split_messages(self, batch: MessageBatch) -> list[MessageBatch]:
        """Messages sent by honest agents, by the sender's replica (each in send order)."""
        return [
            self.local_messages(batch, rows, r) for r, rows in enumerate(self.groups(batch.sender))
        ]

    # -- inboxes
    def join_inboxes(self, parts: Sequence[Inbox]) -> Inbox:
        starts = [np.zeros(1, dtype=np.int64)]
        total = 0
        for p in parts:
            starts.append(p.start[1:] + total)
            total += int(p.start[-1])
        return Inbox(np.concatenate(starts), self.join_messages([p.messages for p in parts]))

    def split_inbox(self, inbox: Inbox) -> list[Inbox]:
        out = []
        for r in range(self.replicas):
            start = inbox.start[r * self.n : (r + 1) * self.n + 1]
            rows = np.arange(start[0], start[-1])
            out.append(Inbox(start - start[0], self.local_messages(inbox.messages, rows, r)))
        return out

    # -- observations
    def join_observations(self, parts: Sequence[Observations]) -> Observations:
        n, m = self.n, self.m

        def cat(name: str, offset: int = 0) -> Any:
            values = [getattr(p, name) for p in parts]
            if all(v is None for v in values):
                return None
            if offset:
                return np.concatenate([v + r * offset for r, v in enumerate(values)])
            return np.concatenate(values)

        first = parts[0]
        return Observations(
            time=first.time,
            n_agents=n * self.replicas,
            neighbor_owner=cat("neighbor_owner", n),
            neighbor_id=cat("neighbor_id", n),
            neighbor_rel=cat("neighbor_rel"),
            interferer_owner=cat("interferer_owner", n),
            interferer_id=cat("interferer_id", m),
            interferer_rel=cat("interferer_rel"),
            neighbor_vel=cat("neighbor_vel"),
            neighbor_signal=cat("neighbor_signal"),
            gnss=cat("gnss"),
            obstacle_owner=cat("obstacle_owner", n),
            obstacle_rel=cat("obstacle_rel"),
        )

    def split_observations(self, obs: Observations) -> list[Observations]:
        n, m = self.n, self.m
        nb = self.groups(obs.neighbor_owner)
        it = self.groups(obs.interferer_owner)
        ob = None if obs.obstacle_owner is None else self.groups(obs.obstacle_owner)
        out = []
        for r in range(self.replicas):

            def take(value: Any, rows: Any, offset: int = 0) -> Any:
                if value is None:
                    return None
                return value[rows] - offset if offset else value[rows]

            a, b = nb[r], it[r]
            c = ob[r] if ob is not None else None
            out.append(Observations(
                time=obs.time, n_agents=n,
                neighbor_owner=take(obs.neighbor_owner, a, r * n),
                neighbor_id=take(obs.neighbor_id, a, r * n),
                neighbor_rel=obs.neighbor_rel[a],
                interferer_owner=take(obs.interferer_owner, b, r * n),
                interferer_id=take(obs.interferer_id, b, r * m),
                interferer_rel=obs.interferer_rel[b],
                neighbor_vel=take(obs.neighbor_vel, a),
                neighbor_signal=take(obs.neighbor_signal, a),
                gnss=take(obs.gnss, self.agents(r)),
                obstacle_owner=take(obs.obstacle_owner, c, r * n),
                obstacle_rel=take(obs.obstacle_rel, c),
            ))  # fmt: skip
        return out

    # -- decisions
    def join_decisions(self, parts: Sequence[Decision]) -> Decision:
        events = [p.events for p in parts]
        signals = None
        if any(p.signals is not None for p in parts):
            signals = np.concatenate([p.displayed_signals() for p in parts])
        return Decision(
            np.concatenate([p.desired_positions for p in parts]),
            np.concatenate([p.modes for p in parts]),
            self.join_messages([p.messages for p in parts]),
            ProtocolEvents(
                np.concatenate([self.to_global(e.agent, r) for r, e in enumerate(events)]),
                np.concatenate([e.kind for e in events]).astype(np.int8),
                np.concatenate([self.to_global(e.origin, r) for r, e in enumerate(events)]),
                np.concatenate([e.timestamp for e in events]).astype(float),
            ),
            np.concatenate([p.forces for p in parts]),
            signals,
        )

    def split_decision(self, decision: Decision) -> list[Decision]:
        messages = self.split_messages(decision.messages)
        ev = decision.events
        out = []
        for r, rows in enumerate(self.groups(ev.agent)):
            s = self.agents(r)
            out.append(Decision(
                decision.desired_positions[s], decision.modes[s], messages[r],
                ProtocolEvents(
                    self.to_local(ev.agent[rows], r), ev.kind[rows],
                    self.to_local(ev.origin[rows], r), ev.timestamp[rows],
                ),
                decision.forces[s],
                None if decision.signals is None else decision.signals[s],
            ))  # fmt: skip
        return out


class Parts:
    """A world part that each replica keeps to itself: one object per replica, behind the
    interface of one object over all rows (each method splits the step's arrays by replica,
    calls every replica's object, and joins the answers).

    Parameters
    ----------
    parts : list
        One object per replica, in replica order.
    layout : Layout
    """

    def __init__(self, parts: list[Any], layout: Layout) -> None:
        self.parts = parts
        self.layout = layout

    def __getitem__(self, r: int) -> Any:
        return self.parts[r]

    def __len__(self) -> int:
        return len(self.parts)

    def _rows(self, arr: Array, r: int) -> Array:
        return arr[self.layout.agents(r)]

    # Sensing, ObstacleSensing, Gnss
    def observe(self, *args: Any) -> Any:
        if len(args) == 1 and isinstance(args[0], Observations):  # Faults.observe(obs)
            obs = self.layout.split_observations(args[0])
            return self.layout.join_observations(
                [p.observe(o) for p, o in zip(self.parts, obs, strict=True)]
            )
        if len(args) == 1:  # ObstacleSensing.observe(positions) -> (owner, rel)
            got = [p.observe(self._rows(args[0], r)) for r, p in enumerate(self.parts)]
            n = self.layout.n
            return (
                np.concatenate([o + r * n for r, (o, _) in enumerate(got)]).astype(np.intp),
                np.concatenate([rel for _, rel in got]),
            )
        time, pos, vel, ipos = args  # Sensing.observe(time, positions, velocities, intr)
        ipos = np.asarray(ipos).reshape(-1, 3)
        return self.layout.join_observations([
            p.observe(
                time, self._rows(pos, r), self._rows(vel, r),
                ipos[self.layout.interferers(r)] if len(ipos) else ipos,
            )
            for r, p in enumerate(self.parts)
        ])  # fmt: skip

    def fix(self, positions: Array) -> Array:
        return np.concatenate([p.fix(self._rows(positions, r)) for r, p in enumerate(self.parts)])

    # Radio
    def send(self, step: int, positions: Array, messages: MessageBatch) -> None:
        if not len(messages):
            return
        split = self.layout.split_messages(messages)
        for r, (p, msgs) in enumerate(zip(self.parts, split, strict=True)):
            if len(msgs):
                p.send(step, self._rows(positions, r), msgs)

    def deliver(self, *args: Any) -> Inbox:
        if len(args) == 1:  # Radio.deliver(step)
            return self.layout.join_inboxes([p.deliver(args[0]) for p in self.parts])
        time, positions, inbox = args  # Faults.deliver(time, positions, inbox)
        return self.layout.join_inboxes([
            p.deliver(time, self._rows(positions, r), box)
            for r, (p, box) in enumerate(
                zip(self.parts, self.layout.split_inbox(inbox), strict=True)
            )
        ])  # fmt: skip

    # Hostile
    @property
    def configs(self) -> Any:
        return self.parts[0].configs

    def transmit(self, step: int, time: float, positions: Array, radio: Parts) -> None:
        for r, p in enumerate(self.parts):
            p.transmit(step, time, self._rows(positions, r), radio[r])

    # Faults
    def update(self, *args: Any) -> None:
        if len(args) == 1:  # ObstacleContacts.update(positions)
            for r, p in enumerate(self.parts):
                p.update(self._rows(args[0], r))
            return
        time, positions = args
        for r, p in enumerate(self.parts):
            p.update(time, self._rows(positions, r))

    def decide(self, *args: Any) -> Decision:
        if len(args) == 4:  # Onboard.decide(positions, velocities, obs, inbox)
            pos, vel, obs, inbox = args
            lay = self.layout
            return lay.join_decisions([
                p.decide(self._rows(pos, r), self._rows(vel, r), o, box)
                for r, (p, o, box) in enumerate(
                    zip(
                        self.parts, lay.split_observations(obs), lay.split_inbox(inbox),
                        strict=True,
                    )
                )
            ])  # fmt: skip
        time, positions, decision = args  # Faults.decide
        return self.layout.join_decisions([
            p.decide(time, self._rows(positions, r), d)
            for r, (p, d) in enumerate(
                zip(self.parts, self.layout.split_decision(decision), strict=True)
            )
        ])  # fmt: skip

    def record(self, modes: NDArray, dt: float) -> None:
        for r, p in enumerate(self.parts):
            p.record(self._rows(modes, r), dt)

    @property
    def lost(self) -> NDArray[np.bool_]:
        return np.concatenate([p.lost for p in self.parts])

    def protocol_counts(self, r: int) -> dict[str, int]:
        return self.parts[r].protocol_counts()


class ReplicaObstacleSensing:
    """The obstacle sensors of every replica
    (:class:`~shoal.world.sensors.obstacles.ObstacleSensing` each) as one: every replica's
    closest points in one call
    (:class:`~shoal.world.obstacles.ReplicaObstacles`, each agent seeing its own replica's
    obstacles); the error model, where it adds any error, applied per replica with the
    replica's own generator to its rows.

    Parameters
    ----------
    sensors : list of ObstacleSensing
        One per replica, in replica order (one configuration).
    layout : Layout
    """

    def __init__(self, sensors: list[ObstacleSensing], layout: Layout) -> None:
        self.sensors = sensors
        self.layout = layout
        self.world = ReplicaObstacles([s.world for s in sensors], layout.n)
        error = sensors[0]._error
        self._exact = isinstance(error, GaussianError) and not error.config.enabled

    def __getitem__(self, r: int) -> ObstacleSensing:
        return self.sensors[r]

    def observe(self, positions: Array) -> tuple[NDArray[np.intp], Array]:
        """:meth:`ObstacleSensing.observe` of every replica: the observer of each row (its row
        over all replicas, sorted) and the measured closest points relative to it (m)."""
        cfg = self.sensors[0].config
        owner, _, rel = self.world.closest(positions, cfg.range, cfg.inside)
        if self._exact:
            return owner, rel
        rows = self.layout.groups(owner)
        return owner, np.concatenate([
            s._error.apply(rel[g], s.rng) for s, g in zip(self.sensors, rows, strict=True)
        ])  # fmt: skip


class ReplicaContacts(ObstacleContacts):
    """The obstacle contacts of every replica as one
    :class:`~shoal.sim.metrics.core.ObstacleContacts` over the R * N agents (each agent with
    its own replica's obstacles, :class:`~shoal.world.obstacles.ReplicaObstacles`), its
    contact onsets counted per replica; ``contacts[r]`` is replica r's, with its summary.

    Parameters
    ----------
    contacts : list of ObstacleContacts
        One per replica, in replica order (their counters are the replicas' from here on).
    layout : Layout
    """

    def __init__(self, contacts: list[ObstacleContacts], layout: Layout) -> None:
        first = contacts[0]
        world = ReplicaObstacles([c.world for c in contacts], layout.n)
        super().__init__(layout.n * layout.replicas, first.body_radius, world, first.reach)
        self.contacts = contacts
        self.layout = layout
        self._share()

    def _share(self) -> None:
        """Make each replica's counters views of the joined ones."""
        for r, c in enumerate(self.contacts):
            rows = self.layout.agents(r)
            c.touched, c.clearance = self.touched[rows], self.clearance[rows]

    def __setstate__(self, state: dict[str, Any]) -> None:
        # a pickle (the ensemble's checkpoint) stores views as copies of their own: shared
        # again, so that a resumed ensemble's replicas go on counting (their values are the
        # joined arrays' rows, pickled with them)
        self.__dict__.update(state)
        self._share()

    def __getitem__(self, r: int) -> ObstacleContacts:
        return self.contacts[r]

    def update(self, positions: Array) -> None:
        """:meth:`ObstacleContacts.update` of every replica's rows."""
        near, owner, obstacle, dist = self.world.clearance(positions, self.reach)
        np.minimum(self.clearance, near - self.body_radius, out=self.clearance)
        hit = dist < self.body_radius
        keys = np.unique(owner[hit].astype(np.int64) * self._m + obstacle[hit])
        onsets = keys[~np.isin(keys, self._touching)] // self._m // self.layout.n
        for r in np.unique(onsets).tolist():
            self.contacts[r].collisions += int(np.count_nonzero(onsets == r))
        self.touched[owner[hit]] = True
        self._touching = keys


class ReplicaInterferers:
    """The interferers of every replica (rows ``r * M`` to ``r * M + M - 1``): one
    :class:`WaypointsFleet` when every strategy is ``waypoints``, else one pooled
    :class:`~shoal.world.interferers.Interferers`
    (:meth:`~shoal.world.interferers.Interferers.pooled`: each strategy class commanded at once
    where it can be, every replica's interferers seeing their own swarm and, where they steer
    around obstacles, their own replica's obstacles, :class:`ReplicaObstacles`)."""

    def __init__(self, containers: list[Interferers], layout: Layout) -> None:
        self.layout = layout
        strategies = [s for c in containers for s in c.strategies]
        self.fleet: WaypointsFleet | None = None
        self.pool: Interferers | None = None
        self.containers = containers
        if layout.m and all(type(s) is Waypoints for s in strategies):
            start = np.concatenate([c.state.position for c in containers])
            self.fleet = WaypointsFleet(strategies, start)  # type: ignore[arg-type]
        elif any(c.avoid_obstacles and c.obstacles is not None for c in containers):
            obstacles = ReplicaObstacles([c.obstacles for c in containers], layout.m)
            self.pool = Interferers.pooled(containers, obstacles)
        else:
            self.pool = Interferers.pooled(containers)
        self.owner = np.repeat(np.arange(layout.replicas), layout.m)

    @property
    def state(self) -> VehicleState:
        if self.fleet is not None or self.pool is not None:
            return (self.fleet or self.pool).state  # type: ignore[union-attr]
        states = [c.state for c in self.containers]
        return VehicleState(*(
            np.concatenate([getattr(s, f) for s in states])
            for f in ("position", "velocity", "acceleration")
        ))  # fmt: skip

    @state.setter
    def state(self, value: VehicleState) -> None:
        if self.fleet is not None or self.pool is not None:
            (self.fleet or self.pool).state = value  # type: ignore[union-attr]
            return
        for r, c in enumerate(self.containers):
            s = self.layout.interferers(r)
            c.state = VehicleState(value.position[s], value.velocity[s], value.acceleration[s])

    def command(
        self, time: float, pos: Array, vel: Array, alive: NDArray[np.bool_] | None = None
    ) -> None:
        """Every replica's :meth:`Interferers.command` with its swarm's rows (only the agents
        ``alive``, where given)."""
        lay = self.layout
        if self.fleet is not None or not lay.m:
            return
        if self.pool is not None:
            bounds = np.arange(lay.replicas + 1) * lay.n
            if alive is not None:
                rows = np.flatnonzero(alive)
                pos, vel, bounds = pos[rows], vel[rows], np.searchsorted(rows, bounds)
            swarm = np.ascontiguousarray(pos, dtype=float)
            v = np.ascontiguousarray(vel, dtype=float)
            self.pool.command_views(time, swarm, v, bounds[self.owner], bounds[self.owner + 1])
            return
        for r, c in enumerate(self.containers):
            s = lay.agents(r)
            p, v = pos[s], vel[s]
            if alive is not None and not alive[s].all():
                p, v = p[alive[s]], v[alive[s]]
            c.command(time, p, v)

    def advance(self, time: float, dt: float, steps: int) -> None:
        if not self.layout.m:
            return
        if self.fleet is not None:
            self.fleet.advance(time, dt, steps)
        elif self.pool is not None:
            self.pool.advance(dt, steps)
        else:
            for c in self.containers:
                c.advance(dt, steps)
