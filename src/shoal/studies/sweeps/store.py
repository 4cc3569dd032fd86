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

A grown spec (more seeds, points or values: :meth:`SweepSpec.reuse_from`) is taken: the
finished rows are renumbered to the grown spec's run and point indices and written as one
part, ``part-F``, and ``spec.yaml`` names ``first_part: F`` (the parts before it are the old
numbering, ignored and removed). The renumbered part is written as ``grow-F.parquet`` first,
then ``spec.yaml`` is replaced (the commit), then the part is renamed into place; a stop in
between is finished by the next :meth:`SweepStore.open`. A sweep with ``record: true`` does
not grow (its run folders are named by index).

A row of ``runs.parquet``: ``run`` (index), ``point``, ``seed``, one column per varied path
(its value: a number, a boolean, or JSON text for a list), ``status`` (``complete`` or
``failed``), ``error`` (the failure, else null), ``wall_time_s`` (s, the run's own wall time:
it differs between executions; nothing else does), then every numeric summary metric of the run
(:mod:`shoal.sim.metrics`; null where undefined).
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
from shoal.onboard.params import ParamsError
from shoal.sim.recording import write_atomic
from shoal.sim.runs import FOLDER_KINDS, clear_folder, folder_kind
from shoal.studies.sweeps.spec import SweepSpec

__all__ = ["SweepStore", "read_runs", "write_part"]

SPEC = "spec.yaml"
RUNS = "runs.parquet"
STATUS = "status.json"
#: The report folder (``shoal sweep-report``: :func:`shoal.studies.sweeps.analysis.write_report`).
REPORT = "report"


def _json(value: Any) -> Any:
    """A row value as Parquet takes it: lists as JSON text, numbers and booleans as they are."""
    if isinstance(value, list | tuple | dict):
        return json.dumps(value)
    return value


#: The columns of a study's rows that hold text where they are not null (the rest that can be
#: null in every row of a part are numbers: a metric undefined in each of the part's runs).
TEXT_COLUMNS = frozenset({"error"})


def _column(key: str, values: list[Any]) -> pa.Array:
    """One column of a part. A column null in every row is typed as it is where it is not
    (text for :data:`TEXT_COLUMNS`, else float64), so that every part of a folder has one
    schema and a reader that takes the first part's for all (``pyarrow.parquet.read_table``
    or a dataset over the folder) reads them together."""
    if all(v is None for v in values):
        return pa.array(values, pa.string() if key in TEXT_COLUMNS else pa.float64())
    return pa.array(values)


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
    _write_table(path, pa.table({key: _column(key, col) for key, col in cols.items()}))


def _write_table(path: Path, table: pa.Table) -> None:
    write_atomic(path, lambda fh: pq.write_table(table, fh))


def read_spec_file(folder: Path) -> dict[str, Any]:
    """A sweep folder's ``spec.yaml`` (bounded read: a regular file, a mapping whose ``spec``
    is a mapping); raises :class:`~shoal.onboard.params.ParamsError` naming the file."""
    spec_file = folder / SPEC
    doc = load_yaml_file(spec_file, "sweep folder's spec") or {}
    if not isinstance(doc, dict) or not isinstance(doc.get("spec", {}), dict):
        raise ParamsError(
            f"{spec_file}: not a sweep folder's spec (a mapping with fingerprint and "
            "spec); choose another folder, or --force to start over"
        )
    return doc


def _first_part(folder: Path) -> int:
    """The first part of the current numbering (``first_part`` of ``spec.yaml``; 0)."""
    if not (folder / SPEC).exists():
        return 0
    first = read_spec_file(folder).get("first_part", 0)
    return first if isinstance(first, int) and not isinstance(first, bool) else 0


def _part_number(path: Path) -> int:
    return int(path.stem.split("-")[1])


def _parts(folder: Path, every: bool = False) -> list[Path]:
    """The parts of the current numbering (``every``: also the older ones), in order."""
    parts = sorted((folder / RUNS).glob("part-*.parquet"))
    if every:
        return parts
    first = _first_part(folder)
    return [p for p in parts if _part_number(p) >= first]


#: The columns every part of ``runs.parquet`` has (module docstring).
ROW_COLUMNS = ("run", "point", "seed", "status")


def damaged_part(path: Path, err: BaseException) -> ParamsError:
    """The refusal of a part of a study's rows that cannot be read: naming it, and the way on
    (a part is a chunk's rows: without it, the same command computes them again)."""
    return ParamsError(
        f"{short_repr(str(path), 160)}: a damaged part ({short_repr(str(err), 120)}); delete it "
        "and run the same command again (its rows are computed again), or --force to start over"
    )


def _read_part(path: Path, columns: list[str] | None = None) -> pa.Table:
    """One part of ``runs.parquet``; a ParamsError naming it when it lacks a sweep row's
    columns (a table of something else, e.g. copied in from a run folder) or a run index."""
    try:
        names = pq.read_schema(path).names
        missing = [c for c in ROW_COLUMNS if c not in names]
        table = None if missing else pq.read_table(path, columns=columns)
    except (OSError, pa.ArrowException) as err:  # cut short, or no Parquet at all
        raise damaged_part(path, err) from None
    if table is None or table.column("run").null_count:
        what = f"no column {', '.join(missing)}" if missing else "a row without a run index"
        raise ParamsError(
            f"{short_repr(str(path), 160)}: not a part of a sweep's runs ({what}); remove it, "
            "or --force to start over"
        )
    return table


