"""The ensemble engine: R replicas of one scenario shape stepped together, metrics only.

A sweep runs many runs of one scenario that differ only in their seed. One run pays a fixed
Python cost per control step (tens of numpy and numba calls per phase) whatever its size;
for a 3-UAV swarm that cost is nearly all of it. :class:`Ensemble` steps R such runs as one:
the agents of all replicas are one array of R * N rows (replica r owns rows ``r * N`` to
``r * N + N - 1``), so each phase's calls are paid once per step for all replicas, and each
replica's summary metrics (:attr:`shoal.simulate.RunResult.metrics`, apart from the wall
time) are bit for bit those of its own single run (``shoal.simulate.run``).

How each phase keeps the bits of the single run and keeps replicas apart:

* random draws: each replica keeps the generators of its single run
  (``SeedSequence(seed).spawn(4)``: initial positions, sensing, radio); a draw the single run
  takes over its P pairs is taken, per replica, over that replica's rows, in the same order
  (:class:`ReplicaDraws`), and the results are concatenated;
* geometry: :class:`ReplicaSearch` returns the pairs within a radius of every replica at
  once, the inclusion test and the order of :class:`~shoal.neighbors.CellListSearch`, the
  relative vectors from the true coordinates (:mod:`shoal.ensemble_kernels`); no pair ever
  links two replicas;
* sensing: :class:`ReplicaSensing` is :class:`~shoal.sensors.Sensing` with that search,
  replica-aware interferer detection and split draws (the UVDAR model, dropout, the error
  models and latency run on the concatenated rows: their arithmetic is row by row);
* radio: :class:`ReplicaRadio` is :class:`~shoal.radio.ArrayRadio` over the R * N agents
  (a message only reaches agents of its sender's replica), with the drop draws split by
  replica and counters per replica;
* decide: one :class:`~shoal.batch.BatchController` over the R * N agents (the controller is
  per agent; agent ids in messages are global, ``r * N + k``, which the protocol only compares
  within a replica; the protocol's bounds that depend on the swarm size are those of N);
* act: one vehicle model over the R * N agents; waypoint interferers of every replica in one
  :class:`~shoal.interferers.waypoints.WaypointsFleet`, other strategies one container per
  replica;
* record: :func:`~shoal.metrics.core.replica_measure` measures every replica's step in one
  compiled call; each replica's summary is the single run's
  :meth:`~shoal.metrics.MetricsAccumulator.summary` of its series.

Supported: the batch engine, the radio channel (``controller.channel: radio``) or no evasion,
ideal or UVDAR sensing with any dropout, latency and the ``gaussian`` or ``uvdar`` error
model, radio latency and drop probability, frozen swarms, settle phases, every interferer
strategy (the waypoint strategy vectorised), N <= 64 agents and M <= 64 interferers per
replica.
Everything else falls back to one :func:`shoal.simulate.run` per replica (correct, slower),
and :attr:`Ensemble.fallback_reason` names the feature: the reference engine or a user
controller, hostile transmitters, faults, altitude limits (``world``), the implicit
channel, a bandwidth-limited or signed radio, plug-in metrics, other sensor error models,
larger swarms.

Not produced: run folders (tables, events, figures); those stay the single run's job.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shoal import __version__, forces
from shoal.batch import BatchController
from shoal.boundary import Inbox, MessageBatch, Observations
from shoal.engines import ControllerFactory
from shoal.ensemble_kernels import (
    replica_counts,
    replica_cross_pairs,
    replica_min_norm,
    replica_pairs,
)
from shoal.interferers import Interferers
from shoal.interferers.waypoints import Waypoints, WaypointsFleet
from shoal.metrics import SERIES, MetricsAccumulator, MetricsConfig
from shoal.metrics.core import replica_measure
from shoal.neighbors import NeighborSearch, relative_vectors
from shoal.params import ParamsError
from shoal.radio import ArrayRadio
from shoal.scenario import Scenario
from shoal.sensors import Sensing
from shoal.simulate import SignalRecognition, initial_positions, run
from shoal.vehicles import VehicleState, make_vehicle

__all__ = [
    "MAX_AGENTS",
    "MAX_INTERFERERS",
    "Ensemble",
    "ReplicaDraws",
    "ReplicaRadio",
    "ReplicaSearch",
    "ReplicaSensing",
    "group_shapes",
    "run_ensemble",
    "shape_key",
    "unsupported",
]

Array = NDArray[np.float64]

#: Largest swarm per replica of the fast path (its pair search is brute force per replica).
MAX_AGENTS = 64
#: Largest number of interferers per replica of the fast path.
MAX_INTERFERERS = 64
#: Scenario fields that may differ between the replicas of one ensemble (the interferers'
#: configurations too, as long as every replica has as many: each replica builds its own).
FREE_FIELDS = ("seed", "name", "description", "interferers")
#: Metrics keys that are not results (they differ between any two runs).
VOLATILE = ("wall_time_s",)
_ERROR_MODELS = ("gaussian", "uvdar")


# -- shapes ---------------------------------------------------------------------------------


def shape_key(scenario: Scenario) -> str:
    """What replicas of one ensemble share: the scenario without its seed, name and
    description, as canonical JSON."""
    import json

    doc = scenario.model_dump(mode="json")
    for name in FREE_FIELDS:
        doc.pop(name, None)
    doc["interferer_count"] = len(scenario.interferers)
    return json.dumps(doc, sort_keys=True)


def _first_difference(a: Any, b: Any, path: str = "") -> str:
    """The dotted path of the first field where two dumped scenarios differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if key in FREE_FIELDS and not path:
                continue
            if a.get(key, ...) != b.get(key, ...):
                return _first_difference(a.get(key), b.get(key), f"{path}{key}.")
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            if x != y:
                return _first_difference(x, y, f"{path}{k}.")
    return path.rstrip(".") or "<root>"


