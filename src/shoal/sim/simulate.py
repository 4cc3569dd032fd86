"""The simulation loop: a validated scenario in, a run folder (or in-memory result) out; or
R replicas of one scenario shape stepped as one (:func:`run_replicas`, :mod:`shoal.sim.ensemble`),
each replica's result its single run's, bit for bit.

Each control step (period ``timing.control_dt``) runs these phases, in this one direction
(:meth:`Simulation.step`; the settle phase and the tests run the same phase methods)::

    sense        Sensing.observe(true state)        -> Observations   (Simulation.sense)
                 + each observed neighbour's recognised signal (SignalRecognition)
    communicate  Radio.deliver(step)                -> Inbox          (Simulation.communicate)
    decide       every agent's onboard controller   -> Decision       (Simulation.decide)
                 the agents display their signals (SignalRecognition.show)
                 Radio.send(step, decision.messages)                  (Simulation.transmit)
    record       the step's start state, the decision, events, metrics (Recorder.add)
    act          vehicles track the references over the physics substeps, interferers move,
                 the clock advances                                   (Simulation.act)

The onboard controllers only ever receive their odometry, their perception and their inbox
(the types of :mod:`shoal.boundary`): the world's ground truth stays on this side. The decide
phase runs one of the engines of :mod:`shoal.sim.engines`: the batch engine (the default), or one
controller per agent (``engine: reference``, the specification, or a user's controller);
nothing else differs between them. The wall time of each phase accumulates in
:attr:`Simulation.phase_seconds`, measured in one place (:meth:`Simulation.timed`).

Faults (``scenario.faults``, :mod:`shoal.world.faults`) act in the phases, on the arrays they
produce: the sense phase's observations, the communicate phase's inbox, the decide phase's
decision (before the signals are shown and the messages sent); not during the settle phase.

Randomness: one :class:`numpy.random.SeedSequence` from ``scenario.seed`` is split into
independent streams for the initial positions, the sensors, the radio, the hostile
transmitters, the GNSS-like fixes, the faults, the forest and the obstacle sensors, so the
same scenario and seed give the same run bit for bit.

Static obstacles (``world.obstacles``, ``world.forest``, :mod:`shoal.world.obstacles`) are sensed in
the sense phase (:mod:`shoal.world.sensors.obstacles`, after the faults), steered around by the
interferers with ``world.interferers_avoid``, and their contacts are counted after the record phase
(:class:`~shoal.sim.metrics.core.ObstacleContacts`).
"""

from __future__ import annotations

import ctypes
import dataclasses
import json
import math
import os
import pickle
import signal
import socket
import threading
import time as _time
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from shoal import __version__
from shoal.boundary import ID_DTYPES, Decision, Inbox, Mode, Observations, Signal
from shoal.jit import ThreadTuner, jit, load_cached
from shoal.onboard import forces
from shoal.onboard.batch.engine import shared_params
from shoal.onboard.params import ParamsError, SwarmParams
from shoal.sim.engines import BatchOnboard, ControllerFactory, PerAgentOnboard
from shoal.sim.ensemble_kernels import replica_min_norm
from shoal.sim.metrics.core import ObstacleContacts
from shoal.sim.recording import Recorder, StepRecord, record_replicas, write_atomic
from shoal.sim.replicas import (
    VECTOR_AGENTS,
    Layout,
    Parts,
    ReplicaContacts,
    ReplicaDraws,
    ReplicaInterferers,
    ReplicaMetrics,
    ReplicaObstacleSensing,
    ReplicaRadio,
    ReplicaSearch,
    ReplicaSensing,
    ReplicaView,
    check_scenarios,
    check_shapes,
    vector_radio,
    vector_sensing,
)
from shoal.sim.runs import completed_run, controller_name, controller_problem, folder_state
from shoal.sim.scenario import GeneratorConfig, Scenario, SwarmConfig
from shoal.sim.stopping import (
    DeferSignals,
    interrupt_once,
    keep_late_stop,
    quiet_destructors,
    take_late_stop,
)
from shoal.world.faults import Faults
from shoal.world.hostile import Hostile
from shoal.world.interferers import Interferers
from shoal.world.neighbors import CellListSearch, NeighborSearch
from shoal.world.obstacles import ObstacleWorld
from shoal.world.radio import ArrayRadio, Radio
from shoal.world.sensors import Sensing
from shoal.world.sensors.gnss import Gnss
from shoal.world.sensors.obstacles import ObstacleSensing, ObstacleSensingConfig
from shoal.world.vehicles import VehicleState, make_vehicle

__all__ = [
    "CHECKPOINT",
    "PHASES",
    "RunResult",
    "SignalRecognition",
    "Simulation",
    "finish_run",
    "hold_in_world",
    "initial_positions",
    "load_checkpoint",
    "return_freed_memory",
    "run",
    "run_replicas",
]

#: The phases of a control step, as timed in :attr:`Simulation.phase_seconds`.
PHASES = ("sense", "communicate", "decide", "act", "record")

#: Blocks of at least this many bytes get their own mapping from glibc's malloc, returned to
#: the system when freed; free memory above it at the top of the heap is returned too.
MALLOC_THRESHOLD = 2**20
#: A simulation of at least this many agents (all replicas together) sets
#: :func:`return_freed_memory` for its process: there the per-step arrays are tens of MB and
#: what glibc keeps of them is hundreds of MB; below it the setting costs time (each array
#: above the threshold mapped and its pages faulted in afresh every step: an ensemble of 64
#: replicas of 50 agents took 1.7x as long) and saves little.
FREED_MEMORY_AGENTS = 50_000
# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def return_freed_memory(environ: dict[str, str] | None = None) -> bool:
    """Fix glibc malloc's mmap and trim thresholds at :data:`MALLOC_THRESHOLD`; return
    whether they were set. By default glibc raises its mmap threshold (up to 32 MiB) each
    time a mapped block is freed, and then serves the next blocks of that size from the heap,
    which keeps what is freed there: a large swarm's per-step arrays (neighbour pairs,
    observations, messages) then stay held between steps, a few hundred MB at N = 10^5.
    Nothing is set where the C library has no ``mallopt`` (not glibc) or where the user chose
    a threshold (``MALLOC_MMAP_THRESHOLD_`` or ``MALLOC_TRIM_THRESHOLD_``). No result
    depends on it."""
    env = os.environ if environ is None else environ
    if "MALLOC_MMAP_THRESHOLD_" in env or "MALLOC_TRIM_THRESHOLD_" in env:
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MALLOC_THRESHOLD)) and bool(
        mallopt(_M_TRIM_THRESHOLD, MALLOC_THRESHOLD)
    )

Array = NDArray[np.float64]
_T = TypeVar("_T")


@jit
def _greedy_take(m, a, b, need):
    """Which of m candidates to take, in order, skipping those close to a taken one."""
    deg = np.zeros(m + 1, dtype=np.int64)
    for k in range(a.size):
        deg[a[k] + 1] += 1
        deg[b[k] + 1] += 1
    for k in range(m):
        deg[k + 1] += deg[k]
    fill = deg[:-1].copy()
    adj = np.empty(2 * a.size, dtype=np.int64)
    for k in range(a.size):
        adj[fill[a[k]]] = b[k]
        fill[a[k]] += 1
        adj[fill[b[k]]] = a[k]
        fill[b[k]] += 1
    taken = np.zeros(m, dtype=np.bool_)
    blocked = np.zeros(m, dtype=np.bool_)
    count = 0
    for k in range(m):
        if blocked[k]:
            continue
        taken[k] = True
        blocked[k] = True
        count += 1
        for e in range(deg[k], deg[k + 1]):
            blocked[adj[e]] = True
        if count >= need:
            break
    return taken


#: How many times a jammed dart throw starts over before the generator gives up.
DART_ATTEMPTS = 20


