"""The record of a run: the step record, and run-folder tables that survive any stop.

A run folder holds (schemas in ``docs/outputs.md``):

* ``agents.parquet/``: one row per recorded control step and agent: ``time`` (s), ``step``,
  ``agent``, ``x, y, z`` (m), ``vx, vy, vz`` (m/s), ``mode`` (0 Normal, 1 Active, 2 Passive);
* ``interferers.parquet/``: the same per interferer, without ``mode``;
* ``events.parquet/``: ``time, step, kind, agent, other, origin, timestamp, present`` with
  ``kind`` one of ``mode`` (``other`` = new mode, ``origin`` = old mode), ``detect`` /
  ``lose`` (``other`` = interferer), ``send`` (``agent`` = sender), ``deliver`` (``agent`` =
  receiver, ``other`` = sender), and the protocol's own ``stored``, ``refreshed``,
  ``cleared``, ``discarded``, ``expired``, ``resent_clear`` (``agent`` = the deciding agent);
* ``timeseries.parquet/``: the per-step metric series of :mod:`shoal.sim.metrics`;
* ``progress.json``: how many control steps every table holds completely;
* ``metrics.json``, ``scenario.yaml`` and ``checkpoint.pkl`` (written by
  :mod:`shoal.sim.simulate`).

Each table is a folder of Parquet part files (``part-000000.parquet``, ...), which any
Parquet reader opens as one dataset. The simulator hands the :class:`Recorder` one
:class:`StepRecord` per control step; the recorder buffers rows and, every
``record.chunk_steps`` steps or when a buffer reaches ``record.batch_rows`` rows, writes one
part of *every* table, each under a temporary name renamed into place once whole, and then
``progress.json`` (also renamed into place). The event log's parts hold at most
``record.batch_rows`` rows: a step with more (an alarm flood's deliveries and the protocol's
verdicts on them, over a million rows a step at N = 10,000) is made and written in slices, a
part whenever the buffer fills, so memory stays bounded by ``record.batch_rows`` rows however
many a step has; ``progress.json`` still comes only after a step, so those parts hold rows of
steps it does not yet count, which :func:`read_table` leaves out and a resumed run rewrites.
So whatever stops the process (a signal, a kill,
a full disk), every part on disk is whole, and the tables cut at ``progress.json``'s step are
consistent with each other: :func:`read_table` reads them so. ``progress.json`` is synced to
disk (``fsync``) at most every :data:`SYNC_SECONDS` of wall time and when the recorder closes,
not at every part: a sync costs tens of milliseconds on a shared disk, as much as a hundred
control steps of a small swarm; a crash of the machine itself can so cost the last seconds of
progress, never a whole part's consistency.

The recorder reads the world's ground truth (it is the world's record, not the onboard
software's); nothing here feeds back into the simulation.
"""

from __future__ import annotations

import errno
import itertools
import json
import math
import os
import re
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from shoal.sim.metrics import METRICS, SERIES, Metric, MetricsAccumulator, MetricsConfig
from shoal.sim.metrics.base import StepRecord
from shoal.sim.scenario import Scenario
from shoal.world.neighbors import NeighborSearch

__all__ = [
    "AGENT_SCHEMA",
    "EVENT_SCHEMA",
    "INTERFERER_SCHEMA",
    "TABLES",
    "PartWriter",
    "Recorder",
    "StepRecord",
    "read_table",
    "staged_output",
    "verify_tables",
    "write_atomic",
]

#: The tables of a run folder, each a folder ``<name>.parquet/`` of part files.
TABLES = ("agents", "interferers", "events", "timeseries")
PROGRESS = "progress.json"
#: the most wall time (s) between two syncs of ``progress.json`` to disk
SYNC_SECONDS = 10.0
#: The name of a part file shoal writes.
PART = re.compile(r"part-(\d{6})\.parquet")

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
#: One row per sent message that shares an interferer position (scenarios with sensing.gnss):
#: the sender, the alarm's origin and timestamp, and the shared position (m, common frame).
SHARED_SCHEMA = pa.schema(
    [
        ("time", pa.float64()),
        ("step", pa.int64()),
        ("agent", pa.int32()),
        ("origin", pa.int32()),
        ("timestamp", pa.float64()),
        ("x", pa.float64()),
        ("y", pa.float64()),
        ("z", pa.float64()),
    ]
)
SCHEMAS = {
    "agents": AGENT_SCHEMA,
    "interferers": INTERFERER_SCHEMA,
    "events": EVENT_SCHEMA,
    "shared": SHARED_SCHEMA,
}


#: The unit of each column that has one (Parquet field metadata ``unit``).
UNITS = {
    "time": "s", "timestamp": "s", "x": "m", "y": "m", "z": "m",
    "vx": "m/s", "vy": "m/s", "vz": "m/s",
    "min_agent_distance": "m", "mean_nn_distance": "m", "max_nn_distance": "m",
    "min_interferer_distance": "m", "mean_interferer_distance": "m",
    "n_normal": "agents", "n_active": "agents", "n_passive": "agents", "order": "1",
}  # fmt: skip