def group_shapes(scenarios: Sequence[Scenario]) -> list[list[int]]:
    """Indices of ``scenarios`` grouped by shape (:func:`shape_key`): each group can run as
    one :class:`Ensemble`. Groups are in order of their first member, members in order."""
    groups: dict[str, list[int]] = {}
    for k, sc in enumerate(scenarios):
        groups.setdefault(shape_key(sc), []).append(k)
    return list(groups.values())


def unsupported(scenario: Scenario) -> str | None:
    """Why ``scenario`` cannot take the fast path (a feature it uses), or None."""
    sc = scenario
    ctrl = sc.controller
    n = sc.swarm.count
    checks = [
        (sc.engine != "batch", f"engine: {sc.engine} (the fast path runs the batch engine)"),
        (len(sc.hostile) > 0, "hostile transmitters"),
        (len(sc.faults) > 0, "faults"),
        (sc.world.limited, "world.ground / world.ceiling (altitude limits)"),
        (
            sc.world.has_obstacles or sc.sensing.obstacles is not None,
            "world.obstacles / world.forest / sensing.obstacles (static obstacles)",
        ),
        (ctrl.evasion and ctrl.channel != "radio", f"controller.channel: {ctrl.channel}"),
        (sc.radio.bandwidth_bps is not None, "radio.bandwidth_bps (a bandwidth-limited radio)"),
        (sc.radio.signing_key is not None, "radio.signing_key (signed links)"),
        (sc.sensing.gnss is not None, "sensing.gnss (alarms that share positions)"),
        (len(sc.record.metrics) > 0, f"record.metrics: {list(sc.record.metrics)}"),
        (n > MAX_AGENTS, f"swarm of {n} agents (the fast path takes at most {MAX_AGENTS})"),
        (
            len(sc.interferers) > MAX_INTERFERERS,
            f"{len(sc.interferers)} interferers (at most {MAX_INTERFERERS})",
        ),
    ]
    for name in ("neighbors", "interferers"):
        sensor = getattr(sc.sensing, name)
        model = getattr(sensor.noise, "model", "gaussian")
        checks.append((
            sensor.uvdar is None and model not in _ERROR_MODELS,
            f"sensing.{name}.noise.model: {model}",
        ))  # fmt: skip
    for bad, reason in checks:
        if bad:
            return reason
    return None