def _throw_once(
    n: int, radius: float, spacing: float, dims: int, rng: np.random.Generator
) -> Array:
    """One dart throw: up to ``n`` points, fewer where the packing jams."""
    from scipy.spatial import cKDTree

    pts = np.zeros((0, 3))
    for _ in range(200):
        need = n - len(pts)
        if need <= 0:
            break
        m = max(4 * need, 64)
        cand = rng.uniform(-radius, radius, size=(m, 3))
        if dims == 2:
            cand[:, 2] = 0.0
        cand = cand[np.linalg.norm(cand, axis=1) <= radius]
        if len(pts):
            d, _ = cKDTree(pts).query(cand, k=1)
            cand = cand[d >= spacing]
        if len(cand):
            # Greedy in candidate order: a candidate is taken unless an earlier taken one lies
            # within the spacing.
            close = cKDTree(cand).query_pairs(spacing - 1e-12, output_type="ndarray")
            # contiguous columns: one signature of the kernel whatever the pairs' count
            a, b = np.ascontiguousarray(close[:, 0]), np.ascontiguousarray(close[:, 1])
            taken = _greedy_take(len(cand), a, b, need)
            pts = np.vstack([pts, cand[taken]])
    return pts


def _dart_throw(
    n: int, radius: float, spacing: float, dims: int, rng: np.random.Generator
) -> Array:
    """Uniform points in a disc/ball with pairwise distance >= spacing (batched dart throwing).

    The points taken first can leave no room for the rest (a jammed packing, about one seed
    in a hundred of the ``forest`` scenario's ten agents): the throw then starts over, up to
    :data:`DART_ATTEMPTS` times, drawing on from ``rng`` (a throw that needs no new start
    draws what it always did)."""
    for _ in range(DART_ATTEMPTS):
        pts = _throw_once(n, radius, spacing, dims, rng)
        if len(pts) >= n:
            break
    if len(pts) < n:
        raise ParamsError(
            f"swarm.generator: cannot place n = {n} agents with min_spacing = {spacing} m in "
            f"radius = {radius} m; increase the radius or decrease the spacing"
        )
    return pts[:n]


def _lattice(n: int, spacing: float, dims: int) -> Array:
    side = math.ceil(n ** (1 / dims)) + 2
    axes = [np.arange(side) - (side - 1) / 2] * dims
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, dims) * spacing
    order = np.lexsort((*grid.T[::-1], np.linalg.norm(grid, axis=1)))
    pts = np.zeros((n, 3))
    pts[:, :dims] = grid[order[:n]]
    return pts


def initial_positions(swarm: SwarmConfig, dims: int, rng: np.random.Generator) -> Array:
    """Initial positions (N, 3) in m from the scenario's explicit list or generator."""
    if swarm.positions is not None:
        return np.asarray(swarm.positions, dtype=float).reshape(-1, 3)
    gen: GeneratorConfig = swarm.generator  # type: ignore[assignment]
    n = swarm.count
    if gen.kind == "lattice":
        pts = _lattice(n, gen.spacing, dims)
    else:
        gdims = 2 if gen.kind == "disc" else 3
        if gdims != dims and gen.kind == "ball" and dims == 2:
            raise ParamsError("swarm.generator.kind = 'ball' needs dimensions: 3 (use 'disc')")
        radius = gen.placement_radius(n)
        pts = _dart_throw(n, radius, gen.min_spacing, gdims, rng)
    return pts + np.asarray(gen.center, dtype=float)


def hold_in_world(
    state: VehicleState, ground: float | None, ceiling: float | None, radius: float
) -> VehicleState:
    """The state held between the ground and the ceiling (``scenario.world``).

    A body whose centre is below ``ground + radius`` is put on it, one above
    ``ceiling - radius`` under it; where a body is put on a limit, its vertical velocity and
    acceleration into it (downwards at the ground, upwards at the ceiling) are zeroed.

    Parameters
    ----------
    state : VehicleState
        Positions (N, 3) m, velocities (N, 3) m/s, accelerations (N, 3) m/s^2 (not modified).
    ground, ceiling : float or None
        Height of the ground and of the ceiling, m; None: no such limit.
    radius : float
        Body radius, m.

    Returns
    -------
    VehicleState
        The held state (new arrays).
    """
    p, v, a = state.position.copy(), state.velocity.copy(), state.acceleration.copy()
    z = p[:, 2]
    if ground is not None:
        low = z < ground + radius
        z[low] = ground + radius
        down = low & (v[:, 2] < 0.0)
        v[down, 2] = 0.0
        a[low & (a[:, 2] < 0.0), 2] = 0.0
    if ceiling is not None:
        high = z > ceiling - radius
        z[high] = ceiling - radius
        up = high & (v[:, 2] > 0.0)
        v[up, 2] = 0.0
        a[high & (a[:, 2] > 0.0), 2] = 0.0
    return VehicleState(p, v, a)


@dataclass
class RunResult:
    """What a run produced (also written to the run folder when one is given)."""

    scenario: Scenario
    metrics: dict[str, Any]
    timeseries: dict[str, np.ndarray]
    out_dir: Path | None
    status: str = "complete"
    final_positions: Array = field(default_factory=lambda: np.zeros((0, 3)))
    final_modes: NDArray[np.int8] = field(default_factory=lambda: np.zeros(0, np.int8))
    wall_time: float = 0.0


class SignalRecognition:
    """The implicit channel, world side: what the agents' neighbours recognise of the signal
    each agent displays (its UVDAR markers' blink frequency, :class:`~shoal.boundary.Signal`).

    A change of an agent's displayed signal is recognised once the new state has held for
    ``symbol_steps`` control steps (the symbol time ``1 / bandwidth`` rounded up to whole
    steps); a change that reverts sooner is never recognised. Per agent: the *stable* state
    is the displayed one once it has held that long, else the previous stable state. The
    state is O(N); observers see it only in the rows where they localise the agent.
    """

    def __init__(self, n: int, symbol_steps: int) -> None:
        self.symbol_steps = int(symbol_steps)
        self.displayed = np.zeros(n, dtype=np.int8)  # the signal shown now
        self.since = np.zeros(n, dtype=np.int64)  # the step it was first shown
        self.stable = np.zeros(n, dtype=np.int8)  # the recognised signal

    def show(self, step: int, signals: NDArray[np.int8]) -> None:
        """The signals ``(N,)`` the agents display from control step ``step`` on."""
        if type(signals) is np.ndarray and signals.dtype == np.int8 and signals.shape == (
            len(self.displayed),
        ):
            _show_signals(self.displayed, self.since, signals, step)
            return
        changed = signals != self.displayed
        self.displayed[changed] = signals[changed]
        self.since[changed] = step

    def show_decision(self, step: int, decision: Decision) -> None:
        """The signals ``decision`` displays from control step ``step`` on
        (:meth:`Decision.displayed_signals`): from its modes in one pass where it gives none."""
        modes = decision.modes
        if decision.signals is None and type(modes) is np.ndarray and (
            modes.dtype == np.int8 and modes.shape == self.displayed.shape
        ):
            _show_modes(self.displayed, self.since, modes, step)
            return
        self.show(step, decision.displayed_signals())

    def recognise(self, step: int) -> NDArray[np.int8]:
        """The stable signal of every agent at control step ``step``, (N,) int8."""
        ready = (self.displayed != self.stable) & (step - self.since >= self.symbol_steps)
        self.stable[ready] = self.displayed[ready]
        return self.stable

    def attach(self, step: int, obs: Observations) -> Observations:
        """``obs`` with ``neighbor_signal``: the stable signal of each observed agent."""
        ids = obs.neighbor_id
        if type(ids) is np.ndarray and ids.dtype in ID_DTYPES and ids.ndim == 1:
            seen = _recognised(
                self.displayed, self.since, self.stable, step, self.symbol_steps, ids
            )  # fmt: skip
        else:
            seen = self.recognise(step)[ids]
        return replaced(obs, neighbor_signal=seen)


@jit
def _show_signals(displayed, since, signals, step):  # pragma: no cover - compiled
    """:meth:`SignalRecognition.show` in one pass."""
    for a in range(displayed.size):
        if signals[a] != displayed[a]:
            displayed[a] = signals[a]
            since[a] = step


# as plain ints: the kernel's compile-time constants
_NORMAL_MODE, _ALARM, _NO_ALARM = int(Mode.NORMAL), int(Signal.ALARM), int(Signal.NORMAL)