def read_runs(folder: str | Path) -> pa.Table:
    """Every finished run of a sweep folder, one row per run, sorted by ``run`` (a run that
    appears in two parts, e.g. redone by a retried task, counts once)."""
    parts = _parts(Path(folder))
    if not parts:
        return pa.table({"run": pa.array([], pa.int64())})
    table = pa.concat_tables([_read_part(p) for p in parts], promote_options="permissive")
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
        kind = folder_kind(f)
        if kind not in (None, "sweep"):  # --force or not: another command's results
            raise ParamsError(
                f"sweep folder {name}: holds {FOLDER_KINDS[kind]}, not a sweep; choose another "
                "folder"
            )
        if force:
            clear_folder(f)
        f.mkdir(parents=True, exist_ok=True)
        (f / RUNS).mkdir(exist_ok=True)
        self._finish_growth()
        spec_file = f / SPEC
        if spec_file.exists():
            mapping = self._reuse()
            if mapping is not None:
                self._grow(mapping)
        else:
            doc = {
                "fingerprint": self.spec.fingerprint(),
                "spec": self.spec.model_dump(mode="json"),
            }
            write_atomic(spec_file, yaml.safe_dump(doc, sort_keys=False).encode())
        self._next = 1 + max((_part_number(p) for p in _parts(f, every=True)), default=-1)

    def reusable(self) -> int:
        """How many finished runs of the folder this spec keeps (all of them for the same spec
        or a grown one; nothing is written). Raises as :meth:`open` for another spec."""
        if not (self.folder / SPEC).exists():
            return 0
        self._reuse()  # every finished run is one of this spec's, or it raises
        return len(self.done())

    def _reuse(self) -> dict | None:
        """None for the same spec; the old run index -> new run for a grown one.

        Raises
        ------
        ParamsError
            The folder holds another spec (not this one grown): the fields that differ.
        """
        f = self.folder
        old = read_spec_file(f)
        if old.get("fingerprint") == self.spec.fingerprint():
            return None
        prev = old.get("spec") if isinstance(old.get("spec"), dict) else {}
        mapping = None
        try:
            mapping = self.spec.reuse_from(SweepSpec.model_validate(prev))
        except (ValueError, TypeError):  # not a spec this version reads
            mapping = None
        if mapping is not None and not self.spec.record and not prev.get("record"):
            return mapping
        mine = self.spec.model_dump(mode="json")
        detail = ", ".join(
            f"{k} ({short_repr(prev.get(k), 60)} -> {short_repr(mine.get(k), 60)})"
            for k in self.spec.changed_fields(prev)
        )
        why = (
            "a sweep with record: true does not grow (its run folders are named by index)"
            if mapping is not None
            else "only a spec that adds seeds, points or values keeps the finished runs"
        )
        raise ParamsError(
            f"sweep folder {short_repr(str(f), 160)} holds another sweep; changed: "
            f"{detail or 'the spec'} ({why}); use another folder, or --force to start over"
        )

    def _grow(self, mapping: dict) -> None:
        """Renumber the finished rows to this (grown) spec's runs (module docstring)."""
        f = self.folder
        table = read_runs(f)
        first = 1 + max((_part_number(p) for p in _parts(f, every=True)), default=-1)
        if table.num_rows:
            new = [mapping[int(i)] for i in table.column("run").to_pylist()]
            for name, values in (
                ("run", [r.index for r in new]),
                ("point", [r.point for r in new]),
            ):
                at = table.column_names.index(name)
                table = table.set_column(at, name, pa.array(values, pa.int64()))
            _write_table(f / RUNS / f"grow-{first:06d}.parquet", table)
        doc = {
            "fingerprint": self.spec.fingerprint(),
            "spec": self.spec.model_dump(mode="json"),
            "first_part": first,
        }
        write_atomic(f / SPEC, yaml.safe_dump(doc, sort_keys=False).encode())
        self._finish_growth()

    def _finish_growth(self) -> None:
        """Put a committed growth's renumbered part in place; remove the older parts."""
        f = self.folder
        if not (f / SPEC).exists():
            return
        first = _first_part(f)
        grown = f / RUNS / f"grow-{first:06d}.parquet"
        if grown.exists():
            os.replace(grown, f / RUNS / f"part-{first:06d}.parquet")
        for p in _parts(f, every=True):
            if _part_number(p) < first:
                p.unlink(missing_ok=True)
        for p in (f / RUNS).glob("grow-*.parquet"):  # an uncommitted growth's part
            if p.name != grown.name:
                p.unlink(missing_ok=True)

    def done(self) -> set[int]:
        """Indices of the runs already written."""
        parts = _parts(self.folder)
        out: set[int] = set()
        for p in parts:
            out.update(int(x) for x in _read_part(p, ["run"]).column("run").to_pylist())
        return out

    def drop_report(self) -> None:
        """Remove ``report/``: the rows are about to change (runs to run, a grown spec's), and
        a report of the old rows must not stand beside them as if it were current (the sweep
        command writes it again at its end, ``shoal sweep-report`` after a stop)."""
        import shutil

        report = self.folder / REPORT
        if report.is_dir() and not report.is_symlink():
            shutil.rmtree(report)
        elif report.exists() or report.is_symlink():
            report.unlink()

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
