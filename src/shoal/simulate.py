"""The simulation loop: a validated scenario in, a run folder (or in-memory result) out.

Each control step (period ``timing.control_dt``) runs, in this one direction::

    sense        Sensing.observe(true state)        -> Observations (per-agent perceptions)
    communicate  Radio.deliver(step)                -> each agent's inbox
    decide       SwarmController.step(odometry, perception, inbox) for every agent
                                                     -> desired positions, modes, messages
                 Radio.send(step, messages)
    act          Vehicle.set_reference + Vehicle.advance over the physics substeps
                 (``timing.physics_dt``, one compiled call for the shipped models), interferers
    record       state at the step's start (with the modes decided in it), events, metrics

The controllers only ever receive their odometry, their perception and their inbox: the world's
ground truth stays on this side of the boundary. The physics substeps are array operations over
all agents; the decide phase runs either the batch engine (:mod:`shoal.batch`, the default) or
one onboard controller per agent (``engine: reference``, the specification); nothing else
differs between the two.

Randomness: one :class:`numpy.random.SeedSequence` from ``scenario.seed`` is split into
independent streams for the initial positions, the sensors and the radio, so the same scenario
and seed give the same run bit for bit.
"""

from __future__ import annotations

import json
import math
import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shoal import __version__, forces
from shoal._jit import jit
from shoal.batch import EVENT_KINDS, BatchController, ProtocolEvents
from shoal.controller import Odometry, SwarmController
from shoal.interferers import Interferers
from shoal.metrics import MetricsAccumulator, MetricsConfig
from shoal.neighbors import CellListSearch
from shoal.radio import ArrayRadio, Inbox, MessageBatch, Radio
from shoal.recording import AGENT_SCHEMA, EVENT_SCHEMA, INTERFERER_SCHEMA, TableWriter
from shoal.scenario import GeneratorConfig, Scenario, SwarmConfig
from shoal.sensors import Observations, Sensing
from shoal.vehicles import VehicleState, make_vehicle

__all__ = ["PHASES", "RunResult", "Simulation", "initial_positions", "run"]

#: The phases of a control step, as timed in :attr:`Simulation.phase_seconds`.
PHASES = ("sense", "communicate", "decide", "act", "record")

Array = NDArray[np.float64]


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