@jit
def _show_modes(displayed, since, modes, step):  # pragma: no cover - compiled
    """:meth:`SignalRecognition.show` of the signals the ``modes`` display (alarm where the
    mode is not Normal: :meth:`~shoal.boundary.Decision.displayed_signals`), in one pass."""
    for a in range(displayed.size):
        shown = np.int8(_ALARM) if modes[a] != _NORMAL_MODE else np.int8(_NO_ALARM)
        if shown != displayed[a]:
            displayed[a] = shown
            since[a] = step


def replaced(obs: Observations, **changes: Any) -> Observations:
    """``dataclasses.replace(obs, **changes)``, without its per-call look-up of the fields
    for the simulator's own :class:`~shoal.boundary.Observations` (a frozen dataclass with no
    ``__post_init__``: a copy of its fields with ``changes`` set is the same object)."""
    if type(obs) is not Observations:
        return dataclasses.replace(obs, **changes)
    out = object.__new__(Observations)
    fields = out.__dict__
    fields.update(obs.__dict__)
    fields.update(changes)
    return out


@jit
def _recognised(displayed, since, stable, step, symbol_steps, ids):  # pragma: no cover
    """:meth:`SignalRecognition.recognise` at ``step``, then the stable signal of each agent
    in ``ids`` (all inside the swarm), in one pass."""
    for a in range(stable.size):
        if displayed[a] != stable[a] and step - since[a] >= symbol_steps:
            stable[a] = displayed[a]
    out = np.empty(ids.size, dtype=np.int8)
    for k in range(ids.size):
        out[k] = stable[ids[k]]
    return out


def seed_streams(seed: int) -> list[np.random.SeedSequence]:
    """The run's independent random streams, from its ``seed``, in this order: the initial
    positions, the sensors, the radio, the hostile neighbours, the GNSS-like fixes, the
    faults, the forest, the obstacle sensor. (``spawn(8)[:6]`` are the streams ``spawn(6)``
    gave: the later streams change none of the earlier ones.)"""
    return np.random.SeedSequence(seed).spawn(8)


def check_world(scenario: Scenario) -> None:
    """Build the scenario's static obstacles as a run would (the forest drawn from its
    stream): raises :class:`~shoal.onboard.params.ParamsError` naming ``world.forest`` when its
    poles do not fit. Cheap: no agent, no sensor, no compilation (``shoal validate`` calls it)."""
    w = scenario.world
    if w.forest is not None:
        forest_rng = np.random.default_rng(seed_streams(scenario.seed)[6])
        ObstacleWorld.build(list(w.obstacles), w.forest, None, forest_rng)


