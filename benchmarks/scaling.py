"""Scaling benchmark: the open-flock scenario from N = 10 to N = 100,000 agents.

The scenario is ``open-flock`` (one interferer pursuing the nearest agent,
evasion on), 10 Hz control, 100 Hz physics, the default vehicle model, noise-free. Each
(engine, N) runs in a fresh Python process, so that its peak memory is its own and the
compiled kernels are loaded from the on-disk cache as at any start. A run records what a user
run records: agent and interferer states every ``--record-every`` control steps to Parquet
(streamed), the metrics every step; the event log only with ``--events`` (it has one row per
message copy, millions per step at N = 100,000).

Printed per run: agent-steps per second, real-time factor (simulated / wall time), peak
resident memory, start-up (interpreter start to the end of the first control step: imports,
loading or compiling the kernels, building the swarm), the share of the stepping time per phase
(sense, communicate, decide, act, record), and the mean number of neighbours per agent at the
end. With ``--reference-max`` the per-agent reference engine runs too, for N up to that, with
``--reference-steps`` steps, and the table gives batch / reference speed at the same N.

Usage::

    python benchmarks/scaling.py                                  # the full series
    python benchmarks/scaling.py --sizes 1000 --steps 300 --engine batch --json out.json
    python benchmarks/scaling.py --sizes 1000 --repeat 5 --reference-max 0  # median of 5

Numbers depend on the machine and on what else runs on it: see docs/performance.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

_START = time.perf_counter()


def _child(n: int, steps: int, engine: str, record_every: int, events: bool) -> dict:
    import resource

    import numpy as np

    from shoal.scenario import load_scenario
    from shoal.simulate import PHASES, Simulation

    imported = time.perf_counter()
    sc = load_scenario(
        "open-flock",
        [
            f"swarm.n={n}",
            f"engine={engine}",
            f"duration={steps * 0.1}",
            f"record.every={record_every}",
            f"record.events={str(events).lower()}",
        ],
    )
    with tempfile.TemporaryDirectory() as out:
        built0 = time.perf_counter()
        sim = Simulation(sc, events=events, out_dir=__import__("pathlib").Path(out))
        built = time.perf_counter() - built0
        first0 = time.perf_counter()
        sim.step()  # loads (or compiles) the kernels
        first = time.perf_counter() - first0
        startup = time.perf_counter() - _START
        for key in sim.phase_seconds:
            sim.phase_seconds[key] = 0.0
        t0 = time.perf_counter()
        for _ in range(steps - 1):
            sim.step()
        sim.recorder.close()
        wall = time.perf_counter() - t0
    timed = steps - 1
    phases = dict(sim.phase_seconds)
    total = sum(phases.values())
    i, _ = sim.search.pairs(sim.state.position, sc.params.neighbor_radius)
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "engine": engine,
        "n": n,
        "steps": timed,
        "wall_s": wall,
        "step_ms": wall / timed * 1e3,
        "agent_steps_per_s": n * timed / wall,
        "real_time_factor": timed * sc.timing.control_dt / wall,
        "peak_rss_mb": peak_kb / 1024,
        "startup_s": startup,
        "import_s": imported - _START,
        "build_s": built,
        "first_step_s": first,
        "phase_share": {p: phases[p] / total for p in PHASES},
        "neighbours": len(i) / n,
        "alarmed": int(np.count_nonzero(sim.modes)),
    }


def _run(n: int, steps: int, engine: str, record_every: int, events: bool) -> dict:
    cmd = [
        sys.executable,
        __file__,
        "--child",
        f"{n},{steps},{engine},{record_every},{int(events)}",
    ]
    env = dict(os.environ)
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"N={n} {engine}: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _repeated(repeat: int, n: int, steps: int, engine: str, args: argparse.Namespace) -> dict:
    """``repeat`` fresh runs of one (engine, N); the run of median wall time, with the
    spread of all of them (``step_ms_all``): the machine is shared, so single runs vary."""
    runs = [_run(n, steps, engine, args.record_every, args.events) for _ in range(repeat)]
    runs.sort(key=lambda r: r["wall_s"])
    mid = dict(runs[(len(runs) - 1) // 2])
    mid["step_ms_all"] = [r["step_ms"] for r in runs]
    return mid


def _table(rows: list[dict]) -> str:
    head = (
        f"{'engine':9} {'N':>7} {'steps':>5} {'ms/step':>9} {'agent-steps/s':>13} "
        f"{'x real time':>11} {'peak MB':>8} {'start s':>7} {'nbrs':>5} "
        f"{'sense':>5} {'comm':>5} {'decide':>6} {'act':>5} {'record':>6}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        sh = r["phase_share"]
        lines.append(
            f"{r['engine']:9} {r['n']:>7} {r['steps']:>5} {r['step_ms']:>9.2f} "
            f"{r['agent_steps_per_s']:>13,.0f} {r['real_time_factor']:>11.2f} "
            f"{r['peak_rss_mb']:>8.0f} {r['startup_s']:>7.2f} {r['neighbours']:>5.1f} "
            f"{sh['sense']:>5.0%} {sh['communicate']:>5.0%} {sh['decide']:>6.0%} "
            f"{sh['act']:>5.0%} {sh['record']:>6.0%}"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000, 10_000, 100_000])
    ap.add_argument("--steps", type=int, default=200, help="control steps per run")
    ap.add_argument("--engine", choices=["batch", "reference"], default="batch")
    ap.add_argument(
        "--reference-max",
        type=int,
        default=1000,
        help="also run the reference engine for N up to this (0: never)",
    )
    ap.add_argument("--reference-steps", type=int, default=30)
    ap.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="runs per (engine, N); the median run is reported, with the min-max of all",
    )
    ap.add_argument("--record-every", type=int, default=10)
    ap.add_argument("--events", action="store_true", help="also write the event log")
    ap.add_argument("--json", help="write the results to this file")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        n, steps, engine, every, events = args.child.split(",")
        print(json.dumps(_child(int(n), int(steps), engine, int(every), events == "1")))
        return

    rows: list[dict] = []
    for n in args.sizes:
        rows.append(_repeated(args.repeat, n, args.steps, args.engine, args))
        print(_table(rows[-1:]).splitlines()[-1], file=sys.stderr, flush=True)
        if args.engine == "batch" and n <= args.reference_max:
            rows.append(_repeated(args.repeat, n, args.reference_steps, "reference", args))
            print(_table(rows[-1:]).splitlines()[-1], file=sys.stderr, flush=True)
    print(_table(rows))
    if args.repeat > 1:
        print()
        for r in rows:
            all_ms = r["step_ms_all"]
            print(
                f"{r['engine']} N = {r['n']}: ms/step over {len(all_ms)} runs "
                f"min {min(all_ms):.2f}, median {r['step_ms']:.2f}, max {max(all_ms):.2f}"
            )
    ratios = []
    for r in rows:
        if r["engine"] != "reference":
            continue
        b = next(x for x in rows if x["engine"] == "batch" and x["n"] == r["n"])
        ratios.append((r["n"], b["agent_steps_per_s"] / r["agent_steps_per_s"]))
    if ratios:
        print()
        for n, ratio in ratios:
            print(f"batch / reference at N = {n}: {ratio:,.0f}x")
    big = [r for r in rows if r["engine"] == "batch"]
    if len(big) >= 2:
        lo = min(big, key=lambda r: r["n"] if r["n"] >= 1000 else 10**12)
        hi = max(big, key=lambda r: r["n"])
        if lo is not hi:
            growth = (hi["wall_s"] / (hi["n"] * hi["steps"])) / (
                lo["wall_s"] / (lo["n"] * lo["steps"])
            )
            print(
                f"cost per agent-step, N = {hi['n']} vs N = {lo['n']}: {growth:.2f}x "
                f"({hi['neighbours']:.1f} vs {lo['neighbours']:.1f} neighbours per agent)"
            )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=2)


if __name__ == "__main__":
    main()
