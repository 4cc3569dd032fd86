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

Rows are buffered and written as row groups of ``batch_rows``; :meth:`TableWriter.close`
flushes what is left, so an interrupted run keeps everything recorded up to the interruption.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

__all__ = ["AGENT_SCHEMA", "EVENT_SCHEMA", "INTERFERER_SCHEMA", "TableWriter"]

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