class Simulation:
    """R >= 1 replicas of one scenario shape, stepped one control step at a time (a single
    run is R = 1; :mod:`shoal.sim.ensemble` says how the replicas are stepped as one).

    ``scenario``: one :class:`~shoal.sim.scenario.Scenario`, or a sequence of R of one shape
    (:func:`~shoal.sim.replicas.check_shapes`: they may differ in their seed and their
    interferers' settings). Replica r's agents are rows ``r * N`` to ``r * N + N - 1`` of
    every array of the world state; each replica's results are bit for bit those of its
    single run.

    ``scenario.engine`` picks who decides (:mod:`shoal.sim.engines`): ``"batch"`` (the batch
    engine with :class:`~shoal.world.radio.ArrayRadio`) or ``"reference"`` (one
    :class:`~shoal.onboard.controller.SwarmController` per agent with
    :class:`~shoal.world.radio.Radio`). ``controller``: a factory ``(agent_id, params, config) ->
    controller`` of a user's onboard controller (any object with ``SwarmController.step``'s
    signature, see
    :mod:`shoal.onboard.controller_template`), run per agent on the reference path. Everything else
    (sensing, physics, interferers, random draws) is the same code for every engine.

    ``out_dir``: where the recorder writes the run folder's tables (None: metrics only); for
    R replicas a sequence of R such folders (or None). ``events``: whether the batch engine
    reports protocol events (the per-agent path always does); without them it decides the
    same.
    """

    def __init__(
        self,
        scenario: Scenario | Sequence[Scenario],
        events: bool = True,
        out_dir: Path | Sequence[Path | None] | None = None,
        controller: ControllerFactory | None = None,
    ) -> None:
        scenarios = [scenario] if isinstance(scenario, Scenario) else list(scenario)
        check_shapes(scenarios)
        self.scenarios = scenarios
        self.scenario = sc = scenarios[0]
        self.replicas = reps = len(scenarios)
        if out_dir is None or isinstance(out_dir, str | Path):
            out_dirs = [None if out_dir is None else Path(out_dir)] * reps
        else:
            out_dirs = [None if d is None else Path(d) for d in out_dir]
        if len(out_dirs) != reps or (reps > 1 and isinstance(out_dir, str | Path)):
            raise ParamsError(f"Simulation: {reps} replicas need {reps} run folders (or None)")
        self.controller_factory = controller
        self.engine = "custom" if controller is not None else sc.engine
        self.events = events
        self.dt = sc.timing.control_dt
        self.substeps = sc.timing.substeps
        self.planar = sc.dimensions == 2
        streams = [seed_streams(s.seed) for s in scenarios]
        gens = [[np.random.default_rng(ss) for ss in st] for st in streams]
        positions = np.concatenate(
            [
                initial_positions(s.swarm, s.dimensions, g[0])
                for s, g in zip(scenarios, gens, strict=True)
            ]
        )
        self.n = len(positions) // reps
        if len(positions) >= FREED_MEMORY_AGENTS:
            return_freed_memory()
        self.thread_tuner = ThreadTuner.for_run(len(positions))  # "auto" threads, measured
        self.layout = Layout(self.n, len(sc.interferers), reps)
        self._build_obstacles(gens)
        velocities = (
            np.tile(np.asarray(sc.swarm.velocities, dtype=float).reshape(-1, 3), (reps, 1))
            if sc.swarm.velocities is not None
            else np.zeros_like(positions)
        )
        if self.planar:
            velocities[:, 2] = 0.0
        self.altitude = positions[:, 2].copy()
        self.state = VehicleState(positions, velocities, np.zeros_like(positions))
        self.vehicle = make_vehicle(sc.swarm.vehicle, self.n * reps)
        self.search: NeighborSearch = CellListSearch() if reps == 1 else ReplicaSearch(self.n)
        self._searches = [self.search] if reps == 1 else [CellListSearch() for _ in scenarios]
        self._sense_rngs = [g[1] for g in gens]
        self._radio_rngs = [g[2] for g in gens]
        self._sense_draws = ReplicaDraws(self._sense_rngs)
        self._radio_draws = ReplicaDraws(self._radio_rngs)
        self.gnss = (
            self._each([Gnss(sc.sensing.gnss, self.n, self.dt, g[4], self.planar) for g in gens])
            if sc.sensing.gnss is not None
            else None
        )
        self.step_index = 0
        self.time = 0.0
        self.modes = np.zeros(self.n * reps, dtype=np.int8)
        self.phase_seconds = dict.fromkeys(PHASES, 0.0)
        self.interferers: Any = None
        self.hostile: Any = None
        self.faults: Any = None  # none during the settle phase
        self._reset_onboard()
        if sc.swarm.settle > 0:
            self._settle(sc.swarm.settle)
        lay = self.layout
        containers = []
        for r, (s, world) in enumerate(zip(scenarios, self.obstacle_worlds, strict=True)):
            p = self.state.position[lay.agents(r)]
            c = Interferers(
                list(s.interferers), s.swarm.vehicle.max_speed, s.swarm.vehicle.max_acceleration,
                p.mean(axis=0), swarm_positions=p, avoid_obstacles=s.world.interferers_avoid,
            )  # fmt: skip
            if world is not None:
                c.obstacles = world
            containers.append(c)
        self.interferers = containers[0] if reps == 1 else ReplicaInterferers(containers, lay)
        # the reacting test's kernel, first called when an interferer is first perceived
        # (mid-run): loaded now where cached
        load_cached(replica_min_norm, np.zeros((0, 3)), np.zeros(0, dtype=np.int64), self.n, reps)
        self.hostile = self._each([
            Hostile(
                list(s.hostile), self.n, self.dt, self.state.position[lay.agents(r)].mean(axis=0),
                self._radio_of(r).range, g[3],
            )
            for r, (s, g) in enumerate(zip(scenarios, gens, strict=True))
        ])  # fmt: skip
        if sc.faults:
            self.faults = self._each(
                [
                    Faults(list(s.faults), self.n, g[5], self.planar)
                    for s, g in zip(scenarios, gens, strict=True)
                ]
            )
        self.replica_metrics: ReplicaMetrics | None = None
        self.recorders: list[Recorder] = []
        if reps > 1 and all(d is None for d in out_dirs) and not sc.record.metrics and (
            self.n <= VECTOR_AGENTS and lay.m <= VECTOR_AGENTS
        ):
            steps = round(sc.duration / self.dt)
            self.replica_metrics = ReplicaMetrics(sc, self.n, lay.m, reps, steps)
        else:
            searches: list[NeighborSearch] = list(self._searches)
            if reps > 1 and vector_sensing(sc):  # the sensing's search has this step's pairs
                searches = [ReplicaView(self.search, r) for r in range(reps)]
            self.recorders = [
                Recorder(s, self.n, self.dt, search, d, self.events)
                for s, search, d in zip(scenarios, searches, out_dirs, strict=True)
            ]

    @property
    def recorder(self) -> Recorder:
        """The first replica's recorder (a single run's)."""
        return self.recorders[0]

    @property
    def obstacle_world(self) -> ObstacleWorld | None:
        """The first replica's static obstacles (a single run's), or None."""
        return self.obstacle_worlds[0]

    # -- set-up -----------------------------------------------------------------------------
    def _each(self, parts: list[_T]) -> Any:
        """A world part from one object per replica: the object itself for one replica,
        else :class:`~shoal.sim.replicas.Parts` over them."""
        return parts[0] if self.replicas == 1 else Parts(parts, self.layout)

    def _part(self, part: Any, r: int) -> Any:
        """Replica ``r``'s object of a world part built with :meth:`_each` (or None)."""
        return part[r] if isinstance(part, (Parts, ReplicaContacts)) else part

    def _radio_of(self, r: int) -> Any:
        return self._part(self.radio, r)

    def _build_obstacles(self, gens: list[list[np.random.Generator]]) -> None:
        """The static obstacles, their sensor and their contact count, where the world has
        obstacles or ``sensing.obstacles`` is given (the ground joins the sensed obstacles in
        3-D); otherwise none of them. Each replica draws its own forest."""
        sc = self.scenario
        w = sc.world
        self.obstacle_worlds: list[ObstacleWorld | None] = [None] * self.replicas
        self.obstacle_sensing: Any = None
        self.obstacle_contacts: Any = None
        if not w.has_obstacles and sc.sensing.obstacles is None:
            return
        sensors, contacts = [], []
        for r, g in enumerate(gens):
            world = ObstacleWorld.build(list(w.obstacles), w.forest, None, g[6])
            self.obstacle_worlds[r] = world
            sensed = world
            if w.ground is not None and not self.planar:
                sensed = ObstacleWorld(world.cylinders, world.boxes, w.ground)
            sensors.append(ObstacleSensing(
                sc.sensing.obstacles or ObstacleSensingConfig(), sensed, g[7], self.planar,
            ))  # fmt: skip
            contacts.append(ObstacleContacts(self.n, sc.swarm.body_radius, world))
        if self.replicas == 1:
            self.obstacle_sensing, self.obstacle_contacts = sensors[0], contacts[0]
        else:
            self.obstacle_sensing = ReplicaObstacleSensing(sensors, self.layout)
            self.obstacle_contacts = ReplicaContacts(contacts, self.layout)

    def _reset_onboard(self) -> None:
        sc, n, reps = self.scenario, self.n, self.replicas
        self.onboard: Any
        vector = reps > 1 and vector_sensing(sc)
        if self.engine == "batch":
            if len({shared_params(s.params) for s in self.scenarios}) == 1:
                self.onboard = self._batch([s.params for s in self.scenarios])
            else:  # the values one controller shares differ: each replica its own
                self.onboard = self._each([
                    BatchOnboard(n, s.params, sc.controller, events=self.events)
                    for s in self.scenarios
                ])  # fmt: skip
            radio_cls: type[Radio] | type[ArrayRadio] = ArrayRadio
        else:
            self.onboard = self._each([
                PerAgentOnboard(
                    n, s.params, sc.controller, self.controller_factory,
                    where=f"replica {r} (seed {s.seed})" if reps > 1 else "",
                )
                for r, s in enumerate(self.scenarios)
            ])  # fmt: skip
            radio_cls = Radio
        self.signals = SignalRecognition(
            n * reps, sc.controller.implicit.symbol_steps(sc.timing.control_dt)
        )
        args = (sc.params.neighbor_radius, self.dt)
        opts = {"planar": self.planar, "body_radius": sc.swarm.body_radius}
        if vector:
            self.sensing = ReplicaSensing(
                n, self.layout.m, sc.sensing, *args, self._sense_draws, search=self.search, **opts
            )
        else:
            self.sensing = self._each([
                Sensing(sc.sensing, *args, g, search=s, **opts)
                for g, s in zip(self._sense_rngs, self._searches, strict=True)
            ])  # fmt: skip
        if reps > 1 and vector_radio(sc, self.engine):
            self.radio = ReplicaRadio(n, reps, sc.radio, *args, self._radio_draws, self.search)
        else:
            self.radio = self._each([
                radio_cls(sc.radio, n, *args, g, s)
                for g, s in zip(self._radio_rngs, self._searches, strict=True)
            ])  # fmt: skip

    def _batch(self, params: list[SwarmParams]) -> BatchOnboard:
        """The batch engine of the replicas with these ``params`` (one each, equal in
        :func:`~shoal.onboard.batch.engine.shared_params`): one controller whose force
        computation reads each run of replicas with equal values from its own parameter row."""
        n = self.n

        def fixed(p: SwarmParams) -> SwarmParams:
            if self.replicas == 1:
                return p
            # the protocol's bounds of one replica's swarm, not of R * N
            proto = p.protocol
            bounds = {"max_origins": proto.origin_bound(n), "max_accepted": proto.accept_bound(n)}
            return p.model_copy(update={"protocol": proto.model_copy(update=bounds)})

        rows, first = [], 0
        for k in range(1, len(params) + 1):
            if k == len(params) or params[k] != params[first]:
                rows.append((first * n, k * n, fixed(params[first])))
                first = k
        return BatchOnboard(
            n * len(params), rows[0][2], self.scenario.controller, events=self.events,
            rows=rows if len(rows) > 1 else None,
        )  # fmt: skip

    def _settle(self, duration: float) -> None:
        """Flock without interferers for ``duration`` s (the same phases as :meth:`step`,
        nothing recorded), then restart the clock and the onboard state."""
        for _ in range(round(duration / self.dt)):
            obs, _ = self.sense()
            decision = self.decide(obs, self.communicate())
            self.transmit(decision)
            self.act(decision, frozen=False)
        self.step_index, self.time = 0, 0.0
        if self.scenario.swarm.frozen:
            zero = np.zeros_like(self.state.position)
            self.state = VehicleState(self.state.position, zero, zero.copy())
        self.phase_seconds = dict.fromkeys(PHASES, 0.0)
        self._reset_onboard()

    # -- the phases -------------------------------------------------------------------------
    def timed(self, phase: str, fn: Callable[..., _T], *args: Any) -> _T:
        """``fn(*args)``, its wall time added to ``phase_seconds[phase]``."""
        start = _time.perf_counter()
        try:
            return fn(*args)
        finally:
            self.phase_seconds[phase] += _time.perf_counter() - start

    def sense(self) -> tuple[Observations, NDArray[np.bool_]]:
        """What every agent perceives now (with the recognised signals of the neighbours it
        localises), and whether some member of each replica reacts to an interferer, (R,)."""
        ipos = self.interferers.state.position if self.interferers else np.zeros((0, 3))
        obs = self.sensing.observe(self.time, self.state.position, self.state.velocity, ipos)
        obs = self.signals.attach(self.step_index, obs)
        if self.gnss is not None:
            obs = replaced(obs, gnss=self.gnss.fix(self.state.position))
        if self.faults is not None:
            self.faults.update(self.time, self.state.position)
            obs = self.faults.observe(obs)
        if self.obstacle_sensing is not None:
            owner, rel = self.obstacle_sensing.observe(self.state.position)
            obs = replaced(obs, obstacle_owner=owner, obstacle_rel=rel)
        return obs, self._reacting(obs)

    def communicate(self) -> Inbox:
        """The messages delivered to every agent at this step."""
        inbox = self.radio.deliver(self.step_index)
        if self.faults is not None:
            inbox = self.faults.deliver(self.time, self.state.position, inbox)
        return inbox

    def decide(self, obs: Observations, inbox: Inbox) -> Decision:
        """Every agent's onboard controller, from its odometry, perception and inbox; the
        agents display the signals it decided."""
        decision = self.onboard.decide(self.state.position, self.state.velocity, obs, inbox)
        if self.faults is not None:
            decision = self.faults.decide(self.time, self.state.position, decision)
        self.signals.show_decision(self.step_index, decision)
        return decision

    def transmit(self, decision: Decision) -> None:
        """Broadcast the decided messages (they reach their receivers at later steps), then
        what the hostile transmitters send (not during the settle phase)."""
        self.radio.send(self.step_index, self.state.position, decision.messages)
        if self.hostile is not None and self.hostile.configs:
            self.hostile.transmit(self.step_index, self.time, self.state.position, self.radio)

    def act(self, decision: Decision, frozen: bool | None = None) -> None:
        """Vehicles track the decided references over the physics substeps (not when the
        swarm is ``frozen``, default: the scenario's), the interferers move, the clock
        advances one control step."""
        sc = self.scenario
        if not (sc.swarm.frozen if frozen is None else frozen):
            refs = decision.desired_positions
            if self.planar:
                refs = refs.copy()
                refs[:, 2] = self.altitude
            if sc.world.safety_area is not None:  # the geofence (SafetyAreaConfig)
                refs = sc.world.safety_area.clip(refs)
            self.state = self.vehicle.follow(
                self.state, refs, self.dt, sc.timing.physics_dt, self.substeps,
                self.altitude if self.planar else None,
            )  # fmt: skip
        if self.interferers is not None:
            pos, vel = self.state.position, self.state.velocity
            lost = self.faults.lost if self.faults is not None else None
            alive = None if lost is None or not lost.any() else ~lost  # no lost agent a target
            if self.replicas > 1:
                self.interferers.command(self.time, pos, vel, alive)
                self.interferers.advance(self.time, sc.timing.physics_dt, self.substeps)
            else:
                if alive is not None:
                    pos, vel = pos[alive], vel[alive]
                self.interferers.command(self.time, pos, vel)
                self.interferers.advance(sc.timing.physics_dt, self.substeps)
        if sc.world.limited:
            w, r = sc.world, sc.swarm.body_radius
            self.state = hold_in_world(self.state, w.ground, w.ceiling, r)
            if self.interferers is not None:
                self.interferers.state = hold_in_world(
                    self.interferers.state, w.ground, w.ceiling, r
                )
        self.step_index += 1
        self.time = self.step_index * self.dt

    def _reacting(self, obs: Observations) -> NDArray[np.bool_]:
        """Does some member's sensing react to an interferer now (for t_d, see
        docs/metrics.md), per replica (R,)? Both tests are monotone in the distance (kappa
        does not increase with it), so the closest perceived interferer decides."""
        out = np.zeros(self.replicas, dtype=bool)
        if len(obs.interferer_rel) == 0:
            return out
        p = self.scenario.params
        ctrl = self.scenario.controller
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

    def step(self) -> StepRecord | list[StepRecord]:
        """Advance one control step through every phase; return the step's record (R = 1),
        or each replica's (none when the replicas are measured or recorded together)."""
        tuner = self.thread_tuner
        if tuner is None:
            return self.finish_step(*self.begin_step())
        tuner.before()
        start = _time.perf_counter()
        record = self.finish_step(*self.begin_step())
        tuner.after(_time.perf_counter() - start)
        return record

    def begin_step(self) -> tuple[Observations, NDArray[np.bool_], Inbox]:
        """The sense and communicate phases of a step: what every agent perceives, whether a
        member of each replica reacts, what every agent receives; :meth:`finish_step` does
        the rest (a learning environment acts in between)."""
        obs, reacting = self.timed("sense", self.sense)
        return obs, reacting, self.timed("communicate", self.communicate)

    def finish_step(
        self, obs: Observations, reacting: NDArray[np.bool_], inbox: Inbox
    ) -> StepRecord | list[StepRecord]:
        """The decide, transmit, record and act phases of the step :meth:`begin_step`
        began; return the step's record (or records, as :meth:`step`)."""
        decision = self.timed("decide", self.decide, obs, inbox)
        self.timed("communicate", self.transmit, decision)
        record = self.timed("record", self._record, obs, reacting, inbox, decision)
        self.modes = decision.modes
        if self.faults is not None:
            self.faults.record(decision.modes, self.dt)
        if self.obstacle_contacts is not None:
            self.timed("record", self.obstacle_contacts.update, self.state.position)
        self.timed("act", self.act, decision)
        return record

    def _record(
        self, obs: Observations, reacting: NDArray[np.bool_], inbox: Inbox, decision: Decision
    ) -> StepRecord | list[StepRecord]:
        assert self.interferers is not None
        pos, vel = self.state.position.copy(), self.state.velocity.copy()
        istate = self.interferers.state
        ipos, ivel = istate.position.copy(), istate.velocity.copy()
        if self.replica_metrics is not None:
            self.replica_metrics.update(
                self.step_index, self.time, pos, vel, decision.modes, ipos, reacting
            )
            return []
        lay = self.layout
        if self.replicas > 1 and all(rec.metrics_only for rec in self.recorders):
            # nothing reads the onboard parts: the replicas' metrics alone, as replica_metrics
            for r, recorder in enumerate(self.recorders):
                a, q = lay.agents(r), lay.interferers(r)
                recorder.add_metrics(
                    self.step_index, self.time, pos[a], vel[a], decision.modes[a], ipos[q],
                    bool(reacting[r]),
                )  # fmt: skip
            return []
        if self.replicas == 1:  # the whole arrays: no slices
            record = StepRecord(
                time=self.time, step=self.step_index, positions=pos, velocities=vel,
                modes=decision.modes, old_modes=self.modes, interferer_positions=ipos,
                interferer_velocities=ivel, reacting=bool(reacting[0]), observations=obs,
                inbox=inbox, decision=decision,
            )  # fmt: skip
            self.recorders[0].add(record)
            return record
        if all(rec.tables_batchable for rec in self.recorders):
            # every replica's tables cut from the whole arrays (as each record would give)
            whole = StepRecord(
                time=self.time, step=self.step_index, positions=pos, velocities=vel,
                modes=decision.modes, old_modes=self.modes, interferer_positions=ipos,
                interferer_velocities=ivel, reacting=reacting, observations=obs,
                inbox=inbox, decision=decision,
            )  # fmt: skip
            record_replicas(self.recorders, lay.n, lay.m, whole)
            return []
        parts = list(zip(
            lay.split_observations(obs), lay.split_inbox(inbox), lay.split_decision(decision),
            strict=True,
        ))  # fmt: skip
        records = []
        for r, (recorder, (o, box, d)) in enumerate(zip(self.recorders, parts, strict=True)):
            a, q = lay.agents(r), lay.interferers(r)
            record = StepRecord(
                time=self.time, step=self.step_index, positions=pos[a], velocities=vel[a],
                modes=d.modes, old_modes=self.modes[a], interferer_positions=ipos[q],
                interferer_velocities=ivel[q], reacting=bool(reacting[r]), observations=o,
                inbox=box, decision=d,
            )  # fmt: skip
            recorder.add(record)
            records.append(record)
        return records

    # -- results ----------------------------------------------------------------------------
    def results(self, r: int) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
        """Replica ``r``'s summary metrics, its series, and its message and protocol counts
        (the ``messages_*`` and ``protocol_*`` keys of ``metrics.json``)."""
        if self.replica_metrics is not None:
            summary, series = self.replica_metrics.summary(r), {}
        else:
            summary = self.recorders[r].summary()
            series = self.recorders[r].timeseries()
        radio = self._radio_of(r)
        if isinstance(radio, ReplicaRadio):
            c = radio.counts(r)
        else:
            c = {k: getattr(radio, k) for k in _RADIO_COUNTS}
        faults = self._part(self.faults, r)
        if faults is not None:
            summary.update(faults.summary())
            # lost: dropped by the radio's link model, or kept back by the faults
            summary["messages_lost"] = c["dropped"] + faults.blacked_out
        if self.obstacle_contacts is not None:
            summary.update(self._part(self.obstacle_contacts, r).summary())
        counts = {f"messages_{k}": int(v) for k, v in c.items()}
        if isinstance(self.onboard, Parts):
            proto = self.onboard.protocol_counts(r)
        else:
            proto = self.onboard.protocol_counts(self.layout.agents(r))
        counts["protocol_rejected"] = proto.get("rejected", 0)
        counts["protocol_evicted"] = proto.get("evicted", 0)
        return summary, series, counts