def described(schema: pa.Schema) -> pa.Schema:
    """``schema`` with each column's unit (field metadata ``unit``, from :data:`UNITS`) and
    the writing shoal version (schema metadata ``shoal_version``). Readers that ignore
    metadata see the same table."""
    from shoal import __version__

    fields = [f.with_metadata({"unit": UNITS[f.name]}) if f.name in UNITS else f for f in schema]
    return pa.schema(fields, metadata={"shoal_version": __version__})


_TEMPORARIES = itertools.count()  # write_atomic's temporary names within a process


def write_atomic(
    path: Path, data: bytes | Callable[[BinaryIO], object], sync: bool = True
) -> None:
    """Write ``data`` to ``path`` whole or not at all: into a temporary file beside it (a name
    no other writer gets, ``.NAME.<pid>-<count>.tmp``), flushed
    to disk (``sync``: ``fsync``, which on a shared or network disk can take tens of
    milliseconds), then renamed over ``path`` (a rename within a folder is atomic). ``data``
    is the bytes, or a function that writes them into the open file (so that large contents,
    such as a checkpoint's pickle, are streamed and not first built whole in memory);
    whatever it raises leaves ``path`` as it was and is raised again. Without ``sync`` the
    file is as whole after any stop of the process (the rename happens after the last write),
    but not guaranteed after a crash of the machine."""
    path = Path(path)
    while True:  # the permissions open() gives (the umask's), unlike mkstemp's 0600
        tmp = path.with_name(f".{path.name}.{os.getpid()}-{next(_TEMPORARIES)}.tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            break
        except FileExistsError:  # left by a killed process of the same pid: take the next
            continue
    try:
        with open(fd, "wb") as fh:
            if callable(data):
                data(fh)
            else:
                fh.write(data)
            fh.flush()
            if sync:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:  # a full disk, a signal: no half-written file stays behind
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def staged_output(path: str | Path) -> Iterator[Path]:
    """A private place to write ``path`` (a file or a folder, e.g. a ROS 2 bag) whole: yields
    ``STAGE/NAME``, ``STAGE`` a new folder beside ``path`` of a name no other writer gets
    (``.NAME.<random letters>.tmp``, :func:`tempfile.mkdtemp`); when the block ends without
    an error, what it wrote there is renamed into place (an earlier ``path`` is moved aside
    and removed, so a reader sees the old output or the new one, never a mix); ``STAGE`` is
    removed whatever happened. Two processes writing the same output at once never touch
    each other's files: the last to finish leaves its whole output."""
    import shutil
    import tempfile

    path = Path(path)
    stage = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        made = stage / path.name
        yield made
        for aside in range(8):  # another writer may place its output between two tries
            try:
                os.replace(made, path)
                break
            except OSError as err:  # a folder over a folder, or file and folder crossed
                if err.errno not in (errno.ENOTEMPTY, errno.EEXIST, errno.EISDIR, errno.ENOTDIR):
                    raise
                try:
                    os.replace(path, stage / f".old-{aside}")
                except FileNotFoundError:
                    pass
        else:
            os.replace(made, path)  # the last try: its error is the one raised
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _owned(values: Any) -> Any:
    """``values`` as an array of its own (a copy of a view, which would keep its base)."""
    if isinstance(values, np.ndarray) and values.base is not None:
        return values.copy()
    return values


def _dictionary_columns(schema: pa.Schema) -> list[str]:
    """The columns worth Parquet's dictionary encoding: those of few distinct values in a part
    (the time, integers, flags, names), not the measured floats (positions, velocities,
    distances: nearly all distinct, a dictionary makes a part larger and its write about three
    times slower)."""
    return [f.name for f in schema if f.name == "time" or not pa.types.is_floating(f.type)]


class PartWriter:
    """One table as a folder of Parquet part files: rows are buffered by :meth:`append` and
    written as one whole part by :meth:`flush` (temporary name, then renamed into place).

    ``max_rows``: the most rows a part holds and the buffer keeps. An :meth:`append` that
    fills the buffer to it writes that part at once, in the middle of the rows it was handed
    if need be, and buffers the rest (copied, so that no larger array stays referenced); the
    rows are the same, in the same order, as one part of them all would hold. None: a part
    is whatever was buffered when :meth:`flush` came."""

    def __init__(self, folder: Path, schema: pa.Schema, max_rows: int | None = None) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.schema = described(schema)
        self.max_rows = max_rows
        self.parts = 0  #: parts written
        self.part_rows: list[int] = []  #: rows of each part written
        self.rows_written = 0
        self._chunks: list[dict[str, np.ndarray]] = []
        self.rows_buffered = 0
        self.rows_pending = 0  #: rows appended since the last :meth:`flush`, written or not

    def append(self, **columns: np.ndarray) -> None:
        n = len(next(iter(columns.values())))
        if n == 0:
            return
        self.rows_pending = getattr(self, "rows_pending", self.rows_buffered) + n
        cap = getattr(self, "max_rows", None)  # None: a checkpoint of an older shoal
        if cap is None:
            self._chunks.append(columns)
            self.rows_buffered += n
            return
        start = 0
        while start < n:
            take = min(n - start, cap - self.rows_buffered)
            piece = {k: v[start : start + take] for k, v in columns.items()}
            start += take
            if self.rows_buffered + take < cap:  # rows that stay: no view of a larger array
                piece = {k: _owned(v) for k, v in piece.items()}
            self._chunks.append(piece)
            self.rows_buffered += take
            if self.rows_buffered >= cap:
                self._write_part()

    def flush(self) -> None:
        """Write the buffered rows as the next part (nothing when none are buffered)."""
        self._write_part()
        self.rows_pending = 0

    def _write_part(self) -> None:
        if not self._chunks:
            return
        arrays = []
        for field in self.schema:
            col = np.concatenate([np.asarray(c[field.name]) for c in self._chunks])
            arrays.append(pa.array(col, type=field.type))
        path = self.folder / f"part-{self.parts:06d}.parquet"
        tmp = path.with_name(f".{path.name}.tmp")
        pq.write_table(
            pa.Table.from_arrays(arrays, schema=self.schema), tmp,
            use_dictionary=_dictionary_columns(self.schema),
        )  # fmt: skip
        os.replace(tmp, path)
        self.parts += 1
        self.part_rows.append(self.rows_buffered)
        self.rows_written += self.rows_buffered
        self._chunks, self.rows_buffered = [], 0

    def drop_parts_from(self, index: int) -> None:
        """Delete the parts numbered ``index`` and above, and any temporary file (a resumed
        run rewrites them)."""
        for f in self.folder.iterdir():
            name = f.name
            match = PART.fullmatch(name)
            if name.startswith(".") and name.endswith(".tmp"):
                f.unlink()
            elif match is not None and int(match.group(1)) >= index:
                f.unlink()
        self.parts = index
        rows = getattr(self, "part_rows", None)  # None: a checkpoint of an older shoal
        if rows is not None:
            del rows[index:]


def read_table(run_dir: str | Path, name: str) -> pa.Table:
    """Table ``name`` of a run folder (one of :data:`TABLES`, or ``shared``: empty for a run
    without sensing.gnss), cut at the last step every table holds completely
    (``progress.json``): what a stopped run left is read consistently.
    A run folder of single Parquet files (older shoal versions) is read as it is."""
    run_dir = Path(run_dir)
    path = run_dir / f"{name}.parquet"
    if path.is_file():
        return pq.read_table(path)
    if not path.is_dir():
        if name == "shared" and (run_dir / "scenario.yaml").is_file():
            return SHARED_SCHEMA.empty_table()  # a run that shares no positions
        raise FileNotFoundError(f"{run_dir}: no {name}.parquet (is it a run folder?)")
    parts = sorted(p for p in path.iterdir() if PART.fullmatch(p.name))
    schema = SCHEMAS.get(name)
    if not parts:
        if schema is None and name == "timeseries":  # a run stopped before its first part
            schema = pa.schema(
                [(k, pa.from_numpy_dtype(np.dtype(dt))) for k, dt in SERIES.items()]
            )
        if schema is None:
            raise FileNotFoundError(f"{path}: no part written yet")
        return schema.empty_table()
    table = pa.concat_tables([pq.read_table(p) for p in parts])
    progress = run_dir / PROGRESS
    if progress.exists() or progress.is_symlink():
        done = _steps_complete(progress)
        step = table.column("step").to_numpy()
        if step.size and step.max() >= done:
            table = table.filter(pa.array(step < done))
    return table


#: Largest ``progress.json`` read, bytes.
MAX_PROGRESS_BYTES = 16 * 1024 * 1024


def read_progress(path: Path) -> dict[str, Any]:
    """A run folder's ``progress.json`` (bounded read, a mapping with an integer
    ``steps_complete`` >= 0); raises :class:`~shoal.onboard.params.ParamsError` naming it."""
    from shoal.inputs import flat, load_json_file
    from shoal.onboard.params import ParamsError

    doc = load_json_file(path, "run's progress", limit=MAX_PROGRESS_BYTES)
    done = doc.get("steps_complete")
    if type(done) is not int or done < 0:
        raise ParamsError(
            f"{flat(str(path), 160)}: steps_complete {done!r} is not a step count"
        )
    return doc


def _steps_complete(path: Path) -> int:
    return int(read_progress(path)["steps_complete"])


def verify_tables(
    run_dir: str | Path, parts: dict[str, list[int] | int] | None = None, steps: int | None = None
) -> str | None:
    """Why the tables of a run folder do not hold what they claim (one line), or None.

    ``parts``: table -> the row count of each part that must be there (or just the number
    of parts), as a resumed recorder knows them; default: what ``progress.json`` says. Each
    such part must exist, be a whole Parquet file (its footer readable) with that row count
    and its table's columns; a file in a table folder that is not a part shoal writes is a
    problem too. ``steps``: the step count the tables must hold completely (a complete run).
    """
    from shoal.onboard.params import ParamsError

    run_dir = Path(run_dir)
    if parts is None:
        progress = run_dir / PROGRESS
        if not (progress.exists() or progress.is_symlink()):
            return f"{run_dir}/{PROGRESS}: missing"
        try:
            doc = read_progress(progress)
        except ParamsError as err:
            return str(err)
        if steps is not None and doc["steps_complete"] != steps:
            return (
                f"{progress}: the tables hold {doc['steps_complete']} of the run's {steps} "
                "steps"
            )
        rows = doc.get("rows") if isinstance(doc.get("rows"), dict) else {}
        counts = doc.get("parts")
        if not isinstance(counts, dict):
            return f"{progress}: no parts mapping"
        parts = {name: rows.get(name, counts[name]) for name in counts}
    for name, expected in parts.items():
        folder = run_dir / f"{name}.parquet"
        if not folder.is_dir() or folder.is_symlink():
            return f"{folder}: the table is missing"
        n = expected if isinstance(expected, int) else len(expected)
        if type(n) is not int or n < 0:
            return f"{run_dir}/{PROGRESS}: the part count of {name} is not a count"
        found = sorted(f.name for f in folder.iterdir() if not f.name.startswith("."))
        for other in found:
            match = PART.fullmatch(other)
            if match is None:
                return f"{folder / other}: not a part shoal writes (part-NNNNNN.parquet)"
        names = None
        for k in range(n):
            path = folder / f"part-{k:06d}.parquet"
            if path.is_symlink() or not path.is_file():
                return f"{path}: the part is missing"
            try:
                meta = pq.read_metadata(path)
                columns = meta.schema.to_arrow_schema().names
            except (OSError, ValueError, pa.ArrowException) as err:
                why = " ".join(str(err).split())[:120]
                return f"{path}: the part is damaged ({why})"
            if not isinstance(expected, int) and meta.num_rows != expected[k]:
                return f"{path}: {meta.num_rows} rows, progress.json says {expected[k]}"
            if names is None:
                names = columns
            elif columns != names:
                return f"{path}: other columns than the table's first part"
            if name in SCHEMAS and columns != SCHEMAS[name].names:
                return f"{path}: the columns {columns} are not those of {name}"
    return None


class _StateRows:
    """One state table's rows (``agents`` with ``mode``, or ``interferers``) since its last
    part, written step by step into columns kept from part to part (grown by doubling): a
    recorded step is a few slice assignments instead of a chunk of column arrays. The columns
    hold the values :func:`_state_rows` would append, in the same order."""

    def __init__(self, size: int, mode: bool, most: int) -> None:
        self.size = size  #: rows a step (agents or interferers)
        self.most = most  #: rows the columns grow to by doubling (more only when needed)
        self.rows = 0  #: rows held
        self._state = np.empty((7, 0))  # time, x, y, z, vx, vy, vz (a row each)
        self._step = np.empty(0, dtype=np.int64)
        self._mode = np.empty(0, dtype=np.int8) if mode else None

    def __getstate__(self) -> dict[str, Any]:
        """The rows held, without the room beyond them (a checkpoint keeps no empty rows)."""
        state = dict(self.__dict__)
        r = self.rows
        state["_state"], state["_step"] = self._state[:, :r].copy(), self._step[:r].copy()
        if self._mode is not None:
            state["_mode"] = self._mode[:r].copy()
        return state

    def add(self, time: float, step: int, p: NDArray, v: NDArray, modes: NDArray | None) -> None:
        """Hold one step's rows: positions ``p`` (size, 3) m, velocities ``v`` m/s, modes."""
        r0, r1 = self.rows, self.rows + self.size
        if r1 > self._state.shape[1]:
            cap = max(r1, min(max(2 * self._state.shape[1], 8 * self.size), self.most))
            state, steps = np.empty((7, cap)), np.empty(cap, dtype=np.int64)
            state[:, :r0], steps[:r0] = self._state[:, :r0], self._step[:r0]
            self._state, self._step = state, steps
            if self._mode is not None:
                modes_ = np.empty(cap, dtype=np.int8)
                modes_[:r0] = self._mode[:r0]
                self._mode = modes_
        block = self._state
        block[0, r0:r1] = time
        block[1:4, r0:r1] = p.T
        block[4:7, r0:r1] = v.T
        self._step[r0:r1] = step
        if self._mode is not None:
            self._mode[r0:r1] = modes
        self.rows = r1

    def hand_to(self, writer: PartWriter, id_col: str) -> None:
        """Append the rows held to ``writer`` (views of the columns: the writer is flushed
        before the next :meth:`add`) and hold none."""
        r = self.rows
        if not r:
            return
        block = self._state
        extra = {} if self._mode is None else {"mode": self._mode[:r]}
        writer.append(
            time=block[0, :r], step=self._step[:r],
            **{id_col: np.tile(np.arange(self.size), r // self.size)},
            x=block[1, :r], y=block[2, :r], z=block[3, :r], vx=block[4, :r], vy=block[5, :r],
            vz=block[6, :r], **extra,
        )  # fmt: skip
        self.rows = 0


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
            capture_radius=(
                sc.params.safety_distance
                if sc.record.capture_radius is None
                else sc.record.capture_radius
            ),
        )
        self.metrics = MetricsAccumulator(config, n_agents, search=search)
        self.plugins: list[Metric] = [METRICS[name](n_agents, config) for name in sc.record.metrics]
        self._plugin_rows: list[list[tuple[Any, ...]]] = [[] for _ in self.plugins]
        self.out_dir = out_dir
        self.batch_rows = sc.record.batch_rows
        self.chunk_steps = sc.record.chunk_steps
        self.writers: dict[str, PartWriter] = {}
        if out_dir is not None:
            tables = {"agents": AGENT_SCHEMA, "interferers": INTERFERER_SCHEMA}
            if sc.record.events and events:
                tables["events"] = EVENT_SCHEMA
            if sc.sensing.gnss is not None:
                tables["shared"] = SHARED_SCHEMA
            series = {**SERIES}
            for metric in self.plugins:
                series.update(metric.series)
            tables["timeseries"] = pa.schema(
                [(name, pa.from_numpy_dtype(np.dtype(dt))) for name, dt in series.items()]
            )
            for name, schema in tables.items():
                cap = self.batch_rows if name == "events" else None  # a flood's steps
                self.writers[name] = PartWriter(out_dir / f"{name}.parquet", schema, cap)
        #: a single run's state rows since the last part, by table (:class:`_StateRows`)
        m = len(sc.interferers)
        self.states = {"agents": _StateRows(n_agents, True, self.batch_rows + n_agents)}
        if m:
            self.states["interferers"] = _StateRows(m, False, self.batch_rows + m)
        self.detected = np.zeros((n_agents, len(sc.interferers)), dtype=bool)
        #: the event kinds written (None: every kind; ``record.events: [...]``)
        self.kinds = None if isinstance(sc.record.events, bool) else frozenset(sc.record.events)
        self.steps_complete = 0  #: control steps every table holds on disk
        self._steps_seen = 0
        self._synced_at = -math.inf  #: when ``progress.json`` was last synced (monotonic s)

    @property
    def metrics_only(self) -> bool:
        """Whether it records nothing but the built-in metrics (no table, no plug-in metric):
        then :meth:`add_metrics` records a step as :meth:`add` would."""
        return not self.writers and not self.plugins

    def add_metrics(self, step: int, time: float, positions: Any, velocities: Any, modes: Any,
                    interferer_positions: Any, reacting: bool) -> None:  # fmt: skip
        """Record one step's built-in metrics (what :meth:`add` records of a
        :class:`StepRecord` with these fields)."""
        self.metrics.update(
            step, time, positions, velocities, modes, interferer_positions, reacting,
            check=False,  # the simulator's own arrays
        )  # fmt: skip
        self._steps_seen = step + 1

    def add(self, rec: StepRecord) -> None:
        """Record one step."""
        self.add_metrics(
            rec.step, rec.time, rec.positions, rec.velocities, rec.modes,
            rec.interferer_positions, rec.reacting,
        )  # fmt: skip
        for metric, rows in zip(self.plugins, self._plugin_rows, strict=True):
            rows.append(metric.update(rec))
        if not self.writers:
            return
        n, m = len(rec.positions), len(rec.interferer_positions)
        if rec.step % self.every == 0:
            states = getattr(self, "states", None)  # None: a checkpoint of an older shoal
            if states is None:
                _state_rows([self], n, m, rec)
            else:
                states["agents"].add(rec.time, rec.step, rec.positions, rec.velocities,
                                     rec.modes)  # fmt: skip
                if m:
                    states["interferers"].add(
                        rec.time, rec.step, rec.interferer_positions, rec.interferer_velocities,
                        None,
                    )  # fmt: skip
        if "events" in self.writers:
            _event_rows([self], n, m, rec)
        if "shared" in self.writers:
            self._shared(rec)
        if self.due():  # here, not in the caller: whoever steps a simulation keeps memory flat
            self.flush()

    def _shared(self, rec: StepRecord) -> None:
        sent = rec.decision.messages
        if sent.info is None:
            return
        rows = np.flatnonzero(~np.isnan(sent.info[:, 0]))
        if len(rows):
            n = len(rows)
            self.writers["shared"].append(
                time=np.full(n, rec.time), step=np.full(n, rec.step), agent=sent.sender[rows],
                origin=sent.origin[rows], timestamp=sent.timestamp[rows],
                x=sent.info[rows, 0], y=sent.info[rows, 1], z=sent.info[rows, 2],
            )  # fmt: skip

    @property
    def tables_batchable(self) -> bool:
        """Whether :func:`record_replicas` records a step of this replica as :meth:`add`
        would: no plug-in metric and no ``shared`` table (those read the whole record)."""
        return not self.plugins and "shared" not in self.writers

    def timeseries(self, start: int = 0) -> dict[str, NDArray[Any]]:
        """Every per-step series (from recorded step ``start`` on): the built-in ones, then
        each plug-in metric's."""
        out = self.metrics.timeseries(start)
        for metric, rows in zip(self.plugins, self._plugin_rows, strict=True):
            for k, (name, dtype) in enumerate(metric.series.items()):
                out[name] = np.array([r[k] for r in rows[start:]], dtype=dtype)
        return out

    def summary(self) -> dict[str, Any]:
        """The run summary: the built-in values, then each plug-in metric's."""
        out = self.metrics.summary()
        if self.plugins:
            series = self.timeseries()
            for metric in self.plugins:
                out.update(metric.summary(series))
        return out

    def due(self) -> bool:
        """Whether a chunk is ready: ``record.chunk_steps`` steps since the last one, or a
        buffer of ``record.batch_rows`` rows."""
        if not self.writers:
            return False
        if self._steps_seen - self.steps_complete >= self.chunk_steps:
            return True
        states = getattr(self, "states", {})
        for name, w in self.writers.items():
            held = states[name].rows if name in states else 0
            if getattr(w, "rows_pending", w.rows_buffered) + held >= self.batch_rows:
                return True
        return False

    def flush(self) -> None:
        """Write one part of every table with the steps recorded since the last one, then
        ``progress.json`` (the tables now hold every step before ``steps_complete``)."""
        if not self.writers or self._steps_seen == self.steps_complete:
            return
        ts = self.timeseries(self.steps_complete)  # the steps since the last part only
        self.writers["timeseries"].append(**ts)
        for name, held in getattr(self, "states", {}).items():
            held.hand_to(self.writers[name], "agent" if name == "agents" else "interferer")
        for w in self.writers.values():
            w.flush()
        self.steps_complete = self._steps_seen
        self._write_progress()

    def _write_progress(self, sync: bool = False) -> None:
        parts = {name: w.parts for name, w in self.writers.items()}
        rows = {name: list(getattr(w, "part_rows", [])) for name, w in self.writers.items()}
        doc = {"steps_complete": self.steps_complete, "parts": parts, "rows": rows}
        now = time.monotonic()
        since = now - getattr(self, "_synced_at", -math.inf)
        sync = sync or not 0.0 <= since < SYNC_SECONDS  # (negative: restored in a new process)
        write_atomic(self.out_dir / PROGRESS, (json.dumps(doc) + "\n").encode(), sync=sync)
        if sync:
            self._synced_at = now

    def close(self) -> None:
        """Write what is buffered; a table that got no row still gets one empty part (so
        that every reader finds its schema)."""
        self.flush()
        empty = [w for w in self.writers.values() if w.parts == 0]
        for w in empty:
            pq.write_table(w.schema.empty_table(), w.folder / "part-000000.parquet")
            w.parts = 1
            if hasattr(w, "part_rows"):
                w.part_rows.append(0)
        if self.out_dir is not None and self.writers:
            self._write_progress(sync=True)

    def relocate(self, out_dir: Path) -> None:
        """Write into ``out_dir`` from now on (a restored recorder, its folder moved)."""
        self.out_dir = Path(out_dir)
        for name, w in self.writers.items():
            w.folder = self.out_dir / f"{name}.parquet"
            w.folder.mkdir(parents=True, exist_ok=True)

    def truncate_to_disk(self) -> None:
        """Forget the parts on disk past this recorder's own count (written after the
        checkpoint it was restored from), so that a resumed run writes them anew; then check
        that the parts before it are whole (:func:`verify_tables`): raises
        :class:`~shoal.onboard.params.ParamsError` naming a damaged part."""
        from shoal.onboard.params import ParamsError

        for w in self.writers.values():
            if not w.folder.is_dir():
                raise ParamsError(f"{w.folder}: the table is missing; run again with --force")
            w.drop_parts_from(w.parts)
        known = {
            name: getattr(w, "part_rows", None) or w.parts for name, w in self.writers.items()
        }
        problem = verify_tables(self.out_dir, known)
        if problem is not None:
            raise ParamsError(
                f"{problem}: the checkpoint cannot restore it; run again with --force"
            )


def _local_ids(ids: NDArray, rep: NDArray, n: int, replicas: int) -> NDArray:
    """Global agent ids (negative: none; ``>= replicas * n``: a hostile transmitter's) as
    each row's replica ``rep`` numbers them (``shoal.sim.replicas.Layout.to_local`` row by
    row)."""
    ids = np.asarray(ids, dtype=np.int64)
    out = ids - rep * n
    neg, far = ids < 0, ids >= replicas * n
    out[neg] = ids[neg]
    out[far] = ids[far] - (replicas - 1) * n
    return out


def record_replicas(recorders: list[Recorder], n: int, m: int, rec: StepRecord) -> None:
    """Record one step of R replicas from the ensemble's arrays (``rec`` holds every
    replica's rows: replica r owns agents ``r * n`` to ``r * n + n - 1`` and interferers
    ``r * m`` to ``r * m + m - 1``), each replica's recorder getting exactly what
    :meth:`Recorder.add` of its own single run's record would: its metrics, its table rows
    in the same order, its chunks at the same steps. Every recorder must be
    :attr:`~Recorder.tables_batchable`. The tables' rows are cut from the whole arrays in one
    pass per kind instead of a record per replica."""
    for r, recorder in enumerate(recorders):
        a, q = slice(r * n, (r + 1) * n), slice(r * m, (r + 1) * m)
        recorder.add_metrics(
            rec.step, rec.time, rec.positions[a], rec.velocities[a], rec.modes[a],
            rec.interferer_positions[q], bool(rec.reacting[r]),
        )  # fmt: skip
    writing = [rc for rc in recorders if rc.writers]
    if writing:
        first = writing[0]
        if rec.step % first.every == 0:
            _state_rows(recorders, n, m, rec)
        if "events" in first.writers:
            _event_rows(recorders, n, m, rec)
    for recorder in writing:
        if recorder.due():
            recorder.flush()


def _state_rows(recorders: list[Recorder], n: int, m: int, rec: StepRecord) -> None:
    """One step's rows of ``agents`` and ``interferers`` for each recorder (as
    :func:`_event_rows`)."""
    pos, vel, ipos, ivel = rec.positions, rec.velocities, rec.interferer_positions, (
        rec.interferer_velocities
    )
    for table, id_col, size, p, v in (
        ("agents", "agent", n, pos, vel), ("interferers", "interferer", m, ipos, ivel),
    ):  # fmt: skip
        if size == 0:
            continue
        every_time = np.full(len(p), rec.time)
        every_step = np.full(len(p), rec.step)
        ids = np.arange(size)
        for r, recorder in enumerate(recorders):
            if not recorder.writers:
                continue
            s = slice(r * size, (r + 1) * size)
            extra = {"mode": rec.modes[s]} if table == "agents" else {}
            recorder.writers[table].append(
                time=every_time[s], step=every_step[s], **{id_col: ids},
                x=p[s, 0], y=p[s, 1], z=p[s, 2], vx=v[s, 0], vy=v[s, 1], vz=v[s, 2], **extra,
            )  # fmt: skip


def _event_rows(recorders: list[Recorder], n: int, m: int, rec: StepRecord) -> None:
    """One step's rows of ``events`` for each recorder (replica r: agents ``r * n`` on, as
    :func:`record_replicas`; a single run is R = 1), in the kinds' order (mode changes,
    detections, losses, sends, the protocol's events, deliveries), each replica's in its own
    order. A single run's rows are made and handed to the writer in slices of at most
    ``record.batch_rows`` rows (the writer writes a part whenever its buffer fills), so a
    step of an alarm flood, millions of deliveries, is never held whole as rows; R replicas'
    rows are made whole, each kind over every replica, and cut by replica."""
    reps = len(recorders)
    kinds = recorders[0].kinds
    #: (rows, kind name or None, the slice's columns: kind, agent, other, origin, ts,
    #: present, each an array or one value; replica numbers of the rows or None)
    groups: list[tuple[int, str | None, Callable[[slice], tuple[Any, ...]]]] = []

    def split(ids: NDArray) -> tuple[NDArray | None, NDArray]:
        """The replica of each global agent id and its id there (None, ids: one run)."""
        if reps == 1:
            return None, ids
        rep = ids // n
        return rep, ids - rep * n

    def local(ids: NDArray, rep: NDArray | None) -> NDArray:
        return ids if rep is None else _local_ids(ids, rep, n, reps)

    def group(rows: int, kind: str | None, make: Callable[[slice], tuple[Any, ...]]) -> None:
        if rows and (kind is None or kinds is None or kind in kinds):
            groups.append((rows, kind, make))

    modes, old = rec.modes, rec.old_modes
    changed = np.flatnonzero(modes != old)

    def mode_rows(s: slice) -> tuple[Any, ...]:
        rep, agent = split(changed[s])
        return "mode", agent, modes[changed[s]], old[changed[s]], math.nan, False, rep

    group(len(changed), "mode", mode_rows)
    obs = rec.observations
    detected = recorders[0].detected if reps == 1 else np.concatenate(
        [rc.detected for rc in recorders]
    )  # fmt: skip
    now = np.zeros_like(detected)
    if len(obs.interferer_rel):
        close = np.linalg.norm(obs.interferer_rel, axis=1) < recorders[0].d_e1
        owner = obs.interferer_owner[close]
        now[owner, obs.interferer_id[close] - (owner // n) * m] = True
    changes = (
        (("detect", now & ~detected), ("lose", ~now & detected))
        if len(obs.interferer_rel) or detected.any()
        else ()
    )  # none: nothing perceived now nor before
    for kind, new in changes:
        a, i = np.nonzero(new)

        def sensed(s: slice, kind: str = kind, a: NDArray = a, i: NDArray = i) -> tuple:
            rep, agent = split(a[s])
            return kind, agent, i[s], -1, math.nan, kind == "detect", rep

        group(len(a), kind, sensed)
    for r, recorder in enumerate(recorders):
        recorder.detected = now[r * n : (r + 1) * n]

    sent = rec.decision.messages

    def send_rows(s: slice) -> tuple[Any, ...]:
        rep, agent = split(sent.sender[s])
        origin = local(sent.origin[s], rep)
        return "send", agent, -1, origin, sent.timestamp[s], sent.present[s], rep

    group(len(sent.sender), "send", send_rows)
    pe = rec.decision.events
    names = pe.kinds() if len(pe.agent) else np.empty(0, dtype=object)

    def protocol_rows(s: slice) -> tuple[Any, ...]:
        rep, agent = split(pe.agent[s])
        return names[s], agent, -1, local(pe.origin[s], rep), pe.timestamp[s], False, rep

    group(len(pe.agent), None, protocol_rows)
    got = rec.inbox.messages
    if (kinds is None or "deliver" in kinds) and len(got.sender):
        receiver = rec.inbox.receivers()

        def deliver_rows(s: slice) -> tuple[Any, ...]:
            rep, agent = split(receiver[s])
            other, origin = local(got.sender[s], rep), local(got.origin[s], rep)
            return "deliver", agent, other, origin, got.timestamp[s], got.present[s], rep

        group(len(receiver), "deliver", deliver_rows)
    if reps == 1:
        writer = recorders[0].writers.get("events")
        if writer is None:
            return
        size = recorders[0].batch_rows
        total = sum(rows for rows, _, _ in groups)
        if 1 < len(groups) and total <= size:  # the step's rows in one append
            groups = [(total, None, _joined([make for _, _, make in groups], kinds))]
        for rows, _, make in groups:
            for start in range(0, rows, size):
                cols = _kept(make(slice(start, start + size)), kinds)
                k = len(cols[1])
                if k:
                    writer.append(
                        time=np.full(k, rec.time), step=np.full(k, rec.step), kind=cols[0],
                        agent=cols[1], other=cols[2], origin=cols[3],
                        timestamp=np.asarray(cols[4]).astype(float),
                        present=np.asarray(cols[5]).astype(bool),
                    )  # fmt: skip
        return
    made = [_kept(make(slice(None)), kinds) for _, _, make in groups]
    made = [c for c in made if len(c[1])]
    if not made:
        return
    kind, agent, other, origin, ts, present, rep = (
        np.concatenate([c[j] for c in made]) for j in range(7)
    )
    ts, present = ts.astype(float), present.astype(bool)
    order = np.argsort(rep, kind="stable")
    cuts = np.searchsorted(rep[order], np.arange(reps + 1))
    for r, recorder in enumerate(recorders):
        rows = order[cuts[r] : cuts[r + 1]]
        k = len(rows)
        if not k or not recorder.writers:
            continue
        recorder.writers["events"].append(
            time=np.full(k, rec.time), step=np.full(k, rec.step), kind=kind[rows],
            agent=agent[rows], other=other[rows], origin=origin[rows], timestamp=ts[rows],
            present=present[rows],
        )  # fmt: skip


def _joined(
    makes: list[Callable[[slice], tuple[Any, ...]]], kinds: frozenset[str] | None
) -> Callable[[slice], tuple[Any, ...]]:
    """The rows of several groups of :func:`_event_rows`, whole and in their order, as one
    group's (columns as :func:`_kept` makes them, the replica None)."""

    def make(s: slice) -> tuple[Any, ...]:
        made = [_kept(m(slice(None)), kinds) for m in makes]
        cols = [np.concatenate([c[j] for c in made]) for j in range(4)]
        ts = np.concatenate([np.asarray(c[4]).astype(float) for c in made])
        present = np.concatenate([np.asarray(c[5]).astype(bool) for c in made])
        return (*cols, ts, present, None)

    return make


def _kept(cols: tuple[Any, ...], kinds: frozenset[str] | None) -> tuple[Any, ...]:
    """One slice's event columns (kind, agent, other, origin, ts, present, replica) as
    arrays of its rows' length (a kind name and the one values repeated), without the rows
    whose kind is not among ``kinds`` (None: every kind)."""
    kind, agent = cols[0], cols[1]
    k = len(agent)
    out = [
        np.full(k, v, dtype=object if j == 0 else None) if np.ndim(v) == 0 else v
        for j, v in enumerate(cols[:6])
    ]
    out.append(cols[6])
    if kinds is not None and not isinstance(kind, str):
        keep = np.isin(out[0], list(kinds))
        out = [v if v is None else v[keep] for v in out]
    return tuple(out)