# -- the pieces -----------------------------------------------------------------------------


class ReplicaDraws:
    """The random draws of R replicas, each from its own generator, as one generator.

    Before a draw over rows of several replicas (pairs sorted by replica), :meth:`split`
    sets how many rows each replica has; ``random(shape)`` and ``standard_normal(shape)``
    (shape ``P`` or ``(P, k)``) then take replica r's ``(P_r, k)`` draw from its own
    generator, replica after replica, and return them concatenated: each replica's stream
    sees exactly the calls of its single run (a replica with no rows draws nothing, as a
    draw of size 0 takes nothing from a generator).

    Parameters
    ----------
    generators : list of numpy.random.Generator
        One per replica, in replica order.
    """

    def __init__(self, generators: list[np.random.Generator]) -> None:
        self.generators = list(generators)
        self.counts: NDArray[np.int64] | None = None
        self._methods = {
            "random": [g.random for g in self.generators],
            "standard_normal": [g.standard_normal for g in self.generators],
        }

    def split(self, counts: NDArray[np.int64]) -> None:
        """Rows per replica of the next draws, (R,)."""
        self.counts = counts

    def _draw(self, method: str, shape: int | tuple[int, ...]) -> Array:
        dims = (shape,) if isinstance(shape, int | np.integer) else tuple(shape)
        counts = self.counts
        if counts is None or int(counts.sum()) != dims[0]:
            raise RuntimeError(f"ReplicaDraws.{method}{dims}: rows per replica not set to match")
        rest = dims[1:]
        draw = self._methods[method]
        parts = [draw[r]((c, *rest)) for r, c in enumerate(counts.tolist()) if c]
        if not parts:
            return np.empty((0, *rest))
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def random(self, shape: int | tuple[int, ...]) -> Array:
        """Uniform [0, 1) draws, replica by replica (see the class docstring)."""
        return self._draw("random", shape)

    def standard_normal(self, shape: int | tuple[int, ...]) -> Array:
        """Standard normal draws, replica by replica (see the class docstring)."""
        return self._draw("standard_normal", shape)


class ReplicaSearch(NeighborSearch):
    """Pairs within a radius among the R * N agents, never across replicas
    (:func:`~shoal.ensemble_kernels.replica_pairs`); keeps its last answer for the same
    positions and radius, as the single run's search does, so sensing, radio and metrics
    share one search per step.

    Parameters
    ----------
    n : int
        N, agents per replica.
    """

    def __init__(self, n: int) -> None:
        self.n = int(n)
        self._key: tuple[Array, float] | None = None
        self._value: tuple[NDArray[np.intp], NDArray[np.intp], Array] | None = None

    def pairs_relative(
        self, positions: Array, radius: float
    ) -> tuple[NDArray[np.intp], NDArray[np.intp], Array]:
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        key = self._key
        if key is not None and key[1] == radius and np.array_equal(key[0], pos):
            assert self._value is not None
            return self._value
        self._value = replica_pairs(pos, self.n, float(radius))
        self._key = (pos.copy(), float(radius))
        return self._value

    def pairs(self, positions: Array, radius: float) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        i, j, _ = self.pairs_relative(positions, radius)
        return i, j