_RADIO_COUNTS = ("sent", "delivered", "dropped", "injected", "malformed", "rejected")


CHECKPOINT = "checkpoint.pkl"
#: The run folder's static obstacles (:meth:`shoal.world.obstacles.ObstacleWorld.to_doc`).
OBSTACLES = "obstacles.json"


@contextmanager
def _sigterm_interrupts(stop: DeferSignals) -> Iterator[None]:
    """SIGTERM (schedulers, ``timeout``, container stops) stops a run as Ctrl-C does, also
    while it is being built (a settle phase may take a while). The signal is kept in ``stop``
    as well, whose next check raises it again: Python ignores an exception raised inside a
    destructor (one that runs when the signal lands, e.g. a compiler's output being freed),
    and the run must stop all the same. The ``shoal`` command's own handler
    (:func:`shoal.sim.stopping.interrupt_once`, which keeps the signal for those checks too)
    is left in place."""
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGTERM) is interrupt_once
    ):
        yield
        return

    def interrupt(signum: int, frame: Any) -> None:
        name = signal.Signals(signum).name
        if stop.requested is None:
            stop.requested = name
        stop.raised = stop.raised or name
        quiet_destructors()
        raise KeyboardInterrupt(name)

    old = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    write_atomic(path, (json.dumps(doc, indent=2) + "\n").encode())


