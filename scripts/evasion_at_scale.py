"""Evasion at scale: the settled open flock chased from outside, the paper's model and options.

Each case is ``open-flock`` (a settled lattice start) with UVDAR-like errors on (the
``sensing:`` block of ``evasion.yaml``: UVDAR on neighbours and interferer, interferer range
12 m, the neighbour filter's process noise 0.5 m^2 s^-3), the interferer pursuing the nearest
agent at 0.9 v_max from ``--outside`` m beyond the swarm, with the ``scale`` metric on. A
"variant" is a list of ``--set`` overrides on top (the named model options, or one switch of
the crowding study). Prints one table row per (N, variant) over the seeds, and writes every
run's summary to ``--json``; ``--figure`` draws the table's columns per variant.

Examples::

    python scripts/evasion_at_scale.py --n 1000 --seeds 10 --variants baseline paper best
    python scripts/evasion_at_scale.py --n 1000 --seeds 1 --study      # the crowding study

Runs are plain ``shoal.simulate.run`` (batch engine), one after the other.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from shoal.scenario import load_scenario
from shoal.simulate import run

#: UVDAR-like errors on, as evasion.yaml's ``sensing:`` block and filter setting.
UVDAR = [
    "sensing.neighbors.uvdar={}",
    "sensing.interferers.uvdar={}",
    "sensing.interferers.range=12.0",
    "controller.estimator.process_noise=0.5",
]

#: Named variants: overrides on top of the common case.
VARIANTS: dict[str, list[str]] = {
    # no interferer: the reference for "agents away from the main group"
    "baseline": ["interferers=[]"],
    # the paper's model, pinned
    "paper": ["controller.separation_aggregation=mean", "controller.separation_priority=null"],
    # the named options, one at a time and together
    "sum": ["controller.separation_aggregation=sum"],
    "priority": ["controller.separation_priority=2.0"],
    "best": ["controller.separation_aggregation=sum", "controller.separation_priority=2.0"],
    # the crowding study: one switch at a time on the paper's model
    "no-following": ["params.following.k=0.0"],
    "agile": ["swarm.vehicle.max_acceleration=4.0", "interferers.0.max_acceleration=2.0"],
    "no-escape": ["params.escape.k=0.0"],
    "instant-alarm": ["params.escape.d_e1=1000.0", "sensing.interferers.range=1000.0"],
    "ideal-sensing": ["sensing.neighbors.uvdar=null", "sensing.interferers.uvdar=null"],
}

STUDY = ["paper", "sum", "priority", "no-following", "agile", "instant-alarm", "ideal-sensing"]

COLUMNS = [
    ("min_agent_distance", "closest pair m", "min"),
    ("collisions", "collisions", "sum"),
    ("near_contacts", "contacts<l", "sum"),
    ("closest_p01", "closest p01 m", "mean"),
    ("min_interferer_distance", "interferer m", "min"),
    ("captures", "captures", "sum"),
    ("separated_final", "separated end", "max"),
    ("separated_max", "separated max", "max"),
    ("max_groups", "groups max", "max"),
    ("alarm_seconds", "alarm s", "mean"),
]


def scenario_for(n: int, seed: int, duration: float, outside: float, extra: list[str]):
    """The open-flock case for one run (see the module docstring)."""
    over = [
        f"swarm.n={n}",
        f"seed={seed}",
        f"duration={duration}",
        f"interferers.0.outside={outside}",
        "record.metrics=[scale]",
        *UVDAR,
        *extra,
    ]
    if "interferers=[]" in extra:
        over = [o for o in over if not o.startswith("interferers.0")]
    return load_scenario("open-flock", over)


def _agg(values: list, how: str):
    vals = [v for v in values if v is not None]
    if not vals:
        return None
    return {"min": min, "max": max, "sum": sum, "mean": lambda v: float(np.mean(v))}[how](vals)


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.2f}"
    return str(v)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1000], help="swarm sizes")
    ap.add_argument("--seeds", type=int, default=1, help="seeds 0..S-1 per (N, variant)")
    ap.add_argument("--seed0", type=int, default=0, help="first seed")
    ap.add_argument("--duration", type=float, default=120.0, help="simulated time, s")
    ap.add_argument("--outside", type=float, default=150.0, help="interferer start beyond, m")
    ap.add_argument("--variants", nargs="+", default=["baseline", "paper", "best"])
    ap.add_argument("--study", action="store_true", help="the crowding study's variants")
    ap.add_argument("--set", action="append", default=[], help="extra override, every run")
    ap.add_argument("--json", type=Path, default=None, help="write every run's summary here")
    ap.add_argument("--figure", type=Path, default=None, help="bar chart of the table")
    args = ap.parse_args(argv)
    variants = STUDY if args.study else args.variants
    rows: list[dict] = []
    if args.json and args.json.exists():
        rows = json.loads(args.json.read_text())
    for n in args.n:
        for name in variants:
            for seed in range(args.seed0, args.seed0 + args.seeds):
                sc = scenario_for(n, seed, args.duration, args.outside, VARIANTS[name] + args.set)
                t0 = time.time()
                m = run(sc).metrics
                row = {"n": n, "variant": name, "seed": seed, "duration": args.duration,
                       "wall_s": round(time.time() - t0, 1), "overrides": args.set}  # fmt: skip
                row.update({k: m.get(k) for k, _, _ in COLUMNS})
                for k in ("closest_p05", "closest_p50", "interferer_p01", "regroup_time",
                          "near_contacts", "final_groups", "t_e", "t_d"):  # fmt: skip
                    row[k] = m.get(k)
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
                if args.json:
                    args.json.write_text(json.dumps(rows, indent=1))
    print_table(rows)
    if args.figure:
        figure(rows, args.figure)
    return 0


def table(rows: list[dict]) -> list[list[str]]:
    """One line per (N, variant, duration, overrides) over its seeds."""
    keys: dict[tuple, list[dict]] = {}
    for r in rows:
        keys.setdefault((r["n"], r["variant"], r["duration"], tuple(r["overrides"])), []).append(r)
    out = []
    for (n, name, dur, over), rs in keys.items():
        cells = [str(n), name + (f" {' '.join(over)}" if over else ""), f"{len(rs)}", f"{dur:g}"]
        cells += [_fmt(_agg([r.get(k) for r in rs], how)) for k, _, how in COLUMNS]
        out.append(cells)
    return out


def print_table(rows: list[dict]) -> None:
    head = ["N", "variant", "seeds", "T s"] + [h for _, h, _ in COLUMNS]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for cells in table(rows):
        print("| " + " | ".join(cells) + " |")


def figure(rows: list[dict], path: Path) -> None:
    """Closest pair, closest interferer approach and agents separated at the end, per
    variant and N (one bar per seed-aggregate)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = table(rows)
    labels = [f"{c[1]}\nN={c[0]}" for c in lines]
    picks = [(4, "closest pair [m] (min over seeds)", 1.0), (8, "interferer [m] (min)", 3.0),
             (10, "separated at end (max)", None)]  # fmt: skip
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for ax, (col, title, line) in zip(axes, picks, strict=True):
        vals = [float(c[col]) if c[col] != "-" else np.nan for c in lines]
        ax.bar(range(len(vals)), vals, color="tab:blue")
        ax.set_xticks(range(len(vals)), labels, rotation=60, fontsize=7)
        ax.set_title(title)
        if line is not None:
            ax.axhline(line, color="tab:red", ls="--", lw=1)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