def _dart_throw(
    n: int, radius: float, spacing: float, dims: int, rng: np.random.Generator
) -> Array:
    """Uniform points in a disc/ball with pairwise distance >= spacing (batched dart throwing)."""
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
            taken = _greedy_take(len(cand), close[:, 0], close[:, 1], need)
            pts = np.vstack([pts, cand[taken]])
    if len(pts) < n:
        raise ValueError(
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
            raise ValueError("swarm.generator.kind = 'ball' needs dimensions: 3 (use 'disc')")
        # default radius: twice the area/volume a min-spacing packing needs
        radius = gen.radius or gen.min_spacing * (2.0 * n) ** (1 / gdims)
        pts = _dart_throw(n, radius, gen.min_spacing, gdims, rng)
    return pts + np.asarray(gen.center, dtype=float)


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


class Simulation:
    """One scenario, stepped one control step at a time.

    ``scenario.engine`` picks who decides: ``"batch"`` (:class:`~shoal.batch.BatchController`
    with :class:`~shoal.radio.ArrayRadio`) or ``"reference"`` (one
    :class:`~shoal.controller.SwarmController` per agent with :class:`~shoal.radio.Radio`).
    Everything else (sensing, physics, interferers, random draws) is the same code for both, so
    the two give the same run. ``events``: whether the batch engine reports protocol events
    (the reference path always does); without them it decides the same.
    """

    def __init__(self, scenario: Scenario, events: bool = True) -> None:
        self.scenario = sc = scenario
        self.engine = sc.engine
        self.events = events
        self.dt = sc.timing.control_dt
        self.substeps = sc.timing.substeps
        self.planar = sc.dimensions == 2
        init_ss, sense_ss, radio_ss = np.random.SeedSequence(sc.seed).spawn(3)
        positions = initial_positions(sc.swarm, sc.dimensions, np.random.default_rng(init_ss))
        self.n = len(positions)
        velocities = (
            np.asarray(sc.swarm.velocities, dtype=float).reshape(-1, 3)
            if sc.swarm.velocities is not None
            else np.zeros_like(positions)
        )
        if self.planar:
            velocities[:, 2] = 0.0
        self.altitude = positions[:, 2].copy()
        self.state = VehicleState(positions, velocities, np.zeros_like(positions))
        self.vehicle = make_vehicle(sc.swarm.vehicle, self.n)
        self.search = CellListSearch()
        self._sense_rng = np.random.default_rng(sense_ss)
        self._radio_rng = np.random.default_rng(radio_ss)
        self.step_index = 0
        self.time = 0.0
        self.modes = np.zeros(self.n, dtype=np.int8)
        self.phase_seconds = dict.fromkeys(PHASES, 0.0)
        self._reset_onboard()
        if sc.swarm.settle > 0:
            self._settle(sc.swarm.settle)
        self.interferers = Interferers(
            list(sc.interferers),
            sc.swarm.vehicle.max_speed,
            sc.swarm.vehicle.max_acceleration,
            self.state.position.mean(axis=0),
        )

    # -- set-up -----------------------------------------------------------------------------
    def _reset_onboard(self) -> None:
        sc = self.scenario
        if self.engine == "batch":
            self.controllers = []
            self.batch = BatchController(self.n, sc.params, sc.controller, events=self.events)
            radio_cls: type[Radio] | type[ArrayRadio] = ArrayRadio
        else:
            self.controllers = [SwarmController(k, sc.params, sc.controller) for k in range(self.n)]
            radio_cls = Radio
        self.sensing = Sensing(
            sc.sensing,
            sc.params.neighbor_radius,
            self.dt,
            self._sense_rng,
            planar=self.planar,
            search=self.search,
        )
        self.radio = radio_cls(
            sc.radio, self.n, sc.params.neighbor_radius, self.dt, self._radio_rng, self.search
        )

    def _settle(self, duration: float) -> None:
        """Flock without interferers for ``duration`` s, then restart clock and onboard state."""
        steps = round(duration / self.dt)
        none = np.zeros((0, 3))
        for _ in range(steps):
            obs = self.sensing.observe(self.time, self.state.position, self.state.velocity, none)
            refs, _, messages, _ = self._decide(obs, self.radio.deliver(self.step_index))
            self.radio.send(self.step_index, self.state.position, messages)
            self._act(refs, frozen=False)
            self.step_index += 1
            self.time = self.step_index * self.dt
        self.step_index, self.time = 0, 0.0
        if self.scenario.swarm.frozen:
            self.state = VehicleState(
                self.state.position, np.zeros((self.n, 3)), np.zeros((self.n, 3))
            )
        self._reset_onboard()

    # -- one control step ---------------------------------------------------------------------
    def _decide(self, obs: Observations, inbox: Any) -> tuple[Array, NDArray[np.int8], Any, Any]:
        """Every agent's onboard controller: desired positions, modes, messages, events.

        Batch engine: ``inbox`` an :class:`~shoal.radio.Inbox`, messages a
        :class:`~shoal.radio.MessageBatch`, events :class:`~shoal.batch.ProtocolEvents`.
        Reference: a dict of lists of :class:`~shoal.protocol.Message`, a list of messages,
        a list of ``(agent, ProtocolEvent)``.
        """
        pos, vel = self.state.position, self.state.velocity
        if self.engine == "batch":
            out = self.batch.step(pos, vel, obs, inbox)
            return out.desired_positions, out.modes, out.messages, out.events
        refs = np.empty((self.n, 3))
        modes = np.empty(self.n, dtype=np.int8)
        outgoing = []
        events = []
        for j, (ctrl, perception) in enumerate(
            zip(self.controllers, obs.perceptions(), strict=True)
        ):
            out = ctrl.step(Odometry(pos[j], vel[j]), perception, inbox.get(j, []))
            refs[j] = out.desired_position
            modes[j] = out.mode
            outgoing.extend(out.messages)
            events.extend((j, e) for e in out.events)
        return refs, modes, outgoing, events

    def _act(self, refs: Array, frozen: bool) -> None:
        if frozen:
            return
        if self.planar:
            refs = refs.copy()
            refs[:, 2] = self.altitude
        self.vehicle.set_reference(self.state, refs, self.dt)
        self.state = self.vehicle.advance(
            self.state,
            self.scenario.timing.physics_dt,
            self.substeps,
            self.altitude if self.planar else None,
        )

    def _reacting(self, obs: Observations) -> bool:
        """Does some member's sensing react to an interferer now (for t_d, NOTES.md)?

        Both tests are monotone in the distance (kappa does not increase with it), so the
        closest perceived interferer decides.
        """
        if len(obs.interferer_rel) == 0:
            return False
        p = self.scenario.params
        ctrl = self.scenario.controller
        closest = forces._min_row_norm(np.ascontiguousarray(obs.interferer_rel, dtype=float))
        if ctrl.evasion:
            return bool(closest < p.escape.d_e1)
        if ctrl.interferer_as_obstacle:
            sep = ctrl.obstacle_separation or p.separation
            return bool(forces.separation_magnitude(closest, p, sep) > 0)
        return False

    def step(self) -> dict[str, Any]:
        """Advance one control step; return what the recorder needs about it.

        Wall time per phase accumulates in :attr:`phase_seconds` (``sense``,
        ``communicate``, ``decide``, ``act``; the recorder adds ``record``).
        """
        sc = self.scenario
        clock = _time.perf_counter
        spent = self.phase_seconds
        t, k = self.time, self.step_index
        t0 = clock()
        ipos = self.interferers.state.position
        obs = self.sensing.observe(t, self.state.position, self.state.velocity, ipos)
        reacting = self._reacting(obs)
        t1 = clock()
        inbox = self.radio.deliver(k)
        t2 = clock()
        refs, modes, outgoing, proto_events = self._decide(obs, inbox)
        t3 = clock()
        self.radio.send(k, self.state.position, outgoing)
        t4 = clock()
        record = {
            "time": t,
            "step": k,
            "positions": self.state.position.copy(),
            "velocities": self.state.velocity.copy(),
            "modes": modes,
            "old_modes": self.modes,
            "interferer_positions": ipos.copy(),
            "interferer_velocities": self.interferers.state.velocity.copy(),
            "reacting": reacting,
            "inbox": inbox,
            "outgoing": outgoing,
            "protocol_events": proto_events,
            "observations": obs,
        }
        self.modes = modes
        t5 = clock()
        self._act(refs, frozen=sc.swarm.frozen)
        self.interferers.command(t, self.state.position)
        self.interferers.advance(sc.timing.physics_dt, self.substeps)
        self.step_index += 1
        self.time = self.step_index * self.dt
        t6 = clock()
        spent["sense"] += t1 - t0
        spent["communicate"] += (t2 - t1) + (t4 - t3)
        spent["decide"] += t3 - t2
        spent["act"] += t6 - t5
        spent["record"] += t5 - t4
        return record


# -- running and recording ----------------------------------------------------------------------
class _Recorder:
    def __init__(self, sim: Simulation, out_dir: Path | None) -> None:
        sc = sim.scenario
        self.sim = sim
        self.out_dir = out_dir
        self.every = sc.record.every
        self.metrics = MetricsAccumulator(
            MetricsConfig(
                d_e1=sc.params.escape.d_e1,
                body_radius=sc.swarm.body_radius,
                group_radius=sc.params.neighbor_radius,
                control_period=sim.dt,
            ),
            sim.n,
            search=sim.search,  # its cache holds this step's pairs already
        )
        self.writers: dict[str, TableWriter] = {}
        if out_dir is not None:
            rows = sc.record.batch_rows
            self.writers["agents"] = TableWriter(out_dir / "agents.parquet", AGENT_SCHEMA, rows)
            self.writers["interferers"] = TableWriter(
                out_dir / "interferers.parquet", INTERFERER_SCHEMA, rows
            )
            if sc.record.events:
                self.writers["events"] = TableWriter(out_dir / "events.parquet", EVENT_SCHEMA, rows)
        self.detected = np.zeros((sim.n, len(sc.interferers)), dtype=bool)

    def add(self, rec: dict[str, Any]) -> None:
        start = _time.perf_counter()
        try:
            self._add(rec)
        finally:
            self.sim.phase_seconds["record"] += _time.perf_counter() - start

    def _add(self, rec: dict[str, Any]) -> None:
        t, k = rec["time"], rec["step"]
        self.metrics.update(
            k,
            t,
            rec["positions"],
            rec["velocities"],
            rec["modes"],
            rec["interferer_positions"],
            rec["reacting"],
            check=False,  # the simulator's own arrays
        )
        if not self.writers:
            return
        if k % self.every == 0:
            self._states(
                "agents", "agent", t, k, rec["positions"], rec["velocities"], mode=rec["modes"]
            )
            self._states(
                "interferers",
                "interferer",
                t,
                k,
                rec["interferer_positions"],
                rec["interferer_velocities"],
            )
        if "events" in self.writers:
            self._events(rec)

    def _states(self, table: str, id_col: str, t: float, k: int, pos, vel, **extra) -> None:
        n = len(pos)
        self.writers[table].append(
            time=np.full(n, t),
            step=np.full(n, k),
            **{id_col: np.arange(n)},
            x=pos[:, 0],
            y=pos[:, 1],
            z=pos[:, 2],
            vx=vel[:, 0],
            vy=vel[:, 1],
            vz=vel[:, 2],
            **extra,
        )

    def _events(self, rec: dict[str, Any]) -> None:
        t, k = rec["time"], rec["step"]
        groups: list[tuple[str | NDArray, NDArray, NDArray, NDArray, NDArray, NDArray]] = []

        def add(kind, agent, other, origin, ts, present) -> None:
            if len(agent):
                groups.append((kind, agent, other, origin, ts, present))

        def full(value: float | int | bool, like: NDArray, dtype: Any = None) -> NDArray:
            return np.full(len(like), value, dtype=dtype)

        modes, old = rec["modes"], rec["old_modes"]
        changed = np.flatnonzero(modes != old)
        add("mode", changed, modes[changed], old[changed], full(math.nan, changed),
            full(False, changed))  # fmt: skip
        obs: Observations = rec["observations"]
        d_e1 = self.sim.scenario.params.escape.d_e1
        now = np.zeros_like(self.detected)
        if len(obs.interferer_rel):
            close = np.linalg.norm(obs.interferer_rel, axis=1) < d_e1
            now[obs.interferer_owner[close], obs.interferer_id[close]] = True
        a, r = np.nonzero(now & ~self.detected)
        add("detect", a, r, full(-1, a), full(math.nan, a), full(True, a))
        a, r = np.nonzero(~now & self.detected)
        add("lose", a, r, full(-1, a), full(math.nan, a), full(False, a))
        self.detected = now

        out = rec["outgoing"]
        sent = out if isinstance(out, MessageBatch) else MessageBatch.from_messages(out)
        add("send", sent.sender, full(-1, sent.sender), sent.origin, sent.timestamp, sent.present)
        pe = rec["protocol_events"]
        if isinstance(pe, ProtocolEvents):
            kinds = np.asarray(EVENT_KINDS, dtype=object)[pe.kind]
            add(kinds, pe.agent, full(-1, pe.agent), pe.origin, pe.timestamp, full(False, pe.agent))
        elif pe:
            agent = np.array([x for x, _ in pe])
            add(
                np.array([e.kind for _, e in pe], dtype=object),
                agent,
                full(-1, agent),
                np.array([e.origin for _, e in pe]),
                np.array([e.timestamp for _, e in pe], dtype=float),
                full(False, agent),
            )
        inbox = rec["inbox"]
        if isinstance(inbox, Inbox):
            got = inbox.messages
            receivers = inbox.receivers()
        else:
            got = MessageBatch.from_messages([m for msgs in inbox.values() for m in msgs])
            receivers = np.repeat(
                np.fromiter(inbox.keys(), dtype=np.int64, count=len(inbox)),
                [len(v) for v in inbox.values()],
            )
        add("deliver", receivers, got.sender, got.origin, got.timestamp, got.present)
        if not groups:
            return
        kind = np.concatenate(
            [g[0] if isinstance(g[0], np.ndarray) else full(g[0], g[1], object) for g in groups]
        )
        n = len(kind)
        self.writers["events"].append(
            time=np.full(n, t),
            step=np.full(n, k),
            kind=kind,
            agent=np.concatenate([g[1] for g in groups]),
            other=np.concatenate([g[2] for g in groups]),
            origin=np.concatenate([g[3] for g in groups]),
            timestamp=np.concatenate([g[4] for g in groups]).astype(float),
            present=np.concatenate([g[5] for g in groups]).astype(bool),
        )

    def close(self) -> None:
        for w in self.writers.values():
            w.close()


def run(
    scenario: Scenario,
    out_dir: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> RunResult:
    """Run ``scenario`` for its duration; write the run folder if ``out_dir`` is given.

    If interrupted (Ctrl-C), everything recorded so far is flushed and ``metrics.json`` says
    ``"status": "interrupted"``; the exception is then re-raised.
    """
    start = _time.perf_counter()
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "scenario.yaml").write_text(
            f"# resolved by shoal {__version__}\n" + scenario.to_yaml()
        )
    sim = Simulation(scenario, events=out is not None and scenario.record.events)
    recorder = _Recorder(sim, out)
    steps = round(scenario.duration / sim.dt)
    status = "complete"
    try:
        for k in range(steps):
            recorder.add(sim.step())
            if progress is not None:
                progress(k + 1, steps)
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    finally:
        recorder.close()
        summary = recorder.metrics.summary()
        series = recorder.metrics.timeseries()
        meta = {
            "status": status,
            "shoal_version": __version__,
            "scenario": scenario.name,
            "seed": scenario.seed,
            "steps_run": sim.step_index,
            "wall_time_s": _time.perf_counter() - start,
            "messages_sent": sim.radio.sent,
            "messages_delivered": sim.radio.delivered,
            "messages_dropped": sim.radio.dropped,
        }
        if out is not None:
            _write_outputs(out, summary, series, meta)
    return RunResult(
        scenario=scenario,
        metrics={**summary, **meta},
        timeseries=series,
        out_dir=out,
        status=status,
        final_positions=sim.state.position.copy(),
        final_modes=sim.modes.copy(),
        wall_time=meta["wall_time_s"],
    )


def _json_safe(value: Any) -> Any:
    if isinstance(value, float | np.floating):
        v = float(value)
        return None if math.isnan(v) or math.isinf(v) else v
    if isinstance(value, np.integer):
        return int(value)
    return value


def _write_outputs(out: Path, summary: dict, series: dict, meta: dict) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    if series and len(next(iter(series.values()))):
        pq.write_table(
            pa.table({k: np.asarray(v) for k, v in series.items()}), out / "timeseries.parquet"
        )
    doc = {**meta, "metrics": {k: _json_safe(v) for k, v in summary.items()}}
    (out / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