def _checkpoint(out: Path, sim: Simulation, yamls: list[str]) -> str | None:
    """Save ``sim`` (the whole simulation, recorders included) to resume from: a single run's
    into ``out / CHECKPOINT``, an ensemble's into ``out /`` :data:`ENSEMBLE_CHECKPOINT` (its
    first replica folder), with every replica's scenario (``yamls``, as ``to_yaml`` gives
    them) and folder; the reason when it cannot be saved (e.g. a user controller that pickle
    cannot store), else None."""
    doc: dict[str, Any] = {"shoal_version": __version__, "sim": sim}
    if sim.replicas == 1:
        doc["scenario"], name = yamls[0], CHECKPOINT
    else:
        doc["scenarios"], name = yamls, ENSEMBLE_CHECKPOINT
        doc["folders"] = [None if r.out_dir is None else str(r.out_dir) for r in sim.recorders]
    try:
        # streamed into the file: the arrays' bytes are not copied into one buffer first
        # (that copy was as large as the whole simulation's state)
        write_atomic(out / name, lambda fh: pickle.dump(doc, fh, pickle.HIGHEST_PROTOCOL))
    except (pickle.PicklingError, TypeError, AttributeError) as err:
        return f"{type(err).__name__}: {err}"
    return None


#: Largest checkpoint read, bytes.
MAX_CHECKPOINT_BYTES = 8 * 2**30
#: An ensemble's checkpoint, in its first replica folder (``shoal run --resume`` of that folder
#: alone does not read it: it starts that run over).
ENSEMBLE_CHECKPOINT = "ensemble-checkpoint.pkl"


def _read_checkpoint(path: Path) -> dict[str, Any]:
    from shoal.inputs import read_bytes_file

    data = read_bytes_file(path, "checkpoint", limit=MAX_CHECKPOINT_BYTES)
    try:
        doc = pickle.loads(data)
    except Exception as err:  # a damaged file: say so, whatever pickle raised
        raise ParamsError(
            f"{path}: cannot read the checkpoint ({type(err).__name__}: damaged or cut short); "
            "run again with --force"
        ) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("sim"), Simulation):
        raise ParamsError(f"{path}: not a shoal checkpoint; run again with --force")
    if doc.get("shoal_version") != __version__:
        raise ParamsError(
            f"{path}: written by shoal {doc.get('shoal_version')}, this is {__version__}; "
            "run again with --force"
        )
    return doc


def load_checkpoint(out_dir: str | Path, scenario: Scenario) -> Simulation:
    """The simulation saved in run folder ``out_dir``, ready to go on, its recorder writing
    into ``out_dir`` again from the checkpoint's step (what was written after it is dropped,
    and the parts before it are checked whole:
    :meth:`~shoal.sim.recording.Recorder.truncate_to_disk`).

    Raises ``ParamsError`` when there is no checkpoint, one that is not a regular file, too
    large, damaged, of another scenario or version, or when a part it needs is damaged.
    The checkpoint is a pickle: load only run folders you wrote yourself.
    """
    out = Path(out_dir)
    path = out / CHECKPOINT
    if not path.exists() and not path.is_symlink():
        raise ParamsError(f"{out}: no checkpoint to resume from; run again with --force")
    doc = _read_checkpoint(path)
    if doc.get("scenario") != scenario.to_yaml():
        raise ParamsError(f"{path}: the checkpoint is of another scenario; run again with --force")
    sim: Simulation = doc["sim"]
    sim.recorder.relocate(out)
    sim.recorder.truncate_to_disk()
    return sim


def _load_ensemble(host: Path, yamls: list[str], outs: list[Path | None]) -> Simulation | None:
    """The ensemble saved in ``host`` (its first replica folder) when it is a readable
    checkpoint of this shoal, of exactly these replicas (``yamls``: their scenarios'
    ``to_yaml``) in these folders, and every part before its step is whole; its recorders
    truncated to that step. Else None: the replicas start over (their folders are emptied),
    which gives the same folders."""
    path = host / ENSEMBLE_CHECKPOINT
    if not path.is_file():
        return None
    try:
        doc = _read_checkpoint(path)
    except ParamsError:  # damaged, or of another shoal: the replicas start over
        return None
    folders = [None if o is None else str(o) for o in outs]
    if doc.get("scenarios") != yamls or doc.get("folders") != folders:
        return None
    sim: Simulation = doc["sim"]
    try:
        for recorder, out in zip(sim.recorders, outs, strict=True):
            if out is not None:
                recorder.relocate(out)
                recorder.truncate_to_disk()
    except ParamsError:  # a folder changed since: a part missing or damaged
        return None
    return sim