class ReplicaSensing(Sensing):
    """:class:`~shoal.sensors.Sensing` of R replicas: the pair search is a
    :class:`ReplicaSearch`, interferers are detected replica by replica, ``rng`` is a
    :class:`ReplicaDraws` that is split before every draw (the draw order of
    :meth:`Sensing.observe` is kept).

    Parameters
    ----------
    n, m : int
        Agents and interferers per replica.
    *args
        Those of :class:`~shoal.sensors.Sensing`.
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
            i, j, rel = i[keep], j[keep], rel[keep]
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
            a, r, irel = self._uvdar_interferers(a, r, positions, velocities, ipos)
        else:
            if cfg.interferers.dropout > 0:
                keep = self._survivors(len(a), cfg.interferers.dropout)
                a, r = a[keep], r[keep]
                self._split(a)
            irel = self._it_error.apply(relative_vectors(positions, a, ipos, r), self.rng)
        self._it_queue.append((a, r, irel))

        return self._deliver(time, n)


class ReplicaRadio(ArrayRadio):
    """:class:`~shoal.radio.ArrayRadio` over the R * N agents of R replicas: copies reach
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
        Those of :class:`~shoal.radio.ArrayRadio` after ``n_agents``.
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


class _ReplicaMetrics:
    """Every replica's :class:`~shoal.metrics.MetricsAccumulator`, measured together."""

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
        strict = 1.0 - 1e-12  # shoal.metrics.core's strictness factor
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


class _Interferers:
    """The interferers of every replica: one :class:`WaypointsFleet` when all strategies
    are waypoints, else one :class:`~shoal.interferers.Interferers` per replica."""

    def __init__(self, containers: list[Interferers], m: int) -> None:
        self.containers = containers
        self.m = m
        strategies = [s for c in containers for s in c.strategies]
        self.fleet: WaypointsFleet | None = None
        if m and all(type(s) is Waypoints for s in strategies):
            start = np.concatenate([c.state.position for c in containers])
            self.fleet = WaypointsFleet(strategies, start)  # type: ignore[arg-type]

    @property
    def position(self) -> Array:
        if self.m == 0:
            return np.zeros((0, 3))
        if self.fleet is not None:
            return self.fleet.state.position
        return np.concatenate([c.state.position for c in self.containers])

    def act(self, time: float, pos: Array, vel: Array, n: int, dt: float, steps: int) -> None:
        if self.m == 0:
            return
        if self.fleet is not None:
            self.fleet.advance(time, dt, steps)
            return
        for r, c in enumerate(self.containers):
            c.command(time, pos[r * n : (r + 1) * n], vel[r * n : (r + 1) * n])
            c.advance(dt, steps)


# -- the engine -----------------------------------------------------------------------------


class Ensemble:
    """R replicas of one scenario shape, run together (see the module docstring).

    Parameters
    ----------
    scenarios : sequence of Scenario
        The replicas, in order; all of one shape (:func:`shape_key`: they may differ only in
        ``seed``, ``name`` and ``description``; :func:`group_shapes` splits a mixed list).
    controller : callable, optional
        A user's onboard controller factory (:class:`shoal.simulate.Simulation`); it runs
        per agent, so the replicas then run one by one.

    Attributes
    ----------
    fallback_reason : str or None
        The feature that makes :meth:`run` run the replicas one by one with
        :func:`shoal.simulate.run`, or None (the fast path).

    Raises
    ------
    ParamsError
        If ``scenarios`` is empty or two of them differ in shape (the message names the
        first field that differs).
    """

    def __init__(
        self, scenarios: Sequence[Scenario], controller: ControllerFactory | None = None
    ) -> None:
        self.scenarios = list(scenarios)
        self.controller = controller
        if not self.scenarios:
            raise ParamsError("Ensemble: no scenarios given (expected at least one)")
        first = self.scenarios[0]
        key = shape_key(first)
        for k, sc in enumerate(self.scenarios[1:], start=1):
            if shape_key(sc) != key:
                field = (
                    "the number of interferers"
                    if len(sc.interferers) != len(first.interferers)
                    else _first_difference(
                        first.model_dump(mode="json"), sc.model_dump(mode="json")
                    )
                )
                raise ParamsError(
                    f"Ensemble: scenario {k} differs from scenario 0 in {field}: the replicas "
                    "of one ensemble may differ only in seed and in their interferers' settings "
                    "(group them with group_shapes)"
                )
        self.fallback_reason = (
            "a user controller (run per agent on the reference path)"
            if controller is not None
            else unsupported(first)
        )
        #: wall time of each phase summed over the steps, s (fast path)
        self.phase_seconds: dict[str, float] = {}

    def run(self) -> list[dict[str, Any]]:
        """Run every replica for the scenario's duration.

        Returns
        -------
        list of dict
            One metrics dict per replica, in order: the keys and values of
            ``shoal.simulate.run(scenario).metrics`` (``wall_time_s`` is this ensemble's
            wall time per replica).
        """
        if self.fallback_reason is not None:
            return [run(sc, controller=self.controller).metrics for sc in self.scenarios]
        return _FastEnsemble(self.scenarios).run(self.phase_seconds)

    def stepper(self) -> _FastEnsemble:
        """The fast path's engine, to step by hand (``step()``; ``state``, ``interferers``,
        ``time``): for environments that act between steps (:mod:`shoal.envs`).

        Raises ``ParamsError`` where the replicas need the fallback (``fallback_reason``).
        """
        if self.fallback_reason is not None:
            raise ParamsError(f"Ensemble.stepper: no fast path for {self.fallback_reason}")
        return _FastEnsemble(self.scenarios)


