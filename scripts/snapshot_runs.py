"""Run every shipped scenario on both engines into one folder, or compare two such folders.

    python scripts/snapshot_runs.py write OUT            # OUT/<scenario>-<engine>/ run folders
    python scripts/snapshot_runs.py compare OLD NEW      # table by table, bit for bit

``compare`` reads every Parquet file of every run folder of OLD and the same file in NEW and
requires equal tables (schema, row order and every value, NaN equal to NaN), and equal
``metrics.json`` apart from the wall time (a summary quantity that only NEW has is named as
new, not as a difference: OLD's code did not compute it). It prints one line per run folder
and exits 1 on the first difference it reports. Use it to show that a change of code leaves
every run's output as it was.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

ENGINES = ("reference", "batch")
VOLATILE = {"wall_time_s"}


def write(out: Path) -> None:
    from shoal.sim.scenario import builtin_scenarios, load_scenario
    from shoal.sim.simulate import run

    for name in sorted(builtin_scenarios()):
        for engine in ENGINES:
            folder = out / f"{name}-{engine}"
            result = run(load_scenario(name, [f"engine={engine}"]), out_dir=folder)
            print(f"{folder}: {result.metrics['steps_run']} steps, {result.wall_time:.1f} s")


def _metrics(path: Path) -> dict:
    doc = json.loads(path.read_text())
    return {k: v for k, v in doc.items() if k not in VOLATILE}


def _table_difference(a, b) -> str:
    """'' when the tables are equal (schema, row order, values, NaN equal to NaN)."""
    if a.schema != b.schema:
        return f"schemas differ: {a.schema} vs {b.schema}"
    if a.num_rows != b.num_rows:
        return f"{a.num_rows} vs {b.num_rows} rows"
    for name in a.column_names:
        x, y = a.column(name).to_numpy(), b.column(name).to_numpy()
        same = (
            np.array_equal(x, y, equal_nan=True)
            if x.dtype.kind == "f"
            else bool(np.all(x == y))
        )
        if not same:
            if _sorted_rows(a) == _sorted_rows(b):
                return "the same rows, in another order within steps"
            return f"column {name} differs"
    return ""


def _sorted_rows(t) -> list:
    """The rows of ``t`` sorted (NaN written as None), for an order-blind comparison."""
    cols = [[None if v != v else v for v in t.column(c).to_pylist()] for c in t.column_names]
    return sorted(zip(*cols, strict=True), key=repr)


def compare(old: Path, new: Path) -> int:
    bad = 0
    for folder in sorted(p for p in old.iterdir() if p.is_dir()):
        twin = new / folder.name
        problems = []
        for f in sorted(folder.glob("*.parquet")):
            g = twin / f.name
            if not g.exists():
                problems.append(f"{f.name} missing")
                continue
            a, b = pq.read_table(f), pq.read_table(g)
            diff = _table_difference(a, b)
            if diff:
                problems.append(f"{f.name}: {diff}")
        was, now = _metrics(folder / "metrics.json"), _metrics(twin / "metrics.json")
        added = sorted(set(now.get("metrics", {})) - set(was.get("metrics", {})))
        for key in added:
            del now["metrics"][key]
        if was != now:
            problems.append("metrics.json differs")
        tables = len(list(folder.glob("*.parquet")))
        same = f"identical ({tables} tables + metrics.json)" + (
            f"; new in metrics.json: {', '.join(added)}" if added else ""
        )
        print(f"{folder.name}: " + ("; ".join(problems) if problems else same))
        bad += bool(problems)
    return 1 if bad else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("write")
    w.add_argument("out", type=Path)
    c = sub.add_parser("compare")
    c.add_argument("old", type=Path)
    c.add_argument("new", type=Path)
    args = ap.parse_args()
    if args.cmd == "write":
        write(args.out)
        return 0
    return compare(args.old, args.new)


if __name__ == "__main__":
    sys.exit(main())