def run(
    scenario: Scenario,
    out_dir: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    controller: ControllerFactory | None = None,
    resume: bool = False,
    started: Callable[[int | None], None] | None = None,
) -> RunResult:
    """Run ``scenario`` for its duration; write the run folder if ``out_dir`` is given.

    ``controller``: a user's onboard controller factory (see :class:`Simulation`).
    ``resume``: go on from the checkpoint in ``out_dir`` (:func:`load_checkpoint`); a folder
    of this scenario without a checkpoint (stopped before its first one) starts over from
    step 0 (``resumed_at_step`` 0), which gives the same folder. A refused resume leaves the
    folder as it was. ``started``: called once the folder is ready and the run goes on (after
    any refusal), with the step a resume goes on from (None: not a resume), e.g. to say what
    runs.

    The folder's writer lock (:func:`shoal.sim.runs.hold_folder`) is held for the whole run: a
    second process writing the same folder is refused. A checkpoint is written at the first
    chunk of the tables and then at the first chunk after each ``record.checkpoint_seconds``
    of wall time, so a killed run loses at most the larger of ``record.chunk_steps`` steps
    and that time (plus one chunk).

    ``metrics.json`` says ``"status": "running"`` from the start, then ``complete``,
    ``interrupted`` (Ctrl-C or SIGTERM: what was recorded is written, with a checkpoint to
    resume from, and the ``KeyboardInterrupt`` is re-raised) or ``failed`` (any other error,
    named in ``"error"``, re-raised). A killed run leaves ``running`` and whole tables up to
    its last chunk (see :mod:`shoal.sim.recording`).
    """
    if not isinstance(scenario, Scenario):
        raise ParamsError(
            f"run: expected a Scenario, got a {type(scenario).__name__} (build one with "
            "load_scenario or Scenario.from_dict; several: run_replicas)"
        )
    out = None if out_dir is None else Path(out_dir)
    return _drive([scenario], [out], progress, controller, resume, started=started)[0]


def finish_run(
    scenario: Scenario,
    run_dir: str | Path,
    label: str,
    log: Callable[[str], None] = print,
    other: str = "this one",
) -> dict[str, Any]:
    """The metrics of the complete run of ``scenario`` in ``run_dir``: read
    (:func:`shoal.sim.runs.completed_run`) when the folder holds it; an interrupted, failed
    or killed run of it goes on from its checkpoint (it starts over where it has none, or
    one that cannot be resumed); an empty folder is run. ``log`` says which (``label``: the
    run). A folder of another scenario is refused (``other`` names the scenario expected),
    never mixed into. A signal that came while the run wrote its end (the run complete and
    kept) raises ``KeyboardInterrupt`` once it has: the caller stops as asked."""
    run_dir = Path(run_dir)
    metrics = _finish_run(scenario, run_dir, label, log, other)
    late = take_late_stop()
    if late is not None:
        raise KeyboardInterrupt(late)
    return metrics


def _finish_run(
    scenario: Scenario, run_dir: Path, label: str, log: Callable[[str], None], other: str
) -> dict[str, Any]:
    """:func:`finish_run` but the late stop."""
    state = folder_state(run_dir, scenario)
    if state == "other":
        raise ParamsError(
            f"{run_dir}: holds a run of another scenario than {other}; use another folder, "
            "or delete that one"
        )
    if state == "partial":
        log(f"resuming {label} ...")
        try:
            return run(scenario, run_dir, resume=True).metrics
        except ParamsError as err:  # a refused resume leaves the folder as it was
            log(f"{label}: {err}; running it again")
    elif state == "same":
        done = completed_run(run_dir, scenario)
        if done is not None:  # else damaged since: run again
            return done
    else:
        log(f"running {label} ...")
    return run(scenario, run_dir).metrics