class _FastEnsemble:
    """The fast path: one step of every phase for all replicas (module docstring)."""

    def __init__(self, scenarios: list[Scenario]) -> None:
        self.scenarios = scenarios
        sc = self.sc = scenarios[0]
        self.replicas = reps = len(scenarios)
        self.dt = sc.timing.control_dt
        self.planar = sc.dimensions == 2
        inits, senses, radios = [], [], []
        for s in scenarios:
            init_ss, sense_ss, radio_ss, _ = np.random.SeedSequence(s.seed).spawn(4)
            inits.append(initial_positions(s.swarm, s.dimensions, np.random.default_rng(init_ss)))
            senses.append(np.random.default_rng(sense_ss))
            radios.append(np.random.default_rng(radio_ss))
        self.n = n = len(inits[0])
        positions = np.concatenate(inits)
        velocities = (
            np.tile(np.asarray(sc.swarm.velocities, dtype=float).reshape(-1, 3), (reps, 1))
            if sc.swarm.velocities is not None
            else np.zeros_like(positions)
        )
        if self.planar:
            velocities[:, 2] = 0.0
        self.altitude = positions[:, 2].copy()
        self.state = VehicleState(positions, velocities, np.zeros_like(positions))
        self.vehicle = make_vehicle(sc.swarm.vehicle, n * reps)
        self.search = ReplicaSearch(n)
        self.m = m = len(sc.interferers)
        self._sense_draws, self._radio_draws = ReplicaDraws(senses), ReplicaDraws(radios)
        self.step_index = 0
        self.time = 0.0
        self._reset_onboard()
        if sc.swarm.settle > 0:
            self._settle(sc.swarm.settle)
        inits = [self.state.position[r * n : (r + 1) * n] for r in range(reps)]
        containers = [
            Interferers(
                list(s.interferers), s.swarm.vehicle.max_speed, s.swarm.vehicle.max_acceleration,
                p.mean(axis=0), swarm_positions=p,
            )
            for s, p in zip(scenarios, inits, strict=True)
        ]  # fmt: skip
        self.interferers = _Interferers(containers, m)
        self.steps = round(sc.duration / self.dt)
        self.metrics = _ReplicaMetrics(sc, n, m, reps, self.steps)
        self.modes = np.zeros(n * reps, dtype=np.int8)

    def _reset_onboard(self) -> None:
        """Simulation._reset_onboard: fresh controllers, signals, sensors and radio (the
        sensing and radio generators go on)."""
        sc, n, reps = self.sc, self.n, self.replicas
        proto = sc.params.protocol
        # the protocol's bounds of one replica's swarm, not of the R * N agents
        fixed = proto.model_copy(
            update={"max_origins": proto.origin_bound(n), "max_accepted": proto.accept_bound(n)}
        )
        self.controller = BatchController(
            n * reps, sc.params.model_copy(update={"protocol": fixed}), sc.controller, events=False
        )
        self.signals = SignalRecognition(
            n * reps, sc.controller.implicit.symbol_steps(sc.timing.control_dt)
        )
        self.sensing = ReplicaSensing(
            n, self.m, sc.sensing, sc.params.neighbor_radius, self.dt, self._sense_draws,
            planar=self.planar, search=self.search, body_radius=sc.swarm.body_radius,
        )  # fmt: skip
        self.radio = ReplicaRadio(
            n, reps, sc.radio, sc.params.neighbor_radius, self.dt, self._radio_draws,
            self.search,
        )  # fmt: skip

    def _settle(self, duration: float) -> None:
        """Simulation._settle: flock without interferers for ``duration`` s, then restart
        the clock and the onboard state."""
        none = np.zeros((0, 3))
        for _ in range(round(duration / self.dt)):
            obs = self.sensing.observe(self.time, self.state.position, self.state.velocity, none)
            obs = self.signals.attach(self.step_index, obs)
            inbox = self.radio.deliver(self.step_index)
            decision = self.controller.step(self.state.position, self.state.velocity, obs, inbox)
            self.signals.show(self.step_index, decision.displayed_signals())
            self.radio.send(self.step_index, self.state.position, decision.messages)
            self._move(decision.desired_positions, frozen=False)
            self.step_index += 1
            self.time = self.step_index * self.dt
        self.step_index, self.time = 0, 0.0
        if self.sc.swarm.frozen:
            zero = np.zeros_like(self.state.position)
            self.state = VehicleState(self.state.position, zero, zero.copy())
        self._reset_onboard()

    def _move(self, refs: Array, frozen: bool) -> None:
        """The vehicles track the references over the physics substeps (not when frozen)."""
        sc = self.sc
        if frozen:
            return
        if self.planar:
            refs = refs.copy()
            refs[:, 2] = self.altitude
        self.vehicle.set_reference(self.state, refs, self.dt)
        self.state = self.vehicle.advance(
            self.state, sc.timing.physics_dt, sc.timing.substeps,
            self.altitude if self.planar else None,
        )  # fmt: skip

    def _reacting(self, obs: Observations) -> NDArray[np.bool_]:
        """Simulation._reacting of every replica, (R,) bool."""
        out = np.zeros(self.replicas, dtype=bool)
        if len(obs.interferer_rel) == 0:
            return out
        p = self.sc.params
        ctrl = self.sc.controller
        closest = replica_min_norm(
            np.ascontiguousarray(obs.interferer_rel, dtype=float),
            np.asarray(obs.interferer_owner, dtype=np.int64), self.n, self.replicas,
        )  # fmt: skip
        if ctrl.evasion:
            return closest < p.escape.d_e1
        if ctrl.interferer_as_obstacle:
            sep = ctrl.obstacle_separation or p.separation
            for r in np.flatnonzero(np.isfinite(closest)):
                out[r] = forces.separation_magnitude(float(closest[r]), p, sep) > 0
        return out

    def _step(self, timed: dict[str, float]) -> None:
        clock = _time.perf_counter
        t0 = clock()
        ipos = self.interferers.position
        obs = self.sensing.observe(self.time, self.state.position, self.state.velocity, ipos)
        obs = self.signals.attach(self.step_index, obs)
        reacting = self._reacting(obs)
        t1 = clock()
        inbox = self.radio.deliver(self.step_index)
        t2 = clock()
        decision = self.controller.step(self.state.position, self.state.velocity, obs, inbox)
        self.signals.show(self.step_index, decision.displayed_signals())
        t3 = clock()
        self.radio.send(self.step_index, self.state.position, decision.messages)
        t4 = clock()
        self.metrics.update(
            self.step_index, self.time, self.state.position, self.state.velocity,
            decision.modes, ipos, reacting,
        )  # fmt: skip
        self.modes = decision.modes
        t5 = clock()
        sc = self.sc
        self._move(decision.desired_positions, sc.swarm.frozen)
        self.interferers.act(
            self.time, self.state.position, self.state.velocity, self.n,
            sc.timing.physics_dt, sc.timing.substeps,
        )  # fmt: skip
        self.step_index += 1
        self.time = self.step_index * self.dt
        t6 = clock()
        for phase, dt in (
            ("sense", t1 - t0), ("communicate", t2 - t1 + t4 - t3), ("decide", t3 - t2),
            ("record", t5 - t4), ("act", t6 - t5),
        ):  # fmt: skip
            timed[phase] = timed.get(phase, 0.0) + dt

    def step(self) -> None:
        """One control step of every replica (the phases' wall time is not kept)."""
        self._step({})

    def run(self, timed: dict[str, float]) -> list[dict[str, Any]]:
        start = _time.perf_counter()
        for _ in range(self.steps):
            self._step(timed)
        if self.radio.malformed or self.radio.rejected:
            raise RuntimeError("ensemble radio: genuine copies were dropped at reception")
        wall = (_time.perf_counter() - start) / self.replicas
        st = self.controller.protocol.state
        rejected = st.rejected.reshape(self.replicas, self.n).sum(axis=1)
        evicted = st.evicted.reshape(self.replicas, self.n).sum(axis=1)
        out = []
        for r, sc in enumerate(self.scenarios):
            meta = {
                "status": "complete",
                "shoal_version": __version__,
                "scenario": sc.name,
                "seed": sc.seed,
                "steps_run": self.step_index,
                "steps_total": self.steps,
                "wall_time_s": wall,
                "messages_sent": int(self.radio.sent_r[r]),
                "messages_delivered": int(self.radio.delivered_r[r]),
                "messages_dropped": int(self.radio.dropped_r[r]),
                "messages_injected": 0,
                "messages_malformed": 0,
                "messages_rejected": 0,
                "protocol_rejected": int(rejected[r]),
                "protocol_evicted": int(evicted[r]),
            }
            out.append({**self.metrics.summary(r), **meta})
        return out


