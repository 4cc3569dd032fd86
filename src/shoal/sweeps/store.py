"""The sweep folder: what a sweep has finished, kept whole through any stop.

Layout::

    SWEEP_DIR/
      spec.yaml          the resolved spec and its fingerprint (SweepSpec.fingerprint)
      runs.parquet/      part-NNNNNN.parquet: one row per finished run (schema below)
      status.json        runs total / done / failed, and the state: running, complete,
                         interrupted
      runs/<index>/      a run folder per run, only with ``record: true``

Every part is written to a temporary name and renamed, so a part is there whole or not at all:
a sweep killed at any moment keeps every run whose part was written, and a re-run of the same
spec skips those runs (:meth:`SweepStore.done`). A folder holding another spec is refused with
the fields that differ; ``force`` empties it first.

A row of ``runs.parquet``: ``run`` (index), ``point``, ``seed``, one column per varied path
(its value: a number, a boolean, or JSON text for a list), ``status`` (``complete`` or
``failed``), ``error`` (the failure, else null), ``wall_time_s`` (s, the run's own wall time:
it differs between executions; nothing else does), then every numeric summary metric of the run
(:mod:`shoal.metrics`; null where undefined).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
import yaml

from shoal.inputs import load_yaml_file, short_repr
from shoal.params import ParamsError
from shoal.recording import write_atomic
from shoal.runs import clear_folder
from shoal.sweeps.spec import SweepSpec

__all__ = ["SweepStore", "read_runs", "write_part"]

SPEC = "spec.yaml"
RUNS = "runs.parquet"
STATUS = "status.json"


def _json(value: Any) -> Any:
    """A row value as Parquet takes it: lists as JSON text, numbers and booleans as they are."""
    if isinstance(value, list | tuple | dict):
        return json.dumps(value)
    return value


def write_part(path: Path, rows: list[dict[str, Any]]) -> None:
    """Write ``rows`` (dicts; a key missing from a row is null there) as one Parquet file at
    ``path``, whole or not at all: to a temporary name, flushed, then renamed."""
    cols: dict[str, list[Any]] = {}
    for k, row in enumerate(rows):
        for key, value in row.items():
            cols.setdefault(key, [None] * k).append(_json(value))
        for col in cols.values():
            if len(col) < k + 1:
                col.append(None)
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(pa.table(cols), tmp)
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def read_runs(folder: str | Path) -> pa.Table:
    """Every finished run of a sweep folder, one row per run, sorted by ``run`` (a run that
    appears in two parts, e.g. redone by a retried task, counts once)."""
    parts = sorted((Path(folder) / RUNS).glob("part-*.parquet"))
    if not parts:
        return pa.table({"run": pa.array([], pa.int64())})
    table = pa.concat_tables([pq.read_table(p) for p in parts], promote_options="permissive")
    table = table.sort_by("run")
    runs = table.column("run").to_numpy()
    keep = [0] + [k for k in range(1, len(runs)) if runs[k] != runs[k - 1]] if len(runs) else []
    return table.take(pa.array(keep, pa.int64())) if len(keep) != len(runs) else table


class SweepStore:
    """The folder of one sweep (module docstring)."""

    def __init__(self, folder: str | Path, spec: SweepSpec) -> None:
        self.folder = Path(folder)
        self.spec = spec
        self._next = 0

    def open(self, force: bool = False) -> None:
        """Create the folder for this spec, or check that it holds the same spec.

        Raises
        ------
        ParamsError
            The folder holds another spec (the differing fields are named) or is not a folder.
        """
        f = self.folder
        if f.exists() and not f.is_dir():
            raise ParamsError(f"sweep folder {short_repr(str(f), 160)}: exists and is no folder")
        name = short_repr(str(f), 160)
        if f.is_dir() and not (f / SPEC).exists() and (
            (f / "metrics.json").exists() or (f / "scenario.yaml").exists()
        ):
            raise ParamsError(
                f"sweep folder {name}: holds a run folder (metrics.json, scenario.yaml), not a "
                "sweep; choose another folder"
            )
        if force:
            clear_folder(f)
        f.mkdir(parents=True, exist_ok=True)
        spec_file = f / SPEC
        mine = self.spec.model_dump(mode="json")
        if spec_file.exists() or spec_file.is_symlink():
            old = load_yaml_file(spec_file, "sweep folder's spec") or {}
            if not isinstance(old, dict) or not isinstance(old.get("spec", {}), dict):
                raise ParamsError(
                    f"{spec_file}: not a sweep folder's spec (a mapping with fingerprint and "
                    "spec); choose another folder, or --force to start over"
                )
            if old.get("fingerprint") != self.spec.fingerprint():
                prev = old.get("spec") or {}
                changed = [
                    k
                    for k in sorted(set(prev) | set(mine))
                    if k not in ("record", "chunk", "description", "ensemble")
                    and prev.get(k) != mine.get(k)
                ]
                detail = ", ".join(
                    f"{k} ({short_repr(prev.get(k), 60)} -> {short_repr(mine.get(k), 60)})"
                    for k in changed
                )
                raise ParamsError(
                    f"sweep folder {short_repr(str(f), 160)} holds another sweep; changed: "
                    f"{detail or 'the spec'}; use another folder, or --force to start over"
                )
        else:
            doc = {"fingerprint": self.spec.fingerprint(), "spec": mine}
            write_atomic(spec_file, yaml.safe_dump(doc, sort_keys=False).encode())
        parts = sorted((f / RUNS).glob("part-*.parquet"))
        self._next = 1 + max((int(p.stem.split("-")[1]) for p in parts), default=-1)
        (f / RUNS).mkdir(exist_ok=True)

    def done(self) -> set[int]:
        """Indices of the runs already written."""
        parts = sorted((self.folder / RUNS).glob("part-*.parquet"))
        out: set[int] = set()
        for p in parts:
            out.update(int(x) for x in pq.read_table(p, columns=["run"]).column("run").to_pylist())
        return out

    def write(self, rows: list[dict[str, Any]]) -> None:
        """Write one part with ``rows`` (whole or not at all)."""
        if rows:
            write_part(self.folder / RUNS / f"part-{self._next:06d}.parquet", rows)
            self._next += 1

    def status(self, state: str, total: int) -> dict[str, Any]:
        """Write ``status.json`` (``state``: running, complete or interrupted); return it."""
        table = read_runs(self.folder)
        failed = 0
        if "status" in table.column_names:
            failed = sum(s == "failed" for s in table.column("status").to_pylist())
        doc = {
            "state": state,
            "runs_total": total,
            "runs_done": table.num_rows,
            "runs_failed": failed,
        }
        write_atomic(self.folder / STATUS, (json.dumps(doc, indent=2) + "\n").encode())
        return doc