def run_replicas(
    scenarios: Sequence[Scenario],
    out_dirs: Sequence[str | Path | None] | None = None,
    controller: ControllerFactory | None = None,
    phase_seconds: dict[str, float] | None = None,
    resume: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> list[RunResult]:
    """Run R replicas of one scenario shape as one :class:`Simulation`; each replica's
    result (and run folder, where ``out_dirs`` names one) is its single run's, bit for bit
    (``wall_time_s``: the simulation's wall time per replica).

    ``out_dirs``: one run folder (or None) per replica; None: metrics only. Each folder goes
    through the single run's life (:func:`run`): its writer lock held, ``metrics.json``
    saying ``running`` from the start and then how the run ended, for every replica
    (``interrupted`` and ``failed`` re-raise, as :func:`run`). The ensemble's checkpoint
    (:data:`ENSEMBLE_CHECKPOINT`, in the first replica folder) is written as a single run's;
    ``resume``: go on from it when it is one of exactly these scenarios in these folders,
    else start every replica over (its folder emptied; a folder of another scenario is
    refused).
    ``phase_seconds``: updated with the simulation's wall time per phase.
    """
    scenarios = check_scenarios(scenarios)
    outs = [None if d is None else Path(d) for d in (out_dirs or [None] * len(scenarios))]
    if len(outs) != len(scenarios):
        raise ParamsError(f"run_replicas: {len(scenarios)} scenarios, {len(outs)} run folders")
    named = [o.resolve() for o in outs if o is not None]
    if len(set(named)) != len(named):
        raise ParamsError("run_replicas: two replicas name the same run folder")
    return _drive(scenarios, outs, progress, controller, resume, phase_seconds)


def _drive(
    scenarios: list[Scenario],
    outs: list[Path | None],
    progress: Callable[[int, int], None] | None,
    controller: ControllerFactory | None,
    resume: bool,
    phase_seconds: dict[str, float] | None = None,
    started: Callable[[int | None], None] | None = None,
) -> list[RunResult]:
    """The one run loop of :func:`run` (R = 1) and :func:`run_replicas`: the folders' locks,
    status, checkpoints, signals and final writes around the steps of one simulation."""
    start = _time.perf_counter()
    reps = len(scenarios)
    scenario = scenarios[0]
    steps = round(scenario.duration / scenario.timing.control_dt)
    folders = [(r, o) for r, o in enumerate(outs) if o is not None]
    host = folders[0][1] if folders else None  # where the checkpoint goes
    name = CHECKPOINT if reps == 1 else ENSEMBLE_CHECKPOINT
    yamls = [sc.to_yaml() for sc in scenarios] if folders else []  # once: it takes a while
    sim: Simulation | None = None
    status, error, resumed_at = "complete", None, None
    checkpoint_error: str | None = None
    stop = DeferSignals()
    ready: set[int] = set()  # folders whose metrics.json says running: the end says how
    with ExitStack() as locks, _sigterm_interrupts(stop):
        _room_for_files(len(folders))
        for _, out in folders:
            locks.enter_context(_hold_folder(out))
        try:
            with stop:  # a signal waits while the folders are prepared
                if resume and host is not None:
                    _same_controller([out for _, out in folders], controller)
                    if reps == 1:
                        if not _restart(host, scenario):
                            sim = load_checkpoint(host, scenario)
                    else:
                        for r, out in folders:
                            _resumable(out, yamls[r])
                        sim = _load_ensemble(host, yamls, outs)
                        if sim is None:  # none, or of other replicas: every one starts over
                            for _, out in folders:
                                _clear(out)
                    resumed_at = 0 if sim is None else sim.step_index
                else:  # from step 0: nothing of an earlier run stays beside the new parts
                    for r, out in folders:
                        _start_over(out, yamls[r], controller)
                for r, out in folders:
                    if sim is None:
                        out.mkdir(parents=True, exist_ok=True)
                        write_atomic(
                            out / "scenario.yaml",
                            f"# resolved by shoal {__version__}\n{yamls[r]}".encode(),
                        )  # fmt: skip
                    doc = {
                        "status": "running", "shoal_version": __version__,
                        "scenario": scenarios[r].name, "seed": scenarios[r].seed,
                        "steps_total": steps, "pid": os.getpid(),
                        "host": socket.gethostname(), "resumed_at_step": resumed_at,
                    }  # fmt: skip
                    if reps > 1:
                        doc["replica"] = {"index": r, "of": reps}
                    if controller is not None:  # a killed run names it too
                        doc["controller"] = controller_name(controller)
                    _write_json(out / "metrics.json", doc)
                    ready.add(r)
            stop.check()
            if started is not None:
                started(resumed_at)
            if sim is None:  # signals act at once here: a settle phase may take a while
                events = any(bool(scenarios[r].record.events) for r, _ in folders)
                sim = Simulation(
                    scenario if reps == 1 else scenarios, events=events,
                    out_dir=outs[0] if reps == 1 else outs, controller=controller,
                )  # fmt: skip
                for r, out in folders:  # the world's obstacles as drawn, for the figures
                    world = sim.obstacle_worlds[r]
                    if world is not None:
                        _write_json(out / OBSTACLES, world.to_doc())
            stop.check()  # a signal whose interrupt a destructor swallowed during the build
            recorder = sim.recorders[folders[0][0]] if folders else None
            saved = -math.inf  # the first chunk's checkpoint: a kill after it can resume
            with stop:
                for k in range(sim.step_index, steps):
                    chunks = 0 if recorder is None else recorder.steps_complete
                    sim.step()  # the recorders write a chunk of the tables when one is due
                    if recorder is not None and recorder.steps_complete != chunks:
                        wall = _time.perf_counter()
                        if (
                            checkpoint_error is None
                            and wall - saved >= scenario.record.checkpoint_seconds
                        ):
                            checkpoint_error = _checkpoint(host, sim, yamls)
                            saved = wall
                    if progress is not None:
                        progress(k + 1, steps)
                    stop.check()
        except KeyboardInterrupt:
            status = "interrupted"
            raise
        except BaseException as err:
            # a signal's KeyboardInterrupt raised at once (while the folders are prepared
            # or the simulation is built, never inside a step) that a library made its own
            # error of: the run was stopped, it did not fail (a sweep would keep it as a
            # failed run and never run it again)
            signalled = stop.interrupted()
            if signalled is not None and isinstance(err, Exception):
                status = "interrupted"
                raise KeyboardInterrupt(signalled) from err
            status, error = "failed", f"{type(err).__name__}: {err}"[:2000]
            raise
        finally:
            final = DeferSignals()
            with final:  # a signal waits for the final write
                wall = None if reps == 1 else (_time.perf_counter() - start) / reps
                results, lost = [], None
                for r, (sc, out) in enumerate(zip(scenarios, outs, strict=True)):
                    try:  # a folder not prepared (a refused start) is left alone
                        results.append(_finish(
                            sc, sim, out if r in ready else None, status, error, start,
                            controller, r, wall,
                        ))  # fmt: skip
                    except OSError as err:  # a full disk: the other replicas still end
                        lost = lost or err
                if lost is not None and status == "complete":
                    raise lost
                if host is not None and folders[0][0] in ready and sim is not None:
                    if status == "interrupted" and checkpoint_error is None:
                        _checkpoint(host, sim, yamls)  # between two steps: resume exactly here
                    elif status == "complete":
                        (host / name).unlink(missing_ok=True)
            if status == "complete":  # a stop asked during the final write: the caller's
                keep_late_stop(final.requested)
            if phase_seconds is not None and sim is not None:
                for key, v in sim.phase_seconds.items():
                    phase_seconds[key] = phase_seconds.get(key, 0.0) + v
    return results


def _room_for_files(locks: int) -> None:
    """Raise this process's soft limit of open files (up to its hard limit) so that
    ``locks`` folder locks, one open file each for the whole run, leave room for the rest
    (a soft limit of 1,024 is common). Raises ``ParamsError`` before any folder is touched
    where the hard limit leaves too little room."""
    try:
        import resource
    except ImportError:  # pragma: no cover - not on POSIX
        return
    want = locks + 256
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY or soft >= want:
        return
    top = want if hard == resource.RLIM_INFINITY else min(want, hard)
    if top < locks + 64:
        raise ParamsError(
            f"{locks} run folders need as many open files, and this process may open at most "
            f"{hard} (ulimit -n): run fewer replicas with folders at once"
        )
    resource.setrlimit(resource.RLIMIT_NOFILE, (top, hard))


def _hold_folder(out: Path):
    from shoal.sim.runs import hold_folder

    return hold_folder(out)


def _clear(out: Path) -> None:
    from shoal.sim.runs import clear_folder

    clear_folder(out)


def _same_controller(outs: list[Path], controller: ControllerFactory | None) -> None:
    """Refuse to resume a run of another controller factory (the checkpoint holds that
    one's controllers)."""
    for out in outs:
        problem = controller_problem(out, controller)
        if problem is not None:
            raise ParamsError(f"{out}: holds {problem}: nothing to resume with it")


def _holds_files(out: Path) -> bool:
    """Whether ``out`` holds anything but the writer's lock and the temporary files of
    writes a kill cut short (which are no run)."""
    from shoal.sim.runs import LOCK

    def kept(name: str) -> bool:
        return name != LOCK and not (name.startswith(".") and name.endswith(".tmp"))

    return out.exists() and any(kept(e.name) for e in out.iterdir())


def _resumable(out: Path, yaml: str) -> bool:
    """Whether ``out`` holds a run of the scenario whose ``to_yaml`` is ``yaml`` (False:
    nothing yet); a folder of anything else is refused."""
    from shoal.sim.runs import scenario_body

    if not _holds_files(out):
        return False
    if scenario_body(out) != yaml:
        raise ParamsError(f"{out}: holds no run of this scenario to resume")
    return True


def _start_over(out: Path, yaml: str, controller: ControllerFactory | None) -> None:
    """Prepare ``out`` for a run from step 0 of the scenario whose ``to_yaml`` is ``yaml``:
    an earlier run of it (and of ``controller``), complete or not, is emptied out, so that
    no part, checkpoint or metric of it stays beside the new run's; a folder of anything
    else is refused and left as it is."""
    from shoal.sim.runs import scenario_body

    if not out.exists():
        return
    if _holds_files(out):
        problem = (
            "the results of another scenario, seed or version of shoal"
            if scenario_body(out) != yaml
            else controller_problem(out, controller)
        )
        if problem is not None:
            raise ParamsError(
                f"{out}: holds {problem}; a run starts in an empty folder or one of its own "
                "scenario: choose another folder or empty it first"
            )
    _clear(out)


def _restart(out: Path, scenario: Scenario) -> bool:
    """Whether a single run's resume of ``out`` starts over: the folder is empty, or holds
    no checkpoint of its own (the run stopped before its first one, or ran in an ensemble);
    its tables are then emptied. The folder must hold this scenario or nothing."""
    if (out / CHECKPOINT).exists() or (out / CHECKPOINT).is_symlink():
        return False
    if _resumable(out, scenario.to_yaml()):
        _clear(out)
    return True


def _finish(
    scenario: Scenario,
    sim: Simulation | None,
    out: Path | None,
    status: str,
    error: str | None,
    start: float,
    controller: ControllerFactory | None,
    r: int = 0,
    wall: float | None = None,
) -> RunResult:
    """Write what replica ``r``'s recorder holds and ``metrics.json`` with the final status."""
    summary: dict[str, Any] = {}
    series: dict[str, Any] = {}
    counts: dict[str, Any] = {f"messages_{k}": 0 for k in _RADIO_COUNTS}
    counts.update(protocol_rejected=0, protocol_evicted=0)
    lost: OSError | None = None
    if sim is not None:
        if sim.recorders:
            try:
                sim.recorders[r].close()
            except OSError as err:  # a full disk: the folder must not claim what it lacks
                lost = err
                if status == "complete":
                    status, error = "failed", f"{type(err).__name__}: {err}"[:2000]
        summary, series, counts = sim.results(r)
    meta: dict[str, Any] = {
        "status": status,
        "shoal_version": __version__,
        "scenario": scenario.name,
        "seed": scenario.seed,
        "steps_run": sim.step_index if sim is not None else 0,
        "steps_total": round(scenario.duration / scenario.timing.control_dt),
        "wall_time_s": _time.perf_counter() - start if wall is None else wall,
        **counts,
    }
    if error is not None:
        meta["error"] = error
    if controller is not None:
        meta["controller"] = controller_name(controller)
    if out is not None and out.is_dir():
        doc = {**meta, "metrics": {k: _json_safe(v) for k, v in summary.items()}}
        _write_json(out / "metrics.json", doc)
    if lost is not None:
        raise lost
    rows = sim.layout.agents(r) if sim is not None else slice(0, 0)
    return RunResult(
        scenario=scenario,
        metrics={**summary, **meta},
        timeseries=series,
        out_dir=out,
        status=status,
        final_positions=sim.state.position[rows].copy() if sim is not None else np.zeros((0, 3)),
        final_modes=sim.modes[rows].copy() if sim is not None else np.zeros(0, np.int8),
        wall_time=meta["wall_time_s"],
    )


def _json_safe(value: Any) -> Any:
    if isinstance(value, float | np.floating):
        v = float(value)
        return None if math.isnan(v) or math.isinf(v) else v
    if isinstance(value, np.integer):
        return int(value)
    return value
