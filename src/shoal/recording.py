"""Streaming Parquet output of a run: memory stays flat however long the run is.

A run folder holds (schemas in ``docs/outputs.md``):

* ``agents.parquet``: one row per recorded control step and agent: ``time`` (s), ``step``,
  ``agent``, ``x, y, z`` (m), ``vx, vy, vz`` (m/s), ``mode`` (0 Normal, 1 Active, 2 Passive);
* ``interferers.parquet``: the same per interferer, without ``mode``;
* ``events.parquet``: ``time, step, kind, agent, other, origin, timestamp, present`` with
  ``kind`` one of ``mode`` (``other`` = new mode, ``origin`` = old mode), ``detect`` /
  ``lose`` (``other`` = interferer), ``send`` (``agent`` = sender), ``deliver`` (``agent`` =
  receiver, ``other`` = sender), and the protocol's own ``stored``, ``refreshed``,
  ``cleared``, ``discarded``, ``expired``, ``resent_clear`` (``agent`` = the deciding agent);
* ``timeseries.parquet``: the per-step metric series of :mod:`shoal.metrics`;
* ``metrics.json`` and ``scenario.yaml`` (written by :mod:`shoal.simulate`).

The simulator hands the :class:`Recorder` one :class:`StepRecord` per control step; the
recorder feeds the metrics (:mod:`shoal.metrics`) and, with a run folder, appends the tables.
Rows are buffered and written as row groups of ``batch_rows``; :meth:`TableWriter.close`
flushes what is left, so an interrupted run keeps everything recorded up to the interruption.

The recorder reads the world's ground truth (it is the world's record, not the onboard
software's); nothing here feeds back into the simulation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from shoal.boundary import Decision, Inbox, Observations
from shoal.metrics import METRICS, Metric, MetricsAccumulator, MetricsConfig
from shoal.neighbors import NeighborSearch
from shoal.scenario import Scenario

__all__ = [
    "AGENT_SCHEMA",
    "EVENT_SCHEMA",
    "INTERFERER_SCHEMA",
    "Recorder",
    "StepRecord",
    "TableWriter",
]

_STATE = [
    ("time", pa.float64()),
    ("step", pa.int64()),
    ("x", pa.float64()),
    ("y", pa.float64()),
    ("z", pa.float64()),
    ("vx", pa.float64()),
    ("vy", pa.float64()),
    ("vz", pa.float64()),
]
AGENT_SCHEMA = pa.schema([*_STATE[:2], ("agent", pa.int32()), *_STATE[2:], ("mode", pa.int8())])
INTERFERER_SCHEMA = pa.schema([*_STATE[:2], ("interferer", pa.int32()), *_STATE[2:]])
EVENT_SCHEMA = pa.schema(
    [
        ("time", pa.float64()),
        ("step", pa.int64()),
        ("kind", pa.string()),
        ("agent", pa.int32()),
        ("other", pa.int32()),
        ("origin", pa.int32()),
        ("timestamp", pa.float64()),
        ("present", pa.bool_()),
    ]
)


class TableWriter:
    """Append column batches to one Parquet file, writing a row group every ``batch_rows``."""

    def __init__(self, path: Path, schema: pa.Schema, batch_rows: int = 200_000) -> None:
        self.path = Path(path)
        self.schema = schema
        self.batch_rows = batch_rows
        self._writer: pq.ParquetWriter | None = pq.ParquetWriter(self.path, schema)
        self._chunks: list[dict[str, np.ndarray]] = []
        self._rows = 0
        self.rows_written = 0

    def append(self, **columns: np.ndarray) -> None:
        n = len(next(iter(columns.values())))
        if n == 0:
            return
        self._chunks.append(columns)
        self._rows += n
        if self._rows >= self.batch_rows:
            self.flush()

    def flush(self) -> None:
        if not self._chunks or self._writer is None:
            return
        arrays = []
        for field in self.schema:
            col = np.concatenate([np.asarray(c[field.name]) for c in self._chunks])
            arrays.append(pa.array(col, type=field.type))
        self._writer.write_table(pa.Table.from_arrays(arrays, schema=self.schema))
        self.rows_written += self._rows
        self._chunks, self._rows = [], 0

    def close(self) -> None:
        self.flush()
        if self._writer is not None:
            self._writer.close()
            self._writer = None


@dataclass(frozen=True)
class StepRecord:
    """What happened at one control step: the world at the step's start, what the agents
    sensed, received and decided. Arrays are the step's own (copies where the world moves on).

    ``time`` s, ``step`` the control step; ``positions``, ``velocities`` (N, 3) m, m/s, true;
    ``modes`` (N,) int8 decided at this step, ``old_modes`` those of the step before;
    ``interferer_positions``, ``interferer_velocities`` (M, 3) m, m/s, true; ``reacting``
    whether some member's sensing reacts to an interferer (for t_d); ``observations``,
    ``inbox``, ``decision`` the onboard inputs and outputs of the step.
    """

    time: float
    step: int
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    modes: NDArray[np.int8]
    old_modes: NDArray[np.int8]
    interferer_positions: NDArray[np.float64]
    interferer_velocities: NDArray[np.float64]
    reacting: bool
    observations: Observations
    inbox: Inbox
    decision: Decision


class Recorder:
    """The record phase: metrics every step and, with ``out_dir``, the run folder's tables.

    ``search``: the simulator's neighbour search (its cache already holds this step's pairs).
    ``events``: whether to write ``events.parquet`` (also needs ``scenario.record.events``).
    """

    def __init__(
        self,
        scenario: Scenario,
        n_agents: int,
        control_period: float,
        search: NeighborSearch,
        out_dir: Path | None,
        events: bool = True,
    ) -> None:
        sc = self.scenario = scenario
        self.every = sc.record.every
        self.d_e1 = sc.params.escape.d_e1
        config = MetricsConfig(
            d_e1=sc.params.escape.d_e1,
            body_radius=sc.swarm.body_radius,
            group_radius=sc.params.neighbor_radius,
            control_period=control_period,
        )
        self.metrics = MetricsAccumulator(config, n_agents, search=search)
        self.plugins: list[Metric] = [METRICS[name](n_agents, config) for name in sc.record.metrics]
        self._plugin_rows: list[list[tuple[Any, ...]]] = [[] for _ in self.plugins]
        self.writers: dict[str, TableWriter] = {}
        if out_dir is not None:
            rows = sc.record.batch_rows
            self.writers["agents"] = TableWriter(out_dir / "agents.parquet", AGENT_SCHEMA, rows)
            self.writers["interferers"] = TableWriter(
                out_dir / "interferers.parquet", INTERFERER_SCHEMA, rows
            )
            if sc.record.events and events:
                self.writers["events"] = TableWriter(out_dir / "events.parquet", EVENT_SCHEMA, rows)
        self.detected = np.zeros((n_agents, len(sc.interferers)), dtype=bool)

    def add(self, rec: StepRecord) -> None:
        """Record one step."""
        self.metrics.update(
            rec.step, rec.time, rec.positions, rec.velocities, rec.modes,
            rec.interferer_positions, rec.reacting,
            check=False,  # the simulator's own arrays
        )  # fmt: skip
        for metric, rows in zip(self.plugins, self._plugin_rows, strict=True):
            rows.append(metric.update(rec))
        if not self.writers:
            return
        if rec.step % self.every == 0:
            self._states(
                "agents", "agent", rec.time, rec.step, rec.positions, rec.velocities,
                mode=rec.modes,
            )  # fmt: skip
            self._states(
                "interferers", "interferer", rec.time, rec.step, rec.interferer_positions,
                rec.interferer_velocities,
            )  # fmt: skip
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

    def _events(self, rec: StepRecord) -> None:
        groups: list[tuple[str | NDArray, NDArray, NDArray, NDArray, NDArray, NDArray]] = []

        def add(kind, agent, other, origin, ts, present) -> None:
            if len(agent):
                groups.append((kind, agent, other, origin, ts, present))

        def full(value: float | int | bool, like: NDArray, dtype: Any = None) -> NDArray:
            return np.full(len(like), value, dtype=dtype)

        modes, old = rec.modes, rec.old_modes
        changed = np.flatnonzero(modes != old)
        add("mode", changed, modes[changed], old[changed], full(math.nan, changed),
            full(False, changed))  # fmt: skip
        obs = rec.observations
        now = np.zeros_like(self.detected)
        if len(obs.interferer_rel):
            close = np.linalg.norm(obs.interferer_rel, axis=1) < self.d_e1
            now[obs.interferer_owner[close], obs.interferer_id[close]] = True
        a, r = np.nonzero(now & ~self.detected)
        add("detect", a, r, full(-1, a), full(math.nan, a), full(True, a))
        a, r = np.nonzero(~now & self.detected)
        add("lose", a, r, full(-1, a), full(math.nan, a), full(False, a))
        self.detected = now

        sent = rec.decision.messages
        add("send", sent.sender, full(-1, sent.sender), sent.origin, sent.timestamp, sent.present)
        pe = rec.decision.events
        none = full(-1, pe.agent)
        add(pe.kinds(), pe.agent, none, pe.origin, pe.timestamp, full(False, pe.agent))
        got = rec.inbox.messages
        add("deliver", rec.inbox.receivers(), got.sender, got.origin, got.timestamp, got.present)
        if not groups:
            return
        kind = np.concatenate(
            [g[0] if isinstance(g[0], np.ndarray) else full(g[0], g[1], object) for g in groups]
        )
        n = len(kind)
        self.writers["events"].append(
            time=np.full(n, rec.time),
            step=np.full(n, rec.step),
            kind=kind,
            agent=np.concatenate([g[1] for g in groups]),
            other=np.concatenate([g[2] for g in groups]),
            origin=np.concatenate([g[3] for g in groups]),
            timestamp=np.concatenate([g[4] for g in groups]).astype(float),
            present=np.concatenate([g[5] for g in groups]).astype(bool),
        )

    def timeseries(self) -> dict[str, NDArray[Any]]:
        """Every per-step series: the built-in ones, then each plug-in metric's."""
        out = self.metrics.timeseries()
        for metric, rows in zip(self.plugins, self._plugin_rows, strict=True):
            for k, (name, dtype) in enumerate(metric.series.items()):
                out[name] = np.array([r[k] for r in rows], dtype=dtype)
        return out

    def summary(self) -> dict[str, Any]:
        """The run summary: the built-in values, then each plug-in metric's."""
        out = self.metrics.summary()
        if self.plugins:
            series = self.timeseries()
            for metric in self.plugins:
                out.update(metric.summary(series))
        return out

    def close(self) -> None:
        for w in self.writers.values():
            w.close()