# -- parallel -------------------------------------------------------------------------------


def _run_chunk(scenarios: list[Scenario]) -> list[dict[str, Any]]:
    from shoal.jit import set_threads

    set_threads(1)  # one core per process: the processes share the machine
    return Ensemble(scenarios).run()


def run_ensemble(scenarios: Sequence[Scenario], jobs: int = 1) -> list[dict[str, Any]]:
    """Metrics of every scenario (any mix of shapes), in order: each shape group as an
    :class:`Ensemble`, split into ``jobs`` equal chunks run in that many processes.

    Parameters
    ----------
    scenarios : sequence of Scenario
        The runs.
    jobs : int
        Worker processes (1: in this process).

    Returns
    -------
    list of dict
        One metrics dict per scenario, as :meth:`Ensemble.run`.
    """
    scenarios = list(scenarios)
    if jobs < 1:
        raise ParamsError(f"jobs = {jobs}: must be an integer >= 1")
    chunks: list[list[int]] = []
    for group in group_shapes(scenarios):
        parts = min(jobs, len(group))
        size = math.ceil(len(group) / parts)
        chunks.extend(group[k : k + size] for k in range(0, len(group), size))
    results: list[dict[str, Any] | None] = [None] * len(scenarios)
    if jobs == 1:
        done = [Ensemble([scenarios[k] for k in c]).run() for c in chunks]
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            done = list(pool.map(_run_chunk, [[scenarios[k] for k in c] for c in chunks]))
    for chunk, metrics in zip(chunks, done, strict=True):
        for k, m in zip(chunk, metrics, strict=True):
            results[k] = m
    return results  # type: ignore[return-value]
